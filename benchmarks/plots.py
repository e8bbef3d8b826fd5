"""Plots of how cost grows with the number of envs, the rollout length and the LSTM width, drawn
from the committed result JSONs (`results/env_throughput_*.json`, `results/train_throughput_*.json`).

    python benchmarks/plots.py                       # the H100's figures into benchmarks/figures/
    python benchmarks/plots.py --device cpu --out /tmp/figures
    python benchmarks/plots.py --since 2026-12-14      # files of that date or later only

Only rows measured on one device kind are drawn (`--device`: a substring of the JSON's device
kind, or `cpu`). Where several files hold the same measurement (task, method, envs, rollout
length, width, Fisher fraction, LSTM unroll), the newest file's row is drawn. Each figure's
sources go to `SOURCES_<device>.md` beside the PNGs; a figure (or a task's panel) with fewer than
two points on every line is skipped and said so.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

RESULTS = Path(__file__).parent / "results"

# the defaults of train_throughput.py's rows: a row is "at the defaults" when it has these
DEFAULTS = {"rollout_length": 50, "hidden_size": 100, "fisher_fraction": 1.0, "lstm_unroll": 1}


def device_matches(device: dict, wanted: str) -> bool:
    if wanted == "cpu":
        return device.get("platform") == "cpu"
    return device.get("platform") != "cpu" and wanted.lower() in str(device.get("kind", "")).lower()


def load_rows(results_dir: Path, device: str, since: str = "") -> tuple[list[dict], list[dict]]:
    """(env rows, training rows) of the device from files dated `since` (an ISO date or time) or
    later, each row with its file name under `source`; the newest file's row wins for each measurement."""
    env, train = {}, {}
    files = []
    for path in sorted(results_dir.glob("*.json")):
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not device_matches(data.get("device", {}), device):
            continue
        if str(data.get("date", "")) < since:
            continue
        files.append((str(data.get("date", "")), path, data))
    for _, path, data in sorted(files, key=lambda f: f[0]):  # oldest first: newer rows overwrite
        rows = data.get("results")
        on_cpu = data["device"].get("platform") == "cpu"
        for row in rows if isinstance(rows, list) else []:
            if not isinstance(row, dict) or "task" not in row:
                continue
            row = dict(row, source=path.name)
            if not on_cpu:  # the env's CPU group size is recorded on the GPU too, where it does nothing
                row["cpu_batch_chunk"] = None
            if path.name.startswith("env_throughput") and "steps_per_s" in row:
                key = (row["task"], row["variant"], row["batch_size"], row.get("cpu_batch_chunk"))
                env[key] = row
            elif path.name.startswith("train_throughput") and "seconds_per_iteration" in row:
                row = {**DEFAULTS, **{k: v for k, v in row.items() if v is not None}}
                key = (row["task"], row["method"], row["num_envs"], row["rollout_length"], row["hidden_size"],
                       row["fisher_fraction"], row["lstm_unroll"], row.get("cpu_batch_chunk"), row.get("devices"))
                train[key] = row
    return list(env.values()), list(train.values())


def at_defaults(row: dict, *free: str) -> bool:
    """At train_throughput.py's defaults except `free`, unchunked and on the default device (no mesh)."""
    return (all(row[k] == v for k, v in DEFAULTS.items() if k not in free)
            and row.get("cpu_batch_chunk") is None and row.get("devices") is None)


def lines_by_num_envs(env_rows, train_rows) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """{task: {line label: [(num envs, env steps/s, source file)]}}: the raw and wrapped env, and each
    method at the defaults."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in env_rows:
        if r.get("cpu_batch_chunk") is None:
            out[r["task"]][f"env ({r['variant']})"].append((r["batch_size"], r["steps_per_s"], r["source"]))
    for r in train_rows:
        if at_defaults(r):
            out[r["task"]][f"train: {r['method']}"].append((r["num_envs"], r["env_steps_per_second"], r["source"]))
    return {task: {k: sorted(v) for k, v in lines.items()} for task, lines in out.items()}


def lines_by(param: str, train_rows) -> dict[str, list[tuple[float, float]]]:
    """{"task method, N envs": [(param value, seconds per iteration, source file)]} for rows at the
    defaults but `param`."""
    out = defaultdict(list)
    for r in train_rows:
        if at_defaults(r, param):
            out[f"{r['task']} {r['method']}, {r['num_envs']} envs"].append(
                (r[param], r["seconds_per_iteration"], r["source"]))
    return {k: sorted(v) for k, v in out.items()}


def _drawable(lines: dict) -> dict:
    return {k: v for k, v in lines.items() if len({p[0] for p in v}) >= 2}


def _sources(lines: dict) -> list[str]:
    return sorted({p[2] for points in lines.values() for p in points})


def plot(results_dir: Path, device: str, out: Path, since: str = "") -> list[str]:
    """Writes the PNGs and SOURCES.md into `out`; returns the names of the figures written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env_rows, train_rows = load_rows(results_dir, device, since)
    out.mkdir(parents=True, exist_ok=True)
    written, sources = [], []
    tag = device.lower().replace(" ", "_")

    # a task is drawn where one of its lines has two batch sizes; its one-point lines are drawn beside
    by_envs = {task: lines for task, lines in lines_by_num_envs(env_rows, train_rows).items() if _drawable(lines)}
    if by_envs:
        fig, axes = plt.subplots(1, len(by_envs), figsize=(5 * len(by_envs), 4), squeeze=False)
        for ax, (task, lines) in zip(axes[0], sorted(by_envs.items()), strict=True):
            for label, points in sorted(lines.items()):
                xs, ys, _ = zip(*points, strict=True)
                ax.plot(xs, ys, "o--" if label.startswith("env") else "o-", label=label)
            ax.set(xscale="log", yscale="log", xlabel="envs (batch)", ylabel="env steps / s", title=task)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        name = f"{tag}_num_envs.png"
        fig.suptitle(f"{device}: env steps/s against the number of envs (T=50, width 100)")
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
        sources.append((name, sorted({f for lines in by_envs.values() for f in _sources(lines)})))
    else:
        print("num envs: fewer than two batch sizes for every line; no figure")

    for param, xlabel in (("rollout_length", "rollout length T (steps per iteration)"),
                          ("hidden_size", "LSTM / MLP width (units)")):
        lines = _drawable(lines_by(param, train_rows))
        if not lines:
            print(f"{param}: fewer than two values for every line; no figure")
            continue
        fig, ax = plt.subplots(figsize=(5.5, 4))
        for label, points in sorted(lines.items()):
            xs, ys, _ = zip(*points, strict=True)
            ax.plot(xs, ys, "o-", label=label)
        ax.set(xscale="log", xlabel=xlabel, ylabel="seconds per iteration", title=f"{device}: cost against {param}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        name = f"{tag}_{param}.png"
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
        sources.append((name, _sources(lines)))

    command = f"python benchmarks/plots.py --device {device}" + (f" --since {since}" if since else "")
    text = ["# Sources of the figures", "", f"Drawn by `{command}` from `benchmarks/results/` (the newest "
            "file's row for each measurement).", ""]
    text += [f"- `{name}`: " + ", ".join(f"`results/{f}`" for f in files) for name, files in sources]
    if written:
        (out / f"SOURCES_{tag}.md").write_text("\n".join(text) + "\n")
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="H100", help="'cpu', or a substring of the GPU's device kind")
    parser.add_argument("--since", default="", help="only files dated this ISO date (or time) or later")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "figures")
    args = parser.parse_args(argv)
    for name in plot(args.results, args.device, args.out, args.since):
        print(args.out / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
