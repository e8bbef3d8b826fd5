"""Mistakes a user makes when calling the library's functions from their own code: each is refused at
once (at trace time under `jit`) with a message naming what was wrong, not met by an XLA shape error
later or by a silently wrong result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import (
    adaboost,
    advantages,
    bc,
    configs,
    data,
    distributions,
    envs,
    networks,
    reproduce,
    runner,
    train,
    trpo,
)


def make_demos(task="cartpole", obs_size=4, action_size=2, k=3, length=12):
    rng = np.random.default_rng(0)
    meta = data.make_metadata(task=task, episode_length=200, observation_size=obs_size, action_size=action_size,
                              discrete=True, expert_score_mean=12.0, expert_score_std=0.0, seed=0)
    return data.demos_from_arrays([rng.normal(size=(length, obs_size)).astype(np.float32) for _ in range(k)],
                                  [rng.integers(0, action_size, length) for _ in range(k)],
                                  [np.ones(length) for _ in range(k)], meta)


SMALL = dict(num_envs=4, rollout_length=10, num_iterations=2, eval_every=2, hidden_size=8, value_minibatches=2)


@pytest.mark.parametrize("obs_size, action_size, field", [(4, 3, "action_size"), (6, 2, "observation_size")])
def test_demos_of_other_spaces_are_refused_by_the_builders(obs_size, action_size, field):
    env = envs.make("cartpole")
    demos = make_demos("acrobot", obs_size, action_size)
    with pytest.raises(data.DemoFormatError, match=f"expert_data's demos.*{field}"):
        train.expert_data(demos, env)
    with pytest.raises(data.DemoFormatError, match=f"make_bc's train_demos.*{field}"):
        bc.make_bc(bc.BCConfig(num_steps=2, eval_every=1), env, demos, demos)
    with pytest.raises(data.DemoFormatError, match="actions"):  # a bare Demos with float actions
        train.expert_data(make_demos().replace(actions=np.zeros((3, 12), np.float32)), env)
    renamed = make_demos("my-cartpole")  # the same spaces under another name serve
    train.expert_data(renamed, env)


def test_imitation_without_demonstrations_is_refused():
    env = envs.make("cartpole")
    trainer = train.make_trainer(train.TrainConfig(**SMALL), env)
    state = jax.eval_shape(trainer.init, jax.random.key(0))
    with pytest.raises(ValueError, match="method 'gail' imitates demonstrations: pass them as expert"):
        jax.eval_shape(trainer.iteration, state)
    with pytest.raises(ValueError, match="expert_data needs the demonstrations"):
        train.expert_data(None, env)


@pytest.mark.parametrize("change, message", [
    (dict(num_envs="4"), "num_envs must be an integer, got '4'"), (dict(num_envs=4.5), "num_envs must be an integer"),
    (dict(hidden_size=8.7), "hidden_size must be an integer"), (dict(gamma="0.99"), "gamma must be a number"),
    (dict(init_log_std=float("nan")), "init_log_std must be finite"),
    (dict(classifier_weight_decay=-1.0), "classifier_weight_decay must be >= 0"),
    (dict(expert_score=0.0, random_score=0.0), "expert_score and random_score are both 0.0"),
])
def test_train_config_values(change, message):
    with pytest.raises(ValueError, match=message):
        train.validate_config(train.TrainConfig(**change))
    train.validate_config(train.TrainConfig(max_kl=jnp.array([0.01, 0.02])))  # an array leaf, to vmap over


@pytest.mark.parametrize("change, message", [
    (dict(eval_every=0), "eval_every must be an integer >= 1"), (dict(num_steps=0), "num_steps must be"),
    (dict(num_steps=3, eval_every=2), r"num_steps \(3\) must be a multiple of eval_every \(2\)"),
    (dict(batch_size=0), "batch_size must be"), (dict(policy="gru"), "unknown policy 'gru'"),
    (dict(learning_rate=0.0), "learning_rate must be > 0"),
])
def test_bc_config_values(change, message):
    with pytest.raises(ValueError, match=message):
        bc.validate_config(bc.BCConfig(**change))


def test_network_inputs_of_the_wrong_shape():
    policy = networks.make_policy("lstm", 4, 2, True, 8)
    params = policy.init(jax.random.key(0))
    obs, prev, reset = jnp.zeros((5, 3, 4)), jnp.zeros((5, 3), jnp.int32), jnp.zeros((5, 3))
    policy.sequence(params, policy.initial_carry(3), obs, prev, reset)
    for args, message in (((obs[0], prev[0], reset[0]), r"obs must be \[T, B, 4\]"),
                          ((jnp.zeros((5, 3, 6)), prev, reset), r"observation_size 4\), got shape \[5, 3, 6\]"),
                          ((obs, prev.astype(jnp.float32), reset), "discrete actions must be integers"),
                          ((obs, prev[..., None], reset), r"actions must be \[5, 3\]"),
                          ((obs, prev, reset[0]), r"reset must be \[5, 3\]")):
        with pytest.raises(ValueError, match=message):
            policy.sequence(params, policy.initial_carry(3), *args)
    with pytest.raises(ValueError, match="the carry must have the obs' batch of 3"):
        policy.sequence(params, policy.initial_carry(2), obs, prev, reset)
    with pytest.raises(ValueError, match=r"Policy.step: obs must be \[B, 4\]"):
        policy.step(params, policy.initial_carry(3), obs, prev, reset)
    clf = networks.make_classifier("mlp", 4, 2, False, 8)
    with pytest.raises(ValueError, match=r"Classifier.sequence: continuous actions must be \[5, 3, 2\]"):
        clf.sequence(clf.init(jax.random.key(1)), clf.initial_carry(3), obs, jnp.zeros((5, 3, 1)), reset)


def test_distribution_actions_of_the_wrong_kind():
    with pytest.raises(ValueError, match="categorical log_prob: actions must be integers"):
        distributions.categorical.log_prob(jnp.zeros((3, 2)), jnp.array([0.0, 1.0, 0.7]))
    gauss = distributions.GaussianParams(jnp.zeros((3, 1)), jnp.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"must end in the action size 1 .* got shape \[3\]"):
        distributions.diag_gaussian.log_prob(gauss, jnp.array([0.5, 1.0, 2.0]))
    np.testing.assert_allclose(distributions.diag_gaussian.log_prob(gauss, jnp.array([[0.5], [1.0], [2.0]])),
                               -0.5 * np.array([0.25, 1.0, 4.0]) - 0.5 * np.log(2 * np.pi), rtol=1e-6)


def test_gae_adaboost_and_trpo_shapes_and_configs():
    tb = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match=r"batched_gae: .* value_tb \[3, 5\]"):
        advantages.batched_gae(tb, tb, tb.T, tb, tb, 0.95)
    with pytest.raises(ValueError, match="batched_gae"):
        advantages.batched_gae(tb[:, 0], tb[:, 0], tb[:, 0], tb[:, 0], tb[:, 0], 0.95)
    with pytest.raises(ValueError, match=r"alphas \[W\]"):
        adaboost.fuse(jnp.zeros((4, 6)), jnp.ones(3), jnp.ones((4, 6)))
    with pytest.raises(ValueError, match=r"alphas \[W\]"):
        adaboost.step_weights(jnp.ones((2, 3)))
    for change, message in ((dict(cg_iters=0), "cg_iters must be an integer >= 1"),
                            (dict(max_kl=-1.0), "max_kl must be > 0"),
                            (dict(backtrack_ratio=1.5), r"backtrack_ratio must be in \(0, 1\)")):
        with pytest.raises(ValueError, match=message):
            trpo.check_config(trpo.TRPOConfig(**change))
    with pytest.raises(ValueError, match="iters must be >= 0"):
        trpo.conjugate_gradient(lambda v: v, jnp.ones(3), iters=-1)
    with pytest.raises(ValueError, match="matvec must return a pytree shaped like b"):
        trpo.conjugate_gradient(lambda v: {"x": v["x"], "y": v["x"]}, {"x": jnp.ones(3)}, iters=2)
    with pytest.raises(ValueError, match="matvec must return a pytree shaped like b"):
        trpo.conjugate_gradient(lambda v: jnp.concatenate([v, v]), jnp.ones(3), iters=2)


def test_runner_arguments():
    env = envs.make("cartpole")
    with pytest.raises(ValueError, match="unknown task 'cartpol'"):
        configs.config_for("cartpol", "gail", env, None)
    with pytest.raises(ValueError, match="env 'cartpole' is not task 'acrobot'"):
        runner.train_imitation("acrobot", "gail", env, make_demos(), 1, None)
    for seeds in (0, -1, 1.5):
        with pytest.raises(ValueError, match="seeds must be an integer >= 1"):
            runner.run_training(train.TrainConfig(method="rl", **SMALL), env, None, seeds=seeds)
    with pytest.raises(ValueError, match="chunk_evals must be an integer >= 1"):
        runner.run_training(train.TrainConfig(method="rl", **SMALL), env, None, seeds=1, chunk_evals=0)


@pytest.mark.parametrize("extra, message", [
    ("shifted = { cartpole = { masspole = 0.2 } }", "'shifted' must be a table of task = a list"),
    ("shifted = [1]", "'shifted' must be a table"),
    ("iterations = { cartpole = 15 }\neval_every = { cartpole = 10 }",
     r"cartpole / gail: num_iterations \(15\) must be a multiple of eval_every \(10\)"),
    ("classifier_window = { cartpole = 7 }", "cartpole / gail: classifier_window must divide rollout_length"),
])
def test_grid_runs_that_could_not_start_are_refused_when_loaded(tmp_path, extra, message):
    path = tmp_path / "grid.toml"
    path.write_text(f"[quick]\ntasks = ['cartpole']\nmethods = ['bc', 'gail']\n{extra}\n")
    with pytest.raises(ValueError, match=message):
        reproduce.load_grid(path, "quick")


@pytest.mark.parametrize("name, override, message", [
    ("cartpole", dict(masspole=-1.0), "masspole of 'cartpole' must be > 0, got -1.0"),
    ("cartpole", dict(masspole="x"), "masspole of 'cartpole' must be a finite number, got 'x'"),
    ("cartpole", dict(length=float("inf")), "must be a finite number"),
    ("cartpole", dict(sutton_barto_reward=1), "must be True or False"),
    ("acrobot-po", dict(link_mass_2=0.0), "link_mass_2 of 'acrobot' must be > 0"),
    ("acrobot", dict(book_or_nips=3), "must be a string"),
])
def test_classic_override_values(name, override, message):
    with pytest.raises(ValueError, match=message):
        envs.make(name, **override)
    valid = {"masspole": 0.5, "length": 1, "sutton_barto_reward": True, "link_mass_2": 2.0, "book_or_nips": "nips"}
    key = next(iter(override))
    envs.make(name, **{key: valid[key]})  # the same override with a valid value is taken


def test_save_policy_and_from_gymnasium_arguments(tmp_path):
    from simile_jax import normalizer, policy_io

    policy = networks.make_policy("mlp", 4, 2, True, 8)
    with pytest.raises(ValueError, match="unknown kind 'gru'"):
        policy_io.save_policy(tmp_path / "p", policy.init(jax.random.key(0)), normalizer.init_stats(4), task="cartpole",
                              kind="gru", hidden_size=8, observation_size=4, action_size=2, discrete=True)
    assert not (tmp_path / "p").exists()
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        data.from_gymnasium("CartPole-v1", lambda obs: 0, 1, max_steps=0)


def test_env_step_refuses_a_float_discrete_action():
    env = envs.make("cartpole")
    state = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"discrete action must be an integer in \[0, 2\), got dtype float32"):
        env.step(state, jnp.float32(0.7))
    env.step(state, 1)



@pytest.mark.parametrize("task", ["cartpole", "acrobot", "mountaincar"])
def test_env_step_reads_an_out_of_range_discrete_action_as_its_nearest(task):
    env = envs.make(task)
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    for outside, nearest in ((env.action_size + 4, env.action_size - 1), (-3, 0)):
        got, want = step(state, jnp.int32(outside)), step(state, jnp.int32(nearest))
        np.testing.assert_array_equal(got.obs, want.obs)
        np.testing.assert_array_equal(got.reward, want.reward)

def test_counts_are_python_or_numpy_integers_never_bools_or_floats():
    from simile_jax import checks

    assert all(checks.is_count(v) for v in (1, 7, np.int32(3), np.int64(1)))
    assert not any(checks.is_count(v) for v in (0, -2, True, np.bool_(True), 2.0, np.float32(2), "3", None))
    assert checks.is_int(0) and checks.is_int(np.int64(-1)) and not checks.is_int(False)
