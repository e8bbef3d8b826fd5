"""Print the tables of experiments/REPORT.md section 2 from a `reproduce --hidden` results folder.

    python3 experiments/hidden_table.py [experiments/results/hidden]

Scores are normalised ((score - random) / (expert - random)); each cell is the mean over seeds
+- the half-width of the 95% Student t interval over seeds (std with ddof 1). The shifted-dynamics
cells are normalised against the expert evaluated on the same shift, as `evaluation.json` holds them.
"""

import json
import sys
from pathlib import Path

from simile_jax.report import confidence_interval

METHODS = [  # (method folder, label, policy / classifier / fusion)
    ("bc", "BC", "MLP"),
    ("bc+simile", "BC+SIMILE", "LSTM"),
    ("gail", "GAIL", "MLP / MLP / none"),
    ("gail+lstm-policy", "GAIL, LSTM policy only", "LSTM / MLP / none"),
    ("gail+lstm-classifier", "GAIL, LSTM discriminator only", "MLP / LSTM / none"),
    ("gail+simile-nofusion", "GAIL+SIMILE without AdaBoost", "LSTM / LSTM / none"),
    ("gail+simile", "GAIL+SIMILE", "LSTM / LSTM / AdaBoost"),
    ("irl", "IRL", "MLP / MLP / none"),
    ("irl+simile", "IRL+SIMILE", "LSTM / LSTM / AdaBoost"),
]
TASKS = ["cartpole-po", "acrobot-po"]


def mean_halfwidth(values: list[float]) -> str:
    """'mean +- t half-width' of per-seed values (at least 2, at most 10)."""
    n = len(values)
    if not 2 <= n <= 10:
        raise ValueError(f"need 2 to 10 seeds for the t table, got {n}")
    mean, half = confidence_interval(values)
    return f"{mean:.3f} +- {half:.3f}"


def load(results: Path, task: str, method: str) -> dict | None:
    path = results / task / method / "evaluation.json"
    return json.loads(path.read_text()) if path.exists() else None


def main(results: Path) -> None:
    print("| method | policy / classifier / fusion | " + " | ".join(TASKS) + " |")
    print("|---|---|" + "---|" * len(TASKS))
    for method, label, parts in METHODS:
        cells = []
        for task in TASKS:
            run = load(results, task, method)
            cells.append(mean_halfwidth(run["normalized_score"]["values"]) if run else "not run")
        print(f"| {label} | {parts} | " + " | ".join(cells) + " |")

    print("\nIterations to 90% of the expert per seed (-1: never), seconds per iteration:")
    for task in TASKS:
        for method, label, _ in METHODS:
            run = load(results, task, method)
            if run and "convergence" in run:
                print(
                    f"  {task} {label}: {run['convergence']['iterations_to_90']}, "
                    f"{run['seconds_per_iteration']:.2f} s, {run['wall_seconds']:.0f} s in all"
                )

    print("\nShifted dynamics (normalised against the expert on the same shift):")
    for task in TASKS:
        for method, label, _ in METHODS:
            run = load(results, task, method)
            for name, shift in (run or {}).get("shifted", {}).items():
                returns = ", ".join(f"{v:.1f}" for v in shift["return"]["values"])
                print(
                    f"  {task} {name} {label}: expert {shift['expert_score']:.2f}, "
                    f"{mean_halfwidth(shift['normalized_score']['values'])} (returns {returns})"
                )


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "experiments/results/hidden"))
