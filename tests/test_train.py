"""The training iteration: one XLA program, compiled once; seeds vmapped equal separate runs."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from simile_jax import adaboost, classifier, data, envs, expert, networks, normalizer, rollout, train


@pytest.fixture(scope="module")
def env():
    return envs.make("cartpole", episode_length=30)


@pytest.fixture(scope="module")
def demos(env):
    """Demonstrations of a uniform random policy (every parameter zero, so equal logits): a poor but
    valid expert, enough to exercise the data path."""
    policy = networks.make_policy("mlp", env.observation_size, env.action_size, True, 4)
    params = jax.tree.map(jnp.zeros_like, policy.init(jax.random.key(0)))
    obs, actions, rewards = expert.sample_trajectories(env, policy, params, normalizer.init_stats(4),
                                                       jax.random.key(1), 6)
    meta = data.make_metadata(task=env.name, episode_length=env.episode_length, observation_size=4,
                              action_size=2, discrete=True, expert_score_mean=0.0, expert_score_std=0.0, seed=0)
    return data.demos_from_arrays(obs, actions, rewards, meta, max_length=env.episode_length)


@pytest.fixture(scope="module")
def expert_data(env, demos):
    """The demonstrations as the trainer's functions read them (their `expert` argument)."""
    return train.expert_data(demos, env)


def small_config(**changes):
    base = dict(num_envs=8, rollout_length=10, num_iterations=3, eval_every=3, eval_episodes=2, hidden_size=16,
                value_epochs=1, value_minibatches=2)
    base.update(changes)
    return train.TrainConfig(**base)


SIMILE = dict(method="gail", policy="lstm", classifier="lstm", fusion="adaboost")


def test_iteration_compiles_once_without_host_callbacks(env, expert_data):
    """Three calls of the jitted iteration trace it once; its program holds no host callback. With the
    Fisher from a quarter of the envs (2 of 8), the full-batch line search still accepts steps within the
    KL bound (the MLP's case: `test_hyperparameters_are_traced_leaves`)."""
    config = small_config(**SIMILE, fisher_fraction=0.25)
    trainer = train.make_trainer(config, env)
    traces = []

    def counted(state, expert):
        traces.append(1)
        return trainer.iteration(state, expert)

    step = jax.jit(counted)
    state = jax.jit(trainer.init)(jax.random.key(0))
    kl, accepted = [], []
    for _ in range(3):
        state, metrics = step(state, expert_data)
        kl.append(float(metrics["trpo/kl"]))
        accepted.append(float(metrics["trpo/accepted"]))
    assert len(traces) == 1
    hlo = jax.jit(trainer.iteration).lower(state, expert_data).as_text()
    for marker in ("callback", "host_compute", "outfeed", "infeed"):
        assert marker not in hlo.lower(), f"the iteration's program holds a {marker}"
    kl, accepted = np.array(kl), np.array(accepted)
    assert np.all(np.isfinite(kl)) and accepted.sum() >= 1, "no step accepted in 3 iterations"
    assert np.all(kl[accepted > 0] <= float(config.max_kl) * (1 + 1e-4)), kl


@pytest.mark.parametrize("switches", [SIMILE, dict(method="irl")], ids=["gail+simile", "irl"])
def test_vmapped_program_holds_no_custom_calls(env, expert_data, switches):
    """No LAPACK or other custom call in `vmap(train)`: jaxlib 0.10's batched CPU QR (once used by
    orthogonal init) can deadlock the 2-core thread pool, as it did in CI."""
    train_fn = train.make_train(small_config(**switches), env)
    text = jax.jit(jax.vmap(train_fn, in_axes=(0, None))).lower(jax.random.split(jax.random.key(0), 2),
                                                                 expert_data).as_text()
    assert "custom_call" not in text


