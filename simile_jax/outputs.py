"""What a run writes and records: its output folder, live metric logs, learning curve, final policies,
evaluation.json, and the provenance (device, versions, commit) every result file holds.

The run loops (`runner`) call these; so do the experiment and benchmark scripts.
"""

from __future__ import annotations

import csv
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import simile_jax
from simile_jax import envs, policy_io


def source_commit() -> str | None:
    """The git commit of the simile_jax source that runs (with "+dirty" if it has uncommitted changes),
    or None outside a git checkout. ``$SIMILE_JAX_COMMIT``, when set, wins: a copy of the tree whose
    ``.git`` is not the source's (as on the GPU machine) names its commit so."""
    import os
    import subprocess

    if os.environ.get("SIMILE_JAX_COMMIT"):
        return os.environ["SIMILE_JAX_COMMIT"]

    root = Path(simile_jax.__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "simile_jax"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


SOURCE_COMMIT = source_commit()  # read once, when this process imports the code it runs


def device_name() -> str:
    """'platform:kind' of the first device ('gpu:NVIDIA H100 80GB HBM3', 'cpu:cpu')."""
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', '')}"


def environment_info() -> dict:
    """Device, versions, source commit and host: written into every result file."""
    from importlib.metadata import version

    import flax
    import optax

    return {"device": device_name(), "num_devices": jax.device_count(),
            "jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__, "brax": version("brax"),
            "simile_jax": simile_jax.__version__, "commit": SOURCE_COMMIT, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


class OutputError(ValueError):
    """An output folder that cannot be made or written to."""


def writable_folder(folder) -> Path:
    """`folder`, made with its parents if missing, after checking that a file can be written in it; before any
    work, so that a run does not compute for minutes and then fail to save. FileExistsError if `folder` or a
    parent is a file, OutputError (the system's reason) if it cannot be made or written to."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"output folder {folder} is a file, not a folder; choose another folder")
    for parent in folder.parents:
        if parent.exists():
            if not parent.is_dir():
                raise FileExistsError(f"output folder {folder} cannot be made: {parent} is a file, not a folder; "
                                      f"choose another folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise OutputError(f"cannot write in {folder} ({err.strerror}); choose a folder you can write to") from None
    return folder


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Creates `out` (`writable_folder`); refuses a folder that already holds results unless `overwrite`, which
    writes into it (never deletes: `OutputFolder` is what replaces a run)."""
    out = Path(out)
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"output folder {out} already holds files; pass --overwrite to write into it "
                              f"(nothing is deleted) or choose another folder")
    return writable_folder(out)


class OutputFolder:
    """The folder of a new run, as a context: `with OutputFolder(out, overwrite) as folder: ...`.

    On entry `out` is checked and made (`writable_folder`). A folder that holds files is refused
    (FileExistsError) unless `overwrite`, which replaces the earlier run as a whole: it is moved aside
    to the sibling `.NAME.replaced` and `out` starts empty. `commit()` (the CLI calls it once the
    new run's first chunk is written) deletes the earlier run; leaving the block without an exception
    commits too. An exception (or Ctrl-C) before the commit removes what the new run wrote and moves
    the earlier run back (`restored` is then True), so a new run that fails to start loses nothing.
    A process killed before its commit leaves `.NAME.replaced` beside `out`: the next `overwrite`
    refuses until it is moved back or deleted.
    """

    def __init__(self, out, overwrite: bool):
        self.path = Path(out)
        self.overwrite = overwrite
        self.aside = self.path.with_name(f".{self.path.name}.replaced")
        self.committed = True
        self.restored = False

    def __enter__(self) -> OutputFolder:
        out, aside = self.path, self.aside
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"output folder {out} is a file, not a folder; choose another folder")
        holds_files = out.is_dir() and any(out.iterdir())
        if holds_files and not self.overwrite:
            raise FileExistsError(f"output folder {out} already holds files; pass --overwrite to replace that run "
                                  f"(it is kept until the new one has written its first chunk) or choose another "
                                  f"folder")
        if holds_files:
            if aside.exists():
                raise FileExistsError(f"{aside} holds a run that an earlier --overwrite of {out} moved aside and did "
                                      f"not finish replacing; move it back to {out} or delete it, then run again")
            try:
                out.rename(aside)
            except OSError as err:
                raise OutputError(f"--overwrite cannot move the earlier run in {out} aside to {aside} "
                                  f"({err.strerror}); delete it yourself or choose another folder") from None
            self.committed = False
        try:
            writable_folder(out)
        except BaseException:
            self._restore()
            raise
        return self

    def commit(self) -> None:
        """Deletes the earlier run (once; nothing to do if there was none)."""
        if not self.committed:
            shutil.rmtree(self.aside)
            self.committed = True

    def _restore(self) -> None:
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
            self.aside.rename(self.path)
            self.committed, self.restored = True, True

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.commit()
        else:
            self._restore()


