"""Host-side drivers: run seeds vmapped in one program, in chunks (`run_training`), and the runs of the CLI
and the experiment grid (`train_imitation`, `train_bc`, `train_expert`).

Library users call `train.make_train` directly; these functions are what the CLI and the
experiment grid use: they add progress lines, checkpoints and a time budget, and write their results
through `outputs` (per-iteration CSV and TensorBoard logs, a final evaluation JSON, a learning-curve
PNG, the final policies). A run's `TrainConfig` is assembled by `configs`; shifted-dynamics
evaluation is `shifted`.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from simile_jax import (
    bc,
    checkpoint,
    checks,
    configs,
    data,
    envs,
    expert,
    networks,
    outputs,
    policy_io,
    rollout,
    shifted,
    train,
)


class OutOfTime(Exception):
    """A run stopped on its time budget (`max_seconds`), checkpointed; resuming goes on from there."""


class NonFiniteError(RuntimeError):
    """The training state turned NaN or infinite; the run stopped before saving it."""


def run_info(config: train.TrainConfig, env, demos, seeds: int, seed: int, chunk_iterations: int) -> dict:
    """What a checkpoint must match to be resumed: the config, env, demos (sha256), seeds and chunking."""
    info = configs.config_dict(config)
    info.update(env=env.name, episode_length=env.episode_length, seeds=seeds, seed=seed,
                chunk_iterations=chunk_iterations, **outputs.backend_entry(env))
    if demos is not None:
        h = hashlib.sha256()
        for a in (demos.obs, demos.actions, demos.lengths):
            h.update(np.ascontiguousarray(a).tobytes())
        info["demos_sha256"] = h.hexdigest()
    return info


def _check_finite(metrics: dict, first_iteration: int, checkpoint_dir, last_saved) -> None:
    """Raises NonFiniteError if `guard/nonfinite_state` [S, I] of a chunk is > 0 anywhere."""
    train_m = metrics["train"]
    bad = np.asarray(train_m["guard/nonfinite_state"]) > 0
    if not bad.any():
        return
    seeds = np.flatnonzero(bad.any(axis=1))
    s, i = seeds[0], int(np.argmax(bad[seeds[0]]))
    counts = ", ".join(f"{name.split('_', 1)[1]} {int(np.asarray(train_m[name])[s, i])}"
                       for name in sorted(train_m) if name.startswith("guard/"))
    where = (f"the last good checkpoint is iteration {last_saved} in {checkpoint_dir}" if last_saved is not None
             else "no checkpoint was saved")
    raise NonFiniteError(f"training state turned non-finite at iteration {first_iteration + i} "
                         f"(seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}; non-finite counts: "
                         f"{counts}); stopped without saving it; {where}")


def run_training(config: train.TrainConfig, env, demos, seeds: int, seed: int = 0, log=print,
                 chunk_evals: int = 1, checkpoint_dir=None, checkpoint_every: int = 1, max_to_keep: int = 2,
                 resume: bool = False, devices=None, max_seconds: float | None = None, checkpoint_envs: bool = True,
                 held_out_demos=None, progress_fn=None, should_stop=None, log_dir=None, restore_only: bool = False):
    """Trains `seeds` seeds vmapped in one program; returns `(state, metrics)`, leading axis [S]: the
    metrics as numpy, the state as jax arrays on the devices (laid out as described below).

    The run goes in chunks of `chunk_evals` evaluation blocks (`config.eval_every` iterations each),
    logging after each. With `checkpoint_dir`, the whole state and the metrics so far are saved
    there after every `checkpoint_every` chunks and after the last (`checkpoint.py`, the last
    `max_to_keep` kept); `resume=True` continues from the latest intact checkpoint, and the result
    equals an uninterrupted run's bitwise (same program, same chunks). Without `resume`, a
    `checkpoint_dir` that holds checkpoints is refused (FileExistsError). A chunk whose state turns
    non-finite raises `NonFiniteError`; it is not saved. `metrics["calls"]` lists every call that has
    trained the run, this one last (`checkpoint.write_calls`: the iterations, wall seconds and device of
    each; kept in `checkpoint_dir/calls.json`, so a resumed run's list holds the earlier calls too).

    `checkpoint_envs=False` leaves the rollout state (`TrainState.rollout_state`: the env states, the
    policy's carry and a_{t-1}, `[S, B, ...]`) out of the checkpoints, which keeps them small (an MJX
    task's env states are tens of MiB per seed at thousands of envs, `benchmarks/env_state_size.py`).
    A resume from such a checkpoint starts fresh episodes in every env (reset with the seed's key
    folded with the iteration) and is then no longer bitwise the uninterrupted run; everything
    learned (networks, optimiser, observation statistics, PRNG key) is restored. A run must be
    resumed with the setting it was saved with (CheckpointError otherwise).

    `max_seconds`: a wall-clock budget for this call's training. The run stops after the first chunk
    that ends past it, saves a checkpoint there (with `checkpoint_dir`) and returns the iterations
    done so far (`metrics` then cover fewer than `config.num_iterations`); `resume=True` continues it.

    `held_out_demos`: demonstrations the classifier does not train on, scored every iteration
    (`train.expert_data`); `train_imitation` passes the test part of `data.train_test_split`.

    Progress: `log` gets a line when compiling starts and one with its duration, then one per chunk
    (iteration, evaluation return with its spreads over seeds and over episodes, env steps/s, time
    left). `progress_fn(iteration, metrics)`, if given, is called on the host after every chunk, as
    brax's `train` calls its own: `iteration` is the number of iterations done, `metrics` a dict of
    the chunk's `"train"` `{name: [S, I_chunk]}` and `"eval"` `{name: [S, E_chunk]}` numpy arrays and
    the numbers `"iterations"` (planned), `"eval/return_mean"` (the latest evaluation, mean over
    seeds), `"eval/return_std_over_seeds"`, `"eval/return_std_over_episodes"` (mean over seeds),
    `"env_steps"` (training env steps of all seeds so far, evaluations not counted),
    `"env_steps_per_second"` (this chunk's), `"chunk_seconds"`, `"seconds_left"` (this call's wall
    seconds per chunk so far, saves included, times the chunks left) and `"compile_seconds"`.
    `should_stop()`, if given, is asked after every chunk: True stops the run there, checkpointed, as
    `max_seconds` does (the CLI's first Ctrl-C).

    `restore_only=True` (with `resume=True`): returns the latest checkpoint's state and metrics without
    training further or adding a call, for saving the result of a run that was killed before it did.

    `log_dir`: a folder where `MetricsLog` keeps `metrics.csv`, `eval_curve.csv` and `tensorboard/`
    up to date after every chunk: a killed run keeps them up to its last chunk, and a resumed run
    writes them again from its checkpoint's metrics and goes on appending (no iteration twice).

    `devices` (`train.make_mesh`: None for all visible, an int N for the first N, a list of devices
    or a `Mesh`): the env batch of every seed is sharded over them, one program for one device or
    many (`docs/devices.md`); the state's rollout leaves `[S, B, ...]` are split along B, everything
    else replicated, and the metrics come back replicated. ValueError if `config.num_envs` is not a
    multiple of the number of devices, or more devices are asked for than are visible.
    """
    call_start = time.time()
    chunk_iterations = config.eval_every * chunk_evals
    if max_seconds is not None and not max_seconds > 0:
        raise ValueError(f"max_seconds must be > 0, got {max_seconds}")
    if restore_only and not resume:
        raise ValueError("restore_only=True needs resume=True (a checkpoint to restore)")
    for name, value in (("seeds", seeds), ("chunk_evals", chunk_evals), ("checkpoint_every", checkpoint_every)):
        if not checks.is_count(value):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if config.num_iterations % chunk_iterations:
        raise ValueError(f"num_iterations ({config.num_iterations}) must be a multiple of eval_every * chunk_evals "
                         f"({chunk_iterations})")
    mesh = train.make_mesh(devices)
    if envs.backend_of(env) == "mujoco" and mesh.devices.size > 1:
        raise ValueError(f"the mujoco backend steps the physics on the host and cannot shard the env batch over "
                         f"{mesh.devices.size} devices; pass --devices 1 (devices=1), or use the mjx backend")
    trainer = train.make_trainer(config, env, mesh)
    keys = jax.random.split(jax.random.key(seed), seeds)
    shardings = train.state_shardings(jax.eval_shape(jax.vmap(trainer.init), keys), mesh, env_axis=1)
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    init = jax.jit(jax.vmap(trainer.init), in_shardings=replicated, out_shardings=shardings)
    # the demonstrations are an argument, not constants of the program (see train.py)
    run = jax.jit(jax.vmap(lambda s, e: trainer.run(s, chunk_evals, e), in_axes=(0, None)),
                  in_shardings=(shardings, replicated), out_shardings=(shardings, replicated))
    expert = None if config.method == "rl" else jax.device_put(train.expert_data(demos, env, held_out_demos),
                                                                 replicated)
    info = run_info(config, env, demos, seeds, seed, chunk_iterations)
    info["checkpoint_envs"] = checkpoint_envs
    ckpt = None
    if checkpoint_dir is not None and jax.process_count() > 1:
        raise ValueError("checkpoints are written from one host: pass checkpoint_dir=None (--checkpoint-every 0) "
                         "under jax.distributed (docs/devices.md)")
    if checkpoint_dir is not None:
        checkpoint_dir = Path(checkpoint_dir)
        if resume and not checkpoint.steps_in(checkpoint_dir):
            raise checkpoint.CheckpointError(f"no checkpoint to resume from in {checkpoint_dir}")
        if not resume and checkpoint.steps_in(checkpoint_dir):
            raise FileExistsError(f"{checkpoint_dir} holds checkpoints of an earlier run; resume it (--resume) or "
                                  f"choose another output folder (nothing is deleted)")
        ckpt = checkpoint.Checkpoints(checkpoint_dir, max_to_keep)
    elif resume:
        raise ValueError("resume=True needs a checkpoint_dir")
    compile_start = time.time()
    log(f"  compiling the training program ({seeds} seed{'s' if seeds > 1 else ''} x {config.num_envs} envs, "
        f"{chunk_iterations} iteration{'s' if chunk_iterations > 1 else ''} a chunk)")
    init = init.lower(keys).compile()
    compile_seconds = time.time() - compile_start
    state = init(keys)
    live = outputs.MetricsLog(log_dir) if log_dir is not None else None
    steps_per_iteration = seeds * config.num_envs * config.rollout_length
    done, chunks, last_saved, seconds, calls = 0, [], None, [], []
    try:
        if resume:
            # a key added after a checkpoint was written matches its default, the old behaviour
            defaults = {**configs.config_dict(train.TrainConfig()), "checkpoint_envs": True}
            done, restored_state, restored, _ = ckpt.restore(_saved_part(state, checkpoint_envs), info,
                                                             defaults=defaults)
            if not checkpoint_envs:
                fresh = init(jax.vmap(lambda k: jax.random.fold_in(k, done))(keys))
                restored_state = restored_state.replace(rollout_state=fresh.rollout_state)
            state = jax.device_put(restored_state, shardings)
            if done % chunk_iterations or done > config.num_iterations:
                raise checkpoint.CheckpointError(f"{checkpoint_dir / str(done)} is at iteration {done}, not a chunk "
                                                 f"boundary of this run")
            moved = ckpt.quarantine(done)
            if moved:
                log(f"  moved damaged checkpoints aside: {', '.join(p.name for p in moved)}")
            chunks, last_saved = [restored], done
            calls = checkpoint.read_calls(checkpoint_dir)
        if restore_only:
            log(f"  restored iteration {done}/{config.num_iterations} ({checkpoint_dir / str(done)}), not training")
            metrics = outputs.join_chunks(chunks)
            metrics["chunk_seconds"], metrics["calls"] = np.zeros(0), calls
            return state, metrics
        calls.append({"from_iteration": done, "to_iteration": done, "seconds": time.time() - call_start,
                      "device": outputs.device_name()})
        if ckpt is not None:
            checkpoint.write_calls(checkpoint_dir, calls)
        if resume:
            log(f"  resuming from iteration {done}/{config.num_iterations} ({checkpoint_dir / str(done)})")
        if done < config.num_iterations:  # the state as restored has the avals of a fresh one
            compile_start = time.time()
            run_chunk = run.lower(state, expert).compile()
            compile_seconds += time.time() - compile_start
        log(f"  compiled in {compile_seconds:.1f} s")
        start = time.time()
        total_chunks = config.num_iterations // chunk_iterations
        for c in range(done // chunk_iterations, total_chunks):
            t0 = time.time()
            state, metrics = run_chunk(state, expert)
            metrics = jax.device_get(metrics)
            chunks.append(metrics)
            done = (c + 1) * chunk_iterations
            seconds.append(time.time() - t0)
            progress = _progress(metrics, config, done, seconds, total_chunks - c - 1,
                                 steps_per_iteration * chunk_iterations, compile_seconds,
                                 (time.time() - start) / len(seconds))
            log(_progress_line(progress, done, seeds, config.eval_episodes, time.time() - start))
            _check_finite(metrics, done - chunk_iterations + 1, checkpoint_dir, last_saved)
            if live is not None:
                live.update(chunks)
            if progress_fn is not None:
                progress_fn(done, progress)
            out_of_time = max_seconds is not None and time.time() - start > max_seconds
            stop_asked = should_stop is not None and bool(should_stop())
            last = done == config.num_iterations or out_of_time or stop_asked
            if ckpt is not None and ((c + 1) % checkpoint_every == 0 or last):
                if len(chunks) > 1:
                    chunks = [outputs.join_chunks(chunks)]
                path = ckpt.save(done, _saved_part(state, checkpoint_envs), chunks[0], info)
                last_saved = done
                calls[-1].update(to_iteration=done, seconds=time.time() - call_start)
                checkpoint.write_calls(checkpoint_dir, calls)
                log(f"  checkpoint: saved iteration {done} ({path})")
            if out_of_time and done < config.num_iterations:
                log(f"  stopped at iteration {done}/{config.num_iterations}: past the budget of {max_seconds:g} s")
                break
            if stop_asked and done < config.num_iterations:
                log(f"  stopped at iteration {done}/{config.num_iterations}, as asked")
                break
    finally:
        if ckpt is not None:
            ckpt.close()
        if live is not None:
            live.close()
    metrics = outputs.join_chunks(chunks)
    metrics["chunk_seconds"] = np.asarray(seconds)  # wall seconds of each chunk run by this call
    if ckpt is None:
        calls[-1].update(to_iteration=done, seconds=time.time() - call_start)
    # every call that trained the run (`checkpoint.write_calls`): a killed call counts up to its last save
    metrics["calls"] = calls
    return state, metrics


def duration(seconds: float) -> str:
    """`seconds` for a person: '42 s', '3 min 05 s', '2 h 10 min'."""
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds // 60 % 60:02d} min"


def _progress(metrics, config, done, seconds, chunks_left, steps_per_chunk, compile_seconds,
              wall_per_chunk) -> dict:
    """What `run_training` hands `progress_fn` after a chunk (see there); `wall_per_chunk`: this call's wall
    seconds per chunk so far (its saves and logs included)."""
    ev = metrics["eval"]
    means = np.asarray(ev["eval/return_mean"], np.float64)[:, -1]
    stds = np.asarray(ev["eval/return_std"], np.float64)[:, -1]
    chunk_iterations = np.shape(metrics["train"]["guard/nonfinite_state"])[1]
    return {"train": metrics["train"], "eval": ev, "iterations": config.num_iterations,
            "eval/return_mean": float(means.mean()), "eval/return_std_over_seeds": float(means.std()),
            "eval/return_std_over_episodes": float(stds.mean()),
            "env_steps": done * steps_per_chunk // chunk_iterations,
            "env_steps_per_second": steps_per_chunk / seconds[-1], "chunk_seconds": seconds[-1],
            "seconds_left": wall_per_chunk * chunks_left, "compile_seconds": compile_seconds}


def _spread(std_over_seeds: float, seeds: int, std_over_episodes: float, episodes: int) -> str:
    """What a console return's spreads are over: "sd S over N seeds, E over M episodes" (seeds left out for one)."""
    over_seeds = f"sd {std_over_seeds:.2f} over {seeds} seeds, " if seeds > 1 else "sd "
    return over_seeds + f"{std_over_episodes:.2f} over {episodes} episodes"


def _progress_line(progress: dict, done: int, seeds: int, episodes: int, elapsed: float) -> str:
    """One chunk's console line: the latest evaluation with what its spreads are over, speed, time left."""
    spread = _spread(progress["eval/return_std_over_seeds"], seeds, progress["eval/return_std_over_episodes"], episodes)
    return (f"  iter {done:4d}/{progress['iterations']}  eval return {progress['eval/return_mean']:8.2f} "
            f"({spread})  {progress['env_steps_per_second']:,.0f} env steps/s  ({progress['chunk_seconds']:.1f} s, "
            f"{duration(elapsed)} so far, {duration(progress['seconds_left'])} left)")


def _saved_part(state: train.TrainState, checkpoint_envs: bool) -> train.TrainState:
    """What a checkpoint holds of `state`: all of it, or all but the rollout state (None)."""
    return state if checkpoint_envs else state.replace(rollout_state=None)


def _steady_seconds_per_iteration(chunk_seconds, config: train.TrainConfig, chunk_evals: int = 1) -> float | None:
    """Wall seconds per iteration without compilation: the mean over the chunks after the first (which
    compiles), or the only chunk's; None (JSON null) if this call ran none (a resumed run that had finished)."""
    chunk_seconds = np.asarray(chunk_seconds, np.float64)
    if chunk_seconds.size == 0:
        return None
    steady = chunk_seconds[1:] if chunk_seconds.size > 1 else chunk_seconds
    return float(steady.mean() / (config.eval_every * chunk_evals))


def convergence(metrics, config: train.TrainConfig) -> dict:
    """First evaluated iteration reaching 90% / 95% of the expert's normalised score, per seed (-1: never)."""
    ev = metrics["eval"]
    its = train.convergence(jnp.asarray(ev["eval/return_mean"]), jnp.asarray(ev["eval/iteration"]),
                            config.expert_score, config.random_score)
    return {name: [int(v) for v in np.asarray(x)] for name, x in its.items()}


def train_imitation(task: str, method: str, env, demos, seeds: int, out: Path | None, seed: int = 0,
                    log=print, checkpoint_dir=None, checkpoint_every: int = 1, resume: bool = False,
                    devices=None, shifts=(), max_seconds: float | None = None, checkpoint_envs: bool = True,
                    progress_fn=None, should_stop=None, **overrides) -> dict:
    """Runs one method (GAIL or IRL family) on `task` from `demos`; returns the summary dict.
    `checkpoint_dir`, `checkpoint_every`, `resume`, `devices`, `max_seconds`, `checkpoint_envs`,
    `progress_fn`, `should_stop`: see `run_training`; `out`'s metrics.csv, eval_curve.csv and
    tensorboard/ are written after every chunk (`run_training`'s `log_dir`). `shifts`: override dicts
    of shifted dynamics on which the final policies are also evaluated (`evaluate_shifted`). A run that
    `max_seconds` or `should_stop` stopped early writes no results to `out` (evaluation.json, learning
    curve, policies; its last checkpoint holds it, and the live logs stay) and returns
    `{"finished": False, "iterations_done", "iterations_planned"}`."""
    if env.name != task:
        raise ValueError(f"train_imitation: env {env.name!r} is not task {task!r}, whose defaults it would take")
    train_demos, test_demos = data.train_test_split(demos)
    config = configs.config_for(task, method, env, demos, **overrides)
    t0 = time.time()
    state, metrics = run_training(config, env, train_demos, seeds, seed, log, checkpoint_dir=checkpoint_dir,
                                  checkpoint_every=checkpoint_every, resume=resume, devices=devices,
                                  max_seconds=max_seconds, checkpoint_envs=checkpoint_envs,
                                  held_out_demos=test_demos, progress_fn=progress_fn, should_stop=should_stop,
                                  log_dir=out)
    elapsed = time.time() - t0
    iterations_done = int(np.asarray(metrics["eval"]["eval/iteration"])[0, -1])
    if iterations_done < config.num_iterations:
        return {"task": task, "method": method, "finished": False, "iterations_done": iterations_done,
                "iterations_planned": config.num_iterations}
    final = np.asarray(metrics["eval"]["eval/return_mean"])[:, -1]
    summary = {"task": task, "method": method, "seeds": seeds, "final_return": outputs.summary_stats(final),
               "final_return_episode_std": np.asarray(metrics["eval"]["eval/return_std"])[:, -1].tolist(),
               "expert_score": config.expert_score, "random_score": config.random_score,
               "normalized_score": outputs.summary_stats(train.normalized_score(final, config.expert_score,
                                                                                 config.random_score)),
               "convergence": convergence(metrics, config), "wall_seconds": elapsed,
               "seconds_per_iteration": _steady_seconds_per_iteration(metrics["chunk_seconds"], config),
               "config": configs.config_dict(config),
               # with checkpoint_envs False, every call after the first started fresh episodes
               "calls": metrics["calls"], "checkpoint_envs": checkpoint_envs,
               "environment": outputs.environment_info(), "devices": int(train.make_mesh(devices).devices.size),
               **outputs.backend_entry(env)}
    if shifts:
        summary["shifted"] = shifted.evaluate_shifted(task, config, state, shifts, seed=seed, log=log,
                                                      expert_dir=demos.metadata.get("expert_dir"),
                                                      backend=envs.backend_of(env))
    if out is not None:
        outputs.plot_curve(out, metrics, f"{method} on {task}", config.expert_score, config.random_score)
        outputs.save_final_policies(out, state.policy_params, state.obs_stats, task=task, env=env,
                                    kind=config.policy, hidden_size=config.hidden_size, method=method,
                                    prev_action=config.policy_prev_action)
        outputs.write_evaluation(out, summary)
    return summary


def train_bc(task: str, env, demos, seeds: int, out: Path | None, simile: bool = False, seed: int = 0,
             log=print, **overrides) -> dict:
    """Behavioural cloning (MLP, or LSTM with `simile`) on `task`; returns the summary dict."""
    train_demos, test_demos = data.train_test_split(demos)
    config = bc.BCConfig(policy="lstm" if simile else "mlp", **{k: v for k, v in overrides.items() if v is not None})
    _, fn = bc.make_bc(config, env, train_demos, test_demos)
    t0 = time.time()
    keys = jax.random.split(jax.random.key(seed), seeds)
    (params, stats), metrics = jax.device_get(jax.jit(jax.vmap(fn, in_axes=(0, None)))(keys, fn.data))
    elapsed = time.time() - t0
    expert_score = float(demos.metadata["expert_score_mean"])
    random_score = configs.random_score_of(env, demos)  # measured by rollouts when the metadata lacks it
    final = np.asarray(metrics["eval/return_mean"])
    mean_action = np.asarray(metrics["eval/mean_action_return_mean"])
    spread = _spread(final.std(), seeds, np.asarray(metrics["eval/return_std"]).mean(), config.eval_episodes)
    log(f"  bc{'+simile' if simile else ''}: eval return {final.mean():.2f} ({spread}); with the mean action "
        f"{mean_action.mean():.2f} ({elapsed:.1f} s)")
    summary = {"task": task, "method": "bc+simile" if simile else "bc", "seeds": seeds,
               "final_return": outputs.summary_stats(final),
               "final_return_episode_std": np.asarray(metrics["eval/return_std"]).reshape(-1).tolist(),
               "expert_score": expert_score, "random_score": random_score,
               "normalized_score": outputs.summary_stats(train.normalized_score(final, expert_score, random_score)),
               # the policy's mean action over the same episodes' starts (the headline above samples, as
               # every method's evaluation does)
               "final_return_mean_action": outputs.summary_stats(mean_action),
               "normalized_score_mean_action": outputs.summary_stats(
                   train.normalized_score(mean_action, expert_score, random_score)),
               "config": configs.config_dict(config),
               "best_test_nll": outputs.summary_stats(metrics["best_test_nll"]), "wall_seconds": elapsed,
               "environment": outputs.environment_info()}
    if out is not None:
        outputs.save_final_policies(out, params, stats, task=task, env=env, kind=config.policy,
                                    hidden_size=config.hidden_size, method=summary["method"])
        outputs.write_evaluation(out, summary)
    return summary


def train_expert(task: str, config: train.TrainConfig, train_env, eval_env, out: Path, seed: int = 0,
                 eval_episodes: int = 100, log=print, checkpoint_dir=None, checkpoint_every: int = 1,
                 resume: bool = False, devices=None, max_seconds: float | None = None, checkpoint_envs: bool = True,
                 progress_fn=None, should_stop=None, restore_only: bool = False) -> dict:
    """An expert of `task`: TRPO on the true reward (`config` from `configs.expert_config`) in `train_env`, one
    seed; then its true return over `eval_episodes` episodes of `eval_env` (the task with its own time limit),
    saved to `out` as policy.json (`policy_io`) and evaluation.json, whose dict it returns.

    `checkpoint_dir`, `checkpoint_every`, `resume`, `devices`, `max_seconds`, `checkpoint_envs`, `progress_fn`,
    `should_stop`, `restore_only`: see `run_training` (`restore_only` saves the latest checkpoint's expert
    without training further). An expert that `max_seconds` stopped is evaluated and saved as it is
    then (its `iterations` below `iterations_planned`); one that `should_stop` stopped first is not, and the
    return is `{"finished": False, "iterations_done", "iterations_planned"}`."""
    iterations, eval_every = config.num_iterations, config.eval_every
    log(f"expert: TRPO on the true reward of {task}, {iterations} iterations of "
        f"{config.num_envs} x {config.rollout_length} steps")
    t0 = time.time()
    state, metrics = run_training(config, train_env, None, seeds=1, seed=seed, checkpoint_dir=checkpoint_dir,
                                  checkpoint_every=checkpoint_every, resume=resume, devices=devices,
                                  max_seconds=max_seconds, checkpoint_envs=checkpoint_envs, log=log,
                                  progress_fn=progress_fn, should_stop=should_stop, restore_only=restore_only)
    if should_stop is not None and should_stop():
        done = int(np.asarray(metrics["eval"]["eval/iteration"])[0, -1])
        if done < iterations:
            return {"finished": False, "iterations_done": done, "iterations_planned": iterations}
    state = jax.tree.map(lambda x: x[0], state)
    iterations_done = np.shape(metrics["eval"]["eval/return_mean"])[1] * eval_every
    policy = networks.make_policy(config.policy, eval_env.observation_size, eval_env.action_size, eval_env.discrete,
                                  config.hidden_size)
    returns = np.asarray(jax.jit(lambda p, s, k: rollout.evaluate(eval_env, policy, p, s, k, eval_episodes))(
        state.policy_params, state.obs_stats, jax.random.key(seed + 1)))
    rand_mean, rand_std = expert.random_score(eval_env, jax.random.key(seed + 2))
    evaluation = {"task": task, "episodes": eval_episodes, "return_mean": float(returns.mean()),
                  "return_std": float(returns.std()), "random_return_mean": rand_mean,
                  "random_return_std": rand_std, **outputs.backend_entry(eval_env),
                  "train_episode_length": train_env.episode_length,
                  "iterations": iterations_done, "iterations_planned": iterations, "num_envs": config.num_envs,
                  "rollout_length": config.rollout_length, "max_kl": config.max_kl,
                  "eval_curve": {"iterations": [eval_every * (i + 1) for i in range(iterations_done // eval_every)],
                                 "return_mean": [float(x) for x in metrics["eval"]["eval/return_mean"][0]]},
                  "wall_seconds": time.time() - t0,  # of this call; "calls": every call's, earlier ones included
                  "calls": metrics["calls"],
                  "environment": outputs.environment_info()}
    policy_io.save_policy(out, state.policy_params, state.obs_stats, task=task, kind=config.policy,
                          hidden_size=config.hidden_size, observation_size=eval_env.observation_size,
                          action_size=eval_env.action_size, discrete=eval_env.discrete,
                          extra={"trained_by": "trpo", "iterations": iterations_done, "max_kl": config.max_kl},
                          overwrite=resume)
    outputs.write_evaluation(out, evaluation)
    return evaluation
