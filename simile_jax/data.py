"""Expert demonstrations: the in-memory `Demos` container and the `.npz` file format.

A `Demos` holds K whole trajectories of an expert, padded to a common length `T_max`, in
trajectory-major arrays (`[K, T_max, ...]`; not the time-major `[T, B, ...]` of rollouts, since
demonstrations are indexed by trajectory: split, sampled and replayed whole).

Step t of trajectory k is the pair `(obs[k, t], actions[k, t])`: the observation the expert saw and
the action it then took. The observation after the last action is not stored. Steps
`t >= lengths[k]` are padding: zeros in `obs` and `actions`, zero in `mask`.

The file format is specified in `docs/demos-format.md`; `load_demos` checks every part of it and
raises `DemoFormatError` naming the file, the field, what was expected and what was found.

Everything here is host-side numpy. A `Demos` is a pytree (its metadata is static), so
`jax.device_put(demos)` or passing it to a jitted function works.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import uuid
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

FORMAT_VERSION = 1
"""The version of the file format written by `save_demos` (metadata field `format_version`)."""

SUPPORTED_FORMAT_VERSIONS = (1,)

ARRAY_KEYS = ("obs", "actions", "lengths", "returns")
FILE_KEYS = (*ARRAY_KEYS, "metadata_json")
"""The exact set of arrays in a demo file."""

# Required metadata fields and their JSON types. `float` accepts JSON integers too; `int` rejects
# booleans (which Python counts as ints).
METADATA_FIELDS: dict[str, type] = {
    "format_version": int,
    "task": str,
    "episode_length": int,
    "observation_size": int,
    "action_size": int,
    "discrete": bool,
    "expert_score_mean": float,
    "expert_score_std": float,
    "seed": int,
    "simile_jax_version": str,
    "created": str,
}


class DemoFormatError(ValueError):
    """A demonstration file (or in-memory `Demos`) breaks the format.

    Attributes:
      source: what was being checked (a file path, or a description of in-memory data).
      field: the offending field: an array key (`"obs"`), `"metadata.<name>"`, `"metadata_json"`,
        or `"file"` for problems with the file itself.
    """

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        super().__init__(message)
        self.source = source
        self.field = field


class DemoFileNotFoundError(DemoFormatError, FileNotFoundError):
    """The demo file does not exist (a `DemoFormatError` and a `FileNotFoundError`)."""


def _error(
    source: str,
    field: str,
    expected: str,
    found: str,
    hint: str | None = None,
    cls: type[DemoFormatError] = DemoFormatError,
) -> DemoFormatError:
    message = f"{source}: field '{field}': expected {expected}; found {found}."
    if hint:
        message += f" {hint}"
    return cls(message, source=source, field=field)


# --------------------------------------------------------------------------------------------------
# Metadata


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, jax.Array):
        return np.asarray(value).tolist()
    raise TypeError(f"metadata value {value!r} of type {type(value).__name__} is not JSON-serialisable")


class Metadata(Mapping):
    """Read-only, hashable mapping of JSON values: the static metadata of a `Demos`.

    Built from any mapping whose values are JSON-able (numpy scalars are converted to Python
    numbers); NaN and infinities are refused, since strict JSON has none. Hashable (through its
    canonical JSON text) so that a `Demos` can be passed to `jax.jit` with its metadata static.
    Values are copies: mutating a nested list taken from it changes nothing.
    """

    __slots__ = ("_json", "_data")

    def __init__(self, data: Mapping[str, Any] | None = None, **kwargs: Any):
        merged = dict(data or {}, **kwargs)
        for key in merged:
            if not isinstance(key, str):
                raise TypeError(f"metadata keys must be strings, found {key!r}")
        self._json = json.dumps(merged, sort_keys=True, allow_nan=False, default=_json_default)
        self._data = json.loads(self._json)

    @property
    def json(self) -> str:
        """Canonical JSON text (keys sorted), as stored in a demo file's `metadata_json`."""
        return self._json

    def __getitem__(self, key: str) -> Any:
        value = self._data[key]
        return json.loads(json.dumps(value)) if isinstance(value, dict | list) else value

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        return hash(self._json)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Metadata):
            return self._json == other._json
        if isinstance(other, Mapping):
            return self._data == dict(other)
        return NotImplemented

    def __repr__(self) -> str:
        return f"Metadata({self._data!r})"

    def to_dict(self) -> dict[str, Any]:
        """A plain (deep-copied) dict."""
        return json.loads(self._json)

    def replace(self, **updates: Any) -> Metadata:
        """A new `Metadata` with some fields changed or added."""
        return Metadata(self.to_dict(), **updates)


