"""Why a shipped MuJoCo expert scores differently in gymnasium's own env: the same policy in the env as
gymnasium ships it and with its MuJoCo solver options set to ours.

    python benchmarks/gym_physics_check.py --out benchmarks/results/gym_physics_check_cpu.json

Our MuJoCo tasks are Brax's: the same XML models as gymnasium's v4 envs, stepped with the Euler
integrator and 4 constraint-solver iterations (`simile_jax.envs.mujoco_c.c_model`), where gymnasium's
Hopper and Walker2d integrate with RK4 and 100 iterations. Walker2d-v5 also changed the model: its
right foot's friction is 1.9, as the left one's (0.9 in v4 and in ours). And Brax's observation
reads the torso's height from the body positions MuJoCo leaves after a step, which are those at the
start of its last physics substep (`data.xpos`), where gymnasium's reads the height joint now
(`qpos[1]`); with `"height": "brax"` the gymnasium env's observation reads it as Brax does.
Each row: one expert (`simile_jax/assets/experts/TASK`, sampled actions, as `simile-jax eval`) in one
gymnasium env, as shipped or with `integrator` and `iterations` copied from our model (`"solver":
"ours"`), over `--episodes` episodes from seeds 0, 1, ..., with the episodes that ended before the
time limit; and the foot frictions of each model (`gym_id` null: ours).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import write_results  # noqa: E402
from simile_jax import policy_io  # noqa: E402
from simile_jax.envs import gym_native, mujoco_c  # noqa: E402

GYM_IDS = {"hopper": ["Hopper-v5"], "walker2d": ["Walker2d-v5", "Walker2d-v4"]}
SOLVER_FIELDS = ("integrator", "iterations")


def _foot_frictions(model) -> dict[str, float]:
    names = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(model.ngeom))
    return {n: float(model.geom_friction[i, 0]) for i, n in enumerate(names) if n and "foot" in n}


class BraxHeight(gymnasium.ObservationWrapper):
    """The torso's height in the observation (its first entry) as Brax reads it: `data.xpos` of the torso."""

    def observation(self, obs):
        obs = np.array(obs)
        obs[0] = self.unwrapped.data.xpos[1][2]
        return obs


class EpisodeLengths(gymnasium.Wrapper):
    """Counts the steps of each episode (`lengths`)."""

    def __init__(self, env):
        super().__init__(env)
        self.lengths = []

    def reset(self, **kwargs):
        self.lengths.append(0)
        return self.env.reset(**kwargs)

    def step(self, action):
        self.lengths[-1] += 1
        return self.env.step(action)


def check(task: str, gym_id: str, episodes: int, our_model) -> list[dict]:
    policy, params, stats, meta = policy_io.load_policy(f"simile_jax/assets/experts/{task}", task)
    rows = []
    for solver, height in (("gymnasium", "gymnasium"), ("ours", "gymnasium"), ("ours", "brax")):
        seen = {}

        def configure(env, solver=solver, height=height, seen=seen):
            opt = env.unwrapped.model.opt
            if solver == "ours":
                for field in SOLVER_FIELDS:
                    setattr(opt, field, getattr(our_model.opt, field))
            seen.update({f: int(getattr(opt, f)) for f in SOLVER_FIELDS},
                        foot_friction=_foot_frictions(env.unwrapped.model))
            seen["env"] = EpisodeLengths(BraxHeight(env) if height == "brax" else env)
            return seen["env"]

        start = time.time()
        returns = gym_native.evaluate_in_gymnasium(policy, params, stats, meta, gym_id, episodes, 0,
                                                   configure=configure)
        lengths = seen.pop("env").lengths
        rows.append({"task": task, "gym_id": gym_id, "solver": solver, "height": height, **seen,
                     "episodes": episodes, "return_mean": float(returns.mean()), "return_std": float(returns.std()),
                     "ended_early": sum(n < 1000 for n in lengths), "seconds": time.time() - start})
        print(rows[-1], flush=True)
    return rows


def ours(task: str, model) -> dict:
    """Our model's solver options and foot frictions (`model`: the C backend's, MJX's twin)."""
    return {"task": task, "gym_id": None, "solver": "ours", **{f: int(getattr(model.opt, f)) for f in SOLVER_FIELDS},
            "foot_friction": _foot_frictions(model)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(GYM_IDS), choices=list(GYM_IDS))
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", default="benchmarks/results/gym_physics_check_cpu.json")
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        model = mujoco_c.make_task(task).physics.model
        rows.append(ours(task, model))
        rows += [row for gym_id in GYM_IDS[task] for row in check(task, gym_id, args.episodes, model)]
    print(write_results(args.out, rows))


if __name__ == "__main__":
    main()