def summary_stats(x) -> dict:
    """`{"mean", "std", "values"}` of `x` (NaN ignored), as Python floats: a spread over seeds in a summary."""
    x = np.asarray(x, np.float64)
    return {"mean": float(np.nanmean(x)), "std": float(np.nanstd(x)), "values": [float(v) for v in x]}


def backend_entry(env) -> dict:
    """``{"backend": name}`` for an env whose physics backend is not the default (`envs.BACKENDS`), else {}:
    what run records (evaluation.json, checkpoints) add, so that those of MJX runs stay as they were."""
    backend = envs.backend_of(env)
    return {"backend": backend} if backend not in (None, envs.DEFAULT_BACKEND) else {}


class MetricsLog:
    """`metrics.csv`, `eval_curve.csv` and `tensorboard/seedI/` in `folder`, brought up to date after every chunk.

    `update(chunks)` takes the list of the run's metric chunks so far (`{"train": {name: [S, I]}, "eval":
    {...}}`, the newest last). Its first call writes them all afresh (a resumed run's earlier iterations
    come from its checkpoint, so rows a killed call wrote past that checkpoint are dropped, and the
    TensorBoard events are written again); later calls append the newest chunk. metrics.csv has one row
    per iteration and seed (iterations in order, seeds within), eval_curve.csv one per evaluation and seed.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.writers = None
        self.names = None

    def update(self, chunks: list[dict]) -> None:
        if self.writers is None:
            self._start(join_chunks(chunks) if len(chunks) > 1 else chunks[0])
        else:
            self._append(chunks[-1], mode="a")

    def _start(self, metrics: dict) -> None:
        from tensorboardX import SummaryWriter

        self.names = sorted(metrics["train"])
        seeds = np.shape(metrics["train"][self.names[0]])[0]
        shutil.rmtree(self.folder / "tensorboard", ignore_errors=True)
        self.writers = [SummaryWriter(str(self.folder / "tensorboard" / f"seed{s}")) for s in range(seeds)]
        self.iterations = 0
        self._append(metrics, mode="w")

    def _append(self, metrics: dict, mode: str) -> None:
        import io

        train_m = {n: np.asarray(metrics["train"][n]) for n in self.names}
        seeds, iters = train_m[self.names[0]].shape[:2]
        ev = {k: np.asarray(v) for k, v in metrics["eval"].items()}
        first = self.iterations + 1
        rows, curve = io.StringIO(), io.StringIO()
        writer, curve_writer = csv.writer(rows), csv.writer(curve)
        if mode == "w":
            writer.writerow(["seed", "iteration"] + self.names)
            curve_writer.writerow(["seed", "iteration", "return_mean", "return_std"])
        for i in range(iters):
            for s in range(seeds):
                writer.writerow([s, first + i] + [float(train_m[n][s, i]) for n in self.names])
        for e in range(ev["eval/iteration"].shape[1]):
            for s in range(seeds):
                curve_writer.writerow([s, int(ev["eval/iteration"][s, e]), float(ev["eval/return_mean"][s, e]),
                                       float(ev["eval/return_std"][s, e])])
        for name, text in (("metrics.csv", rows), ("eval_curve.csv", curve)):
            with open(self.folder / name, mode, newline="") as f:
                f.write(text.getvalue())
        for s, tb in enumerate(self.writers):
            for i in range(iters):
                for n in self.names:
                    value = float(train_m[n][s, i])
                    if np.isfinite(value):
                        tb.add_scalar(n, value, first + i)
            for e in range(ev["eval/iteration"].shape[1]):
                tb.add_scalar("eval/return_mean", float(ev["eval/return_mean"][s, e]), int(ev["eval/iteration"][s, e]))
            tb.flush()
        self.iterations += iters

    def close(self) -> None:
        for tb in self.writers or ():
            tb.close()
        self.writers = None


def join_chunks(chunks: list[dict]) -> dict:
    """Chunks of metrics (`{"train": {name: [S, I, ...]}, "eval": {...}}`) joined along the iteration
    axis. A metric the latest chunk has and an earlier one lacks (one added to the code after a
    checkpoint of a resumed run was written) is NaN over the earlier chunk's iterations."""
    joined = {}
    for group, latest in chunks[-1].items():
        joined[group] = {}
        for name, x in latest.items():
            parts = []
            for chunk in chunks:
                part = chunk[group].get(name)
                if part is None:
                    some = next(iter(chunk[group].values()))
                    part = np.full(np.shape(some)[:2] + np.shape(x)[2:], np.nan, np.float32)
                parts.append(np.asarray(part))
            joined[group][name] = np.concatenate(parts, axis=1)
    return joined


