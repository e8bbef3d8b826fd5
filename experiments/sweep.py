"""Sweep one traced hyperparameter of a method on a task: every (value, seed) pair in one program.

    python experiments/sweep.py --task acrobot --method gail+simile --param classifier_lr \
        --values 1e-3 3e-4 1e-4 --seeds 3 --out experiments/results/acrobot_sweep_classifier_lr

The float fields of `TrainConfig` (learning rates, KL bound, damping, discount, GAE lambda,
entropy and reward coefficients, the policy's initial log-std) are array leaves, so `vmap` runs
all values x seeds as one XLA program, in chunks of one evaluation block with a log line between
chunks. Everything else is the task's default (`methods.TASK_DEFAULTS`), as in `simile-jax
compare`, unless fixed for the whole sweep by `--set FIELD=VALUE` (static fields too, such as
`classifier_steps=1`); the MuJoCo tasks need `--demos FILE`. `--method rl` or `rl+lstm` sweeps
TRPO on the true reward (MLP or LSTM policy, no classifier; the demonstrations give only the
expert score that scores are normalised by), to tell a policy-side setting's effect apart from
imitation. Writes `sweep.json`: per value, the final true return and normalised score over
seeds, the iterations to 90% and 95% of the expert, and the evaluation curve; and `metrics.csv`:
the training metrics of every value, seed and iteration (as `simile-jax train` writes them, with a
`value` column).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from simile_jax import assets, configs, data, envs, methods, outputs, train  # noqa: E402

TRACED = ("gamma", "gae_lambda", "max_kl", "cg_damping", "entropy_coef", "value_lr", "classifier_lr",
          "classifier_weight_decay", "r_max", "init_log_std")


def _parse_fixed(parser, items: list[str]) -> dict:
    """`["classifier_steps=1", ...]` -> `{"classifier_steps": 1}`, each value of its field's type."""
    fields = {f.name: f for f in dataclasses.fields(train.TrainConfig)}
    fixed = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            parser.error(f"--set {item!r}: expected FIELD=VALUE with FIELD a TrainConfig field "
                         f"(one of {', '.join(sorted(fields))})")
        kind = type(fields[name].default)  # every field's default is an int, a float or a str
        try:
            fixed[name] = kind(text)
        except ValueError:
            parser.error(f"--set {item!r}: {text!r} is not a {kind.__name__}")
    return fixed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="acrobot", choices=envs.NAMES)
    parser.add_argument("--demos", type=Path, default=None,
                        help="demonstrations .npz (default: the shipped ones; required for the MuJoCo tasks)")
    parser.add_argument("--num-envs", type=int, default=None, help="envs per run (default: the task's)")
    parser.add_argument("--eval-every", type=int, default=None, help="iterations between evaluations")
    parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="other TrainConfig fields held fixed for the whole sweep, e.g. classifier_steps=1")
    parser.add_argument("--method", default="gail+simile",
                        choices=methods.SWITCHED_METHOD_NAMES,
                        help="a method of simile-jax train (gail+simile, irl, ...), or rl / rl+lstm: TRPO on the true "
                        "reward")
    parser.add_argument("--param", required=True, choices=TRACED)
    parser.add_argument("--values", nargs="+", type=float, required=True)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-iterations", type=int, default=None)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)

    if args.demos is None and args.task not in envs.CLASSIC_NAMES:
        parser.error(f"--demos FILE is needed for {args.task}: only the classic tasks ship demonstrations "
                     "(make them with `simile-jax demos`)")
    fixed = _parse_fixed(parser, args.set)
    own_flags = {"method": "--method", "num_iterations": "--num-iterations", "num_envs": "--num-envs",
                 "eval_every": "--eval-every", args.param: "--param/--values"}
    for name in sorted(set(fixed) & set(own_flags)):
        parser.error(f"--set {name}=...: {name} has its own option; use {own_flags[name]}")
    out = outputs.prepare_output(args.out, args.overwrite)
    env = envs.make(args.task)
    demos = data.load_demos(args.demos or assets.demos_path(args.task), task=env)
    train_demos, _ = data.train_test_split(demos)
    config = configs.config_for(args.task, args.method, env, demos, num_iterations=args.num_iterations,
                               num_envs=args.num_envs, eval_every=args.eval_every, **fixed)

    def trainer_for(value):
        return train.make_trainer(config.replace(**{args.param: value}), env)

    values = jnp.repeat(jnp.asarray(args.values, jnp.float32), args.seeds)  # [V*S]
    keys = jnp.tile(jax.random.split(jax.random.key(args.seed), args.seeds), len(args.values))  # seed i: same key
    init = jax.jit(jax.vmap(lambda k, v: trainer_for(v).init(k)))
    # the demonstrations (the same for every value: only float leaves are swept) an argument of the program
    expert = train.expert_data(train_demos, env)
    run = jax.jit(jax.vmap(lambda s, v, e: trainer_for(v).run(s, 1, e), in_axes=(0, 0, None)))
    state = init(keys, values)
    curves, iterations, train_chunks = [], [], []
    start = time.time()
    for _ in range(config.num_iterations // config.eval_every):
        state, metrics = run(state, values, expert)
        ev = jax.device_get(metrics["eval"])
        train_chunks.append(jax.device_get(metrics["train"]))
        curves.append(np.asarray(ev["eval/return_mean"])[:, -1])
        iterations.append(int(np.asarray(ev["eval/iteration"])[0, -1]))
        by_value = curves[-1].reshape(len(args.values), args.seeds).mean(axis=1)
        print(f"  iter {iterations[-1]:4d}/{config.num_iterations}  mean eval return per value "
              + "  ".join(f"{v:g}: {r:8.2f}" for v, r in zip(args.values, by_value, strict=True)) +
              f"  ({time.time() - start:6.1f} s)", flush=True)
    curve = np.stack(curves, axis=1).reshape(len(args.values), args.seeds, -1)  # [V, S, E]
    results = []
    for v, runs in zip(args.values, curve, strict=True):
        final = runs[:, -1]
        norm = np.asarray(train.normalized_score(final, config.expert_score, config.random_score))
        conv = {name: [int(i) for i in np.asarray(its)] for name, its in train.convergence(
            jnp.asarray(runs), jnp.asarray(iterations), config.expert_score, config.random_score).items()}
        results.append({"value": v, "final_return": {"mean": float(final.mean()), "std": float(final.std()),
                                                     "values": final.tolist()},
                        "normalized_score": {"mean": float(norm.mean()), "std": float(norm.std()),
                                             "values": norm.tolist()},
                        "convergence": conv, "eval_iterations": iterations, "eval_return": runs.tolist()})
    summary = {"task": args.task, "method": args.method, "param": args.param, "seeds": args.seeds,
               "expert_score": config.expert_score, "random_score": config.random_score,
               "std_is_over": "seeds (each seed's return is the mean of its eval_episodes episodes)",
               "wall_seconds": time.time() - start, "results": results,
               "config": configs.config_dict(config),
               "command": " ".join(["python3"] + sys.argv), "environment": outputs.environment_info()}
    (out / "sweep.json").write_text(json.dumps(summary, indent=2))
    train_metrics = {n: np.concatenate([c[n] for c in train_chunks], axis=1) for n in train_chunks[0]}
    outputs.write_train_csv(out / "metrics.csv", train_metrics,
                           {"value": np.repeat(args.values, args.seeds).tolist(),
                            "seed": list(range(args.seeds)) * len(args.values)})
    for r in results:
        print(f"{args.param}={r['value']:g}: final {r['final_return']['mean']:.2f} +- {r['final_return']['std']:.2f}, "
              f"normalised {r['normalized_score']['mean']:.3f}")


if __name__ == "__main__":
    main()
