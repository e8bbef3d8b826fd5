"""Checkpoints and resume (checkpoint.py, runner.run_training, `--resume`), numerical guards, determinism.

Three groups:
- unit tests of `checkpoint.Checkpoints` on a small fake state (no training): round trip, damaged
  steps (flipped byte, truncated or missing file, unlisted file, missing / truncated / non-JSON
  manifest), all damaged, another run's checkpoints, an unfinished orbax write, quarantine;
- the numerical guards: NaN observations counted in the metrics and rejected by TRPO (one jitted
  iteration), and the host's stop on a non-finite state;
- `simile-jax train` in subprocesses: killed with SIGKILL three times and resumed, equal bitwise to
  an uninterrupted run (so runs of one seed are deterministic across processes), another seed
  differs; a run diverging to NaN stops with one line and keeps its last good checkpoint. The
  subprocesses and this process share the session's XLA compilation cache (conftest.py), so only the
  first subprocess compiles.
"""

import csv
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import assets, checkpoint, cli, data, envs, runner, train

# ---------------------------------------------------------------------------------------------
# Unit tests on a fake state.
# ---------------------------------------------------------------------------------------------

CONFIG = {"method": "gail", "num_envs": 8, "max_kl": 0.01}


def fake_state(step):
    """A vmapped-looking state [S=2]: floats, a typed key, a zero-size carry and an int counter."""
    return {"params": {"w": jnp.arange(12.0).reshape(2, 6) * step, "b": jnp.full((2, 3), -step, jnp.float32)},
            "key": jax.random.split(jax.random.key(step), 2), "carry": jnp.zeros((2, 8, 0)),
            "iteration": jnp.full((2,), step, jnp.int32)}


def fake_metrics(step):
    return {"train": {"trpo/kl": np.full((2, step), 0.5 * step, np.float32)},
            "eval": {"eval/return_mean": np.full((2, step), np.nan), "eval/iteration": np.ones((2, step), np.int32)}}


def raw(x):
    """Bytes of a leaf, typed keys as their key data."""
    x = jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    x = np.asarray(x)
    return x.dtype.str, x.shape, x.tobytes()


def assert_trees_bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert raw(x) == raw(y)


@pytest.fixture
def saved(tmp_path):
    """Steps 1, 2, 3 of a fake run."""
    with checkpoint.Checkpoints(tmp_path / "ck", max_to_keep=3) as ck:
        for step in (1, 2, 3):
            ck.save(step, fake_state(step), fake_metrics(step), CONFIG)
    return tmp_path / "ck"


def restore(directory, config=CONFIG):
    with checkpoint.Checkpoints(directory, max_to_keep=3) as ck:
        return ck.restore(fake_state(0), config)


def test_round_trip_is_bitwise(saved):
    assert checkpoint.steps_in(saved) == [1, 2, 3]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        step, state, metrics, config = restore(saved)
    assert step == 3 and config == CONFIG
    assert_trees_bitwise_equal(state, fake_state(3))
    assert jax.random.key_impl(state["key"]) == jax.random.key_impl(fake_state(0)["key"])
    assert_trees_bitwise_equal(metrics, fake_metrics(3))


def test_keeps_the_last_max_to_keep(tmp_path):
    with checkpoint.Checkpoints(tmp_path, max_to_keep=2) as ck:
        for step in (1, 2, 3):
            ck.save(step, fake_state(step), fake_metrics(step), CONFIG)
        assert ck.steps() == [2, 3]


def largest_file(step_dir):
    return max((p for p in step_dir.rglob("*") if p.is_file() and p.name != checkpoint.MANIFEST),
               key=lambda p: p.stat().st_size)


def flip_byte(step_dir):
    path = largest_file(step_dir)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    return path.name


def truncate_file(step_dir):
    path = largest_file(step_dir)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path.name


def delete_file(step_dir):
    path = largest_file(step_dir)
    path.unlink()
    return path.name


def add_file(step_dir):
    (step_dir / "state" / "stray").write_bytes(b"\0" * 8)
    return "stray"


def delete_manifest(step_dir):
    (step_dir / checkpoint.MANIFEST).unlink()
    return checkpoint.MANIFEST


def truncate_manifest(step_dir):
    path = step_dir / checkpoint.MANIFEST
    path.write_bytes(path.read_bytes()[:40])
    return checkpoint.MANIFEST


def empty_manifest(step_dir):
    (step_dir / checkpoint.MANIFEST).write_text('{"files": {}}')
    return checkpoint.MANIFEST


