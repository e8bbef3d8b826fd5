"""End-to-end training throughput: seconds per iteration and env steps/s of each method.

    python benchmarks/train_throughput.py --tasks cartpole --methods rl gail gail+simile --num-envs 100
    python benchmarks/train_throughput.py --tasks hopper ant --num-envs 4096 16384 --out ...

One iteration is the whole jitted program (rollout, classifier update, GAE, TRPO, value fit).
Compile time of the first call is reported apart; the steady state is the median over repeats of
`--iterations` iterations run in one `lax.scan`. Demonstrations for the imitation methods are
sampled from a randomly initialised policy: their content does not change the cost. Env steps/s
= num_envs * rollout_length / seconds per iteration; compare it with env_throughput.py's raw
figure at the same batch.

`--devices N` runs the sharded path of docs/devices.md (the env batch over a mesh of the first N
devices, as `simile-jax train` does; results to ..._devicesN.json); without it, the plain
unsharded program. `--devices 1` against no option measures the sharded path's overhead on one
device.

`--seeds N` vmaps N seeds in one program, as `simile-jax train --seeds N` does; env steps/s then
count every seed's (N * num_envs * rollout_length per iteration).

`--backend mjx mujoco` gives a row for each physics backend of a MuJoCo task (`envs.BACKENDS`;
the mujoco backend has no CPU groups); results to ..._<backends>.json unless it is mjx alone.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from benchmarks.common import chunk_setting, command_line, device_slug, median_seconds, write_results  # noqa: E402
from simile_jax import envs, expert, methods, networks, normalizer, train  # noqa: E402


def uses_lstm(method: str) -> bool:
    switches = methods.method_switches(method)
    return "lstm" in (switches.get("policy"), switches.get("classifier"))


def random_demos(env, num_trajectories: int = 10):
    policy = networks.make_policy("mlp", env.observation_size, env.action_size, env.discrete, 16)
    params = policy.init(jax.random.key(0))
    return expert.sample_demos(env, policy, params, normalizer.init_stats(env.observation_size),
                               jax.random.key(1), num_trajectories, seed=0)


def peak_memory_bytes():
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def bench(env, demos, method: str, num_envs: int, rollout_length: int, iterations: int, repeats: int,
          hidden_size: int, devices: int | None = None, lstm_unroll: int = 1, seeds: int = 1,
          **config_changes) -> dict:
    """Times `iterations` training iterations of `method`, `repeats` times after a warm-up, of one
    seed or of `seeds` seeds vmapped in one program; any other `TrainConfig` field may be set
    through `config_changes`."""
    if seeds > 1 and devices is not None:
        raise ValueError("--seeds > 1 runs the unsharded program: leave out --devices")
    switches = methods.method_switches(method)
    config = train.TrainConfig(num_envs=num_envs, rollout_length=rollout_length, num_iterations=iterations,
                               eval_every=iterations, hidden_size=hidden_size, lstm_unroll=lstm_unroll,
                               **switches, **config_changes)
    mesh = None if devices is None else train.make_mesh(devices)  # --devices: the sharded path
    trainer = train.make_trainer(config, env, mesh=mesh)
    if seeds == 1:
        iteration = trainer.iteration
        state = jax.jit(trainer.init)(jax.random.key(0))
    else:  # as runner.run_training: init and iteration vmapped over the seeds, the demonstrations shared
        iteration = jax.vmap(trainer.iteration, in_axes=(0, None))
        state = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), seeds))
    run_iterations = jax.jit(lambda s, e: jax.lax.scan(lambda c, _: iteration(c, e), s, None, iterations))
    if mesh is not None:
        shardings = train.state_shardings(state, mesh)
        state = jax.device_put(state, shardings)
        replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
        run_iterations = jax.jit(run_iterations, in_shardings=(shardings, replicated),
                                 out_shardings=(shardings, replicated))
    t0 = time.perf_counter()
    expert = None if switches["method"] == "rl" else train.expert_data(demos, env)  # an argument, as in runner
    compiled = run_iterations.lower(state, expert).compile()
    compile_s = time.perf_counter() - t0
    state_box = [jax.block_until_ready(compiled(state, expert)[0])]  # warm-up

    def once():
        state_box[0] = jax.block_until_ready(compiled(state_box[0], expert)[0])

    cpu0 = time.process_time()
    seconds, samples = median_seconds(once, repeats)
    cpu_per_iteration = (time.process_time() - cpu0) / (repeats * iterations)  # all threads
    per_iteration = seconds / iterations
    return {"task": env.name, "method": method, "num_envs": num_envs, "seeds": seeds,
            "rollout_length": rollout_length,
            "hidden_size": hidden_size, "lstm_unroll": lstm_unroll, "fisher_fraction": config.fisher_fraction,
            "cg_iters": config.cg_iters,
            "compile_seconds": compile_s,
            "seconds_per_iteration": per_iteration,
            "env_steps_per_second": seeds * num_envs * rollout_length / per_iteration,
            "cpu_seconds_per_iteration": cpu_per_iteration,
            "samples_seconds": samples, "iterations_per_sample": iterations,
            "peak_memory_bytes": peak_memory_bytes(), "devices": devices}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["cartpole"], choices=envs.NAMES)
    parser.add_argument("--methods", nargs="+", default=["rl", "rl+lstm", "gail", "gail+lstm-policy", "gail+simile",
                                                         "irl", "irl+simile"])
    parser.add_argument("--num-envs", nargs="+", type=int, default=[100])
    parser.add_argument("--rollout-length", type=int, default=50)
    parser.add_argument("--hidden-size", type=int, default=100)
    parser.add_argument("--lstm-unroll", nargs="+", type=int, default=[1],
                        help="TrainConfig.lstm_unroll; several values give a row each, in one process")
    parser.add_argument("--fisher-fraction", nargs="+", type=float, default=[1.0],
                        help="TrainConfig.fisher_fraction; several values give a row each, in one process")
    parser.add_argument("--cg-iters", nargs="+", type=int, default=[train.TrainConfig.cg_iters],
                        help="TRPO's conjugate-gradient iterations, one row per value (the Fisher products' share)")
    parser.add_argument("--iterations", type=int, default=3, help="iterations per timed sample")
    parser.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program (env steps/s count all)")
    parser.add_argument("--append", action="store_true", help="keep the results already in --out (one row per "
                        "process gives each row its own peak memory)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cpu-batch-chunk", nargs="+", default=["auto"], type=chunk_setting,
                        help="Env.cpu_batch_chunk: auto (the task's default), none, or N; several give rows each")
    parser.add_argument("--backend", nargs="+", default=["mjx"], choices=envs.BACKENDS,
                        help="physics backends of the MuJoCo tasks, a row each (classic tasks: one row)")
    parser.add_argument("--out", default=None)
    parser.add_argument("--devices", type=int, default=None,
                        help="shard the env batch over the first N devices (default: the unsharded program)")
    args = parser.parse_args()
    sharded = "" if args.devices is None else f"_devices{args.devices}"  # keeps the unsharded figures' file
    backends = "" if args.backend == ["mjx"] else "_" + "_".join(args.backend)
    out = args.out or f"benchmarks/results/train_throughput_{device_slug()}{sharded}{backends}.json"
    results = []
    if args.append and os.path.exists(out):
        with open(out) as f:
            results = json.load(f)["results"]
    for task in args.tasks:
        demos = None  # sampled once per task (their content does not change the cost)
        settings = [(b, c) for b in ([None] if task in envs.CLASSIC_NAMES else args.backend)
                    for c in (args.cpu_batch_chunk if b in (None, "mjx") else ["auto"])]
        for backend, chunk in settings:
            env = envs.make(task, cpu_batch_chunk=chunk, backend=backend)
            if demos is None:
                demos = random_demos(env)
            for num_envs, method, unroll, fisher, cg_iters in itertools.product(
                    args.num_envs, args.methods, args.lstm_unroll, args.fisher_fraction, args.cg_iters):
                if unroll != args.lstm_unroll[0] and not uses_lstm(method):
                    continue  # the unroll changes nothing without an LSTM: one row is enough
                r = bench(env, demos, method, num_envs, args.rollout_length, args.iterations, args.repeats,
                          args.hidden_size, args.devices, unroll, seeds=args.seeds, fisher_fraction=fisher,
                          cg_iters=cg_iters)
                r["cpu_batch_chunk"] = env.cpu_batch_chunk
                r["backend"] = backend
                r["command"] = command_line()  # rows of one file may come from several processes (--append)
                results.append(r)
                print(f"{task:12s} {backend or '':6s} {method:14s} S={args.seeds} B={num_envs:6d} "
                      f"T={args.rollout_length} H={args.hidden_size} unroll={unroll} fisher={fisher:g} cg={cg_iters} "
                      f"chunk={env.cpu_batch_chunk}: "
                      f"{r['seconds_per_iteration'] * 1e3:9.1f} ms/iter  {r['env_steps_per_second']:12.0f} steps/s  "
                      f"compile {r['compile_seconds']:5.1f} s  peak {r['peak_memory_bytes']}", flush=True)
                write_results(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
