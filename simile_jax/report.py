"""Reports beside the paper: Table 1 of SIMILE (copied in `anchors/simile_table1.csv`) and Sections 4.3-4.4.

`table1_row` formats one task's comparison (used by `simile-jax compare`); `write_report` turns a
results folder of `simile-jax reproduce` into markdown with figures.

Two standard deviations appear, and every table says which: over evaluation episodes (the
paper's, pooled over all seeds' final evaluations) and over seeds (of each seed's mean return).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

ANCHORS = Path(__file__).parent / "anchors" / "simile_table1.csv"
_PAPER_TASK = {"cartpole": "CartPole", "acrobot": "Acrobot", "mountaincar": "MountainCar", "ant": "Ant",
               "halfcheetah": "HalfCheetah", "hopper": "Hopper", "humanoid": "Humanoid", "walker2d": "Walker2d"}
_PAPER_METHOD = {"bc": "BC", "irl": "IRL", "irl+simile": "IRL+SIMILE", "gail": "GAIL", "gail+simile": "GAIL+SIMILE",
                 "expert": "Expert", "random": "Random"}
TABLE1_ORDER = ("irl", "irl+simile", "bc", "gail", "gail+simile")
ABLATIONS = {"gail": ("gail", "gail+lstm-policy", "gail+lstm-classifier", "gail+simile-nofusion",
                      "gail+simile-unweighted", "gail+simile"),
             "irl": ("irl", "irl+lstm-policy", "irl+lstm-classifier", "irl+simile-nofusion",
                     "irl+simile-unweighted", "irl+simile")}
_SIMILE_OF = {"gail": "gail+simile", "irl": "irl+simile", "bc": "bc+simile"}


def paper_table1() -> dict[tuple[str, str], tuple[float, float] | None]:
    """`{(task, method): (mean, std) or None where illegible}` from the SIMILE paper's Table 1."""
    rows = [line for line in ANCHORS.read_text().splitlines() if line and not line.startswith("#")]
    table = {}
    for row in csv.DictReader(rows):
        value = (float(row["mean"]), float(row["std"])) if row["mean"] else None
        table[(row["task"], row["method"])] = value
    return table


def paper_value(task: str, method: str):
    """The paper's (mean, std) of `method` on `task`, or None."""
    return paper_table1().get((_PAPER_TASK.get(task, task), _PAPER_METHOD.get(method, method)))


def paper_normalized(task: str, method: str) -> float | None:
    """The paper's Table 1 figure of `method` on `task` normalised by the paper's own expert and random
    rows, or None where a figure is illegible."""
    value, expert, random = (paper_value(task, m) for m in (method, "expert", "random"))
    if value is None or expert is None or random is None or expert[0] == random[0]:
        return None
    return (value[0] - random[0]) / (expert[0] - random[0])


def table1_row(task: str, results: dict[str, dict]) -> str:
    """A markdown table: our mean +- std over seeds beside the paper's figure, per method."""
    lines = [f"| {task} | ours (mean +- std over seeds) | paper (Table 1) |", "|---|---|---|"]
    for key in ("expert", "random"):
        ours = ""
        first = next(iter(results.values()), {})
        if key == "expert" and "expert_score" in first:
            ours = f"{first['expert_score']:.2f} (demonstrations)"
        scored = [r for r in results.values() if "random_score" in r]
        if key == "random" and scored:
            ours = f"{scored[0]['random_score']:.2f} (uniform random actions)"
        lines.append(f"| {key} | {ours} | {_fmt(paper_value(task, key))} |")
    for method, summary in results.items():
        ret = summary["final_return"]
        lines.append(f"| {method} | {ret['mean']:.2f} +- {ret['std']:.2f} | {_fmt(paper_value(task, method))} |")
    return "\n".join(lines)


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value[0]:.2f} +- {value[1]:.2f}"


# ----------------------------------------------------------------------------------------------
# Reports of a `reproduce` results folder.


