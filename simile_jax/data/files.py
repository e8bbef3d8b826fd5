"""Demo files: `save_demos` and `load_demos`, the `.npz` format of `docs/demos-format.md`.

`load_demos` checks every part of the format and raises `DemoFormatError` naming the file, the field,
what was expected and what was found; it never runs a pickle and never modifies the file.
"""

from __future__ import annotations

import json
import os
import uuid
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from simile_jax.data.demos import Demos, _validated, validate_demos
from simile_jax.data.format import FILE_KEYS, DemoFileNotFoundError, DemoFormatError, Metadata, _error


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
