"""Our GAIL and GAIL+SIMILE against HumanCompatibleAI `imitation`'s GAIL, same CPU, one run.

    python benchmarks/vs_imitation.py                     # both sides -> results/vs_imitation_cpu.json
    python benchmarks/vs_imitation.py --sides ours         # our side only
    python benchmarks/vs_imitation.py --quick              # smoke run, tiny caps -> /tmp/vs_imitation_quick.json
    python benchmarks/vs_imitation.py --task hopper --demos hopper.npz --num-envs 64 --max-seconds 900
                                                         # -> results/vs_imitation_hopper_cpu.json

Hopper: ours on our `hopper` (Brax's model; MJX run by XLA on this CPU, or with `--backend mujoco`
MuJoCo's C library called from the jitted program), theirs on gymnasium's `Hopper-v4` (the same
model, observations and reward, integrated by MuJoCo's C library; see `imitation_gail.py`), both
from the same K = 25 expert trajectories of `--demos`; their TRPO collects as many env steps per
round as our iteration (`--num-envs` x `--rollout-length`). Their discriminator sees the expert's
actions clipped to the action space, as the generator's actions it sees are (sb3 clips them before
the env; `--their-raw-expert-actions`: as stored). Beside the first evaluation at 90%, each run
reports the level criterion: the first of `--level-evaluations` (3) evaluations in a row at 90% or
more. `--their-seeds N` runs their side N times (seeds `--seed` onwards). For example (issue 42):

    python benchmarks/vs_imitation.py --task hopper --demos experiments/demos/hopper.npz --sides ours \
        --methods gail --backend mujoco --num-envs 8 --rollout-length 400 --vmap-seeds 3 --vmap-only \
        --iterations 400 --eval-every 5 --eval-episodes 16 --max-seconds 3000

The rest of this docstring describes the CartPole defaults.

Both sides learn from the same expert trajectories (by default all K = 10 of the shipped
`simile_jax/assets/demos/cartpole.npz`; `--demo-split train` uses the 7 that `simile-jax train`
trains on) on the same task: 200-step CartPole (ours in JAX; theirs gymnasium `CartPole-v1`
with `max_episode_steps=200`), expert return 200, random return from the demo file (20.9).
Each run is one seed (imitation trains one per process); our methods run with the task
defaults of `configs.config_for("cartpole", ...)` (100 envs x 50 steps per iteration, 50
iterations) except that the true return is evaluated after every iteration (`--eval-every 1`,
16 episodes), so that the crossing is resolved to 5,000 env steps on both sides.

Figures per run: env steps/s (training env steps / training seconds, evaluation excluded on
both sides), seconds and env steps to the first evaluation whose mean true return reaches 90% of
the expert's normalised score ((r - random) / (expert - random) >= 0.9), final and best return.
Ours also reports its compile time apart and the time to 90% with it included. Theirs runs
`benchmarks/imitation_gail.py` in a virtual environment of its own (`ensure_venv`, default
`/tmp/imitation-venv` or `$SIMILE_IMITATION_VENV`), with torch limited to `--their-threads`
threads (default 1: with the default 2 on this 2-core machine, their small networks ran 10x
slower in our smoke runs). Ratios are ours / theirs: below 1 for times means ours is faster,
above 1 for env steps/s means ours is faster.

`--vmap-seeds N` adds, per method, N seeds `vmap`-ed in one program (what our design is for):
its env steps/s over all seeds and each seed's time to 90%. `--fisher-fractions 1 0.1` runs our
methods once per value of `TrainConfig.fisher_fraction`: the share of envs whose steps enter
TRPO's Fisher-vector products (1: all, our default; 0.1: the GAIL paper's code,
`subsample_hvp_frac=.1`). sb3-contrib's TRPO has no counterpart: its `sub_sampling_factor`
thins the whole batch (gradient and line search too), so their side keeps its default of 1.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from benchmarks.common import write_results  # noqa: E402
from benchmarks.imitation_gail import first_crossing, level_crossing, normalized  # noqa: E402

VENV_DEFAULT = os.environ.get("SIMILE_IMITATION_VENV", "/tmp/imitation-venv")
# torch first and alone: on this machine pip's find-links holds the CPU build of 2.13.0, which
# then satisfies imitation's `torch>=1.4` (elsewhere `torch==2.13.0` from PyPI is the CUDA build).
TORCH_REQUIREMENT = "torch==2.13.0"
# mujoco and imageio: gymnasium 0.29's Hopper-v4 (its `mujoco` extra, which imitation does not pull in;
# its MujocoEnv imports imageio for rendering even when nothing is rendered)
VENV_REQUIREMENTS = ("imitation==1.0.1", "stable-baselines3==2.2.1", "sb3-contrib==2.2.1", "mujoco==3.1.6",
                     "imageio==2.38.2", "numpy<2")
VENV_CHECK = "import torch, imitation, stable_baselines3, sb3_contrib, gymnasium, mujoco, imageio"
THEIR_SCRIPT = os.path.join(HERE, "imitation_gail.py")
# our task -> (gymnasium id, episode length) of the same task on imitation's side
THEIR_ENVS = {"cartpole": ("CartPole-v1", 200), "hopper": ("Hopper-v4", 1000)}


def _venv_works(python: str) -> bool:
    if not os.path.exists(python):
        return False
    return subprocess.run([python, "-c", VENV_CHECK], capture_output=True).returncode == 0


def ensure_venv(path: str = VENV_DEFAULT, log=print) -> str:
    """The python of a virtual environment at `path` holding imitation 1.0.1, stable-baselines3 and
    sb3-contrib 2.2.1, mujoco 3.1.6, imageio 2.38.2 and torch 2.13.0; creates it (or completes it) with
    pip when it is missing. Never touches the project's own environment."""
    python = os.path.join(path, "bin", "python")
    if _venv_works(python):
        return python
    if not os.path.exists(python):
        log(f"creating the imitation venv at {path}")
        subprocess.run([sys.executable, "-m", "venv", path], check=True)
    pip = [python, "-m", "pip", "install", "--quiet"]
    log(f"installing {TORCH_REQUIREMENT} into {path}")
    subprocess.run([*pip, TORCH_REQUIREMENT], check=True)
    log(f"installing {' '.join(VENV_REQUIREMENTS)} into {path}")
    subprocess.run([*pip, *VENV_REQUIREMENTS], check=True)
    if not _venv_works(python):
        raise RuntimeError(f"{path}: the venv still cannot `{VENV_CHECK}` after installing")
    return python


