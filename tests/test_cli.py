"""Tests of simile_jax.cli error paths: status 2, one line on stderr, nothing deleted.

No test here trains anything: every refusal comes before the first jitted iteration. The one
success path is `eval` of a small saved policy (a 200-step jitted evaluation).
"""

import json
import shutil
import warnings

import jax
import numpy as np
import pytest

from simile_jax import cli, data, networks, normalizer, policy_io


def write_demos(path, task="cartpole", obs_size=4, action_size=2, k=3, length=20):
    rng = np.random.default_rng(0)
    meta = data.make_metadata(
        task=task,
        episode_length=200,
        observation_size=obs_size,
        action_size=action_size,
        discrete=True,
        expert_score_mean=float(length),
        expert_score_std=0.0,
        seed=0,
    )
    demos = data.demos_from_arrays(
        [rng.normal(size=(length, obs_size)).astype(np.float32) for _ in range(k)],
        [rng.integers(0, action_size, length) for _ in range(k)],
        [np.ones(length) for _ in range(k)],
        meta,
    )
    data.save_demos(path, demos)
    return path


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory):
    return write_demos(tmp_path_factory.mktemp("demos") / "cartpole.npz")


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    policy = networks.make_policy("mlp", 4, 2, True, 8)
    folder = tmp_path_factory.mktemp("policies") / "cartpole_policy"
    policy_io.save_policy(
        folder,
        policy.init(jax.random.key(0)),
        normalizer.init_stats(4),
        task="cartpole",
        kind="mlp",
        hidden_size=8,
        observation_size=4,
        action_size=2,
        discrete=True,
    )
    return folder


def run_error(capsys, argv, *fragments):
    """Runs the CLI, expects status 2 and exactly one stderr line holding every fragment."""
    capsys.readouterr()
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert status == 2, (status, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("simile-jax"), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def train_args(demos, out, env="cartpole", method="gail", *extra):
    return [
        "train",
        "--env",
        env,
        "--method",
        method,
        "--demos",
        demos,
        "--out",
        out,
        "--iterations",
        10,
        "--num-envs",
        8,
        *extra,
    ]


def snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------------------------
# train.
# ---------------------------------------------------------------------------------------------


def test_unknown_env(capsys, demos_file, tmp_path):
    run_error(
        capsys, train_args(demos_file, tmp_path / "out", env="cartpol"), "unknown env 'cartpol'", "cartpole"
    )
    assert not (tmp_path / "out").exists()


def test_unknown_method(capsys, demos_file, tmp_path):
    run_error(
        capsys,
        train_args(demos_file, tmp_path / "out", method="gial"),
        "unknown method 'gial'",
        "gail+simile",
    )
    run_error(
        capsys,
        train_args(demos_file, tmp_path / "out", "cartpole", "dagger", "--simile"),
        "unknown method 'dagger+simile'",
    )
    assert not (tmp_path / "out").exists()


def test_missing_demos_file(capsys, tmp_path):
    missing = tmp_path / "nope.npz"
    run_error(capsys, train_args(missing, tmp_path / "out"), str(missing), "no such file")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "content",
    [b"", b"not a zip file at all", b"PK\x03\x04 truncated zip"],
    ids=["empty", "text", "truncated"],
)
def test_malformed_demos_file(capsys, tmp_path, content):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(content)
    run_error(capsys, train_args(bad, tmp_path / "out"), "demo file", "field 'file'")
    assert bad.read_bytes() == content  # only read


def test_demos_with_wrong_keys(capsys, tmp_path):
    bad = tmp_path / "keys.npz"
    np.savez(bad, obs=np.zeros((1, 2, 4), np.float32))
    run_error(capsys, train_args(bad, tmp_path / "out"), "demo file")


def test_demos_of_another_task(capsys, tmp_path):
    acrobot = write_demos(tmp_path / "acrobot.npz", task="acrobot", obs_size=6, action_size=3)
    run_error(capsys, train_args(acrobot, tmp_path / "out"), "metadata.", "another environment")
    # same spaces, another name
    renamed = write_demos(tmp_path / "gym.npz", task="CartPole-v1")
    run_error(capsys, train_args(renamed, tmp_path / "out"), "metadata.task", "CartPole-v1")
    assert not (tmp_path / "out").exists()


