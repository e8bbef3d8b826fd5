"""Host-side drivers: run seeds vmapped in one program, in chunks, and write the results.

Library users call `train.make_train` directly; these functions are what the CLI and the
experiment grid use: they add progress lines, per-iteration CSV and TensorBoard logs, a final
evaluation JSON and a learning-curve PNG.
"""

from __future__ import annotations

import csv
import hashlib
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import simile_jax
from simile_jax import assets, bc, checkpoint, checks, data, envs, expert, methods, networks, policy_io, rollout, train


def source_commit() -> str | None:
    """The git commit of the simile_jax source that runs (with "+dirty" if it has uncommitted changes),
    or None outside a git checkout."""
    import subprocess

    root = Path(simile_jax.__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "simile_jax"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


SOURCE_COMMIT = source_commit()  # read once, when this process imports the code it runs


def device_name() -> str:
    """'platform:kind' of the first device ('gpu:NVIDIA H100 80GB HBM3', 'cpu:cpu')."""
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', '')}"


def environment_info() -> dict:
    """Device, versions, source commit and host: written into every result file."""
    from importlib.metadata import version

    import flax
    import optax

    return {"device": device_name(), "num_devices": jax.device_count(),
            "jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__, "brax": version("brax"),
            "simile_jax": simile_jax.__version__, "commit": SOURCE_COMMIT, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


class OutputError(ValueError):
    """An output folder that cannot be made or written to."""


def writable_folder(folder) -> Path:
    """`folder`, made with its parents if missing, after checking that a file can be written in it; before any
    work, so that a run does not compute for minutes and then fail to save. FileExistsError if `folder` or a
    parent is a file, OutputError (the system's reason) if it cannot be made or written to."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"output folder {folder} is a file, not a folder; choose another folder")
    for parent in folder.parents:
        if parent.exists():
            if not parent.is_dir():
                raise FileExistsError(f"output folder {folder} cannot be made: {parent} is a file, not a folder; "
                                      f"choose another folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise OutputError(f"cannot write in {folder} ({err.strerror}); choose a folder you can write to") from None
    return folder


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Creates `out` (`writable_folder`); refuses a folder that already holds results unless `overwrite`, which
    writes into it (never deletes: `OutputFolder` is what replaces a run)."""
    out = Path(out)
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"output folder {out} already holds files; pass --overwrite to write into it "
                              f"(nothing is deleted) or choose another folder")
    return writable_folder(out)


class OutputFolder:
    """The folder of a new run, as a context: `with OutputFolder(out, overwrite) as folder: ...`.

    On entry `out` is checked and made (`writable_folder`). A folder that holds files is refused
    (FileExistsError) unless `overwrite`, which replaces the earlier run as a whole: it is moved aside
    to the sibling `.NAME.replaced` and `out` starts empty. `commit()` (the CLI calls it once the
    new run's first chunk is written) deletes the earlier run; leaving the block without an exception
    commits too. An exception (or Ctrl-C) before the commit removes what the new run wrote and moves
    the earlier run back (`restored` is then True), so a new run that fails to start loses nothing.
    A process killed before its commit leaves `.NAME.replaced` beside `out`: the next `overwrite`
    refuses until it is moved back or deleted.
    """

    def __init__(self, out, overwrite: bool):
        self.path = Path(out)
        self.overwrite = overwrite
        self.aside = self.path.with_name(f".{self.path.name}.replaced")
        self.committed = True
        self.restored = False

    def __enter__(self) -> OutputFolder:
        out, aside = self.path, self.aside
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"output folder {out} is a file, not a folder; choose another folder")
        holds_files = out.is_dir() and any(out.iterdir())
        if holds_files and not self.overwrite:
            raise FileExistsError(f"output folder {out} already holds files; pass --overwrite to replace that run "
                                  f"(it is kept until the new one has written its first chunk) or choose another "
                                  f"folder")
        if holds_files:
            if aside.exists():
                raise FileExistsError(f"{aside} holds a run that an earlier --overwrite of {out} moved aside and did "
                                      f"not finish replacing; move it back to {out} or delete it, then run again")
            try:
                out.rename(aside)
            except OSError as err:
                raise OutputError(f"--overwrite cannot move the earlier run in {out} aside to {aside} "
                                  f"({err.strerror}); delete it yourself or choose another folder") from None
            self.committed = False
        try:
            writable_folder(out)
        except BaseException:
            self._restore()
            raise
        return self

    def commit(self) -> None:
        """Deletes the earlier run (once; nothing to do if there was none)."""
        if not self.committed:
            shutil.rmtree(self.aside)
            self.committed = True

    def _restore(self) -> None:
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
            self.aside.rename(self.path)
            self.committed, self.restored = True, True

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.commit()
        else:
            self._restore()


