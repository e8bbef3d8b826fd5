"""Host-side drivers: run seeds vmapped in one program, in chunks, and write the results.

Library users call `train.make_train` directly; these functions are what the CLI and the
experiment grid use: they add progress lines, per-iteration CSV and TensorBoard logs, a final
evaluation JSON and a learning-curve PNG.
"""

from __future__ import annotations

import csv
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import simile_jax
from simile_jax import bc, data, expert, methods, train


def environment_info() -> dict:
    """Device, versions and host: written into every result file."""
    import brax
    import flax
    import optax

    device = jax.devices()[0]
    return {"device": f"{device.platform}:{getattr(device, 'device_kind', '')}", "num_devices": jax.device_count(),
            "jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__, "brax": brax.__version__,
            "simile_jax": simile_jax.__version__, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def prepare_output(out: Path, overwrite: bool) -> Path:
    """Creates `out`; refuses a folder that already holds results unless `overwrite` (never deletes)."""
    out = Path(out)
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
    defaults = methods.TASK_DEFAULTS[task]
    fields = dict(num_envs=defaults.num_envs, rollout_length=defaults.rollout_length,
                  num_iterations=defaults.num_iterations, reward_form=defaults.reward_form)
    fields.update(methods.method_switches(method))
    if demos is not None:
        fields["expert_score"] = float(demos.metadata["expert_score_mean"])
        fields["random_score"] = random_score_of(env, demos)
    fields.update({k: v for k, v in overrides.items() if v is not None})
    return train.TrainConfig(**fields)


def run_training(config: train.TrainConfig, env, demos, seeds: int, seed: int = 0, log=print,
                 chunk_evals: int = 1):
    """Trains `seeds` seeds vmapped in one program; returns `(state, metrics)` as numpy, leading axis [S]."""
    trainer = train.make_trainer(config, env, demos)
    keys = jax.random.split(jax.random.key(seed), seeds)
    init = jax.jit(jax.vmap(trainer.init))
    run = jax.jit(jax.vmap(lambda s: trainer.run(s, chunk_evals)))
    state = init(keys)
    num_chunks = config.num_iterations // (config.eval_every * chunk_evals)
    chunks = []
    start = time.time()
    for c in range(num_chunks):
        t0 = time.time()
        state, metrics = run(state)
        metrics = jax.device_get(metrics)
        chunks.append(metrics)
        done = (c + 1) * config.eval_every * chunk_evals
        ev = np.asarray(metrics["eval"]["eval/return_mean"])[:, -1]
        log(f"  iter {done:4d}/{config.num_iterations}  eval return {np.mean(ev):8.2f} +- {np.std(ev):6.2f} "
            f"over {seeds} seeds  ({time.time() - t0:5.1f} s, total {time.time() - start:6.1f} s)")
    metrics = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *chunks)
    return state, metrics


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


def write_metrics(out: Path, metrics: dict) -> None:
    """Per-iteration metrics as CSV (one row per seed and iteration) and TensorBoard (seed 0..S-1)."""
    train_m = metrics["train"]
    names = sorted(train_m)
    seeds, iters = np.asarray(train_m[names[0]]).shape[:2]
    with open(out / "metrics.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "iteration"] + names)
        for s in range(seeds):
            for i in range(iters):
                writer.writerow([s, i + 1] + [float(np.asarray(train_m[n])[s, i]) for n in names])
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


def train_imitation(task: str, method: str, env, demos, seeds: int, out: Path | None, seed: int = 0,
                    log=print, **overrides) -> dict:
    """Runs one method (GAIL or IRL family) on `task` from `demos`; returns the summary dict."""
    train_demos, _ = data.train_test_split(demos)
    config = config_for(task, method, env, demos, **overrides)
    t0 = time.time()
    _, metrics = run_training(config, env, train_demos, seeds, seed, log)
    elapsed = time.time() - t0
    final = np.asarray(metrics["eval"]["eval/return_mean"])[:, -1]
    summary = {"task": task, "method": method, "seeds": seeds, "final_return": _stats(final),
               "expert_score": config.expert_score, "random_score": config.random_score,
               "normalized_score": _stats(train.normalized_score(final, config.expert_score, config.random_score)),
               "convergence": convergence(metrics, config), "wall_seconds": elapsed,
               "seconds_per_iteration": elapsed / config.num_iterations,
               "config": {k: (v if isinstance(v, (str, int, float, bool)) else float(v))
                          for k, v in vars(config).items()},
               "environment": environment_info()}
    if out is not None:
        write_metrics(out, metrics)
        plot_curve(out, metrics, f"{method} on {task}", config.expert_score)
        (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return summary


def train_bc(task: str, env, demos, seeds: int, out: Path | None, simile: bool = False, seed: int = 0,
             log=print, **overrides) -> dict:
    """Behavioural cloning (MLP, or LSTM with `simile`) on `task`; returns the summary dict."""
    train_demos, test_demos = data.train_test_split(demos)
    config = bc.BCConfig(policy="lstm" if simile else "mlp", **{k: v for k, v in overrides.items() if v is not None})
    _, fn = bc.make_bc(config, env, train_demos, test_demos)
    t0 = time.time()
    (_, _), metrics = jax.device_get(jax.jit(jax.vmap(fn))(jax.random.split(jax.random.key(seed), seeds)))
    elapsed = time.time() - t0
    expert_score = float(demos.metadata["expert_score_mean"])
    final = np.asarray(metrics["eval/return_mean"])
    log(f"  bc{'+simile' if simile else ''}: eval return {final.mean():.2f} +- {final.std():.2f} "
        f"over {seeds} seeds ({elapsed:.1f} s)")
    summary = {"task": task, "method": "bc+simile" if simile else "bc", "seeds": seeds,
               "final_return": _stats(final), "expert_score": expert_score,
               "best_test_nll": _stats(metrics["best_test_nll"]), "wall_seconds": elapsed,
               "environment": environment_info()}
    if out is not None:
        (out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return summary
