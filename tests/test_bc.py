"""Tests of simile_jax.bc: behavioural cloning of a hand-written cartpole controller.

Expert: `a = 1 if theta + 0.5 theta_dot > 0 else 0`, which lasts every 200-step episode.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cartpole_helpers import cartpole_metadata, controller_action, time_major_demos

from simile_jax import bc, data, envs, networks, normalizer

K = 10


def controller_demos(env, key, k=K, flip=False):
    """k whole controller episodes as validated Demos (actions flipped if `flip`: an anti-expert)."""

    def run(key):
        key_reset, key_steps = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, k))

        def body(state, _):
            action = controller_action(state.obs)
            nxt = jax.vmap(env.step)(state, action)
            return nxt, (state.obs, action, nxt.done)

        return jax.lax.scan(body, state, None, env.episode_length)[1]

    obs, act, done = jax.device_get(jax.jit(run)(key))
    assert not done[:-1].any() and done[-1].all()
    if flip:
        act = 1 - act
    return time_major_demos(obs, act, env.episode_length)


class Fitted:
    def __init__(self, config, env, train_demos, test_demos, seed=1):
        self.config = config
        self.train_demos, self.test_demos = train_demos, test_demos
        self.policy, train = bc.make_bc(config, env, train_demos, test_demos)
        (self.params, self.stats), self.metrics = jax.jit(train)(jax.random.key(seed), train.data)
        self.init_params = self.policy.init(jax.random.split(jax.random.key(seed), 3)[0])  # train's key_init
        policy = self.policy

        @jax.jit
        def nll(params, seq):
            d = policy.sequence(
                params, policy.initial_carry(seq.obs.shape[1]), seq.obs, seq.prev_action, seq.reset
            )
            logp = policy.distribution.log_prob(d, seq.action)
            return -jnp.sum(logp * seq.mask) / jnp.sum(seq.mask)

        self.nll = nll
        self.test_seq = bc.to_sequences(test_demos, self.stats)
        self.train_seq = bc.to_sequences(train_demos, self.stats)


@pytest.fixture(scope="module")
def env():
    return envs.make("cartpole")


@pytest.fixture(scope="module")
def demos(env):
    return data.train_test_split(controller_demos(env, jax.random.key(0)))


@pytest.fixture(scope="module")
def mlp(env, demos):
    config = bc.BCConfig(
        policy="mlp",
        hidden_size=32,
        num_steps=300,
        batch_size=128,
        eval_every=25,
        eval_episodes=16,
        learning_rate=3e-3,
    )
    return Fitted(config, env, *demos)


def test_mlp_bc_reaches_expert_return(mlp):
    assert float(mlp.metrics["eval/return_mean"]) >= 150.0, mlp.metrics["eval/return_mean"]
    assert float(mlp.metrics["eval/return_std"]) >= 0


def test_mean_action_return_is_the_returned_policy_acting_on_its_mean(env, mlp):
    """`eval/mean_action_return_mean`: the best parameters over the same episodes' starts, deterministic."""
    from simile_jax import rollout

    key_eval = jax.random.split(jax.random.key(1), 3)[2]  # train's key_eval (Fitted's seed 1)
    returns = jax.jit(lambda p, s: rollout.evaluate(env, mlp.policy, p, s, key_eval, mlp.config.eval_episodes,
                                                    deterministic=True))(mlp.params, mlp.stats)
    np.testing.assert_allclose(float(mlp.metrics["eval/mean_action_return_mean"]), float(returns.mean()),
                               rtol=1e-6)