def test_existing_output_folder_without_overwrite(capsys, demos_file, tmp_path):
    out = tmp_path / "results"
    (out / "old").mkdir(parents=True)
    (out / "evaluation.json").write_text('{"final_return": 200}')
    (out / "old" / "metrics.csv").write_text("seed,iteration\n0,1\n")
    before = snapshot(out)
    run_error(capsys, train_args(demos_file, out), str(out), "--overwrite")
    assert snapshot(out) == before  # nothing deleted or changed
    assert sorted(p.name for p in out.iterdir()) == ["evaluation.json", "old"]


@pytest.mark.parametrize("seeds", ["0", "-3", "two"])
def test_bad_seeds(capsys, demos_file, tmp_path, seeds):
    argv = [
        "train",
        "--env",
        "cartpole",
        "--method",
        "gail",
        "--seeds",
        seeds,
        "--demos",
        demos_file,
        "--out",
        tmp_path / "out",
    ]
    run_error(capsys, argv, "--seeds")
    assert not (tmp_path / "out").exists()


def test_bad_options(capsys, demos_file, tmp_path):
    run_error(capsys, ["train", "--env", "cartpole"], "required", "--method")
    run_error(
        capsys,
        train_args(demos_file, tmp_path / "o", "cartpole", "gail", "--iterations", "0"),
        "--iterations",
    )
    for fraction in ("0", "1.5", "nan"):
        run_error(
            capsys,
            train_args(demos_file, tmp_path / "o", "cartpole", "gail", "--fisher-fraction", fraction),
            "--fisher-fraction",
        )
    run_error(capsys, ["frobnicate"], "invalid choice", "frobnicate")
    run_error(capsys, [], "required")
    run_error(
        capsys,
        train_args(demos_file, tmp_path / "o", "cartpole", "gail", "--simile", "--no-simile"),
        "not allowed with",
    )
    run_error(
        capsys,
        train_args(demos_file, tmp_path / "o", "cartpole", "gail+simile", "--fusion-reward", "sum"),
        "--fusion-reward",
    )


def test_fusion_reward_reaches_the_config(monkeypatch, demos_file, tmp_path):
    """The parser's choices are the library's, and the option is passed on to the run."""
    from typing import get_args

    from simile_jax import runner, switches

    seen = {}

    def fake_train_imitation(*args, **kwargs):
        seen.update(kwargs)
        return {"task": "cartpole", "method": "gail+simile", "seeds": 1, "final_return": 0.0}

    monkeypatch.setattr(runner, "train_imitation", fake_train_imitation)
    for choice in get_args(switches.FusionReward):
        argv = train_args(demos_file, tmp_path / choice, "cartpole", "gail+simile", "--fusion-reward", choice)
        assert cli.main([str(a) for a in argv]) == 0
        assert seen["fusion_reward"] == choice


# ---------------------------------------------------------------------------------------------
# The other commands.
# ---------------------------------------------------------------------------------------------


def test_compare_unknown_method(capsys, demos_file, tmp_path):
    run_error(
        capsys,
        ["compare", "--demos", demos_file, "--methods", "bc", "gial", "--out", tmp_path / "c"],
        "unknown method 'gial'",
    )
    assert not (tmp_path / "c").exists()


def test_expert_refuses_a_folder_holding_a_policy(capsys, policy_dir):
    before = snapshot(policy_dir)
    run_error(
        capsys, ["expert", "--env", "cartpole", "--out", policy_dir, "--iterations", 1], "already holds"
    )
    assert snapshot(policy_dir) == before


@pytest.mark.parametrize("value", ["0", "-0.01", "nan", "inf"])
def test_expert_refuses_a_kl_bound_that_is_not_positive(capsys, tmp_path, value):
    run_error(capsys, ["expert", "--env", "cartpole", "--out", tmp_path / "e", "--max-kl", value], "--max-kl")
    assert not (tmp_path / "e").exists()