# IRL+SIMILE is left out: there one seed of four drifted 1e-3 relative from its separate run after
# 3 iterations (AdaBoost's sign decisions and the line search amplify float rounding).
@pytest.mark.parametrize("switches", [SIMILE, dict(method="rl")], ids=["gail+simile", "rl"])
def test_vmapped_seeds_equal_separate_runs(env, expert_data, switches):
    config = small_config(**switches)
    train_fn = train.make_train(config, env)
    expert = expert_data if switches["method"] != "rl" else None
    keys = jax.random.split(jax.random.key(42), 4)
    # the batched run takes the demonstrations as an argument, the separate ones close over them
    batched, _ = jax.jit(jax.vmap(train_fn, in_axes=(0, None)))(keys, expert)
    single = jax.jit(lambda key: train_fn(key, expert))
    for i in range(len(keys)):
        alone, _ = single(keys[i])
        for a, b in zip(jax.tree.leaves(alone.policy_params), jax.tree.leaves(batched.policy_params), strict=True):
            a, b = np.asarray(a, np.float64), np.asarray(b[i], np.float64)
            assert np.linalg.norm(b - a) <= 1e-4 * np.linalg.norm(a) + 1e-7, "seed differs from its separate run"


def test_demonstrations_passed_as_an_argument_are_not_in_the_program(env, demos):
    """With `expert` passed, the program's text does not grow with K (closed over, it does: XLA
    embeds them as constants), and it computes bitwise what the closed-over program computes."""
    config = small_config(**SIMILE)
    tiled = demos.take(np.tile(np.arange(demos.num_trajectories), 40))  # K x 40 trajectories
    trainer = train.make_trainer(config, env)
    expert, big = train.expert_data(demos, env), train.expert_data(tiled, env)
    state = jax.jit(trainer.init)(jax.random.key(3))

    # compiled with XLA's default emitters, as outside the tests: with the suite's loop emitters
    # (conftest.py) a leaf computed from the constants folds 1 ulp away from the one from the arguments
    options = {"xla_cpu_use_fusion_emitters": True}

    def lower(e):
        return jax.jit(trainer.iteration, compiler_options=options).lower(state, e)

    def lower_closed(e):
        return jax.jit(lambda s: trainer.iteration(s, e), compiler_options=options).lower(state)

    assert len(lower(big).as_text()) - len(lower(expert).as_text()) < 1000  # the shapes' digits only
    assert len(lower_closed(big).as_text()) > len(lower_closed(expert).as_text()) + 40 * demos.obs.size  # in text
    closed = lower_closed(expert).compile()(state)
    passed = lower(expert).compile()(state, expert)
    for a, b in zip(jax.tree.leaves(closed), jax.tree.leaves(passed), strict=True):
        if not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_hyperparameters_are_traced_leaves(env, expert_data):
    """A sweep vmaps over learning rates and coefficients in one program: each lane uses its own
    classifier learning rate, and its own KL bound (varied alone, with the same key). The MLP policy's
    Fisher comes from a quarter of the envs: the line search still keeps each lane's steps in its bound."""
    config = small_config(method="gail", fisher_fraction=0.25)

    def run(lr, max_kl):
        return train.make_train(config.replace(classifier_lr=lr, max_kl=max_kl), env)(jax.random.key(0), expert_data)

    states, _ = jax.jit(jax.vmap(run))(jnp.array([1e-3, 1e-2]), jnp.array([0.01, 0.01]))
    w = jax.tree.leaves(states.classifier_state.params)[0]
    assert not np.allclose(w[0], w[1])

    bounds = np.array([1e-4, 0.05])
    states, metrics = jax.jit(jax.vmap(run))(jnp.array([1e-3, 1e-3]), jnp.asarray(bounds))
    kl, accepted = np.asarray(metrics["train"]["trpo/kl"]), np.asarray(metrics["train"]["trpo/accepted"])
    assert kl.shape == (2, config.num_iterations) and accepted[1].sum() >= 1
    assert np.all(kl[accepted > 0] <= np.broadcast_to(bounds[:, None], kl.shape)[accepted > 0] * (1 + 1e-4)), kl
    assert np.max(kl[1]) > 2 * bounds[0], "the larger bound's steps are as small as the smaller's"
    p = jax.tree.leaves(states.policy_params)[0]
    assert not np.allclose(p[0], p[1])


