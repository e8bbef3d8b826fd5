"""Tests of simile_jax.classifier: GAIL's discriminator and IRL's reward net on cartpole.

Expert: the hand-written controller `a = 1 if theta + 0.5 theta_dot > 0 else 0` (it balances the
pole for all 200 steps). Policy: uniformly random actions. The discriminators are trained on windows
of both and tested on fresh windows: held-out expert trajectories and new random rollouts.
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from cartpole_helpers import controller_action, time_major_demos

from simile_jax import adaboost, classifier, data, envs, networks, normalizer

W = 10  # window
N_TRAIN, N_TEST = 256, 512  # windows per side
HID = 32
K_EXPERT = 40


def adamw(learning_rate, method="gail"):
    """The optimiser these tests train with: Adam, with IRL's decoupled weight decay 1e-3 (none for GAIL)."""
    return optax.adamw(learning_rate, weight_decay=1e-3 if method == "irl" else 0.0)


def controller(obs, key):
    del key
    return controller_action(obs)


def uniform_random(obs, key):
    return jax.random.randint(key, (obs.shape[0],), 0, 2)


class World:
    """Expert demos, normaliser, and window samplers; built once for the module."""

    def __init__(self):
        self.env = env = envs.make("cartpole")

        def run(key, n, steps, act_fn):
            key_reset, key_steps = jax.random.split(key)
            state = jax.vmap(env.reset)(jax.random.split(key_reset, n))

            def body(state, key_t):
                action = act_fn(state.obs, key_t)
                nxt = jax.vmap(env.step)(state, action)
                return nxt, (state.obs, action, nxt.done)

            return jax.lax.scan(body, state, jax.random.split(key_steps, steps))[1]

        self.run = jax.jit(run, static_argnums=(1, 2, 3))
        obs, act, done = jax.device_get(self.run(jax.random.key(0), K_EXPERT, 200, controller))
        assert not done[:-1].any() and done[-1].all(), "the controller should last the 200 steps"
        demos = time_major_demos(obs, act)
        self.train_demos, self.test_demos = data.train_test_split(demos)
        self.stats = normalizer.update_stats(
            normalizer.init_stats(4), jnp.asarray(self.train_demos.obs), jnp.asarray(self.train_demos.mask)
        )
        self.expert_train = self.expert_windows(jax.random.key(1), self.train_demos, N_TRAIN)
        self.expert_test = self.expert_windows(jax.random.key(3), self.test_demos, N_TEST)
        # train and test policy windows from one rollout (one compile), from different envs
        both = self.policy_windows(jax.random.key(2), N_TRAIN + N_TEST)
        self.policy_train = jax.tree.map(lambda x: x[:, :N_TRAIN], both)
        self.policy_test = jax.tree.map(lambda x: x[:, N_TRAIN:], both)

    def expert_windows(self, key, demos, n):
        obs = normalizer.normalize(self.stats, jnp.asarray(demos.obs))
        stream = [jnp.asarray(x) for x in classifier.expert_stream(obs, demos.actions, demos.lengths)]
        return jax.jit(classifier.sample_expert_windows, static_argnums=(4, 5))(key, *stream, W, n)

    def policy_windows(self, key, n, chunks=8):
        """n windows cut from a random-policy rollout of n / chunks envs x chunks * W steps (auto-reset).

        Window e * chunks + j is chunk j (in time) of env e: the first m * chunks windows are those
        of envs 0..m-1, so a split there separates envs.
        """
        return jax.jit(self._policy_windows, static_argnums=(1, 2))(key, n, chunks)

    def _policy_windows(self, key, n, chunks):
        b = n // chunks
        obs, act, done = self.run(key, b, chunks * W, uniform_random)
        reset = jnp.concatenate([jnp.ones((1, b)), done[:-1]], axis=0)

        def cut(x):  # [chunks * W, b, ...] -> [W, b * chunks, ...]
            x = x.reshape((chunks, W, b) + x.shape[2:])
            x = jnp.moveaxis(x, 0, 2)  # [W, b, chunks, ...]
            return x.reshape((W, b * chunks) + x.shape[3:])

        return classifier.SequenceBatch(
            normalizer.normalize(self.stats, cut(obs)), cut(act), cut(reset).at[0].set(1.0), jnp.ones((W, n))
        )


