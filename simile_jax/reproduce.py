"""`simile-jax reproduce`: run a declarative grid of tasks x methods x seeds into one results folder.

The grid is a TOML file (default `experiments/table1.toml`, sections `full`, `ablation`, `quick`, `hidden`,
`hidden_mjx`, `mjx_cpu`).
Each (task, method) is one program with its seeds vmapped; its results go to
`RESULTS/TASK/METHOD/` (`evaluation.json`, `eval_curve.csv`, `metrics.csv`, a learning curve).
`RESULTS/index.json` lists every finished run with its config, versions, device and time, and
`RESULTS/results.csv` has one row per run. Running the same command again skips the runs already
finished (a finished run recorded with other seeds, seed, demonstrations or overrides than the grid
asks for is refused, not skipped), and a GAIL or IRL run that was interrupted resumes from its last checkpoint
(`RESULTS/TASK/METHOD/checkpoints/`, one per evaluation block, the last two kept), so an interrupted
grid resumes where it stopped; nothing in the folder is deleted. Several processes may share one
results folder if each runs other (task, method) pairs (`--tasks`, `--methods`): the index is
read again and written under a lock each time a run finishes.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import time
import tomllib
from pathlib import Path

from simile_jax import assets, checkpoint, checks, configs, data, envs, methods, report, runner, train

DEFAULT_GRID = Path(__file__).resolve().parent.parent / "experiments" / "table1.toml"
SECTIONS = ("full", "ablation", "quick", "hidden", "hidden_mjx", "mjx_cpu")
# the grid's per-task tables of TrainConfig overrides: grid key -> TrainConfig field
OVERRIDES = {"iterations": "num_iterations", "num_envs": "num_envs", "eval_every": "eval_every",
             "classifier_window": "classifier_window", "fisher_fraction": "fisher_fraction"}
GRID_KEYS = ("tasks", "methods", "seeds", "iterations", "num_envs", "eval_every", "classifier_window",
             "fisher_fraction", "shifted")


@dataclasses.dataclass(frozen=True)
class Grid:
    """Tasks x methods, seeds per task, and per-task overrides of the task defaults."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: dict[str, int]
    iterations: dict[str, int] = dataclasses.field(default_factory=dict)
    num_envs: dict[str, int] = dataclasses.field(default_factory=dict)
    eval_every: dict[str, int] = dataclasses.field(default_factory=dict)  # iterations between true-reward evaluations
    classifier_window: dict[str, int] = dataclasses.field(default_factory=dict)  # TrainConfig.classifier_window
    fisher_fraction: dict[str, float] = dataclasses.field(default_factory=dict)  # TrainConfig.fisher_fraction
    shifts: dict[str, list[dict]] = dataclasses.field(default_factory=dict)  # task -> overrides of shifted evaluations


def _family(task: str) -> str:
    return "classic" if task.removesuffix("-po") in envs.CLASSIC_NAMES else "mjx"