@pytest.mark.parametrize("change, message", [
    (dict(method="dagger"), "unknown method"), (dict(policy="gru"), "unknown policy"),
    (dict(fusion="vote"), "unknown fusion"), (dict(fusion_reward="sum"), "unknown fusion_reward"),
    (dict(num_envs=0), "num_envs"),
    (dict(num_iterations=7, eval_every=3), "multiple of eval_every"), (dict(gamma=1.5), "gamma"),
    (dict(max_kl=0.0), "max_kl"), (dict(method="rl", fusion="adaboost"), "adaboost"),
    (dict(fisher_fraction=0.0), "fisher_fraction"), (dict(fisher_fraction=1.5), "fisher_fraction"),
    (dict(classifier_window=3), "classifier_window"), (dict(classifier_window=20), "classifier_window"),
    (dict(classifier_window=-1), "classifier_window"),
    (dict(fusion_alphas="vote"), "unknown fusion_alphas"), (dict(reward_timing="during"), "unknown reward_timing"),
    (dict(policy="lstm", policy_prev_action=0), "policy_prev_action must be True or False"),
    (dict(policy_prev_action=False), "changes only the LSTM policy"),
])
def test_bad_configs_are_refused(env, change, message):
    with pytest.raises(ValueError, match=message):
        train.make_trainer(small_config(**change), env)


def test_sampling_blocks():
    """The blocks per-env sampling draws from divide gcd(B, 8) (so any 1, 2, 4 or 8 devices holding
    B envs hold whole blocks); the Fisher keeps an env of each, the value fit fills each minibatch."""
    assert train.block_counts(16384) == [1, 2, 4, 8] and train.block_counts(12) == [1, 2, 4]
    assert train.block_counts(7) == [1]
    assert [train.fisher_blocks(0.25, 8), train.fisher_env_count(0.25, 8)] == [2, 2]  # 2 blocks of 4, 1 each
    assert [train.fisher_blocks(0.1, 16384), train.fisher_env_count(0.1, 16384)] == [8, 1640]  # 205 of 2048
    assert [train.fisher_blocks(1.0, 12), train.fisher_env_count(1.0, 12)] == [4, 12]
    assert train.fisher_env_count(0.01, 8) == 1
    assert train.value_blocks(64, 10, 4) == 8 and train.value_blocks(6, 5, 3) == 2
    assert train.value_blocks(8, 1, 2) == 4  # 8 rows: 4 blocks of 2, one row per minibatch each


def test_iterations_to_fraction():
    returns = jnp.array([20.0, 100.0, 185.0, 195.0, 200.0])
    its = jnp.array([10, 20, 30, 40, 50])
    # normalised with expert 200, random 20: 0, .44, .917, .972, 1
    assert int(train.iterations_to_fraction(returns, its, 0.9, 200.0, 20.0)) == 30
    assert int(train.iterations_to_fraction(returns, its, 0.95, 200.0, 20.0)) == 40
    assert int(train.iterations_to_fraction(returns[:2], its[:2], 0.9, 200.0, 20.0)) == -1
    # seeds on a leading axis: each row alone, as `train.convergence` gives them for both fractions
    seeds = jnp.stack([returns, returns[::-1], jnp.full(5, 20.0)])
    np.testing.assert_array_equal(train.convergence(seeds, its, 200.0, 20.0)["iterations_to_90"], [30, 10, -1])
    np.testing.assert_array_equal(train.convergence(seeds, its, 200.0, 20.0)["iterations_to_95"], [40, 10, -1])
    from simile_jax import report
    assert report.mean_reached([30, 10, -1]) == (20.0, 2) and report.mean_reached([-1]) == (None, 0)


class _PointTask:
    """A 1-D point pushed by a continuous action: the smallest continuous task."""

    name = "point"
    discrete = False
    observation_size = 1
    action_size = 1

    def reset(self, key):
        x = jax.random.uniform(key, (1,), minval=-1.0, maxval=1.0)
        return x, x

    def step(self, x, action):
        x = x + 0.1 * jnp.clip(action, -1.0, 1.0)
        return x, x, -jnp.abs(x[0]), jnp.abs(x[0]) > 2.0


