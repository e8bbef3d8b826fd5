"""Time to the expert from process start, CartPole: `simile-jax train` against imitation's PPO GAIL.

Every run is a process of its own, timed by this one from the moment it is started (interpreter,
imports, demonstrations, env construction, compile, training, evaluations) to the console line of
the first evaluation whose mean return reaches ``--fraction`` (0.9) of the expert's normalised score
((r - random) / (expert - random), both from the shipped demonstrations); the process is then
stopped. What a user waits for.

- Ours: ``python -m simile_jax.cli train --env cartpole --method M --demos <shipped cartpole.npz>
  --eval-every 1 --checkpoint-every 10`` (the task's 100 envs x 50 steps an iteration; 16 evaluation
  episodes; a checkpoint every 10 iterations, the default's cadence at its 10-iteration chunks), for each
  method given, first with an empty compilation cache (``JAX_COMPILATION_CACHE_DIR`` a fresh folder:
  cold), then again with the cache that run left (warm). ``JAX_LOG_COMPILES=1`` makes JAX log every
  program it traces and compiles; the result keeps, per run, how many programs were compiled, their
  seconds and the slowest, and the persistent cache's hits and misses.
- Theirs: ``benchmarks/imitation_gail.py --generator ppo`` (imitation 1.0.1's GAIL with PPO, in the
  venv of `vs_imitation.ensure_venv`; torch on one thread), 8 envs, evaluated every 5,000 env steps
  (as ours: one iteration) over 16 episodes, from the same demonstrations. Python's and torch's
  start-up are in its figure as ours are in ours.

Both figures include the evaluations (each side evaluates every 5,000 env steps). Before each run
this script records the load average; run it on an idle CPU.

    python benchmarks/time_to_expert.py                        # -> benchmarks/results/time_to_expert_cpu.json
    python benchmarks/time_to_expert.py --sides ours --methods gail
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from benchmarks.common import write_results  # noqa: E402

OUR_EVAL = re.compile(r"iter\s+(\d+)/\d+\s+eval return\s+(-?[\d.]+)")
THEIR_EVAL = re.compile(r":\s+(\d+) steps\s+[\d.]+ s\s+return\s+(-?[\d.]+)")
COMPILED = re.compile(r"Finished XLA compilation of (\S+) in ([\d.]+) sec")
TRACED = re.compile(r"Finished tracing \+ transforming (\S+) for pjit in ([\d.]+) sec|Finished tracing (\S+) for jit "
                    r"in ([\d.]+) sec")
LOWERED = re.compile(r"Finished jaxpr to MLIR module conversion (\S+) in ([\d.]+) sec")
CACHE_HIT = re.compile(r"Persistent compilation cache hit for '([^']+)'")
CACHE_MISS = re.compile(r"compilation cache miss for '([^']+)'", re.IGNORECASE)


def timed_run(cmd, env, pattern, reached, timeout: float) -> dict:
    """Starts ``cmd``, stamps every output line with the seconds since the start, and stops the process
    at the first line matching ``pattern`` (groups: iteration or env steps, return) for which
    ``reached(return)``; returns the stamps."""
    load = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1)
    lines, evals, crossing, first_line = [], [], None, None
    try:
        for line in proc.stdout:
            t = time.perf_counter() - t0
            first_line = t if first_line is None else first_line
            lines.append((t, line.rstrip("\n")))
            m = pattern.search(line)
            if m:
                evals.append({"seconds": round(t, 3), "at": int(m.group(1)), "return": float(m.group(2))})
                if reached(float(m.group(2))):
                    crossing = evals[-1]
                    break
            if t > timeout:
                break
    finally:
        proc.kill()
        proc.wait()
    return {"seconds_to_threshold": None if crossing is None else crossing["seconds"],
            "threshold_at": None if crossing is None else crossing["at"], "first_output_seconds": first_line,
            "evaluations": evals, "load_average_at_start": [round(x, 2) for x in load], "lines": lines}


def compile_summary(lines) -> dict:
    """What JAX's compile log (``JAX_LOG_COMPILES=1``) says about a run, up to where it was stopped."""
    compiled, traced, lowered = collections.defaultdict(float), 0.0, 0.0
    hits, misses, first_compile = [], [], None
    for t, line in lines:
        if m := COMPILED.search(line):
            compiled[m.group(1)] += float(m.group(2))
            first_compile = t if first_compile is None else first_compile
        elif m := TRACED.search(line):
            traced += float(m.group(2) or m.group(4))
        elif m := LOWERED.search(line):
            lowered += float(m.group(2))
        elif m := CACHE_HIT.search(line):
            hits.append(m.group(1))
        elif m := CACHE_MISS.search(line):
            misses.append(m.group(1))
    slowest = sorted(compiled.items(), key=lambda kv: -kv[1])[:8]
    return {"programs_compiled": len(compiled), "xla_compile_seconds": round(sum(compiled.values()), 3),
            "tracing_seconds": round(traced, 3), "lowering_seconds": round(lowered, 3),
            "slowest": [{"name": k, "seconds": round(v, 3)} for k, v in slowest],
            "persistent_cache_hits": len(hits), "persistent_cache_misses": len(misses),
            "seconds_before_first_compile": None if first_compile is None else round(first_compile, 3)}