def load_grid(path: Path = DEFAULT_GRID, section: str = "full") -> Grid:
    """The grid of `section` in the TOML file at `path`; ValueError naming what is wrong."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no grid file at {path}; pass --grid PATH (see experiments/table1.toml)")
    try:
        spec = tomllib.loads(path.read_text())[section]
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path} is not valid TOML: {err}") from None
    except KeyError:
        raise ValueError(f"{path} has no [{section}] grid") from None
    unknown = sorted(set(spec) - set(GRID_KEYS))
    if unknown:
        raise ValueError(f"[{section}] of {path} has unknown keys {', '.join(unknown)}; expected among "
                         f"{', '.join(GRID_KEYS)}")
    where = f"[{section}] of {path}"
    for key in ("tasks", "methods"):
        value = spec.get(key, [])
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            example = '["cartpole", "acrobot"]' if key == "tasks" else '["gail", "gail+simile"]'
            raise ValueError(f"{where}: {key!r} must be a non-empty list of names, such as {key} = {example}; "
                             f"got {value!r}")
    tasks, names = tuple(spec["tasks"]), tuple(spec["methods"])
    check(tasks, names)
    seeds = spec.get("seeds", 1)
    if isinstance(seeds, dict):
        families = sorted({_family(t) for t in tasks})
        if set(seeds) - {"classic", "mjx"} or set(families) - set(seeds):
            raise ValueError(f"{where}: 'seeds' as a table must have the keys {' and '.join(families)} (the task "
                             f"families of its tasks) among 'classic' and 'mjx'; got {', '.join(seeds) or 'none'}")
        per_task = {t: seeds[_family(t)] for t in tasks}
    else:
        per_task = dict.fromkeys(tasks, seeds)
    for t, n in per_task.items():
        if not checks.is_count(n):
            raise ValueError(f"{where}: seeds must be integers >= 1; got {n!r} for {t}")
    for key in OVERRIDES:
        valid = _fraction if key == "fisher_fraction" else _positive
        table = spec.get(key, {})
        if not isinstance(table, dict):
            raise ValueError(f"{where}: {key!r} must be a table of task = value, such as {key} = "
                             f"{{cartpole = {1 if valid is _positive else 0.1}}}; got {table!r}")
        try:
            check(tuple(table), ())
        except ValueError as err:
            raise ValueError(f"{where}, table {key!r}: {err}") from None
        for t, v in table.items():
            if not valid(v):
                raise ValueError(f"{where}: {key}.{t} must be {valid.__doc__}; got {v!r}")
    shifted = spec.get("shifted", {})
    if not isinstance(shifted, dict) or not all(isinstance(v, list) and all(isinstance(o, dict) for o in v)
                                                for v in shifted.values()):
        raise ValueError(f"{where}: 'shifted' must be a table of task = a list of override tables, such as "
                         f"shifted = {{ acrobot = [{{ link_mass_2 = 2.0 }}] }}; got {shifted!r}")
    shifts = {t: [dict(o) for o in shifted.get(t, [])] for t in tasks}
    for t, overrides in shifts.items():
        for o in overrides:
            envs.make(t, **o)  # ValueError naming the valid overrides, before anything runs
    grid = Grid(tasks, names, per_task, dict(spec.get("iterations", {})), dict(spec.get("num_envs", {})),
                dict(spec.get("eval_every", {})), dict(spec.get("classifier_window", {})),
                {t: float(f) for t, f in spec.get("fisher_fraction", {}).items()},
                {t: o for t, o in shifts.items() if o})
    _check_configs(grid, where)
    return grid


def _check_configs(grid: Grid, where: str) -> None:
    """ValueError, before any run starts, if a (task, method) of the grid would have an impossible
    TrainConfig (e.g. eval_every not dividing its iterations)."""
    for t in grid.tasks:
        for m in grid.methods:
            if m.startswith("bc"):
                continue
            try:
                train.validate_config(configs.config_for(t, m, None, None, **config_overrides(grid, t)))
            except ValueError as err:
                raise ValueError(f"{where}: {t} / {m}: {err}") from None


def config_overrides(grid: Grid, task: str) -> dict:
    """The TrainConfig overrides the grid sets for `task` (None where its table has no entry)."""
    return {field: getattr(grid, key).get(task) for key, field in OVERRIDES.items()}


def _positive(value) -> bool:
    """an integer >= 1"""
    return checks.is_count(value)


def _fraction(value) -> bool:
    """a number in (0, 1]"""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value <= 1


def check(tasks, names) -> None:
    """ValueError listing the valid names if a task or method is unknown."""
    for t in tasks:
        if t not in envs.NAMES + envs.PO_NAMES:
            raise ValueError(f"unknown task {t!r}; expected among {', '.join(envs.NAMES + envs.PO_NAMES)}")
    for m in names:
        if m not in methods.METHOD_NAMES:
            raise ValueError(f"unknown method {m!r}; expected among {', '.join(methods.METHOD_NAMES)}")


def select(grid: Grid, tasks=None, names=None, seeds: int | None = None) -> Grid:
    """The grid restricted to `tasks` and `names` (any listed ones, even outside the grid), seeds overridden."""
    tasks, names = tuple(tasks or grid.tasks), tuple(names or grid.methods)
    check(tasks, names)
    per_task = {t: seeds or grid.seeds.get(t, 1) for t in tasks}
    grid = dataclasses.replace(grid, tasks=tasks, methods=names, seeds=per_task)
    _check_configs(grid, "the selected grid")
    return grid


def _demos_file(task: str, demos_dir: Path | None) -> Path:
    if demos_dir is not None:
        path = Path(demos_dir) / f"{task}.npz"
        if not path.exists():
            raise FileNotFoundError(f"no demonstrations for {task!r} at {path}")
        return path
    return assets.demos_path(task)


@contextlib.contextmanager
def _locked(root: Path):
    """An exclusive lock on the folder `root` (flock), so that several `reproduce` processes, each with
    its own tasks or methods, can share one results folder; no lock where flock does not exist."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _open_results(root: Path) -> list[dict]:
    """The index of a results folder made by `reproduce`; a new folder starts an empty one."""
    index = root / "index.json"
    root.mkdir(parents=True, exist_ok=True)
    with _locked(root):
        if index.exists():
            return json.loads(index.read_text())["runs"]
        if any(root.iterdir()):
            raise FileExistsError(f"{root} is not empty and holds no index.json of a reproduce run; "
                                  f"choose another results folder")
        _write_index(root, [])  # so that a folder whose first run is interrupted can be resumed
    return []