def _library_version() -> str:
    try:
        import importlib.metadata

        return importlib.metadata.version("simile-jax")
    except Exception:  # not installed as a distribution (e.g. a source checkout on sys.path)
        try:
            from simile_jax import __version__

            return str(__version__)
        except Exception:
            return "unknown"


def _now_iso() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def make_metadata(
    *,
    task: str,
    episode_length: int,
    observation_size: int,
    action_size: int,
    discrete: bool,
    expert_score_mean: float,
    expert_score_std: float,
    seed: int,
    **extra: Any,
) -> Metadata:
    """Metadata with every required field; `simile_jax_version`, `created` (ISO 8601, UTC) and
    `format_version` are filled in. Extra keyword arguments are kept as additional (JSON-able) fields.

    Args:
      task: task name (e.g. `"cartpole"` or a gymnasium id).
      episode_length: the task's time limit in steps; no trajectory may be longer.
      observation_size: length of one observation vector.
      action_size: number of actions (discrete) or length of one action vector (continuous).
      discrete: whether actions are integers in `[0, action_size)`.
      expert_score_mean, expert_score_std: the expert's true return, mean and std over episodes.
      seed: the seed the demonstrations were recorded with.
    """
    fields = {
        "task": task,
        "episode_length": episode_length,
        "observation_size": observation_size,
        "action_size": action_size,
        "discrete": discrete,
        "expert_score_mean": expert_score_mean,
        "expert_score_std": expert_score_std,
        "seed": seed,
        "simile_jax_version": _library_version(),
        "created": _now_iso(),
        "format_version": FORMAT_VERSION,
    }
    clash = sorted(set(extra) & set(fields))
    if clash:
        raise TypeError(f"make_metadata: {clash} given twice")
    return Metadata(fields, **extra)


_JSON_TYPE_NAMES = {
    bool: "boolean",
    int: "integer",
    float: "number",
    str: "string",
    list: "array",
    dict: "object",
    type(None): "null",
}


def _type_name(value: Any) -> str:
    """The JSON name of a parsed JSON value's type."""
    return _JSON_TYPE_NAMES.get(type(value), type(value).__name__)


def _check_metadata(source: str, meta: Mapping[str, Any]) -> None:
    """Check required fields, their JSON types and values. Raises `DemoFormatError`."""
    # format_version first: with an unknown version the other fields may mean something else.
    for name in METADATA_FIELDS:
        if name not in meta:
            raise _error(
                source,
                f"metadata.{name}",
                f"a required metadata field '{name}' ({METADATA_FIELDS[name].__name__})",
                f"no such field (fields present: {sorted(meta)})",
                "Add it, e.g. by building the metadata with simile_jax.data.make_metadata.",
            )
        value = meta[name]
        want = METADATA_FIELDS[name]
        if want is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        elif want is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, want)
        if not ok:
            raise _error(
                source,
                f"metadata.{name}",
                f"a JSON {_JSON_TYPE_NAMES[want]}",
                f"{value!r} (a JSON {_type_name(value)})",
            )
        if name == "format_version" and value not in SUPPORTED_FORMAT_VERSIONS:
            raise _error(
                source,
                "metadata.format_version",
                f"one of the format versions this simile_jax ({_library_version()}) reads: "
                f"{list(SUPPORTED_FORMAT_VERSIONS)}",
                f"{value}",
                "The file was written by another version of simile_jax; load it with that version, "
                "or upgrade.",
            )

    def positive(name: str) -> None:
        if meta[name] < 1:
            raise _error(source, f"metadata.{name}", "an integer >= 1", f"{meta[name]}")

    positive("episode_length")
    positive("observation_size")
    positive("action_size")
    if not meta["task"]:
        raise _error(source, "metadata.task", "a non-empty task name", "an empty string")
    for name in ("expert_score_mean", "expert_score_std"):
        if not math.isfinite(meta[name]):
            raise _error(source, f"metadata.{name}", "a finite number", f"{meta[name]!r}")
    if meta["expert_score_std"] < 0:
        raise _error(source, "metadata.expert_score_std", "a number >= 0", f"{meta['expert_score_std']}")
    try:
        datetime.datetime.fromisoformat(meta["created"])
    except ValueError:
        raise _error(
            source,
            "metadata.created",
            "an ISO 8601 date-time such as '2025-01-31T12:00:00+00:00'",
            f"{meta['created']!r}",
        ) from None


