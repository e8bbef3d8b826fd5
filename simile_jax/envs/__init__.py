"""Vectorisable environments: pure-JAX classic control and MJX locomotion (through Brax).

    from simile_jax import envs
    env = envs.make("cartpole")                  # or acrobot, mountaincar, ant, halfcheetah, ...
    state = jax.vmap(env.reset)(keys)            # keys: [B] PRNG keys
    state = jax.jit(jax.vmap(env.step))(state, actions)

Every env from `make` has a time limit, auto-reset and episode tracking (see `EnvState`). Classic
tasks default to ``episode_length=200`` (the paper used Gym v0 limits), MJX tasks to 1000. Brax is
imported only when an MJX task is made; gymnasium only when `to_gymnasium` is called.
"""

from __future__ import annotations

from typing import Any

from simile_jax.envs import classic
from simile_jax.envs.base import Env, EnvState, Task

__all__ = ["NAMES", "CLASSIC_NAMES", "MJX_NAMES", "make", "Env", "EnvState", "Task", "to_gymnasium"]

CLASSIC_NAMES = ("cartpole", "acrobot", "mountaincar")
MJX_NAMES = ("ant", "halfcheetah", "hopper", "humanoid", "walker2d")
NAMES = CLASSIC_NAMES + MJX_NAMES

DEFAULT_EPISODE_LENGTH = {**{n: 200 for n in CLASSIC_NAMES}, **{n: 1000 for n in MJX_NAMES}}


def override_names(name: str) -> tuple[str, ...]:
    """Every override `make` accepts for task ``name``."""
    _check_name(name)
    if name in CLASSIC_NAMES:
        return ("episode_length",) + classic.override_names(name)
    from simile_jax.envs import mjx

    return ("episode_length",) + mjx.override_names(name)


def make(name: str, **overrides: Any) -> Env:
    """Makes task ``name`` wrapped with time limit, auto-reset and episode tracking.

    Args:
      name: one of `NAMES`.
      **overrides: ``episode_length`` (int, steps; default 200 classic, 1000 MJX); classic tasks:
        physical constants (fields of `classic.CartPole`, `classic.Acrobot`, `classic.MountainCar`,
        e.g. ``masspole=0.2``, ``link_mass_2=2.0``); MJX tasks: any keyword Brax's env constructor
        accepts (e.g. ``ctrl_cost_weight``, ``n_frames``; ``backend`` defaults to ``"mjx"``).

    Raises:
      ValueError: unknown name or override (the message lists the valid ones), or a value the
        task rejects.
    """
    _check_name(name)
    valid = override_names(name)
    unknown = [k for k in overrides if k not in valid]
    if unknown:
        raise ValueError(
            f"unknown override{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for task "
            f"{name!r}; valid overrides: {', '.join(valid)}"
        )
    overrides = dict(overrides)
    episode_length = overrides.pop("episode_length", DEFAULT_EPISODE_LENGTH[name])
    if name in CLASSIC_NAMES:
        task = classic.CLASSIC_TASKS[name](**overrides)
    else:
        from simile_jax.envs import mjx

        task = mjx.make_task(name, **overrides)
    return Env(task, episode_length)


def to_gymnasium(env: Env, seed: int | None = None):
    """A `gymnasium.Env` over ``env`` (numpy in and out, no auto-reset); see `gym_adapter`."""
    from simile_jax.envs.gym_adapter import to_gymnasium as _to_gymnasium

    return _to_gymnasium(env, seed=seed)


def _check_name(name: str) -> None:
    if name not in NAMES:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(NAMES)}")