def _stats(x) -> dict:
    x = np.asarray(x, np.float64)
    return {"mean": float(np.nanmean(x)), "std": float(np.nanstd(x)), "values": [float(v) for v in x]}


def random_score_of(env, demos) -> float:
    """The random policy's mean true return: from the demos' metadata, else measured on `env`."""
    if "random_score_mean" in demos.metadata:
        return float(demos.metadata["random_score_mean"])
    return expert.random_score(env, jax.random.key(0))[0]


def config_for(task: str, method: str, env, demos, **overrides) -> train.TrainConfig:
    """The TrainConfig of `method` on `task` with the task's defaults and `overrides`."""
    if task not in methods.TASK_DEFAULTS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(methods.TASK_DEFAULTS)}")
    defaults = methods.TASK_DEFAULTS[task]
    fields = dict(num_envs=defaults.num_envs, rollout_length=defaults.rollout_length,
                  num_iterations=defaults.num_iterations, reward_form=defaults.reward_form,
                  classifier_lr=defaults.classifier_lr)
    fields.update(methods.method_switches(method))
    if demos is not None:
        fields["expert_score"] = float(demos.metadata["expert_score_mean"])
        fields["random_score"] = random_score_of(env, demos)
    fields.update({k: v for k, v in overrides.items() if v is not None})
    return train.TrainConfig(**fields)


def config_dict(config) -> dict:
    """A config dataclass as JSON-ready values: traced float leaves become Python floats."""
    return {k: (v if isinstance(v, (str, int, float, bool)) else float(v)) for k, v in vars(config).items()}


class OutOfTime(Exception):
    """A run stopped on its time budget (`max_seconds`), checkpointed; resuming goes on from there."""


class NonFiniteError(RuntimeError):
    """The training state turned NaN or infinite; the run stopped before saving it."""


def backend_entry(env) -> dict:
    """``{"backend": name}`` for an env whose physics backend is not the default (`envs.BACKENDS`), else {}:
    what run records (evaluation.json, checkpoints) add, so that those of MJX runs stay as they were."""
    backend = envs.backend_of(env)
    return {"backend": backend} if backend not in (None, envs.DEFAULT_BACKEND) else {}


def run_info(config: train.TrainConfig, env, demos, seeds: int, seed: int, chunk_iterations: int) -> dict:
    """What a checkpoint must match to be resumed: the config, env, demos (sha256), seeds and chunking."""
    info = config_dict(config)
    info.update(env=env.name, episode_length=env.episode_length, seeds=seeds, seed=seed,
                chunk_iterations=chunk_iterations, **backend_entry(env))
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
                 held_out_demos=None, progress_fn=None, should_stop=None, log_dir=None):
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
    live = MetricsLog(log_dir) if log_dir is not None else None
    steps_per_iteration = seeds * config.num_envs * config.rollout_length
    done, chunks, last_saved, seconds, calls = 0, [], None, [], []
    try:
        if resume:
            # a key added after a checkpoint was written matches its default, the old behaviour
            defaults = {**config_dict(train.TrainConfig()), "checkpoint_envs": True}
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
        calls.append({"from_iteration": done, "to_iteration": done, "seconds": time.time() - call_start,
                      "device": device_name()})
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
                    chunks = [join_chunks(chunks)]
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
    metrics = join_chunks(chunks)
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


