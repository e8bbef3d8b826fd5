"""Checkpoints of a training run between chunks, with a sha256 manifest per step.

A checkpoint folder (`OUT/checkpoints/`) holds one sub-folder per saved step, named by the number
of iterations done, written by orbax-checkpoint's `CheckpointManager` (synchronous saves, the
last `max_to_keep` kept). Each step holds three orbax items:

    state/     the whole vmapped `TrainState`: every non-empty leaf, leading axis [S] (seeds);
               typed PRNG keys are stored as their uint32 key data [S, ..., 2]
    history/   the metrics gathered so far: numpy arrays [S, iterations] and [S, evaluations]
    run/       JSON: the run's config and, for checking what is restored, the state's leaf paths,
               shapes and dtypes and the metric names
    manifest.json   sha256 of every other file of the step, written after orbax finished the step
               (a temporary file renamed into place), so a step without it was never completed

`Checkpoints.restore` takes the latest step whose files match its manifest. A step that lacks its
manifest, whose manifest is unreadable, or one of whose files is missing, changed or unlisted is
damaged: it is named in a `CheckpointWarning` and the previous step is tried. With no intact step
left it raises `CheckpointError`. Nothing is read from a damaged step. `quarantine` renames damaged
steps to `N.damaged` (nothing is deleted), so that a resumed run can save step N again.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

MANIFEST = "manifest.json"
CALLS = "calls.json"  # beside the steps: each call that trained the run (`write_calls`)
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """No intact checkpoint to restore, or checkpoints of another run (then `differences` maps each config
    key that differs to its `(stored, asked)` values)."""

    def __init__(self, message: str, differences: dict | None = None):
        super().__init__(message)
        self.differences = differences or {}


class CheckpointWarning(UserWarning):
    """A damaged checkpoint step was skipped."""


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _leaves(tree) -> tuple[list[str], list]:
    """Paths ('.policy_params["head"]["bias"]') and leaves of `tree`."""
    pairs = jax.tree_util.tree_leaves_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in pairs], [x for _, x in pairs]


def _describe(tree) -> list[list]:
    """[path, shape, dtype] of every leaf; typed keys as 'key<impl>'."""
    paths, leaves = _leaves(tree)
    return [[p, list(np.shape(x)), str(x.dtype)] for p, x in zip(paths, leaves, strict=True)]


def _payload(tree) -> dict:
    """The non-empty leaves of `tree` named by index ('00012'), typed keys as their key data (uint32).
    (orbax cannot store zero-size arrays, e.g. an MLP policy's empty carry [S, B, 0].)"""
    _, leaves = _leaves(tree)
    out = {}
    for i, x in enumerate(leaves):
        x = jax.random.key_data(x) if _is_key(x) else x
        if np.size(x):
            out[f"{i:05d}"] = x
    return out


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, as hex, read in blocks of 1 MiB."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(step_dir: Path) -> list[str]:
    """Relative paths of the files of a step, the manifest (and its temporary) left out."""
    return sorted(str(p.relative_to(step_dir)) for p in step_dir.rglob("*")
                  if p.is_file() and p.name not in (MANIFEST, MANIFEST + ".tmp"))


def write_manifest(step_dir: Path, step: int) -> Path:
    """Writes `step_dir/manifest.json` {"step", "files": {relative path: sha256}} atomically."""
    manifest = {"format_version": FORMAT_VERSION, "step": step,
                "files": {name: file_sha256(step_dir / name) for name in _files(step_dir)}}
    tmp = step_dir / (MANIFEST + ".tmp")
    with open(tmp, "w") as f:
        json.dump(manifest, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, step_dir / MANIFEST)
    return step_dir / MANIFEST


def verify(step_dir: Path) -> str | None:
    """None if every file of the step matches its manifest, else why not (naming the file)."""
    path = step_dir / MANIFEST
    if not path.is_file():
        return f"{path} is missing (the save did not finish)"
    try:
        manifest = json.loads(path.read_text())
        listed = manifest["files"]
        if not isinstance(listed, dict) or not listed:
            raise TypeError("no files listed")
    except (ValueError, KeyError, TypeError) as err:
        return f"{path} is unreadable ({type(err).__name__}: {err})"
    for name, digest in listed.items():
        if not (step_dir / name).is_file():
            return f"{step_dir / name} is missing"
        if file_sha256(step_dir / name) != digest:
            return f"{step_dir / name} does not match its sha256 in {path}"
    unlisted = sorted(set(_files(step_dir)) - set(listed))
    if unlisted:
        return f"{step_dir / unlisted[0]} is not listed in {path}"
    return None


class Checkpoints:
    """Saves and restores `(state, metrics, config)` of a run under `directory` (see the module docstring)."""

    def __init__(self, directory, max_to_keep: int = 2):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = Path(directory).absolute()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.max_to_keep = max_to_keep
        self._manager = None

    @property
    def manager(self):
        """orbax's CheckpointManager of `directory`, made (and orbax imported, ~0.3 s) at first use, so that a
        run's start-up does not wait for it."""
        if self._manager is None:
            import orbax.checkpoint as ocp

            options = ocp.CheckpointManagerOptions(max_to_keep=self.max_to_keep, create=True,
                                                   cleanup_tmp_directories=True, enable_async_checkpointing=False)
            self._manager = ocp.CheckpointManager(self.directory, options=options)
        return self._manager

    def close(self) -> None:
        if self._manager is not None:
            self._manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def steps(self) -> list[int]:
        """The saved steps (iterations done), ascending, intact or not."""
        return steps_in(self.directory)

    def save(self, step: int, state, metrics: dict, config: dict) -> Path:
        """Saves the vmapped `state` (a pytree, leading axis [S]), `metrics` {group: {name: array}} and the
        JSON-able `config` as step `step`, then its manifest. Returns the step's folder."""
        names = [[g, n] for g in sorted(metrics) for n in sorted(metrics[g])]
        run = {"format_version": FORMAT_VERSION, "step": step, "config": config, "state": _describe(state),
               "metrics": names}
        history = {f"{i:05d}": np.asarray(metrics[g][n]) for i, (g, n) in enumerate(names)}
        return self.write(step, jax.device_get(_payload(state)), history, run)

    def write(self, step: int, state: dict, history: dict, run: dict) -> Path:
        """Writes step `step` from its three items as `read` returns them, then its manifest."""
        if step in self.steps():
            raise CheckpointError(f"{self.directory / str(step)} exists already; quarantine it before saving again")
        import orbax.checkpoint as ocp

        args = ocp.args.Composite(state=ocp.args.StandardSave(state), history=ocp.args.StandardSave(history),
                                  run=ocp.args.JsonSave(run))
        if not self.manager.save(step, args=args, force=True):
            raise CheckpointError(f"orbax refused to save step {step} in {self.directory}")
        self.manager.wait_until_finished()
        return write_manifest(self.directory / str(step), step).parent

    def read(self, step: int) -> tuple[dict, dict, dict]:
        """The raw items of an intact step: state leaves {index: numpy array} (keys as uint32 key data),
        metrics {index: numpy array} and the run JSON (whose "state" and "metrics" name the indices).
        CheckpointError if the step is damaged."""
        reason = verify(self.directory / str(step))
        if reason is not None:
            raise CheckpointError(f"checkpoint step {step} is damaged: {reason}")
        return self._items(step)

    def _items(self, step: int) -> tuple[dict, dict, dict]:
        import orbax.checkpoint as ocp

        args = ocp.args.Composite(state=ocp.args.StandardRestore(), history=ocp.args.StandardRestore(),
                                  run=ocp.args.JsonRestore())
        try:
            items = self.manager.restore(step, args=args)
        except Exception as err:  # intact files that orbax cannot read: another format or version
            raise CheckpointError(f"{self.directory / str(step)} could not be read ({type(err).__name__}: "
                                  f"{(str(err).strip().splitlines() or [''])[0][:200]})") from err
        as_numpy = lambda d: {k: np.asarray(v) for k, v in d.items()}
        return as_numpy(items["state"]), as_numpy(items["history"]), items["run"]

    def restore(self, state_like, config: dict | None = None, defaults: dict | None = None):
        """`(step, state, metrics, config)` of the latest intact step.

        `state_like`: a state of the same structure (e.g. the run's `init` output): its shapes,
        dtypes and key types define what is read, and its zero-size leaves are reused. If `config` is
        given, the stored one must equal it, except that a key the stored config lacks matches where
        `config` holds its value in `defaults` (a setting added after the checkpoint was written,
        whose default is the old behaviour). Damaged steps are skipped with a `CheckpointWarning`;
        `CheckpointError` if none is intact or the checkpoint belongs to another run.
        """
        steps = self.steps()
        if not steps:
            raise CheckpointError(f"no checkpoint to restore in {self.directory}")
        damaged = []
        for step in reversed(steps):
            reason = verify(self.directory / str(step))
            if reason is not None:
                damaged.append(f"step {step}: {reason}")
                warnings.warn(f"checkpoint step {step} is damaged, skipped: {reason}", CheckpointWarning,
                              stacklevel=2)
                continue
            return (step,) + self._read(step, state_like, config, defaults or {})
        raise CheckpointError(f"no intact checkpoint in {self.directory}: " + "; ".join(damaged))

    def _read(self, step: int, state_like, config, defaults: dict):
        where = self.directory / str(step)
        saved, history, run = self._items(step)
        if config is not None:
            stored = {**{k: defaults[k] for k in config if k in defaults}, **run["config"]}
            if stored != config:
                differences = {k: (stored.get(k), config.get(k)) for k in sorted(set(config) | set(stored))
                               if config.get(k) != stored.get(k)}
                detail = ", ".join(f"{k}: {there!r} there, {here!r} here"
                                   for k, (there, here) in list(differences.items())[:4])
                raise CheckpointError(f"{where} was written by another run ({detail}); resume with the same "
                                      f"options or choose another output folder", differences)
        expected = {k: (v.shape, v.dtype) for k, v in jax.eval_shape(_payload, state_like).items()}
        if run["state"] != _describe(state_like) or {k: (v.shape, v.dtype) for k, v in saved.items()} != expected:
            raise CheckpointError(f"{where} holds a training state of another structure than this run's")
        leaves = []
        for i, like in enumerate(jax.tree.leaves(state_like)):
            x = saved.get(f"{i:05d}")
            if x is None:  # a zero-size leaf: nothing was stored
                x = like
            elif _is_key(like):
                x = jax.random.wrap_key_data(jnp.asarray(x), impl=jax.random.key_impl(like))
            else:  # uncommitted, like `init`'s outputs, so that the jitted chunk is the same program
                x = jnp.asarray(x)
            leaves.append(x)
        metrics = {}
        for i, (group, name) in enumerate(run["metrics"]):
            metrics.setdefault(group, {})[name] = history[f"{i:05d}"]
        return jax.tree.unflatten(jax.tree.structure(state_like), leaves), metrics, run["config"]

    def quarantine(self, after: int | None) -> list[Path]:
        """Renames every step newer than `after` (all if None) to `N.damaged` (or `N.damaged-K`); returns them."""
        moved = []
        for step in self.steps():
            if after is None or step > after:
                src = self.directory / str(step)
                dst, k = self.directory / f"{step}.damaged", 1
                while dst.exists():
                    dst, k = self.directory / f"{step}.damaged-{k}", k + 1
                os.replace(src, dst)
                moved.append(dst)
        if moved:  # orbax caches its list of steps
            self.manager.reload()
        return moved


def read_calls(directory) -> list[dict]:
    """The calls that have trained the run checkpointed in `directory` (`write_calls`); [] if none yet."""
    path = Path(directory) / CALLS
    try:
        calls = json.loads(path.read_text())["calls"]
        for c in calls:
            int(c["from_iteration"]), int(c["to_iteration"]), float(c["seconds"]), str(c["device"])
    except FileNotFoundError:
        return []
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path} is not a list of calls ({type(e).__name__}: {e}); move it aside to resume "
                              f"(it only records the run's history)") from e
    return calls


def write_calls(directory, calls: list[dict]) -> None:
    """Writes `directory/calls.json` (a temporary file renamed into place). One entry per call of
    `run_training` on this run, in order: `from_iteration` (where it started: 0, or the step it resumed
    from), `to_iteration` (the last step it saved), `seconds` (its wall seconds from its start to that
    save, compilation included) and `device`. The file is not part of any step: a restore ignores it."""
    path = Path(directory) / CALLS
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"calls": calls}, indent=1))
    os.replace(tmp, path)


def steps_in(directory) -> list[int]:
    """Integer-named sub-folders of `directory` (the saved steps), ascending; [] if it does not exist."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.is_dir() and p.name.isdigit())