def venv_versions(python: str) -> dict:
    code = (f"import json, sys; sys.path.insert(0, {HERE!r}); from imitation_gail import package_versions; "
            "print(json.dumps(package_versions()))")
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


# ---------------------------------------------------------------------------------------------
# Our side


def load_demos(path: str, task: str, split: str):
    from simile_jax import data

    demos = data.load_demos(path, task=task)
    if split == "all":
        return demos, list(range(demos.num_trajectories))
    train_idx, _ = data.split_indices(demos.num_trajectories)
    return demos.take(train_idx), [int(i) for i in train_idx]


def run_ours(method: str, demos, args, seeds: int = 1, fisher_fraction: float = 1.0, log=print) -> dict:
    """One run of `method` (one seed, or `seeds` vmapped), timed per evaluation block; TRPO's
    Fisher-vector products over `fisher_fraction` of the envs."""
    import jax
    import numpy as np

    from simile_jax import configs, envs, train

    env = envs.make(args.task, **({"backend": args.backend} if args.backend else {}))
    config = configs.config_for(args.task, method, env, demos, eval_every=args.eval_every,
                                num_iterations=args.iterations, eval_episodes=args.eval_episodes,
                                num_envs=args.num_envs, rollout_length=args.rollout_length,
                                fisher_fraction=fisher_fraction, classifier_window=args.classifier_window)
    trainer = train.make_trainer(config, env)

    def block(state, expert):  # the demonstrations an argument, as in runner.run_training
        return jax.lax.scan(lambda s, _: trainer.iteration(s, expert), state, None, config.eval_every)

    def evaluate(state):  # as trainer.run does after each block
        key_eval, key = jax.random.split(state.key)
        returns = trainer.evaluate(state.replace(key=key), key_eval)
        return state.replace(key=key), returns

    init = trainer.init
    if seeds > 1:
        init, block, evaluate = jax.vmap(init), jax.vmap(block, in_axes=(0, None)), jax.vmap(evaluate)
        key = jax.random.split(jax.random.key(args.seed), seeds)
    else:
        key = jax.random.key(args.seed)
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(init)(key))
    expert = train.expert_data(demos, env)
    block_c = jax.jit(block).lower(state, expert).compile()
    eval_c = jax.jit(evaluate).lower(state).compile()
    compile_seconds = time.perf_counter() - t0

    steps_per_block = config.num_envs * config.rollout_length * config.eval_every
    train_seconds = eval_seconds = 0.0
    block_seconds, curve = [], []
    for b in range(config.num_iterations // config.eval_every):
        t0 = time.perf_counter()
        state, metrics = block_c(state, expert)
        jax.block_until_ready((state, metrics))
        dt = time.perf_counter() - t0
        train_seconds += dt
        block_seconds.append(dt)
        t0 = time.perf_counter()
        state, returns = eval_c(state)
        returns = np.asarray(jax.device_get(returns)).reshape(seeds, -1)
        eval_seconds += time.perf_counter() - t0
        mean = returns.mean(axis=1)
        curve.append({"iteration": (b + 1) * config.eval_every, "env_steps": (b + 1) * steps_per_block,
                      "train_seconds": train_seconds, "return_mean": mean.tolist() if seeds > 1 else float(mean[0]),
                      "return_std": returns.std(axis=1).tolist() if seeds > 1 else float(returns.std())})
        if args.verbose:
            log(f"  {_label(method, fisher_fraction)} x{seeds}: it {(b + 1) * config.eval_every:4d}  "
                f"{train_seconds:7.1f} s  return {np.mean(mean):7.2f}"
                + (f"  per seed {' '.join(f'{m:.1f}' for m in mean)}" if seeds > 1 else ""), flush=True)
        if train_seconds >= args.max_seconds:
            break
        if args.stop_at_threshold and normalized(mean, config.expert_score, config.random_score).min() >= args.fraction:
            break
    env_steps = len(curve) * steps_per_block
    fraction, expert, random = args.fraction, config.expert_score, config.random_score
    per_seed, per_seed_level = [], []
    for s in range(seeds):
        rets = [c["return_mean"][s] if seeds > 1 else c["return_mean"] for c in curve]
        series = (rets, [c["env_steps"] for c in curve], [c["train_seconds"] for c in curve])
        per_seed.append(first_crossing(*series, expert, random, fraction))
        per_seed_level.append(level_crossing(*series, expert, random, fraction, args.level_evaluations))
    crossing = per_seed[0] if seeds == 1 else None
    final = curve[-1]["return_mean"] if curve else None
    out = {
        "side": "ours", "method": method, "label": _label(method, fisher_fraction), "fisher_fraction": fisher_fraction,
        "seeds": seeds, "vmapped": seeds > 1, "seed": args.seed,
        "algorithm": f"simile_jax {method} (TRPO generator)",
        "env": f"simile_jax envs.make({args.task!r}" + (f", backend={args.backend!r})" if args.backend else ")"),
        "num_demo_trajectories": int(demos.num_trajectories), "expert_score": float(expert),
        "random_score": float(random), "fraction": fraction,
        "threshold_return": float(random + fraction * (expert - random)),
        "compile_seconds": compile_seconds,
        "compile_includes": "jit of init (and its run), lower + compile of one evaluation block and of the evaluation",
        "train_env_steps": env_steps * seeds, "train_seconds": train_seconds,
        "env_steps_per_second": env_steps * seeds / train_seconds if train_seconds else None,
        "env_steps_per_second_includes": "the jitted iterations (rollout, classifier update, GAE, TRPO, value fit); "
                                         "not evaluation, not compile",
        "seconds_per_iteration_median": statistics.median(block_seconds) / config.eval_every if block_seconds else None,
        "eval_seconds": eval_seconds,
        "stopped_by": ("iterations" if len(curve) == config.num_iterations // config.eval_every else
                       "max_seconds" if train_seconds >= args.max_seconds else "threshold"),
        "caps": {"iterations": config.num_iterations, "max_seconds": args.max_seconds},
        "eval": {"every_iterations": config.eval_every, "every_steps": steps_per_block,
                 "episodes": config.eval_episodes, "deterministic": False},
        "config": configs.config_dict(config),
        "load_average": load_average(load_start, os.getloadavg()),
        "curve": curve,
    }
    if seeds == 1:
        out.update(time_to_threshold_seconds=crossing and crossing["seconds"],
                   time_to_threshold_with_compile_seconds=crossing and crossing["seconds"] + compile_seconds,
                   steps_to_threshold=crossing and crossing["env_steps"], crossing=crossing,
                   steps_to_level=per_seed_level[0] and per_seed_level[0]["env_steps"], level=per_seed_level[0],
                   final_return=final, best_return=max((c["return_mean"] for c in curve), default=None))
    else:
        reached = [c for c in per_seed if c is not None]
        out.update(per_seed_crossing=per_seed, seeds_reaching_threshold=len(reached), per_seed_level=per_seed_level,
                   seeds_reaching_level=sum(c is not None for c in per_seed_level),
                   time_to_threshold_all_seeds_seconds=(max(c["seconds"] for c in reached)
                                                        if len(reached) == seeds else None),
                   final_return=final, final_return_mean=float(sum(final) / seeds) if final else None)
    return out


# ---------------------------------------------------------------------------------------------
# Their side


def run_theirs(python: str, generator: str, demo_indices, demos_path: str, steps_per_round: int, args,
               seed: int | None = None, log=print) -> dict:
    from simile_jax import methods

    env_id, episode_length = THEIR_ENVS[args.task]
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, f"{generator}.json")
        cmd = [python, THEIR_SCRIPT, "--generator", generator, "--num-envs", str(args.their_num_envs),
               "--demos", demos_path, "--env-id", env_id, "--episode-length", str(episode_length),
               "--steps-per-round", str(steps_per_round),
               "--disc-lr", str(methods.TASK_DEFAULTS[args.task].classifier_lr),
               "--max-steps", str(args.their_max_steps), "--max-seconds", str(args.max_seconds),
               "--eval-every-steps", str(args.their_eval_every_steps), "--eval-episodes", str(args.eval_episodes),
               "--fraction", str(args.fraction), "--seed", str(args.seed if seed is None else seed),
               "--threads", str(args.their_threads), "--level-evaluations", str(args.level_evaluations),
               "--log-dir", os.path.join(tmp, "log"), "--out", out,
               "--demo-indices", *map(str, demo_indices)]
        if args.verbose:
            cmd.append("--verbose")
        if args.stop_at_threshold:
            cmd.append("--stop-at-threshold")
        if not args.their_raw_expert_actions:
            cmd.append("--clip-expert-actions")
        load_start = os.getloadavg()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, text=True, stdout=None if args.verbose else subprocess.PIPE,
                              stderr=subprocess.PIPE, timeout=args.max_seconds * 3 + 600)
        wall = time.perf_counter() - t0
        load_end = os.getloadavg()
        if proc.returncode != 0:
            raise RuntimeError(f"imitation_gail.py --generator {generator} failed ({proc.returncode}):\n"
                               f"{proc.stderr[-4000:]}")
        with open(out) as f:
            result = json.load(f)
    result["process_wall_seconds"] = wall
    result["load_average"] = load_average(load_start, load_end)
    result["command"] = " ".join(["<venv>/bin/python", os.path.relpath(THEIR_SCRIPT, ROOT), *cmd[2:]])
    return result


