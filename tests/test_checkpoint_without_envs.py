"""Checkpoints without the env states (`run_training(checkpoint_envs=False)`, `--checkpoint-without-envs`).

A run on cartpole, TRPO on the true reward, 2 seeds, finishes at iteration 2 with such a checkpoint;
resuming it with nothing left to run returns the restored state: everything learned equals the
saved run's bitwise, the rollout state is a fresh one (every env about to start an episode).
"""

import jax
import numpy as np
import pytest

from simile_jax import checkpoint, cli, envs, runner, train

CONFIG = train.TrainConfig(method="rl", num_envs=4, rollout_length=8, hidden_size=8, num_iterations=2, eval_every=1,
                           eval_episodes=1)


def leaves_equal(a, b) -> bool:
    key_data = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    la, lb = (jax.tree.leaves(jax.tree.map(key_data, t)) for t in (a, b))
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    directory = tmp_path_factory.mktemp("run") / "checkpoints"
    state, _ = runner.run_training(CONFIG, envs.make("cartpole"), None, seeds=2, checkpoint_dir=directory,
                                   checkpoint_envs=False, log=lambda *_: None)
    return directory, state


def test_the_checkpoint_leaves_the_rollout_state_out(saved):
    directory, _ = saved
    with checkpoint.Checkpoints(directory) as ck:
        state, _, run = ck.read(2)
    paths = [path for path, _, _ in run["state"]]
    assert paths and not any(p.startswith(".rollout_state") for p in paths)
    assert any(p.startswith(".policy_params") for p in paths) and ".obs_stats.count" in paths
    assert run["config"]["checkpoint_envs"] is False


def test_resume_restores_what_was_learned_and_starts_fresh_episodes(saved):
    directory, before = saved
    after, metrics = runner.run_training(CONFIG, envs.make("cartpole"), None, seeds=2, checkpoint_dir=directory,
                                         resume=True, checkpoint_envs=False, log=lambda *_: None)
    assert metrics["chunk_seconds"].size == 0  # nothing left to run: `after` is the restored state
    # both calls are recorded beside the steps: the first ran 0 -> 2, the resume started at 2 and saved nothing
    calls = metrics["calls"]
    assert [(c["from_iteration"], c["to_iteration"]) for c in calls] == [(0, 2), (2, 2)]
    assert calls == checkpoint.read_calls(directory) and all(c["seconds"] > 0 for c in calls)
    assert calls[0]["device"].startswith("cpu")
    assert leaves_equal(after.replace(rollout_state=None), before.replace(rollout_state=None))
    assert int(after.iteration[0]) == 2
    np.testing.assert_array_equal(np.asarray(after.rollout_state.reset), 1.0)  # every env starts an episode
    assert not np.array_equal(np.asarray(before.rollout_state.reset), 1.0)  # which the saved run's did not
    assert not leaves_equal(after.rollout_state.env_state, before.rollout_state.env_state)


def test_resume_with_the_other_setting_is_refused(saved, tmp_path):
    directory, _ = saved
    with pytest.raises(checkpoint.CheckpointError, match="checkpoint_envs: False there, True here"):
        runner.run_training(CONFIG, envs.make("cartpole"), None, seeds=2, checkpoint_dir=directory, resume=True,
                            log=lambda *_: None)
    full = tmp_path / "full"
    runner.run_training(CONFIG, envs.make("cartpole"), None, seeds=2, checkpoint_dir=full, log=lambda *_: None)
    with pytest.raises(checkpoint.CheckpointError, match="checkpoint_envs: True there, False here"):
        runner.run_training(CONFIG, envs.make("cartpole"), None, seeds=2, checkpoint_dir=full, resume=True,
                            checkpoint_envs=False, log=lambda *_: None)


def test_the_flag_reaches_train_expert_and_reproduce():
    parser = cli._build_parser()
    for argv in (["train", "--env", "cartpole", "--method", "gail", "--demos", "d.npz", "--out", "o"],
                 ["expert", "--env", "cartpole", "--out", "o"], ["reproduce"]):
        assert parser.parse_args(argv).checkpoint_envs is True
        assert parser.parse_args([*argv, "--checkpoint-without-envs"]).checkpoint_envs is False


def test_the_summary_says_whether_checkpoints_held_the_envs(monkeypatch):
    """`train_imitation` hands `checkpoint_envs` to `run_training` and records it in the summary. A stand-in
    `run_training` (one evaluation, no training): what the setting does there is the tests above."""
    from simile_jax import assets, data

    handed = []

    def run_training(config, *args, checkpoint_envs=True, **kwargs):
        handed.append(checkpoint_envs)
        evals = {"eval/iteration": np.ones((1, 1), np.int32), "eval/return_mean": np.zeros((1, 1)),
                 "eval/return_std": np.zeros((1, 1))}
        return None, {"eval": evals, "chunk_seconds": np.ones(1), "calls": []}

    monkeypatch.setattr(runner, "run_training", run_training)
    demos = data.load_demos(assets.demos_path("cartpole"))
    for checkpoint_envs in (False, True):
        summary = runner.train_imitation("cartpole", "gail", envs.make("cartpole"), demos, seeds=1, out=None,
                                         log=lambda *_: None, checkpoint_envs=checkpoint_envs, num_iterations=1,
                                         eval_every=1)
        assert summary["checkpoint_envs"] is checkpoint_envs and handed[-1] is checkpoint_envs


def test_a_damaged_call_record_is_refused_and_left_alone(tmp_path):
    calls = [{"from_iteration": 0, "to_iteration": 4, "seconds": 1.5, "device": "cpu:cpu"}]
    checkpoint.write_calls(tmp_path, calls)
    assert checkpoint.read_calls(tmp_path) == calls and checkpoint.read_calls(tmp_path / "none") == []
    for text in ('{"calls": [{"from_iteration": 0', '[1, 2]', '{"calls": [{"from_iteration": 0}]}'):
        (tmp_path / checkpoint.CALLS).write_text(text)
        with pytest.raises(checkpoint.CheckpointError, match="calls.json is not a list of calls"):
            checkpoint.read_calls(tmp_path)
        assert (tmp_path / checkpoint.CALLS).read_text() == text  # nothing overwritten
