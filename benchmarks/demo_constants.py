"""What closing over the demonstrations costs: compile time and program size against K.

    python benchmarks/demo_constants.py                       # cartpole gail, K = 10, 1,000, 40,000
    python benchmarks/demo_constants.py --methods gail gail+simile --tiles 1 100 --out ...

The shipped K = 10 demonstrations of `--task` are tiled `--tiles` times (K = 10 x tile; their
content does not change the cost). For each K and method, the program `runner.run_training` runs,
one chunk of seeds vmapped (`trainer.run` of one evaluation block), is built twice:

- `constant`: `lambda s: trainer.run(s, 1, expert)`, the demonstrations closed over, so XLA
  embeds them in the program as constants (what every program did before the `expert` argument
  existed);
- `argument`: `trainer.run(state, 1, expert)`, the demonstrations an argument of the program
  (what `runner.run_training` and the other benchmarks do).

Each row gives the demonstrations' size in MB (the classifier's copy, `train.expert_data`), the
seconds to trace and lower, to compile, the sizes in MB of the lowered StableHLO text and of the
serialised executable (what a persistent compilation cache stores), the median seconds
of a call after a warm-up, and the largest difference between the two programs' outputs (0 when
they agree bitwise). The persistent compilation cache is off, so every compile is a cold one.

Writes benchmarks/results/demo_constants_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax.experimental import serialize_executable  # noqa: E402

from benchmarks.common import command_line, device_slug, median_seconds, write_results  # noqa: E402
from simile_jax import assets, configs, data, envs, train  # noqa: E402


def measure(trainer, state, expert, mode: str, repeats: int) -> tuple[dict, object]:
    """Builds, compiles and times one chunk's program in `mode`; returns the row and its output."""
    if mode == "constant":
        fn, args = jax.vmap(lambda s: trainer.run(s, 1, expert)), (state,)
    else:
        fn, args = jax.vmap(lambda s, e: trainer.run(s, 1, e), in_axes=(0, None)), (state, expert)
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    lower_s = time.perf_counter() - t0
    hlo_mb = len(lowered.as_text()) / 1e6
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    executable_mb = len(serialize_executable.serialize(compiled)[0]) / 1e6  # as a compilation cache stores it
    out = jax.block_until_ready(compiled(*args))  # warm-up
    call_s, _ = median_seconds(lambda: jax.block_until_ready(compiled(*args)), repeats)
    return {"mode": mode, "lower_seconds": lower_s, "compile_seconds": compile_s, "hlo_text_mb": hlo_mb,
            "executable_mb": executable_mb, "call_seconds": call_s}, out


def max_difference(a, b) -> float:
    """The largest absolute difference over the numeric leaves of two pytrees (keys skipped)."""
    diffs = [float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0))
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
             if not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)]
    return max(diffs, default=0.0)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="cartpole")
    parser.add_argument("--methods", nargs="+", default=["gail"])
    parser.add_argument("--tiles", type=int, nargs="+", default=[1, 100, 4000])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--rollout-length", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)

    env = envs.make(args.task)
    shipped = data.load_demos(assets.demos_path(args.task), task=args.task)
    keys = jax.random.split(jax.random.key(0), args.seeds)
    rows = []
    for method in args.methods:
        for tile in args.tiles:
            demos = shipped.take(np.tile(np.arange(shipped.num_trajectories), tile))  # K x tile
            config = configs.config_for(args.task, method, env, demos, num_envs=args.num_envs,
                                       rollout_length=args.rollout_length, eval_every=1, num_iterations=1,
                                       eval_episodes=4)
            trainer, expert = train.make_trainer(config, env), train.expert_data(demos, env)
            state = jax.jit(jax.vmap(trainer.init))(keys)
            demo_mb = sum(x.nbytes for x in jax.tree.leaves(expert)) / 1e6
            outputs = {}
            for mode in ("constant", "argument"):
                row, outputs[mode] = measure(trainer, state, expert, mode, args.repeats)
                row.update(task=args.task, method=method, trajectories=demos.num_trajectories,
                           demo_mb=round(demo_mb, 3))
                rows.append(row)
                print(f"{method:12s} K={demos.num_trajectories:6d} ({demo_mb:8.2f} MB) {mode:8s}  lower "
                      f"{row['lower_seconds']:6.2f} s  compile {row['compile_seconds']:6.2f} s  HLO "
                      f"{row['hlo_text_mb']:8.2f} MB  executable {row['executable_mb']:8.2f} MB  "
                      f"call {row['call_seconds'] * 1e3:7.1f} ms", flush=True)
            rows[-1]["max_output_difference"] = rows[-2]["max_output_difference"] = max_difference(
                outputs["constant"], outputs["argument"])
    out = args.out or os.path.join(os.path.dirname(__file__), "results", f"demo_constants_{device_slug()}.json")
    write_results(out, rows, config={"task": args.task, "seeds": args.seeds, "num_envs": args.num_envs,
                                     "rollout_length": args.rollout_length, "chunk": "one evaluation block of "
                                     "1 iteration, vmapped over seeds"})
    print(f"wrote {out} ({command_line()})")


if __name__ == "__main__":
    main()