# ---------------------------------------------------------------------------------------------


def load_average(start, end) -> dict:
    """`os.getloadavg()` (1, 5 and 15 minutes) at a run's start and end: above the cores' count, the
    run's wall-clock figures were taken on a loaded CPU (env steps are not affected)."""
    cores = os.cpu_count()
    return {"start": [round(x, 2) for x in start], "end": [round(x, 2) for x in end], "cpu_count": cores,
            "loaded": max(start[0], end[0]) > 0.5 * cores}


def _label(method: str, fisher_fraction: float) -> str:
    return method if fisher_fraction == 1.0 else f"{method} (Fisher on {fisher_fraction:g} of envs)"


def _row_label(row: dict) -> str:
    return row.get("label", row["method"])  # rows made before --fisher-fractions have no label


def _ratio(a, b):
    return a / b if a is not None and b else None


def ratios(ours: list[dict], theirs: list[dict]) -> list[dict]:
    """ours / theirs for every pair of one-seed runs (times: < 1 = ours faster; steps/s: > 1 = ours faster)."""
    out = []
    for o in ours:
        if o["seeds"] != 1:
            continue
        for t in theirs:
            out.append({
                "ours": _row_label(o), "theirs": t["algorithm"],
                "time_to_threshold": _ratio(o["time_to_threshold_seconds"], t["time_to_threshold_seconds"]),
                "time_to_threshold_with_compile": _ratio(o["time_to_threshold_with_compile_seconds"],
                                                         t["time_to_threshold_seconds"]),
                "steps_to_threshold": _ratio(o["steps_to_threshold"], t["steps_to_threshold"]),
                "env_steps_per_second": _ratio(o["env_steps_per_second"], t["env_steps_per_second"]),
            })
    return out