def test_heldout_nll_decreases(mlp):
    curve = np.asarray(mlp.metrics["curve"]["test_nll"])
    assert curve.shape == (300 // 25,)
    start = float(mlp.nll(mlp.init_params, mlp.test_seq))
    np.testing.assert_allclose(start, np.log(2), atol=0.05)  # the initial policy is near uniform
    assert curve[-1] < 0.5 * start and curve.min() < curve[0]
    train_curve = np.asarray(mlp.metrics["curve"]["train_nll"])
    assert train_curve[-1] < 0.5 * np.log(2)


def test_best_params_are_returned(mlp):
    curve = np.asarray(mlp.metrics["curve"]["test_nll"])
    best = float(mlp.metrics["best_test_nll"])
    np.testing.assert_allclose(best, curve.min(), rtol=1e-6)
    # the returned parameters have exactly that held-out NLL (recomputed here)
    np.testing.assert_allclose(float(mlp.nll(mlp.params, mlp.test_seq)), best, rtol=1e-5)


def test_early_stopping_keeps_the_best_not_the_last(env, demos):
    """Held-out demos of an anti-expert: the held-out NLL only rises, so the best block is the first."""
    train_demos, _ = demos
    anti = controller_demos(env, jax.random.key(9), k=3, flip=True)
    config = bc.BCConfig(
        policy="mlp",
        hidden_size=16,
        num_steps=60,
        batch_size=64,
        eval_every=10,
        eval_episodes=2,
        learning_rate=3e-3,
    )
    fit = Fitted(config, env, train_demos, anti)
    curve = np.asarray(fit.metrics["curve"]["test_nll"])
    assert curve.shape == (6,)
    assert np.argmin(curve) == 0 and curve[-1] > curve[0] + 0.1, curve
    np.testing.assert_allclose(float(fit.metrics["best_test_nll"]), curve[0], rtol=1e-6)
    returned = float(fit.nll(fit.params, fit.test_seq))
    np.testing.assert_allclose(returned, curve[0], rtol=1e-5)
    assert abs(returned - curve[-1]) > 0.1


def test_stats_are_those_of_the_train_split(mlp):
    tr = mlp.train_demos
    mask = np.asarray(tr.mask) > 0
    rows = np.asarray(tr.obs, np.float64)[mask]
    np.testing.assert_allclose(mlp.stats.mean, rows.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(mlp.stats.var, rows.var(0), rtol=1e-3, atol=1e-8)
    assert float(mlp.stats.count) == mask.sum()


def test_to_sequences_layout():
    # two trajectories of lengths 3 and 2, padded to 4
    obs = [np.arange(12, dtype=np.float32).reshape(3, 4), np.ones((2, 4), np.float32)]
    acts = [np.array([1, 0, 1]), np.array([0, 1])]
    demos = data.demos_from_arrays(obs, acts, [np.ones(3), np.ones(2)], cartpole_metadata(expert_score=0.0),
                                   max_length=4)
    stats = normalizer.RunningStats(jnp.ones(()), jnp.full((4,), 1.0), jnp.full((4,), 4.0))
    seq = bc.to_sequences(demos, stats)
    assert seq.obs.shape == (4, 2, 4)  # time-major
    np.testing.assert_allclose(seq.obs[:3, 0], (obs[0] - 1.0) / 2.0, rtol=1e-6)
    np.testing.assert_array_equal(seq.action, [[1, 0], [0, 1], [1, 0], [0, 0]])
    np.testing.assert_array_equal(seq.prev_action, [[0, 0], [1, 0], [0, 1], [1, 0]])
    np.testing.assert_array_equal(seq.reset, [[1, 1], [0, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(seq.mask, [[1, 1], [1, 1], [1, 0], [0, 0]])


def test_lstm_bc_nll_decreases(env, demos):
    config = bc.BCConfig(
        policy="lstm", hidden_size=16, num_steps=40, eval_every=10, eval_episodes=2, learning_rate=1e-2
    )
    fit = Fitted(config, env, *demos)
    curve = np.asarray(fit.metrics["curve"]["test_nll"])
    assert curve[-1] < 0.6 * np.log(2), curve
    np.testing.assert_allclose(float(fit.metrics["best_test_nll"]), curve.min(), rtol=1e-6)
    np.testing.assert_allclose(float(fit.nll(fit.params, fit.test_seq)), curve.min(), rtol=1e-5)


def test_draw_steps_is_uniform_over_real_steps():
    """Over many draws: never a padded step, and each real step drawn as often as the others
    (a chi-square test against the uniform, 1e-4 of rejecting a correct draw)."""
    mask = np.ones((6, 4), np.float32)
    mask[3:, 1] = 0.0
    mask[1:, 3] = 0.0  # 6 + 3 + 6 + 1 = 16 real steps of 24
    draws = jax.jit(jax.vmap(lambda k: bc.draw_steps(k, jnp.asarray(mask), 50)))(
        jax.random.split(jax.random.key(0), 640))
    counts = np.bincount(np.asarray(draws).reshape(-1), minlength=mask.size)
    real = mask.reshape(-1) == 1
    assert counts[~real].sum() == 0
    expected = counts.sum() / real.sum()  # 2,000 a step
    chi2 = np.sum((counts[real] - expected) ** 2 / expected)
    assert chi2 < 44.3, chi2  # the 0.9999 quantile of chi-square with 15 degrees of freedom


def test_minibatch_nll_is_the_mean_over_the_drawn_steps(env, demos):
    """The MLP's minibatch loss equals the same draw written as step counts over the whole padded sequence."""
    train_demos, _ = demos
    stats = normalizer.update_stats(normalizer.init_stats(env.observation_size), jnp.asarray(train_demos.obs),
                                    jnp.asarray(train_demos.mask))
    seq = bc.to_sequences(train_demos, stats)
    seq = seq.replace(mask=seq.mask.at[150:, 0].set(0.0))  # padding the draw must skip
    policy = networks.make_policy("mlp", env.observation_size, env.action_size, env.discrete, 16)
    params = policy.init(jax.random.key(3))
    key, batch = jax.random.key(4), 64
    flat_mask = seq.mask.reshape(-1)
    idx = bc.draw_steps(key, seq.mask, batch)
    counts = jnp.zeros_like(flat_mask).at[idx].add(1.0).reshape(seq.mask.shape)

    def weighted_nll(p):  # the draw as step counts over the whole padded sequence
        d = policy.sequence(p, policy.initial_carry(seq.obs.shape[1]), seq.obs, seq.prev_action, seq.reset)
        return -jnp.sum(policy.distribution.log_prob(d, seq.action) * seq.mask * counts) / jnp.sum(seq.mask * counts)

    expected, grad_expected = jax.value_and_grad(weighted_nll)(params)
    got, grad_got = jax.value_and_grad(lambda p: bc.minibatch_nll(policy, p, seq, key, batch))(params)
    np.testing.assert_allclose(float(got), float(expected), rtol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6), grad_got, grad_expected)