DAMAGES = [flip_byte, truncate_file, delete_file, add_file, delete_manifest, truncate_manifest, empty_manifest]


@pytest.mark.parametrize("damage", DAMAGES, ids=lambda f: f.__name__)
def test_damaged_latest_step_falls_back_with_a_warning(saved, damage):
    name = damage(saved / "3")
    with pytest.warns(checkpoint.CheckpointWarning) as caught:
        step, state, metrics, _ = restore(saved)
    assert step == 2
    assert_trees_bitwise_equal(state, fake_state(2))
    assert_trees_bitwise_equal(metrics, fake_metrics(2))
    (message,) = [str(w.message) for w in caught]
    assert "step 3" in message and name in message, message
    assert checkpoint.verify(saved / "2") is None


def test_all_steps_damaged_is_a_clear_error(saved):
    for step, damage in zip((1, 2, 3), (flip_byte, delete_manifest, truncate_manifest), strict=True):
        damage(saved / str(step))
    with pytest.warns(checkpoint.CheckpointWarning) as caught, \
            pytest.raises(checkpoint.CheckpointError, match="no intact checkpoint") as info:
        restore(saved)
    assert len(caught) == 3
    for step in (1, 2, 3):
        assert f"step {step}:" in str(info.value)


def test_an_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint to restore"):
        restore(tmp_path / "none")


def test_checkpoints_of_another_run_are_refused(saved):
    with pytest.raises(checkpoint.CheckpointError, match="another run.*num_envs: 8 there, 16 here") as info:
        restore(saved, dict(CONFIG, num_envs=16))
    assert info.value.differences == {"num_envs": (8, 16)}
    with checkpoint.Checkpoints(saved) as ck, pytest.raises(checkpoint.CheckpointError, match="structure"):
        ck.restore({"params": fake_state(0)["params"]}, CONFIG)


def test_a_setting_added_later_matches_at_its_default(saved):
    """A checkpoint written before a config key existed resumes where this run holds the key's
    default, and is refused where it holds anything else."""
    newer = dict(CONFIG, init_log_std=0.0)
    with checkpoint.Checkpoints(saved) as ck:
        step, _, _, _ = ck.restore(fake_state(0), newer, defaults={"init_log_std": 0.0, "num_envs": 100})
        assert step == 3
        with pytest.raises(checkpoint.CheckpointError, match="init_log_std: 0.0 there, -1.0 here"):
            ck.restore(fake_state(0), dict(newer, init_log_std=-1.0), defaults={"init_log_std": 0.0})
        with pytest.raises(checkpoint.CheckpointError, match="init_log_std: None there, 0.0 here"):
            ck.restore(fake_state(0), newer)  # without defaults: exact match only


def test_an_unfinished_orbax_write_is_ignored(saved):
    """orbax writes a step into a temporary folder and renames it when done: a kill before leaves that."""
    partial = saved / "4.orbax-checkpoint-tmp"
    (partial / "state").mkdir(parents=True)
    (partial / "state" / "_METADATA").write_text("{")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert restore(saved)[0] == 3


def test_quarantine_lets_a_resumed_run_save_the_step_again(saved):
    flip_byte(saved / "3")
    with checkpoint.Checkpoints(saved, max_to_keep=3) as ck:
        with pytest.warns(checkpoint.CheckpointWarning):
            assert ck.restore(fake_state(0), CONFIG)[0] == 2
        assert ck.quarantine(2) == [saved / "3.damaged"]
        assert ck.steps() == [1, 2]
        ck.save(3, fake_state(30), fake_metrics(3), CONFIG)
        step, state, _, _ = ck.restore(fake_state(0), CONFIG)
    assert step == 3
    assert_trees_bitwise_equal(state, fake_state(30))
    assert (saved / "3.damaged").is_dir()  # kept, not deleted


# ---------------------------------------------------------------------------------------------
# Numerical guards.
# ---------------------------------------------------------------------------------------------


