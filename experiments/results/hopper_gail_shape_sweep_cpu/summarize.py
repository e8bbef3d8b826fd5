"""Per-seed iterations and env steps to 90% of the demonstrations' return (first evaluation and the level
criterion: 3 evaluations in a row) of this folder's runs, from their verbose logs (the runs were stopped
before their last iteration, so `vs_imitation.py` wrote no JSON), beside imitation's TRPO GAIL from
`benchmarks/results/vs_imitation_hopper_cpu_2026-12-22.log`; writes summary.json.

    python experiments/results/hopper_gail_shape_sweep_cpu/summarize.py
"""

import json
import re
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from benchmarks.imitation_gail import first_crossing, level_crossing, read_demo_file  # noqa: E402

meta = read_demo_file(str(HERE.parents[1] / "demos" / "hopper.npz"))["metadata"]
EXPERT, RANDOM = float(meta["expert_score_mean"]), float(meta["random_score_mean"])


def read_log(path: Path):
    """(iterations [E], per-seed mean returns [E, S]) of a `vs_imitation.py --verbose --vmap-seeds S` log."""
    rows = [line for line in path.read_text().splitlines() if " it " in line and "per seed" in line]
    its = np.array([int(re.search(r"it\s+(\d+)", line)[1]) for line in rows])
    return its, np.array([[float(x) for x in line.split("per seed")[1].split()] for line in rows])


THEIR_LOG = HERE.parents[2] / "benchmarks" / "results" / "vs_imitation_hopper_cpu_2026-12-22.log"


def read_their_log(path: Path) -> dict:
    """{seed: (env steps [E], train seconds [E], mean returns [E])} of imitation_gail.py's verbose lines."""
    out = {}
    for line in path.read_text().splitlines():
        m = re.match(r"\s+trpo seed (\d+):\s+(\d+) steps\s+([\d.]+) s\s+return\s+([\d.-]+)", line)
        if m:
            out.setdefault(int(m[1]), []).append((int(m[2]), float(m[3]), float(m[4])))
    return {s: tuple(np.array(c).T) for s, c in sorted(out.items())}


def main():
    runs = {}
    for log in sorted(HERE.glob("*.log")):
        num_envs, length = (int(x) for x in re.match(r"(\d+)x(\d+)", log.stem).groups())
        its, returns = read_log(log)
        steps = its * num_envs * length
        seeds = []
        for s in range(returns.shape[1]):
            series = (returns[:, s], steps.tolist(), its.tolist())  # "seconds" slot: the iteration
            first, level = first_crossing(*series, EXPERT, RANDOM), level_crossing(*series, EXPERT, RANDOM)
            seeds.append({"first_iteration": first and int(first["seconds"]), "first_env_steps": first and
                          first["env_steps"], "level_iteration": level and int(level["seconds"]),
                          "level_env_steps": level and level["env_steps"], "best": float(returns[:, s].max())})
        bands = {}
        for lo, hi in ((0, 160_000), (160_000, 320_000), (320_000, 480_000), (480_000, 640_000)):
            sel = (steps > lo) & (steps <= hi)
            if sel.sum() == hi // (num_envs * length * 10) - lo // (num_envs * length * 10):  # the whole band
                bands[f"{lo}-{hi}"] = float(returns[sel].mean())
        runs[log.stem] = {"num_envs": num_envs, "rollout_length": length, "iterations_done": int(its[-1]),
                          "env_steps_per_seed": int(steps[-1]), "seeds": seeds,
                          "mean_return_by_env_steps": bands,
                          "curve": {"iteration": its.tolist(), "return_mean_per_seed": returns.tolist()}}
    theirs = {}
    if THEIR_LOG.exists():
        for seed, (steps, seconds, returns) in read_their_log(THEIR_LOG).items():
            series = (returns, steps.astype(int).tolist(), seconds.tolist())
            first, level = first_crossing(*series, EXPERT, RANDOM), level_crossing(*series, EXPERT, RANDOM)
            theirs[f"seed {seed}"] = {"first_env_steps": first and first["env_steps"],
                                      "level_env_steps": level and level["env_steps"], "best": float(returns.max()),
                                      "curve": {"env_steps": steps.astype(int).tolist(),
                                                "train_seconds_loaded": seconds.tolist(),
                                                "return_mean": returns.tolist()}}
    out = {"expert_score": EXPERT, "random_score": RANDOM, "threshold": RANDOM + 0.9 * (EXPERT - RANDOM),
           "level_evaluations": 3, "runs": runs,
           "theirs_imitation_trpo_gail": theirs}
    (HERE / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
    for name, r in runs.items():
        print(f"{name:20s} {r['iterations_done']:4d} its  bands {r['mean_return_by_env_steps']}")
        for s, c in enumerate(r["seeds"]):
            print(f"    seed {s}: first {c['first_iteration']} ({c['first_env_steps']})  level {c['level_iteration']} "
                  f"({c['level_env_steps']})  best {c['best']:.0f}")

    table = {}  # env steps -> run -> mean over seeds, at every evaluation point all runs reached
    curves = {}
    for name, r in runs.items():
        steps = (np.array(r["curve"]["iteration"]) * r["num_envs"] * r["rollout_length"]).tolist()
        curves[name] = dict(zip(steps, np.mean(r["curve"]["return_mean_per_seed"], axis=1).tolist(), strict=True))
    if theirs:
        their = [dict(zip(t["curve"]["env_steps"], t["curve"]["return_mean"], strict=True)) for t in theirs.values()]
        curves["theirs"] = {k: float(np.mean([c[k] for c in their])) for k in set.intersection(*map(set, their))}
    for steps in sorted(set.intersection(*(set(c) for c in curves.values()))):
        table[steps] = {name: round(c[steps], 1) for name, c in curves.items()}
    out["mean_over_seeds_at_common_env_steps"] = table
    (HERE / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
    print("env steps | " + " | ".join(curves))
    for steps, row in table.items():
        print(f"{steps:,} | " + " | ".join(f"{v:.0f}" for v in row.values()))
    for name, t in theirs.items():
        print(f"theirs {name}: {t['curve']['env_steps'][-1]} steps, returns "
              + " ".join(f"{r:.0f}" for r in t["curve"]["return_mean"]))


if __name__ == "__main__":
    main()
