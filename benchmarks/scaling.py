"""Scaling over devices: training env steps/s at a fixed batch per device, and the efficiency
against one device (issue 9).

    python benchmarks/scaling.py                                   # ant and humanoid, gail+simile
    python benchmarks/scaling.py --tasks ant --devices 1 2 4 --envs-per-device 4096

For each task and each device count N (default: 1, 2, 4, 8, up to the visible devices), the
sharded program of docs/devices.md runs `N * --envs-per-device` envs over a mesh of the first N
devices (`train_throughput.bench` with `devices=N`), all in one process. The efficiency of N
devices is `steps/s(N) / (N * steps/s(1))`: 1 when N devices do N times the work of one in the
same time. Rows of one device count that is missing (N = 1 not run) have no efficiency.
Results to `benchmarks/results/scaling_<device>.json`.

On the CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=N` (set before Python starts) makes
N devices that share the same cores: that checks the program, not the scaling.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from benchmarks.common import command_line, device_slug, write_results  # noqa: E402
from benchmarks.train_throughput import bench, random_demos  # noqa: E402
from simile_jax import envs  # noqa: E402


def default_device_counts(visible: int) -> list[int]:
    """1, 2, 4, 8, ... up to `visible` (and `visible` itself when it is not a power of two)."""
    counts = [n for n in (1, 2, 4, 8, 16, 32, 64) if n <= visible]
    return counts + ([visible] if visible not in counts else [])


def add_efficiency(rows: list[dict]) -> list[dict]:
    """Adds `efficiency` to each row against the one-device row of the same task and method."""
    base = {(r["task"], r["method"]): r["env_steps_per_second"] for r in rows if r["devices"] == 1}
    for r in rows:
        one = base.get((r["task"], r["method"]))
        r["efficiency"] = None if one is None else r["env_steps_per_second"] / (r["devices"] * one)
    return rows


def table(rows: list[dict]) -> str:
    """Markdown table of the rows: steps/s, seconds per iteration and efficiency per device count."""
    lines = ["| task | method | devices | envs | s / iteration | env steps/s | efficiency |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        eff = "" if r.get("efficiency") is None else f"{r['efficiency']:.2f}"
        lines.append(f"| {r['task']} | {r['method']} | {r['devices']} | {r['num_envs']:,} | "
                     f"{r['seconds_per_iteration']:.3f} | {r['env_steps_per_second']:,.0f} | {eff} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["ant", "humanoid"], choices=envs.NAMES)
    parser.add_argument("--methods", nargs="+", default=["gail+simile"])
    parser.add_argument("--devices", nargs="+", type=int, default=None,
                        help="device counts (default: 1, 2, 4, 8 up to the visible devices)")
    parser.add_argument("--envs-per-device", type=int, default=4096)
    parser.add_argument("--rollout-length", type=int, default=50)
    parser.add_argument("--hidden-size", type=int, default=100)
    parser.add_argument("--fisher-fraction", type=float, default=0.1,
                        help="TrainConfig.fisher_fraction (the MuJoCo grid's 0.1 by default)")
    parser.add_argument("--iterations", type=int, default=1, help="iterations per timed sample")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    visible = jax.device_count()
    counts = args.devices or default_device_counts(visible)
    too_many = [n for n in counts if not 1 <= n <= visible]
    if too_many:
        parser.error(f"--devices {too_many}: this machine shows {visible} device(s) "
                     f"({jax.devices()[0].device_kind}); give counts from 1 to {visible}")
    out = args.out or f"benchmarks/results/scaling_{device_slug()}.json"
    rows = []
    for task in args.tasks:
        env = envs.make(task)
        demos = random_demos(env)
        for method in args.methods:
            for n in counts:
                r = bench(env, demos, method, n * args.envs_per_device, args.rollout_length, args.iterations,
                          args.repeats, args.hidden_size, devices=n, fisher_fraction=args.fisher_fraction)
                r["envs_per_device"] = args.envs_per_device
                r["command"] = command_line()
                rows.append(r)
                add_efficiency(rows)
                eff = "" if r["efficiency"] is None else f"  efficiency {r['efficiency']:.2f}"
                print(f"{task:10s} {method:12s} devices={n} B={r['num_envs']}: {r['seconds_per_iteration']:.3f} "
                      f"s/iter  {r['env_steps_per_second']:,.0f} steps/s  compile {r['compile_seconds']:.1f} s"
                      f"{eff}", flush=True)
                write_results(out, rows)
    print(table(rows))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
