"""Where a training iteration's time goes, stage by stage, from a `jax.profiler` trace.

    python3 benchmarks/profile_iteration.py                       # CartPole gail, gail+simile -> results/
    python3 benchmarks/profile_iteration.py --fisher-fractions 1 0.1 --out /tmp/profile.json

Runs `--calls` calls of `--iterations` jitted iterations (one `lax.scan`) under the profiler after
a warm-up, reads the Perfetto trace it writes, maps each executed XLA op to its HLO instruction in
the compiled program and that instruction to the `jax.named_scope` of its stage in
`train.make_trainer` (`rollout`, `classifier`, `advantages`, `trpo/gradient`,
`trpo/conjugate_gradient`, `trpo/line_search`, `trpo` (the Fisher product's linearisation),
`value_fit`; `other` for the rest). A stage's figure is the summed duration of its ops per
iteration. On the CPU the thunk executor runs independent ops on several threads at once, so
the stages can add up to more than the wall time per iteration, which is reported beside them
(timed without the profiler).

On a GPU only the device's kernels are counted (the trace's `/device:GPU` processes), each matched
to its HLO instruction by the `hlo_op` the profiler records with it. XLA's command buffers (CUDA
graphs) hide that attribution, so the script turns them off before JAX starts
(`--xla_gpu_enable_command_buffer=`, recorded in the result as `xla_flags`; the CPU ignores it):
on a GPU its wall time per iteration is of that setting. Kernels it cannot attribute are summed
as `unattributed` with their most frequent names, so a trace in an unforeseen format shows as
such instead of as zeros.

    python3 benchmarks/profile_iteration.py --task ant --methods rl rl+lstm --num-envs 16384 \
        --fisher-fractions 0.1 --out results/profile_iteration_h100_ant.json     # on the GPU
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

STAGES = ("trpo/gradient", "trpo/conjugate_gradient", "trpo/line_search", "rollout", "classifier", "advantages",
          "value_fit", "trpo")
_CONTAINERS = ("while", "call", "conditional")  # ops that only run other ops: their time is their children's
NO_COMMAND_BUFFERS = "--xla_gpu_enable_command_buffer="  # a GPU flag; the CPU backend accepts and ignores it


def stage_of(op_name: str) -> str:
    """The stage of an HLO op from its `op_name` metadata path (`jit(f)/while/body/trpo/...`)."""
    parts = op_name.split("/")
    for stage in STAGES:
        first, *rest = stage.split("/")
        for i, p in enumerate(parts):
            if p == first and parts[i + 1:i + 1 + len(rest)] == rest:
                return stage
    return "other"


def op_stages(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> stage, for every instruction of the compiled program's text."""
    out = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = [^\n]*?op_name=\"([^\"]*)\"", hlo_text, re.M):
        out[m.group(1)] = stage_of(m.group(2))
    return out


def device_pids(trace_events) -> set:
    """The trace's GPU processes (`/device:GPU:n`); empty on the CPU, whose ops run on host threads."""
    return {e["pid"] for e in trace_events if e.get("ph") == "M" and e.get("name") == "process_name"
            and "/device:GPU" in str(e.get("args", {}).get("name", ""))}


def _hlo_name(event) -> str:
    return str(event.get("args", {}).get("hlo_op") or event["name"])


def stage_seconds(trace_events, stages: dict[str, str]) -> dict[str, float]:
    """Summed duration (s) of the trace's executed ops per stage; container ops are left out.

    An event is matched to its HLO instruction by its `hlo_op` argument, else by its name. Where the
    trace has GPU processes only their events (kernels) count, and the GPU's events that match no
    instruction are summed under `unattributed`."""
    gpu = device_pids(trace_events)
    out = collections.defaultdict(float)
    for e in trace_events:
        if e.get("ph") != "X" or (gpu and e.get("pid") not in gpu):
            continue
        name = _hlo_name(e)
        if name.startswith(_CONTAINERS):
            continue
        if name in stages:
            out[stages[name]] += e.get("dur", 0.0) * 1e-6
        elif gpu:
            out["unattributed"] += e.get("dur", 0.0) * 1e-6
    return dict(out)


def unattributed_names(trace_events, stages: dict[str, str], top: int = 10) -> list:
    """`[[name, count], ...]`: the most frequent GPU events that match no HLO instruction."""
    gpu = device_pids(trace_events)
    names = collections.Counter(e["name"] for e in trace_events if e.get("ph") == "X" and e.get("pid") in gpu
                                and _hlo_name(e) not in stages)
    return [list(kv) for kv in names.most_common(top)]