def test_demos_refuses_an_existing_file(capsys, demos_file, policy_dir):
    before = demos_file.read_bytes()
    run_error(
        capsys,
        ["demos", "--env", "cartpole", "--expert", policy_dir, "--trajectories", 2, "--out", demos_file],
        "exists",
        "--overwrite",
    )
    assert demos_file.read_bytes() == before


def test_demos_with_an_expert_of_another_task(capsys, policy_dir, tmp_path):
    run_error(
        capsys,
        [
            "demos",
            "--env",
            "acrobot",
            "--expert",
            policy_dir,
            "--trajectories",
            2,
            "--out",
            tmp_path / "d.npz",
        ],
        "holds a policy for 'cartpole', not 'acrobot'",
    )
    assert not (tmp_path / "d.npz").exists()


def test_eval_errors(capsys, policy_dir, tmp_path):
    run_error(capsys, ["eval", "--policy", tmp_path / "none", "--env", "cartpole"], "policy.json is missing")
    run_error(capsys, ["eval", "--policy", policy_dir, "--env", "acrobot"], "holds a policy for 'cartpole'")
    run_error(capsys, ["eval", "--policy", policy_dir, "--env", "cartpoles"], "unknown env 'cartpoles'")
    garbled = tmp_path / "garbled"
    garbled.mkdir()
    (garbled / "policy.json").write_text("{not json")
    run_error(capsys, ["eval", "--policy", garbled, "--env", "cartpole"], "not valid JSON")


def test_eval_success(capsys, policy_dir):
    capsys.readouterr()
    status = cli.main(
        ["eval", "--policy", str(policy_dir), "--env", "cartpole", "--episodes", "4", "--seed", "1"]
    )
    out, _ = capsys.readouterr()
    assert status == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["episodes"] == 4 and result["env"] == "cartpole"
    # a near-uniform random policy on cartpole: short episodes, at least 1 step each
    assert 1.0 <= result["return_mean"] < 100.0 and result["return_std"] > 0


def test_eval_of_the_shipped_cartpole_expert(capsys):
    from simile_jax import assets

    expert = assets.expert_path("cartpole")
    capsys.readouterr()
    status = cli.main(
        ["eval", "--policy", str(expert), "--env", "cartpole", "--episodes", "8", "--deterministic"]
    )
    out, _ = capsys.readouterr()
    assert status == 0
    assert json.loads(out.strip().splitlines()[-1])["return_mean"] >= 195.0


def test_shipped_demos_of_another_task(capsys, tmp_path):
    from simile_jax import assets

    acrobot = assets.demos_path("acrobot")
    run_error(capsys, train_args(acrobot, tmp_path / "out"), "acrobot", "another environment")
    assert not (tmp_path / "out").exists()


def test_eval_in_gymnasium_of_the_shipped_cartpole_expert(capsys):
    from simile_jax import assets

    capsys.readouterr()
    status = cli.main(["eval", "--policy", str(assets.expert_path("cartpole")), "--env", "gymnasium:CartPole-v1",
                       "--max-steps", "200", "--episodes", "3", "--deterministic"])
    out, _ = capsys.readouterr()
    assert status == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["env"] == "gymnasium:CartPole-v1" and result["return_mean"] == 200.0


def test_evaluate_in_gymnasium_configures_the_env_before_its_first_reset():
    from simile_jax import assets
    from simile_jax.envs import gym_native

    policy, params, stats, meta = policy_io.load_policy(assets.expert_path("cartpole"))
    run = lambda configure: gym_native.evaluate_in_gymnasium(policy, params, stats, meta, "CartPole-v1", 2, 0,
                                                             max_steps=200, deterministic=True, configure=configure)
    seen = []
    assert run(lambda env: seen.append(env) or env).tolist() == [200.0, 200.0] and len(seen) == 1
    no_push = lambda env: setattr(env.unwrapped, "force_mag", 0.0) or env  # the expert cannot balance the pole
    assert run(no_push).max() < 100


