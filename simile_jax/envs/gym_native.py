"""gymnasium's own environments: record demonstrations in one (`from_gymnasium`, also
`simile_jax.data.from_gymnasium`), or measure a saved policy's true return in one (`evaluate_in_gymnasium`,
what `simile-jax eval --env gymnasium:ENV_ID` runs).

The other direction, a gymnasium view of one of our environments, is `gym_adapter.to_gymnasium`.
gymnasium is imported when these functions are called, not with this module.
"""

from __future__ import annotations

import json
import warnings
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


def evaluate_in_gymnasium(policy, params, obs_stats, meta: dict, env_id: str, episodes: int, seed: int,
                          max_steps=None, deterministic=False, gym_kwargs=None, configure=None):
    """True returns of the policy in gymnasium's own environment `env_id` (numpy loop); `meta` is the
    policy's policy.json (its observation and action sizes must match the env's spaces). `gym_kwargs`
    go to `gymnasium.make`; `configure(env)`, if given, is called with the made env before its first
    reset and returns the env to evaluate in: the same one (e.g. its `env.unwrapped.model.opt` changed)
    or a wrapper of it. ValueError (one line) if gymnasium
    cannot make the env, or its spaces are not the policy's."""
    import gymnasium
    import jax
    import jax.numpy as jnp

    from simile_jax import normalizer

    kwargs = dict(gym_kwargs or {})
    if max_steps:
        kwargs["max_episode_steps"] = max_steps
    # gymnasium warns before it refuses an old version (Hopper-v0): held back so that a refusal stays
    # one line, shown when the env is made.
    with warnings.catch_warnings(record=True) as held:
        try:
            genv = gymnasium.make(env_id, **kwargs)
        except (gymnasium.error.DependencyNotInstalled, ImportError) as err:
            # gymnasium's MuJoCo tasks import imageio (for rendering) at once: without it, a ModuleNotFoundError
            raise ValueError(f"gymnasium:{env_id} needs packages that are not installed ({err}); "
                             f"install them with `pip install 'simile-jax[gymnasium-mujoco]'`") from None
        except gymnasium.error.Error as err:
            raise ValueError(f"gymnasium cannot make {env_id!r}: {err}") from None
        except TypeError as err:  # a keyword the env does not take
            raise ValueError(f"gymnasium cannot make {env_id!r} with --gym-kwargs {json.dumps(gym_kwargs)}: "
                             f"{err}") from None
    for w in held:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    if configure is not None:
        genv = configure(genv)
    obs_size, action_size, discrete = meta["observation_size"], meta["action_size"], policy.distribution.discrete
    space = genv.action_space
    if discrete:
        act_ok = isinstance(space, gymnasium.spaces.Discrete) and space.n == action_size
    else:
        act_ok = isinstance(space, gymnasium.spaces.Box) and space.shape == (action_size,)
    if genv.observation_space.shape != (obs_size,) or not act_ok:
        genv.close()
        raise ValueError(f"the policy sees {obs_size} observations and has {action_size} "
                         f"{'discrete' if discrete else 'continuous'} actions; gymnasium:{env_id} has observations "
                         f"of shape {genv.observation_space.shape} and actions {space}")
    step = jax.jit(policy.step)
    key = jax.random.key(seed)
    returns = []
    for episode in range(episodes):
        obs, _ = genv.reset(seed=seed + episode)
        carry = policy.initial_carry(1)
        prev = jnp.zeros((1,), jnp.int32) if discrete else jnp.zeros((1,) + genv.action_space.shape, jnp.float32)
        reset = jnp.ones((1,))
        total, finished = 0.0, False
        while not finished:
            key, key_act = jax.random.split(key)
            x = normalizer.normalize(obs_stats, jnp.asarray(obs, jnp.float32)[None])
            carry, dist_params = step(params, carry, x, prev, reset)
            action = policy.distribution.mode(dist_params) if deterministic else \
                policy.distribution.sample(key_act, dist_params)
            act = int(action[0]) if discrete else np.clip(np.asarray(action[0]), -1, 1)
            obs, reward, terminated, truncated, _ = genv.step(act)
            total += float(reward)
            finished = terminated or truncated
            prev, reset = action, jnp.zeros((1,))
        returns.append(total)
    return np.asarray(returns)
