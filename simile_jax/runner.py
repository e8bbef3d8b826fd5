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
    import brax
    import flax
    import optax

    return {"device": device_name(), "num_devices": jax.device_count(),
            "jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__, "brax": brax.__version__,
            "simile_jax": simile_jax.__version__, "commit": SOURCE_COMMIT, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Creates `out`; refuses a folder that already holds results unless `overwrite` (never deletes)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"output folder {out} is a file, not a folder; choose another folder")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"output folder {out} already holds files; pass --overwrite to write into it "
                              f"(nothing is deleted) or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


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
                 held_out_demos=None):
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
    (`train.make_trainer`); `train_imitation` passes the test part of `data.train_test_split`.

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
    trainer = train.make_trainer(config, env, demos, mesh, held_out_demos)
    keys = jax.random.split(jax.random.key(seed), seeds)
    shardings = train.state_shardings(jax.eval_shape(jax.vmap(trainer.init), keys), mesh, env_axis=1)
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    init = jax.jit(jax.vmap(trainer.init), in_shardings=replicated, out_shardings=shardings)
    # the demonstrations are an argument, not constants of the program (see train.py)
    run = jax.jit(jax.vmap(lambda s, e: trainer.run(s, chunk_evals, e), in_axes=(0, None)),
                  in_shardings=(shardings, replicated), out_shardings=(shardings, replicated))
    expert = jax.device_put(trainer.expert, replicated)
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
    state = init(keys)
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
        start = time.time()
        for c in range(done // chunk_iterations, config.num_iterations // chunk_iterations):
            t0 = time.time()
            state, metrics = run(state, expert)
            metrics = jax.device_get(metrics)
            chunks.append(metrics)
            done = (c + 1) * chunk_iterations
            ev = np.asarray(metrics["eval"]["eval/return_mean"])[:, -1]
            seconds.append(time.time() - t0)
            log(f"  iter {done:4d}/{config.num_iterations}  eval return {np.mean(ev):8.2f} +- {np.std(ev):6.2f} "
                f"over {seeds} seeds  ({seconds[-1]:5.1f} s, total {time.time() - start:6.1f} s)")
            _check_finite(metrics, done - chunk_iterations + 1, checkpoint_dir, last_saved)
            out_of_time = max_seconds is not None and time.time() - start > max_seconds
            last = done == config.num_iterations or out_of_time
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
    finally:
        if ckpt is not None:
            ckpt.close()
    metrics = join_chunks(chunks)
    metrics["chunk_seconds"] = np.asarray(seconds)  # wall seconds of each chunk run by this call
    if ckpt is None:
        calls[-1].update(to_iteration=done, seconds=time.time() - call_start)
    # every call that trained the run (`checkpoint.write_calls`): a killed call counts up to its last save
    metrics["calls"] = calls
    return state, metrics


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
    out = {}
    for frac in (0.9, 0.95):
        its = jax.vmap(lambda r, i, f=frac: train.iterations_to_fraction(
            r, i, f, config.expert_score, config.random_score))(jnp.asarray(ev["eval/return_mean"]),
                                                                 jnp.asarray(ev["eval/iteration"]))
        out[f"iterations_to_{int(frac * 100)}"] = [int(v) for v in np.asarray(its)]
    return out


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
    """Per-iteration metrics as CSV (one row per seed and iteration) and TensorBoard (seed 0..S-1)."""
    train_m = metrics["train"]
    names = sorted(train_m)
    seeds, iters = np.asarray(train_m[names[0]]).shape[:2]
    write_train_csv(out / "metrics.csv", train_m, {"seed": range(seeds)})
    ev = metrics["eval"]
    with open(out / "eval_curve.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "iteration", "return_mean", "return_std"])
        for s in range(seeds):
            for e in range(np.asarray(ev["eval/iteration"]).shape[1]):
                writer.writerow([s, int(ev["eval/iteration"][s, e]), float(ev["eval/return_mean"][s, e]),
                                 float(ev["eval/return_std"][s, e])])
    try:
        from tensorboardX import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboardX is a dependency
        return
    for s in range(seeds):
        writer = SummaryWriter(str(out / "tensorboard" / f"seed{s}"))
        for i in range(iters):
            for n in names:
                value = float(np.asarray(train_m[n])[s, i])
                if np.isfinite(value):
                    writer.add_scalar(n, value, i + 1)
        for e in range(np.asarray(ev["eval/iteration"]).shape[1]):
            writer.add_scalar("eval/return_mean", float(ev["eval/return_mean"][s, e]), int(ev["eval/iteration"][s, e]))
        writer.close()


def plot_curve(out: Path, metrics: dict, title: str, expert_score: float | None = None) -> None:
    """Learning curve PNG: evaluation return per seed and its mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = metrics["eval"]
    its = np.asarray(ev["eval/iteration"])
    ret = np.asarray(ev["eval/return_mean"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for s in range(ret.shape[0]):
        ax.plot(its[s], ret[s], color="C0", alpha=0.3, lw=1)
    ax.plot(its[0], ret.mean(0), color="C0", lw=2, label="mean over seeds")
    if expert_score is not None:
        ax.axhline(expert_score, color="k", ls="--", lw=1, label="expert")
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
                                      config.hidden_size)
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
                    **overrides) -> dict:
    """Runs one method (GAIL or IRL family) on `task` from `demos`; returns the summary dict.
    `checkpoint_dir`, `checkpoint_every`, `resume`, `devices`, `max_seconds`, `checkpoint_envs`: see
    `run_training`. `shifts`: override dicts of shifted dynamics on which the final policies are also evaluated
    (`evaluate_shifted`). A run that `max_seconds` stopped early writes nothing to `out` (its last
    checkpoint holds it) and returns `{"finished": False, "iterations_done", "iterations_planned"}`."""
    if env.name != task:
        raise ValueError(f"train_imitation: env {env.name!r} is not task {task!r}, whose defaults it would take")
    train_demos, test_demos = data.train_test_split(demos)
    config = config_for(task, method, env, demos, **overrides)
    t0 = time.time()
    state, metrics = run_training(config, env, train_demos, seeds, seed, log, checkpoint_dir=checkpoint_dir,
                                  checkpoint_every=checkpoint_every, resume=resume, devices=devices,
                                  max_seconds=max_seconds, checkpoint_envs=checkpoint_envs,
                                  held_out_demos=test_demos)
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
        write_metrics(out, metrics)
        plot_curve(out, metrics, f"{method} on {task}", config.expert_score)
        save_final_policies(out, state.policy_params, state.obs_stats, task=task, env=env, kind=config.policy,
                            hidden_size=config.hidden_size, method=method)
        (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return summary


def save_final_policies(out: Path, policy_params, obs_stats, *, task: str, env, kind: str, hidden_size: int,
                        method: str) -> list[Path]:
    """Writes seed i's policy (leading axis [S] of `policy_params` and `obs_stats`) to
    `out/policies/seed_i`, loadable by `policy_io.load_policy` and `simile-jax eval --policy`.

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
                              discrete=env.discrete, extra={"trained_by": method, "seed_index": i})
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
    log(f"  bc{'+simile' if simile else ''}: eval return {final.mean():.2f} +- {final.std():.2f} "
        f"over {seeds} seeds ({elapsed:.1f} s)")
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
