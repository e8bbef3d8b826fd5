"""Pure helpers of benchmarks/vs_imitation.py and benchmarks/imitation_gail.py (no venv, no torch)."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import imitation_gail, vs_imitation  # noqa: E402
from simile_jax import assets, data, methods, train  # noqa: E402


def test_demo_arrays_match_the_project_loader():
    path = assets.demos_path("cartpole")
    raw = imitation_gail.read_demo_file(str(path))
    demos = data.load_demos(path)
    assert raw["metadata"]["expert_score_mean"] == demos.metadata["expert_score_mean"]
    trajs = imitation_gail.demo_arrays(raw)
    assert len(trajs) == demos.num_trajectories == 10
    for k, t in enumerate(trajs):
        n = int(demos.lengths[k])
        assert t["obs"].shape == (n + 1, demos.obs.shape[-1]) and t["acts"].shape == (n,)
        np.testing.assert_array_equal(t["obs"][:n], np.asarray(demos.obs)[k, :n])
        np.testing.assert_array_equal(t["obs"][n], t["obs"][n - 1])  # the unstored final observation
        np.testing.assert_array_equal(t["acts"], np.asarray(demos.actions)[k, :n])
        assert t["terminal"] is True
    train_idx, _ = data.split_indices(demos.num_trajectories)
    subset = imitation_gail.demo_arrays(raw, train_idx)
    assert len(subset) == len(train_idx)
    np.testing.assert_array_equal(subset[1]["obs"], trajs[int(train_idx[1])]["obs"])


def test_demo_arrays_respect_lengths():
    raw = {"obs": np.arange(2 * 4 * 1, dtype=np.float32).reshape(2, 4, 1), "actions": np.ones((2, 4), np.int32),
           "lengths": np.array([4, 2])}
    short = imitation_gail.demo_arrays(raw)[1]
    np.testing.assert_array_equal(short["obs"][:, 0], [4, 5, 5])
    assert short["acts"].shape == (2,)
    with pytest.raises(ValueError, match="length 0"):
        imitation_gail.demo_arrays({**raw, "lengths": np.array([4, 0])})


def test_read_demo_file_rejects_a_non_demo_file(tmp_path):
    bad = tmp_path / "x.npz"
    np.savez(bad, obs=np.zeros(3))
    with pytest.raises(ValueError, match="lacks"):
        imitation_gail.read_demo_file(str(bad))


def test_first_crossing():
    returns = [20.0, 150.0, 182.0, 182.088, 199.0]  # threshold 20 + 0.9 * 180 = 182
    steps, secs = [5000, 10000, 15000, 20000, 25000], [1.0, 2.0, 3.0, 4.0, 5.0]
    c = imitation_gail.first_crossing(returns, steps, secs, expert_score=200.0, random_score=20.0)
    assert c == {"evaluation": 2, "env_steps": 15000, "seconds": 3.0, "return": 182.0}
    assert imitation_gail.first_crossing(returns[:2], steps[:2], secs[:2], 200.0, 20.0) is None
    assert imitation_gail.first_crossing([], [], [], 200.0, 20.0) is None
    with pytest.raises(ValueError, match="lengths differ"):
        imitation_gail.first_crossing(returns, steps[:2], secs, 200.0, 20.0)


def test_level_crossing():
    """Three evaluations in a row at or above 182 (of 20 + 0.9 * 180); a lone one does not count."""
    returns = [20.0, 190.0, 150.0, 182.0, 199.0, 181.9, 185.0, 190.0, 200.0, 10.0]
    steps, secs = [1000 * (i + 1) for i in range(10)], [float(i) for i in range(10)]
    c = imitation_gail.level_crossing(returns, steps, secs, expert_score=200.0, random_score=20.0)
    assert c == {"evaluation": 6, "env_steps": 7000, "seconds": 6.0, "return": 185.0, "consecutive": 3,
                 "confirmed": {"evaluation": 8, "env_steps": 9000, "seconds": 8.0}}
    two = imitation_gail.level_crossing(returns, steps, secs, 200.0, 20.0, consecutive=2)
    assert two["evaluation"] == 3 and two["confirmed"]["evaluation"] == 4
    one = imitation_gail.level_crossing(returns, steps, secs, 200.0, 20.0, consecutive=1)
    assert {k: one[k] for k in ("evaluation", "env_steps", "seconds", "return")} == imitation_gail.first_crossing(
        returns, steps, secs, 200.0, 20.0)
    assert imitation_gail.level_crossing(returns[:8], steps[:8], secs[:8], 200.0, 20.0) is None
    with pytest.raises(ValueError, match="lengths differ"):
        imitation_gail.level_crossing(returns, steps[:2], secs, 200.0, 20.0)


def test_clip_actions():
    trajs = [{"obs": np.zeros((3, 2), np.float32), "acts": np.array([[2.0, -0.5], [-8.2, 1.0]], np.float32),
              "terminal": True}]
    out = imitation_gail.clip_actions(trajs, -np.ones(2, np.float32), np.ones(2, np.float32))
    np.testing.assert_array_equal(out[0]["acts"], [[1.0, -0.5], [-1.0, 1.0]])
    assert out[0]["acts"].dtype == np.float32 and out[0]["obs"] is trajs[0]["obs"]
    assert trajs[0]["acts"][0, 0] == 2.0  # the input is left as it was


def test_first_crossing_agrees_with_train():
    rng = np.random.default_rng(0)
    for _ in range(20):
        returns = rng.uniform(0, 200, size=8)
        its = np.arange(1, 9)
        ours = int(train.iterations_to_fraction(returns, its, 0.9, 200.0, 20.9))
        c = imitation_gail.first_crossing(returns, its, its, 200.0, 20.9, 0.9)
        assert ours == (-1 if c is None else c["env_steps"])


def test_trpo_settings_follow_our_config():
    cfg, task = train.TrainConfig(), methods.TASK_DEFAULTS["cartpole"]
    s = imitation_gail.settings_for("trpo", num_envs=8)
    kw = s["rl_kwargs"]
    assert s["steps_per_round"] == task.num_envs * task.rollout_length
    assert (kw["gamma"], kw["gae_lambda"], kw["target_kl"], kw["cg_damping"]) == (
        cfg.gamma, cfg.gae_lambda, cfg.max_kl, cfg.cg_damping)
    assert (kw["cg_max_steps"], kw["line_search_max_iter"], kw["n_critic_updates"]) == (
        cfg.cg_iters, cfg.backtrack_iters, cfg.value_epochs)
    assert kw["batch_size"] * cfg.value_minibatches == s["steps_per_round"]
    assert kw["learning_rate"] == cfg.value_lr
    assert s["gail_kwargs"]["n_disc_updates_per_round"] == cfg.classifier_steps
    assert s["disc_optimizer"]["lr"] == cfg.classifier_lr
    assert s["disc_optimizer"]["weight_decay"] == cfg.classifier_weight_decay
    assert s["discriminator"]["hid_sizes"] == [cfg.hidden_size] * 2
    with pytest.raises(ValueError, match="unknown generator"):
        imitation_gail.settings_for("sac", 8)


@pytest.mark.parametrize("task", ["cartpole", "hopper"])
def test_their_trpo_discriminator_learns_at_our_task_rate(task, monkeypatch):
    """Like for like: their TRPO GAIL's discriminator takes our task's learning rate (hopper 1e-4)."""
    lr = methods.TASK_DEFAULTS[task].classifier_lr
    assert imitation_gail.settings_for("trpo", 8, disc_lr=lr)["disc_optimizer"]["lr"] == lr
    seen = []

    def fake_run(cmd, **kwargs):
        seen.append(cmd)
        out = cmd[cmd.index("--out") + 1]
        Path(out).write_text("{}")
        return type("Done", (), {"returncode": 0, "stderr": ""})()

    monkeypatch.setattr(vs_imitation.subprocess, "run", fake_run)
    args = argparse.Namespace(
        task=task, their_num_envs=8, their_max_steps=10, max_seconds=1.0, their_eval_every_steps=5,
        eval_episodes=2, fraction=0.9, seed=0, their_threads=1, verbose=False, stop_at_threshold=False,
        level_evaluations=3, their_raw_expert_actions=False)
    result = vs_imitation.run_theirs("python", "trpo", [0, 1], "demos.npz", 3200, args, seed=5)
    cmd = seen[0]
    assert float(cmd[cmd.index("--disc-lr") + 1]) == lr
    assert "--disc-lr" in result["command"]
    assert cmd[cmd.index("--seed") + 1] == "5" and cmd[cmd.index("--level-evaluations") + 1] == "3"
    assert "--clip-expert-actions" in cmd
    vs_imitation.run_theirs("python", "trpo", [0, 1], "demos.npz", 3200,
                            argparse.Namespace(**{**vars(args), "their_raw_expert_actions": True}))
    assert "--clip-expert-actions" not in seen[1] and seen[1][seen[1].index("--seed") + 1] == "0"


def test_ratios_and_summary():
    ours = [{"side": "ours", "method": "gail", "seeds": 1, "time_to_threshold_seconds": 5.0,
             "time_to_threshold_with_compile_seconds": 15.0, "steps_to_threshold": 50000,
             "env_steps_per_second": 20000.0, "final_return": 200.0},
            {"side": "ours", "method": "gail", "seeds": 4, "env_steps_per_second": 60000.0,
             "time_to_threshold_all_seeds_seconds": None, "seeds_reaching_threshold": 3},
            {"side": "ours", "method": "gail", "label": vs_imitation._label("gail", 0.1), "seeds": 1,
             "time_to_threshold_seconds": 2.0, "time_to_threshold_with_compile_seconds": 12.0,
             "steps_to_threshold": 50000, "env_steps_per_second": 50000.0, "final_return": 200.0}]
    theirs = [{"side": "imitation", "algorithm": "imitation GAIL + TRPO", "time_to_threshold_seconds": 20.0,
               "steps_to_threshold": 100000, "env_steps_per_second": 5000.0, "final_return": 190.0},
              {"side": "imitation", "algorithm": "imitation GAIL + PPO", "time_to_threshold_seconds": None,
               "steps_to_threshold": None, "env_steps_per_second": 2000.0, "final_return": 100.0}]
    r = vs_imitation.ratios(ours, theirs)
    assert len(r) == 4  # the vmapped run has no like-for-like partner
    assert r[0] == {"ours": "gail", "theirs": "imitation GAIL + TRPO", "time_to_threshold": 0.25,
                    "time_to_threshold_with_compile": 0.75, "steps_to_threshold": 0.5, "env_steps_per_second": 4.0}
    assert r[1]["time_to_threshold"] is None and r[1]["env_steps_per_second"] == 10.0
    assert r[2]["ours"] == "gail (Fisher on 0.1 of envs)" and r[2]["time_to_threshold"] == 0.1
    lines = vs_imitation.summary_lines(ours, theirs)
    assert len(lines) == 6 and "never" in lines[5] and "3/4 reached" in lines[2] and "0.1 of envs" in lines[3]


def test_trpo_settings_for_another_batch():
    """Hopper: their TRPO round is our iteration's env steps; the discriminator's expert batch is at
    most one round (25 hopper trajectories hold 25,000 transitions)."""
    s = imitation_gail.settings_for("trpo", num_envs=8, demo_transitions=25_000, steps_per_round=64 * 50)
    assert s["steps_per_round"] == 3200 and s["rl_kwargs"]["n_steps"] == 400
    assert s["gail_kwargs"]["demo_batch_size"] == 3200 == s["gail_kwargs"]["gen_replay_buffer_capacity"]
    assert imitation_gail.settings_for("trpo", 8)["gail_kwargs"]["demo_batch_size"] == 2000  # CartPole: all


@pytest.mark.parametrize("argv, message", [
    (["--backend", "mujoco", "--sides", "ours"], "--backend applies to the MuJoCo tasks only"),
    (["--vmap-only", "--sides", "ours"], "--vmap-only needs --vmap-seeds 2 or more")])
def test_refused_options(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        vs_imitation.main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_hopper_needs_a_demo_file(capsys):
    with pytest.raises(SystemExit) as e:
        vs_imitation.main(["--task", "hopper", "--sides", "ours"])
    assert e.value.code == 2 and "--demos is required for hopper" in capsys.readouterr().err
    assert vs_imitation.THEIR_ENVS["hopper"] == ("Hopper-v4", 1000)


def test_load_average():
    cores = vs_imitation.os.cpu_count()
    light = vs_imitation.load_average((0.1234, 0.2, 0.3), (0.0, 0.0, 0.0))
    assert light == {"start": [0.12, 0.2, 0.3], "end": [0.0, 0.0, 0.0], "cpu_count": cores, "loaded": False}
    assert vs_imitation.load_average((0.0, 0.0, 0.0), (cores, 0.0, 0.0))["loaded"]  # at the end counts too


def test_concurrent_starts_their_runs_at_once(tmp_path, monkeypatch):
    """--concurrent: their seeds run at the same time (a barrier that serial runs would never pass) and
    come back in seed order, with the load averages of the whole benchmark in the settings."""
    import threading

    barrier = threading.Barrier(3, timeout=20)

    def fake_theirs(python, generator, demo_indices, demos_path, steps_per_round, args, seed=None, log=print):
        barrier.wait()
        return {"side": "imitation", "algorithm": f"imitation GAIL + {generator.upper()}", "seed": seed,
                "time_to_threshold_seconds": None, "steps_to_threshold": None, "env_steps_per_second": 1.0,
                "final_return": 0.0}

    monkeypatch.setattr(vs_imitation, "ensure_venv", lambda path: "python")
    monkeypatch.setattr(vs_imitation, "venv_versions", lambda python: {})
    monkeypatch.setattr(vs_imitation, "run_theirs", fake_theirs)
    out = tmp_path / "r.json"
    vs_imitation.main(["--sides", "theirs", "--generators", "trpo", "--their-seeds", "3", "--seed", "4",
                       "--concurrent", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert [r["seed"] for r in saved["results"]["theirs"]] == [4, 5, 6]
    assert saved["settings"]["concurrent"] is True and set(saved["settings"]["load_average"]) == {
        "start", "end", "cpu_count", "loaded"}


def test_time_to_expert_reads_both_sides_lines_and_the_compile_log():
    """benchmarks/time_to_expert.py's patterns against the lines our runner and imitation_gail.py print,
    and its summary of JAX's compile log (no process is started)."""
    from benchmarks import time_to_expert
    from simile_jax import runner

    progress = {"iterations": 50, "eval/return_mean": 190.31, "eval/return_std_over_seeds": 0.0,
                "eval/return_std_over_episodes": 13.99, "env_steps_per_second": 38622.0, "chunk_seconds": 0.1,
                "seconds_left": 16.0}
    ours = time_to_expert.OUR_EVAL.search(runner._progress_line(progress, 5, 1, 16, 2.0))
    assert ours and (int(ours.group(1)), float(ours.group(2))) == (5, 190.31)
    theirs = time_to_expert.THEIR_EVAL.search(f"  ppo seed 0: {20480:8d} steps  {14.4:7.1f} s  return {200.0:7.2f} +- "
                                              f"{0.0:6.2f}")
    assert theirs and (int(theirs.group(1)), float(theirs.group(2))) == (20480, 200.0)
    log = [(2.1, "WARNING:jax._src.dispatch:Finished tracing + transforming run for pjit in 0.5 sec"),
           (2.2, "WARNING:jax._src.dispatch:Finished XLA compilation of jit(init) in 2.5 sec"),
           (2.3, "WARNING:jax._src.compiler:Persistent compilation cache hit for 'jit_run' with key 'k'"),
           (3.0, "WARNING:jax._src.dispatch:Finished XLA compilation of jit(run) in 0.25 sec"),
           (3.1, "WARNING:jax._src.dispatch:Finished XLA compilation of jit(run) in 0.25 sec")]
    summary = time_to_expert.compile_summary(log)
    assert summary["programs_compiled"] == 2 and summary["xla_compile_seconds"] == 3.0
    assert summary["slowest"][0] == {"name": "jit(init)", "seconds": 2.5} and summary["tracing_seconds"] == 0.5
    assert summary["persistent_cache_hits"] == 1 and summary["seconds_before_first_compile"] == 2.2
