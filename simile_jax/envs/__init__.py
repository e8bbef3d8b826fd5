"""Vectorisable environments: pure-JAX classic control and MJX locomotion (through Brax).

    from simile_jax import envs
    env = envs.make("cartpole")                  # or acrobot, mountaincar, ant, halfcheetah, ...
    state = jax.vmap(env.reset)(keys)            # keys: [B] PRNG keys
    state = jax.jit(jax.vmap(env.step))(state, actions)   # or envs.step_batch(env, ...): groups on the CPU

Partially observed variants (`PO_NAMES`: ``cartpole-po``, ``acrobot-po``, ``mountaincar-po``,
``hopper-po``, ``walker2d-po``) hide the velocities and keep the dynamics (`PO_KEEP`,
`base.PartialObservation`); `full_env` gives the fully observed env with the same dynamics.

The MuJoCo tasks have two physics backends (`BACKENDS`, ``make(name, backend=...)``): ``"mjx"``
(the default: MJX, in XLA, on any device) and ``"mujoco"`` (MuJoCo's C library on the host, called
from the jitted program; several times faster on the CPU; `mujoco_c`, docs/tasks.md).

Every env from `make` has a time limit, auto-reset and episode tracking (see `EnvState`). Classic
tasks default to ``episode_length=200`` (the paper used Gym v0 limits), MJX tasks to 1000. Brax is
imported only when an MJX task is made; gymnasium only when `to_gymnasium` is called.
"""

from __future__ import annotations

from typing import Any

from simile_jax.envs import classic
from simile_jax.envs.base import Env, EnvState, PartialObservation, Task, step_batch

__all__ = ["NAMES", "CLASSIC_NAMES", "MJX_NAMES", "BACKENDS", "PO_NAMES", "PO_KEEP", "CPU_BATCH_CHUNK", "make",
           "check_backend", "backend_of", "full_env", "override_names", "step_batch", "Env", "EnvState",
           "PartialObservation", "Task", "to_gymnasium"]

CLASSIC_NAMES = ("cartpole", "acrobot", "mountaincar")
MJX_NAMES = ("ant", "halfcheetah", "hopper", "humanoid", "walker2d")
NAMES = CLASSIC_NAMES + MJX_NAMES  # the fully observed tasks

# Partially observed variants ("<task>-po"): the observation without the velocities. For classic
# control, the indices kept of the task's observation (`classic.py`): cartpole [x, theta] of
# [x, x_dot, theta, theta_dot]; acrobot [cos th1, sin th1, cos th2, sin th2] of those and
# [dth1, dth2]; mountaincar [position] of [position, velocity]. For hopper and walker2d, Brax's
# observation [qpos[1:], qvel] keeps its qpos part (`mjx.position_indices`: 5 of 11, 8 of 17).
PO_KEEP = {"cartpole": (0, 2), "acrobot": (0, 1, 2, 3), "mountaincar": (0,)}
PO_NAMES = ("cartpole-po", "acrobot-po", "mountaincar-po", "hopper-po", "walker2d-po")
PO_SUFFIX = "-po"

# physics backends of the MuJoCo tasks: MJX (Brax's "mjx" pipeline) and MuJoCo's C library (`mujoco_c`)
BACKENDS = ("mjx", "mujoco")
DEFAULT_BACKEND = "mjx"

DEFAULT_EPISODE_LENGTH = {**{n: 200 for n in CLASSIC_NAMES}, **{n: 1000 for n in MJX_NAMES}}

# `Env.cpu_batch_chunk` by default: on the CPU, MJX steps these tasks' batches in groups of this many
# envs, the fastest group measured (`benchmarks/README.md`; wrapped env on the 2-core CPU, env
# steps/s: halfcheetah 1.0K -> 2.6K at 64 envs, walker2d 1.5K -> 3.2K at 64, hopper 2.2K -> 8.3K at
# 256). Ant and humanoid were no faster in groups; the classic tasks were not tried.
CPU_BATCH_CHUNK = {"halfcheetah": 16, "walker2d": 16, "hopper": 64}
_AUTO = "auto"


def override_names(name: str) -> tuple[str, ...]:
    """Every override `make` accepts for task ``name`` (a ``*-po`` variant takes its task's)."""
    name = _base_name(name)
    if name in CLASSIC_NAMES:
        return ("episode_length",) + classic.override_names(name)
    from simile_jax.envs import mjx

    return ("episode_length",) + mjx.override_names(name)