class Trained:
    def __init__(self, world, kind, fusion, num_steps=300, method="gail", **kwargs):
        self.clf = networks.make_classifier(kind, 4, 2, True, HID)
        make = classifier.make_gail if method == "gail" else classifier.make_irl
        self.learner = make(self.clf, window=W, optimizer=adamw(3e-3, method), num_steps=num_steps, fusion=fusion,
                            **kwargs)
        self.init_state = self.learner.init(jax.random.key(5))
        self.state, self.metrics = jax.jit(self.learner.update)(
            self.init_state, world.expert_train, world.policy_train
        )
        self.scores = jax.jit(
            lambda params, batch: self.clf.sequence(
                params, self.clf.initial_carry(batch.obs.shape[1]), batch.obs, batch.action, batch.reset
            )
        )
        self.reward = jax.jit(self.learner.reward)


@pytest.fixture(scope="module")
def world():
    return World()


@pytest.fixture(scope="module")
def gail_mlp(world):
    return Trained(world, "mlp", "none")


@pytest.fixture(scope="module")
def gail_lstm_ada(world):
    return Trained(world, "lstm", "adaboost")


def masked_mean(x, m):
    x, m = np.asarray(x, np.float64), np.asarray(m, np.float64)
    return float(np.sum(x * m) / np.sum(m))


def log_sigmoid(x):
    return -np.logaddexp(0.0, -np.asarray(x, np.float64))


def gail_loss(h_e, h_p, expert, policy):
    """The logistic loss, expert label 1, written out in numpy: -log D(expert) - log(1 - D(policy))."""
    return masked_mean(-log_sigmoid(h_e), expert.mask) + masked_mean(
        -log_sigmoid(-np.asarray(h_p)), policy.mask
    )


# ---------------------------------------------------------------------------------------------
# Window sampling.
# ---------------------------------------------------------------------------------------------


def test_expert_stream_lays_the_real_steps_end_to_end():
    lengths = np.array([3, 1, 2])
    obs = np.arange(3 * 4 * 2, dtype=np.float32).reshape(3, 4, 2)
    actions = np.arange(12).reshape(3, 4)
    s_obs, s_act, s_reset = classifier.expert_stream(obs, actions, lengths)
    np.testing.assert_array_equal(s_obs, np.concatenate([obs[0, :3], obs[1, :1], obs[2, :2]]))
    np.testing.assert_array_equal(s_act, [0, 1, 2, 4, 8, 9])
    np.testing.assert_array_equal(s_reset, [1, 0, 0, 1, 1, 0])


def _labelled_stream():
    """Three trajectories (25, 8, 40 steps) whose obs name their trajectory and step: lengths, the
    stream's N steps, and the stream (obs, actions, reset) as jnp arrays."""
    lengths = np.array([25, 8, 40])
    obs = np.zeros((3, 40, 4), np.float32)
    actions = np.zeros((3, 40), np.int32)
    for k, length in enumerate(lengths):
        obs[k, :length, 0] = k
        obs[k, :length, 1] = np.arange(length)
        actions[k, :length] = (np.arange(length) + k) % 2
    return lengths, int(lengths.sum()), [jnp.asarray(x) for x in classifier.expert_stream(obs, actions, lengths)]


