"""experiments/sweep.py: one traced hyperparameter, every (value, seed) pair in one program."""

import csv
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import sweep  # noqa: E402


def test_a_mujoco_task_needs_demos(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep.main(["--task", "hopper", "--param", "classifier_lr", "--values", "1e-4", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2
    assert "--demos FILE is needed for hopper" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()  # refused before anything was written


def test_a_small_sweep_writes_one_result_per_value(tmp_path):
    out = tmp_path / "s"
    sweep.main(["--task", "cartpole", "--method", "gail", "--param", "classifier_lr", "--values", "1e-3", "1e-4",
                "--seeds", "2", "--num-envs", "4", "--num-iterations", "4", "--eval-every", "2",
                "--set", "classifier_steps=2", "--out", str(out)])
    summary = json.loads((out / "sweep.json").read_text())
    assert [r["value"] for r in summary["results"]] == [1e-3, 1e-4]
    assert summary["config"]["num_envs"] == 4 and summary["config"]["eval_every"] == 2
    assert summary["config"]["classifier_steps"] == 2
    for r in summary["results"]:
        assert r["eval_iterations"] == [2, 4]
        assert len(r["final_return"]["values"]) == 2
        assert all(0.0 < x <= 200.0 for x in r["final_return"]["values"])
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(float(r["value"]), int(r["seed"]), int(r["iteration"])) for r in rows] == [
        (v, s, i) for v in (1e-3, 1e-4) for s in (0, 1) for i in (1, 2, 3, 4)]
    # seed s has the same key under every value: its first rollout (before any update) is the same
    first = {(float(r["value"]), int(r["seed"])): r for r in rows if r["iteration"] == "1"}
    for s in (0, 1):
        assert first[(1e-3, s)]["entropy"] == first[(1e-4, s)]["entropy"]
    assert first[(1e-3, 0)]["entropy"] != first[(1e-3, 1)]["entropy"]
    assert len({r["classifier/loss"] for r in rows if r["iteration"] == "4"}) == 4  # the four runs differ


def test_set_fixes_other_fields_and_refuses_unknown_ones(tmp_path, capsys):
    parser = sweep.argparse.ArgumentParser()
    assert sweep._parse_fixed(parser, ["classifier_steps=1", "fisher_fraction=0.5", "policy=lstm"]) == {
        "classifier_steps": 1, "fisher_fraction": 0.5, "policy": "lstm"}
    for bad, message in (("classifier_step=1", "expected FIELD=VALUE"), ("classifier_steps", "expected FIELD=VALUE"),
                         ("classifier_steps=one", "'one' is not a int"),
                         ("num_envs=8", "num_envs has its own option; use --num-envs"),
                         ("method=rl", "method has its own option; use --method"),
                         ("classifier_lr=1e-2", "classifier_lr has its own option; use --param/--values")):
        with pytest.raises(SystemExit):
            sweep.main(["--task", "cartpole", "--param", "classifier_lr", "--values", "1e-4", "--set", bad,
                        "--out", str(tmp_path / "s")])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sweep.main(["--task", "cartpole", "--method", "bc", "--param", "classifier_lr", "--values", "1e-4",
                    "--out", str(tmp_path / "s")])
    assert "invalid choice: 'bc'" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_an_rl_sweep_trains_on_the_true_reward(tmp_path):
    out = tmp_path / "s"
    sweep.main(["--task", "cartpole", "--method", "rl+lstm", "--param", "cg_damping", "--values", "0.1", "0.01",
                "--seeds", "1", "--num-envs", "4", "--num-iterations", "2", "--eval-every", "2", "--out", str(out)])
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["config"]["method"] == "rl" and summary["config"]["policy"] == "lstm"
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and "classifier/loss" not in rows[0]  # no classifier was trained


def test_the_lstm_without_its_previous_action_is_a_different_policy(tmp_path):
    from experiments import lstm_without_prev_action
    from simile_jax import networks

    args = ["--task", "cartpole", "--method", "rl+lstm", "--param", "cg_damping", "--values", "0.1", "--seeds", "1",
            "--num-envs", "4", "--num-iterations", "2", "--eval-every", "2"]
    encode, make_policy = networks.encode_action, networks.make_policy
    sweep.main(args + ["--out", str(tmp_path / "with")])
    lstm_without_prev_action.main(args + ["--out", str(tmp_path / "without")])
    assert networks.encode_action is encode and networks.make_policy is make_policy  # restored

    def entropies(name):
        with open(tmp_path / name / "metrics.csv") as f:
            return [r["entropy"] for r in csv.DictReader(f)]

    # the same keys, so the runs differ only where the LSTM reads a_{t-1}: from the first rollout on
    assert len(entropies("with")) == len(entropies("without")) == 2
    assert entropies("with")[0] != entropies("without")[0]
    for refused in (["--method", "gail"], ["--method", "rl"], ["--method"]):  # MLP policies; no value
        with pytest.raises(SystemExit) as exc:
            lstm_without_prev_action.main(["--task", "cartpole", "--param", "cg_damping", "--values", "0.1",
                                           "--out", str(tmp_path / "refused"), *refused])
        said = str(exc.value)
        assert "pass --method with an LSTM policy:" in said and "rl+lstm" in said and "gail+simile," in said
    assert not (tmp_path / "refused").exists()


def test_only_the_policy_loses_its_previous_action():
    import jax
    import jax.numpy as jnp

    from experiments import lstm_without_prev_action
    from simile_jax import networks

    encode = networks.encode_action
    lstm = networks.make_policy("lstm", 3, 2, False, hidden_size=8)
    zeroed = lstm_without_prev_action.without_prev_action(lstm)
    params = lstm.init(jax.random.PRNGKey(0))
    carry, obs, reset = lstm.initial_carry(1), jnp.ones((1, 3)), jnp.array([False])

    def mean(policy, prev_action):
        return policy.step(params, carry, obs, jnp.asarray([prev_action]), reset)[1].mean

    assert not jnp.allclose(mean(lstm, [0.5, -0.5]), mean(lstm, [0.0, 0.0]))  # the plain LSTM reads a_{t-1}
    assert jnp.array_equal(mean(zeroed, [0.5, -0.5]), mean(lstm, [0.0, 0.0]))  # the zeroed one sees 0
    assert networks.encode_action is encode  # what else encodes actions (the classifier) still sees them
    allowed = lstm_without_prev_action.LSTM_POLICY_METHODS
    assert {"rl+lstm", "gail+lstm-policy", "gail+simile", "irl+simile"} <= set(allowed)
    assert not {"rl", "gail", "irl", "gail+lstm-classifier"} & set(allowed)