def make(name: str, cpu_batch_chunk: int | None | str = _AUTO, backend: str | None = None, **overrides: Any) -> Env:
    """Makes task ``name`` wrapped with time limit, auto-reset and episode tracking.

    Args:
      name: one of `NAMES` or `PO_NAMES` (a ``*-po`` variant: its task's dynamics and overrides, the
        observation restricted to the task's `PO_KEEP` entries; see `full_env`).
      **overrides: ``episode_length`` (int, steps; default 200 classic, 1000 MJX); classic tasks:
        physical constants (fields of `classic.CartPole`, `classic.Acrobot`, `classic.MountainCar`,
        e.g. ``masspole=0.2``, ``link_mass_2=2.0``); MJX tasks: any keyword Brax's env constructor
        accepts (e.g. ``ctrl_cost_weight``, ``n_frames``) and our ``torso_mass_scale`` (float > 0:
        the torso body's mass times this, e.g. 1.5 or 0.75).
      backend: MuJoCo tasks only: ``"mjx"`` (None: the default) or ``"mujoco"`` (MuJoCo's C library
        steps the physics on the host; same model, observations, rewards, terminations and reset
        noise; one device only). Classic tasks take None only.
      cpu_batch_chunk: `Env.cpu_batch_chunk`, how many envs `step_batch` steps at once on the
        CPU (None: all); ``"auto"`` (the default): the task's entry of `CPU_BATCH_CHUNK` (None if it
        has none; None for the ``mujoco`` backend, which steps the whole batch in one call).
        It changes no result beyond rounding and nothing at all off the CPU.

    Raises:
      ValueError: unknown name, override or backend (the message lists the valid ones), a backend
        for a classic task, or a value the task rejects.
    """
    base = _base_name(name)
    if base in CLASSIC_NAMES and backend is not None:
        raise ValueError(f"{name!r} is a classic control task in pure JAX, with no physics backend to choose; "
                         f"leave backend out (it applies to {', '.join(MJX_NAMES)})")
    check_backend(backend, name)
    backend = DEFAULT_BACKEND if backend is None else backend
    valid = override_names(name)
    unknown = [k for k in overrides if k not in valid]
    if unknown:
        raise ValueError(
            f"unknown override{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for task "
            f"{name!r}; valid overrides: {', '.join(valid)}"
        )
    overrides = dict(overrides)
    episode_length = overrides.pop("episode_length", DEFAULT_EPISODE_LENGTH[base])
    if base in CLASSIC_NAMES:
        classic.check_overrides(base, overrides)
        task = classic.CLASSIC_TASKS[base](**overrides)
        keep = PO_KEEP[base] if name in PO_NAMES else None
    else:
        from simile_jax.envs import mjx, mujoco_c

        task = (mjx.make_task if backend == "mjx" else mujoco_c.make_task)(base, **overrides)
        keep = mjx.position_indices(task) if name in PO_NAMES else None
    if keep is not None:
        task = PartialObservation(task, keep, name)
    if cpu_batch_chunk == _AUTO:
        cpu_batch_chunk = CPU_BATCH_CHUNK.get(base) if backend == "mjx" else None
    return Env(task, episode_length, cpu_batch_chunk)


def check_backend(backend: str | None, name: str | None = None) -> None:
    """ValueError naming the valid backends unless ``backend`` is None (the default) or one of
    `BACKENDS`; ``name``: the task it was asked for, for the message."""
    if backend is not None and backend not in BACKENDS:
        where = "" if name is None else f" for {name!r}"
        raise ValueError(f"unknown backend {backend!r}{where}; valid backends: {', '.join(BACKENDS)}")


def backend_of(env: Env) -> str | None:
    """The physics backend of ``env`` (`BACKENDS`), or None for a classic task."""
    task = env.task.task if isinstance(env.task, PartialObservation) else env.task
    return getattr(task, "backend", None)


def full_env(env: Env) -> Env:
    """The fully observed env under ``env``: for a ``*-po`` env, an `Env` over its task (same
    dynamics, overrides and time limit; ``obs`` is the task's whole observation); else ``env``.

    Use it to train or run a full-state expert of a partially observed task: both envs step the
    same ``core`` the same way, and from the same keys and actions give the same episodes.
    """
    if isinstance(env.task, PartialObservation):
        return Env(env.task.task, env.episode_length, env.cpu_batch_chunk)
    return env


def to_gymnasium(env: Env, seed: int | None = None):
    """A `gymnasium.Env` over ``env`` (numpy in and out, no auto-reset); see `gym_adapter`."""
    from simile_jax.envs.gym_adapter import to_gymnasium as _to_gymnasium

    return _to_gymnasium(env, seed=seed)


def _base_name(name: str) -> str:
    """The fully observed task of ``name`` (``"cartpole-po" -> "cartpole"``); ValueError listing valid names."""
    if name not in NAMES + PO_NAMES:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(NAMES + PO_NAMES)}")
    return name.removesuffix(PO_SUFFIX)