def _fmt(x, spec):
    return "never" if x is None else format(x, spec)


def summary_lines(ours: list[dict], theirs: list[dict]) -> list[str]:
    lines = [f"{'run':34s} {'steps/s':>9s} {'to 90% (s)':>10s} {'+compile':>9s} {'steps to 90%':>12s} {'final':>7s}"]
    for r in ours + theirs:
        name = (f"ours {_row_label(r)}" + (f" x{r['seeds']} vmapped" if r["seeds"] > 1 else "")
                if r["side"] == "ours" else r["algorithm"])
        if r.get("seeds", 1) > 1:
            level = (f"; level {r['seeds_reaching_level']}/{r['seeds']}, steps "
                     + " ".join(_fmt(c and c["env_steps"], "d") for c in r["per_seed_level"])
                     if "per_seed_level" in r else "")  # rows made before the level criterion have none
            lines.append(f"{name:34s} {_fmt(r['env_steps_per_second'], '9.0f')} "
                         f"{_fmt(r['time_to_threshold_all_seeds_seconds'], '10.1f')} (all seeds; "
                         f"{r['seeds_reaching_threshold']}/{r['seeds']} reached{level})")
            continue
        with_compile = _fmt(r.get("time_to_threshold_with_compile_seconds"), "9.1f") if r["side"] == "ours" else ""
        lines.append(f"{name:34s} {_fmt(r['env_steps_per_second'], '9.0f')} "
                     f"{_fmt(r['time_to_threshold_seconds'], '10.1f')} {with_compile:>9s} "
                     f"{_fmt(r['steps_to_threshold'], '12d')} {_fmt(r['final_return'], '7.1f')}")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", choices=sorted(THEIR_ENVS), default="cartpole")
    parser.add_argument("--demos", default=None, help="demo file (default: the shipped one; required for hopper)")
    parser.add_argument("--num-envs", type=int, default=None, help="our envs per iteration (default: the task's)")
    parser.add_argument("--rollout-length", type=int, default=None, help="our steps per env per iteration")
    parser.add_argument("--classifier-window", type=int, default=None,
                        help="our TrainConfig.classifier_window (default: the config's; 1: i.i.d. expert steps)")
    parser.add_argument("--fisher-fractions", nargs="+", type=float, default=[1.0],
                        help="our runs for each share of envs in TRPO's Fisher-vector products (GAIL's code: 0.1)")
    parser.add_argument("--sides", nargs="+", choices=["ours", "theirs"], default=["ours", "theirs"])
    parser.add_argument("--methods", nargs="+", default=["gail", "gail+simile"], help="our methods")
    parser.add_argument("--generators", nargs="+", choices=["ppo", "trpo"], default=["ppo", "trpo"],
                        help="generators of imitation's GAIL")
    parser.add_argument("--demo-split", choices=["all", "train"], default="all",
                        help="all K=10 trajectories, or the 7 of data.train_test_split (what `simile-jax train` uses)")
    parser.add_argument("--iterations", type=int, default=None, help="our iterations (default: the task's, 50)")
    parser.add_argument("--eval-every", type=int, default=1, help="our iterations between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=16)
    parser.add_argument("--fraction", type=float, default=0.9)
    parser.add_argument("--max-seconds", type=float, default=600.0, help="cap on each run's training seconds")
    parser.add_argument("--their-max-steps", type=int, default=1_000_000,
                        help="cap on their training env steps (default 1M, imitation's train_adversarial default)")
    parser.add_argument("--stop-at-threshold", action="store_true",
                        help="end each run at its first evaluation at 90%% (final return is then that one)")
    parser.add_argument("--their-num-envs", type=int, default=8)
    parser.add_argument("--their-eval-every-steps", type=int, default=5000)
    parser.add_argument("--their-threads", type=int, default=1, help="torch threads (0: torch's default)")
    parser.add_argument("--vmap-seeds", type=int, default=0, help="also run N seeds vmapped per method (0: no)")
    parser.add_argument("--vmap-only", action="store_true", help="with --vmap-seeds: skip the one-seed runs")
    parser.add_argument("--backend", choices=["mjx", "mujoco"], default=None,
                        help="our MuJoCo tasks' physics (envs.make's backend; default: MJX)")
    parser.add_argument("--level-evaluations", type=int, default=3,
                        help="the level criterion: evaluations in a row at or above the fraction (beside the first)")
    parser.add_argument("--their-seeds", type=int, default=1,
                        help="their runs per generator, seeds --seed, --seed + 1, ... (one process each)")
    parser.add_argument("--concurrent", action="store_true",
                        help="start all their runs at once (one process each), beside our side: env steps stay "
                        "comparable, wall-clock figures do not (each run shares the CPU with the others)")
    parser.add_argument("--their-raw-expert-actions", action="store_true",
                        help="give their discriminator the demonstrations' actions unclipped (default: clipped to "
                        "the action space, as the generator's actions that it sees are)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--venv", default=VENV_DEFAULT)
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 iterations / 10,000 steps")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)

    from simile_jax import methods

    defaults = methods.TASK_DEFAULTS[args.task]
    if args.quick:
        args.iterations = args.iterations or 2
        args.their_max_steps = min(args.their_max_steps, 10_000)
        args.max_seconds = min(args.max_seconds, 60.0)
    args.iterations = args.iterations or defaults.num_iterations
    args.num_envs = args.num_envs or defaults.num_envs
    args.rollout_length = args.rollout_length or defaults.rollout_length
    name = "vs_imitation" if args.task == "cartpole" else f"vs_imitation_{args.task}"
    out = args.out or ("/tmp/vs_imitation_quick.json" if args.quick else
                       os.path.join(HERE, "results", f"{name}_cpu.json"))
    if args.demos is None and args.task != "cartpole":
        parser.error(f"--demos is required for {args.task} (no demonstrations are shipped for it)")
    if args.backend and args.task == "cartpole":
        parser.error("--backend applies to the MuJoCo tasks only (cartpole is pure JAX)")
    if args.vmap_only and args.vmap_seeds < 2:
        parser.error("--vmap-only needs --vmap-seeds 2 or more")
    from simile_jax import assets

    demos_path = os.path.abspath(args.demos or assets.demos_path(args.task))
    demos, indices = load_demos(demos_path, args.task, args.demo_split)
    steps_per_round = args.num_envs * args.rollout_length  # their TRPO round = our iteration
    python = theirs_versions = None
    if "theirs" in args.sides:
        python = ensure_venv(args.venv)
        theirs_versions = venv_versions(python)
    ours, theirs = [], []
    settings = {"task": args.task, "demos": os.path.relpath(demos_path, ROOT), "their_env": THEIR_ENVS[args.task],
                "our_num_envs": args.num_envs, "our_rollout_length": args.rollout_length,
                "their_trpo_steps_per_round": steps_per_round, "demo_split": args.demo_split,
                "demo_indices": indices, "fraction": args.fraction,
                "seed": args.seed, "quick": args.quick, "max_seconds": args.max_seconds,
                "our_iterations": args.iterations, "our_eval_every": args.eval_every,
                "eval_episodes": args.eval_episodes, "their_max_steps": args.their_max_steps,
                "their_num_envs": args.their_num_envs, "their_eval_every_steps": args.their_eval_every_steps,
                "their_torch_threads": args.their_threads, "stop_at_threshold": args.stop_at_threshold,
                "our_backend": args.backend or "mjx (default)", "our_classifier_window": args.classifier_window,
                "level_evaluations": args.level_evaluations, "concurrent": args.concurrent,
                "their_seeds": args.their_seeds, "their_expert_actions": "raw" if args.their_raw_expert_actions else
                "clipped to the action space",
                "venv": args.venv}

    def save():
        write_results(out, {"ours": ours, "theirs": theirs, "ratios_ours_over_theirs": ratios(ours, theirs)},
                      settings=settings, versions_imitation_side=theirs_versions,
                      note="smoke run (--quick): not a measurement" if args.quick else None)

    load_start = os.getloadavg()
    their_runs = [(generator, seed) for generator in args.generators
                  for seed in range(args.seed, args.seed + args.their_seeds)] if "theirs" in args.sides else []
    pool = futures = None
    if args.concurrent and their_runs:
        pool = concurrent.futures.ThreadPoolExecutor(len(their_runs))
        print(f"theirs: {len(their_runs)} runs started at once", flush=True)
        futures = [pool.submit(run_theirs, python, g, indices, demos_path, steps_per_round, args, seed=s)
                   for g, s in their_runs]
    if "ours" in args.sides:
        for fisher_fraction in args.fisher_fractions:
            for method in args.methods:
                if not args.vmap_only:
                    print(f"ours: {_label(method, fisher_fraction)}", flush=True)
                    ours.append(run_ours(method, demos, args, fisher_fraction=fisher_fraction))
                    save()
                if args.vmap_seeds > 1:
                    print(f"ours: {_label(method, fisher_fraction)}, {args.vmap_seeds} seeds vmapped", flush=True)
                    ours.append(run_ours(method, demos, args, seeds=args.vmap_seeds, fisher_fraction=fisher_fraction))
                    save()
    if futures is not None:
        for future in futures:  # in their_runs' order
            theirs.append(future.result())
            save()
        pool.shutdown()
    else:
        for generator, seed in their_runs:
            print(f"theirs: imitation GAIL + {generator.upper()}, seed {seed}", flush=True)
            theirs.append(run_theirs(python, generator, indices, demos_path, steps_per_round, args, seed=seed))
            save()
    settings["load_average"] = load_average(load_start, os.getloadavg())
    save()
    print("\n".join(summary_lines(ours, theirs)))
    for r in ratios(ours, theirs):
        print(f"ours {r['ours']} / {r['theirs']}: time to 90% {_fmt(r['time_to_threshold'], '.3f')} "
              f"(with compile {_fmt(r['time_to_threshold_with_compile'], '.3f')}), env steps/s "
              f"{_fmt(r['env_steps_per_second'], '.2f')}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