class MetricsLog:
    """`metrics.csv`, `eval_curve.csv` and `tensorboard/seedI/` in `folder`, brought up to date after every chunk.

    `update(chunks)` takes the list of the run's metric chunks so far (`{"train": {name: [S, I]}, "eval":
    {...}}`, the newest last). Its first call writes them all afresh (a resumed run's earlier iterations
    come from its checkpoint, so rows a killed call wrote past that checkpoint are dropped, and the
    TensorBoard events are written again); later calls append the newest chunk. metrics.csv has one row
    per iteration and seed (iterations in order, seeds within), eval_curve.csv one per evaluation and seed.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.writers = None
        self.names = None

    def update(self, chunks: list[dict]) -> None:
        if self.writers is None:
            self._start(join_chunks(chunks) if len(chunks) > 1 else chunks[0])
        else:
            self._append(chunks[-1], mode="a")

    def _start(self, metrics: dict) -> None:
        from tensorboardX import SummaryWriter

        self.names = sorted(metrics["train"])
        seeds = np.shape(metrics["train"][self.names[0]])[0]
        shutil.rmtree(self.folder / "tensorboard", ignore_errors=True)
        self.writers = [SummaryWriter(str(self.folder / "tensorboard" / f"seed{s}")) for s in range(seeds)]
        self.iterations = 0
        self._append(metrics, mode="w")

    def _append(self, metrics: dict, mode: str) -> None:
        import io

        train_m = {n: np.asarray(metrics["train"][n]) for n in self.names}
        seeds, iters = train_m[self.names[0]].shape[:2]
        ev = {k: np.asarray(v) for k, v in metrics["eval"].items()}
        first = self.iterations + 1
        rows, curve = io.StringIO(), io.StringIO()
        writer, curve_writer = csv.writer(rows), csv.writer(curve)
        if mode == "w":
            writer.writerow(["seed", "iteration"] + self.names)
            curve_writer.writerow(["seed", "iteration", "return_mean", "return_std"])
        for i in range(iters):
            for s in range(seeds):
                writer.writerow([s, first + i] + [float(train_m[n][s, i]) for n in self.names])
        for e in range(ev["eval/iteration"].shape[1]):
            for s in range(seeds):
                curve_writer.writerow([s, int(ev["eval/iteration"][s, e]), float(ev["eval/return_mean"][s, e]),
                                       float(ev["eval/return_std"][s, e])])
        for name, text in (("metrics.csv", rows), ("eval_curve.csv", curve)):
            with open(self.folder / name, mode, newline="") as f:
                f.write(text.getvalue())
        for s, tb in enumerate(self.writers):
            for i in range(iters):
                for n in self.names:
                    value = float(train_m[n][s, i])
                    if np.isfinite(value):
                        tb.add_scalar(n, value, first + i)
            for e in range(ev["eval/iteration"].shape[1]):
                tb.add_scalar("eval/return_mean", float(ev["eval/return_mean"][s, e]), int(ev["eval/iteration"][s, e]))
            tb.flush()
        self.iterations += iters

    def close(self) -> None:
        for tb in self.writers or ():
            tb.close()
        self.writers = None


def join_chunks(chunks: list[dict]) -> dict:
    """Chunks of metrics (`{"train": {name: [S, I, ...]}, "eval": {...}}`) joined along the iteration
    axis. A metric the latest chunk has and an earlier one lacks (one added to the code after a
    checkpoint of a resumed run was written) is NaN over the earlier chunk's iterations."""
    joined = {}
    for group, latest in chunks[-1].items():
        joined[group] = {}
        for name, x in latest.items():
            parts = []
            for chunk in chunks:
                part = chunk[group].get(name)
                if part is None:
                    some = next(iter(chunk[group].values()))
                    part = np.full(np.shape(some)[:2] + np.shape(x)[2:], np.nan, np.float32)
                parts.append(np.asarray(part))
            joined[group][name] = np.concatenate(parts, axis=1)
    return joined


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


def write_train_csv(path: Path, train_metrics: dict, run_columns: dict) -> None:
    """Per-iteration metrics `{name: [R, I]}` of R runs as CSV, one row per run and iteration.

    `run_columns` `{column: R labels}` names the runs, e.g. `{"seed": range(R)}`; each row then holds
    those labels, the iteration (1..I) and every metric, columns sorted by name.
    """
    names = sorted(train_metrics)
    values = {n: np.asarray(train_metrics[n]) for n in names}
    runs, iters = values[names[0]].shape[:2]
    labels = {c: list(v) for c, v in run_columns.items()}
    for c, v in labels.items():
        if len(v) != runs:
            raise ValueError(f"run column {c!r} has {len(v)} labels for {runs} runs")
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(labels) + ["iteration"] + names)
        for r in range(runs):
            for i in range(iters):
                writer.writerow([labels[c][r] for c in labels] + [i + 1] + [float(values[n][r, i]) for n in names])


def write_metrics(out: Path, metrics: dict) -> None:
    """Per-iteration metrics of a whole run as `MetricsLog` writes them chunk by chunk: metrics.csv, eval_curve.csv
    and TensorBoard (seed 0..S-1)."""
    log = MetricsLog(out)
    try:
        log.update([{"train": metrics["train"], "eval": metrics["eval"]}])
    finally:
        log.close()