class NaNObservations:
    """`env` whose every step returns NaN observations (NaN injection)."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, state, action):
        state = self.env.step(state, action)
        return state.replace(obs=state.obs * jnp.nan, final_obs=state.final_obs * jnp.nan)


def small_config(**changes):
    base = dict(method="gail", num_envs=8, rollout_length=10, num_iterations=3, eval_every=3, eval_episodes=2,
                hidden_size=16, value_epochs=1, value_minibatches=2)
    base.update(changes)
    return train.TrainConfig(**base)


def test_nan_observations_are_counted_and_trpo_rejects_the_step():
    env = NaNObservations(envs.make("cartpole", episode_length=30))
    demos = data.load_demos(assets.demos_path("cartpole"))
    trainer = train.make_trainer(small_config(), env)
    state = jax.jit(trainer.init)(jax.random.key(0))
    new_state, metrics = jax.jit(trainer.iteration)(state, train.expert_data(demos, env))
    metrics = jax.device_get(metrics)
    steps, envs_, obs_size = 10, 8, env.observation_size
    assert metrics["guard/nonfinite_obs"] == (steps - 1) * envs_ * obs_size  # all but the reset observations
    assert metrics["guard/nonfinite_classifier"] > 0
    assert metrics["guard/nonfinite_reward"] > 0
    assert metrics["guard/nonfinite_grad"] >= 1  # TRPO's gradient
    assert metrics["guard/nonfinite_state"] > 0
    assert metrics["trpo/accepted"] == 0 and metrics["trpo/nonfinite"] == 1
    assert_trees_bitwise_equal(new_state.policy_params, state.policy_params)  # the step was rejected


def test_host_stops_on_a_nonfinite_state():
    good = {"guard/nonfinite_state": np.zeros((2, 3)), "guard/nonfinite_obs": np.zeros((2, 3))}
    runner._check_finite({"train": good}, 4, Path("out/checkpoints"), 3)
    bad = {k: v.copy() for k, v in good.items()}
    bad["guard/nonfinite_state"][1, 1:] = 7
    bad["guard/nonfinite_obs"][1, 1] = 80
    with pytest.raises(runner.NonFiniteError) as info:
        runner._check_finite({"train": bad}, 4, Path("out/checkpoints"), 3)
    message = str(info.value)
    for fragment in ("iteration 5", "seed 1", "obs 80", "state 7", "without saving",
                     "last good checkpoint is iteration 3"):
        assert fragment in message, (fragment, message)


# ---------------------------------------------------------------------------------------------
# Subprocesses: kills, resume, determinism, divergence.
# ---------------------------------------------------------------------------------------------

CHILD = Path(__file__).parent / "checkpoint_child.py"
ITERATIONS = 6
TINY = ["train", "--env", "cartpole", "--method", "gail", "--demos", str(assets.demos_path("cartpole")),
        "--iterations", str(ITERATIONS), "--eval-every", "1", "--num-envs", "8", "--rollout-length", "10",
        "--hidden-size", "16", "--eval-episodes", "2", "--seeds", "2"]
TIMEOUT = 240
_runs = itertools.count()


def start(out, *extra, stall=None):
    """`simile-jax TINY --out out extra` in a child process; its compilation cache is the session's
    (`JAX_COMPILATION_CACHE_DIR`, set by conftest.py), so it loads what another process compiled."""
    assert os.environ.get("JAX_COMPILATION_CACHE_DIR"), "conftest.py sets the session's compilation cache"
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    env.pop("SIMILE_JAX_TEST_STALL_STEP", None)
    if stall is not None:
        env["SIMILE_JAX_TEST_STALL_STEP"] = str(stall)
    stderr = open(Path(out).parent / f"stderr{next(_runs)}.txt", "w")
    proc = subprocess.Popen([sys.executable, str(CHILD), *TINY, "--out", str(out), *extra], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=stderr)
    proc.stderr_path = stderr.name
    watchdog = threading.Timer(TIMEOUT, proc.kill)
    watchdog.start()
    proc.watchdog = watchdog
    return proc


def finish(proc):
    """Waits for the child; returns its stdout (what is left of it) and stderr."""
    out = proc.stdout.read()
    proc.wait()
    proc.watchdog.cancel()
    return out, Path(proc.stderr_path).read_text()


def kill_at(proc, fragment, until=None):
    """Reads the child's stdout until a line holds `fragment`, then (once `until()` holds, polled every
    0.2 ms) SIGKILLs it; returns (stdout, stderr)."""
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if fragment in line:
            deadline = time.monotonic() + 30
            while until is not None and not until() and time.monotonic() < deadline:
                time.sleep(0.0002)
            os.kill(proc.pid, signal.SIGKILL)
            break
    out, err = finish(proc)
    assert proc.returncode == -signal.SIGKILL, f"never saw {fragment!r}:\n{''.join(lines)}{out}\n{err}"
    return "".join(lines), err


def orbax_writing(directory):
    """Whether orbax is writing a step: its temporary folder `N.orbax-checkpoint-tmp-*` exists."""
    return lambda: directory.is_dir() and any(".orbax-checkpoint-tmp" in p.name for p in directory.iterdir())


def run_to_end(out, *extra):
    proc = start(out, *extra)
    out_text, err = finish(proc)
    assert proc.returncode == 0, out_text + err
    return out_text, err


def final_checkpoint(out):
    with checkpoint.Checkpoints(Path(out) / "checkpoints") as ck:
        return ck.read(ITERATIONS)


def assert_same_run(a, b):
    """The last checkpoints (whole state, metrics) and the CSV logs are bitwise equal."""
    state_a, history_a, run_a = final_checkpoint(a)
    state_b, history_b, run_b = final_checkpoint(b)
    assert run_a == run_b
    assert state_a.keys() == state_b.keys() and history_a.keys() == history_b.keys()
    for k in state_a:
        assert raw(state_a[k]) == raw(state_b[k]), run_a["state"][int(k)][0]
    for k in history_a:
        assert raw(history_a[k]) == raw(history_b[k]), run_a["metrics"][int(k)]
    for name in ("metrics.csv", "eval_curve.csv"):
        assert (Path(a) / name).read_bytes() == (Path(b) / name).read_bytes(), name
    summary_a, summary_b = (json.loads((Path(d) / "evaluation.json").read_text()) for d in (a, b))
    for key in ("final_return", "normalized_score", "convergence"):
        assert summary_a[key] == summary_b[key], key


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run (the first subprocess: it fills the compilation cache)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    text, _ = run_to_end(out)
    assert f"checkpoint: saved iteration {ITERATIONS}" in text
    return out


def test_killed_three_times_and_resumed_equals_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "run"
    ckpts = out / "checkpoints"
    # 1: killed while orbax writes step 3 (its temporary folder exists).
    kill_at(start(out), f"iter    3/{ITERATIONS}", until=orbax_writing(ckpts))
    first = checkpoint.steps_in(ckpts)
    assert first == [1, 2] and orbax_writing(ckpts)(), sorted(p.name for p in ckpts.iterdir())
    # 2: resumed, then killed while saving step 5: orbax has written it, its manifest is not written.
    text, _ = kill_at(start(out, "--resume", stall=5), "STALL 5")
    assert "resuming from iteration 2/" in text
    assert checkpoint.steps_in(ckpts) == [4, 5] and not (ckpts / "5" / checkpoint.MANIFEST).exists()
    assert not orbax_writing(ckpts)()  # the unfinished write of step 3 was cleaned up
    # 3: resumed: step 5 is skipped with a warning, step 4 restored; killed as it starts computing.
    text, err = kill_at(start(out, "--resume"), "resuming from iteration")
    assert "resuming from iteration 4/" in text and "5.damaged" in text, text
    assert "CheckpointWarning: checkpoint step 5 is damaged" in err and "manifest.json is missing" in err, err
    # Resumed to the end.
    text, _ = run_to_end(out, "--resume")
    assert "resuming from iteration 4/" in text and f"checkpoint: saved iteration {ITERATIONS}" in text
    assert checkpoint.steps_in(ckpts) == [5, 6] and (ckpts / "5.damaged").is_dir()
    assert_same_run(out, reference)
    # every call is recorded, up to its last save: the one killed straight after restoring saved nothing
    calls = json.loads((out / "evaluation.json").read_text())["calls"]
    assert [(c["from_iteration"], c["to_iteration"]) for c in calls] == [(0, 2), (2, 4), (4, 4), (4, ITERATIONS)]
    reference_calls = json.loads((reference / "evaluation.json").read_text())["calls"]
    assert [(c["from_iteration"], c["to_iteration"]) for c in reference_calls] == [(0, ITERATIONS)]


def test_another_seed_differs_and_a_healthy_run_trips_no_guard(reference, tmp_path):
    """(Another run of the reference's seed equals it bitwise: the killed and resumed run of
    `test_killed_three_times_and_resumed_equals_an_uninterrupted_run` is one, in four processes.)"""
    run_to_end(tmp_path / "seed1", "--seed", "1")
    state_0, _, run = final_checkpoint(reference)
    state_1, _, _ = final_checkpoint(tmp_path / "seed1")
    policy = [k for k in state_0 if run["state"][int(k)][0].startswith(".policy_params")]
    assert policy and all(raw(state_0[k]) != raw(state_1[k]) for k in policy)
    # and within one program the two vmapped seeds differ
    assert all(not np.array_equal(state_0[k][0], state_0[k][1]) for k in policy)
    # a healthy run trips no guard
    with open(reference / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    guards = [name for name in rows[0] if name.startswith("guard/")]
    assert len(guards) == 5 and len(rows) == 2 * ITERATIONS
    assert all(float(row[name]) == 0 for row in rows for name in guards)


def test_a_diverging_run_stops_with_one_line_and_keeps_its_last_good_checkpoint(reference, tmp_path):
    """Resumed from a checkpoint whose value-net head is scaled by 1e37 (finite): the next chunk's
    value regression overflows; the run stops before saving, exit status 1, one error line."""
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    ckpts = out / "checkpoints"
    with checkpoint.Checkpoints(ckpts) as ck:
        state, history, run = ck.read(5)
        (head,) = [k for k in state if run["state"][int(k)][0] == ".value_params['head']['kernel']"]
        state[head] = state[head] * np.float32(1e37)
        assert np.isfinite(state[head]).all()
        ck.quarantine(None)
        ck.write(5, state, history, run)
    proc = start(out, "--resume")
    text, err = finish(proc)
    assert proc.returncode == 1, text + err
    (line,) = [x for x in err.splitlines() if x.startswith("simile-jax")]
    assert line.startswith("simile-jax train: error: training state turned non-finite at iteration 6"), line
    assert "last good checkpoint is iteration 5" in line, line
    assert checkpoint.steps_in(ckpts) == [5]  # the bad state was not saved


# ---------------------------------------------------------------------------------------------
# The command line's refusals (no training: each comes before the first jitted call).
# ---------------------------------------------------------------------------------------------


def run_error(capsys, argv, *fragments):
    """Runs the CLI in-process; expects status 2 and one stderr line holding every fragment."""
    capsys.readouterr()
    status = cli.main([str(a) for a in argv])
    _, err = capsys.readouterr()
    assert status == 2, (status, err)
    (line,) = err.strip().splitlines()
    for fragment in fragments:
        assert fragment in line, (fragment, line)


def test_resume_without_checkpoints_is_one_clear_line(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("kept")
    run_error(capsys, [*TINY, "--out", out, "--resume"], "--resume", "holds no checkpoint", str(out / "checkpoints"))
    run_error(capsys, [*TINY, "--out", tmp_path / "missing", "--resume"], "holds no checkpoint")
    run_error(capsys, [*TINY, "--out", out, "--resume", "--checkpoint-every", "0"], "--checkpoint-every 0")
    bc = [a if a != "gail" else "bc" for a in TINY]
    run_error(capsys, [*bc, "--out", out, "--resume"], "bc", "no checkpoints")
    run_error(capsys, ["expert", "--env", "cartpole", "--out", out, "--resume"], "holds no checkpoint")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert not (tmp_path / "missing").exists()


def test_a_fresh_run_does_not_write_over_checkpoints(capsys, reference, tmp_path):
    """Without --overwrite a run folder is refused as it is; with it, the whole run is replaced
    (tests/test_watch.py)."""
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    run_error(capsys, [*TINY, "--out", out], "--overwrite")  # a folder holding results
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_max_seconds_stops_checkpointed_and_resume_ends_like_an_uninterrupted_run(capsys, reference, tmp_path):
    """`train --max-seconds 1e-9`: the first block passes the budget, so the run stops at iteration
    1 of 6 with status 75, checkpointed, without results; `--resume` ends it with the
    uninterrupted run's final returns. With bc, or without checkpoints, the option is refused."""
    out = tmp_path / "run"
    assert cli.main([*TINY, "--out", str(out), "--max-seconds", "1e-9"]) == cli.EXIT_UNFINISHED
    text = capsys.readouterr().out
    assert f"passed at iteration 1/{ITERATIONS}" in text and "--resume goes on" in text
    assert checkpoint.steps_in(out / "checkpoints") == [1] and not (out / "evaluation.json").exists()
    assert cli.main([*TINY, "--out", str(out), "--resume"]) == 0
    capsys.readouterr()
    final = json.loads((out / "evaluation.json").read_text())["final_return"]["values"]
    assert final == json.loads((reference / "evaluation.json").read_text())["final_return"]["values"]
    bc = [a if a != "gail" else "bc" for a in TINY]
    run_error(capsys, [*bc, "--out", tmp_path / "bc", "--max-seconds", "5"], "--max-seconds", "bc")
    run_error(capsys, [*TINY, "--out", tmp_path / "none", "--max-seconds", "5", "--checkpoint-every", "0"],
              "--max-seconds", "--checkpoint-every 0")