def write_train_csv(path: Path, train_metrics: dict, run_columns: dict) -> None:
    """Per-iteration metrics `{name: [R, I]}` of R runs as CSV, one row per run and iteration.

    `run_columns` `{column: R labels}` names the runs, e.g. `{"seed": range(R)}`; each row then holds
    those labels, the iteration (1..I) and every metric, columns sorted by name.
    """
    names = sorted(train_metrics)
    values = {n: np.asarray(train_metrics[n]) for n in names}
    runs, iters = values[names[0]].shape[:2]
    labels = {c: list(v) for c, v in run_columns.items()}
    for c, v in labels.items():
        if len(v) != runs:
            raise ValueError(f"run column {c!r} has {len(v)} labels for {runs} runs")
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(labels) + ["iteration"] + names)
        for r in range(runs):
            for i in range(iters):
                writer.writerow([labels[c][r] for c in labels] + [i + 1] + [float(values[n][r, i]) for n in names])


def write_metrics(out: Path, metrics: dict) -> None:
    """Per-iteration metrics of a whole run as `MetricsLog` writes them chunk by chunk: metrics.csv, eval_curve.csv
    and TensorBoard (seed 0..S-1)."""
    log = MetricsLog(out)
    try:
        log.update([{"train": metrics["train"], "eval": metrics["eval"]}])
    finally:
        log.close()


def plot_curve(out: Path, metrics: dict, title: str, expert_score: float | None = None,
               random_score: float | None = None) -> None:
    """Learning curve PNG `out/learning_curve.png`: evaluation return per seed (thin) and its mean (thick), with
    markers at the evaluations, from iteration 0, with the expert's and the random policy's returns as lines
    (so that one or two evaluations are readable against the range they could fall in)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = metrics["eval"]
    its = np.asarray(ev["eval/iteration"])
    ret = np.asarray(ev["eval/return_mean"])
    fig, ax = plt.subplots(figsize=(6, 4))
    seeds = ret.shape[0]
    if seeds > 1:
        for s in range(seeds):
            ax.plot(its[s], ret[s], color="C0", alpha=0.3, lw=1, marker=".", label="each seed" if s == 0 else None)
    ax.plot(its[0], ret.mean(0), color="C0", lw=2, marker="o", ms=4,
            label=f"mean over {seeds} seeds" if seeds > 1 else "one seed")
    if expert_score is not None:
        ax.axhline(expert_score, color="k", ls="--", lw=1, label="expert")
    if random_score is not None:
        ax.axhline(random_score, color="C3", ls=":", lw=1, label="random policy")
    ax.set_xlim(0, max(1, int(its.max())) * 1.05)
    ax.set_xlabel("iteration")
    ax.set_ylabel("true return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=100)
    plt.close(fig)


def save_final_policies(out: Path, policy_params, obs_stats, *, task: str, env, kind: str, hidden_size: int,
                        method: str, prev_action: bool = True) -> list[Path]:
    """Writes seed i's policy (leading axis [S] of `policy_params` and `obs_stats`) to
    `out/policies/seed_i`, loadable by `policy_io.load_policy` and `simile-jax eval --policy`
    (`prev_action`: see `policy_io.save_policy`).

    The folder is written whole beside the old one and then swapped in, so a run written again
    (resumed after it finished, or `--overwrite`) replaces its policies and a crash mid-write
    leaves the old ones."""
    out = Path(out)
    params, stats = jax.device_get((policy_params, obs_stats))
    seeds = jax.tree.leaves(params)[0].shape[0]
    final, fresh, old = out / "policies", out / "policies.writing", out / "policies.replaced"
    for leftover in (fresh, old):
        if leftover.exists():
            shutil.rmtree(leftover)
    for i in range(seeds):
        policy_io.save_policy(fresh / f"seed_{i}", jax.tree.map(lambda x: x[i], params),
                              jax.tree.map(lambda x: x[i], stats), task=task, kind=kind, hidden_size=hidden_size,
                              observation_size=env.observation_size, action_size=env.action_size,
                              discrete=env.discrete, extra={"trained_by": method, "seed_index": i},
                              prev_action=prev_action)
    if final.exists():
        final.rename(old)
    fresh.rename(final)
    if old.exists():
        shutil.rmtree(old)
    return [final / f"seed_{i}" for i in range(seeds)]


def write_evaluation(out: Path, summary: dict) -> Path:
    """`out/evaluation.json`: a run's summary as indented JSON; returns its path."""
    path = Path(out) / "evaluation.json"
    path.write_text(json.dumps(summary, indent=2))
    return path
