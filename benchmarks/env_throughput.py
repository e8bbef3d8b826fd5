"""Raw environment throughput: env steps per second of random-action rollouts.

For each task and batch size B: ``jit(vmap(env.reset))`` once, then one jitted program that runs
``lax.scan`` over ``--steps`` steps of ``vmap(env.step)`` with uniformly random actions drawn inside
the scan. Compile time (lower + compile) is measured separately; the rollout is run once to warm
up, then ``--repeats`` timings with ``block_until_ready`` (each over enough back-to-back calls to
last ~0.2 s, for short rollouts); the median per call is reported as
``steps_per_s = B * steps / median_s``; ``steps_per_cpu_s`` divides by the CPU seconds (all threads,
the mean over the timed calls) instead: the cost, which other jobs on a shared CPU change far less.
The env is the one `simile_jax.envs.make` returns (time
limit, auto-reset and episode tracking included), stepped by ``envs.step_batch`` (on the CPU, in
groups of ``Env.cpu_batch_chunk`` envs where the task has one; ``--cpu-batch-chunk auto none 16``
gives a row for each setting); ``--raw`` also times the bare task step (``vmap`` of it, no wrappers,
no groups) to show what the wrappers cost. ``--backend mjx mujoco`` gives a row for each physics
backend of the MuJoCo tasks (`simile_jax.envs.BACKENDS`; the mujoco backend has no groups).
``--c-library`` adds, for each MuJoCo task, the C library's own floor at the same batch: open-loop
``mujoco.rollout.rollout`` of the mujoco backend's model (float64, random controls held over each
env step's ``n_frames`` physics steps, from the reset states, no resets) on as many threads as the
backend uses; ``steps_per_s`` counts env steps (``B * steps``), as the other rows do.

Examples:
    python benchmarks/env_throughput.py                               # all tasks, default sizes
    python benchmarks/env_throughput.py --tasks ant humanoid --batch-sizes 1024 4096 16384 65536
    python benchmarks/env_throughput.py --tasks cartpole --batch-sizes 1 4096 --steps 200 --raw
    python benchmarks/env_throughput.py --tasks hopper --backend mjx mujoco --batch-sizes 64 1024

Default batch sizes: classic 1 64 1024 4096, MJX 1 16 64. Results are written (after every
measurement, so a cut-off run keeps what it did) to
``benchmarks/results/env_throughput_<device>.json`` (``_<backend>...`` added unless the backend is
mjx alone; ``--append`` adds to the rows already there).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.common import chunk_setting, device_slug, median_seconds, write_results  # noqa: E402
from simile_jax import envs  # noqa: E402

DEFAULT_BATCHES = {"classic": (1, 64, 1024, 4096), "mjx": (1, 16, 64)}


def _sample_actions(env, key, batch):
    """Random actions for a batch: int32 ``[B]`` (discrete) or float32 ``[B, action_size]`` in [-1, 1]."""
    if env.discrete:
        return jax.random.randint(key, (batch,), 0, env.action_size, dtype=jnp.int32)
    return jax.random.uniform(key, (batch, env.action_size), minval=-1.0, maxval=1.0)


def make_rollout(env, n_steps: int, batch: int, raw: bool):
    """``(state, key) -> (state, key, reward_sum)``: ``n_steps`` batched random-action steps."""
    if raw:
        task = env.task

        def step_one(core, action):
            core, _, reward, _ = task.step(core, action)
            return core, reward

        step = jax.vmap(step_one)
    else:

        def step(state, action):
            state = envs.step_batch(env, state, action)
            return state, state.reward

    def rollout(state, key):
        def body(carry, _):
            state, key, total = carry
            key, key_act = jax.random.split(key)
            state, reward = step(state, _sample_actions(env, key_act, batch))
            return (state, key, total + jnp.sum(reward)), None

        (state, key, total), _ = jax.lax.scan(body, (state, key, jnp.zeros(())), None, length=n_steps)
        return state, key, total

    return rollout


def bench_one(env, state, batch, n_steps, repeats, raw):
    """Compiles and times one rollout; returns (result dict, final state)."""
    rollout = jax.jit(make_rollout(env, n_steps, batch, raw), donate_argnums=0)
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    compiled = rollout.lower(state, key).compile()
    compile_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    state, key, total = jax.block_until_ready(compiled(state, key))
    first_s = time.perf_counter() - t0
    # short rollouts (small classic batches) are timed over several calls, >= ~0.2 s per timing
    n_inner = int(min(1000, max(1, 0.2 // max(first_s, 1e-6))))
    carry = [state, key]

    def run():
        s, k = carry
        for _ in range(n_inner):
            s, k, _ = compiled(s, k)
        carry[0], carry[1] = jax.block_until_ready((s, k))

    cpu0 = time.process_time()
    med, times = median_seconds(run, repeats)
    cpu_s = (time.process_time() - cpu0) / (repeats * n_inner)  # CPU seconds per call, all threads
    med, times = med / n_inner, [t / n_inner for t in times]
    return {
        "compile_s": round(compile_s, 3),
        "first_run_s": round(first_s, 4),
        "calls_per_timing": n_inner,
        "run_s": round(med, 6),
        "run_s_all": [round(t, 6) for t in times],
        "step_ms": round(1e3 * med / n_steps, 4),
        "steps_per_s": round(batch * n_steps / med, 1),
        "cpu_s": round(cpu_s, 6),
        "steps_per_cpu_s": round(batch * n_steps / cpu_s, 1),
        "finite": bool(jnp.isfinite(total)),
    }, carry[0]


def bench_c_library(physics, batch, n_steps, repeats):
    """Times ``mujoco.rollout.rollout`` of the mujoco backend's model (``physics``: its `CPhysics`): ``batch``
    rollouts of ``n_steps`` env steps (``n_frames`` physics steps each), open loop, random controls in
    [-1, 1], on the backend's threads (MuJoCo's C library alone)."""
    import mujoco
    import numpy as np
    from mujoco import rollout as mj_rollout

    model, n_frames, threads = physics.model, physics.n_frames, physics.threads
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    state0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state0, spec)
    rng = np.random.default_rng(0)
    initial = np.tile(state0, (batch, 1))
    qpos = slice(1, 1 + model.nq)  # FULLPHYSICS: time, qpos, qvel, ...
    initial[:, qpos] += rng.uniform(-0.1, 0.1, (batch, model.nq))  # Brax's reset noise scale
    control = np.repeat(rng.uniform(-1, 1, (batch, n_steps, model.nu)), n_frames, axis=1)
    datas = [mujoco.MjData(model) for _ in range(threads)]
    out_state = np.empty((batch, n_steps * n_frames, initial.shape[1]))

    def run():
        mj_rollout.rollout(model, datas, initial, control, initial_warmstart=np.zeros((batch, model.nv)),
                           state=out_state, persistent_pool=True)

    t0 = time.perf_counter()
    run()
    first_s = time.perf_counter() - t0
    cpu0 = time.process_time()
    med, times = median_seconds(run, repeats)
    cpu_s = (time.process_time() - cpu0) / repeats
    return {
        "threads": threads, "n_frames": n_frames, "first_run_s": round(first_s, 4), "run_s": round(med, 6),
        "run_s_all": [round(t, 6) for t in times], "step_ms": round(1e3 * med / n_steps, 4),
        "steps_per_s": round(batch * n_steps / med, 1), "cpu_s": round(cpu_s, 6),
        "steps_per_cpu_s": round(batch * n_steps / cpu_s, 1), "finite": bool(np.isfinite(out_state).all()),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(envs.NAMES), choices=envs.NAMES)
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=None,
                        help="for every task (default: classic 1 64 1024 4096, MJX 1 16 64)")
    parser.add_argument("--steps", type=int, default=100, help="steps per rollout (one lax.scan)")
    parser.add_argument("--mjx-steps", type=int, default=None, help="steps for MJX tasks (default --steps)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs after one warm-up run")
    parser.add_argument("--raw", action="store_true", help="also time the bare task step (no wrappers)")
    parser.add_argument("--cpu-batch-chunk", nargs="+", default=["auto"], type=chunk_setting,
                        help="Env.cpu_batch_chunk of the wrapped env: auto (the task's default), none, or N; "
                             "several give a row each")
    parser.add_argument("--backend", nargs="+", default=["mjx"], choices=envs.BACKENDS,
                        help="physics backends of the MuJoCo tasks; several give a row each (classic tasks: one row)")
    parser.add_argument("--c-library", action="store_true",
                        help="also time mujoco.rollout of each MuJoCo task's model (the C library's own floor)")
    parser.add_argument("--out", default=None, help="default benchmarks/results/env_throughput_<device>.json")
    parser.add_argument("--append", action="store_true", help="keep the results already in --out")
    args = parser.parse_args(argv)

    suffix = "" if args.backend == ["mjx"] else "_" + "_".join(args.backend)
    out = args.out or os.path.join("benchmarks", "results", f"env_throughput_{device_slug()}{suffix}.json")
    dev = jax.devices()[0]
    print(f"device: {dev.platform} ({dev.device_kind}), jax {jax.__version__}; writing {out}", flush=True)

    plan = []
    for name in args.tasks:
        kind = "classic" if name in envs.CLASSIC_NAMES else "mjx"
        batches = sorted(args.batch_sizes or DEFAULT_BATCHES[kind])
        n_steps = args.steps if kind == "classic" or args.mjx_steps is None else args.mjx_steps
        for backend in ([None] if kind == "classic" else args.backend):
            for chunk in args.cpu_batch_chunk if backend in (None, "mjx") else ["auto"]:
                plan.append((name, kind, batches, n_steps, "wrapped", chunk, backend))
            if args.raw:
                plan.append((name, kind, batches, n_steps, "raw", None, backend))
        if args.c_library and kind == "mjx":
            plan.append((name, kind, batches, n_steps, "c_library", None, "mujoco"))
    total = sum(len(p[2]) for p in plan)

    results, done, t_start = [], 0, time.perf_counter()
    commands = []
    if args.append and os.path.exists(out):
        with open(out) as f:
            previous = json.load(f)
        results = previous["results"]
        commands = previous.get("earlier_commands", []) + [previous["command"]]
    config = {"steps": args.steps, "mjx_steps": args.mjx_steps, "repeats": args.repeats, "dtype": "float32"}
    for name, kind, batches, n_steps, variant, chunk, backend in plan:
        env = envs.make(name, cpu_batch_chunk=chunk, backend=backend)
        raw, c_library = variant == "raw", variant == "c_library"
        if not c_library:  # one reset at the largest batch; smaller batches take a slice of it
            t0 = time.perf_counter()
            reset = jax.jit(jax.vmap(env.task.reset if raw else env.reset)).lower(
                jax.random.split(jax.random.PRNGKey(0), batches[-1])).compile()
            reset_compile_s = time.perf_counter() - t0
            full = reset(jax.random.split(jax.random.PRNGKey(0), batches[-1]))
            if raw:
                full = full[0]  # (core, obs) -> core
            full = jax.block_until_ready(full)
        for batch in batches:
            done += 1
            groups = f" chunk={env.cpu_batch_chunk}" if variant == "wrapped" and env.cpu_batch_chunk else ""
            head = f"[{done}/{total}] {name:12s} {backend or '':6s} {variant:7s} B={batch:<6d} T={n_steps}{groups}"
            print(f"{head} ...", end="", flush=True)
            row = {"task": name, "kind": kind, "backend": backend, "variant": variant, "batch_size": batch,
                   "steps": n_steps, "repeats": args.repeats}
            if not c_library:
                row.update(cpu_batch_chunk=None if raw else env.cpu_batch_chunk,
                           reset_compile_s=round(reset_compile_s, 3), reset_batch=batches[-1])
            try:
                if c_library:
                    r = bench_c_library(env.task.physics, batch, n_steps, args.repeats)
                else:
                    if batch == batches[-1]:
                        state, full = full, None
                    else:
                        state = jax.tree.map(lambda x, b=batch: x[:b], full)
                    r, state = bench_one(env, state, batch, n_steps, args.repeats, raw)
                    del state
                row.update(r)
                compile_s = f" compile {r['compile_s']:.1f}s," if "compile_s" in r else ""
                print(f"{compile_s} {r['step_ms']:.3f} ms/step, {r['steps_per_s']:,.0f} env steps/s", flush=True)
            except Exception as e:  # e.g. out of device memory at large batches: record, go on
                row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
                print(f" FAILED: {row['error']}", flush=True)
                traceback.print_exc(limit=2)
            results.append(row)
            write_results(out, results, config=config, elapsed_s=round(time.perf_counter() - t_start, 1),
                          **({"earlier_commands": commands} if commands else {}))
        full = None
    print(f"done in {time.perf_counter() - t_start:.0f}s -> {out}", flush=True)


if __name__ == "__main__":
    main()