def _record_run(root: Path, entry: dict) -> list[dict]:
    """Adds a finished run to the index on disk (read again under the lock, so runs that other
    processes finished meanwhile are kept) and returns the index's runs."""
    with _locked(root):
        runs = json.loads((root / "index.json").read_text())["runs"]
        runs = [r for r in runs if (r["task"], r["method"]) != (entry["task"], entry["method"])] + [entry]
        _write_index(root, runs)
    return runs


def _write_index(root: Path, runs: list[dict]) -> None:
    tmp = root / "index.json.tmp"
    tmp.write_text(json.dumps({"runs": runs}, indent=2))
    tmp.replace(root / "index.json")
    fields = ["task", "method", "seeds", "return_mean", "return_std_over_seeds", "normalized_mean",
              "normalized_std", "iterations_to_90_mean", "seconds_per_iteration", "wall_seconds", "path"]
    with open(root / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in runs:
            s = r["summary"]
            reached_mean, _ = report.mean_reached(s.get("convergence", {}).get("iterations_to_90", []))
            norm = s.get("normalized_score", {})
            writer.writerow({"task": r["task"], "method": r["method"], "seeds": r["seeds"],
                             "return_mean": s["final_return"]["mean"],
                             "return_std_over_seeds": s["final_return"]["std"],
                             "normalized_mean": norm.get("mean", ""), "normalized_std": norm.get("std", ""),
                             "iterations_to_90_mean": "" if reached_mean is None else reached_mean,
                             "seconds_per_iteration": s.get("seconds_per_iteration", ""),
                             "wall_seconds": s["wall_seconds"], "path": r["path"]})


OutOfTime = runner.OutOfTime


def _task_backend(task: str, backend: str | None) -> str | None:
    """The physics backend a MuJoCo task runs with (`envs.DEFAULT_BACKEND` for None); None for a classic task."""
    if _family(task) == "classic":
        return None
    return envs.DEFAULT_BACKEND if backend is None else backend


def _run_request(grid: Grid, task: str, seed: int, demos_file: Path, backend: str | None = None) -> dict:
    """What the index records of a run, for a later call to compare with what it asks for."""
    overrides = {key: getattr(grid, key)[task] for key in OVERRIDES if task in getattr(grid, key)}
    request = {"seeds": grid.seeds[task], "seed": seed, "demos_sha256": checkpoint.file_sha256(demos_file),
               "overrides": overrides}
    task_backend = _task_backend(task, backend)
    if task_backend is not None:
        request["backend"] = task_backend
    return request


def _check_finished(run: dict, root: Path, request: dict) -> None:
    """ValueError if a run finished in `root` differs from what this call asks for (its seeds, seed,
    demonstrations or the grid's overrides), so that it is not silently kept in place of the asked one.
    Index entries from before the seed and overrides were recorded are compared on what they hold."""
    run = dict(run)
    if "backend" in request:  # a MuJoCo run indexed before the backend was recorded ran on the default
        run.setdefault("backend", envs.DEFAULT_BACKEND)
    differ = [f"{key} {run[key]!r} there, {request[key]!r} asked" for key in request
              if key in run and run[key] != request[key]]
    if differ:
        raise ValueError(f"{run['task']} / {run['method']} has finished in {root} with other settings "
                         f"({'; '.join(differ)}); choose another results folder, or ask for what it holds")


def reproduce(grid: Grid, root: Path, demos_dir: Path | None = None, seed: int = 0, log=print,
              max_seconds: float | None = None, checkpoint_envs: bool = True,
              backend: str | None = None) -> list[dict]:
    """Runs every (task, method) of `grid` not yet finished in `root`; returns the index's runs.

    `max_seconds`: a budget for this call. A GAIL or IRL run still going when it is spent stops after
    its current evaluation block (checkpointed, not in the index); no run starts once it is spent;
    BC runs, one program each, are not cut. Raises `OutOfTime` naming where it stopped.
    `checkpoint_envs=False`: checkpoints without the env states (`runner.run_training`), small enough
    to move between machines; a run must go on with the setting it started with.
    `backend`: the physics of the MuJoCo tasks (`envs.make`; None: `envs.DEFAULT_BACKEND`); classic tasks
    have none and ignore it. The index records it, and a run finished or checkpointed with another is
    refused, not mixed.
    """
    envs.check_backend(backend)
    if max_seconds is not None and not max_seconds > 0:
        raise ValueError(f"max_seconds must be > 0, got {max_seconds}")
    deadline = None if max_seconds is None else time.time() + max_seconds
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"results folder {root} is a file, not a folder; choose another --out")
    demos_files = {t: _demos_file(t, demos_dir) for t in grid.tasks}  # fail before any run starts
    requests = {t: _run_request(grid, t, seed, demos_files[t], backend) for t in grid.tasks}
    runs = _open_results(root)
    done = {(r["task"], r["method"]) for r in runs}
    for r in runs:  # a finished run is skipped only if it is the run this call asks for
        if r["task"] in grid.tasks and r["method"] in grid.methods:
            _check_finished(r, root, requests[r["task"]])
    for task in grid.tasks:
        todo = [m for m in grid.methods if (task, m) not in done]
        if not todo:
            continue
        env = envs.make(task, backend=_task_backend(task, backend))
        demos = data.load_demos(demos_files[task], task=env)
        for method in todo:
            if deadline is not None and time.time() >= deadline:
                raise OutOfTime(f"the budget of {max_seconds:g} s was spent before {task} / {method} started; "
                                f"run the same command again to go on")
            out = root / task / method
            out.mkdir(parents=True, exist_ok=True)
            seeds = grid.seeds[task]
            log(f"{task} / {method}: {seeds} seeds")
            t0 = time.time()
            if method.startswith("bc"):
                summary = runner.train_bc(task, env, demos, seeds, out, simile=method == "bc+simile", seed=seed,
                                          log=log)
            else:  # checkpointed after every evaluation block: an interrupted run resumes from its last one
                checkpoints = out / "checkpoints"
                summary = runner.train_imitation(task, method, env, demos, seeds, out, seed=seed, log=log,
                                                 checkpoint_dir=checkpoints,
                                                 resume=bool(checkpoint.steps_in(checkpoints)),
                                                 **config_overrides(grid, task),
                                                 shifts=grid.shifts.get(task, ()),
                                                 max_seconds=None if deadline is None else deadline - time.time(),
                                                 checkpoint_envs=checkpoint_envs)
                if not summary.get("finished", True):
                    raise OutOfTime(f"the budget of {max_seconds:g} s ran out in {task} / {method} at iteration "
                                    f"{summary['iterations_done']}/{summary['iterations_planned']} (checkpointed); "
                                    f"run the same command again to go on")
            runs = _record_run(root, {"task": task, "method": method, "path": f"{task}/{method}",
                                      "demos": str(demos_files[task]),
                                      **requests[task],
                                      "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                      "elapsed_seconds": time.time() - t0, "summary": summary})
    return runs
