"""The reading pilot's table (issue 38): one row per run folder of `simile-jax train`.

    python experiments/pilot_table.py experiments/results/pilot_cpu --task halfcheetah [--plot curves.png]
    python experiments/pilot_table.py experiments/results/pilot_gpu experiments/results/pilot_cpu --task hopper

Several folders make one table, each run named `FOLDER/RUN` (FOLDER: the folder's own name).

Per run: its seeds, the iterations done, the final evaluation (mean over seeds, +- std over the
episodes of one seed or over the seeds' means of several, and normalised by the demonstrations' expert
score and the random policy's), the mean of the last three evaluations (a
steadier figure than the last alone), the best evaluation, the first evaluated iteration at 90% of the expert,
the policy's entropy at the end and, for AdaBoost runs, how many of the window's positions carry the
policy's reward, `(sum w)^2 / sum w^2` of the per-step weights of the last checkpoint (W: all equal, as with
`fusion_reward="uniform"`); entropy and positions are means over seeds. Normalised figures are of the
mean over seeds.
Unfinished runs (no evaluation.json) are listed from their eval_curve.csv, marked as such.
`--group-seeds` takes folders `NAME`, `NAME-seed1`, ... (`experiments/pilot_cpu.sh` with `SEED=N
SUFFIX=-seedN`, one seed each) as the seeds of one run `NAME`.

`--classifier` adds, per run and block of iterations (BLOCKS), the means over seeds and iterations of
metrics.csv's classifier accuracies (on the policy's windows or steps, on the expert's, on held-out expert
data), the policy's reward a step and its entropy: what REPORT section 1b quotes of the classifiers.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

import numpy as np

from simile_jax import report

SEED_SUFFIX = re.compile(r"-seed\d+$")


def _folders(run) -> list[Path]:
    """A run is one folder, or several of one seed each (`--group-seeds`): their folders."""
    return list(run) if isinstance(run, (list, tuple)) else [run]


def _name(run, with_root: bool = False) -> str:
    """A folder's own name; a group of seed folders' name without its `-seedN`; `ROOT/NAME` with its root's."""
    first = _folders(run)[0]
    name = first.name if isinstance(run, Path) else SEED_SUFFIX.sub("", first.name)
    return f"{first.parent.name}/{name}" if with_root else name


def _curve(run) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """`iteration [E]`, `return_mean [E]`, `return_std [E]` and the number of seeds, from eval_curve.csv.

    The mean is over seeds; the spread is over the one seed's evaluation episodes, or over the seeds'
    means when there are several (the rows of the iterations every seed has reached, in every folder)."""
    curves = [report.read_curve(f / "eval_curve.csv") for f in _folders(run)]
    its = curves[0]["iteration"]
    for c in curves[1:]:
        its = np.intersect1d(its, c["iteration"])
    pick = lambda c, key: c[key][:, np.searchsorted(c["iteration"], its)]
    means = np.concatenate([pick(c, "return_mean") for c in curves])  # [S, E]
    stds = np.concatenate([pick(c, "return_std") for c in curves])
    reached = ~np.isnan(means).any(axis=0)
    its, means, stds = its[reached], means[:, reached], stds[:, reached]
    seeds = means.shape[0]
    std = stds[0] if seeds == 1 else means.std(axis=0)
    return its, means.mean(axis=0), std, seeds


