"""A corpus of malformed demonstration files, for `tests/test_data.py`.

Each `Case` writes one file (or names a path that is not a file) under a given directory and says
which field `load_demos` must blame. The files are written with numpy and `zipfile` directly, not
with `simile_jax.data.save_demos`, so that the corpus does not depend on the writer it tests; the
unmutated base files (`write_valid`) must load.

Files whose unpickling would run code write the marker file `MARKER_NAME` into the case's
directory when unpickled; the tests assert that it never appears.
"""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

MARKER_NAME = "pwned.marker"

DISCRETE_META: dict[str, Any] = {
    "task": "cartpole",
    "episode_length": 500,
    "observation_size": 4,
    "action_size": 2,
    "discrete": True,
    "expert_score_mean": 4.0,
    "expert_score_std": 0.8,
    "seed": 0,
    "simile_jax_version": "0.1.0",
    "created": "2025-01-31T12:00:00+00:00",
    "format_version": 1,
}
CONTINUOUS_META: dict[str, Any] = {
    **DISCRETE_META,
    "task": "pendulum",
    "episode_length": 200,
    "observation_size": 3,
    "action_size": 1,
    "discrete": False,
}


def encode_metadata(meta: Any) -> np.ndarray:
    """JSON text as a 1-D uint8 array, as the format stores it."""
    return np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8).copy()


def valid_arrays(discrete: bool = True) -> dict[str, np.ndarray]:
    """A valid demo file's arrays: discrete K=3, T_max=5 (obs 4, 2 actions) or continuous K=2,
    T_max=4 (obs 3, action 1). Padding is zero."""
    rng = np.random.default_rng(0 if discrete else 1)
    meta = DISCRETE_META if discrete else CONTINUOUS_META
    lengths = np.array([5, 3, 4] if discrete else [4, 2], dtype=np.int32)
    k, t_max = len(lengths), int(lengths.max())
    real = np.arange(t_max)[None, :] < lengths[:, None]
    obs = rng.normal(size=(k, t_max, meta["observation_size"])).astype(np.float32) * real[..., None]
    if discrete:
        actions = rng.integers(0, meta["action_size"], size=(k, t_max)).astype(np.int32) * real
    else:
        actions = rng.uniform(-2, 2, size=(k, t_max, 1)).astype(np.float32) * real[..., None]
    return {
        "obs": obs.astype(np.float32),
        "actions": actions.astype(np.int32 if discrete else np.float32),
        "lengths": lengths,
        "returns": lengths.astype(np.float32),
        "metadata_json": encode_metadata(meta),
    }