def load_results(root: Path) -> dict[tuple[str, str], dict]:
    """`{(task, method): summary}` of the finished runs in `root` (its index.json), each with its curve."""
    root = Path(root)
    index = root / "index.json"
    if not root.is_dir():
        raise FileNotFoundError(f"no results folder at {root}; pass the --out folder of `simile-jax reproduce`")
    if not index.exists():
        raise FileNotFoundError(f"{root} holds no index.json: is it a results folder of `simile-jax reproduce`?")
    try:
        runs = json.loads(index.read_text())["runs"]
        if not isinstance(runs, list):
            raise TypeError
    except (json.JSONDecodeError, KeyError, TypeError):
        raise ValueError(f"{index} is not an index of `simile-jax reproduce` (a JSON object whose 'runs' is a "
                         f"list); it may have been edited by hand or cut short") from None
    results = {}
    for run in runs:
        summary = dict(run["summary"])
        curve = root / run["path"] / "eval_curve.csv"
        if curve.exists():
            summary["curve"] = read_curve(curve)
        results[(run["task"], run["method"])] = summary
    return results


def read_curve(path: Path) -> dict[str, np.ndarray]:
    """`iteration [E]`, `return_mean [S, E]`, `return_std [S, E]` from an eval_curve.csv (NaN where a seed
    has no evaluation at that iteration)."""
    rows = list(csv.DictReader(path.read_text().splitlines()))
    seeds = sorted({int(r["seed"]) for r in rows})
    its = sorted({int(r["iteration"]) for r in rows})
    mean = np.full((len(seeds), len(its)), np.nan)
    std = np.full_like(mean, np.nan)
    for r in rows:
        s, e = seeds.index(int(r["seed"])), its.index(int(r["iteration"]))
        mean[s, e], std[s, e] = float(r["return_mean"]), float(r["return_std"])
    return {"iteration": np.asarray(its), "return_mean": mean, "return_std": std}


def episode_std(summary: dict) -> float | None:
    """Std over all final evaluation episodes of all seeds (equal episodes per seed), or None if unknown."""
    means = np.asarray(summary["final_return"]["values"], np.float64)
    stds = summary.get("final_return_episode_std")
    if stds is None and "curve" in summary:
        stds = summary["curve"]["return_std"][:, -1]
    if stds is None:
        return None
    stds = np.asarray(stds, np.float64)
    return float(np.sqrt(max(np.mean(stds**2 + means**2) - np.mean(means) ** 2, 0.0)))


def _anchor_scores(results, task):
    """(expert, random) scores of `task` as measured on our tasks, from any run that has them."""
    for (t, _), s in results.items():
        if t == task and "random_score" in s:
            return s["expert_score"], s["random_score"]
    for (t, _), s in results.items():
        if t == task:
            return s.get("expert_score"), None
    return None, None


def normalized(results, task, summary) -> tuple[float, float] | None:
    """Normalised score (score - random) / (expert - random): mean and std over seeds."""
    expert, random = _anchor_scores(results, task)
    if expert is None or random is None or expert == random:
        return None
    values = (np.asarray(summary["final_return"]["values"]) - random) / (expert - random)
    return float(values.mean()), float(values.std())


def _tasks(results):
    from simile_jax import envs

    present = {t for t, _ in results}
    return [t for t in envs.NAMES + envs.PO_NAMES if t in present]


