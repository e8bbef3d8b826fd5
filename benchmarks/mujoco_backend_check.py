"""The mujoco backend held to MJX in distribution: episode statistics of a fixed policy, an expert's score.

For each backend (``envs.make(task, backend=...)``):

- random policy: ``--envs`` envs from ``jax.random.key(seed)`` (a different seed per backend, so the
  samples are independent), uniformly random actions in [-1, 1], ``--steps`` steps of one jitted
  ``lax.scan``; every episode that ends in them is kept (its return and length: `EnvState.last_*`).
- expert (``--expert DIR``, e.g. ``simile_jax/assets/experts/hopper``): `rollout.evaluate` over
  ``--episodes`` fresh episodes of the task's time limit, sampled actions, as `simile-jax eval` does.

Each row holds the mean, std and count of the returns and lengths; ``welch_z`` is the difference of
the two backends' means over its standard error (|z| < 3: no difference the sample can show). The
mujoco backend's random-policy statistics are what `tests/test_envs_mujoco_c.py` holds it to.

    python benchmarks/mujoco_backend_check.py --task hopper --expert simile_jax/assets/experts/hopper

Writes ``benchmarks/results/mujoco_backend_check_<device>_<task>.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import device_slug, write_results  # noqa: E402
from simile_jax import envs, policy_io, rollout  # noqa: E402


def random_episodes(env, num_envs: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of every episode that ends within ``steps`` random-action steps of ``num_envs`` envs."""

    def run(key):
        key_reset, key_run = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))

        def body(carry, key_t):
            state = envs.step_batch(env, carry, jax.random.uniform(key_t, (num_envs, env.action_size), minval=-1,
                                                                   maxval=1))
            return state, (state.done, state.last_return, state.last_length)

        return jax.lax.scan(body, state, jax.random.split(key_run, steps))[1]

    done, ret, length = jax.device_get(jax.jit(run)(jax.random.key(seed)))
    ended = done > 0
    return ret[ended], length[ended]


def stats(x) -> dict:
    x = np.asarray(x, np.float64)
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)), "n": int(x.size)}


def welch_z(a: dict, b: dict) -> float:
    return (a["mean"] - b["mean"]) / float(np.sqrt(a["std"] ** 2 / a["n"] + b["std"] ** 2 / b["n"]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hopper", choices=envs.MJX_NAMES)
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--expert", default=None, help="a policy folder of the task (policy_io)")
    parser.add_argument("--episodes", type=int, default=100, help="expert episodes per backend")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    out = args.out or os.path.join("benchmarks", "results", f"mujoco_backend_check_{device_slug()}_{args.task}.json")

    rows, t_start = {}, time.perf_counter()
    for seed, backend in enumerate(envs.BACKENDS):
        env = envs.make(args.task, backend=backend)
        t0 = time.perf_counter()
        ret, length = random_episodes(env, args.envs, args.steps, seed)
        row = {"seed": seed, "random_return": stats(ret), "random_length": stats(length),
               "random_seconds": round(time.perf_counter() - t0, 1)}
        if args.expert:
            policy, params, obs_stats, _ = policy_io.load_policy(args.expert, task=args.task)
            t0 = time.perf_counter()
            fn = jax.jit(lambda p, s, k, env=env, policy=policy: rollout.evaluate(env, policy, p, s, k,
                                                                                  args.episodes))
            returns = np.asarray(fn(params, obs_stats, jax.random.key(100 + seed)))
            row.update(expert_return=stats(returns), expert_seconds=round(time.perf_counter() - t0, 1))
        rows[backend] = row
        print(backend, {k: v for k, v in row.items()}, flush=True)
    mjx, mujoco = rows["mjx"], rows["mujoco"]
    compare = {f"{what}_welch_z": round(welch_z(mujoco[what], mjx[what]), 2)
               for what in ("random_return", "random_length", "expert_return") if what in mjx}
    print(compare)
    write_results(out, rows, task=args.task, envs=args.envs, steps=args.steps, expert=args.expert,
                  episodes=args.episodes, compare=compare, elapsed_s=round(time.perf_counter() - t_start, 1),
                  note="the CPU was shared with other engineers' jobs; the seconds are not timings")
    print(f"-> {out}")


if __name__ == "__main__":
    main()
