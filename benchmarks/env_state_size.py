"""How many bytes the env states of a batch take: what a checkpoint of a run holds for its envs.

    python benchmarks/env_state_size.py --tasks hopper humanoid --num-envs 12288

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
from simile_jax import envs  # noqa: E402


def state_bytes(task: str, num_envs: int) -> int:
    """Bytes of the env states of `num_envs` envs of `task`, as `jax.vmap(env.reset)` makes them."""
    env = envs.make(task)
    keys = jax.ShapeDtypeStruct((num_envs, 2), jnp.uint32)
    states = jax.eval_shape(jax.vmap(env.reset), keys)
    return sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(states))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["hopper", "humanoid"], choices=envs.NAMES)
    parser.add_argument("--num-envs", type=int, default=12288)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    rows = []
    for task in args.tasks:
        nbytes = state_bytes(task, args.num_envs)
        rows.append({"task": task, "num_envs": args.num_envs, "bytes": nbytes, "mib": round(nbytes / 2**20, 1)})
        print(f"{task:12s} {args.num_envs} envs: {nbytes / 2**20:8.1f} MiB", flush=True)
    out = args.out or os.path.join(os.path.dirname(__file__), "results", f"env_state_size_{device_slug()}.json")
    print("wrote", write_results(out, rows))


if __name__ == "__main__":
    main()
