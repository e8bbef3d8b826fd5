"""Evaluation on shifted dynamics: a run's final policies, and an expert, on `envs.make(task, **overrides)`.

`reproduce`'s `shifted` grid key and `runner.train_imitation(shifts=...)` use it (docs/tasks.md).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from simile_jax import assets, envs, networks, policy_io, rollout, train
from simile_jax.outputs import summary_stats


def shift_label(overrides: dict) -> str:
    """`{"link_mass_2": 2.0}` -> `"link_mass_2=2.0"`: the key of a shifted evaluation in a summary."""
    return ",".join(f"{k}={v}" for k, v in sorted(overrides.items()))


_EXPERT_SCORES: dict[tuple, float | None] = {}  # every method of a grid scores the same expert on a shift


def expert_score_on(task: str, overrides: dict, episodes: int = 50, seed: int = 0,
                    expert_dir: str | Path | None = None, backend: str | None = None) -> float | None:
    """Mean true return of an expert of `task`'s full-state task on `make(task, **overrides)`: the one in
    `expert_dir` if it holds one, else the shipped one; None when there is neither (MuJoCo without
    `expert_dir`). `backend`: `envs.make`'s. Computed once per process for each set of arguments."""
    key = (task, shift_label(overrides), episodes, seed, str(expert_dir), backend)
    if key not in _EXPERT_SCORES:
        _EXPERT_SCORES[key] = _expert_score_on(task, overrides, episodes, seed, expert_dir, backend)
    return _EXPERT_SCORES[key]


def _expert_score_on(task, overrides, episodes, seed, expert_dir, backend):
    env = envs.full_env(envs.make(task, backend=backend, **overrides))
    path = Path(expert_dir) if expert_dir and (Path(expert_dir) / "policy.json").exists() else None
    path = path or assets.expert_path(env.name)
    if not (path / "policy.json").exists():
        return None
    policy, params, stats, _ = policy_io.load_policy(path, task=env.name)
    returns = jax.jit(lambda k: rollout.evaluate(env, policy, params, stats, k, episodes))(jax.random.key(seed))
    return float(np.mean(np.asarray(returns)))


def evaluate_shifted(task: str, config: train.TrainConfig, state, shifts, episodes: int = 50, seed: int = 0,
                     log=print, expert_dir=None, backend: str | None = None) -> dict:
    """True returns of the final policies of a run (`state` with leading axis [S]) on shifted dynamics.

    `shifts`: a list of override dicts of `envs.make(task, **overrides)` (docs/tasks.md), e.g.
    `[{"link_mass_2": 2.0}]`; `backend`: the physics of a MuJoCo task (`envs.make`). Returns `{label:
    {"overrides", "return" (stats over seeds of each seed's mean over `episodes` episodes), "expert_score"
    (`expert_score_on` the same shift, or None), "normalized_score" (against that expert and the
    unshifted random score, or None)}}`.
    """
    out = {}
    for overrides in shifts:
        env = envs.make(task, backend=backend, **overrides)
        policy = networks.make_policy(config.policy, env.observation_size, env.action_size, env.discrete,
                                      config.hidden_size, prev_action=config.policy_prev_action)
        keys = jax.random.split(jax.random.key(seed), state.iteration.shape[0])
        evaluate = jax.vmap(lambda s, k: rollout.evaluate(env, policy, s.policy_params, s.obs_stats, k, episodes))
        per_seed = np.asarray(jax.jit(evaluate)(state, keys)).mean(axis=1)
        expert_score = expert_score_on(task, overrides, seed=seed, expert_dir=expert_dir, backend=backend)
        label = shift_label(overrides)
        normalized = (None if expert_score is None else
                      summary_stats(train.normalized_score(per_seed, expert_score, config.random_score)))
        out[label] = {"overrides": dict(overrides), "return": summary_stats(per_seed), "expert_score": expert_score,
                      "normalized_score": normalized, "episodes": episodes}
        log(f"  shifted {label}: return {per_seed.mean():.2f} +- {per_seed.std():.2f} over seeds"
            + ("" if expert_score is None else f" (expert {expert_score:.2f})"))
    return out

