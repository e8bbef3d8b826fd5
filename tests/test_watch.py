"""Runs a user can watch, stop and trust: progress lines and `progress_fn`, live metrics.csv / TensorBoard,
Ctrl-C (subprocesses sent SIGINT), output folders checked before work, `--overwrite`, help and the curve.

One GAIL program on CartPole (TINY) is compiled once, by the first subprocess, into the session's
compilation cache (conftest.py); the in-process runs after it load it from there.
"""

import csv
import gc
import json
import os
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from simile_jax import assets, checkpoint, cli, configs, data, envs, outputs, runner, train

ITERATIONS = 4
TINY = ["train", "--env", "cartpole", "--method", "gail", "--demos", str(assets.demos_path("cartpole")),
        "--iterations", str(ITERATIONS), "--eval-every", "1", "--num-envs", "8", "--rollout-length", "10",
        "--hidden-size", "16", "--eval-episodes", "2", "--seeds", "2"]
OVERRIDES = dict(num_iterations=ITERATIONS, eval_every=1, num_envs=8, rollout_length=10, hidden_size=16,
                 eval_episodes=2)
TIMEOUT = 300


def start(*argv):
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-m", "simile_jax.cli", *map(str, argv)], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def interrupt_at(proc, fragment):
    """Reads the child's stdout until a line holds `fragment`, sends SIGINT; returns (stdout, stderr, seconds from
    the signal to the child's exit)."""
    lines = []
    deadline = time.monotonic() + TIMEOUT
    for line in proc.stdout:
        lines.append(line)
        if fragment in line or time.monotonic() > deadline:
            break
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=TIMEOUT)
    return "".join(lines) + out, err, time.monotonic() - sent


def csv_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def tensorboard_steps(folder, tag="eval/return_mean"):
    """The steps of `tag` in every event file under `folder` (TFRecord framing read by hand)."""
    from tensorboardX.proto import event_pb2

    steps = []
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        raw = path.read_bytes()
        at = 0
        while at + 12 <= len(raw):
            (length,) = struct.unpack("<Q", raw[at:at + 8])
            event = event_pb2.Event.FromString(raw[at + 12:at + 12 + length])
            at += 12 + length + 4
            steps += [event.step for v in event.summary.value if v.tag == tag]
    return steps


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """`train` sent SIGINT once its second chunk has printed: it stops there, checkpointed (exit 130)."""
    out = tmp_path_factory.mktemp("interrupted") / "run"
    proc = start(*TINY, "--out", out)
    text, err, _ = interrupt_at(proc, f"iter    2/{ITERATIONS}")
    assert proc.returncode == cli.EXIT_INTERRUPTED, (text, err)
    return out, text, err


def test_ctrl_c_stops_at_the_chunk_boundary_and_prints_the_command_that_resumes(interrupted, capsys):
    out, text, err = interrupted
    assert "compiling the training program" in text and "compiled in" in text, text
    assert "Ctrl-C: the run stops when its chunk ends" in text, text
    assert "Traceback" not in err, err
    assert "Failed to import warp" not in text + err
    steps = checkpoint.steps_in(out / "checkpoints")
    assert steps and max(steps) >= 2, steps
    last = max(steps)
    message = err.strip().splitlines()[-1]
    assert message.startswith("simile-jax train: interrupted") and f"the last checkpoint is iteration {last}" in message
    command = shlex.split(message.split("to go on from there: ", 1)[1])
    assert command[0] == "simile-jax" and command[-1] == "--resume"
    # the live logs hold every iteration up to the last chunk, once
    rows = csv_rows(out / "metrics.csv")
    assert [(int(r["iteration"]), int(r["seed"])) for r in rows] == [(i, s) for i in range(1, last + 1) for s in (0, 1)]
    assert not (out / "evaluation.json").exists()
    with open(out / "metrics.csv", "a") as f:  # as if a killed call had logged past its last checkpoint
        f.write(f"0,{last + 1},stale\n")
    # the printed command, run as printed, ends the run; the logs then hold each iteration once
    assert cli.main(command[1:]) == 0
    text = capsys.readouterr().out
    assert f"resuming from iteration {last}/{ITERATIONS}" in text
    rows = csv_rows(out / "metrics.csv")
    assert [(int(r["iteration"]), int(r["seed"])) for r in rows] == [(i, s) for i in range(1, ITERATIONS + 1)
                                                                     for s in (0, 1)]
    assert [int(r["iteration"]) for r in csv_rows(out / "eval_curve.csv")] == [i for i in range(1, 5) for _ in (0, 1)]
    assert tensorboard_steps(out / "tensorboard" / "seed1") == list(range(1, ITERATIONS + 1))
    assert json.loads((out / "evaluation.json").read_text())["seeds"] == 2


