"""`simile-jax`: the command line.

    simile-jax compare   [--env cartpole] [--seeds 3]          the main job: a Table 1 row on the CPU
    simile-jax expert    --env NAME --out DIR                  TRPO on the true reward
    simile-jax eval      --policy DIR --env NAME|gymnasium:ID  true return of a saved policy
    simile-jax demos     --env NAME --expert DIR --trajectories K --out FILE.npz
    simile-jax train     --env NAME --method gail|irl|bc [--simile] --seeds N --demos FILE --out DIR

A mistake of the user's (unknown task, bad file, existing output folder, an output folder that
cannot be written, bad option, nothing to resume) prints one line on stderr and exits with status 2,
before any work; nothing is deleted. A run whose state turns NaN or infinite stops with one line and
status 1, its last good checkpoint kept. Ctrl-C stops a run at its chunk boundary, checkpointed (a
second Ctrl-C, or one while compiling: at once), prints the command that resumes it and exits with
status 130. `train --overwrite` replaces the earlier run in OUT as a whole, and puts it back if the
new run fails before its first chunk. Progress: a line for the compile, then one per chunk; a
progress bar on a terminal. JAX's persistent compilation cache is on (`--no-compilation-cache`).
See docs/running.md.

`train` and `expert` save the whole training state under OUT/checkpoints/ after every chunk
(`--checkpoint-every N` chunks, 0: never; the last two kept); `--resume` continues a killed run in
its output folder from the latest intact checkpoint, bitwise as if it had not stopped. With
`--checkpoint-without-envs` (also `reproduce`'s) the checkpoints leave out the env states, so that
MJX runs' checkpoints stay small enough to move between machines; a resume then starts fresh episodes.
`expert --max-seconds S` stops after the evaluation block that passes S seconds of training and saves
the expert as it is then; `--resume` continues it toward `--iterations`, and `--resume --no-training`
saves the latest checkpoint's expert as it is (for a run killed before it saved).

`train` and `expert` shard the env batch over `--devices N` devices (default: every visible one;
`docs/devices.md`); the number of envs must be a multiple of N.
"""

from __future__ import annotations

import _thread
import argparse
import contextlib
import json
import os
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import get_args

EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_UNFINISHED = 75  # train / reproduce --max-seconds: the budget ran out; the run can go on (EX_TEMPFAIL)
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT), as a shell reports a process that SIGINT ended


class UsageError(Exception):
    """A mistake of the user's: printed as one line, exit status 2."""


class Interrupted(Exception):
    """Ctrl-C stopped a run at a chunk boundary, checkpointed."""


class _Session:
    """A command's console and Ctrl-C.

    `log` prints a line at once (flushed, so that a pipe or a file follows the run); on a terminal a rich
    progress bar of the iterations sits under the lines, fed by `progress` (a `run_training` progress_fn).
    Ctrl-C: the first, once a chunk has finished in a run that checkpoints (`waits`), asks the run to stop
    at the end of its chunk (`should_stop`), where it is checkpointed; otherwise, or the second time, it
    stops at once (KeyboardInterrupt); after Ctrl-C any other failure of the command leaves the session
    as a KeyboardInterrupt too. `on_first_chunk` callables run after the first chunk of a run
    (`outputs.OutputFolder.commit`).
    """

    def __init__(self, bar: bool):
        self.presses, self.chunks, self.waits = 0, 0, False
        self._redelivered = False
        self.on_first_chunk = []
        self._bar, self._task, self._old_handler = None, None, None
        if bar:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._bar = Progress(TextColumn("iterations"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[status]}"))

    def __enter__(self) -> _Session:
        if threading.current_thread() is threading.main_thread():
            self._old_handler = signal.signal(signal.SIGINT, self._interrupt)
            self._old_unraisablehook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        if self._bar is not None:
            self._bar.stop()
        if self._old_handler is not None:
            signal.signal(signal.SIGINT, self._old_handler)
            sys.unraisablehook = self._old_unraisablehook
        # Ctrl-C that lands inside a C++ call (XLA compiling, a callback from it) can come out of it as
        # another exception, with the KeyboardInterrupt only as its cause or not at all
        if self.presses and isinstance(exc, Exception) and not isinstance(exc, Interrupted):
            raise KeyboardInterrupt from exc

    def log(self, line: str) -> None:
        if self._bar is not None:
            self._bar.console.print(line, markup=False, highlight=False, soft_wrap=True)
        else:
            print(line, flush=True)

    def progress(self, iteration: int, metrics: dict) -> None:
        from simile_jax import runner

        self.chunks += 1
        if self.chunks == 1:
            for fn in self.on_first_chunk:
                fn()
        if self._bar is not None:
            status = (f"return {metrics['eval/return_mean']:.2f}  {metrics['env_steps_per_second']:,.0f} env steps/s  "
                      f"{runner.duration(metrics['seconds_left'])} left")
            if self._task is None or iteration < self._bar.tasks[self._task].completed:  # a new run (compare)
                self._task = self._bar.add_task("", total=metrics["iterations"], status=status)
            self._bar.update(self._task, completed=iteration, total=metrics["iterations"], status=status)

    def should_stop(self) -> bool:
        return self.presses > 0

    def _interrupt(self, signum, frame) -> None:
        if self._redelivered:
            self._redelivered = False
        else:
            self.presses += 1
            if self.presses == 1 and self.waits and self.chunks:
                self.log("Ctrl-C: the run stops when its chunk ends, checkpointed there; Ctrl-C again stops at once")
                return
        raise KeyboardInterrupt

    def _unraisable(self, unraisable) -> None:
        """Python drops an exception raised in a gc callback (JAX's runs while XLA compiles), a weakref
        callback or a finalizer: a Ctrl-C that lands there is delivered again, to stop at the next place
        that can raise."""
        if issubclass(unraisable.exc_type, KeyboardInterrupt) and self.presses:
            self._redelivered = True  # from another thread: here it would run the handler at once, inside the hook
            threading.Timer(0.001, _thread.interrupt_main, (signal.SIGINT,)).start()
        else:
            self._old_unraisablehook(unraisable)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors (bad option, bad value) are one-line UsageErrors, not SystemExit."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message}")


