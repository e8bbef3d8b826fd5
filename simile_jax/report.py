"""Tables beside the paper's: Table 1 of SIMILE (copied in `anchors/simile_table1.csv`)."""

from __future__ import annotations

import csv
from pathlib import Path

ANCHORS = Path(__file__).parent / "anchors" / "simile_table1.csv"
_PAPER_TASK = {"cartpole": "CartPole", "acrobot": "Acrobot", "mountaincar": "MountainCar", "ant": "Ant",
               "halfcheetah": "HalfCheetah", "hopper": "Hopper", "humanoid": "Humanoid", "walker2d": "Walker2d"}
_PAPER_METHOD = {"bc": "BC", "irl": "IRL", "irl+simile": "IRL+SIMILE", "gail": "GAIL", "gail+simile": "GAIL+SIMILE",
                 "expert": "Expert", "random": "Random"}


def paper_table1() -> dict[tuple[str, str], tuple[float, float] | None]:
    """`{(task, method): (mean, std) or None where illegible}` from the SIMILE paper's Table 1."""
    rows = [line for line in ANCHORS.read_text().splitlines() if line and not line.startswith("#")]
    table = {}
    for row in csv.DictReader(rows):
        value = (float(row["mean"]), float(row["std"])) if row["mean"] else None
        table[(row["task"], row["method"])] = value
    return table


def table1_row(task: str, results: dict[str, dict]) -> str:
    """A markdown table: our mean +- std over seeds beside the paper's figure, per method."""
    paper = paper_table1()
    paper_task = _PAPER_TASK.get(task, task)
    lines = [f"| {task} | ours (mean +- std over seeds) | paper (Table 1) |", "|---|---|---|"]
    for key in ("expert", "random"):
        value = paper.get((paper_task, _PAPER_METHOD[key]))
        ours = ""
        first = next(iter(results.values()), {})
        if key == "expert" and "expert_score" in first:
            ours = f"{first['expert_score']:.2f} (demonstrations)"
        scored = [r for r in results.values() if "random_score" in r]
        if key == "random" and scored:
            ours = f"{scored[0]['random_score']:.2f} (uniform random actions)"
        lines.append(f"| {key} | {ours} | {_fmt(value)} |")
    for method, summary in results.items():
        ret = summary["final_return"]
        lines.append(f"| {method} | {ret['mean']:.2f} +- {ret['std']:.2f} | "
                     f"{_fmt(paper.get((paper_task, _PAPER_METHOD.get(method, method))))} |")
    return "\n".join(lines)


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value[0]:.2f} +- {value[1]:.2f}"