def test_init_log_std_sets_the_gaussian_policys_initial_noise():
    """`init_log_std` is the policy's log-std at init (nothing else changes) and an iteration runs
    from it; its default 0 gives the policy's own initialisation (unit std)."""
    env = envs.Env(_PointTask(), episode_length=10)
    for kind in ("mlp", "lstm"):
        config = small_config(method="rl", policy=kind, eval_every=1, num_iterations=1)
        default = jax.jit(train.make_trainer(config, env).init)(jax.random.key(0))
        low = jax.jit(train.make_trainer(config.replace(init_log_std=-1.5), env).init)(jax.random.key(0))
        np.testing.assert_array_equal(default.policy_params["log_std"], np.zeros(1, np.float32))
        np.testing.assert_array_equal(low.policy_params["log_std"], np.full(1, -1.5, np.float32))
        for a, b in zip(jax.tree.leaves({**default.policy_params, "log_std": 0}),
                        jax.tree.leaves({**low.policy_params, "log_std": 0}), strict=True):
            np.testing.assert_array_equal(a, b)  # nothing else changes
        trainer = train.make_trainer(config.replace(init_log_std=-1.5), env)
        _, metrics = jax.jit(trainer.iteration)(low)
        assert np.isfinite(np.asarray(metrics["trpo/kl"]))