def npz_bytes(arrays: dict[str, Any]) -> bytes:
    """An uncompressed `.npz` archive of `arrays` (object arrays are pickled into it)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def write_valid(directory: pathlib.Path, discrete: bool = True) -> pathlib.Path:
    path = directory / ("valid_discrete.npz" if discrete else "valid_continuous.npz")
    path.write_bytes(npz_bytes(valid_arrays(discrete)))
    return path


class PicklePayload:
    """Unpickling this writes `text` to `marker` (stands for arbitrary code execution)."""

    def __init__(self, marker: pathlib.Path, text: str = "pwned"):
        self.marker = pathlib.Path(marker)
        self.text = text

    def __reduce__(self):
        return (pathlib.Path.write_text, (self.marker, self.text))


@dataclass(frozen=True)
class Case:
    """One malformed input: `make(directory) -> path` to load, the field `load_demos` must name,
    and the `task` argument to load it with."""

    name: str
    field: str
    make: Callable[[pathlib.Path], pathlib.Path]
    task: Any = None


def _arrays_case(
    name: str,
    field: str,
    mutate: Callable[[dict[str, Any]], None] | None = None,
    *,
    discrete: bool = True,
    meta: dict[str, Any] | None = None,
    drop: tuple[str, ...] = (),
    task: Any = None,
) -> Case:
    """A case made by changing the valid arrays: `meta` updates the metadata (a value of `...`
    deletes the field), `mutate` edits the arrays in place (it gets the directory as `_dir`)."""

    def make(directory: pathlib.Path) -> pathlib.Path:
        arrays: dict[str, Any] = valid_arrays(discrete)
        if meta is not None:
            m = dict(DISCRETE_META if discrete else CONTINUOUS_META)
            for key, value in meta.items():
                if value is ...:
                    m.pop(key)
                else:
                    m[key] = value
            arrays["metadata_json"] = encode_metadata(m)
        arrays["_dir"] = directory
        if mutate is not None:
            mutate(arrays)
        arrays.pop("_dir")
        for key in drop:
            arrays.pop(key)
        path = directory / f"{name}.npz"
        path.write_bytes(npz_bytes(arrays))
        return path

    return Case(name, field, make, task)


def _bytes_case(name: str, field: str, content: Callable[[pathlib.Path], bytes]) -> Case:
    def make(directory: pathlib.Path) -> pathlib.Path:
        path = directory / f"{name}.npz"
        path.write_bytes(content(directory))
        return path

    return Case(name, field, make)


def _set(key: str, value: Callable[[dict[str, Any]], Any]) -> Callable[[dict[str, Any]], None]:
    def mutate(arrays: dict[str, Any]) -> None:
        arrays[key] = value(arrays)

    return mutate


def _poke(key: str, index: tuple[int, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(arrays: dict[str, Any]) -> None:
        array = np.array(arrays[key])
        array[index] = value
        arrays[key] = array

    return mutate


def _with_extra_member(directory: pathlib.Path) -> bytes:
    buffer = io.BytesIO(npz_bytes(valid_arrays()))
    with zipfile.ZipFile(buffer, "a") as zf:
        zf.writestr("notes.txt", "not an array")
    return buffer.getvalue()


def _empty_zip(directory: pathlib.Path) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w"):
        pass
    return buffer.getvalue()


def _npy(directory: pathlib.Path) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, valid_arrays()["obs"])
    return buffer.getvalue()


def _zeros_k(arrays: dict[str, Any]) -> None:
    for key in ("obs", "actions", "lengths", "returns"):
        arrays[key] = arrays[key][:0]


def _make_directory(directory: pathlib.Path) -> pathlib.Path:
    path = directory / "a_directory.npz"
    path.mkdir()
    return path


def _other_env(**changes: Any) -> SimpleNamespace:
    spaces = {"name": "cartpole", "observation_size": 4, "action_size": 2, "discrete": True}
    return SimpleNamespace(**{**spaces, **changes})


def _marker(arrays: dict[str, Any]) -> pathlib.Path:
    return arrays["_dir"] / MARKER_NAME


def _cases() -> list[Case]:
    c = _arrays_case
    return [
        # the key set
        c("missing_obs", "obs", drop=("obs",)),
        c("missing_actions", "actions", drop=("actions",)),
        c("missing_lengths", "lengths", drop=("lengths",)),
        c("missing_metadata_json", "metadata_json", drop=("metadata_json",)),
        c("extra_key_rewards", "rewards", _set("rewards", lambda a: np.zeros(3, np.float32))),
        _bytes_case("extra_member_not_npy", "notes.txt", _with_extra_member),
        _bytes_case("empty_zip_archive", "obs", _empty_zip),
        # dtypes
        c("obs_int64", "obs", _set("obs", lambda a: a["obs"].astype(np.int64))),
        c("obs_float16", "obs", _set("obs", lambda a: a["obs"].astype(np.float16))),
        c("obs_complex64", "obs", _set("obs", lambda a: a["obs"].astype(np.complex64))),
        c("obs_bool", "obs", _set("obs", lambda a: a["obs"] > 0)),
        c("obs_strings", "obs", _set("obs", lambda a: a["obs"].astype(str))),
        c("actions_float_discrete", "actions", _set("actions", lambda a: a["actions"].astype(np.float32))),
        c("actions_bool_discrete", "actions", _set("actions", lambda a: a["actions"] > 0)),
        c(
            "actions_int_continuous",
            "actions",
            _set("actions", lambda a: a["actions"].astype(np.int32)),
            discrete=False,
        ),
        c("lengths_float", "lengths", _set("lengths", lambda a: a["lengths"].astype(np.float32))),
        c("returns_int", "returns", _set("returns", lambda a: a["returns"].astype(np.int32))),
        c("returns_complex128", "returns", _set("returns", lambda a: a["returns"].astype(np.complex128))),
        c(
            "metadata_json_float64",
            "metadata_json",
            _set("metadata_json", lambda a: a["metadata_json"] * 1.0),
        ),
        c(
            "metadata_json_2d",
            "metadata_json",
            _set("metadata_json", lambda a: a["metadata_json"].reshape(1, -1)),
        ),
        # ranks
        c("obs_rank2", "obs", _set("obs", lambda a: a["obs"][:, :, 0])),
        c("obs_rank4", "obs", _set("obs", lambda a: a["obs"][..., None])),
        c("actions_rank3_discrete", "actions", _set("actions", lambda a: a["actions"][..., None])),
        c(
            "actions_rank2_continuous",
            "actions",
            _set("actions", lambda a: a["actions"][..., 0]),
            discrete=False,
        ),
        c("lengths_rank2", "lengths", _set("lengths", lambda a: a["lengths"][:, None])),
        c("returns_scalar", "returns", _set("returns", lambda a: np.float32(a["returns"].sum()))),
        # shapes against each other and the metadata
        c(
            "obs_size_mismatch",
            "obs",
            _set("obs", lambda a: np.concatenate([a["obs"], a["obs"][..., :1]], -1)),
        ),
        c(
            "action_size_mismatch",
            "actions",
            _set("actions", lambda a: np.concatenate([a["actions"], a["actions"]], -1)),
            discrete=False,
        ),
        c("k_zero", "obs", _zeros_k),
        c("k_mismatch_actions", "actions", _set("actions", lambda a: a["actions"][:2])),
        c("k_mismatch_lengths", "lengths", _set("lengths", lambda a: a["lengths"][:2])),
        c("k_mismatch_returns", "returns", _set("returns", lambda a: np.append(a["returns"], 1.0))),
        c("t_max_mismatch_actions", "actions", _set("actions", lambda a: a["actions"][:, :4])),
        # lengths and padding
        c("negative_length", "lengths", _poke("lengths", (1,), -3)),
        c("zero_length", "lengths", _poke("lengths", (1,), 0)),
        c("length_above_t_max", "lengths", _poke("lengths", (1,), 6)),
        c("length_above_episode_length", "lengths", meta={"episode_length": 4}),
        c(
            "lengths_uint64_huge",
            "lengths",
            _set("lengths", lambda a: np.array([5, 3, 2**64 - 1], dtype=np.uint64)),
        ),
        c("nonzero_obs_padding", "obs", _poke("obs", (1, 4, 0), 0.5)),
        c("nonzero_action_padding", "actions", _poke("actions", (1, 3), 1)),
        c("lengths_too_short_for_data", "obs", _poke("lengths", (0,), 4)),
        # values
        c("nan_in_obs", "obs", _poke("obs", (0, 2, 1), np.nan)),
        c("inf_in_obs", "obs", _poke("obs", (2, 0, 3), -np.inf)),
        c("obs_float64_overflow", "obs", _set("obs", lambda a: a["obs"].astype(np.float64) * 1e300)),
        c("inf_in_actions", "actions", _poke("actions", (0, 1, 0), np.inf), discrete=False),
        c("nan_in_actions", "actions", _poke("actions", (1, 0, 0), np.nan), discrete=False),
        c("nan_in_returns", "returns", _poke("returns", (2,), np.nan)),
        c("inf_in_returns", "returns", _poke("returns", (0,), np.inf)),
        c("discrete_action_out_of_range", "actions", _poke("actions", (0, 4), 2)),
        c("discrete_action_negative", "actions", _poke("actions", (2, 0), -1)),
        # the file itself
        _bytes_case("empty_file", "file", lambda d: b""),
        _bytes_case("random_bytes", "file", lambda d: np.random.default_rng(7).bytes(512)),
        _bytes_case("truncated_zip", "file", lambda d: npz_bytes(valid_arrays())[:700]),
        _bytes_case("zip_missing_central_directory", "file", lambda d: npz_bytes(valid_arrays())[:-22]),
        _bytes_case("npy_not_npz", "file", _npy),
        _bytes_case("raw_pickle", "file", lambda d: pickle.dumps({"obs": PicklePayload(d / MARKER_NAME)})),
        _bytes_case("text_file", "file", lambda d: b'{"obs": [1, 2, 3]}\n'),
        Case("directory", "file", _make_directory),
        Case("missing_file", "file", lambda d: d / "does_not_exist.npz"),
        # pickles inside the archive
        c("pickled_object_obs", "obs", _set("obs", lambda a: np.array([PicklePayload(_marker(a))], object))),
        c(
            "pickled_object_metadata",
            "metadata_json",
            _set("metadata_json", lambda a: np.array([PicklePayload(_marker(a)), DISCRETE_META], object)),
        ),
        c(
            "pickled_object_extra_key",
            "payload",
            _set("payload", lambda a: np.array([PicklePayload(_marker(a))], object)),
        ),
        # metadata JSON
        c(
            "metadata_not_json",
            "metadata_json",
            _set("metadata_json", lambda a: np.frombuffer(b"{task: x", np.uint8)),
        ),
        c(
            "metadata_not_utf8",
            "metadata_json",
            _set("metadata_json", lambda a: np.frombuffer(b'{"task": "\xff\xfe"}', np.uint8)),
        ),
        c("metadata_json_array", "metadata_json", _set("metadata_json", lambda a: encode_metadata([1, 2]))),
        c(
            "metadata_json_nan_constant",
            "metadata_json",
            _set(
                "metadata_json",
                lambda a: encode_metadata({**DISCRETE_META, "expert_score_mean": float("nan")}),
            ),
        ),
        c("metadata_missing_episode_length", "metadata.episode_length", meta={"episode_length": ...}),
        c("metadata_missing_format_version", "metadata.format_version", meta={"format_version": ...}),
        c("metadata_missing_task", "metadata.task", meta={"task": ...}),
        c("metadata_discrete_string", "metadata.discrete", meta={"discrete": "yes"}),
        c("metadata_observation_size_float", "metadata.observation_size", meta={"observation_size": 4.0}),
        c("metadata_episode_length_bool", "metadata.episode_length", meta={"episode_length": True}),
        c("metadata_episode_length_zero", "metadata.episode_length", meta={"episode_length": 0}),
        c("metadata_action_size_null", "metadata.action_size", meta={"action_size": None}),
        c("metadata_task_empty", "metadata.task", meta={"task": ""}),
        c("metadata_seed_string", "metadata.seed", meta={"seed": "0"}),
        c("metadata_created_not_iso", "metadata.created", meta={"created": "last tuesday"}),
        c("metadata_expert_std_negative", "metadata.expert_score_std", meta={"expert_score_std": -1.0}),
        c("metadata_version_number", "metadata.simile_jax_version", meta={"simile_jax_version": 0.1}),
        c("unknown_format_version", "metadata.format_version", meta={"format_version": 2}),
        c("format_version_string", "metadata.format_version", meta={"format_version": "1"}),
        # the task asked for
        c("another_task_name", "metadata.task", task="acrobot"),
        c(
            "another_task_spaces",
            "metadata.observation_size",
            task=_other_env(name="acrobot", observation_size=6),
        ),
        c("another_task_action_size", "metadata.action_size", task=_other_env(action_size=3)),
        c("another_task_discreteness", "metadata.discrete", task=_other_env(discrete=False)),
        c("env_same_spaces_other_name", "metadata.task", task=_other_env(name="cartpole_swingup")),
    ]


CASES: list[Case] = _cases()
