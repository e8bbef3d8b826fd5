"""Environment state, the task protocol, and the shared episode wrapper.

A *task* is the bare dynamics of one environment (classic control in `classic.py`, Brax/MJX in
`mjx.py`): ``reset(key) -> (core, obs)`` and ``step(core, action) -> (core, obs, reward, terminated)``
for one unbatched environment. `Env` wraps a task once, for every task alike, with

- a time limit (``episode_length`` steps; ``truncation`` marks episodes ended by it alone),
- auto-reset (when an episode ends, the returned state already holds a fresh episode, reset with a
  key split from ``state.key``; ``final_obs`` keeps the observation the step reached),
- episode tracking (running return and length, and those of the last completed episode).

`PartialObservation` wraps a task so that only some entries of its observation are seen (the
``*-po`` tasks of `simile_jax.envs.make`); the dynamics and ``core`` stay the task's own.

Everything is pure and unbatched: callers ``jax.vmap`` over environments and ``jax.jit`` /
``lax.scan`` as they like.
"""

from __future__ import annotations

import dataclasses
import operator
from functools import partial
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["EnvState", "Task", "PartialObservation", "Env", "step_batch", "float_dtype", "match_dtypes"]


@struct.dataclass
class EnvState:
    """State of one (unbatched) wrapped environment; batched states carry a leading env axis.

    Attributes:
      core: task-specific pytree: for classic control the physics state array (float, shape
        ``[physics_size]``), for MJX tasks the Brax ``State``.
      obs: ``[observation_size]`` float (float32, or float64 for classic tasks under x64): the
        observation to act on. After a step that ended an episode, the first observation of the
        fresh episode.
      reward: ``[]`` float32, true reward of the step just taken (0 after reset).
      done: ``[]`` float32, 1.0 if the step just taken ended the episode (termination or time limit).
      truncation: ``[]`` float32, 1.0 if the step ended the episode by the time limit and the task
        did not terminate on the same step.
      final_obs: ``[observation_size]``, the observation the step reached before any auto-reset;
        equal to ``obs`` when ``done == 0``.
      step_count: ``[]`` int32, steps taken in the current episode (0 after reset or auto-reset).
      episode_return: ``[]`` float32, running sum of true rewards in the current episode.
      last_return: ``[]`` float32, return of the most recently completed episode (0 before any).
      last_length: ``[]`` int32, length in steps of the most recently completed episode (0 before any).
      key: PRNG key (raw ``uint32[2]`` or typed, whatever `Env.reset` was given) for auto-resets.
    """

    core: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncation: jax.Array
    final_obs: jax.Array
    step_count: jax.Array
    episode_return: jax.Array
    last_return: jax.Array
    last_length: jax.Array
    key: jax.Array


@runtime_checkable
class Task(Protocol):
    """Bare dynamics of one unbatched environment, without time limit or auto-reset.

    ``reset(key) -> (core, obs)``; ``step(core, action) -> (core, obs, reward, terminated)`` with
    ``reward`` and ``terminated`` scalars (any float/bool dtype; `Env` casts them to float32).
    ``action`` is an int32 scalar for discrete tasks, float ``[action_size]`` in [-1, 1] otherwise.

    A task may also have ``reset_where(key, where) -> (core, obs)``: ``reset(key)`` where the bool
    scalar ``where`` is true, anything elsewhere. `Env.step` auto-resets through it (``where``: the
    episode ended), so that a task whose reset is costly on the host (the ``mujoco`` backend's
    ``mj_forward``) resets only the envs that need it.
    """

    name: str
    discrete: bool

    @property
    def observation_size(self) -> int: ...

    @property
    def action_size(self) -> int: ...

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]: ...

    def step(self, core: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]: ...


