"""`simile-jax reproduce` and `report`: the grid file, resuming a results folder, the report's tables."""

import dataclasses
import json
import re
import shutil
import time

import numpy as np
import pytest

from simile_jax import assets, checkpoint, cli, configs, policy_io, reproduce, runner
from simile_jax import report as report_mod


@pytest.mark.parametrize("section", reproduce.SECTIONS)
def test_shipped_grid_sections_load(section):
    grid = reproduce.load_grid(reproduce.DEFAULT_GRID, section)
    assert grid.tasks and grid.methods and set(grid.seeds) == set(grid.tasks)
    if section == "full":
        assert grid.seeds["cartpole"] == 5 and grid.seeds["hopper"] == 3
        assert set(grid.methods) == {"bc", "irl", "irl+simile", "gail", "gail+simile"}
        assert grid.fisher_fraction == {t: 0.1 for t in ("ant", "halfcheetah", "hopper", "humanoid", "walker2d")}
        assert grid.num_envs == {t: 1024 for t in ("ant", "halfcheetah", "hopper", "humanoid", "walker2d")}


@pytest.mark.parametrize("text, message", [
    ("[full]\ntasks = ['cartpole']\nmethods = ['gail']\n", "no [quick] grid"),
    ("[quick]\ntasks = ['nosuch']\nmethods = ['gail']\n", "unknown task 'nosuch'"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gial']\n", "unknown method 'gial'"),
    ("[quick]\ntasks = []\nmethods = ['gail']\n", "non-empty"),
    ("[quick\n", "not valid TOML"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nnum_env = { cartpole = 8 }\n", "unknown keys num_env"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nshifted = { cartpole = [{ nosuch = 1.0 }] }\n", "nosuch"),
    ("[quick]\ntasks = 'cartpole'\nmethods = ['gail']\n", "'tasks' must be a non-empty list"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nseeds = 0\n", "seeds must be integers >= 1"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nseeds = 2.5\n", "seeds must be integers >= 1"),
    ("[quick]\ntasks = ['cartpole', 'hopper']\nmethods = ['gail']\nseeds = { classic = 1 }\n", "classic and mjx"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nseeds = { classic = 1, mujoco = 3 }\n", "classic"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\niterations = { cartpol = 5 }\n",
     "table 'iterations': unknown task 'cartpol'"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\niterations = { cartpole = -1 }\n",
     "iterations.cartpole must be an integer >= 1"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nfisher_fraction = { cartpole = 2 }\n",
     "fisher_fraction.cartpole must be a number in (0, 1]"),
    ("[quick]\ntasks = ['cartpole']\nmethods = ['gail']\nnum_envs = 8\n", "'num_envs' must be a table"),
])
def test_bad_grids_are_refused(tmp_path, text, message):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(message)):
        reproduce.load_grid(path, "quick")


def test_episode_std_pools_seeds():
    rng = np.random.default_rng(0)
    episodes = rng.normal(size=(3, 16)) + np.arange(3)[:, None]  # 3 seeds x 16 episodes
    summary = {"final_return": {"values": episodes.mean(axis=1).tolist()},
               "final_return_episode_std": episodes.std(axis=1).tolist()}
    assert report_mod.episode_std(summary) == pytest.approx(episodes.std(), rel=1e-9)


GRID = """
[tiny]
tasks = ["cartpole"]
methods = ["gail"]
seeds = 2
iterations = { cartpole = 10 }
num_envs = { cartpole = 8 }
eval_every = { cartpole = 5 }
classifier_window = { cartpole = 25 }
fisher_fraction = { cartpole = 0.5 }
shifted = { cartpole = [{ masspole = 0.5 }] }
"""


