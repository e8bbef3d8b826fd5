"""gymnasium's own environments: record demonstrations in one (`from_gymnasium`, also
`simile_jax.data.from_gymnasium`).

The other direction, a gymnasium view of one of our environments, is `gym_adapter.to_gymnasium`.
gymnasium is imported when `from_gymnasium` is called, not with this module.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from simile_jax import data


def from_gymnasium(
    env_id_or_env: Any,
    policy_fn: Callable[[np.ndarray], Any],
    num_trajectories: int,
    seed: int = 0,
    max_steps: int | None = None,
    task: str | None = None,
) -> data.Demos:
    """Record demonstrations of `policy_fn` in a gymnasium environment.

    The first episode is reset with `seed`, the following ones continue the environment's random
    stream, so the same call gives the same demonstrations. Each episode runs until `terminated` or
    `truncated`, or for `max_steps` steps.

    Args:
      env_id_or_env: a gymnasium id (the environment is made and closed here) or an environment
        (left open). Observation space: a `Box` (flattened to a vector); action space: `Discrete`
        with `start == 0` (discrete) or a 1-D `Box` (continuous).
      policy_fn: `obs [observation_size] float -> action` (an int, or [action_size] floats). The
        action is recorded as returned (before any clipping by the environment).
      num_trajectories: K >= 1.
      seed: seed of the first `reset`, recorded in the metadata.
      max_steps: cap on steps per episode; the metadata `episode_length` is the smaller of it and
        the environment's time limit. Required when the environment has no time limit.
      task: task name for the metadata; default the gymnasium id.

    Returns:
      validated `Demos`; `expert_score_*` is the mean/std of the recorded returns.
    """
    import gymnasium as gym

    from simile_jax.data.demos import demos_from_arrays

    if num_trajectories < 1:
        raise ValueError(f"from_gymnasium: num_trajectories must be >= 1, found {num_trajectories}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"from_gymnasium: max_steps must be >= 1 (or None), found {max_steps}")
    owns_env = isinstance(env_id_or_env, str)
    env = gym.make(env_id_or_env) if owns_env else env_id_or_env
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"from_gymnasium: observation space must be a Box, found {obs_space}")
        obs_size = int(np.prod(obs_space.shape))
        if isinstance(act_space, gym.spaces.Discrete):
            if int(act_space.start) != 0:
                raise ValueError(f"from_gymnasium: Discrete action spaces must start at 0, found {act_space}")
            discrete, action_size = True, int(act_space.n)
        elif isinstance(act_space, gym.spaces.Box) and len(act_space.shape) == 1:
            discrete, action_size = False, int(act_space.shape[0])
        else:
            raise ValueError(f"from_gymnasium: action space must be Discrete or a 1-D Box, found {act_space}")
        spec = getattr(env, "spec", None)
        time_limit = getattr(spec, "max_episode_steps", None)
        limits = [int(x) for x in (time_limit, max_steps) if x is not None]
        if not limits:
            raise ValueError(
                "from_gymnasium: the environment has no time limit; pass max_steps to bound episodes"
            )
        episode_length = min(limits)
        env_id = getattr(spec, "id", None) or type(env.unwrapped).__name__

        obs_list, act_list, rew_list = [], [], []
        for k in range(num_trajectories):
            obs, _ = env.reset(seed=seed) if k == 0 else env.reset()
            ep_obs, ep_act, ep_rew = [], [], []
            for _ in range(episode_length):
                obs_vec = np.asarray(obs, dtype=np.float64).reshape(obs_size)
                action = _check_policy_action(policy_fn(obs_vec.copy()), discrete, action_size)
                env_action = int(action) if discrete else action.astype(act_space.dtype)
                obs, reward, terminated, truncated, _ = env.step(env_action)
                ep_obs.append(obs_vec)
                ep_act.append(action)
                ep_rew.append(float(reward))
                if terminated or truncated:
                    break
            obs_list.append(np.stack(ep_obs))
            act_list.append(np.array(ep_act, dtype=np.int64 if discrete else np.float64))
            rew_list.append(np.array(ep_rew))
    finally:
        if owns_env:
            env.close()

    metadata = {
        "task": task or env_id,
        "episode_length": episode_length,
        "action_size": action_size,
        "discrete": discrete,
        "seed": int(seed),
        "source": "gymnasium",
        "gymnasium_id": env_id,
    }
    return demos_from_arrays(obs_list, act_list, rew_list, metadata, max_length=None)


def _check_policy_action(action: Any, discrete: bool, action_size: int) -> Any:
    a = np.asarray(action)
    if discrete:
        if a.size != 1 or a.dtype.kind not in "iu":
            raise ValueError(
                f"from_gymnasium: policy_fn must return one integer action for a Discrete({action_size}) "
                f"space; it returned {action!r} (dtype {a.dtype}, shape {a.shape})"
            )
        value = int(a.reshape(()))
        if not 0 <= value < action_size:
            raise ValueError(f"from_gymnasium: policy_fn returned action {value}, outside [0, {action_size})")
        return value
    if a.size != action_size or a.dtype.kind not in "iuf":
        raise ValueError(
            f"from_gymnasium: policy_fn must return {action_size} floats for this Box action space; "
            f"it returned {action!r} (dtype {a.dtype}, shape {a.shape})"
        )
    a = a.astype(np.float64).reshape(action_size)
    if not np.isfinite(a).all():
        raise ValueError(f"from_gymnasium: policy_fn returned a non-finite action {a}")
    return a
