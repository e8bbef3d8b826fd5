"""Run-to-run drift of same-seed training, with and without XLA's deterministic-ops flag.

    python benchmarks/determinism.py --task hopper --method gail+simile --num-envs 4096 --iterations 10
    python benchmarks/determinism.py --task cartpole --method gail --num-envs 100 --iterations 5   # CPU

For each setting of `--xla_gpu_deterministic_ops` (off, then on) one subprocess, with XLA_FLAGS
set before JAX starts, compiles one `lax.scan` of `--iterations` training iterations and runs it
`--runs` times from the same initial state (the same key). It reports, against the first run:
the largest absolute and relative difference of any leaf of the final training state (policy,
value net, classifier, normaliser, env states), how many leaves differ at all, the spread of the
final true-return metric, and the seconds per iteration of each run (compile excluded), so the
flag's cost in speed is the ratio of the two settings' timings. The flag only changes GPU
programs; on the CPU both settings must give zero drift (and do: tests/test_train.py asserts
bitwise equality of same-seed runs).

Writes benchmarks/results/determinism_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

FLAG = "--xla_gpu_deterministic_ops=true"


def worker(args) -> dict:
    import jax
    import numpy as np

    from benchmarks.train_throughput import random_demos
    from simile_jax import envs, methods, train

    env = envs.make(args.task)
    switches = methods.method_switches(args.method)
    config = train.TrainConfig(num_envs=args.num_envs, rollout_length=args.rollout_length,
                               num_iterations=args.iterations, eval_every=args.iterations, **switches)
    trainer = train.make_trainer(config, env)
    expert = None if switches["method"] == "rl" else train.expert_data(random_demos(env), env)
    state0 = jax.block_until_ready(jax.jit(trainer.init)(jax.random.key(args.seed)))
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: trainer.iteration(c, expert), s, None, args.iterations))
    t0 = time.perf_counter()
    compiled = run.lower(state0).compile()
    compile_s = time.perf_counter() - t0
    finals, seconds, returns = [], [], []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        state, metrics = jax.block_until_ready(compiled(state0))
        seconds.append((time.perf_counter() - t0) / args.iterations)
        leaves = [x for x in jax.tree.leaves(state) if jax.numpy.issubdtype(x.dtype, jax.numpy.floating)]
        finals.append([np.asarray(x) for x in jax.device_get(leaves)])
        returns.append(float(np.asarray(metrics["true_return"])[-1]))
    ref = finals[0]
    max_abs, max_rel, differing = 0.0, 0.0, 0
    for other in finals[1:]:
        for a, b in zip(ref, other, strict=True):
            d = np.abs(a.astype(np.float64) - b.astype(np.float64))
            if np.any(d > 0):
                differing += 1
            max_abs = max(max_abs, float(np.max(d, initial=0.0)))
            max_rel = max(max_rel, float(np.max(d / np.maximum(np.abs(a.astype(np.float64)), 1e-8), initial=0.0)))
    return {"deterministic_ops": FLAG in os.environ.get("XLA_FLAGS", ""), "runs": args.runs,
            "float_leaves": len(ref), "leaves_differing": differing, "max_abs_diff": max_abs,
            "max_rel_diff": max_rel, "final_train_return": returns, "compile_seconds": compile_s,
            "seconds_per_iteration": seconds}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cartpole")
    parser.add_argument("--method", default="gail+simile")
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--rollout-length", type=int, default=50)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print("RESULT " + json.dumps(worker(args)), flush=True)
        return
    from benchmarks.common import device_slug, write_results

    out = args.out or f"benchmarks/results/determinism_{device_slug()}.json"
    results = []
    for deterministic in (False, True):
        env = dict(os.environ)
        flags = env.get("XLA_FLAGS", "").replace(FLAG, "").strip()
        env["XLA_FLAGS"] = f"{flags} {FLAG}".strip() if deterministic else flags
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", *sys.argv[1:]]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode or not lines:
            sys.exit(f"worker (deterministic_ops={deterministic}) failed:\n{proc.stderr[-3000:]}")
        row = json.loads(lines[-1][len("RESULT "):])
        row.update(task=args.task, method=args.method, num_envs=args.num_envs, rollout_length=args.rollout_length,
                   iterations=args.iterations, xla_flags=env["XLA_FLAGS"])
        results.append(row)
        print(f"deterministic_ops={deterministic}: {row['leaves_differing']}/{row['float_leaves']} leaves differ, "
              f"max abs {row['max_abs_diff']:.3g}, max rel {row['max_rel_diff']:.3g}, "
              f"{1e3 * min(row['seconds_per_iteration']):.1f} ms/iter", flush=True)
        write_results(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
