"""Which matrix products of the sharded training program run per device and which run whole on
every device, and what crosses devices: the output shapes of every `dot` and the count of each
collective op in the compiled iteration over a mesh of N devices.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/sharded_shapes.py

rl+lstm on cartpole (64 envs x 10 steps, hidden 16, so 32 envs per device on 2 devices), with the
Fisher over all envs and over a quarter, and GAIL+SIMILE (10-step classifier windows, so 64 windows)
with the Fisher over all envs. A product over a device's share has 32 (one LSTM step), 320
(all its steps), 80 (a value-fit minibatch of its rows) or, at a quarter, 8 or 80 rows (its kept
envs); one over 64, 160 or 16 rows would work on the whole batch, replicated. Results to
`benchmarks/results/sharded_shapes_<device>.json`. No timing: the shapes are the program's."""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections import Counter

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from benchmarks.common import device_slug, write_results  # noqa: E402
from simile_jax import assets, data, envs, methods, train  # noqa: E402


def compiled_iteration(fisher_fraction: float, devices: int, num_envs: int = 64, rollout_length: int = 10,
                       method: str = "rl+lstm") -> str:
    """The compiled iteration's HLO text (imitation methods learn from the shipped cartpole demonstrations)."""
    env = envs.make("cartpole")
    config = train.TrainConfig(num_envs=num_envs, rollout_length=rollout_length, num_iterations=1, eval_every=1,
                               hidden_size=16, fisher_fraction=fisher_fraction, **methods.method_switches(method))
    demos = None if method in methods.RL_SWITCHES else data.load_demos(assets.demos_path("cartpole"))
    expert = None if demos is None else train.expert_data(demos, env)
    mesh = train.make_mesh(devices)
    trainer = train.make_trainer(config, env, mesh=mesh)
    state = jax.jit(trainer.init)(jax.random.key(0))
    shardings = train.state_shardings(state, mesh)
    state = jax.device_put(state, shardings)
    return jax.jit(trainer.iteration, in_shardings=(shardings, None)).lower(state, expert).compile().as_text()


def dot_shapes(hlo: str) -> dict:
    """`{"f32[32,64]": count, ...}`: output shapes of the dots of compiled HLO text."""
    return dict(sorted(Counter(re.findall(r"= (f32\[[0-9,]+\])\{[0-9,]*\} dot\(", hlo)).items()))


COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")


def collective_counts(hlo: str) -> dict:
    """`{"all-reduce": count, ...}`: the cross-device ops of compiled HLO text (`-start` forms counted once)."""
    return {op: len(re.findall(rf" {op}(?:-start)?\(", hlo)) for op in COLLECTIVES}


def moved_shapes(hlo: str) -> dict:
    """`{"all-gather": {"f32[10,64]": count, ...}, ...}`: the output shapes of the compiled HLO text's
    collectives other than all-reduce (all-reduces carry the means and gradient sums, whatever their size)."""
    shapes = {}
    for op in COLLECTIVES:
        if op == "all-reduce":
            continue
        found = re.findall(rf"= ([a-z0-9]+\[[0-9,]*\])(?:\{{[0-9,]*\}})? {op}(?:-start)?\(", hlo)
        found += [s for group in re.findall(rf"= \(([^)]*)\) {op}(?:-start)?\(", hlo)  # tuple-shaped forms
                  for s in re.findall(r"[a-z0-9]+\[[0-9,]*\]", group)]
        if found:
            shapes[op] = dict(sorted(Counter(found).items()))
    return shapes


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    devices = jax.device_count()
    rows = []
    for method, f in (("rl+lstm", 1.0), ("rl+lstm", 0.25), ("gail+simile", 1.0)):
        hlo = compiled_iteration(f, devices, method=method)
        rows.append({"method": method, "fisher_fraction": f, "devices": devices, "num_envs": 64, "rollout_length": 10,
                     "dot_output_shapes": dot_shapes(hlo), "collectives": collective_counts(hlo),
                     "moved_shapes": moved_shapes(hlo)})
    for r in rows:
        print(r["method"], r["fisher_fraction"], r["collectives"], r["moved_shapes"], r["dot_output_shapes"])
    out = args.out or f"benchmarks/results/sharded_shapes_{device_slug()}.json"
    print(f"wrote {write_results(out, rows)}")


if __name__ == "__main__":
    main()
