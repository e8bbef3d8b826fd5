"""Demonstrations of partially observed tasks from a full-state expert (expert.sample_demos)."""

import json

import jax
import numpy as np
import pytest

from simile_jax import assets, cli, data, envs, expert, policy_io


@pytest.fixture(scope="module")
def cartpole_expert():
    policy, params, stats, meta = policy_io.load_policy(assets.expert_path("cartpole"), task="cartpole")
    return policy, params, stats


def test_po_demos_record_the_kept_columns_of_the_full_state_rollout(cartpole_expert, tmp_path):
    policy, params, stats = cartpole_expert
    po_env, full = envs.make("cartpole-po", episode_length=60), envs.make("cartpole", episode_length=60)
    key, k = jax.random.key(3), 5
    po = expert.sample_demos(po_env, policy, params, stats, key, k, seed=3, full_state_expert=True)
    ref = expert.sample_demos(full, policy, params, stats, key, k, seed=3)

    assert po.obs.shape == (k, 60, 2) and ref.obs.shape == (k, 60, 4)
    np.testing.assert_array_equal(po.obs, ref.obs[..., [0, 2]])  # x and theta; padding stays zero
    for field in ("actions", "lengths", "returns", "mask"):
        np.testing.assert_array_equal(getattr(po, field), getattr(ref, field), err_msg=field)
    meta = po.metadata
    assert (meta["task"], meta["observation_size"], meta["expert_task"], meta["observation_index"]) == (
        "cartpole-po", 2, "cartpole", [0, 2])
    assert meta["random_score_mean"] == ref.metadata["random_score_mean"]  # same dynamics, same keys

    # what cartpole-po itself shows, replayed from the rollout's reset keys with the recorded actions
    key_reset, _ = jax.random.split(key)
    state = jax.vmap(po_env.reset)(jax.random.split(key_reset, k))
    step = jax.jit(jax.vmap(po_env.step))
    lengths = np.asarray(po.lengths)
    for t in range(int(lengths.max())):
        live = t < lengths
        np.testing.assert_array_equal(np.asarray(state.obs)[live], po.obs[live, t], err_msg=f"step {t}")
        state = step(state, po.actions[:, t])

    path = data.save_demos(tmp_path / "cartpole-po.npz", po)
    assert data.load_demos(path, task=po_env).obs.shape == (k, 60, 2)
    with pytest.raises(data.DemoFormatError, match="observation_size"):
        data.load_demos(path, task=full)


def test_full_state_expert_on_po_env_needs_the_switch(cartpole_expert):
    policy, params, stats = cartpole_expert
    with pytest.raises(ValueError, match="full_state_expert=True"):
        expert.sample_demos(envs.make("cartpole-po"), policy, params, stats, jax.random.key(0), 2, seed=0)


