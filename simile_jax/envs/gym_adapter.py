"""A `gymnasium.Env` over one of our environments (numpy in and out, gymnasium semantics).

The adapter keeps one unbatched `EnvState` and calls jitted ``env.reset`` / ``env.step``. At the end
of an episode it returns the terminal observation (our ``final_obs``) with ``terminated`` /
``truncated`` from our ``done`` / ``truncation``, and expects ``reset()`` next, as gymnasium does:
our env's built-in auto-reset stays hidden (a ``step`` after the end silently continues in the
fresh episode our env has already started).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from simile_jax.envs.base import Env

__all__ = ["JaxToGymnasium", "to_gymnasium"]


class JaxToGymnasium(gymnasium.Env):
    """gymnasium view of an `Env`.

    observation_space: ``Box(-inf, inf, (observation_size,), float32)``; action_space:
    ``Discrete(action_size)`` or ``Box(-1, 1, (action_size,), float32)``. ``step`` returns
    ``(obs float32 [observation_size], reward float, terminated bool, truncated bool, info {})``.
    Seeding: ``reset(seed=s)`` reseeds ``np_random``; every reset draws the jax key from it.

    Args:
      env: our environment.
      seed: seed used by the first ``reset()`` that is given none.
      compiler_options: passed to ``jax.jit`` for reset and step (e.g. cheaper XLA CPU settings).
    """

    metadata = {"render_modes": []}

    def __init__(self, env: Env, seed: int | None = None, compiler_options: dict[str, Any] | None = None):
        self.env = env
        self.render_mode = None
        self.observation_space = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
        if env.discrete:
            self.action_space = spaces.Discrete(env.action_size)
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
        self._reset_fn = jax.jit(env.reset, compiler_options=compiler_options)
        self._step_fn = jax.jit(env.step, compiler_options=compiler_options)
        self._state = None
        self._initial_seed = seed

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None and self._initial_seed is not None:
            seed, self._initial_seed = self._initial_seed, None
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        self._state = self._reset_fn(key)
        return np.array(self._state.obs, dtype=np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self.env.discrete:
            action = np.asarray(action, dtype=np.int32).reshape(())
        else:
            action = np.asarray(action, dtype=np.float32).reshape(self.env.action_size)
        self._state = self._step_fn(self._state, action)
        s = self._state
        final_obs, reward, done, truncation = jax.device_get((s.final_obs, s.reward, s.done, s.truncation))
        truncated = bool(truncation > 0.5)
        terminated = bool(done > 0.5) and not truncated
        return np.array(final_obs, dtype=np.float32), float(reward), terminated, truncated, {}

    def close(self):
        self._state = None


def to_gymnasium(env: Env, seed: int | None = None) -> JaxToGymnasium:
    """Wraps ``env`` (from `simile_jax.envs.make`) as a `gymnasium.Env`.

    Args:
      env: our environment.
      seed: seed used by the first ``reset()`` that is given none.
    """
    return JaxToGymnasium(env, seed=seed)