def test_sample_expert_windows_cover_every_step_alike():
    lengths, n, stream = _labelled_stream()
    n_win = 4000
    batch = jax.jit(classifier.sample_expert_windows, static_argnums=(4, 5))(jax.random.key(0), *stream, W, n_win)
    assert batch.obs.shape == (W, n_win, 4) and batch.action.shape == (W, n_win)
    np.testing.assert_array_equal(batch.mask, np.ones((W, n_win)))
    # the stream position of each window step, recovered from (trajectory, time)
    offset = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    b_obs = np.asarray(batch.obs)
    pos = offset[b_obs[..., 0].astype(int)] + b_obs[..., 1].astype(int)  # [W, N]
    np.testing.assert_array_equal(pos, (pos[0][None, :] + np.arange(W)[:, None]) % n)  # consecutive, wrapping
    k, t = b_obs[..., 0].astype(int), b_obs[..., 1].astype(int)
    np.testing.assert_array_equal(batch.action, (t + k) % 2)
    np.testing.assert_array_equal(batch.reset[0], np.ones(n_win))
    np.testing.assert_array_equal(batch.reset[1:], (t[1:] == 0).astype(np.float32))  # where a trajectory starts
    # window starts uniform over all N steps (chi-square, 72 degrees of freedom, 99.9% level: 116.1), so,
    # windows being consecutive, every step is covered as often as any other, a first or last one too
    starts = np.bincount(pos[0], minlength=n)
    chi2 = ((starts - n_win / n) ** 2 / (n_win / n)).sum()
    assert chi2 < 116.1, chi2
    counts, expected = np.bincount(pos.ravel(), minlength=n), W * n_win / n
    first, last = offset, offset + lengths - 1
    assert counts[first].min() > 0.8 * expected and counts[last].min() > 0.8 * expected


# ---------------------------------------------------------------------------------------------
# GAIL.
# ---------------------------------------------------------------------------------------------


alphas_fn = jax.jit(adaboost.adaboost_alphas)
fuse_fn = jax.jit(adaboost.fuse)


def batch_alphas(h_e, h_p, expert, policy):
    """AdaBoost weights over the expert (+1) and policy (-1) windows of a batch together."""
    labels = np.concatenate([np.ones(h_e.shape[1]), -np.ones(h_p.shape[1])]).astype(np.float32)
    return alphas_fn(np.concatenate([h_e, h_p], 1), labels, np.concatenate([expert.mask, policy.mask], 1))


def test_gail_loss_and_metrics_match_formula(world):
    """With one optimiser step, the reported loss is the logistic loss at the initial parameters."""
    e, p = world.expert_train, world.policy_train
    for kind, fusion in (("mlp", "none"), ("lstm", "adaboost")):
        clf = networks.make_classifier(kind, 4, 2, True, 8)
        scores = jax.jit(
            lambda params, b, clf=clf: clf.sequence(
                params, clf.initial_carry(N_TRAIN), b.obs, b.action, b.reset
            )
        )
        learner = classifier.make_gail(clf, window=W, optimizer=adamw(1e-3), num_steps=1, fusion=fusion)
        state = learner.init(jax.random.key(0))
        np.testing.assert_array_equal(state.alphas, np.ones(W))
        update = jax.jit(learner.update)
        new, metrics = update(state, e, p)
        h_e, h_p = np.asarray(scores(state.params, e)), np.asarray(scores(state.params, p))
        if fusion == "none":
            expected = gail_loss(h_e, h_p, e, p)
            np.testing.assert_array_equal(new.alphas, np.ones(W))
        else:
            alphas = batch_alphas(h_e, h_p, e, p)
            f_e, f_p = fuse_fn(h_e, alphas, e.mask), fuse_fn(h_p, alphas, p.mask)
            expected = float(np.mean(-log_sigmoid(f_e)) + np.mean(-log_sigmoid(-np.asarray(f_p))))
            # and the stored alphas are those of the updated parameters
            np.testing.assert_allclose(
                new.alphas,
                batch_alphas(np.asarray(scores(new.params, e)), np.asarray(scores(new.params, p)), e, p),
                rtol=1e-5,
                atol=1e-6,
            )
        np.testing.assert_allclose(float(metrics["loss"]), expected, rtol=1e-5)
        np.testing.assert_allclose(float(metrics["expert_accuracy"]), masked_mean(h_e > 0, e.mask), rtol=1e-6)
        np.testing.assert_allclose(float(metrics["policy_accuracy"]), masked_mean(h_p < 0, p.mask), rtol=1e-6)
        assert float(metrics["nonfinite"]) == 0
        # a second call with the returned state does not recompile
        update(new, e, p)
        assert update._cache_size() == 1