def test_reproduce_resumes_and_reports(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(GRID)
    grid = reproduce.load_grid(path, "tiny")
    root = tmp_path / "results"
    lines = []
    runs = reproduce.reproduce(grid, root, log=lines.append)
    assert [(r["task"], r["method"], r["seeds"]) for r in runs] == [("cartpole", "gail", 2)]
    index = json.loads((root / "index.json").read_text())["runs"][0]
    assert index["summary"]["config"]["num_envs"] == 8 and index["summary"]["config"]["num_iterations"] == 10
    assert index["summary"]["config"]["eval_every"] == 5 and index["summary"]["config"]["classifier_window"] == 25
    assert index["summary"]["config"]["fisher_fraction"] == 0.5
    assert {"jax", "commit"} <= set(index["summary"]["environment"])
    assert (root / "cartpole" / "gail" / "eval_curve.csv").exists()
    assert (root / "results.csv").read_text().splitlines()[1].startswith("cartpole,gail,2,")
    shifted = index["summary"]["shifted"]["masspole=0.5"]
    assert shifted["overrides"] == {"masspole": 0.5} and len(shifted["return"]["values"]) == 2
    assert shifted["expert_score"] > 100  # the shipped expert still balances a heavier pole
    for i in range(2):  # each seed's final policy, ready for `simile-jax eval --policy`
        _, _, _, meta = policy_io.load_policy(root / "cartpole" / "gail" / "policies" / f"seed_{i}", task="cartpole")
        assert meta["trained_by"] == "gail" and meta["seed_index"] == i

    before = (root / "index.json").read_text()
    lines.clear()
    reproduce.reproduce(grid, root, log=lines.append)  # finished runs are skipped
    assert lines == [] and (root / "index.json").read_text() == before
    assert index["seeds"] == 2 and index["seed"] == 0 and len(index["demos_sha256"]) == 64
    assert index["overrides"] == {"iterations": 10, "num_envs": 8, "eval_every": 5, "classifier_window": 25,
                                  "fisher_fraction": 0.5}
    # but not in place of a run asked with other settings: refused, nothing run or written
    for asked, message in ((dict(grid=reproduce.select(grid, seeds=3)), "seeds 2 there, 3 asked"),
                           (dict(grid=grid, seed=1), "seed 0 there, 1 asked"),
                           (dict(grid=dataclasses.replace(grid, num_envs={"cartpole": 16})), "overrides")):
        with pytest.raises(ValueError, match=f"cartpole / gail has finished in .* with other settings.*{message}"):
            reproduce.reproduce(asked.pop("grid"), root, log=lines.append, **asked)
    assert lines == [] and (root / "index.json").read_text() == before

    out = report_mod.write_report(root)
    text = out.read_text()
    assert re.search(r"\| gail \| -?[0-9.]+ \+- [0-9.]+ / 200\.00 \+- 0\.00 \|", text)  # ours beside the paper's
    assert "177.19 +- 52.83" in text  # the paper's BC row, which we did not run
    assert (root / "figures" / "curve_cartpole.png").stat().st_size > 0
    assert "## Hidden information" in text and "| cartpole | masspole=0.5 | gail |" in text
    assert re.search(r"\| cartpole \| 1 \| 2 \| [0-9.]+ min \| cpu:", text)  # the compute time


def test_compute_time_sums_every_call_of_every_run():
    cpu = {"environment": {"device": "cpu:cpu"}}
    call = lambda seconds, device: {"from_iteration": 0, "to_iteration": 5, "seconds": seconds, "device": device}
    results = {("cartpole", "gail"): {"seeds": 5, "calls": [call(600.0, "cpu:cpu")]},
               ("cartpole", "bc"): {"seeds": 5, "wall_seconds": 300.0, **cpu},  # no calls: its wall_seconds
               ("hopper", "gail"): {"seeds": 3, "calls": [call(3600.0, "gpu:H100"), call(1800.0, "gpu:H200")]},
               ("hopper-po", "gail"): {"seeds": 3, "calls": [call(360.0, "gpu:H100")]}}
    assert report_mod.compute_table(results).splitlines()[2:] == [
        "| cartpole | 2 | 5 | 15.0 min | cpu:cpu |",
        "| hopper | 1 | 3 | 1.50 h | gpu:H100, gpu:H200 |",
        "| hopper-po | 1 | 3 | 6.0 min | gpu:H100 |",
        "| **classic control** | | | **15.0 min** | cpu:cpu |",
        "| **MuJoCo** | | | **1.60 h** | gpu:H100, gpu:H200 |"]


def test_interrupted_run_resumes_from_its_checkpoint(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(GRID.replace("shifted = { cartpole = [{ masspole = 0.5 }] }\n", ""))
    grid = reproduce.load_grid(path, "tiny")
    root = tmp_path / "results"
    whole = reproduce.reproduce(grid, root, log=lambda _: None)[0]["summary"]
    checkpoints = root / "cartpole" / "gail" / "checkpoints"
    assert checkpoint.steps_in(checkpoints) == [5, 10]
    # as if killed during the second evaluation block: its checkpoint and the index entry are missing
    shutil.rmtree(checkpoints / "10")
    (root / "index.json").write_text(json.dumps({"runs": []}))
    lines = []
    resumed = reproduce.reproduce(grid, root, log=lines.append)[0]["summary"]
    assert any("resuming from iteration 5/10" in line for line in lines)
    assert resumed["final_return"]["values"] == whole["final_return"]["values"]


def test_a_run_finished_by_another_process_meanwhile_stays_in_the_index(tmp_path):
    """Two `reproduce` processes on one folder, other methods each: the index written when this one's
    run ends keeps the entry the other wrote after this one had read the index."""
    path = tmp_path / "grid.toml"
    path.write_text(GRID.replace("shifted = { cartpole = [{ masspole = 0.5 }] }\n", ""))
    root = tmp_path / "results"
    other = {"task": "cartpole", "method": "irl", "seeds": 2, "path": "cartpole/irl",
             "summary": {"final_return": {"mean": 1.0, "std": 0.0}, "wall_seconds": 1.0}}
    lines = []

    def log(line):  # the first line comes after this process read the (empty) index
        if not lines:
            reproduce._record_run(root, other)
        lines.append(line)

    runs = reproduce.reproduce(reproduce.load_grid(path, "tiny"), root, log=log)
    assert [(r["task"], r["method"]) for r in runs] == [("cartpole", "irl"), ("cartpole", "gail")]
    on_disk = json.loads((root / "index.json").read_text())["runs"]
    assert [r["method"] for r in on_disk] == ["irl", "gail"]
    assert [row.split(",")[1] for row in (root / "results.csv").read_text().splitlines()[1:]] == ["irl", "gail"]


class _FastClock:
    """`time` for the training loop, whose every reading is an hour after the last."""

    def __init__(self):
        self.now = 0.0

    def time(self):
        self.now += 3600.0
        return self.now

    def __getattr__(self, name):
        return getattr(time, name)


def test_time_budget_stops_after_a_block_and_the_same_command_goes_on(tmp_path, capsys, monkeypatch):
    """`reproduce --max-seconds`: with the training loop's clock running fast, the first block passes
    a 60 s budget, so the run stops at iteration 5 of 10 with status 75, checkpointed and not in the
    index; the same command without the budget resumes it; a spent budget starts no run."""
    path = tmp_path / "grid.toml"
    path.write_text(GRID.replace("shifted = { cartpole = [{ masspole = 0.5 }] }\n", ""))
    root = tmp_path / "results"
    argv = ["reproduce", "--grid", str(path), "--section", "tiny", "--out", str(root)]
    with monkeypatch.context() as patch:
        patch.setattr(runner, "time", _FastClock())
        assert cli.main(argv + ["--max-seconds", "60"]) == cli.EXIT_UNFINISHED
    out = capsys.readouterr().out
    assert "ran out in cartpole / gail at iteration 5/10" in out and "run the same command again" in out
    assert json.loads((root / "index.json").read_text())["runs"] == []
    assert checkpoint.steps_in(root / "cartpole" / "gail" / "checkpoints") == [5]
    assert not (root / "cartpole" / "gail" / "evaluation.json").exists()
    assert cli.main(argv) == 0
    assert "resuming from iteration 5/10" in capsys.readouterr().out
    assert [r["method"] for r in json.loads((root / "index.json").read_text())["runs"]] == ["gail"]
    with pytest.raises(reproduce.OutOfTime, match="spent before cartpole / gail started"):
        reproduce.reproduce(reproduce.load_grid(path, "tiny"), tmp_path / "other", log=lambda _: None,
                            max_seconds=1e-9)


def test_confidence_interval_by_hand():
    # mean 3, sample std sqrt(2.5), t(0.975, 4 dof) = 2.776445: half-width 2.776445 * sqrt(2.5 / 5)
    mean, half = report_mod.confidence_interval([1, 2, 3, 4, 5])
    assert mean == 3.0 and half == pytest.approx(2.776445 * np.sqrt(0.5), rel=1e-6)
    assert report_mod.confidence_interval([7.0]) == (7.0, 0.0)


def test_foreign_folder_is_refused(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert cli.main(["reproduce", "--quick", "--tasks", "cartpole", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "index.json" in err[0]
    assert (tmp_path / "mine.txt").read_text() == "keep me"


@pytest.mark.parametrize("argv, message", [
    (["reproduce", "--tasks", "nosuch"], "unknown task 'nosuch'"),
    (["reproduce", "--methods", "gial"], "unknown method 'gial'"),
    (["reproduce", "--section", "nosuch"], "no [nosuch] grid"),
    (["report", "/nonexistent/results"], "no results folder at /nonexistent/results"),
])
def test_user_errors_are_one_line(argv, message, capsys, tmp_path):
    assert cli.main(argv + (["--out", str(tmp_path / "r")] if argv[0] == "reproduce" else [])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_ablation_table_has_a_row_per_part_and_refuses_a_grid_without_one():
    def run(*values):
        return {"final_return": {"values": list(values)}, "expert_score": 100.0, "random_score": 0.0}

    results = {("cartpole", "gail"): run(90.0, 100.0), ("cartpole", "gail+simile-unweighted"): run(50.0, 70.0),
               ("cartpole", "gail+simile"): run(20.0, 40.0)}
    table = report_mod.ablation_table(results)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines()[2:]}
    assert list(rows) == list(report_mod.ABLATIONS["gail"] + report_mod.ABLATIONS["irl"])
    assert "0.950 +- 0.050" in rows["gail"] and "0.600 +- 0.100" in rows["gail+simile-unweighted"]
    assert rows["gail+lstm-policy"].endswith("| - |")
    # the Table 1 methods alone are no ablation
    assert report_mod.ablation_table({k: v for k, v in results.items() if k[1] != "gail+simile-unweighted"}) is None
    # and every ablation is a method the grid and `train` know
    from simile_jax import methods
    for family in report_mod.ABLATIONS.values():
        assert set(family) <= set(methods.METHOD_NAMES)
    assert methods.method_switches("irl+simile-unweighted")["fusion_reward"] == "uniform"


def test_method_switches_names_only_the_methods_it_knows():
    from simile_jax import methods

    assert methods.method_switches("rl+lstm")["policy"] == "lstm"
    for name, said in (("gial", "unknown method 'gial'"), ("bc", "method 'bc' has no TrainConfig switches")):
        with pytest.raises(ValueError, match=said) as raised:
            methods.method_switches(name)
        expected = str(raised.value).split("expected one of ")[1].split(", ")
        assert expected == list(methods.SWITCHED_METHOD_NAMES) and "bc" not in expected and "rl" in expected


def test_finished_runs_recorded_before_the_settings_were_compared_are_kept():
    """An index entry from before 2026-12-18 holds seeds but no seed, demos hash or overrides: only
    its seeds are compared."""
    old = {"task": "cartpole", "method": "gail", "seeds": 5, "demos": "/elsewhere/cartpole.npz"}
    asked = {"seeds": 5, "seed": 0, "demos_sha256": "0" * 64, "overrides": {"iterations": 150}}
    reproduce._check_finished(old, "results", asked)
    with pytest.raises(ValueError, match="seeds 5 there, 3 asked"):
        reproduce._check_finished(old, "results", {**asked, "seeds": 3})


def test_a_run_resumed_after_it_finished_times_no_iteration():
    config = configs.config_for("cartpole", "gail", None, None)
    assert runner._steady_seconds_per_iteration([], config) is None
    assert runner._steady_seconds_per_iteration([9.0, 2.0, 4.0], config) == pytest.approx(3.0 / config.eval_every)
    summary = {"convergence": {"iterations_to_90": [10, -1]}, "seconds_per_iteration": None}
    assert "| cartpole | gail | 10 (1/2) | - |" in report_mod.efficiency_table({("cartpole", "gail"): summary})


def test_backend_reaches_the_mujoco_tasks_and_a_run_of_another_backend_is_refused(tmp_path, monkeypatch):
    """`reproduce --backend mujoco`: the MuJoCo task's env (and its shifted evaluations) get the C
    library, the classic task none; the index records it; a finished MuJoCo run of another backend,
    or one indexed before the backend was recorded (the default, mjx), is refused, not kept."""
    from simile_jax import envs

    seen = {}

    def fake_train(task, method, env, demos, seeds, out, **kw):
        seen[task] = envs.backend_of(env)
        return {"task": task, "method": method, "seeds": seeds, "final_return": {"mean": 1.0, "std": 0.0},
                "wall_seconds": 1.0}

    monkeypatch.setattr(runner, "train_imitation", fake_train)
    path = tmp_path / "grid.toml"
    path.write_text("[g]\ntasks = ['cartpole', 'hopper']\nmethods = ['gail']\nseeds = { classic = 1, mjx = 1 }\n")
    grid = reproduce.load_grid(path, "g")
    root = tmp_path / "results"
    assert cli.main(["reproduce", "--grid", str(path), "--section", "g", "--out", str(root),
                     "--backend", "mujoco"]) == 0
    assert seen == {"cartpole": None, "hopper": "mujoco"}
    index = {r["task"]: r for r in json.loads((root / "index.json").read_text())["runs"]}
    assert index["hopper"]["backend"] == "mujoco" and "backend" not in index["cartpole"]
    with pytest.raises(ValueError, match="backend 'mujoco' there, 'mjx' asked"):
        reproduce.reproduce(grid, root, log=lambda _: None)
    old = {k: v for k, v in index["hopper"].items() if k != "backend"}  # an entry of before 2026-12-25
    reproduce._check_finished(old, root, reproduce._run_request(grid, "hopper", 0, assets.demos_path("hopper")))
    with pytest.raises(ValueError, match="backend 'mjx' there, 'mujoco' asked"):
        reproduce._check_finished(old, root, reproduce._run_request(grid, "hopper", 0, assets.demos_path("hopper"),
                                                                    "mujoco"))
    with pytest.raises(ValueError, match="unknown backend 'c'"):
        reproduce.reproduce(grid, tmp_path / "other", backend="c")
    assert cli.main(["reproduce", "--grid", str(path), "--section", "g", "--out", str(tmp_path / "other"),
                     "--backend", "c"]) == 2
    assert not (tmp_path / "other").exists()
