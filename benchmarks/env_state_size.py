"""How many bytes the env states of a batch take: what a checkpoint of a run holds for its envs.

    python benchmarks/env_state_size.py --tasks hopper humanoid --num-envs 12288

With `--method M` each row also gives the bytes of a checkpoint of `M` without the rollout state
(`--checkpoint-without-envs`): every other leaf of the vmapped `TrainState` of `--seeds` seeds at
`--num-envs / --seeds` envs each (the networks, their optimiser states, the normaliser, keys).

`jax.eval_shape` of the vmapped `env.reset`, so nothing is compiled or run and any machine gives the
same figures. 12,288 is the MuJoCo grid's 3 seeds x 4,096 envs (`experiments/table1.toml`); the
device tool returns at most 16 MiB a file from the GPU machine (`benchmarks/NOTES.md`).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.common import device_slug, write_results  # noqa: E402
from simile_jax import envs, methods, train  # noqa: E402


def tree_bytes(tree) -> int:
    """Bytes of the leaves of `tree` (arrays or `jax.ShapeDtypeStruct`s)."""
    return sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(tree))


def state_bytes(task: str, num_envs: int) -> int:
    """Bytes of the env states of `num_envs` envs of `task`, as `jax.vmap(env.reset)` makes them."""
    env = envs.make(task)
    keys = jax.ShapeDtypeStruct((num_envs, 2), jnp.uint32)
    return tree_bytes(jax.eval_shape(jax.vmap(env.reset), keys))


def learned_state_bytes(task: str, method: str, seeds: int, envs_per_seed: int, rollout_length: int = 50) -> int:
    """Bytes of the vmapped `TrainState` of `method` on `task` without its rollout state: what a
    checkpoint without env states holds (its metrics aside); the demonstrations are no part of it.
    `rollout_length` sets the AdaBoost fusion's per-step weights."""
    env = envs.make(task)
    config = train.TrainConfig(num_envs=envs_per_seed, rollout_length=rollout_length,
                               **methods.method_switches(method))
    trainer = train.make_trainer(config, env)
    keys = jax.random.split(jax.random.key(0), seeds)
    return tree_bytes(jax.eval_shape(jax.vmap(trainer.init), keys).replace(rollout_state=None))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["hopper", "humanoid"], choices=envs.NAMES)
    parser.add_argument("--num-envs", type=int, default=12288)
    parser.add_argument("--method", default=None, choices=methods.SWITCHED_METHOD_NAMES,
                        help="also the bytes of this method's checkpoint without env states")
    parser.add_argument("--seeds", type=int, default=3, help="with --method: seeds sharing --num-envs")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    rows = []
    for task in args.tasks:
        nbytes = state_bytes(task, args.num_envs)
        row = {"task": task, "num_envs": args.num_envs, "bytes": nbytes, "mib": round(nbytes / 2**20, 1)}
        line = f"{task:12s} {args.num_envs} envs: {nbytes / 2**20:8.1f} MiB"
        if args.method:
            learned = learned_state_bytes(task, args.method, args.seeds, args.num_envs // args.seeds)
            row.update(method=args.method, seeds=args.seeds, checkpoint_without_envs_bytes=learned,
                       checkpoint_without_envs_mib=round(learned / 2**20, 2))
            line += f"; {args.method}, {args.seeds} seeds, without env states: {learned / 2**20:6.2f} MiB"
        rows.append(row)
        print(line, flush=True)
    out = args.out or os.path.join(os.path.dirname(__file__), "results", f"env_state_size_{device_slug()}.json")
    print("wrote", write_results(out, rows))


if __name__ == "__main__":
    main()