def _mean_of(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _last_metric(run, name: str) -> float | None:
    """`name` at the last logged iteration of metrics.csv, the mean over seeds; None without it."""
    if len(_folders(run)) > 1:
        return _mean_of(_last_metric(f, name) for f in _folders(run))
    path = run / "metrics.csv"
    if not path.exists():
        return None
    rows = list(csv.DictReader(path.read_text().splitlines()))
    if not rows or name not in rows[-1]:
        return None
    last = max(int(r["iteration"]) for r in rows)
    return float(np.mean([float(r[name]) for r in rows if int(r["iteration"]) == last]))


def _effective_positions(run) -> float | None:
    """`(sum w)^2 / sum w^2` of the last checkpoint's per-step reward weights (AdaBoost runs), else None."""
    if len(_folders(run)) > 1:
        return _mean_of(_effective_positions(f) for f in _folders(run))
    meta_files = sorted((run / "checkpoints").glob("*/run/metadata"), key=lambda p: int(p.parts[-3]))
    config = json.loads(meta_files[-1].read_text())["config"] if meta_files else {}
    if config.get("fusion") != "adaboost":
        return None
    sys.path.insert(0, str(Path(__file__).parent))
    from run_alphas import run_alphas  # restores the checkpoint: jax and orbax, so only when needed

    weights = np.asarray(run_alphas(run)["step_weights"], np.float64)  # [S, W]
    if config.get("fusion_reward") == "uniform":  # the alphas fuse only the classifier's loss
        return float(weights.shape[1])
    return float(np.mean(weights.sum(axis=1) ** 2 / (weights**2).sum(axis=1)))  # mean over seeds


BLOCKS = ((1, 40), (41, 100), (101, 160), (161, 200))
CLASSIFIER_COLUMNS = (("classifier/policy_accuracy", "policy"), ("classifier/expert_accuracy", "expert"),
                      ("classifier/held_out_expert_accuracy", "held-out expert"), ("reward_mean", "reward a step"),
                      ("entropy", "entropy"))


def classifier_blocks(run, blocks=BLOCKS) -> list[tuple[tuple[int, int], dict[str, float]]]:
    """Per block `(first, last)` of iterations that metrics.csv reaches: `{column: mean over its rows}` (every
    seed and iteration in the block) for the CLASSIFIER_COLUMNS it has; `last` is the last iteration logged
    in the block (an unfinished run's last block is shorter)."""
    rows = [r for f in _folders(run) for r in csv.DictReader((f / "metrics.csv").read_text().splitlines())]
    out = []
    for first, last in blocks:
        inside = [r for r in rows if first <= int(r["iteration"]) <= last]
        if inside:
            means = {name: float(np.mean([float(r[name]) for r in inside]))
                     for name, _ in CLASSIFIER_COLUMNS if name in inside[0]}
            out.append(((first, max(int(r["iteration"]) for r in inside)), means))
    return out


def classifier_table(runs: list, with_root: bool = False) -> str:
    lines = ["| run | iterations | " + " | ".join(label for _, label in CLASSIFIER_COLUMNS) + " |",
             "|---|---|" + "---|" * len(CLASSIFIER_COLUMNS)]
    for run in runs:
        for (first, last), means in classifier_blocks(run):
            cells = [f"{means[name]:.3f}" if name in means else "-" for name, _ in CLASSIFIER_COLUMNS]
            lines.append(f"| {_name(run, with_root)} | {first}-{last} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def row(run, expert: float, random: float, with_root: bool = False) -> dict:
    its, mean, std, seeds = _curve(run)
    norm = (mean - random) / (expert - random)
    reached = its[norm >= 0.9]
    done = all((f / "evaluation.json").exists() for f in _folders(run))
    return {"run": _name(run, with_root), "seeds": seeds, "done": done, "iterations": int(its[-1]),
            "final": (float(mean[-1]), float(std[-1])), "final_normalized": float(norm[-1]),
            "last3_normalized": float(norm[-3:].mean()), "best_normalized": float(norm.max()),
            "iterations_to_90": int(reached[0]) if len(reached) else -1,
            "entropy": _last_metric(run, "entropy"), "effective_positions": _effective_positions(run)}


def anchors(demos: Path) -> tuple[float, float]:
    """(expert, random) scores from the demonstrations' metadata, as `simile-jax train` takes them."""
    with np.load(demos, allow_pickle=False) as f:
        meta = json.loads(bytes(f["metadata_json"]).decode())
    return meta["expert_score_mean"], meta["random_score_mean"]


def table(rows: list[dict]) -> str:
    lines = ["| run | seeds | iterations | final return | normalised: final | last 3 | best | it. to 90% | entropy | "
             "positions with reward |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        eff = "-" if r["effective_positions"] is None else f"{r['effective_positions']:.1f}"
        ent = "-" if r["entropy"] is None else f"{r['entropy']:.2f}"
        its = f"{r['iterations']}" + ("" if r["done"] else " (running)")
        lines.append(f"| {r['run']} | {r['seeds']} | {its} | {r['final'][0]:.0f} +- {r['final'][1]:.0f} | "
                     f"{r['final_normalized']:.3f} | {r['last3_normalized']:.3f} | {r['best_normalized']:.3f} | "
                     f"{r['iterations_to_90']} | {ent} | {eff} |")
    return "\n".join(lines)


def plot(runs: list, expert: float, random: float, path: Path, with_root: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    roots = list(dict.fromkeys(_folders(run)[0].parent for run in runs))  # a line style per folder
    colors = plt.cm.tab20.colors if len(runs) > 10 else plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, run in enumerate(runs):
        its, mean, _, _ = _curve(run)
        ax.plot(its, (mean - random) / (expert - random), marker="o", ms=3, label=_name(run, with_root),
                color=colors[i % len(colors)], ls=("-", "--", ":", "-.")[roots.index(_folders(run)[0].parent) % 4])
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="expert")
    ax.axhline(0.0, color="grey", lw=0.8, ls=":", label="random")
    ax.set_xlabel("iteration")
    ax.set_ylabel("normalised return (eval, 16 episodes; mean over seeds)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", type=Path, nargs="+", metavar="root", help="folder(s) of run folders")
    parser.add_argument("--task", required=True, help="only runs of this task (folder names TASK_METHOD)")
    parser.add_argument("--demos", type=Path, help="the runs' demonstrations (default: experiments/demos/TASK.npz)")
    parser.add_argument("--plot", type=Path, help="write the normalised curves to this PNG")
    parser.add_argument("--classifier", action="store_true",
                        help="also the classifiers' accuracies, reward and entropy per block of iterations")
    parser.add_argument("--group-seeds", action="store_true",
                        help="folders NAME, NAME-seed1, NAME-seed2, ... (one seed each) are one run's seeds")
    args = parser.parse_args(argv)
    runs = []
    for root in args.roots:
        found = sorted(p for p in root.iterdir()
                       if p.is_dir() and p.name.startswith(args.task + "_") and (p / "eval_curve.csv").exists())
        if args.group_seeds:
            groups: dict[str, list[Path]] = {}
            for p in found:
                groups.setdefault(_name([p]), []).append(p)
            found = [group[0] if len(group) == 1 else group for group in groups.values()]  # a lone folder: itself
        runs += found
    with_root = len(args.roots) > 1
    expert, random = anchors(args.demos or Path(__file__).parent / "demos" / f"{args.task}.npz")
    print(f"expert {expert:.1f}, random {random:.1f}")
    print(table([row(r, expert, random, with_root) for r in runs]))
    if args.classifier:
        print()
        print(classifier_table(runs, with_root))
    if args.plot:
        plot(runs, expert, random, args.plot, with_root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
