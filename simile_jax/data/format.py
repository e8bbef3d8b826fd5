"""The demonstration format: its constants, its error, and the static `Metadata` of a `Demos`.

`docs/demos-format.md` specifies the file; `METADATA_FIELDS` are the metadata fields every file and
every `Demos` must have, `make_metadata` builds them. The checks are in `validation`, the files in
`files`.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Iterator, Mapping
from typing import Any

import jax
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

