"""How often ant's episodes end early from its start height: Brax's (0.55) against ours (0.75).

    python benchmarks/ant_start.py --out benchmarks/results/ant_start_cpu.json

For each start height, `--envs` resets of the bare Brax MJX ant (reset noise +-0.1 on every joint
position, the torso height included) are stepped `--steps` steps under the zero action and under
uniform random actions in [-1, 1]. Each row gives the fraction of episodes that ended (Brax's
termination: torso height outside [0.2, 1.0]), split by whether the torso went above 1.0 or below
0.2, and the torso's highest point. The dynamics are MJX's, so any machine gives the same figures up
to float32 rounding.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import write_results  # noqa: E402
from simile_jax import envs  # noqa: E402


def episode_starts(start_height: float, num_envs: int, steps: int, seed: int) -> list[dict]:
    brax_env = envs.make("ant", start_height=start_height).task.brax_env
    state0 = jax.jit(jax.vmap(brax_env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_envs))

    @functools.partial(jax.jit, static_argnums=2)
    def heights(state, key, policy_is_random):
        def body(s, k):
            random = jax.random.uniform(k, (2, num_envs, brax_env.action_size), minval=-1.0, maxval=1.0)
            actions = jnp.where(policy_is_random, random[0], 0.0)
            s = jax.vmap(brax_env.step)(s, actions)
            return s, (s.pipeline_state.x.pos[:, 0, 2], s.done)
        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    rows = []
    for policy in ("zero", "uniform"):
        z, done = (np.asarray(x) for x in heights(state0, jax.random.PRNGKey(seed + 1), policy == "uniform"))
        ended = done.max(axis=0) > 0
        first = np.where(ended, done.argmax(axis=0) + 1, -1)
        # the torso height at the step each episode ended (Brax does not reset: later steps are junk)
        z_end = z[np.maximum(first - 1, 0), np.arange(num_envs)]
        rows.append({"start_height": start_height, "policy": policy, "envs": num_envs, "steps": steps,
                     "ended_fraction": float(ended.mean()),
                     "ended_above_1_fraction": float((ended & (z_end > 1.0)).mean()),
                     "ended_below_0.2_fraction": float((ended & (z_end < 0.2)).mean()),
                     "median_end_step": float(np.median(first[ended])) if ended.any() else None,
                     "start_height_range": [float(state0.pipeline_state.x.pos[:, 0, 2].min()),
                                            float(state0.pipeline_state.x.pos[:, 0, 2].max())],
                     "max_height_mean": float(np.where(np.arange(steps)[:, None] < np.where(ended, first, steps),
                                                       z, -np.inf).max(axis=0).mean())})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--heights", type=float, nargs="+", default=[0.55, 0.65, 0.75])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/ant_start_cpu.json")
    args = parser.parse_args()
    rows = [r for h in args.heights for r in episode_starts(h, args.envs, args.steps, args.seed)]
    print(write_results(args.out, rows))


if __name__ == "__main__":
    main()