def run_ours(method: str, demos: str, cache: str, threshold: float, args) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "simile_jax.cli", "train", "--env", "cartpole", "--method", method,
               "--demos", demos, "--eval-every", "1", "--eval-episodes", str(args.eval_episodes),
               "--seed", str(args.seed), "--checkpoint-every", "10", "--out", os.path.join(tmp, "run")]
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache, "JAX_LOG_COMPILES": "1", "PYTHONUNBUFFERED": "1",
               "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
        r = timed_run(cmd, env, OUR_EVAL, lambda ret: ret >= threshold, args.max_seconds)
    r["compile"] = compile_summary(r["lines"])
    r["command"] = " ".join(["python", *cmd[1:-1], "TMP/run"])
    return r


def run_theirs(python: str, demos: str, threshold: float, args) -> dict:
    from simile_jax import methods

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [python, os.path.join(HERE, "imitation_gail.py"), "--generator", "ppo", "--num-envs", "8",
               "--demos", demos, "--env-id", "CartPole-v1", "--episode-length", "200", "--steps-per-round", "5000",
               "--disc-lr", str(methods.TASK_DEFAULTS["cartpole"].classifier_lr), "--max-steps", "1000000",
               "--max-seconds", str(args.max_seconds), "--eval-every-steps", "5000",
               "--eval-episodes", str(args.eval_episodes), "--fraction", str(args.fraction), "--seed", str(args.seed),
               "--threads", "1", "--log-dir", os.path.join(tmp, "log"), "--out", os.path.join(tmp, "out.json"),
               "--verbose"]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        r = timed_run(cmd, env, THEIR_EVAL, lambda ret: ret >= threshold, args.max_seconds)
    r["command"] = " ".join(["<venv>/bin/python", "benchmarks/imitation_gail.py", *cmd[2:]]).replace(tmp, "TMP")
    return r


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sides", nargs="+", choices=["ours", "theirs"], default=["ours", "theirs"])
    parser.add_argument("--methods", nargs="+", default=["gail", "gail+simile"])
    parser.add_argument("--fraction", type=float, default=0.9)
    parser.add_argument("--eval-episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-seconds", type=float, default=300.0, help="stop a run that has not crossed by then")
    parser.add_argument("--keep-lines", action="store_true", help="keep every run's stamped output in the result")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "time_to_expert_cpu.json"))
    args = parser.parse_args(argv)

    from simile_jax import assets, data

    demos = str(assets.demos_path("cartpole"))
    meta = data.load_demos(demos, task="cartpole").metadata
    expert, random = float(meta["expert_score_mean"]), float(meta["random_score_mean"])
    threshold = random + args.fraction * (expert - random)
    print(f"threshold: return {threshold:.2f} ({args.fraction} of the way from random {random:.2f} to the "
          f"expert {expert:.2f})", flush=True)
    results = {"threshold_return": threshold, "expert_score": expert, "random_score": random, "runs": []}

    def record(row):
        if not args.keep_lines:
            row.pop("lines", None)
        results["runs"].append(row)
        write_results(args.out, results, config=vars(args))
        print(f"  {row['side']:6s} {row.get('method', row.get('algorithm')):12s} {row.get('cache', ''):5s} "
              f"-> {row['seconds_to_threshold']} s", flush=True)

    if "ours" in args.sides:
        for method in args.methods:
            with tempfile.TemporaryDirectory() as cache:
                for kind in ("cold", "warm"):
                    row = run_ours(method, demos, cache, threshold, args)
                    record({"side": "ours", "method": method, "cache": kind, **row})
    if "theirs" in args.sides:
        from benchmarks.vs_imitation import ensure_venv

        record({"side": "theirs", "algorithm": "imitation GAIL + PPO", **run_theirs(ensure_venv(), demos, threshold,
                                                                                      args)})
    ours = [r for r in results["runs"] if r["side"] == "ours"]
    theirs = [r for r in results["runs"] if r["side"] == "theirs" and r["seconds_to_threshold"]]
    if ours and theirs:
        results["ratios_theirs_over_ours"] = [
            {"method": r["method"], "cache": r["cache"],
             "theirs_over_ours": round(theirs[0]["seconds_to_threshold"] / r["seconds_to_threshold"], 3)}
            for r in ours if r["seconds_to_threshold"]]
        write_results(args.out, results, config=vars(args))
        for row in results["ratios_theirs_over_ours"]:
            print(f"  {row['method']:12s} {row['cache']:5s}: {row['theirs_over_ours']}x sooner than theirs", flush=True)


if __name__ == "__main__":
    main()