@dataclasses.dataclass(frozen=True)
class PartialObservation:
    """A `Task` seen through an index list: the observation is ``task_obs[keep]``, nothing else changes.

    ``core``, rewards and terminations are those of ``task``, so the full state stays in
    ``EnvState.core`` and an `Env` over ``task`` itself (`simile_jax.envs.full_env`) has the same
    dynamics step for step.

    Attributes:
      task: the fully observed task.
      keep: indices into ``task``'s observation, in the order they are observed;
        ``observation_size == len(keep)``.
      name: the variant's name, e.g. ``"cartpole-po"``.
    """

    task: Any
    keep: tuple[int, ...]
    name: str

    def __post_init__(self):
        object.__setattr__(self, "keep", tuple(operator.index(i) for i in self.keep))

    @property
    def discrete(self) -> bool:
        return bool(self.task.discrete)

    @property
    def observation_size(self) -> int:
        return len(self.keep)

    @property
    def action_size(self) -> int:
        return int(self.task.action_size)

    def observe(self, obs: Any) -> Any:
        """``[..., task observation_size] -> [..., len(keep)]``: the kept entries (jax or numpy arrays)."""
        return obs[..., np.asarray(self.keep, dtype=np.int32)]

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        core, obs = self.task.reset(key)
        return core, self.observe(obs)

    def reset_where(self, key: jax.Array, where: jax.Array) -> tuple[Any, jax.Array]:
        core, obs = reset_where(self.task, key, where)
        return core, self.observe(obs)

    def step(self, core: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        core, obs, reward, terminated = self.task.step(core, action)
        return core, self.observe(obs), reward, terminated

    def from_physics(self, physics: jax.Array) -> tuple[Any, jax.Array]:
        if not hasattr(self.task, "from_physics"):
            raise NotImplementedError(f"task {self.name!r} does not support from_physics")
        core, obs = self.task.from_physics(physics)
        return core, self.observe(obs)


def step_batch(env, state: EnvState, action: jax.Array) -> EnvState:
    """``jax.vmap(env.step)(state, action)``: one step of a batch (leading env axis [B] on both).

    On the CPU (the default backend at trace time), when ``env.cpu_batch_chunk`` (absent: None) is
    set and divides B into two or more groups, the groups are stepped one after another
    (`lax.map`), each vmapped: MJX's cost per env grows with the vmapped batch on the CPU
    (halfcheetah: 2.5x faster at 64 envs in groups of 16, `benchmarks/README.md`). Group g holds envs
    g, g + B/C, g + 2B/C, ... (C = ``cpu_batch_chunk``), so a batch sharded along B keeps its layout.
    The numbers equal the whole batch's up to rounding (XLA vectorises another width). Only
    ``env.step`` is called, so any object with `Env`'s ``step`` (a wrapper too) can be stepped.
    """
    step = jax.vmap(env.step)
    batch = jax.tree.leaves(action)[0].shape[0]
    chunk = getattr(env, "cpu_batch_chunk", None)
    if chunk is None or batch <= chunk or batch % chunk or jax.default_backend() != "cpu":
        return step(state, action)
    groups = batch // chunk
    split = partial(split_groups, groups=groups)
    out = jax.lax.map(lambda sa: step(*sa), (jax.tree.map(split, state), jax.tree.map(split, action)))
    return jax.tree.map(join_groups, out)


def split_groups(x: jax.Array, groups: int) -> jax.Array:
    """[B, ...] -> [groups, B / groups, ...], group g holding envs g, g + groups, g + 2 groups, ..."""
    return x.reshape((x.shape[0] // groups, groups) + x.shape[1:]).swapaxes(0, 1)


def join_groups(x: jax.Array) -> jax.Array:
    """The inverse of `split_groups`: [groups, B / groups, ...] -> [B, ...]."""
    return x.swapaxes(0, 1).reshape((x.shape[0] * x.shape[1],) + x.shape[2:])


def float_dtype() -> jnp.dtype:
    """The default float dtype at trace time: float32, or float64 when jax x64 is enabled."""
    return jnp.result_type(float)


def match_dtypes(tree: Any, like: Any) -> Any:
    """Casts every leaf of ``tree`` to the dtype of the matching leaf of ``like``, dropping weak types.

    Keeps the carry of `lax.scan` and the signature of a jitted step stable: Brax's ``step`` returns
    some weakly typed leaves (``done = 1.0 - is_healthy``) where its ``reset`` returns strong ones,
    which would make a second jitted call retrace.
    """
    return jax.tree.map(lambda x, y: jnp.asarray(x, dtype=jnp.asarray(y).dtype), tree, like)


def _strong(x: Any) -> jax.Array:
    """``x`` as an array of its own dtype, without a weak type."""
    x = jnp.asarray(x)
    return jnp.asarray(x, dtype=x.dtype)


def reset_where(task: Task, key: jax.Array, where: jax.Array) -> tuple[Any, jax.Array]:
    """``task.reset(key)`` where the bool scalar ``where`` is true (the task's ``reset_where`` if it has
    one, which may leave anything elsewhere; else ``reset`` everywhere)."""
    method = getattr(task, "reset_where", None)
    return task.reset(key) if method is None else method(key, where)


def _select(pred: jax.Array, on_true: Any, on_false: Any) -> Any:
    """``jnp.where(pred, a, b)`` over matching pytrees, with a scalar ``pred``."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


class Env:
    """A task wrapped with time limit, auto-reset and episode tracking (the object `envs.make` returns).

    Attributes:
      name: task name, one of `simile_jax.envs.NAMES` or `simile_jax.envs.PO_NAMES`.
      observation_size: length of ``obs``.
      action_size: number of actions (discrete tasks) or length of the action vector (continuous).
      discrete: whether actions are int32 scalars in ``[0, action_size)``.
      episode_length: time limit in steps.
      task: the unwrapped `Task` (bare dynamics; no time limit, no auto-reset).
      cpu_batch_chunk: on the CPU, `step_batch` steps at most this many envs at once (None: all).

    ``reset`` and ``step`` are pure functions of their arguments, unbatched, jit- and vmap-able.
    """

    def __init__(self, task: Task, episode_length: int, cpu_batch_chunk: int | None = None):
        try:
            length = operator.index(episode_length)
        except TypeError:
            length = 0
        if isinstance(episode_length, bool) or length < 1:
            raise ValueError(f"episode_length must be a positive int, got {episode_length!r}")
        self.task = task
        self.name = task.name
        self.discrete = bool(task.discrete)
        self.episode_length = int(length)
        if cpu_batch_chunk is not None and (isinstance(cpu_batch_chunk, bool) or not isinstance(cpu_batch_chunk, int)
                                            or cpu_batch_chunk < 1):
            raise ValueError(f"cpu_batch_chunk must be a positive int or None, got {cpu_batch_chunk!r}")
        self.cpu_batch_chunk = cpu_batch_chunk

    @property
    def observation_size(self) -> int:
        return int(self.task.observation_size)

    @property
    def action_size(self) -> int:
        return int(self.task.action_size)

    def __repr__(self) -> str:
        return f"Env({self.name!r}, episode_length={self.episode_length})"

    # ------------------------------------------------------------------ API

    def reset(self, key: jax.Array) -> EnvState:
        """Starts an episode.

        Args:
          key: PRNG key (raw ``uint32[2]`` or typed).

        Returns:
          `EnvState` with ``reward = done = truncation = 0``, ``final_obs = obs``, zero counters.
        """
        key_reset, key_next = jax.random.split(key)
        core, obs = self.task.reset(key_reset)
        return self._fresh_state(core, obs, key_next)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """Takes one step; auto-resets if the step ends the episode.

        Args:
          state: `EnvState` from `reset` or `step`.
          action: discrete tasks: int scalar in ``[0, action_size)`` (cast to int32; ValueError for a
            float; a value out of range cannot be refused inside jit and is clipped into the range, where
            gymnasium would raise);
            continuous tasks: float ``[action_size]``, clipped to [-1, 1].

        Returns:
          The next `EnvState` (see its docstring for the meaning of every field at episode ends).
        """
        action = self._prepare_action(action)
        core, obs, reward, terminated = self.task.step(state.core, action)
        core = match_dtypes(core, state.core)
        obs = jnp.asarray(obs, dtype=state.obs.dtype)
        reward = jnp.asarray(reward, dtype=jnp.float32)
        terminated = jnp.asarray(terminated).astype(bool)

        step_count = state.step_count + 1
        timeout = step_count >= self.episode_length
        done = jnp.logical_or(terminated, timeout)
        truncation = jnp.logical_and(timeout, jnp.logical_not(terminated))
        episode_return = state.episode_return + reward

        key_next, key_reset = jax.random.split(state.key)
        core_reset, obs_reset = reset_where(self.task, key_reset, done)
        core_reset = match_dtypes(core_reset, state.core)
        obs_reset = jnp.asarray(obs_reset, dtype=state.obs.dtype)

        zero_f = jnp.zeros((), jnp.float32)
        zero_i = jnp.zeros((), jnp.int32)
        return EnvState(
            core=_select(done, core_reset, core),
            obs=jnp.where(done, obs_reset, obs),
            reward=reward,
            done=done.astype(jnp.float32),
            truncation=truncation.astype(jnp.float32),
            final_obs=obs,
            step_count=jnp.where(done, zero_i, step_count).astype(jnp.int32),
            episode_return=jnp.where(done, zero_f, episode_return),
            last_return=jnp.where(done, episode_return, state.last_return),
            last_length=jnp.where(done, step_count, state.last_length).astype(jnp.int32),
            key=key_next,
        )

    def from_physics(self, physics: jax.Array, key: jax.Array | None = None) -> EnvState:
        """An `EnvState` at the start of an episode whose physics state is ``physics``.

        Args:
          physics: task physics state (classic control: see the task's ``physics_fields``).
          key: PRNG key for later auto-resets; ``jax.random.PRNGKey(0)`` if omitted.

        Returns:
          `EnvState` with zero counters, ``final_obs = obs``.
        """
        if not hasattr(self.task, "from_physics"):
            raise NotImplementedError(f"task {self.name!r} does not support from_physics")
        if key is None:
            key = jax.random.PRNGKey(0)
        core, obs = self.task.from_physics(physics)
        return self._fresh_state(core, obs, key)

    # ------------------------------------------------------------- helpers

    def _prepare_action(self, action: jax.Array) -> jax.Array:
        if self.discrete:
            action = jnp.asarray(action)
            if action.shape != ():
                raise ValueError(f"{self.name}: discrete action must be a scalar, got shape {action.shape}")
            if not jnp.issubdtype(action.dtype, jnp.integer):
                raise ValueError(f"{self.name}: discrete action must be an integer in [0, {self.action_size}), got "
                                 f"dtype {action.dtype}")
            # a value cannot be refused inside jit; clipping makes every task read it as its nearest action
            return jnp.clip(action.astype(jnp.int32), 0, self.action_size - 1)
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(
                f"{self.name}: action must have shape ({self.action_size},), got {action.shape}"
            )
        if not jnp.issubdtype(action.dtype, jnp.floating):
            action = action.astype(jnp.float32)
        return jnp.clip(action, -1.0, 1.0)

    @staticmethod
    def _fresh_state(core: Any, obs: jax.Array, key: jax.Array) -> EnvState:
        obs = _strong(obs)
        core = jax.tree.map(_strong, core)
        zero_f = jnp.zeros((), jnp.float32)
        zero_i = jnp.zeros((), jnp.int32)
        return EnvState(
            core=core,
            obs=obs,
            reward=zero_f,
            done=zero_f,
            truncation=zero_f,
            final_obs=obs,
            step_count=zero_i,
            episode_return=zero_f,
            last_return=zero_f,
            last_length=zero_i,
            key=key,
        )