def profile(method: str, fisher_fraction: float, args) -> dict:
    import jax

    from simile_jax import assets, configs, data, envs, methods, train

    env = envs.make(args.task)
    demos = None
    if method not in methods.RL_SWITCHES:  # TRPO on the true reward ("rl", "rl+lstm") needs none
        path = args.demos or assets.demos_path(args.task)
        demos, _ = data.train_test_split(data.load_demos(path, task=env))
    config = configs.config_for(args.task, method, env, demos, num_envs=args.num_envs,
                               rollout_length=args.rollout_length, fisher_fraction=fisher_fraction)
    trainer = train.make_trainer(config, env)
    state = jax.jit(trainer.init)(jax.random.key(0))
    n = args.iterations
    expert = None if demos is None else train.expert_data(demos, env)  # an argument, as in runner.run_training
    compiled = jax.jit(lambda s, e: jax.lax.scan(lambda c, _: trainer.iteration(c, e), s, None, n)).lower(
        state, expert).compile()
    for _ in range(2):
        state = jax.block_until_ready(compiled(state, expert)[0])
    t0 = time.perf_counter()
    for _ in range(args.calls):
        state = jax.block_until_ready(compiled(state, expert)[0])
    wall = (time.perf_counter() - t0) / (args.calls * n)
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
        for _ in range(args.calls):
            state = jax.block_until_ready(compiled(state, expert)[0])
        jax.profiler.stop_trace()
        (path,) = glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
        with gzip.open(path) as f:
            events = json.load(f)["traceEvents"]
    stages = op_stages(compiled.as_text())
    per_stage = stage_seconds(events, stages)
    iterations = args.calls * n
    ms = {k: 1000 * v / iterations for k, v in sorted(per_stage.items(), key=lambda kv: -kv[1])}
    total = sum(ms.values())
    row = {"task": args.task, "method": method, "num_envs": config.num_envs,
           "rollout_length": config.rollout_length, "fisher_fraction": config.fisher_fraction,
           "iterations_profiled": iterations, "wall_ms_per_iteration": 1000 * wall,
           "op_ms_per_iteration_by_stage": ms, "op_ms_per_iteration_total": total,
           "share_by_stage": {k: v / total for k, v in ms.items()} if total else {}}
    if device_pids(events):
        row["unattributed_kernels"] = unattributed_names(events, stages)
    elif total < 0.5 * 1000 * wall:
        # seen on the CPU at 150 profiled iterations (--iterations 30): the ops summed to 16% of the wall
        # time (results/profile_iteration_cpu_trace_lost.json), where 15 iterations sum to more than it
        row["trace_incomplete"] = True
        print(f"warning: {method}: the traced ops sum to {total:.1f} ms per iteration, under half the "
              f"{1000 * wall:.1f} ms wall time; the trace has lost events. Profile fewer iterations "
              "(--iterations, --calls).", file=sys.stderr)
    return row


def main(argv=None):
    from benchmarks.common import write_results

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cartpole")
    parser.add_argument("--demos", default=None, help="demonstrations (.npz) where the task ships none (MJX tasks)")
    parser.add_argument("--methods", nargs="+", default=["gail", "gail+simile"],
                        help="the paper's methods, or rl / rl+lstm (TRPO on the true reward)")
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--rollout-length", type=int, default=None)
    parser.add_argument("--fisher-fractions", nargs="+", type=float, default=[1.0],
                        help="one profile per share of envs in TRPO's Fisher-vector products")
    parser.add_argument("--iterations", type=int, default=3, help="iterations per call")
    parser.add_argument("--calls", type=int, default=5, help="profiled calls (after 2 warm-up calls)")
    parser.add_argument("--out", default=os.path.join(HERE, "results", "profile_iteration_cpu.json"))
    args = parser.parse_args(argv)
    # before JAX starts: on a GPU, kernels inside CUDA graphs lose their HLO attribution
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {NO_COMMAND_BUFFERS}".strip()
    rows = []
    for fisher_fraction in args.fisher_fractions:
        for method in args.methods:
            row = profile(method, fisher_fraction, args)
            rows.append(row)
            print(f"{method}, Fisher on {fisher_fraction:g} of envs: {row['wall_ms_per_iteration']:.1f} ms/iteration "
                  "wall; ops by stage (ms/iteration): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in row["op_ms_per_iteration_by_stage"].items()), flush=True)
            write_results(args.out, rows, xla_flags=os.environ.get("XLA_FLAGS", ""))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