def plot_curve(out: Path, metrics: dict, title: str, expert_score: float | None = None,
               random_score: float | None = None) -> None:
    """Learning curve PNG `out/learning_curve.png`: evaluation return per seed (thin) and its mean (thick), with
    markers at the evaluations, from iteration 0, with the expert's and the random policy's returns as lines
    (so that one or two evaluations are readable against the range they could fall in)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = metrics["eval"]
    its = np.asarray(ev["eval/iteration"])
    ret = np.asarray(ev["eval/return_mean"])
    fig, ax = plt.subplots(figsize=(6, 4))
    seeds = ret.shape[0]
    if seeds > 1:
        for s in range(seeds):
            ax.plot(its[s], ret[s], color="C0", alpha=0.3, lw=1, marker=".", label="each seed" if s == 0 else None)
    ax.plot(its[0], ret.mean(0), color="C0", lw=2, marker="o", ms=4,
            label=f"mean over {seeds} seeds" if seeds > 1 else "one seed")
    if expert_score is not None:
        ax.axhline(expert_score, color="k", ls="--", lw=1, label="expert")
    if random_score is not None:
        ax.axhline(random_score, color="C3", ls=":", lw=1, label="random policy")
    ax.set_xlim(0, max(1, int(its.max())) * 1.05)
    ax.set_xlabel("iteration")
    ax.set_ylabel("true return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=100)
    plt.close(fig)


def shift_label(overrides: dict) -> str:
    """`{"link_mass_2": 2.0}` -> `"link_mass_2=2.0"`: the key of a shifted evaluation in a summary."""
    return ",".join(f"{k}={v}" for k, v in sorted(overrides.items()))


_EXPERT_SCORES: dict[tuple, float | None] = {}  # every method of a grid scores the same expert on a shift


def expert_score_on(task: str, overrides: dict, episodes: int = 50, seed: int = 0,
                    expert_dir: str | Path | None = None) -> float | None:
    """Mean true return of an expert of `task`'s full-state task on `make(task, **overrides)`: the one in
    `expert_dir` if it holds one, else the shipped one; None when there is neither (MuJoCo without
    `expert_dir`). Computed once per process for each set of arguments."""
    key = (task, shift_label(overrides), episodes, seed, str(expert_dir))
    if key not in _EXPERT_SCORES:
        _EXPERT_SCORES[key] = _expert_score_on(task, overrides, episodes, seed, expert_dir)
    return _EXPERT_SCORES[key]


def _expert_score_on(task, overrides, episodes, seed, expert_dir):
    env = envs.full_env(envs.make(task, **overrides))
    path = Path(expert_dir) if expert_dir and (Path(expert_dir) / "policy.json").exists() else None
    path = path or assets.expert_path(env.name)
    if not (path / "policy.json").exists():
        return None
    policy, params, stats, _ = policy_io.load_policy(path, task=env.name)
    returns = jax.jit(lambda k: rollout.evaluate(env, policy, params, stats, k, episodes))(jax.random.key(seed))
    return float(np.mean(np.asarray(returns)))


def evaluate_shifted(task: str, config: train.TrainConfig, state, shifts, episodes: int = 50, seed: int = 0,
                     log=print, expert_dir=None) -> dict:
    """True returns of the final policies of a run (`state` with leading axis [S]) on shifted dynamics.

    `shifts`: a list of override dicts of `envs.make(task, **overrides)` (docs/tasks.md), e.g.
    `[{"link_mass_2": 2.0}]`. Returns `{label: {"overrides", "return" (stats over seeds of each seed's
    mean over `episodes` episodes), "expert_score" (`expert_score_on` the same shift, or None),
    "normalized_score" (against that expert and the unshifted random score, or None)}}`.
    """
    out = {}
    for overrides in shifts:
        env = envs.make(task, **overrides)
        policy = networks.make_policy(config.policy, env.observation_size, env.action_size, env.discrete,
                                      config.hidden_size, prev_action=config.policy_prev_action)
        keys = jax.random.split(jax.random.key(seed), state.iteration.shape[0])
        evaluate = jax.vmap(lambda s, k: rollout.evaluate(env, policy, s.policy_params, s.obs_stats, k, episodes))
        per_seed = np.asarray(jax.jit(evaluate)(state, keys)).mean(axis=1)
        expert_score = expert_score_on(task, overrides, seed=seed, expert_dir=expert_dir)
        label = shift_label(overrides)
        normalized = (None if expert_score is None else
                      _stats(train.normalized_score(per_seed, expert_score, config.random_score)))
        out[label] = {"overrides": dict(overrides), "return": _stats(per_seed), "expert_score": expert_score,
                      "normalized_score": normalized, "episodes": episodes}
        log(f"  shifted {label}: return {per_seed.mean():.2f} +- {per_seed.std():.2f} over seeds"
            + ("" if expert_score is None else f" (expert {expert_score:.2f})"))
    return out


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
    config = config_for(task, method, env, demos, **overrides)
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
    summary = {"task": task, "method": method, "seeds": seeds, "final_return": _stats(final),
               "final_return_episode_std": np.asarray(metrics["eval"]["eval/return_std"])[:, -1].tolist(),
               "expert_score": config.expert_score, "random_score": config.random_score,
               "normalized_score": _stats(train.normalized_score(final, config.expert_score, config.random_score)),
               "convergence": convergence(metrics, config), "wall_seconds": elapsed,
               "seconds_per_iteration": _steady_seconds_per_iteration(metrics["chunk_seconds"], config),
               "config": config_dict(config),
               # with checkpoint_envs False, every call after the first started fresh episodes
               "calls": metrics["calls"], "checkpoint_envs": checkpoint_envs,
               "environment": environment_info(), "devices": int(train.make_mesh(devices).devices.size),
               **backend_entry(env)}
    if shifts:
        summary["shifted"] = evaluate_shifted(task, config, state, shifts, seed=seed, log=log,
                                              expert_dir=demos.metadata.get("expert_dir"))
    if out is not None:
        plot_curve(out, metrics, f"{method} on {task}", config.expert_score, config.random_score)
        save_final_policies(out, state.policy_params, state.obs_stats, task=task, env=env, kind=config.policy,
                            hidden_size=config.hidden_size, method=method, prev_action=config.policy_prev_action)
        (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return summary


def save_final_policies(out: Path, policy_params, obs_stats, *, task: str, env, kind: str, hidden_size: int,
                        method: str, prev_action: bool = True) -> list[Path]:
    """Writes seed i's policy (leading axis [S] of `policy_params` and `obs_stats`) to
    `out/policies/seed_i`, loadable by `policy_io.load_policy` and `simile-jax eval --policy`
    (`prev_action`: see `policy_io.save_policy`).

    The folder is written whole beside the old one and then swapped in, so a run written again
    (resumed after it finished, or `--overwrite`) replaces its policies and a crash mid-write
    leaves the old ones."""
    out = Path(out)
    params, stats = jax.device_get((policy_params, obs_stats))
    seeds = jax.tree.leaves(params)[0].shape[0]
    final, fresh, old = out / "policies", out / "policies.writing", out / "policies.replaced"
    for leftover in (fresh, old):
        if leftover.exists():
            shutil.rmtree(leftover)
    for i in range(seeds):
        policy_io.save_policy(fresh / f"seed_{i}", jax.tree.map(lambda x: x[i], params),
                              jax.tree.map(lambda x: x[i], stats), task=task, kind=kind, hidden_size=hidden_size,
                              observation_size=env.observation_size, action_size=env.action_size,
                              discrete=env.discrete, extra={"trained_by": method, "seed_index": i},
                              prev_action=prev_action)
    if final.exists():
        final.rename(old)
    fresh.rename(final)
    if old.exists():
        shutil.rmtree(old)
    return [final / f"seed_{i}" for i in range(seeds)]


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
    random_score = random_score_of(env, demos)  # measured by rollouts when the metadata lacks it
    final = np.asarray(metrics["eval/return_mean"])
    spread = _spread(final.std(), seeds, np.asarray(metrics["eval/return_std"]).mean(), config.eval_episodes)
    log(f"  bc{'+simile' if simile else ''}: eval return {final.mean():.2f} ({spread}) ({elapsed:.1f} s)")
    summary = {"task": task, "method": "bc+simile" if simile else "bc", "seeds": seeds,
               "final_return": _stats(final),
               "final_return_episode_std": np.asarray(metrics["eval/return_std"]).reshape(-1).tolist(),
               "expert_score": expert_score, "random_score": random_score,
               "normalized_score": _stats(train.normalized_score(final, expert_score, random_score)),
               "config": config_dict(config),
               "best_test_nll": _stats(metrics["best_test_nll"]), "wall_seconds": elapsed,
               "environment": environment_info()}
    if out is not None:
        save_final_policies(out, params, stats, task=task, env=env, kind=config.policy,
                            hidden_size=config.hidden_size, method=summary["method"])
        (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return summary