@pytest.mark.parametrize("trained", ["gail_mlp", "gail_lstm_ada"])
def test_update_reduces_the_loss(world, trained, request):
    t = request.getfixturevalue(trained)
    e, p = world.expert_train, world.policy_train
    before = gail_loss(t.scores(t.init_state.params, e), t.scores(t.init_state.params, p), e, p)
    after = gail_loss(t.scores(t.state.params, e), t.scores(t.state.params, p), e, p)
    assert 1.0 < before < 2.0  # an untrained D is not far from 1/2: about 2 log 2 = 1.39
    assert after < 0.5 * before
    assert float(t.metrics["nonfinite"]) == 0


def test_gail_mlp_heldout_accuracy(world, gail_mlp):
    h_e = gail_mlp.scores(gail_mlp.state.params, world.expert_test)
    h_p = gail_mlp.scores(gail_mlp.state.params, world.policy_test)
    acc_e = masked_mean(np.asarray(h_e) > 0, world.expert_test.mask)
    acc_p = masked_mean(np.asarray(h_p) < 0, world.policy_test.mask)
    assert min(acc_e, acc_p) > 0.85 and (acc_e + acc_p) / 2 > 0.9, (acc_e, acc_p)


def test_gail_lstm_adaboost_heldout_accuracy(world, gail_lstm_ada):
    t = gail_lstm_ada
    alphas = np.asarray(t.state.alphas)
    assert alphas.sum() > 0 and alphas.min() >= 0
    e, p = world.expert_test, world.policy_test
    f_e = np.asarray(fuse_fn(t.scores(t.state.params, e), alphas, e.mask))
    f_p = np.asarray(fuse_fn(t.scores(t.state.params, p), alphas, p.mask))
    acc_e, acc_p = float(np.mean(f_e > 0)), float(np.mean(f_p < 0))  # one decision per window
    assert min(acc_e, acc_p) > 0.85 and (acc_e + acc_p) / 2 > 0.9, (acc_e, acc_p)


def test_adaboost_alphas_stored_after_update(world, gail_lstm_ada):
    t = gail_lstm_ada
    e, p = world.expert_train, world.policy_train
    expected = batch_alphas(
        np.asarray(t.scores(t.state.params, e)), np.asarray(t.scores(t.state.params, p)), e, p
    )
    np.testing.assert_allclose(t.state.alphas, expected, rtol=1e-5, atol=1e-6)
    # the spread of the per-step reward weights alpha / mean(alpha) is reported
    weights = expected / expected.mean()
    assert weights.max() > 1.01
    np.testing.assert_allclose(float(t.metrics["step_weight_max"]), weights.max(), rtol=1e-4)
    np.testing.assert_allclose(float(t.metrics["step_weight_min"]), weights.min(), rtol=1e-4, atol=1e-6)


def test_gail_reward_signs_and_values(world, gail_mlp):
    t = gail_mlp
    batch = world.policy_test
    h = np.asarray(t.scores(t.state.params, batch), np.float64)
    positive = np.asarray(t.reward(t.state, batch))
    negative_learner = classifier.make_gail(t.clf, window=W, optimizer=adamw(1e-3), reward_form="negative")
    negative = np.asarray(jax.jit(negative_learner.reward)(t.state, batch))
    assert positive.shape == negative.shape == (W, N_TEST)
    assert positive.min() > 0 and negative.max() < 0
    d = 1.0 / (1.0 + np.exp(-h))  # D, the probability of "expert"
    np.testing.assert_allclose(positive, -np.log1p(-d), rtol=1e-4, atol=1e-6)  # -log(1 - D)
    np.testing.assert_allclose(negative, np.log(d), rtol=1e-4, atol=1e-6)  # log D
    np.testing.assert_allclose(positive + negative, h, rtol=1e-5, atol=1e-5)  # softplus(h) - softplus(-h) = h
    # the expert's steps earn more than the random policy's
    r_e = t.reward(t.state, world.expert_test)
    assert masked_mean(r_e, world.expert_test.mask) > 2 * float(np.mean(positive))


