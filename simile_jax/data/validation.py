"""The format's checks (`docs/demos-format.md`): metadata, then the arrays' dtypes, ranks, shapes,
lengths, padding and values, then the task.

Each check raises `DemoFormatError` naming the source, the field, what was expected and what was
found. `checked_arrays` runs them all in that order; `Demos.from_padded`, `validate_demos`,
`demos_from_arrays` and `load_demos` call it.
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from simile_jax.data.format import METADATA_FIELDS, SUPPORTED_FORMAT_VERSIONS, Metadata, _error, _library_version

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


def _check_dtypes(source: str, obs, actions, lengths, returns, discrete: bool, action_size: int) -> None:
    """float32/float64 `obs` and `returns`; integer `lengths`; integer (discrete) or float actions."""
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


def _check_ranks(source: str, obs, actions, lengths, returns, discrete: bool) -> None:
    """obs [K, T_max, observation_size], actions [K, T_max] or [K, T_max, action_size], lengths and returns [K]."""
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


def _check_shapes(source: str, obs, actions, lengths, returns, meta: Metadata) -> None:
    """K >= 1 and T_max the same in every array (as in `obs`), the last axes' sizes those of the metadata."""
    discrete = meta["discrete"]
    obs_size, action_size = meta["observation_size"], meta["action_size"]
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


def _check_lengths(source: str, lengths: np.ndarray, t_max: int, episode_length: int) -> np.ndarray:
    """Every length in `[1, T_max]` and within the task's time limit; returns them as int64 (checked in
    int64 / uint64 before any narrowing cast)."""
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
    if (lengths64 > episode_length).any():
        first = int(np.argmax(lengths64 > episode_length))
        raise _error(
            source,
            "lengths",
            f"lengths <= the task's time limit, metadata.episode_length = {episode_length}",
            f"lengths[{first}] = {int(lengths64[first])}",
        )
    return lengths64


def _check_padding(source: str, obs, actions, real: np.ndarray) -> None:
    """Zeros in `obs` and `actions` past each length (`real` [K, T_max]: True on real steps); a non-zero
    value there usually means the lengths are wrong."""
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


def _check_values(source: str, obs, actions, returns, real: np.ndarray, discrete: bool,
                  action_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finite values on real steps, discrete actions in `[0, action_size)`, finite returns; returns
    `(obs float32, actions int32 or float32, returns float32)`."""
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
    return obs32, actions_out, returns32


def checked_arrays(
    source: str,
    obs: Any,
    actions: Any,
    lengths: Any,
    returns: Any,
    meta: Metadata,
    task: Any = None,
) -> dict[str, np.ndarray]:
    """Check the metadata, the arrays and the task (every check of the format, in the order of
    `load_demos`'s docstring); return the fields of a normalised `Demos` but its metadata: `obs`,
    `actions`, `mask`, `lengths`, `returns` (numpy float32, int32 lengths, int32 or float32 actions)."""
    _check_metadata(source, meta)
    obs, actions, lengths, returns = (np.asarray(a) for a in (obs, actions, lengths, returns))
    discrete, action_size = meta["discrete"], meta["action_size"]
    _check_dtypes(source, obs, actions, lengths, returns, discrete, action_size)
    _check_ranks(source, obs, actions, lengths, returns, discrete)
    _check_shapes(source, obs, actions, lengths, returns, meta)
    t_max = obs.shape[1]
    lengths64 = _check_lengths(source, lengths, t_max, meta["episode_length"])
    real = _mask_from_lengths(lengths64, t_max).astype(bool)  # [K, T_max]
    _check_padding(source, obs, actions, real)
    obs32, actions_out, returns32 = _check_values(source, obs, actions, returns, real, discrete, action_size)
    _check_task(source, meta, task)
    return {"obs": obs32, "actions": actions_out, "mask": real.astype(np.float32),
            "lengths": lengths64.astype(np.int32), "returns": returns32}