def test_cli_demos_of_a_po_task_from_the_full_state_expert(tmp_path, capsys):
    from simile_jax import assets, cli

    out = tmp_path / "cartpole-po.npz"
    argv = ["demos", "--env", "cartpole-po", "--expert", str(assets.expert_path("cartpole")), "--trajectories", "3",
            "--out", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    demos = data.load_demos(out, task=envs.make("cartpole-po"))
    assert demos.obs.shape[-1] == 2 and demos.metadata["expert_task"] == "cartpole"


# `expert` at a tiny size; every call here runs the same programs (max_kl is not the default 0.01, to be
# seen in what the run records), so only the first compiles them.
TINY_EXPERT = ["expert", "--env", "cartpole", "--num-envs", "8", "--rollout-length", "5", "--eval-every", "2",
               "--eval-episodes", "2", "--max-kl", "0.02"]


def test_cli_expert_trains_saves_and_records_its_settings(tmp_path, capsys):
    """The `expert` command end to end at a tiny size: a loadable policy and an evaluation JSON that
    names the TRPO settings it ran with."""
    out = tmp_path / "expert"
    argv = [*TINY_EXPERT, "--out", str(out), "--iterations", "2", "--checkpoint-every", "0"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["iterations"] == 2 and evaluation["num_envs"] == 8 and evaluation["max_kl"] == 0.02
    assert evaluation["rollout_length"] == 5 and evaluation["episodes"] == 2
    assert np.isfinite(evaluation["return_mean"])
    _, _, _, meta = policy_io.load_policy(out, task="cartpole")
    assert meta["max_kl"] == 0.02 and meta["trained_by"] == "trpo"


def test_shipped_hopper_expert_in_gymnasium(capsys):
    """The shipped MJX hopper expert loads and hops in gymnasium's own MuJoCo Hopper (no MJX compile):
    its evaluation.json says 1487 +- 77 with the mean action over 20 episodes."""
    expert = assets.expert_path("hopper")
    meta = json.loads((expert / "evaluation.json").read_text())
    assert meta["task"] == "hopper" and meta["episodes"] >= 50 and meta["return_mean"] > 2000
    capsys.readouterr()
    status = cli.main(["eval", "--policy", str(expert), "--env", "gymnasium:Hopper-v5", "--episodes", "2",
                       "--deterministic"])
    assert status == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["return_mean"] > 1000


def test_cli_expert_stops_at_max_seconds_and_resumes_to_the_same_expert(tmp_path, capsys):
    """`--max-seconds` stops after the first evaluation block past the budget and saves the expert as
    it is; `--resume` continues to `--iterations` and ends with the parameters of an uninterrupted run."""
    def expert(out, *extra):
        argv = [*TINY_EXPERT, "--out", str(out), "--iterations", "6", *extra]
        assert cli.main(argv) == 0, capsys.readouterr().err
        return json.loads((out / "evaluation.json").read_text())

    stopped = expert(tmp_path / "a", "--max-seconds", "1e-9")
    assert "stopped at iteration 2/6" in capsys.readouterr().out
    assert (stopped["iterations"], stopped["iterations_planned"], stopped["rollout_length"]) == (2, 6, 5)
    assert stopped["eval_curve"]["iterations"] == [2]
    assert policy_io.read_policy_meta(tmp_path / "a")["iterations"] == 2
    # a run killed before it saved its expert: `--resume --no-training` saves the checkpoint's, training nothing
    _, params_stopped, _, _ = policy_io.load_policy(tmp_path / "a")
    for name in ("evaluation.json", "policy.json"):
        (tmp_path / "a" / name).unlink()
    saved = expert(tmp_path / "a", "--resume", "--no-training")
    assert "restored iteration 2/6" in capsys.readouterr().out
    assert (saved["iterations"], saved["eval_curve"]) == (2, stopped["eval_curve"])
    assert saved["calls"] == stopped["calls"] and saved["return_mean"] == stopped["return_mean"]
    _, params_saved, _, _ = policy_io.load_policy(tmp_path / "a")
    for x, y in zip(jax.tree.leaves(params_stopped), jax.tree.leaves(params_saved), strict=True):
        np.testing.assert_array_equal(x, y)
    assert cli.main([*TINY_EXPERT, "--out", str(tmp_path / "c"), "--no-training"]) == 2
    assert "--no-training" in capsys.readouterr().err and not (tmp_path / "c").exists()
    resumed = expert(tmp_path / "a", "--resume")
    assert resumed["iterations"] == 6 and resumed["eval_curve"]["iterations"] == [2, 4, 6]
    whole = expert(tmp_path / "b")
    assert whole["eval_curve"] == resumed["eval_curve"]
    _, params_a, _, _ = policy_io.load_policy(tmp_path / "a")
    _, params_b, _, _ = policy_io.load_policy(tmp_path / "b")
    for x, y in zip(jax.tree.leaves(params_a), jax.tree.leaves(params_b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_run_training_refuses_a_budget_that_is_not_positive():
    from simile_jax import runner, train

    with pytest.raises(ValueError, match="max_seconds must be > 0"):
        runner.run_training(train.TrainConfig(method="rl", num_envs=2), envs.make("cartpole"), None, seeds=1,
                            max_seconds=0)
