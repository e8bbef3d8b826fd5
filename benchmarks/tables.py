"""The LSTM policy against the MLP, and both against the raw env limit, as a markdown table drawn from
the committed result JSONs (`results/train_throughput_*.json`, `results/env_throughput_*.json`).

    python benchmarks/tables.py --device H100                  # every pair measured on an H100
    python benchmarks/tables.py --device H200 --since 2026-12-17

One row per file and (task, envs, Fisher fraction) where that file holds both `rl` (MLP) and
`rl+lstm` at train_throughput.py's other defaults: a pair timed in one process, so its ratio is like
for like. Every such pair is listed, oldest file first, with the file's date and source commit: a
later file may time older code (a before-and-after check), so nothing is dropped as superseded.
"LSTM extra" is LSTM s/iteration over MLP s/iteration minus one (issue 3's goal: at most 10%).
"/ raw" divides training env steps/s by the raw env steps/s (`env_throughput.py --raw`: random
actions, no wrapper) at the same task and batch on the same device kind, from the newest file that
has it (goal: at least one half). Files of one device kind only (`--device`: a substring of the
JSON's device kind, or `cpu`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from plots import DEFAULTS, RESULTS, at_defaults, device_matches  # noqa: E402

PAIR = ("rl", "rl+lstm")
HEADER = ["| task | envs | Fisher | MLP s / iter | LSTM s / iter | LSTM extra | MLP steps/s | LSTM steps/s "
          "| raw env steps/s | MLP / raw | LSTM / raw | date, commit | sources |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]


def _files(results_dir: Path, device: str, since: str):
    """(date, path, data) of the result files of the device kind dated `since` or later, oldest first."""
    out = []
    for path in sorted(Path(results_dir).glob("*.json")):
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("results"), list):
            continue
        if device_matches(data.get("device", {}), device) and str(data.get("date", "")) >= since:
            out.append((str(data.get("date", "")), path, data))
    return sorted(out, key=lambda f: f[0])


def pairs(results_dir: Path, device: str, since: str = "") -> list[dict]:
    """Each file's MLP/LSTM pairs: dicts of task, envs, fisher, mlp, lstm (rows), date, commit, source."""
    out = []
    for date, path, data in _files(results_dir, device, since):
        if not path.name.startswith("train_throughput"):
            continue
        found: dict[tuple, dict] = {}
        for r in data["results"]:
            if not isinstance(r, dict) or r.get("method") not in PAIR or "seconds_per_iteration" not in r:
                continue
            r = {**DEFAULTS, **{k: v for k, v in r.items() if v is not None}}
            if data["device"].get("platform") != "cpu":
                r["cpu_batch_chunk"] = None  # recorded on the GPU too, where it does nothing
            if not at_defaults(r, "fisher_fraction"):
                continue
            key = (r["task"], r["num_envs"], r["fisher_fraction"])
            found.setdefault(key, {})[r["method"]] = r
        for (task, envs, fisher), pair in found.items():
            if len(pair) == 2:
                out.append({"task": task, "envs": envs, "fisher": fisher, "mlp": pair["rl"], "lstm": pair["rl+lstm"],
                            "date": date, "commit": str(data.get("commit") or "")[:7], "source": path.name})
    return out


def raw_limits(results_dir: Path, device: str, since: str = "") -> dict[tuple[str, int], tuple[float, str]]:
    """{(task, batch): (raw env steps/s, source file)}, the newest file's where several have it."""
    out = {}
    for _, path, data in _files(results_dir, device, since):
        if not path.name.startswith("env_throughput"):
            continue
        for r in data["results"]:
            if isinstance(r, dict) and r.get("variant") == "raw" and r.get("cpu_batch_chunk") is None \
                    and "steps_per_s" in r:
                out[(r["task"], r["batch_size"])] = (r["steps_per_s"], path.name)
    return out


def _steps(x: float) -> str:
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.0f}K"


def table(results_dir: Path, device: str, since: str = "") -> str:
    """The markdown table: a header and one line per pair, oldest file first."""
    limits = raw_limits(results_dir, device)  # a limit is a property of the env: any date
    lines = list(HEADER)
    for p in pairs(results_dir, device, since):
        mlp, lstm = p["mlp"], p["lstm"]
        extra = lstm["seconds_per_iteration"] / mlp["seconds_per_iteration"] - 1
        limit = limits.get((p["task"], p["envs"]))
        sources = [p["source"]]
        if limit:
            fractions = [f"{r['env_steps_per_second'] / limit[0]:.2f}" for r in (mlp, lstm)]
            limit_text = _steps(limit[0])
            sources.append(limit[1])
        else:
            fractions, limit_text = ["", ""], "not measured"
        lines.append(f"| {p['task']} | {p['envs']} | {p['fisher']:g} | {mlp['seconds_per_iteration']:.3f} "
                     f"| {lstm['seconds_per_iteration']:.3f} | {100 * extra:+.1f}% "
                     f"| {_steps(mlp['env_steps_per_second'])} | {_steps(lstm['env_steps_per_second'])} "
                     f"| {limit_text} | {fractions[0]} | {fractions[1]} | {p['date'][:10]}, {p['commit'] or '?'} "
                     f"| {', '.join(sources)} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="H100", help="a substring of the JSONs' device kind, or cpu")
    parser.add_argument("--since", default="", help="training files of this ISO date or later only")
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    print(table(args.results, args.device, args.since))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