@pytest.fixture
def hopper_policy_dir(tmp_path):
    """A random MLP policy of hopper's sizes (11 observations, 3 continuous actions)."""
    policy = networks.make_policy("mlp", 11, 3, False, hidden_size=8)
    return policy_io.save_policy(tmp_path / "hopper", policy.init(jax.random.key(0)), normalizer.init_stats(11),
                                 task="hopper", kind="mlp", hidden_size=8, observation_size=11, action_size=3,
                                 discrete=False)


def test_eval_in_gymnasium_mujoco(capsys, hopper_policy_dir):
    """A continuous policy runs in gymnasium's own MuJoCo Hopper (the reference for our MJX hopper)."""
    capsys.readouterr()
    status = cli.main(["eval", "--policy", str(hopper_policy_dir), "--env", "gymnasium:Hopper-v5", "--episodes", "2"])
    out, _ = capsys.readouterr()
    assert status == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["episodes"] == 2 and np.isfinite(result["return_mean"]) and result["return_mean"] > 0


def test_eval_in_gymnasium_passes_gym_kwargs(capsys):
    """`--gym-kwargs` reaches gymnasium.make: Ant-v5 observes 105 values by default, 27 (ours) without
    the contact forces, so the shipped ant expert runs there only with the keyword."""
    from simile_jax import assets

    argv = ["eval", "--policy", str(assets.expert_path("ant")), "--env", "gymnasium:Ant-v5", "--episodes", "1",
            "--deterministic"]
    run_error(capsys, argv, "the policy sees 27 observations", "(105,)")
    status = cli.main(argv + ["--gym-kwargs", '{"include_cfrc_ext_in_observation": false}'])
    out, _ = capsys.readouterr()
    assert status == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["episodes"] == 1 and np.isfinite(result["return_mean"])


@pytest.mark.parametrize("value, message", [
    ("{bad", "must be a JSON object, got '{bad'"),
    ("[1]", "must be a JSON object"),
])
def test_gym_kwargs_that_are_not_a_json_object(capsys, hopper_policy_dir, value, message):
    run_error(capsys, ["eval", "--policy", hopper_policy_dir, "--env", "gymnasium:Hopper-v5", "--gym-kwargs", value],
              "--gym-kwargs", message)


def test_eval_in_gymnasium_errors(capsys, monkeypatch, policy_dir, hopper_policy_dir):
    import gymnasium

    run_error(capsys, ["eval", "--policy", policy_dir, "--env", "gymnasium:Hopper-v5"],
              "the policy sees 4 observations and has 2 discrete actions; gymnasium:Hopper-v5 has observations "
              "of shape (11,)")
    # gymnasium warns before refusing Hopper-v0; outside pytest that warning is printed, so none may escape
    with warnings.catch_warnings(record=True) as escaped:
        warnings.simplefilter("always")
        run_error(capsys, ["eval", "--policy", hopper_policy_dir, "--env", "gymnasium:Hopper-v0"],
                  "gymnasium cannot make 'Hopper-v0'")
    assert not escaped, [str(w.message) for w in escaped]
    run_error(capsys, ["eval", "--policy", hopper_policy_dir, "--env", "gymnasium:Hopper-v5", "--gym-kwargs",
                       '{"bogus": 1}'], "gymnasium cannot make 'Hopper-v5' with --gym-kwargs {\"bogus\": 1}", "bogus")
    run_error(capsys, ["eval", "--policy", hopper_policy_dir, "--env", "hopper", "--gym-kwargs", "{}"],
              "--gym-kwargs applies to gymnasium:ENV_ID only")

    for error in (gymnasium.error.DependencyNotInstalled("MuJoCo is not installed"),
                  ModuleNotFoundError("No module named 'imageio'")):  # what gymnasium raises without imageio
        def missing(*args, error=error, **kwargs):
            raise error

        monkeypatch.setattr(gymnasium, "make", missing)
        run_error(capsys, ["eval", "--policy", hopper_policy_dir, "--env", "gymnasium:Hopper-v5"],
                  str(error), "pip install 'simile-jax[gymnasium-mujoco]'")