def test_progress_fn_and_should_stop_through_the_api(interrupted, tmp_path):
    """`run_training` (the CLI's program, from the cache) with `progress_fn` and `should_stop`: the figures handed
    over match the chunk's metrics and the sizes; a stop after chunk 1 is checkpointed there, and its live logs
    equal `write_metrics` of what it returns."""
    env = envs.make("cartpole")
    demos = data.load_demos(assets.demos_path("cartpole"), task=env)
    train_demos, test_demos = data.train_test_split(demos)
    config = configs.config_for("cartpole", "gail", env, demos, **OVERRIDES)
    calls, lines = [], []
    _, metrics = runner.run_training(config, env, train_demos, 2, log=lines.append, held_out_demos=test_demos,
                                     checkpoint_dir=tmp_path / "checkpoints", log_dir=tmp_path,
                                     should_stop=lambda: len(calls) >= 1, progress_fn=lambda i, m: calls.append((i, m)))
    assert np.shape(metrics["eval"]["eval/return_mean"]) == (2, 1)
    (iteration, m), = calls
    assert iteration == 1 and m["iterations"] == ITERATIONS
    assert m["env_steps"] == 1 * 2 * 8 * 10 and m["env_steps_per_second"] == pytest.approx(160 / m["chunk_seconds"])
    ev = np.asarray(m["eval"]["eval/return_mean"])[:, -1]
    assert m["eval/return_mean"] == pytest.approx(ev.mean())
    assert m["eval/return_std_over_seeds"] == pytest.approx(ev.std())
    assert m["eval/return_std_over_episodes"] == pytest.approx(np.asarray(m["eval"]["eval/return_std"])[:, -1].mean())
    assert np.shape(m["train"]["classifier/loss"]) == (2, 1) and m["compile_seconds"] > 0 and m["seconds_left"] >= 0
    assert lines[0].startswith("  compiling") and lines[1].startswith("  compiled in")
    assert "env steps/s" in lines[2] and "over 2 seeds" in lines[2] and "over 2 episodes" in lines[2], lines[2]
    assert "stopped at iteration 1/4, as asked" in lines[-1]
    assert checkpoint.steps_in(tmp_path / "checkpoints") == [1]
    whole = tmp_path / "whole"
    whole.mkdir()
    outputs.write_metrics(whole, metrics)
    for name in ("metrics.csv", "eval_curve.csv"):
        assert (tmp_path / name).read_bytes() == (whole / name).read_bytes(), name
    assert tensorboard_steps(tmp_path / "tensorboard" / "seed0") == [1]


def test_ctrl_c_while_compiling_stops_at_once_and_overwrite_puts_the_old_run_back(tmp_path):
    """--overwrite over a GAIL run (its checkpoints no longer refuse a new run: the child gets to its compile)."""
    out = tmp_path / "run"
    (out / "checkpoints" / "10").mkdir(parents=True)
    (out / "evaluation.json").write_text('{"old": true}')
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    proc = start(*TINY, "--out", out, "--overwrite")
    text, err, seconds = interrupt_at(proc, "compiling")
    assert proc.returncode == cli.EXIT_INTERRUPTED, f"{text}\n{err}"
    assert "Traceback" not in err, err
    assert "the earlier run in" in err and "is back in place" in err, err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert (out / "evaluation.json").read_text() == '{"old": true}'
    assert not (tmp_path / ".run.replaced").exists()
    assert seconds < 30, seconds


def test_ctrl_c_that_lands_in_a_gc_callback_is_not_lost(capsys):
    """Python drops an exception raised in a gc callback (JAX's runs while XLA compiles): a press that lands
    there is delivered again once the callback has returned, and counts once (seen in CI: the run went on
    to its first chunk)."""
    def callback(phase, info):
        if phase == "start" and not pressed:
            pressed.append(True)
            signal.raise_signal(signal.SIGINT)  # runs the handler here, inside the callback

    pressed, session = [], cli._Session(bar=False)
    with pytest.raises(KeyboardInterrupt), session:
        gc.callbacks.append(callback)
        try:
            gc.collect()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            gc.callbacks.remove(callback)
    assert pressed and session.presses == 1
    assert "Exception ignored" not in capsys.readouterr().err