def test_gail_adaboost_reward_weighted_by_alphas(world, gail_lstm_ada):
    t = gail_lstm_ada
    batch = world.policy_test
    h = np.asarray(t.scores(t.state.params, batch), np.float64)
    alphas = np.asarray(t.state.alphas, np.float64)
    weights = alphas / alphas.mean()
    reward = np.asarray(t.reward(t.state, batch))
    np.testing.assert_allclose(reward, np.logaddexp(0.0, h) * weights[:, None], rtol=1e-5, atol=1e-7)
    # never negative; exactly zero only at steps whose weak classifier got alpha = 0
    assert reward.min() >= 0
    live = alphas > 0
    assert reward[live].min() > 0
    np.testing.assert_array_equal(reward[~live], 0.0)


@pytest.mark.parametrize("method", ["gail", "irl"])
def test_uniform_fusion_reward_leaves_the_steps_unweighted(world, gail_lstm_ada, method):
    """fusion_reward="uniform": the same trained state gives each step its plain reward."""
    t = gail_lstm_ada
    assert np.asarray(t.state.alphas).std() > 0.01  # the weighting would change something
    batch = world.policy_test
    h = np.asarray(t.scores(t.state.params, batch), np.float64)
    make = classifier.make_gail if method == "gail" else classifier.make_irl
    uniform = make(t.clf, window=W, optimizer=adamw(3e-3, method), fusion="adaboost", fusion_reward="uniform")
    expected = np.logaddexp(0.0, h) if method == "gail" else np.tanh(h) + 1.0
    np.testing.assert_allclose(np.asarray(uniform.reward(t.state, batch)), expected, rtol=1e-5, atol=1e-6)
    # and the update is the same as with weighted rewards: only the policy's reward changes
    weighted = make(t.clf, window=W, optimizer=adamw(3e-3, method), fusion="adaboost")
    a, _ = jax.jit(uniform.update)(t.state, world.expert_train, world.policy_train)
    b, _ = jax.jit(weighted.update)(t.state, world.expert_train, world.policy_train)
    np.testing.assert_allclose(a.alphas, b.alphas, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# IRL.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind,fusion", [("mlp", "none"), ("lstm", "adaboost")])
def test_irl_rewards_bounded_and_ordered(world, kind, fusion):
    r_max = 0.5
    t = Trained(world, kind, fusion, num_steps=150, method="irl", r_max=r_max)
    e, p = world.expert_train, world.policy_train

    def gap(params):
        r_p = r_max * np.tanh(np.asarray(t.scores(params, p), np.float64))
        r_e = r_max * np.tanh(np.asarray(t.scores(params, e), np.float64))
        return masked_mean(r_p, p.mask) - masked_mean(r_e, e.mask)

    assert gap(t.state.params) < gap(t.init_state.params) - 0.3  # the update lowers the reward gap
    alphas = np.asarray(t.state.alphas, np.float64)
    weights = alphas / alphas.mean() if fusion == "adaboost" else np.ones(W)
    for batch in (world.expert_test, world.policy_test):
        r = np.asarray(t.reward(t.state, batch))
        h = np.asarray(t.scores(t.state.params, batch), np.float64)
        # the policy gets R + r_max (reward_form "positive", the default) in [0, 2 r_max], scaled by
        # AdaBoost's per-step weights (mean 1)
        np.testing.assert_allclose(r, (r_max * np.tanh(h) + r_max) * weights[:, None], rtol=1e-5, atol=1e-6)
        assert np.all(r >= -1e-6) and np.all(r <= 2 * r_max * weights[:, None] + 1e-6)
        if fusion == "none":
            assert np.all(r <= 2 * r_max)
    r_e = masked_mean(t.reward(t.state, world.expert_test), world.expert_test.mask)
    r_p = masked_mean(t.reward(t.state, world.policy_test), world.policy_test.mask)
    assert r_e > r_p + 0.2


def test_unknown_switches_raise():
    clf = networks.make_classifier("mlp", 4, 2, True, 4)
    with pytest.raises(ValueError, match="unknown fusion 'boost'"):
        classifier.make_gail(clf, window=W, optimizer=adamw(1e-3), fusion="boost")
    with pytest.raises(ValueError, match="unknown reward_form 'zero'"):
        classifier.make_gail(clf, window=W, optimizer=adamw(1e-3), reward_form="zero")
    with pytest.raises(ValueError, match="unknown fusion"):
        classifier.make_irl(clf, window=W, optimizer=adamw(1e-3, "irl"), fusion="x")
    with pytest.raises(ValueError, match="unknown reward_form"):
        classifier.make_irl(clf, window=W, optimizer=adamw(1e-3, "irl"), reward_form="zero")
    with pytest.raises(ValueError, match="unknown fusion_reward 'sum'"):
        classifier.make_gail(clf, window=W, optimizer=adamw(1e-3), fusion_reward="sum")


def test_irl_negative_form_is_r_max_tanh_minus_r_max():
    clf = networks.make_classifier("mlp", 4, 2, True, 4)
    learner = classifier.make_irl(clf, window=3, optimizer=adamw(1e-3, "irl"), r_max=2.0, reward_form="negative")
    state = learner.init(jax.random.key(0))
    obs = jax.random.normal(jax.random.key(1), (3, 5, 4)) * 10
    batch = classifier.SequenceBatch(obs, jnp.zeros((3, 5), jnp.int32), jnp.zeros((3, 5)), jnp.ones((3, 5)))
    r = np.asarray(learner.reward(state, batch))
    h = np.asarray(clf.sequence(state.params, clf.initial_carry(5), batch.obs, batch.action, batch.reset))
    assert np.ptp(h) > 0.1  # the scores vary, so the formula below is checked at many points
    np.testing.assert_allclose(r, 2.0 * np.tanh(h) - 2.0, rtol=1e-5, atol=1e-6)  # r_max tanh(h) - r_max
    assert np.all(r <= 0) and np.all(r >= -4.0)


def test_sample_expert_steps_draws_each_step_on_its_own():
    """GAIL's expert batch for an MLP discriminator: every step uniform over the N, independent of its
    neighbours in the [W, N] layout (consecutive stream positions only by chance, ~1/N), reset everywhere."""
    lengths, n, stream = _labelled_stream()
    w, n_win = 10, 800
    batch = jax.jit(classifier.sample_expert_steps, static_argnums=(4, 5))(jax.random.key(0), *stream, w, n_win)
    assert batch.obs.shape == (w, n_win, 4) and batch.action.shape == (w, n_win)
    np.testing.assert_array_equal(batch.mask, np.ones((w, n_win)))
    np.testing.assert_array_equal(batch.reset, np.ones((w, n_win)))
    offset = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    k, t = np.asarray(batch.obs[..., 0]).astype(int), np.asarray(batch.obs[..., 1]).astype(int)
    np.testing.assert_array_equal(batch.action, (t + k) % 2)  # each drawn step keeps its own action
    pos = offset[k] + t
    counts = np.bincount(pos.ravel(), minlength=n)  # uniform (chi-square, 72 d.o.f., 99.9% level: 116.1)
    chi2 = ((counts - w * n_win / n) ** 2 / (w * n_win / n)).sum()
    assert chi2 < 116.1, chi2
    consecutive = np.mean(pos[1:] == (pos[:-1] + 1) % n)
    assert consecutive < 5.0 / n, consecutive  # windows would give 1.0