def _int(text) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def _number(text) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _non_negative_int(text):
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_int(text):
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_float(text):
    value = _number(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _json_object(text):
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r} ({err})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object ({{\"name\": value, ...}}), got {text!r}")
    return value


def _fraction(text):
    value = _number(text)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text}")
    return value


def _trajectories(text):
    value = _int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2 (the 70/30 train/test split needs two trajectories), "
                                         f"got {value}")
    return value


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help with each option's default appended, where it has one worth showing (not None, False or a help
    text that already names it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (default is not None and default is not argparse.SUPPRESS and not isinstance(default, bool)
                and action.option_strings and "default" not in text):
            text += f" (default: {default})"
        return text


TASKS_HELP = "the task: one of {tasks}"
METHODS_HELP = "one of {methods}"


def cache_dir() -> Path:
    """Where the CLI keeps JAX's persistent compilation cache: $XDG_CACHE_HOME/simile-jax/jax (~/.cache by default)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "simile-jax" / "jax"


def _use_compilation_cache(enabled: bool) -> None:
    """JAX's persistent compilation cache on in `cache_dir()` (a cache directory set already, by
    JAX_COMPILATION_CACHE_DIR or jax.config, is kept), or off."""
    import jax

    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
    elif not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(cache_dir()))


def _names() -> tuple[str, str]:
    from simile_jax import methods

    return ", ".join(methods.TASK_DEFAULTS), ", ".join(methods.METHOD_NAMES)


def _build_parser() -> argparse.ArgumentParser:
    import simile_jax
    from simile_jax import switches

    tasks, method_names = _names()
    parser = _Parser(prog="simile-jax", description=__doc__.split("\n\n")[0], formatter_class=_HelpFormatter,
                     epilog=f"tasks: {tasks}\nmethods: {method_names}\n`simile-jax COMMAND --help` for a command's "
                            f"options.")
    parser.add_argument("--version", action="version", version=f"simile-jax {simile_jax.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    with_backend = []

    def command(name, help):
        p = sub.add_parser(name, help=help, description=help, formatter_class=_HelpFormatter)
        if name != "report":
            p.add_argument("--no-compilation-cache", dest="compilation_cache", action="store_false",
                           help=f"do not use JAX's persistent compilation cache (default: on, in {cache_dir()} "
                                f"unless JAX_COMPILATION_CACHE_DIR names another; a second run of the same program "
                                f"skips most of its compile)")
        if name not in ("reproduce", "report"):  # the commands of one --env
            with_backend.append(p)
        return p

    p = command("compare", "the main job: BC, IRL, IRL+SIMILE, GAIL, GAIL+SIMILE beside Table 1")
    p.add_argument("--env", default="cartpole", help=TASKS_HELP.format(tasks=tasks))
    p.add_argument("--seeds", type=_positive_int, default=3, help="seeds per method, vmapped in one program")
    p.add_argument("--iterations", type=_positive_int, default=None, help="imitation iterations (task default)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="a subset of the methods (default: bc irl irl+simile gail gail+simile)")
    p.add_argument("--demos", default=None, help="demonstrations file (.npz; default: the shipped ones of --env)")
    p.add_argument("--out", default=None, help="write each method's results under this folder (default: none)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace what --out holds (kept until the new results are written)")

    p = command("expert", "train an expert by TRPO on the true reward")
    p.add_argument("--env", required=True, help=TASKS_HELP.format(tasks=tasks))
    p.add_argument("--out", required=True, help="folder for the expert (policy.json, evaluation.json, checkpoints/)")
    p.add_argument("--iterations", type=_positive_int, default=None, help="TRPO iterations (task default)")
    p.add_argument("--num-envs", type=_positive_int, default=None, help="parallel envs (task default)")
    p.add_argument("--rollout-length", type=_positive_int, default=None, help="env steps per iteration (task default)")
    p.add_argument("--episode-length", type=_positive_int, default=None,
                   help="time limit while training (default: the task's; evaluation always uses the task's own)")
    p.add_argument("--max-seconds", type=_positive_float, default=None,
                   help="stop training after the evaluation block that passes this many seconds; the expert is "
                        "saved as it is then (checkpointed: --resume continues toward --iterations)")
    p.add_argument("--policy", choices=get_args(switches.Torso), default="mlp", help="the policy network")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed")
    p.add_argument("--eval-episodes", type=_positive_int, default=100, help="episodes of the final evaluation")
    p.add_argument("--eval-every", type=_positive_int, default=None,
                   help="iterations between evaluations while training (default: min(10, iterations))")
    p.add_argument("--max-kl", type=_positive_float, default=0.01, help="TRPO KL bound per iteration")
    p.add_argument("--no-training", action="store_true",
                   help="with --resume: save the expert of the latest checkpoint (policy.json, evaluation.json) "
                        "without training further, e.g. for a run killed before it saved")
    _checkpoint_options(p)
    _devices_option(p)

    p = command("eval", "true return of a saved policy")
    p.add_argument("--policy", required=True, help="a policy folder (policy.json), e.g. OUT/policies/seed_0")
    p.add_argument("--env", required=True,
                   help=f"a task ({tasks}), or gymnasium:ENV_ID for gymnasium's own env (its MuJoCo tasks need "
                        f"`pip install 'simile-jax[gymnasium-mujoco]'`)")
    p.add_argument("--episodes", type=_positive_int, default=50, help="episodes to average over")
    p.add_argument("--max-steps", type=_positive_int, default=None,
                   help="episode limit (default: the task's, or gymnasium's for gymnasium:ENV_ID)")
    p.add_argument("--gym-kwargs", type=_json_object, default=None, metavar="JSON",
                   help="keyword arguments of gymnasium.make, as a JSON object, e.g. "
                        "'{\"include_cfrc_ext_in_observation\": false}' for Ant-v5")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed (and gymnasium's reset seeds)")
    p.add_argument("--deterministic", action="store_true", help="take the mode, not a sample")

    p = command("demos", "sample expert demonstrations")
    p.add_argument("--env", required=True, help=TASKS_HELP.format(tasks=tasks))
    p.add_argument("--expert", required=True, help="the expert's policy folder (policy.json)")
    p.add_argument("--trajectories", type=_trajectories, required=True,
                   help="K >= 2 (training splits them 70/30 by trajectory)")
    p.add_argument("--out", required=True, help="the demonstrations file to write (.npz, docs/demos-format.md)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")

    p = command("train", "imitate demonstrations with GAIL, IRL or BC")
    p.add_argument("--env", required=True, help=TASKS_HELP.format(tasks=tasks))
    p.add_argument("--method", required=True, help="gail, irl or bc, or a variant: " + method_names)
    simile = p.add_mutually_exclusive_group()
    simile.add_argument("--simile", dest="simile", action="store_true", default=None,
                        help="SIMILE's variant of --method (LSTM policy and classifier, AdaBoost fusion)")
    simile.add_argument("--no-simile", dest="simile", action="store_false", default=None,
                        help="the plain method (the default)")
    p.add_argument("--seeds", type=_positive_int, default=1, help="seeds, vmapped in one program")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed of the first seed")
    p.add_argument("--demos", required=True, help="demonstrations file (.npz, docs/demos-format.md)")
    p.add_argument("--out", required=True, help="folder for the run's results, logs and checkpoints")
    p.add_argument("--iterations", type=_positive_int, default=None, help="imitation iterations (task default)")
    p.add_argument("--num-envs", type=_positive_int, default=None, help="parallel envs per seed (task default)")
    p.add_argument("--rollout-length", type=_positive_int, default=None,
                   help="steps per env per iteration (task default)")
    p.add_argument("--classifier-window", type=_non_negative_int, default=None,
                   help="steps per window of the discriminator / reward net, a divisor of the rollout length, 0 "
                        "for the whole rollout (default: 5 for SIMILE's LSTM classifier on the MuJoCo tasks, "
                        "else the whole rollout)")
    p.add_argument("--fusion-reward", choices=get_args(switches.FusionReward), default=None,
                   help="with AdaBoost fusion, the policy's per-step rewards: weighted by alpha_t / mean alpha "
                        "(alpha, the default) or unweighted (uniform)")
    p.add_argument("--hidden-size", type=_positive_int, default=None, help="units per hidden layer (default: 100)")
    p.add_argument("--eval-every", type=_positive_int, default=None,
                   help="iterations between evaluations (default: 10)")
    p.add_argument("--eval-episodes", type=_positive_int, default=None, help="episodes per evaluation (default: 16)")
    p.add_argument("--fisher-fraction", type=_fraction, default=None,
                   help="share of the envs in TRPO's Fisher-vector products (default 1: all; the GAIL paper's "
                        "code: 0.1)")
    p.add_argument("--max-seconds", type=_positive_float, default=None,
                   help=f"stop after the evaluation block that passes this many seconds, checkpointed, and exit with "
                        f"status {EXIT_UNFINISHED}; --resume goes on (gail and irl)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run --out holds, as a whole (kept until the new run's first chunk is written)")
    _checkpoint_options(p)
    _devices_option(p)

    p = command("reproduce", "run the grid of Table 1 (tasks x methods x seeds) into one results folder")
    p.add_argument("--out", default="results", help="results folder; run again to resume where it stopped")
    p.add_argument("--tasks", nargs="+", default=None, help="a subset of the grid's tasks (default: all)")
    p.add_argument("--methods", nargs="+", default=None, help="a subset of the grid's methods (default: all)")
    p.add_argument("--seeds", type=_positive_int, default=None, help="seeds per run (default: the grid's)")
    section = p.add_mutually_exclusive_group()
    section.add_argument("--quick", dest="section", action="store_const", const="quick",
                         help="classic control only, small: minutes on a CPU")
    section.add_argument("--ablation", dest="section", action="store_const", const="ablation",
                         help="SIMILE's parts one at a time")
    section.add_argument("--hidden", dest="section", action="store_const", const="hidden",
                         help="partially observed tasks and shifted dynamics (docs/tasks.md)")
    section.add_argument("--section", dest="section", help="any [section] of the grid file (default: full)")
    p.set_defaults(section="full")
    p.add_argument("--grid", default=None, help="grid file (default experiments/table1.toml)")
    p.add_argument("--demos-dir", default=None, help="folder of TASK.npz demonstrations (default: the shipped ones)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed")
    p.add_argument("--max-seconds", type=_positive_float, default=None,
                   help="stop when this many seconds have passed (a run stops after its current evaluation block, "
                        f"checkpointed) and exit with status {EXIT_UNFINISHED}; the same command goes on from there")
    _checkpoint_envs_option(p)
    p.add_argument("--backend", default=None, help="physics of the grid's MuJoCo tasks: mjx (the default) or mujoco "
                                                   "(MuJoCo's C library on the host; faster on the CPU; one device); "
                                                   "classic tasks have none")

    p = command("report", "markdown report with figures of a `reproduce` results folder")
    p.add_argument("results", help="results folder of `simile-jax reproduce`")
    p.add_argument("--out", default=None, help="markdown file (default RESULTS/REPORT.md)")
    for p in with_backend:  # added last, so that it ends each command's options
        _backend_option(p)
    return parser


def _backend_option(p) -> None:
    p.add_argument("--backend", default=None, help="physics of a MuJoCo task: mjx (the default) or mujoco "
                                                   "(MuJoCo's C library on the host; faster on the CPU; one device)")


def _devices_option(p) -> None:
    p.add_argument("--devices", type=_positive_int, default=None,
                   help="shard the env batch over the first N visible devices (default: all of them)")


def _check_devices(args, num_envs: int):
    """The mesh of `--devices` (all visible by default); UsageError if N exceeds the visible devices or
    does not divide `num_envs`, before anything is written."""
    from simile_jax import train

    try:
        mesh = train.make_mesh(args.devices)
        train.check_num_envs(num_envs, mesh)
    except ValueError as err:
        raise UsageError(f"--devices: {err}") from None
    return mesh


def _checkpoint_options(p) -> None:
    p.add_argument("--checkpoint-every", type=_non_negative_int, default=1,
                   help="save a checkpoint under OUT/checkpoints every N chunks (0: never)")
    p.add_argument("--resume", action="store_true", help="continue the run in OUT from its latest checkpoint")
    _checkpoint_envs_option(p)


def _checkpoint_envs_option(p) -> None:
    p.add_argument("--checkpoint-without-envs", dest="checkpoint_envs", action="store_false",
                   help="leave the env states out of the checkpoints (small enough to move between machines); a "
                        "resume then starts fresh episodes, and must pass this flag too")


def _checkpoint_dir(args, out: Path, what: str):
    """OUT/checkpoints, or None with --checkpoint-every 0; UsageError if --resume finds nothing to resume."""
    from simile_jax import checkpoint

    directory = out / "checkpoints" if args.checkpoint_every else None
    if args.resume:
        if directory is None:
            raise UsageError("--resume reads checkpoints; it cannot go with --checkpoint-every 0")
        if not checkpoint.steps_in(directory):
            raise UsageError(f"--resume: {directory} holds no checkpoint of {what} to resume from")
    return directory


def _load_demos(path, env):
    from simile_jax import data

    return data.load_demos(path, task=env)


def _method_name(method: str, simile: bool | None) -> str:
    """`method`, with `+simile` appended by `--simile`; UsageError if `--simile` or `--no-simile` goes with
    a method that already names its variant (gail+lstm-policy, irl+simile)."""
    if "+" in method and simile is not None:
        raise UsageError(f"--{'' if simile else 'no-'}simile goes with a plain method (gail, irl, bc); {method!r} "
                         f"already names its variant: drop the flag")
    return method + "+simile" if simile else method


# train's options that only the GAIL and IRL families use, with their defaults
_IMITATION_ONLY = {"iterations": None, "num_envs": None, "rollout_length": None, "classifier_window": None,
                   "fusion_reward": None, "eval_every": None, "fisher_fraction": None, "resume": False,
                   "devices": None, "max_seconds": None, "checkpoint_every": 1, "checkpoint_envs": True}


def _refuse_unused(args, names, why: str) -> None:
    """UsageError naming the options among `names` (dest -> default) that were given but do nothing here."""
    given = [name for name, default in names.items() if getattr(args, name) != default]
    if given:
        flags = ", ".join("--" + ("checkpoint-without-envs" if n == "checkpoint_envs" else n.replace("_", "-"))
                          for n in given)
        raise UsageError(f"{flags} {'does' if len(given) == 1 else 'do'} nothing {why}; leave "
                         f"{'it' if len(given) == 1 else 'them'} out")


def _check_iterations(iterations: int | None, eval_every: int, flag: str) -> None:
    """UsageError, before anything is written, if `iterations` is not a multiple of `eval_every` (the same
    check as `train.validate_config`'s, in the command line's words, with a value that would do)."""
    if iterations is not None and iterations % eval_every:
        raise UsageError(f"--iterations ({iterations}) must be a multiple of the evaluation interval "
                         f"({eval_every} iterations{flag}), e.g. {max(1, round(iterations / eval_every)) * eval_every}")


def _checked_config(task: str, method: str, env, demos, overrides: dict):
    """The run's TrainConfig (`configs.config_for`, as `runner.train_imitation` assembles it), validated before
    anything is written; UsageError naming the field otherwise."""
    from simile_jax import configs, train

    try:
        config = configs.config_for(task, method, env, demos, **overrides)
        train.validate_config(config)
    except (TypeError, ValueError) as err:
        raise UsageError(f"{method} on {task}: {err}") from None
    return config


def cmd_expert(args) -> None:
    from simile_jax import configs, envs, outputs, runner

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder; choose another --out")
    if args.no_training and not args.resume:
        raise UsageError("--no-training saves the expert of a checkpoint: pass --resume too")
    if args.resume and (out / "evaluation.json").exists():
        done = json.loads((out / "evaluation.json").read_text())
        if done.get("iterations") == done.get("iterations_planned"):
            raise UsageError(f"--resume: the expert in {out} has finished its {done['iterations']} iterations; "
                             f"nothing to resume")
    if not args.resume and out.exists() and any(out.iterdir()):
        what = "an expert" if (out / "policy.json").exists() else "files"
        raise UsageError(f"{out} already holds {what}; choose another --out (or --resume an expert that stopped "
                         f"at --max-seconds)")
    eval_env = envs.make(args.env, backend=args.backend)
    train_env = envs.make(args.env, backend=args.backend,
                          **({"episode_length": args.episode_length} if args.episode_length else {}))
    config = configs.expert_config(args.env, policy=args.policy, num_iterations=args.iterations,
                                   num_envs=args.num_envs, rollout_length=args.rollout_length,
                                   eval_every=args.eval_every, max_kl=args.max_kl)
    mesh = _check_devices(args, config.num_envs)
    directory = _checkpoint_dir(args, out, "an expert")
    outputs.writable_folder(out)
    session = args.session
    session.waits = directory is not None
    evaluation = runner.train_expert(args.env, config, train_env, eval_env, out, seed=args.seed,
                                     eval_episodes=args.eval_episodes, log=session.log, checkpoint_dir=directory,
                                     checkpoint_every=args.checkpoint_every or 1, resume=args.resume, devices=mesh,
                                     max_seconds=args.max_seconds, checkpoint_envs=args.checkpoint_envs,
                                     progress_fn=session.progress, should_stop=session.should_stop,
                                     restore_only=args.no_training)
    if not evaluation.get("finished", True):
        raise Interrupted(f"stopped at iteration {evaluation['iterations_done']}/{evaluation['iterations_planned']}")
    print(json.dumps({k: evaluation[k] for k in ("task", "episodes", "return_mean", "return_std")}))


def _backend_entry(env) -> dict:
    from simile_jax import outputs

    return {} if env is None else outputs.backend_entry(env)


def cmd_eval(args) -> None:
    import jax
    import numpy as np

    from simile_jax import envs, policy_io, rollout
    from simile_jax.envs import gym_native

    policy, params, stats, meta = policy_io.load_policy(args.policy)
    env = None
    if args.env.startswith("gymnasium:"):
        if args.backend is not None:
            raise UsageError("--backend applies to our MuJoCo tasks, not to gymnasium:ENV_ID")
        env_id = args.env.split(":", 1)[1]
        returns = gym_native.evaluate_in_gymnasium(policy, params, stats, meta, env_id, args.episodes, args.seed,
                                                   args.max_steps, args.deterministic, args.gym_kwargs)
    else:
        if args.gym_kwargs is not None:
            raise UsageError("--gym-kwargs applies to gymnasium:ENV_ID only")
        overrides = {"episode_length": args.max_steps} if args.max_steps else {}
        env = envs.make(args.env, backend=args.backend, **overrides)
        if meta["task"] != env.name:
            raise UsageError(f"{args.policy} holds a policy for {meta['task']!r}, not {args.env!r}")
        fn = jax.jit(lambda p, s, k: rollout.evaluate(env, policy, p, s, k, args.episodes, args.deterministic))
        returns = np.asarray(fn(params, stats, jax.random.key(args.seed)))
    print(json.dumps({"policy": str(args.policy), "env": args.env, **_backend_entry(env), "episodes": args.episodes,
                      "return_mean": float(returns.mean()), "return_std": float(returns.std())}))


def cmd_demos(args) -> None:
    import jax

    from simile_jax import data, envs, expert, outputs, policy_io

    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; name a file (such as {out / (args.env + '.npz')})")
    if out.exists() and not args.overwrite:
        raise UsageError(f"{out} exists; pass --overwrite to replace it or choose another --out")
    outputs.writable_folder(out.parent)  # before the sampling, which takes seconds to minutes
    env = envs.make(args.env, backend=args.backend)
    full = envs.full_env(env)  # a partially observed task's expert acts on the full state
    policy, params, stats, meta = policy_io.load_policy(args.expert, task=full.name)
    demos = expert.sample_demos(env, policy, params, stats, jax.random.key(args.seed), args.trajectories, args.seed,
                                expert_dir=str(args.expert), full_state_expert=full is not env)
    data.save_demos(out, demos, overwrite=args.overwrite)
    print(json.dumps({"out": str(out), "trajectories": args.trajectories,
                      "return_mean": demos.metadata["expert_score_mean"],
                      "return_std": demos.metadata["expert_score_std"]}))


def _adaboost_methods() -> list[str]:
    from simile_jax import methods

    return [m for m, switches in methods.METHOD_SWITCHES.items() if switches.get("fusion") == "adaboost"]


def _with_window_hint(err, task: str, method: str):
    """`err`, or a CheckpointError that also says how to resume where the checkpoint reads whole-rollout
    windows (classifier_window 0, a MuJoCo task's default before 2026-12-25) and this call does not."""
    from simile_jax import checkpoint, methods

    stored, asked = err.differences.get("classifier_window", (None, None))
    whole = method + "-rollout-window"
    task_window = methods.TASK_DEFAULTS[task].simile_window if task in methods.TASK_DEFAULTS else 0
    if stored != 0 or asked == 0 or whole not in methods.METHOD_SWITCHES or not task_window:
        return err
    return checkpoint.CheckpointError(f"{err}. Its classifier reads whole-rollout windows, the MuJoCo default "
                                      f"before 2026-12-25: resume it with --classifier-window 0 (or --method "
                                      f"{whole})", err.differences)


def cmd_train(args) -> None:
    from simile_jax import checkpoint, envs, methods, runner, train

    env = envs.make(args.env, backend=args.backend)
    demos = _load_demos(args.demos, env)
    method = _method_name(args.method, args.simile)
    if method not in methods.METHOD_NAMES:
        raise UsageError(f"unknown method {method!r}; expected one of {', '.join(methods.METHOD_NAMES)}")
    out = Path(args.out)
    session = args.session
    if method.startswith("bc"):
        _refuse_unused(args, _IMITATION_ONLY, "with bc (one program of BCConfig's optimiser steps, no checkpoints, "
                                              "one device)")
        with _output_folder(args, out):
            summary = runner.train_bc(args.env, env, demos, args.seeds, out, simile=method == "bc+simile",
                                      seed=args.seed, hidden_size=args.hidden_size, eval_episodes=args.eval_episodes,
                                      log=session.log)
    else:
        if args.fusion_reward is not None and method not in _adaboost_methods():
            raise UsageError(f"--fusion-reward weighs AdaBoost's per-step rewards; {method} has no AdaBoost fusion "
                             f"(the methods with it: {', '.join(_adaboost_methods())})")
        overrides = dict(num_iterations=args.iterations, num_envs=args.num_envs, rollout_length=args.rollout_length,
                         classifier_window=args.classifier_window, fusion_reward=args.fusion_reward,
                         hidden_size=args.hidden_size, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                         fisher_fraction=args.fisher_fraction)
        _check_iterations(args.iterations, args.eval_every or train.TrainConfig.eval_every, "; --eval-every")
        config = _checked_config(args.env, method, env, demos, overrides)
        mesh = _check_devices(args, config.num_envs)
        directory = _checkpoint_dir(args, out, "a training run")
        planned = config.num_iterations
        last = max(checkpoint.steps_in(directory)) if args.resume else None  # _checkpoint_dir found one
        if args.resume and (out / "evaluation.json").exists() and last >= planned:
            raise UsageError(f"--resume: the run in {out} has finished its {planned} iterations (its evaluation.json "
                             f"is written and its last checkpoint is iteration {last}); nothing to resume")
        if args.max_seconds is not None and directory is None:
            raise UsageError("--max-seconds with --checkpoint-every 0 would lose the run where it stops; "
                             "keep checkpoints")
        session.waits = directory is not None
        with _output_folder(args, out) if not args.resume else _writable(out):
            try:
                summary = runner.train_imitation(args.env, method, env, demos, args.seeds, out, seed=args.seed,
                                                 checkpoint_dir=directory, checkpoint_every=args.checkpoint_every or 1,
                                                 resume=args.resume, devices=mesh, max_seconds=args.max_seconds,
                                                 checkpoint_envs=args.checkpoint_envs, log=session.log,
                                                 progress_fn=session.progress, should_stop=session.should_stop,
                                                 **overrides)
            except checkpoint.CheckpointError as err:
                raise _with_window_hint(err, args.env, method) from None
        if not summary.get("finished", True) and session.should_stop():
            raise Interrupted(f"stopped at iteration {summary['iterations_done']}/{summary['iterations_planned']}")
        if not summary.get("finished", True):
            raise runner.OutOfTime(f"--max-seconds {args.max_seconds:g} passed at iteration "
                                   f"{summary['iterations_done']}/{summary['iterations_planned']} (checkpointed in "
                                   f"{directory}); the same command with --resume goes on")
    print(json.dumps({k: summary[k] for k in ("task", "method", "seeds", "final_return")}))


def _output_folder(args, out: Path):
    """`outputs.OutputFolder` of a new run in `out` (--overwrite replaces the old one as a whole), committed after
    the run's first chunk; kept on `args` for the Ctrl-C message."""
    from simile_jax import outputs

    folder = outputs.OutputFolder(out, getattr(args, "overwrite", False))
    args.output_folder = folder
    args.session.on_first_chunk.append(folder.commit)
    return folder


class _writable:
    """A context that checks, on entry, that files can be written in `folder` (`outputs.writable_folder`)."""

    def __init__(self, folder):
        self.folder = folder

    def __enter__(self):
        from simile_jax import outputs

        return outputs.writable_folder(self.folder)

    def __exit__(self, *exc):
        return None


def cmd_compare(args) -> None:
    from simile_jax import assets, envs, methods, outputs, report, runner, train

    env = envs.make(args.env, backend=args.backend)
    demos = _load_demos(args.demos or assets.demos_path(args.env), env)
    chosen = args.methods or list(methods.TABLE1_METHODS)
    for m in chosen:
        if m not in methods.METHOD_NAMES:
            raise UsageError(f"unknown method {m!r}; expected among {', '.join(methods.TABLE1_METHODS)}")
    _check_iterations(args.iterations, train.TrainConfig.eval_every, ", which compare does not change")
    for m in chosen:
        if not m.startswith("bc"):
            _checked_config(args.env, m, env, demos, {"num_iterations": args.iterations})
    root = Path(args.out) if args.out else None
    log = args.session.log
    with outputs.OutputFolder(root, args.overwrite) if root else contextlib.nullcontext():
        log(f"compare on {args.env}: {', '.join(chosen)}; {args.seeds} seeds each, vmapped in one program")
        results = {}
        for m in chosen:
            out = (root / m) if root else None
            if out:
                out.mkdir(exist_ok=True)
            log(f"{m}:")
            if m.startswith("bc"):
                results[m] = runner.train_bc(args.env, env, demos, args.seeds, out, simile=m == "bc+simile", log=log)
            else:
                results[m] = runner.train_imitation(args.env, m, env, demos, args.seeds, out, log=log,
                                                    progress_fn=args.session.progress,
                                                    num_iterations=args.iterations)
    print()
    print(report.table1_row(args.env, results))


def cmd_reproduce(args) -> None:
    from simile_jax import reproduce

    grid = reproduce.load_grid(Path(args.grid) if args.grid else reproduce.DEFAULT_GRID, args.section)
    grid = reproduce.select(grid, args.tasks, args.methods, args.seeds)
    from simile_jax import envs, outputs

    envs.check_backend(args.backend)  # before anything is written
    outputs.writable_folder(args.out)
    args.session.log(f"reproduce [{args.section}] into {args.out}: {', '.join(grid.tasks)} x "
                     f"{', '.join(grid.methods)}")
    runs = reproduce.reproduce(grid, Path(args.out), Path(args.demos_dir) if args.demos_dir else None, args.seed,
                               max_seconds=args.max_seconds, checkpoint_envs=args.checkpoint_envs,
                               backend=args.backend, log=args.session.log)
    print(f"{len(runs)} runs finished in {args.out} (index.json, results.csv); "
          f"`simile-jax report {args.out}` writes the report")


def cmd_report(args) -> None:
    from simile_jax import outputs, report

    target = Path(args.out) if args.out else Path(args.results) / "REPORT.md"
    if not target.is_dir() and Path(args.results).is_dir():
        outputs.writable_folder(target.parent)
    print(f"wrote {report.write_report(Path(args.results), Path(args.out) if args.out else None)}")


def _after_interrupt(args, argv: list[str]) -> str:
    """What Ctrl-C left, for its message: the checkpoint kept and the exact command that goes on from it."""
    from simile_jax import checkpoint

    folder = getattr(args, "output_folder", None)
    if folder is not None and folder.restored:
        return f"the earlier run in {folder.path} is back in place; nothing of the new one was kept"
    if args.command in ("train", "expert"):
        if args.command == "train" and args.method.startswith("bc"):
            return "bc runs in one program and keeps nothing; run the command again"
        directory = Path(args.out) / "checkpoints"
        steps = checkpoint.steps_in(directory) if args.checkpoint_every else []
        if not steps:
            return "no checkpoint was saved; run the command again to start over"
        command = ["simile-jax", *(a for a in argv if a != "--overwrite")]
        if "--resume" not in command:
            command.append("--resume")
        return (f"the last checkpoint is iteration {max(steps)} ({directory / str(max(steps))}); to go on from "
                f"there: {shlex.join(command)}")
    if args.command == "reproduce":
        return (f"finished runs are kept and an unfinished one goes on from its last checkpoint with the same "
                f"command: {shlex.join(['simile-jax', *argv])}")
    return "nothing to resume"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        print(err, file=sys.stderr)
        return EXIT_USAGE
    handlers = {"compare": cmd_compare, "expert": cmd_expert, "eval": cmd_eval, "demos": cmd_demos,
                "train": cmd_train, "reproduce": cmd_reproduce, "report": cmd_report}
    from simile_jax import checkpoint, data, policy_io, runner

    _use_compilation_cache(getattr(args, "compilation_cache", True))
    try:
        with _Session(bar=sys.stdout.isatty() and args.command in ("train", "expert", "compare", "reproduce")) \
                as args.session:
            handlers[args.command](args)
    except (UsageError, FileExistsError, FileNotFoundError, data.DemoFormatError, policy_io.PolicyFileError,
            checkpoint.CheckpointError, ValueError) as err:
        print(f"simile-jax {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except runner.NonFiniteError as err:
        print(f"simile-jax {args.command}: error: {err}", file=sys.stderr)
        return EXIT_FAILED
    except runner.OutOfTime as stop:
        print(f"simile-jax {args.command}: stopped: {stop}")
        return EXIT_UNFINISHED
    except (KeyboardInterrupt, Interrupted) as stop:
        where = f" ({stop})" if isinstance(stop, Interrupted) else ""
        print(f"\nsimile-jax {args.command}: interrupted{where}; {_after_interrupt(args, argv)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def entry() -> None:
    """The `simile-jax` script: `main`, then exit with its status. After Ctrl-C the process ends with
    `os._exit`: a compile that Ctrl-C cut short goes on in XLA's threads, and the interpreter's usual
    shutdown then waited for it and crashed (SIGSEGV) on jax 0.10.2."""
    status = main()
    if status == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    entry()