def test_ctrl_c_that_comes_out_of_a_cpp_call_as_another_exception_still_stops_cleanly(monkeypatch, capsys,
                                                                                      tmp_path):
    """A KeyboardInterrupt raised while XLA compiles can leave the C++ call as another exception (seen
    once on a cold compile in CI): after Ctrl-C, any failure is the interrupt. Without Ctrl-C, it is not."""
    def compile_cut_short(args):
        try:
            args.session._interrupt(signal.SIGINT, None)  # what Ctrl-C does before a chunk has finished
        except KeyboardInterrupt as cause:
            raise RuntimeError("an XLA call that Ctrl-C cut short") from cause

    def compile_that_fails(args):
        raise RuntimeError("a failure of its own")

    argv = ["train", "--env", "cartpole", "--method", "gail", "--demos", assets.demos_path("cartpole"), "--out",
            tmp_path / "run"]
    monkeypatch.setattr(cli, "cmd_train", compile_cut_short)
    assert cli.main(argv) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "simile-jax train: interrupted" in err and "Traceback" not in err, err
    monkeypatch.setattr(cli, "cmd_train", compile_that_fails)
    with pytest.raises(RuntimeError, match="a failure of its own"):
        cli.main(argv)


# ---------------------------------------------------------------------------------------------
# --overwrite: the earlier run replaced as a whole, for every kind of run.
# ---------------------------------------------------------------------------------------------


def test_overwrite_replaces_a_gail_run_with_bc_as_a_whole(interrupted, capsys, tmp_path):
    """(A GAIL or IRL run over a run folder: test_ctrl_c_while_compiling..., whose child gets past the
    checkpoints it finds to its compile.)"""
    out = tmp_path / "run"
    shutil.copytree(interrupted[0], out)
    bc = ["train", "--env", "cartpole", "--method", "bc", "--demos", assets.demos_path("cartpole"), "--out", out,
          "--hidden-size", "8", "--eval-episodes", "2", "--overwrite"]
    capsys.readouterr()
    assert cli.main(bc) == 0
    assert sorted(p.name for p in out.iterdir()) == ["evaluation.json", "policies"]
    summary = json.loads((out / "evaluation.json").read_text())
    assert summary["method"] == "bc" and len(summary["final_return_mean_action"]["values"]) == 1
    assert not (tmp_path / ".run.replaced").exists()
    # the console says what bc's spread is over, as training's lines do (one seed: the episodes' alone)
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("  bc: eval return"))
    assert line.endswith(" s)") and "(sd " in line and " over 2 episodes)" in line and "seeds" not in line, line
    assert "; with the mean action " in line, line


def test_overwrite_that_fails_to_start_puts_the_earlier_run_back(tmp_path):
    out = tmp_path / "run"
    (out / "checkpoints" / "4").mkdir(parents=True)
    (out / "evaluation.json").write_text("{}")
    with pytest.raises(RuntimeError, match="compile failed"):
        with outputs.OutputFolder(out, overwrite=True) as folder:
            assert not any(out.iterdir()) and (tmp_path / ".run.replaced").is_dir()
            (out / "metrics.csv").write_text("new")
            raise RuntimeError("compile failed")
    assert folder.restored and sorted(p.name for p in out.iterdir()) == ["checkpoints", "evaluation.json"]
    with outputs.OutputFolder(out, overwrite=True) as folder:
        folder.commit()  # the first chunk is written: the earlier run goes
        assert not (tmp_path / ".run.replaced").exists()
        (out / "metrics.csv").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["metrics.csv"]
    # a process killed before its commit leaves the earlier run beside: never deleted by the next --overwrite
    (tmp_path / ".run.replaced").mkdir()
    with pytest.raises(FileExistsError, match="moved aside and did not finish replacing"):
        with outputs.OutputFolder(out, overwrite=True):
            pass
    with pytest.raises(FileExistsError, match="--overwrite"):
        with outputs.OutputFolder(out, overwrite=False):
            pass


# ---------------------------------------------------------------------------------------------
# Output folders checked for writing before any work.
# ---------------------------------------------------------------------------------------------


def one_error_line(capsys, argv, *fragments):
    capsys.readouterr()
    status = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == cli.EXIT_USAGE and len(err) == 1, (status, err)
    for fragment in fragments:
        assert fragment in err[0], (fragment, err[0])