def _check_task(source: str, meta: Mapping[str, Any], task: Any) -> None:
    """Check the metadata against a task name or an Env-like object."""
    if task is None:
        return
    if isinstance(task, str):
        if meta["task"] != task:
            raise _error(
                source,
                "metadata.task",
                f"task {task!r} (the task asked for)",
                f"demonstrations of task {meta['task']!r}",
                "Load the demonstrations recorded for this task, or pass task=None to skip the check.",
            )
        return
    _check_spaces(source, meta, task)
    if meta["task"] != str(task.name):
        raise _error(
            source,
            "metadata.task",
            f"task {str(task.name)!r} (the name of the environment given)",
            f"demonstrations of task {meta['task']!r}",
            "If the spaces are really the same task, record (or re-save) the demonstrations with "
            "that task name, or pass task=None.",
        )


def _check_spaces(source: str, meta: Mapping[str, Any], task: Any) -> None:
    """Check the metadata's spaces against an Env-like object's."""
    missing = [a for a in ("name", "observation_size", "action_size", "discrete") if not hasattr(task, a)]
    if missing:
        raise TypeError(
            f"load_demos: task must be None, a task name or an Env-like object with attributes "
            f"name, observation_size, action_size and discrete; {type(task).__name__} lacks {missing}"
        )
    wanted = {
        "discrete": bool(task.discrete),
        "observation_size": int(task.observation_size),
        "action_size": int(task.action_size),
    }
    for name, value in wanted.items():
        if meta[name] != value:
            raise _error(
                source,
                f"metadata.{name}",
                f"{name} = {value} (the spaces of the environment {task.name!r})",
                f"{name} = {meta[name]} (in demonstrations of task {meta['task']!r})",
                "These demonstrations were recorded in another environment.",
            )


# --------------------------------------------------------------------------------------------------
# The container


