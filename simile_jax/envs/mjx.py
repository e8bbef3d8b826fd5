"""MuJoCo locomotion tasks through Brax's environments on the MJX backend.

``brax.envs.get_environment(brax_name, backend="mjx", **kwargs)`` gives the bare dynamics; `MJXTask`
adapts it to the `simile_jax.envs.base.Task` protocol (core = Brax ``State``) and `make` wraps it in
our own `simile_jax.envs.base.Env` (time limit, auto-reset, episode tracking; Brax's training
wrappers are not used). Brax is imported only when an MJX task is made.

Rewards, terminations and observations are Brax's (``terminate_when_unhealthy`` etc. as in each
Brax class; they differ from Gym's MuJoCo v4/v5 tasks). Actions are float32 ``[action_size]`` in
[-1, 1] (Brax's actuator ranges).
"""

from __future__ import annotations

import functools
import inspect
import warnings
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["MJXTask", "BRAX_NAMES", "make_task", "override_names"]

# our name -> Brax registry name (brax.envs._envs)
BRAX_NAMES = {
    "ant": "ant",
    "halfcheetah": "halfcheetah",
    "hopper": "hopper",
    "humanoid": "humanoid",
    "walker2d": "walker2d",
}

# Overrides of our own that change the Brax ``System`` after construction (e.g. a later
# ``torso_mass_scale=1.5`` for shifted-dynamics experiments). Each entry maps an override name to
# ``fn(sys, value) -> sys``; `_apply_system_overrides` applies them. None yet.
SYSTEM_OVERRIDES: dict[str, Any] = {}


def _brax_env_class(name: str):
    from brax import envs as brax_envs

    return brax_envs._envs[BRAX_NAMES[name]]


def _constructor_params(cls) -> tuple[str, ...]:
    """Keyword arguments Brax's env class accepts: its own and those of ``PipelineEnv.__init__``."""
    from brax.envs.base import PipelineEnv

    names: list[str] = []
    for fn in (cls.__init__, PipelineEnv.__init__):
        for p in inspect.signature(fn).parameters.values():
            if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL) or p.name in ("self", "sys"):
                continue
            if p.name not in names:
                names.append(p.name)
    return tuple(names)


def override_names(name: str) -> tuple[str, ...]:
    """Overrides `make` accepts for MJX task ``name`` (besides ``episode_length``)."""
    return _constructor_params(_brax_env_class(name)) + tuple(SYSTEM_OVERRIDES)


def _apply_system_overrides(brax_env, overrides: dict[str, Any]):
    sys = brax_env.sys
    for key, value in overrides.items():
        sys = SYSTEM_OVERRIDES[key](sys, value)
    if overrides:
        brax_env.sys = sys
    return brax_env


class MJXTask:
    """A Brax environment as a bare `Task`: ``core`` is the Brax ``State``.

    Attributes:
      name: our task name.
      brax_env: the Brax ``PipelineEnv`` (``backend="mjx"`` unless overridden).
      discrete: False.
      action_size: actuator count.
      observation_size: length of Brax's observation (found by abstract evaluation of ``reset`` on
        first use; no compilation).
    """

    discrete = False

    def __init__(self, name: str, brax_env):
        self.name = name
        self.brax_env = brax_env
        self.action_size = int(brax_env.action_size)

    @functools.cached_property
    def observation_size(self) -> int:
        shape = jax.eval_shape(self.brax_env.reset, jax.random.PRNGKey(0)).obs.shape
        return int(shape[-1])

    def reset(self, key: jax.Array):
        """``key -> (brax State, obs [observation_size] float32)``."""
        core = self.brax_env.reset(key)
        return core, core.obs

    def step(self, core, action: jax.Array):
        """``(brax State, action [action_size]) -> (brax State, obs, reward [], terminated [])``."""
        # Brax updates ``state.metrics`` in place; hand it copies so that the caller's state is kept.
        core = core.replace(metrics=dict(core.metrics), info=dict(core.info))
        core = self.brax_env.step(core, jnp.asarray(action, dtype=jnp.float32))
        return core, core.obs, core.reward, core.done > 0.5


def make_task(name: str, **overrides) -> MJXTask:
    """Builds the Brax env for our task ``name`` with ``overrides`` (validated by the caller)."""
    cls = _brax_env_class(name)
    system = {k: overrides.pop(k) for k in list(overrides) if k in SYSTEM_OVERRIDES}
    kwargs = {"backend": "mjx", **overrides}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Brax System, piplines and environments")
            brax_env = cls(**kwargs)
    except Exception as e:  # Brax raises TypeError / ValueError / AssertionError on bad values
        raise ValueError(f"brax {cls.__name__} rejected the overrides {overrides}: {e!r}") from e
    brax_env = _apply_system_overrides(brax_env, system)
    return MJXTask(name, brax_env)