def test_output_below_a_file_is_refused_before_any_work(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    below = afile / "sub"
    demos = assets.demos_path("cartpole")
    expert = assets.expert_path("cartpole")
    t0 = time.monotonic()
    one_error_line(capsys, [*TINY, "--out", below], f"{afile} is a file, not a folder")
    one_error_line(capsys, ["train", "--env", "cartpole", "--method", "bc", "--demos", demos, "--out", below],
                   "is a file, not a folder")
    one_error_line(capsys, ["demos", "--env", "cartpole", "--expert", expert, "--trajectories", 2,
                            "--out", below / "d.npz"], "is a file, not a folder")
    one_error_line(capsys, ["expert", "--env", "cartpole", "--out", below], "is a file, not a folder")
    one_error_line(capsys, ["compare", "--demos", demos, "--methods", "bc", "--out", below], "is a file")
    one_error_line(capsys, ["reproduce", "--quick", "--tasks", "cartpole", "--out", below], "is a file")
    assert time.monotonic() - t0 < 20  # no sampling, no training
    assert afile.read_text() == "keep"


def test_a_folder_that_cannot_be_written_is_refused_before_any_work(capsys, monkeypatch, tmp_path):
    """The check writes a file: as root (who writes through mode bits, as the later writes would) a failing
    write is simulated; as another user a read-only folder is the real thing."""
    out = tmp_path / "ro"
    out.mkdir()
    if os.geteuid() == 0:
        def refuse(*args, **kwargs):
            raise PermissionError(13, "Permission denied")

        monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    else:
        out.chmod(0o500)
    try:
        one_error_line(capsys, [*TINY, "--out", out], f"cannot write in {out} (Permission denied)")
        one_error_line(capsys, ["demos", "--env", "cartpole", "--expert", assets.expert_path("cartpole"),
                                "--trajectories", 2, "--out", out / "d.npz"], "cannot write in")
    finally:
        out.chmod(0o700)
    assert not any(out.iterdir())


# ---------------------------------------------------------------------------------------------
# Help, the curve, the console.
# ---------------------------------------------------------------------------------------------


def test_every_option_has_help_and_the_defaults_it_names_are_the_configs(capsys):
    from simile_jax import bc

    parser = cli._build_parser()
    sub = next(a for a in parser._actions if isinstance(a, cli.argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, (name, action.option_strings or action.dest)
    helps = {a.dest: a.help for a in sub.choices["train"]._actions}
    for field in ("hidden_size", "eval_every", "eval_episodes"):
        assert f"(default: {getattr(train.TrainConfig(), field)})" in helps[field], field
    for field in ("hidden_size", "eval_episodes"):  # bc takes these two as well
        assert f"(default: {getattr(bc.BCConfig(), field)})" in helps[field], field
    train_help = sub.choices["train"].format_help()
    assert "cartpole-po" in train_help and "gail+simile-unweighted" in train_help
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert capsys.readouterr().out.strip() == "simile-jax 0.1.0"


def test_learning_curve_with_one_and_two_evaluations(tmp_path):
    import matplotlib.image

    for evaluations in (1, 2):
        its = np.tile(np.arange(1, evaluations + 1) * 10, (3, 1))
        metrics = {"eval": {"eval/iteration": its, "eval/return_mean": 100.0 + its}}
        outputs.plot_curve(tmp_path, metrics, "t", expert_score=200.0, random_score=20.0)
        pixels = (matplotlib.image.imread(tmp_path / "learning_curve.png")[..., :3] * 255).round()
        blue = np.all(np.abs(pixels - (31, 119, 180)) < 8, axis=-1).sum()  # the mean's markers and line (C0)
        red = np.all(np.abs(pixels - (214, 39, 40)) < 8, axis=-1).sum()  # the random policy (C3)
        assert blue > 30 and red > 30, (evaluations, blue, red)


def test_importing_mjx_prints_no_warp_lines():
    code = "from simile_jax.envs import mjx; mjx.import_mjx(); print('done')"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert result.stdout == "done\n" and "warp" not in result.stderr, (result.stdout, result.stderr)


def test_the_mujoco_demonstrations_are_shipped():
    """Every experiments/demos/TASK.npz is the package's `assets.demos_path(TASK)` (a link the wheel copies),
    but humanoid's: too large to ship (git ignores it; a checkout has it only if someone made it there)."""
    made = sorted((Path(__file__).parents[1] / "experiments" / "demos").glob("*.npz"))
    assert {p.stem for p in made} >= {"ant", "halfcheetah", "hopper", "walker2d"}
    for path in (p for p in made if p.stem != "humanoid"):
        assert assets.demos_path(path.stem).samefile(path), path


def test_missing_demonstrations_name_the_command_that_makes_them():
    """humanoid's (K = 240, 165 MB) are not shipped, its expert is: the message is the command to run."""
    with pytest.raises(FileNotFoundError, match="no demonstrations are shipped for 'humanoid'") as err:
        assets.demos_path("humanoid")
    command = str(err.value).split("`")[1]
    assert command == (f"simile-jax demos --env humanoid --expert {assets.expert_path('humanoid')} "
                       "--trajectories K --out humanoid.npz"), command
    with pytest.raises(FileNotFoundError, match="make them with `simile-jax expert` and `simile-jax demos`"):
        assets.demos_path("no-such-task")