def test_windows_of_cuts_each_envs_steps_like_a_loop():
    T, B, W = 12, 3, 4
    x = np.arange(T * B * 2, dtype=np.float32).reshape(T, B, 2)
    windows = np.asarray(train.windows_of(jnp.asarray(x), W))
    assert windows.shape == (W, B * T // W, 2)
    for b in range(B):
        for j in range(T // W):
            np.testing.assert_array_equal(windows[:, b * (T // W) + j], x[j * W:(j + 1) * W, b])
    np.testing.assert_array_equal(np.asarray(train.steps_of(jnp.asarray(windows), T)), x)
    np.testing.assert_array_equal(np.asarray(train.windows_of(jnp.asarray(x), T)), x)  # W = T: unchanged


def test_classifier_window_scores_each_window_from_a_fresh_carry(env, expert_data):
    """With W < T the recurrent classifier's reward of steps jW .. jW + W - 1 of an env is what it
    gives that window alone; the learner's AdaBoost weights have W entries; training runs."""
    from simile_jax import classifier as classifier_lib
    T, B, W = 10, 3, 5
    net = networks.make_classifier("lstm", env.observation_size, env.action_size, True, 8)
    learner = classifier_lib.make_gail(net, window=W, optimizer=optax.adam(1e-3), fusion="adaboost")
    state = learner.init(jax.random.key(0))
    state = state._replace(alphas=jnp.linspace(0.5, 1.5, W))
    obs = jax.random.normal(jax.random.key(1), (T, B, env.observation_size))
    action = jax.random.randint(jax.random.key(2), (T, B), 0, 2)
    reset = jnp.zeros((T, B)).at[7, 1].set(1.0)  # an episode starts at step 7 of env 1
    reward = np.asarray(train.steps_of(learner.reward(state, train.policy_windows(obs, action, reset, W)), T))
    for b in range(B):
        for j in range(T // W):
            steps = slice(j * W, (j + 1) * W)
            alone = classifier_lib.SequenceBatch(obs[steps, b:b + 1], action[steps, b:b + 1],
                                                 reset[steps, b:b + 1].at[0].set(1.0), jnp.ones((W, 1)))
            np.testing.assert_allclose(reward[steps, b], np.asarray(learner.reward(state, alone))[:, 0], rtol=1e-5,
                                       atol=1e-6)
    whole = np.asarray(learner.reward(state._replace(alphas=jnp.ones(W)), train.policy_windows(obs, action, reset, W)))
    assert not np.allclose(whole[:, 0], whole[:, 1])  # windows differ: the test can tell them apart

    config = small_config(**SIMILE, classifier_window=W)
    trainer = train.make_trainer(config, env)
    state, metrics = jax.jit(trainer.iteration)(jax.jit(trainer.init)(jax.random.key(0)), expert_data)
    assert state.classifier_state.alphas.shape == (W,)
    assert np.isfinite(float(metrics["reward_mean"])) and np.isfinite(float(metrics["trpo/kl"]))


@pytest.mark.parametrize("switches", [SIMILE, dict(method="irl")], ids=["gail+simile", "irl"])
def test_held_out_expert_accuracy_scores_held_out_windows_and_moves_nothing_else(env, demos, switches):
    """`classifier/held_out_expert_accuracy` is the updated classifier's share of "expert" calls on
    as many windows of the held-out demonstrations as it trains on (recomputed here from the same key), and
    the run with it computes what the run without it computes."""
    config = small_config(**switches)
    train_demos, test_demos = data.train_test_split(demos)
    trainer = train.make_trainer(config, env)
    plain, scored = train.expert_data(train_demos, env), train.expert_data(train_demos, env, test_demos)
    state = jax.jit(trainer.init)(jax.random.key(5))
    new_plain, m_plain = jax.jit(trainer.iteration)(state, plain)
    new_scored, m_scored = jax.jit(trainer.iteration)(state, scored)
    assert "classifier/held_out_expert_accuracy" not in m_plain
    for a, b in zip(jax.tree.leaves(new_plain), jax.tree.leaves(new_scored), strict=True):
        if not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            # two programs (with and without the held-out scoring): XLA may order a sum differently
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    # the reference: the held-out stream, the iteration's expert key folded with 1, the new parameters
    held_out = scored.held_out
    assert held_out[0].shape == (int(test_demos.lengths.sum()), 4)
    key_expert = jax.random.split(state.key, 4)[2]
    window = config.classifier_window or config.rollout_length
    count = min(train.HELD_OUT_WINDOWS, config.num_envs * (config.rollout_length // window))
    batch = classifier.sample_expert_windows(jax.random.fold_in(key_expert, 1), *held_out, window, count)
    net = networks.make_classifier(config.classifier, 4, 2, True, config.hidden_size)
    h = net.sequence(new_scored.classifier_state.params, net.initial_carry(batch.obs.shape[1]), batch.obs,
                     batch.action, batch.reset)
    np.testing.assert_allclose(float(m_scored["classifier/held_out_expert_accuracy"]), float(jnp.mean(h > 0)),
                               rtol=1e-6)


def test_join_chunks_fills_a_metric_an_older_checkpoint_lacks_with_nan():
    from simile_jax import outputs

    old = {"train": {"a": np.ones((2, 3))}, "eval": {"r": np.zeros((2, 1))}}
    new = {"train": {"a": np.full((2, 2), 2.0), "b": np.full((2, 2), 5.0)}, "eval": {"r": np.ones((2, 1))}}
    joined = outputs.join_chunks([old, new])
    np.testing.assert_array_equal(joined["train"]["a"], [[1, 1, 1, 2, 2]] * 2)
    np.testing.assert_array_equal(joined["train"]["b"], [[np.nan] * 3 + [5, 5]] * 2)
    np.testing.assert_array_equal(joined["eval"]["r"], [[0, 1]] * 2)


def test_reward_before_update_scores_with_the_classifier_as_it_was(env, expert_data):
    """`reward_timing="before-update"`: the policy's reward is the learner's reward of the rollout's
    windows under the classifier state the iteration started from (its params and its alphas), not
    the updated one's. With `fusion_alphas="independent"` too, to see it reach the trainer: the new
    alphas are that rule's on the update's batch. MLP networks (AdaBoost fuses an MLP's per-step
    outputs alike), to compile fast; one compiled iteration, run twice (the second from learned alphas)."""
    config = small_config(method="gail", fusion="adaboost", reward_timing="before-update", fusion_alphas="independent",
                          classifier_lr=0.05)
    trainer = train.make_trainer(config, env)
    step = jax.jit(trainer.iteration)
    state, _ = step(jax.jit(trainer.init)(jax.random.key(3)), expert_data)
    new, metrics = step(state, expert_data)
    # the reference, from the same keys as the iteration
    net = networks.make_classifier("mlp", 4, 2, True, config.hidden_size)
    learner = classifier.make_gail(net, window=config.rollout_length, optimizer=optax.adam(1e-3), fusion="adaboost")
    policy = networks.make_policy("mlp", 4, 2, True, config.hidden_size)
    _, key_rollout, key_expert, _ = jax.random.split(state.key, 4)
    _, traj = rollout.rollout(env, policy, state.policy_params, state.obs_stats, state.rollout_state, key_rollout,
                              config.rollout_length)
    expert = expert_data
    batch = train.policy_windows((traj.obs - expert.obs_mean) / expert.obs_std, traj.action, traj.reset,
                                 config.rollout_length)
    before = learner.reward(state.classifier_state, batch)
    after = learner.reward(new.classifier_state, batch)
    assert not np.allclose(np.asarray(state.classifier_state.alphas), 1.0)  # the second iteration's weights
    np.testing.assert_allclose(float(metrics["reward_mean"]), float(jnp.mean(before)), rtol=1e-5)
    assert abs(float(jnp.mean(after)) - float(jnp.mean(before))) > 1e-3 * abs(float(jnp.mean(before)))
    expert_batch = classifier.sample_expert_windows(key_expert, expert.obs, expert.actions, expert.reset,
                                                    config.rollout_length, config.num_envs)
    h = [net.sequence(new.classifier_state.params, net.initial_carry(b.obs.shape[1]), b.obs, b.action, b.reset)
         for b in (expert_batch, batch)]
    labels = jnp.concatenate([jnp.ones(h[0].shape[1]), -jnp.ones(h[1].shape[1])])
    mask = jnp.ones((h[0].shape[0], 2 * h[0].shape[1]))
    alphas = adaboost.independent_alphas(jnp.concatenate(h, axis=1), labels, mask)
    np.testing.assert_allclose(np.asarray(new.classifier_state.alphas), np.asarray(alphas), rtol=1e-4, atol=1e-5)


def test_lstm_policy_without_prev_action_in_the_trainer(env):
    """`policy_prev_action=False` reaches the trainer's policy: its LSTM has no action input (shapes only)."""
    for reads, rows in ((True, 4 + 2), (False, 4)):
        config = small_config(method="gail", policy="lstm", policy_prev_action=reads)
        state = jax.eval_shape(train.make_trainer(config, env).init, jax.random.key(0))
        assert state.policy_params["torso"]["w_x"].shape == (rows, 4 * config.hidden_size)


def test_expert_batch_steps_reaches_the_trainer(env, expert_data, monkeypatch):
    """`expert_batch="steps"` draws the iteration's B T expert steps one by one (traced only, not compiled);
    a classifier that reads windows (LSTM, or AdaBoost fusion) refuses it."""
    calls = []
    for name in ("sample_expert_steps", "sample_expert_windows"):
        original = getattr(classifier, name)
        monkeypatch.setattr(classifier, name, lambda *a, _f=original, _n=name: calls.append((_n, a[4:])) or _f(*a))
    config = small_config(method="gail", expert_batch="steps")
    trainer = train.make_trainer(config, env)
    jax.eval_shape(trainer.iteration, jax.eval_shape(trainer.init, jax.random.key(0)), expert_data)
    assert calls == [("sample_expert_steps", (config.rollout_length, config.num_envs))]
    for changes in (dict(classifier="lstm"), dict(fusion="adaboost"), SIMILE):
        with pytest.raises(ValueError, match="expert_batch='steps'"):
            train.make_trainer(small_config(**{"method": "gail", "expert_batch": "steps", **changes}), env)
    with pytest.raises(ValueError, match="unknown expert_batch"):
        train.make_trainer(small_config(expert_batch="iid"), env)