# ---------------------------------------------------------------------------------------------
# Mistakes refused before anything is written (found by trying them one by one, 2026-12-18).
# ---------------------------------------------------------------------------------------------


def test_an_output_path_that_is_a_file(capsys, demos_file, policy_dir, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    run_error(capsys, train_args(demos_file, afile), "is a file, not a folder")
    run_error(capsys, ["compare", "--demos", demos_file, "--methods", "bc", "--out", afile], "is a file")
    run_error(capsys, ["expert", "--env", "cartpole", "--out", afile, "--iterations", 1], "is a file")
    run_error(capsys, ["reproduce", "--quick", "--tasks", "cartpole", "--out", afile], "is a file")
    folder = tmp_path / "folder"
    folder.mkdir()
    for extra in ([], ["--overwrite"]):
        run_error(capsys, ["demos", "--env", "cartpole", "--expert", policy_dir, "--trajectories", 2, "--out",
                           folder, *extra], "is a folder; name a file")
    assert afile.read_text() == "keep me" and not any(folder.iterdir())


def test_expert_refuses_a_folder_holding_other_files(capsys, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "evaluation.json").write_text('{"final_return": 200}')
    before = snapshot(out)
    run_error(capsys, ["expert", "--env", "cartpole", "--out", out, "--iterations", 1], "already holds files")
    assert snapshot(out) == before


def test_resuming_a_whole_rollout_window_checkpoint_says_how_to_resume_it():
    """A MuJoCo SIMILE checkpoint from before the 5-step default (classifier_window 0) refuses the default
    reading, and the error names the option and the method that resume it; other mismatches keep their
    message."""
    from simile_jax import checkpoint

    err = checkpoint.CheckpointError("x/180 was written by another run (...)", {"classifier_window": (0, 5)})
    hinted = str(cli._with_window_hint(err, "halfcheetah", "gail+simile"))
    assert hinted.startswith("x/180 was written") and "resume it with --classifier-window 0 (or --method " \
        "gail+simile-rollout-window)" in hinted
    assert "--method irl+simile-rollout-window" in str(cli._with_window_hint(err, "hopper-po", "irl+simile"))
    assert cli._with_window_hint(err, "cartpole", "gail+simile") is err  # the classic tasks' default is 0 still
    assert cli._with_window_hint(err, "hopper", "gail+simile-order-free") is err  # no such method to name
    other = checkpoint.CheckpointError("...", {"num_envs": (8, 16)})
    assert cli._with_window_hint(other, "hopper", "gail+simile") is other
    args = cli._build_parser().parse_args(["train", "--env", "hopper", "--method", "gail+simile", "--demos", "d",
                                           "--out", "o", "--classifier-window", "0"])
    assert args.classifier_window == 0  # which config_for keeps (tests/test_methods.py)


def test_resume_of_a_finished_run_is_refused(capsys, demos_file, tmp_path):
    out = tmp_path / "run"
    (out / "checkpoints" / "10").mkdir(parents=True)  # the saved steps, as checkpoint.steps_in lists them
    (out / "evaluation.json").write_text('{"iterations": 10, "iterations_planned": 10}')
    before = snapshot(out)
    run_error(capsys, train_args(demos_file, out, "cartpole", "gail", "--resume"),
              "has finished its 10 iterations", "last checkpoint is iteration 10", "nothing to resume")
    run_error(capsys, ["expert", "--env", "cartpole", "--out", out, "--iterations", 10, "--resume"],
              "has finished its 10 iterations")
    assert snapshot(out) == before


@pytest.mark.parametrize("method, flag", [("gail+lstm-policy", "--simile"), ("gail+simile", "--no-simile"),
                                          ("irl+simile", "--simile")])
def test_simile_flag_with_a_method_naming_its_variant(capsys, demos_file, tmp_path, method, flag):
    run_error(capsys, train_args(demos_file, tmp_path / "o", "cartpole", method, flag), flag, "drop the flag")
    assert not (tmp_path / "o").exists()


def test_options_a_method_does_not_use(capsys, demos_file, tmp_path):
    out = tmp_path / "o"
    run_error(capsys, train_args(demos_file, out, "cartpole", "bc"), "--iterations, --num-envs do nothing with bc")
    run_error(capsys, ["train", "--env", "cartpole", "--method", "bc", "--demos", demos_file, "--out", out,
                       "--checkpoint-without-envs"], "--checkpoint-without-envs does nothing with bc")
    run_error(capsys, train_args(demos_file, out, "cartpole", "gail", "--fusion-reward", "uniform"),
              "gail has no AdaBoost fusion", "gail+simile")
    assert not out.exists()


@pytest.mark.parametrize("extra, fragment", [
    (["--classifier-window", 7], "classifier_window must divide rollout_length (50)"),
    (["--num-envs", 3], "num_envs * rollout_length (150) must be a multiple of value_minibatches"),
])
def test_impossible_config_is_refused_before_the_output_folder_is_made(capsys, demos_file, tmp_path, extra, fragment):
    out = tmp_path / "o"
    run_error(capsys, train_args(demos_file, out, "cartpole", "gail") + extra + ["--rollout-length", 50],
              "gail on cartpole: " + fragment)
    assert not out.exists()


def test_iterations_not_a_multiple_of_the_evaluation_interval(capsys, demos_file, tmp_path):
    argv = train_args(demos_file, tmp_path / "o")
    argv[argv.index("--iterations") + 1] = 15
    run_error(capsys, argv, "--iterations (15) must be a multiple", "(10 iterations; --eval-every)")
    run_error(capsys, argv + ["--eval-every", 4], "(4 iterations; --eval-every), e.g. 16")
    run_error(capsys, ["compare", "--demos", demos_file, "--iterations", 1, "--out", tmp_path / "c"],
              "(10 iterations, which compare does not change), e.g. 10")
    assert not (tmp_path / "o").exists() and not (tmp_path / "c").exists()


def test_values_that_are_not_numbers_or_seeds(capsys, demos_file, policy_dir, tmp_path):
    line = run_error(capsys, train_args(demos_file, tmp_path / "o", "cartpole", "gail", "--num-envs", "abc"),
                     "--num-envs", "must be an integer, got 'abc'")
    assert "_positive_int" not in line
    run_error(capsys, train_args(demos_file, tmp_path / "o", "cartpole", "gail", "--fisher-fraction", "x"),
              "must be a number, got 'x'")
    run_error(capsys, ["eval", "--policy", policy_dir, "--env", "gymnasium:CartPole-v1", "--seed", "-1"],
              "--seed", "must be >= 0")
    run_error(capsys, ["demos", "--env", "cartpole", "--expert", policy_dir, "--trajectories", 1, "--out",
                       tmp_path / "d.npz"], "--trajectories", "70/30")
    assert not (tmp_path / "o").exists() and not (tmp_path / "d.npz").exists()


def test_eval_of_a_training_run_folder_points_to_its_policies(capsys, policy_dir, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(policy_dir, run_dir / "policies" / "seed_0")
    run_error(capsys, ["eval", "--policy", run_dir, "--env", "cartpole"], "policy.json is missing",
              str(run_dir / "policies" / "seed_0"))


@pytest.mark.parametrize("index", ["[]", "{}", '{"runs": 3}', "{runs", None])
def test_report_of_a_folder_that_is_not_a_reproduce_index(capsys, tmp_path, index):
    results = tmp_path / "results"
    results.mkdir()
    if index is not None:
        (results / "index.json").write_text(index)
        run_error(capsys, ["report", results], str(results / "index.json"), "is not an index")
    else:
        run_error(capsys, ["report", results], "holds no index.json")


def test_report_into_a_folder_is_refused_before_figures_are_made(capsys, tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "index.json").write_text('{"runs": []}')
    (tmp_path / "r2").mkdir()
    run_error(capsys, ["report", results, "--out", tmp_path / "r2"], "is a folder; name the markdown file")
    assert not (tmp_path / "figures").exists() and not any((tmp_path / "r2").iterdir())