@flax.struct.dataclass
class Demos:
    """K expert trajectories padded to `T_max` steps (trajectory-major).

    Fields (numpy arrays when built by this module; any array type works as pytree leaves):
      obs: [K, T_max, observation_size] float32, observation at each step; zeros past the length.
      actions: [K, T_max] int32 in `[0, action_size)` (discrete) or [K, T_max, action_size] float32
        (continuous), the action taken after observing `obs`; zeros past the length.
      mask: [K, T_max] float32, 1 on real steps (`t < lengths[k]`), 0 on padding.
      lengths: [K] int32, number of real steps of each trajectory, in `[1, T_max]`.
      returns: [K] float32, true (undiscounted) total reward of each trajectory.
      metadata: static `Metadata` (JSON-able mapping; see `METADATA_FIELDS`).

    Build with `Demos.from_padded`, `demos_from_arrays`, `from_gymnasium` or `load_demos`, which
    validate; the bare constructor does not (it must also accept tracers inside transformations).
    """

    obs: Any
    actions: Any
    mask: Any
    lengths: Any
    returns: Any
    metadata: Metadata = flax.struct.field(pytree_node=False)

    def __post_init__(self):
        if not isinstance(self.metadata, Metadata):
            object.__setattr__(self, "metadata", Metadata(self.metadata))

    def __repr__(self) -> str:
        shapes = ", ".join(
            f"{name}={getattr(getattr(self, name), 'dtype', '?')}{list(np.shape(getattr(self, name)))}"
            for name in ("obs", "actions", "mask", "lengths", "returns")
        )
        return f"Demos(task={self.metadata.get('task')!r}, {shapes})"

    @property
    def num_trajectories(self) -> int:
        """K, the number of trajectories."""
        return int(np.shape(self.obs)[0])

    @property
    def max_length(self) -> int:
        """T_max, the padded length."""
        return int(np.shape(self.obs)[1])

    @property
    def num_steps(self) -> Any:
        """Total number of real steps, `sum(lengths)` (an int; a traced scalar under `jit`)."""
        if isinstance(self.lengths, jax.core.Tracer):
            return jnp.sum(self.lengths)
        return int(np.sum(np.asarray(self.lengths, dtype=np.int64)))

    @property
    def discrete(self) -> bool:
        return bool(self.metadata["discrete"])

    def trajectory(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Unpadded `(obs [L, observation_size], actions [L] or [L, action_size])` of trajectory k."""
        length = int(np.asarray(self.lengths)[k])
        return np.asarray(self.obs)[k, :length], np.asarray(self.actions)[k, :length]

    def take(self, indices: Sequence[int] | np.ndarray, **metadata_updates: Any) -> Demos:
        """The trajectories at `indices` (in that order), padded to the same `T_max`."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1:
            raise ValueError(f"Demos.take: indices must be 1-D, found shape {idx.shape}")
        pick = lambda x: np.asarray(x)[idx]
        return Demos(
            obs=pick(self.obs),
            actions=pick(self.actions),
            mask=pick(self.mask),
            lengths=pick(self.lengths),
            returns=pick(self.returns),
            metadata=self.metadata.replace(**metadata_updates) if metadata_updates else self.metadata,
        )

    @classmethod
    def from_padded(
        cls,
        obs: Any,
        actions: Any,
        lengths: Any,
        returns: Any,
        metadata: Mapping[str, Any],
        *,
        task: Any = None,
        source: str = "in-memory demonstrations",
    ) -> Demos:
        """Validate padded arrays (shapes as in the class docstring) and build a `Demos`.

        float64 arrays are converted to float32, integer actions/lengths to int32; the mask is
        computed from `lengths`. Raises `DemoFormatError` on any inconsistency (see `load_demos`).
        """
        meta = metadata if isinstance(metadata, Metadata) else Metadata(metadata)
        return _validated(source, obs, actions, lengths, returns, meta, task)


def _mask_from_lengths(lengths: np.ndarray, t_max: int) -> np.ndarray:
    return (np.arange(t_max)[None, :] < lengths[:, None]).astype(np.float32)


def _as_float32(source: str, name: str, array: np.ndarray, hint: str = "") -> np.ndarray:
    if array.dtype.kind != "f" or array.dtype.itemsize not in (4, 8):
        raise _error(
            source,
            name,
            "dtype float32 or float64",
            f"dtype {array.dtype}",
            hint or f"Convert with {name}.astype(np.float32) before saving.",
        )
    return array


def _first_bad(bad: np.ndarray) -> str:
    where = tuple(int(i) for i in np.argwhere(bad)[0])
    return f"{int(bad.sum())} such value(s), the first at index {list(where)}"


def _validated(
    source: str,
    obs: Any,
    actions: Any,
    lengths: Any,
    returns: Any,
    meta: Metadata,
    task: Any = None,
) -> Demos:
    """Check everything and return a normalised `Demos` (numpy float32 / int32 arrays)."""
    _check_metadata(source, meta)
    obs, actions, lengths, returns = (np.asarray(a) for a in (obs, actions, lengths, returns))
    discrete = meta["discrete"]
    obs_size, action_size = meta["observation_size"], meta["action_size"]

    # dtypes
    _as_float32(source, "obs", obs)
    if discrete:
        if actions.dtype.kind not in "iu":
            raise _error(
                source,
                "actions",
                f"an integer dtype (the task is discrete, {action_size} actions)",
                f"dtype {actions.dtype}",
                "Store action indices as int32.",
            )
    else:
        _as_float32(
            source,
            "actions",
            actions,
            "The task is continuous (metadata.discrete = false); store actions as float32.",
        )
    if lengths.dtype.kind not in "iu":
        raise _error(source, "lengths", "an integer dtype (int32)", f"dtype {lengths.dtype}")
    _as_float32(source, "returns", returns)

    # ranks
    action_rank = 2 if discrete else 3
    action_shape = "[K, T_max]" if discrete else "[K, T_max, action_size]"
    for name, array, rank, shape in (
        ("obs", obs, 3, "[K, T_max, observation_size]"),
        ("actions", actions, action_rank, action_shape),
        ("lengths", lengths, 1, "[K]"),
        ("returns", returns, 1, "[K]"),
    ):
        if array.ndim != rank:
            raise _error(source, name, f"rank {rank}, shape {shape}", f"shape {list(array.shape)}")

    # K and T_max
    k, t_max = obs.shape[0], obs.shape[1]
    if k < 1:
        raise _error(
            source, "obs", "at least one trajectory (K >= 1)", f"K = 0 (obs shape {list(obs.shape)})"
        )
    for name, array in (("actions", actions), ("lengths", lengths), ("returns", returns)):
        if array.shape[0] != k:
            raise _error(
                source,
                name,
                f"K = {k} trajectories along axis 0 (as in obs)",
                f"{array.shape[0]} (shape {list(array.shape)})",
            )
    if actions.shape[1] != t_max:
        raise _error(
            source,
            "actions",
            f"T_max = {t_max} steps along axis 1 (as in obs)",
            f"{actions.shape[1]} (shape {list(actions.shape)})",
        )

    # sizes against the metadata
    if obs.shape[2] != obs_size:
        raise _error(
            source,
            "obs",
            f"observation_size = {obs_size} (metadata.observation_size) along axis 2",
            f"{obs.shape[2]} (shape {list(obs.shape)})",
        )
    if not discrete and actions.shape[2] != action_size:
        raise _error(
            source,
            "actions",
            f"action_size = {action_size} (metadata.action_size) along axis 2",
            f"{actions.shape[2]} (shape {list(actions.shape)})",
        )

    # lengths (checked in int64 / uint64 before any narrowing cast)
    if lengths.dtype.kind == "u" and lengths.size and lengths.max() > np.iinfo(np.int64).max:
        raise _error(source, "lengths", f"integers in [1, T_max = {t_max}]", f"{int(lengths.max())}")
    lengths64 = lengths.astype(np.int64)
    if (lengths64 < 1).any() or (lengths64 > t_max).any():
        bad = (lengths64 < 1) | (lengths64 > t_max)
        first = int(np.argmax(bad))
        raise _error(
            source,
            "lengths",
            f"integers in [1, T_max = {t_max}] (every trajectory has at least one step and fits in "
            "the padded arrays)",
            f"lengths[{first}] = {int(lengths64[first])}",
        )
    if (lengths64 > meta["episode_length"]).any():
        first = int(np.argmax(lengths64 > meta["episode_length"]))
        raise _error(
            source,
            "lengths",
            f"lengths <= the task's time limit, metadata.episode_length = {meta['episode_length']}",
            f"lengths[{first}] = {int(lengths64[first])}",
        )
    real = _mask_from_lengths(lengths64, t_max).astype(bool)  # [K, T_max]

    # padding must be zeros: a non-zero value past a length usually means the lengths are wrong
    for name, array in (("obs", obs), ("actions", actions)):
        pad = ~real if array.ndim == 2 else ~real[:, :, None]
        bad = np.broadcast_to(pad, array.shape) & (array != 0)
        if bad.any():
            raise _error(
                source,
                name,
                "zeros in the padding (steps t >= lengths[k])",
                f"non-zero padding: {_first_bad(bad)}",
                "The lengths may not match the data, or the padding was not zeroed.",
            )

    # values on real steps
    with np.errstate(over="ignore"):  # float64 -> float32 overflow shows up as inf, reported below
        obs32 = obs.astype(np.float32)
        returns32 = returns.astype(np.float32)
        actions32 = None if discrete else actions.astype(np.float32)
    bad = ~np.isfinite(obs32) & real[:, :, None]
    if bad.any():
        overflow = np.isfinite(obs[bad]).any()
        raise _error(
            source,
            "obs",
            "finite values on real steps",
            f"non-finite values: {_first_bad(bad)}"
            + (" (overflow when converting to float32)" if overflow else ""),
        )
    if discrete:
        out = ((actions < 0) | (actions >= action_size)) & real
        if out.any():
            where = tuple(int(i) for i in np.argwhere(out)[0])
            raise _error(
                source,
                "actions",
                f"discrete actions in [0, action_size = {action_size}) (metadata.action_size)",
                f"{int(out.sum())} out of range, the first actions{list(where)} = {int(actions[where])}",
            )
        actions_out = actions.astype(np.int32)
    else:
        actions_out = actions32
        bad = ~np.isfinite(actions_out) & real[:, :, None]
        if bad.any():
            raise _error(
                source, "actions", "finite values on real steps", f"non-finite values: {_first_bad(bad)}"
            )
    if not np.isfinite(returns32).all():
        raise _error(
            source, "returns", "finite returns", f"non-finite values: {_first_bad(~np.isfinite(returns32))}"
        )

    _check_task(source, meta, task)
    return Demos(
        obs=obs32,
        actions=actions_out,
        mask=real.astype(np.float32),
        lengths=lengths64.astype(np.int32),
        returns=returns32,
        metadata=meta,
    )


def validate_demos(demos: Demos, task: Any = None, *, source: str = "in-memory demonstrations") -> Demos:
    """Check an existing `Demos` against the format (and, if given, a task); return it normalised.

    Also checks that `mask` agrees with `lengths`. Raises `DemoFormatError`.
    """
    out = _validated(source, demos.obs, demos.actions, demos.lengths, demos.returns, demos.metadata, task)
    mask = np.asarray(demos.mask)
    if mask.shape != out.mask.shape or not np.array_equal(mask, out.mask):
        raise _error(
            source,
            "mask",
            f"mask [K, T_max] = 1 exactly on steps t < lengths[k] (shape {list(out.mask.shape)})",
            f"a mask of shape {list(mask.shape)} that disagrees with lengths",
            "Build Demos with Demos.from_padded, which computes the mask.",
        )
    return out


def check_fits(demos: Demos, env: Any, *, source: str = "the demonstrations given") -> Demos:
    """`validate_demos(demos)`, and their spaces against `env`'s (observation and action sizes,
    discrete or not; the task name is not compared, so demonstrations serve a renamed or shifted
    copy of their task). What `train.expert_data` and `bc.make_bc` call. Raises `DemoFormatError`."""
    demos = validate_demos(demos, source=source)
    _check_spaces(source, demos.metadata, env)
    return demos


# --------------------------------------------------------------------------------------------------
# Building


def demos_from_arrays(
    obs_list: Sequence[Any],
    action_list: Sequence[Any],
    reward_list: Sequence[Any],
    metadata: Mapping[str, Any],
    *,
    max_length: int | None = None,
) -> Demos:
    """Build `Demos` from per-trajectory arrays, padding them to a common length.

    Args:
      obs_list: K arrays [T_k, observation_size]: the observation at each step.
      action_list: K arrays [T_k] (discrete, integers) or [T_k, action_size] (continuous).
      reward_list: K arrays [T_k]: the true reward of each step; `returns` is their sum
        (accumulated in float64).
      metadata: the required fields of `make_metadata`, except those filled in here when absent:
        `observation_size` (from the arrays), `expert_score_mean` / `expert_score_std` (mean and
        std of the returns), `simile_jax_version`, `created`, `format_version`.
      max_length: T_max; default the longest trajectory.

    Returns:
      validated `Demos`. Raises `DemoFormatError` when the arrays break the format.
    """
    source = "demos_from_arrays"
    if not (len(obs_list) == len(action_list) == len(reward_list)):
        raise ValueError(
            f"{source}: obs_list, action_list and reward_list must have one entry per trajectory; "
            f"found {len(obs_list)}, {len(action_list)} and {len(reward_list)}"
        )
    if len(obs_list) == 0:
        raise _error(source, "obs", "at least one trajectory (K >= 1)", "empty lists")
    obs_arrays = [np.asarray(o) for o in obs_list]
    act_arrays = [np.asarray(a) for a in action_list]
    rew_arrays = [np.asarray(r, dtype=np.float64) for r in reward_list]
    for k, (o, a, r) in enumerate(zip(obs_arrays, act_arrays, rew_arrays, strict=True)):
        if o.ndim != 2:
            raise _error(
                source,
                "obs",
                "each trajectory [T_k, observation_size]",
                f"obs_list[{k}] shape {list(o.shape)}",
            )
        if a.ndim not in (1, 2) or a.shape[0] != o.shape[0] or r.shape != (o.shape[0],):
            raise _error(
                source,
                "actions",
                f"action_list[{k}] with {o.shape[0]} steps and reward_list[{k}] of shape [{o.shape[0]}] "
                "(as obs_list[k])",
                f"actions shape {list(a.shape)}, rewards shape {list(r.shape)}",
            )
    lengths = np.array([o.shape[0] for o in obs_arrays], dtype=np.int64)
    t_max = int(lengths.max()) if max_length is None else int(max_length)
    if (lengths > t_max).any():
        raise _error(
            source, "lengths", f"trajectories of at most max_length = {t_max} steps", f"{lengths.tolist()}"
        )
    obs_sizes = {o.shape[1] for o in obs_arrays}
    if len(obs_sizes) != 1:
        raise _error(
            source, "obs", "the same observation_size in every trajectory", f"sizes {sorted(obs_sizes)}"
        )
    obs_size = obs_sizes.pop()

    def pad(arrays: list[np.ndarray], dtype: Any) -> np.ndarray:
        shapes = {a.shape[1:] for a in arrays}
        if len(shapes) != 1:
            raise _error(source, "actions", "the same action shape in every trajectory", f"{sorted(shapes)}")
        out = np.zeros((len(arrays), t_max, *shapes.pop()), dtype=dtype)
        for k, a in enumerate(arrays):
            out[k, : a.shape[0]] = a
        return out

    obs = pad(obs_arrays, np.result_type(*obs_arrays, np.float32))
    actions = pad(act_arrays, np.result_type(*act_arrays))
    returns = np.array([r.sum() for r in rew_arrays], dtype=np.float64)
    filled = {
        "observation_size": obs_size,
        "expert_score_mean": float(returns.mean()),
        "expert_score_std": float(returns.std()),
        "simile_jax_version": _library_version(),
        "created": _now_iso(),
        "format_version": FORMAT_VERSION,
    }
    meta = Metadata({**filled, **dict(metadata)})
    return _validated(source, obs, actions, lengths, returns, meta)


def from_gymnasium(
    env_id_or_env: Any,
    policy_fn: Callable[[np.ndarray], Any],
    num_trajectories: int,
    seed: int = 0,
    max_steps: int | None = None,
    task: str | None = None,
) -> Demos:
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


# --------------------------------------------------------------------------------------------------
# Files


def _metadata_to_array(meta: Metadata) -> np.ndarray:
    return np.frombuffer(meta.json.encode("utf-8"), dtype=np.uint8).copy()


def save_demos(path: str | os.PathLike, demos: Demos, *, overwrite: bool = False) -> Path:
    """Write `demos` to `path` in the `.npz` format of `docs/demos-format.md`; return the path.

    The demos are validated first (`DemoFormatError` if they break the format). The file is written
    to a temporary file in the same directory and moved into place atomically, so a reader never
    sees a half-written file. The path is used as given (no `.npz` is appended).

    Raises:
      FileExistsError: `path` exists and `overwrite` is false.
    """
    path = Path(path)
    demos = validate_demos(demos, source=f"demonstrations to be saved to '{path}'")
    exists_message = (
        f"save_demos: '{path}' already exists; pass overwrite=True to replace it, or choose another path"
    )
    if not overwrite and os.path.lexists(path):
        raise FileExistsError(exists_message)
    if path.is_dir():
        raise FileExistsError(f"save_demos: '{path}' is a folder; a demonstrations file cannot replace it, "
                              f"choose another path")
    arrays = {
        "obs": demos.obs,
        "actions": demos.actions,
        "lengths": demos.lengths,
        "returns": demos.returns,
        "metadata_json": _metadata_to_array(demos.metadata),
    }
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic, and never clobbers a file created meanwhile
            except FileExistsError:
                raise FileExistsError(exists_message) from None
            except OSError:  # hard links unsupported here: check-then-replace
                if os.path.lexists(path):
                    raise FileExistsError(exists_message) from None
                os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    try:  # make the rename durable; best effort (not possible on every platform)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass
    return path


def _describe_member(path: str, key: str) -> str:
    """Best-effort description of a zip member's .npy header (for error messages)."""
    try:
        with zipfile.ZipFile(path) as zf, zf.open(f"{key}.npy") as fp:
            version = np.lib.format.read_magic(fp)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read_header(fp)
            return f"dtype {dtype}, shape {list(shape)}" + (
                " (an object array: its data is a pickle)" if dtype.hasobject else ""
            )
    except Exception as e:  # diagnostics only
        return f"an unreadable array ({type(e).__name__}: {e})"


def _read_npz(path: str, source: str) -> dict[str, np.ndarray]:
    """Read every array of the archive with `allow_pickle=False`; file-level checks."""
    if not os.path.lexists(path):
        raise _error(source, "file", "an existing .npz file", "no such file", cls=DemoFileNotFoundError)
    if os.path.isdir(path):
        raise _error(source, "file", "a .npz file", "a directory")
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as e:
        raise _error(source, "file", "a readable file", f"{type(e).__name__}: {e}") from e
    if not head:
        raise _error(source, "file", "a .npz (zip) archive", "an empty file (0 bytes)")
    if head.startswith(b"\x93NUMPY"):
        raise _error(
            source,
            "file",
            "a .npz (zip) archive of several arrays",
            "a single-array .npy file",
            "Write demonstrations with simile_jax.data.save_demos.",
        )
    if not head.startswith(b"PK"):
        raise _error(
            source,
            "file",
            "a .npz (zip) archive, starting with the bytes b'PK'",
            f"a file starting with {head[:4]!r}",
            "The file is corrupt or in another format (pickles are never loaded).",
        )
    arrays: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = list(npz.files)
            _check_keys(source, names)
            for name in names:
                try:
                    arrays[name] = npz[name]
                except Exception as e:
                    raise _error(
                        source,
                        name,
                        "a numeric array readable without pickle",
                        _describe_member(path, name),
                        f"({type(e).__name__}: {e}). Pickled (object) arrays are never loaded, since "
                        "unpickling can run arbitrary code.",
                    ) from e
    except DemoFormatError:
        raise
    except Exception as e:
        raise _error(
            source,
            "file",
            "a complete, readable .npz (zip) archive",
            f"{type(e).__name__}: {e}",
            "The file may be truncated or corrupt; write it again with save_demos.",
        ) from e
    return arrays


def _check_keys(source: str, names: list[str]) -> None:
    missing = [k for k in FILE_KEYS if k not in names]
    extra = sorted(set(names) - set(FILE_KEYS))
    if missing:
        raise _error(
            source,
            missing[0],
            f"exactly the arrays {list(FILE_KEYS)}",
            f"'{missing[0]}' missing"
            + (f" (all missing: {missing})" if len(missing) > 1 else "")
            + f"; arrays present: {sorted(names)}",
        )
    if extra:
        raise _error(
            source,
            extra[0],
            f"exactly the arrays {list(FILE_KEYS)}",
            f"unexpected array(s) {extra}",
            "Extra data does not belong in a demo file; keep it in metadata or in another file.",
        )


def _parse_metadata(source: str, array: np.ndarray) -> Metadata:
    if array.dtype == np.uint8 and array.ndim == 1:
        raw = array.tobytes()
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise _error(source, "metadata_json", "UTF-8 encoded JSON", f"undecodable bytes ({e})") from e
    elif array.dtype.kind == "U" and array.ndim == 0:
        text = str(array[()])
    else:
        raise _error(
            source,
            "metadata_json",
            "a 1-D uint8 array of UTF-8 JSON bytes (or a 0-d unicode string array)",
            f"dtype {array.dtype}, shape {list(array.shape)}",
        )

    def no_constants(name: str) -> Any:
        raise ValueError(f"{name} is not allowed in strict JSON")

    try:
        value = json.loads(text, parse_constant=no_constants)
    except ValueError as e:
        snippet = text[:60] + ("..." if len(text) > 60 else "")
        raise _error(source, "metadata_json", "valid JSON", f"{snippet!r} ({e})") from e
    if not isinstance(value, dict):
        raise _error(source, "metadata_json", "a JSON object", f"a JSON {type(value).__name__}")
    return Metadata(value)


def load_demos(path: str | os.PathLike, task: Any = None) -> Demos:
    """Load and validate a demo file (format: `docs/demos-format.md`).

    The file is read with `np.load(..., allow_pickle=False)`, so no pickle is ever executed, and it
    is only read, never modified. Checks, in order: the file (exists, readable, a complete zip
    archive), the exact key set, the metadata (JSON, required fields and types, `format_version`),
    the dtypes, ranks and shapes of the arrays against each other and the metadata, `lengths` in
    `[1, T_max]` and within `episode_length`, zero padding, finite values on real steps, discrete
    actions in `[0, action_size)`, and finally the task.

    Args:
      path: the `.npz` file.
      task: None (no check), a task name that must equal `metadata["task"]`, or an Env-like object
        with attributes `name`, `observation_size`, `action_size` and `discrete`, all of which must
        match the metadata.

    Returns:
      `Demos` with float32 `obs`/`returns`/`mask`, int32 `lengths` and int32 (discrete) or float32
      (continuous) `actions`.

    Raises:
      DemoFormatError: naming the file and the offending field (`DemoFileNotFoundError`, also a
        `FileNotFoundError`, when the file does not exist).
    """
    path = os.fspath(path)
    source = f"demo file '{path}'"
    raw = _read_npz(path, source)
    meta = _parse_metadata(source, raw["metadata_json"])
    return _validated(source, raw["obs"], raw["actions"], raw["lengths"], raw["returns"], meta, task)


# --------------------------------------------------------------------------------------------------
# Using demonstrations


def split_indices(
    num_trajectories: int, train_fraction: float = 0.7, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory indices of the train and test parts (each sorted ascending).

    A permutation of `range(K)` from `np.random.RandomState(seed)` (whose stream numpy keeps fixed
    across versions and platforms); the first `n_train = round(train_fraction * K)` (halves
    rounded up), clipped to `[1, K - 1]`, permuted indices are the train part.
    """
    k = int(num_trajectories)
    if k < 2:
        raise ValueError(f"train_test_split: need at least 2 trajectories to split, found {k}")
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_test_split: train_fraction must be in (0, 1), found {train_fraction}")
    # round half up (not Python's round-half-even); the epsilon absorbs products that land a hair below a half
    n_train = min(max(math.floor(train_fraction * k + 0.5 + 1e-9), 1), k - 1)
    perm = np.random.RandomState(seed).permutation(k)
    return np.sort(perm[:n_train]), np.sort(perm[n_train:])


def train_test_split(demos: Demos, train_fraction: float = 0.7, seed: int = 0) -> tuple[Demos, Demos]:
    """Split by trajectory into `(train, test)`, deterministically (see `split_indices`).

    Both parts keep `T_max`, the metadata and the original order of their trajectories; their
    metadata gains a `split` field `{"part", "indices", "seed", "train_fraction"}`. Needs K >= 2;
    each part then has at least one trajectory.
    """
    train_idx, test_idx = split_indices(demos.num_trajectories, train_fraction, seed)

    def part(name: str, idx: np.ndarray) -> Demos:
        split = {
            "part": name,
            "indices": idx.tolist(),
            "seed": int(seed),
            "train_fraction": float(train_fraction),
        }
        return demos.take(idx, split=split)

    return part("train", train_idx), part("test", test_idx)


STD_OFFSET = 1e-3  # added to the experts' std of each feature (expert_stats)


def expert_stats(demos: Demos) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of the observations over real steps (padding excluded), per feature: what the
    classifier normalises the expert's and the policy's steps by (`train.expert_data`).

    Returns:
      `(mean [observation_size], std [observation_size])` float32 numpy; `std` is the population std
      plus `STD_OFFSET` (1e-3), so a feature the experts hold (nearly) constant is scaled by at most
      1,000, not blown up where the policy's steps vary in it.
    """
    obs = np.asarray(demos.obs, np.float32)[np.asarray(demos.mask, bool)]  # [real steps, D]
    return obs.mean(axis=0), obs.std(axis=0) + STD_OFFSET

