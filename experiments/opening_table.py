"""Print the table that opens experiments/REPORT.md: Table 1's 8 tasks x 5 methods, ours beside the paper's.

    python3 experiments/opening_table.py [FOLDER ...]

Each FOLDER is a results folder of `simile-jax reproduce` (its index.json); a (task, method) found in
several comes from the first that has it. Without folders, DEFAULT_FOLDERS: the GPU grid first
(issue 39), then its cells run with MuJoCo's C library (on our CPU, then on the GPU machine's
CPUs), the classic Table 1 and the BC reruns against today's demonstrations. A run still going
(its `TASK/METHOD/metrics.csv` written, not yet in the index) shows as "running" with the
iterations it has done.
The `[mjx_cpu]` rows (a CPU budget, not the protocol) are left out on purpose.

A cell: our normalised score ((score - random) / (expert - random), with our expert's and random
policy's returns on our task) as the mean over seeds +- the half-width of the 95% Student t interval
over seeds, and in brackets the final return's mean +- std over seeds (each seed's mean over its
evaluation episodes); the paper's Table 1 normalised by its own expert and random rows; the folder and the
device of the run. BC cells add the mean-action score (the policy's mean action instead of a sample).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from simile_jax import report

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_FOLDERS = ("table1_gpu", "table1_cpu_mujoco", "table1_gpuhost_mujoco", "table1", "table1_bc_cpu_new_experts",
                   "table1_walker2d_bc_cpu")
TASKS = ("cartpole", "acrobot", "mountaincar", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")
METHODS = ("bc", "irl", "irl+simile", "gail", "gail+simile")


def device_name(summary: dict) -> str:
    """'CPU', or the GPU's model ('H100', 'H200') from the run's recorded environment; every call's,
    joined by '+', for a run trained over calls on several kinds ('H100+H200'); ', MuJoCo C' added for
    a run on MuJoCo's C library (`--backend mujoco`)."""
    devices = [c["device"] for c in summary.get("calls", [])] or [summary.get("environment", {}).get("device", "?")]
    names = []
    for device in devices:
        if device.startswith("cpu"):
            name = "CPU"
        else:
            words = device.split(":", 1)[-1].replace("NVIDIA", "").split()
            name = words[0] if words else device
        if name not in names:
            names.append(name)
    return "+".join(names) + (", MuJoCo C" if summary.get("backend") == "mujoco" else "")


def mean_action_scores(folder: Path, results) -> dict[tuple[str, str], list[float]]:
    """Normalised mean-action returns per seed from `folder/mean_action.jsonl`, one line per policy of
    `simile-jax eval --policy FOLDER/TASK/METHOD/policies/seed_N --deterministic` (for runs older than
    the summary's own `normalized_score_mean_action`); {} if the file is absent."""
    path = folder / "mean_action.jsonl"
    scores: dict[tuple[str, str], list[float]] = {}
    if not path.exists():
        return scores
    for line in path.read_text().splitlines():
        row = json.loads(line)
        task, method = Path(row["policy"]).parts[-4:-2]
        summary = results.get((task, method))
        if summary is None or row["env"] != task:
            continue
        expert, random = summary["expert_score"], summary["random_score"]
        scores.setdefault((task, method), []).append((row["return_mean"] - random) / (expert - random))
    return scores


def collect(folders: list[Path]) -> dict[tuple[str, str], tuple[dict, str]]:
    """`{(task, method): (summary, folder name)}`, the first folder that has a run winning."""
    found = {}
    for folder in folders:
        results = report.load_results(folder)
        extra = mean_action_scores(folder, results)
        for key, summary in results.items():
            if key in extra and "normalized_score_mean_action" not in summary:
                summary = {**summary, "normalized_score_mean_action": {"values": extra[key]}}
            found.setdefault(key, (summary, folder.name))
    return found


def running(folders: list[Path], found) -> dict[tuple[str, str], tuple[int, str]]:
    """`{(task, method): (iterations done, folder name)}` of the runs not in `found` whose
    `TASK/METHOD/metrics.csv` (one row per seed and iteration) some folder holds, the first winning."""
    going = {}
    for folder in folders:
        for path in sorted(folder.glob("*/*/metrics.csv")):
            key = (path.parent.parent.name, path.parent.name)
            if key in found or key in going:
                continue
            with path.open() as f:
                iterations = [int(row["iteration"]) for row in csv.DictReader(f)]
            if iterations:
                going[key] = (max(iterations), folder.name)
    return going


def cell(task: str, method: str, found, going=None) -> str:
    paper = report.paper_normalized(task, method)
    paper_s = f"paper {paper:.3f}" if paper is not None else "paper n/a"
    if (task, method) in (going or {}):
        iterations, folder = going[(task, method)]
        return f"running, {iterations} iterations so far; {paper_s}; `{folder}`"
    if (task, method) not in found:
        return f"not run; {paper_s}"
    summary, folder = found[(task, method)]
    values = summary["normalized_score"]["values"]
    mean, half = report.confidence_interval(values)
    returns = summary["final_return"]
    extra = [f"return {returns['mean']:,.0f} +- {returns['std']:,.0f}"]
    mean_action = summary.get("normalized_score_mean_action")
    if mean_action:
        extra.append(f"mean action {report.confidence_interval(mean_action['values'])[0]:.3f}")
    ours = f"**{mean:.3f}** +- {half:.3f} ({'; '.join(extra)})"
    return f"{ours}; {paper_s}; `{folder}`, {device_name(summary)}, {len(values)} seeds"


def table(found, going=None) -> str:
    """The markdown table; `going`: `running`'s runs, shown where `found` has none."""
    lines = ["| task | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    for task in TASKS:
        lines.append(f"| {task} | " + " | ".join(cell(task, m, found, going) for m in METHODS) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if argv:
        folders = [Path(a) for a in argv]
    else:
        folders = [RESULTS / name for name in DEFAULT_FOLDERS if (RESULTS / name / "index.json").exists()]
    found = collect(folders)
    print(table(found, running(folders, found)))


if __name__ == "__main__":
    main(sys.argv[1:])