def table1(results) -> str:
    """Table 1 in the paper's layout (methods as rows, tasks as columns), ours beside the paper's."""
    tasks = _tasks(results)
    lines = ["| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    rows = [("expert", None), ("random", None)] + [(m, m) for m in TABLE1_ORDER]
    for label, method in rows:
        cells = []
        for t in tasks:
            paper = _fmt(paper_value(t, label))
            if method is None:
                expert, random = _anchor_scores(results, t)
                ours = expert if label == "expert" else random
                cells.append(f"{ours:.2f} / {paper}" if ours is not None else f"- / {paper}")
                continue
            s = results.get((t, method))
            if s is None:
                cells.append(f"not run / {paper}")
                continue
            spread = episode_std(s)
            spread = f" +- {spread:.2f}" if spread is not None else ""
            cells.append(f"{s['final_return']['mean']:.2f}{spread} / {paper}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def normalized_table(results) -> str:
    """Normalised scores, mean +- std over seeds, with the paper's normalised by its own expert and random."""
    tasks = _tasks(results)
    lines = ["| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for method in TABLE1_ORDER:
        cells = []
        for t in tasks:
            s = results.get((t, method))
            ours = normalized(results, t, s) if s else None
            paper_norm = paper_normalized(t, method)
            ours_s = f"{ours[0]:.3f} +- {ours[1]:.3f}" if ours else "-"
            cells.append(f"{ours_s} / {paper_norm:.3f}" if paper_norm is not None else f"{ours_s} / n/a")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def mean_reached(iterations) -> tuple[float | None, int]:
    """Of per-seed iterations to a fraction of the expert (`train.convergence`, -1: never), the mean
    over the seeds that reached it and how many did; `(None, 0)` if none did."""
    reached = [i for i in iterations if i >= 0]
    return (sum(reached) / len(reached) if reached else None), len(reached)


def efficiency_table(results) -> str:
    """Section 4.3: iterations to 90% of the expert (mean over the seeds that reach it) and s per iteration."""
    lines = ["| task | method | iterations to 90% (seeds reaching) | s / iteration | vs. without SIMILE |",
             "|---|---|---|---|---|"]
    for t in _tasks(results):
        for m in TABLE1_ORDER:
            s = results.get((t, m))
            if s is None or "convergence" not in s:
                continue
            per_seed = s["convergence"]["iterations_to_90"]
            mean, reached = mean_reached(per_seed)
            reach = f"{mean:.0f} ({reached}/{len(per_seed)})" if reached else f"never (0/{len(per_seed)})"
            base = results.get((t, m.removesuffix("+simile"))) if m.endswith("+simile") else None
            ratio, seconds = "", s.get("seconds_per_iteration")  # None: no chunk timed (resumed after it finished)
            if seconds and base is not None and base.get("seconds_per_iteration"):
                ratio = f"{seconds / base['seconds_per_iteration']:.2f}x time / iteration"
            lines.append(f"| {t} | {m} | {reach} | {'-' if seconds is None else f'{seconds:.3f}'} | {ratio} |")
    return "\n".join(lines)


def spread_table(results) -> str:
    """Section 4.4: spread of test returns with and without SIMILE, against the paper's."""
    lines = ["| task | method | std over episodes | std over seeds | paper's std | SIMILE smaller (ours / paper) |",
             "|---|---|---|---|---|---|"]
    for t in _tasks(results):
        for base, simile in (("gail", "gail+simile"), ("irl", "irl+simile")):
            pair = [results.get((t, base)), results.get((t, simile))]
            if None in pair:
                continue
            stds = [episode_std(s) for s in pair]
            papers = [paper_value(t, base), paper_value(t, simile)]
            for m, s, std, p in zip((base, simile), pair, stds, papers, strict=True):
                smaller = ""
                if m == simile:
                    ours = "n/a" if None in stds else _smaller(stds[1], stds[0])
                    theirs = "n/a" if None in papers else _smaller(papers[1][1], papers[0][1])
                    smaller = f"{ours} / {theirs}"
                std_s = f"{std:.2f}" if std is not None else "-"
                paper_s = f"{p[1]:.2f}" if p else "n/a"
                lines.append(f"| {t} | {m} | {std_s} | {s['final_return']['std']:.2f} | {paper_s} | {smaller} |")
    return "\n".join(lines)


def _smaller(simile: float, base: float) -> str:
    return "equal" if simile == base else ("yes" if simile < base else "no")


def ablation_table(results) -> str | None:
    """SIMILE's parts one at a time: normalised score (mean +- std over seeds), or None if no ablation ran."""
    if not any(m in (ABLATIONS["gail"][1:-1] + ABLATIONS["irl"][1:-1]) for _, m in results):
        return None
    tasks = _tasks(results)
    lines = ["| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for family in ("gail", "irl"):
        for m in ABLATIONS[family]:
            cells = []
            for t in tasks:
                s = results.get((t, m))
                v = normalized(results, t, s) if s else None
                cells.append(f"{v[0]:.3f} +- {v[1]:.3f}" if v else "-")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


HIDDEN_ORDER = ("bc", "bc+simile", "gail", "gail+lstm-policy", "gail+lstm-classifier", "gail+simile-nofusion",
                "gail+simile", "irl", "irl+lstm-policy", "irl+lstm-classifier", "irl+simile-nofusion", "irl+simile")


def confidence_interval(values, level: float = 0.95) -> tuple[float, float]:
    """`(mean, half-width)` of Student's t interval of the mean of `values` (half-width 0 for one value)."""
    from scipy import stats

    x = np.asarray(values, np.float64)
    if x.size < 2:
        return float(x.mean()), 0.0
    return float(x.mean()), float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))


def _ci(values, digits: int = 3) -> str:
    mean, half = confidence_interval(values)
    return f"{mean:.{digits}f} +- {half:.{digits}f}"


def _normalized_values(results, task, summary):
    expert, random = _anchor_scores(results, task)
    if expert is None or random is None or expert == random:
        return None
    return (np.asarray(summary["final_return"]["values"], np.float64) - random) / (expert - random)


def hidden_table(results) -> str | None:
    """Partially observed tasks: normalised score, mean +- half-width of the 95% t interval over seeds;
    None if no partially observed task ran."""
    tasks = [t for t in _tasks(results) if t.endswith("-po")]
    if not tasks:
        return None
    lines = ["| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for m in HIDDEN_ORDER:
        if not any((t, m) in results for t in tasks):
            continue
        cells = []
        for t in tasks:
            s = results.get((t, m))
            v = _normalized_values(results, t, s) if s else None
            cells.append(_ci(v) if v is not None else "-")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def shifted_table(results) -> str | None:
    """Final policies on shifted dynamics (`summary["shifted"]`): true return and the return normalised by
    the expert on the same shift, each mean +- 95% t interval over seeds; None if no run has any."""
    rows = [(t, m, s) for (t, m), s in sorted(results.items()) if s.get("shifted")]
    if not rows:
        return None
    lines = ["| task | shift | method | return, trained dynamics | return, shifted | expert, shifted | "
             "normalised, shifted |", "|---|---|---|---|---|---|---|"]
    order = {m: i for i, m in enumerate(HIDDEN_ORDER)}
    rows.sort(key=lambda r: (r[0], order.get(r[1], 99)))
    for t, m, s in rows:
        for label, shifted in s["shifted"].items():
            norm = shifted.get("normalized_score")
            expert = shifted.get("expert_score")
            lines.append(f"| {t} | {label} | {m} | {_ci(s['final_return']['values'], 2)} | "
                         f"{_ci(shifted['return']['values'], 2)} | "
                         f"{'-' if expert is None else f'{expert:.2f}'} | "
                         f"{'-' if norm is None else _ci(norm['values'])} |")
    return "\n".join(lines)


def plot_curves(results, task: str, path: Path) -> bool:
    """Learning curves of every method run on `task` (mean over seeds, band min-max); False if none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(m, s) for (t, m), s in sorted(results.items()) if t == task]
    if not runs:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (m, s) in enumerate(runs):
        color = f"C{i % 10}"
        if "curve" in s:
            c = s["curve"]
            ax.plot(c["iteration"], np.nanmean(c["return_mean"], axis=0), label=m, color=color)
            ax.fill_between(c["iteration"], np.nanmin(c["return_mean"], axis=0), np.nanmax(c["return_mean"], axis=0),
                            alpha=0.15, color=color)
        else:
            ax.axhline(s["final_return"]["mean"], linestyle=":", label=f"{m} (final)", color=color)
    expert, random = _anchor_scores(results, task)
    if expert is not None:
        ax.axhline(expert, color="k", linestyle="--", label="expert")
    if random is not None:
        ax.axhline(random, color="grey", linestyle="--", label="random")
    ax.set_xlabel("iteration")
    ax.set_ylabel("true return")
    ax.set_title(task)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def run_seconds(summary: dict) -> tuple[float, list[str]]:
    """Wall seconds a run took and the devices it ran on: the sum over every call that trained it
    (`summary["calls"]`, each counted to its last checkpoint, compilation included), or where a run has
    no such record (BC, or results written before it existed) its `wall_seconds` on its one device."""
    calls = summary.get("calls")
    if calls:
        return float(sum(c["seconds"] for c in calls)), sorted({c["device"] for c in calls})
    return float(summary.get("wall_seconds", 0.0)), [summary.get("environment", {}).get("device", "?")]


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds < 3600 else f"{seconds / 3600:.2f} h"


def compute_table(results) -> str:
    """Wall time per task (every method and seed of the folder), and for the classic and MuJoCo parts."""
    from simile_jax import envs

    lines = ["| task | runs | seeds per run | wall time | on |", "|---|---|---|---|---|"]
    parts = {"classic control": [0.0, set()], "MuJoCo": [0.0, set()]}
    for t in _tasks(results):
        runs = [s for (task, _), s in results.items() if task == t]
        seconds, devices = 0.0, set()
        for s in runs:
            run_s, run_devices = run_seconds(s)
            seconds += run_s
            devices.update(run_devices)
        part = parts["classic control" if t.removesuffix(envs.PO_SUFFIX) in envs.CLASSIC_NAMES else "MuJoCo"]
        part[0] += seconds
        part[1].update(devices)
        seeds = ", ".join(str(n) for n in sorted({s["seeds"] for s in runs}))
        lines.append(f"| {t} | {len(runs)} | {seeds} | {_duration(seconds)} | {', '.join(sorted(devices))} |")
    for name, (seconds, devices) in parts.items():
        if devices:
            lines.append(f"| **{name}** | | | **{_duration(seconds)}** | {', '.join(sorted(devices))} |")
    return "\n".join(lines)


def _environments(results) -> str:
    seen = set()
    for s in results.values():
        env = s.get("environment", {})
        seen.add(f"{env.get('device', '?')}, jax {env.get('jax', '?')}")
    return "; ".join(sorted(seen))


def write_report(root: Path, out: Path | None = None) -> Path:
    """Writes the markdown report of results folder `root` (default `root/REPORT.md`) and its figures."""
    root = Path(root)
    results = load_results(root)
    out = Path(out) if out else root / "REPORT.md"
    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; name the markdown file (such as {out / 'REPORT.md'})")
    figures = out.parent / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    parts = [f"# Results of `simile-jax reproduce` ({len(results)} runs)", "",
             f"Runs on: {_environments(results)}. Seeds per run: "
             + ", ".join(sorted({f"{t} {s['seeds']}" for (t, _), s in results.items()})) + ".", "",
             "## Table 1", "",
             "Ours / the paper's, true return of the final policy. Ours: mean over seeds +- std over all evaluation "
             "episodes of all seeds (the paper's std is over evaluation episodes too). Expert and random rows: ours "
             "are measured on our tasks (demonstrations' mean; uniform random actions).", "",
             table1(results), "",
             "Normalised score (score - random) / (expert - random): ours mean +- std over seeds / the paper's, "
             "normalised by its own expert and random rows.", "",
             normalized_table(results), "",
             "## Learning curves", ""]
    for t in _tasks(results):
        if plot_curves(results, t, figures / f"curve_{t}.png"):
            parts += [f"![{t}]({figures.relative_to(out.parent) / f'curve_{t}.png'})", ""]
    parts += ["## Training efficiency (Section 4.3)", "",
              "The paper: SIMILE needs about 5% fewer iterations to converge and costs about 5% more time per "
              "iteration.", "", efficiency_table(results), "",
              "## Testing stability (Section 4.4)", "",
              "The paper: SIMILE makes the test returns less spread out than the baseline's. A run whose every "
              "episode fails (or succeeds) equally has no spread at all: read the spread beside Table 1.", "",
              spread_table(results), ""]
    parts += ["## Compute time", "",
              "Wall time of training, summed over every method and seed (seeds run vmapped in one program) and over "
              "every call of a run that was stopped and resumed (each call counted from its start to its last "
              "checkpoint, compilation included; process start-up and the writing of results not included).", "",
              compute_table(results), ""]
    ablation = ablation_table(results)
    parts += ["## SIMILE ablation", ""]
    parts += ([ablation] if ablation else ["No ablation runs in this folder (`simile-jax reproduce --ablation`)."])
    hidden, shifted = hidden_table(results), shifted_table(results)
    if hidden or shifted:
        parts += ["", "## Hidden information (docs/tasks.md)", ""]
    if hidden:
        parts += ["Partially observed tasks (velocities hidden from the learner; the expert saw the full state). "
                  "Normalised score, mean +- half-width of the 95% Student t interval over seeds.", "", hidden, ""]
    if shifted:
        parts += ["Final policies evaluated on dynamics they were not trained on; the expert is the shipped "
                  "full-state expert on the same shift, and the normalisation uses it with the unshifted random "
                  "score. Mean +- half-width of the 95% t interval over seeds.", "", shifted, ""]
    out.write_text("\n".join(parts) + "\n")
    return out
