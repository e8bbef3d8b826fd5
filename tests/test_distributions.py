"""Tests of simile_jax.distributions against closed forms written in numpy and Monte-Carlo estimates.

The references are written from the textbook densities (products of normal pdfs, the
multivariate-normal entropy and KL with diagonal covariance), not from the module's formulas.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import distributions

cat = distributions.categorical
gauss = distributions.diag_gaussian
N_MC = 200_000


def np_softmax(logits):
    z = np.exp(logits - logits.max(-1, keepdims=True))
    return z / z.sum(-1, keepdims=True)


@pytest.fixture(scope="module")
def logits():
    rng = np.random.default_rng(0)
    return (rng.normal(size=(3, 5, 4)) * 2.0).astype(np.float32)  # batch [3, 5], A = 4


@pytest.fixture(scope="module")
def gparams():
    rng = np.random.default_rng(1)
    mean = rng.normal(size=(3, 5, 2)).astype(np.float32)
    log_std = rng.uniform(-1.0, 0.7, size=(3, 5, 2)).astype(np.float32)
    return distributions.GaussianParams(jnp.asarray(mean), jnp.asarray(log_std))


# ---------------------------------------------------------------------------------------------
# Categorical.
# ---------------------------------------------------------------------------------------------


def test_categorical_log_prob_entropy_kl_closed_form(logits):
    p = np_softmax(logits.astype(np.float64))
    actions = np.random.default_rng(2).integers(0, 4, size=(3, 5))
    expected_logp = np.log(np.take_along_axis(p, actions[..., None], -1)[..., 0])
    np.testing.assert_allclose(
        cat.log_prob(jnp.asarray(logits), jnp.asarray(actions)), expected_logp, rtol=1e-5
    )
    np.testing.assert_allclose(cat.entropy(jnp.asarray(logits)), -np.sum(p * np.log(p), -1), rtol=1e-5)
    q_logits = logits[::-1].copy()
    q = np_softmax(q_logits.astype(np.float64))
    np.testing.assert_allclose(
        cat.kl(jnp.asarray(logits), jnp.asarray(q_logits)),
        np.sum(p * np.log(p / q), -1),
        rtol=1e-5,
        atol=1e-6,
    )
    np.testing.assert_array_equal(cat.mode(jnp.asarray(logits)), logits.argmax(-1))
    assert cat.log_prob(jnp.asarray(logits), jnp.asarray(actions)).shape == (3, 5)


def test_categorical_hand_worked():
    # logits [0, log 3]: probabilities [1/4, 3/4]
    logits = jnp.array([0.0, math.log(3.0)])
    np.testing.assert_allclose(cat.log_prob(logits, jnp.array(1)), math.log(0.75), rtol=1e-6)
    np.testing.assert_allclose(
        cat.entropy(logits), -(0.25 * math.log(0.25) + 0.75 * math.log(0.75)), rtol=1e-6
    )
    # KL([1/4, 3/4] || [1/2, 1/2]) = 1/4 log(1/2) + 3/4 log(3/2)
    np.testing.assert_allclose(
        cat.kl(logits, jnp.zeros(2)), 0.25 * math.log(0.5) + 0.75 * math.log(1.5), rtol=1e-6
    )
    # logits are shift invariant
    np.testing.assert_allclose(cat.kl(logits, logits + 5.0), 0.0, atol=1e-6)
    # uniform over A: entropy log A
    np.testing.assert_allclose(cat.entropy(jnp.zeros(7)), math.log(7), rtol=1e-6)


def test_categorical_kl_self_zero_and_nonnegative(logits):
    np.testing.assert_allclose(cat.kl(jnp.asarray(logits), jnp.asarray(logits)), 0.0, atol=1e-6)
    rng = np.random.default_rng(3)
    p, q = (jnp.asarray(rng.normal(size=(200, 6)) * 3, jnp.float32) for _ in range(2))
    kl = np.asarray(cat.kl(p, q))
    assert np.all(kl >= -1e-6) and np.mean(kl) > 0.1


def test_categorical_monte_carlo(logits):
    lg = jnp.asarray(logits[0, 0])  # one distribution over 4 actions
    q = jnp.asarray(logits[1, 2])
    samples = jax.jit(lambda k: jax.vmap(lambda kk: cat.sample(kk, lg))(jax.random.split(k, N_MC)))(
        jax.random.key(0)
    )
    assert samples.dtype == jnp.int32 and samples.shape == (N_MC,)
    freq = np.bincount(np.asarray(samples), minlength=4) / N_MC
    p = np_softmax(np.asarray(lg, np.float64))
    np.testing.assert_allclose(freq, p, atol=4 * np.sqrt(0.25 / N_MC))
    logp = np.asarray(cat.log_prob(jnp.broadcast_to(lg, (N_MC, 4)), samples))
    logq = np.asarray(cat.log_prob(jnp.broadcast_to(q, (N_MC, 4)), samples))
    np.testing.assert_allclose(np.mean(-logp), float(cat.entropy(lg)), atol=0.02)
    np.testing.assert_allclose(np.mean(logp - logq), float(cat.kl(lg, q)), atol=0.03)


def test_categorical_sample_batched_shape(logits):
    a = cat.sample(jax.random.key(1), jnp.asarray(logits))
    assert a.shape == (3, 5) and a.dtype == jnp.int32
    assert int(a.min()) >= 0 and int(a.max()) < 4


# ---------------------------------------------------------------------------------------------
# Diagonal Gaussian.
# ---------------------------------------------------------------------------------------------


def np_normal_pdf(x, mu, sigma):
    return np.exp(-((x - mu) ** 2) / (2 * sigma**2)) / (np.sqrt(2 * np.pi) * sigma)


def np_mvn_entropy(sigma):
    """0.5 log((2 pi e)^k det Sigma) with Sigma = diag(sigma^2)."""
    k = sigma.shape[-1]
    return 0.5 * (k * np.log(2 * np.pi * np.e) + np.sum(np.log(sigma**2), -1))


def np_mvn_kl(mu_p, sig_p, mu_q, sig_q):
    """KL(N_p || N_q) = 0.5 [tr(Sq^-1 Sp) + (mq - mp)^T Sq^-1 (mq - mp) - k + log(det Sq / det Sp)]."""
    k = mu_p.shape[-1]
    var_p, var_q = sig_p**2, sig_q**2
    return 0.5 * (
        np.sum(var_p / var_q, -1)
        + np.sum((mu_q - mu_p) ** 2 / var_q, -1)
        - k
        + np.log(np.prod(var_q, -1) / np.prod(var_p, -1))
    )


def test_gaussian_log_prob_entropy_kl_closed_form(gparams):
    mu, sig = np.asarray(gparams.mean, np.float64), np.exp(np.asarray(gparams.log_std, np.float64))
    x = np.random.default_rng(4).normal(size=mu.shape)
    expected = np.log(np.prod(np_normal_pdf(x, mu, sig), -1))
    np.testing.assert_allclose(gauss.log_prob(gparams, jnp.asarray(x, jnp.float32)), expected, rtol=1e-5)
    np.testing.assert_allclose(gauss.entropy(gparams), np_mvn_entropy(sig), rtol=1e-5)
    q = distributions.GaussianParams(gparams.mean[::-1], gparams.log_std[:, ::-1])
    mu_q, sig_q = np.asarray(q.mean, np.float64), np.exp(np.asarray(q.log_std, np.float64))
    np.testing.assert_allclose(gauss.kl(gparams, q), np_mvn_kl(mu, sig, mu_q, sig_q), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(gauss.mode(gparams), gparams.mean)
    assert gauss.log_prob(gparams, jnp.asarray(x, jnp.float32)).shape == (3, 5)


def test_gaussian_hand_worked():
    # standard normal in 1-D at x = 1: log pdf = -0.5 - 0.5 log(2 pi)
    p = distributions.GaussianParams(jnp.zeros(1), jnp.zeros(1))
    np.testing.assert_allclose(gauss.log_prob(p, jnp.ones(1)), -0.5 - 0.5 * math.log(2 * math.pi), rtol=1e-6)
    np.testing.assert_allclose(gauss.entropy(p), 0.5 * math.log(2 * math.pi * math.e), rtol=1e-6)
    # KL(N(1, 1) || N(0, 2^2)) = log 2 + (1 + 1) / 8 - 1/2
    q = distributions.GaussianParams(jnp.zeros(1), jnp.full(1, math.log(2.0)))
    p1 = distributions.GaussianParams(jnp.ones(1), jnp.zeros(1))
    np.testing.assert_allclose(gauss.kl(p1, q), math.log(2.0) + 2.0 / 8.0 - 0.5, rtol=1e-6)


def test_gaussian_kl_self_zero_and_nonnegative(gparams):
    np.testing.assert_allclose(gauss.kl(gparams, gparams), 0.0, atol=1e-6)
    rng = np.random.default_rng(5)
    p = distributions.GaussianParams(*(jnp.asarray(rng.normal(size=(200, 3)), jnp.float32) for _ in range(2)))
    q = distributions.GaussianParams(*(jnp.asarray(rng.normal(size=(200, 3)), jnp.float32) for _ in range(2)))
    kl = np.asarray(gauss.kl(p, q))
    assert np.all(kl >= -1e-6) and np.mean(kl) > 0.1


def test_gaussian_monte_carlo(gparams):
    p = distributions.GaussianParams(gparams.mean[0, 0], gparams.log_std[0, 0])  # A = 2
    q = distributions.GaussianParams(gparams.mean[1, 3], gparams.log_std[1, 3])
    batch = distributions.GaussianParams(
        jnp.broadcast_to(p.mean, (N_MC, 2)), jnp.broadcast_to(p.log_std, (N_MC, 2))
    )
    qb = distributions.GaussianParams(
        jnp.broadcast_to(q.mean, (N_MC, 2)), jnp.broadcast_to(q.log_std, (N_MC, 2))
    )
    x = gauss.sample(jax.random.key(0), batch)
    assert x.shape == (N_MC, 2) and x.dtype == jnp.float32
    x_np = np.asarray(x, np.float64)
    sig = np.exp(np.asarray(p.log_std, np.float64))
    np.testing.assert_allclose(x_np.mean(0), np.asarray(p.mean), atol=4 * sig.max() / np.sqrt(N_MC))
    np.testing.assert_allclose(x_np.var(0), sig**2, rtol=0.02)
    assert abs(np.corrcoef(x_np.T)[0, 1]) < 0.01  # independent coordinates
    logp, logq = np.asarray(gauss.log_prob(batch, x)), np.asarray(gauss.log_prob(qb, x))
    np.testing.assert_allclose(np.mean(-logp), float(gauss.entropy(p)), atol=0.02)
    np.testing.assert_allclose(
        np.mean(logp - logq), float(gauss.kl(p, q)), atol=0.05 * max(1.0, float(gauss.kl(p, q)))
    )


def test_for_action_space():
    assert distributions.for_action_space(True) is cat and cat.discrete
    assert distributions.for_action_space(False) is gauss and not gauss.discrete


def test_kl_gradients_vanish_at_p_equals_q(logits, gparams):
    """TRPO's Fisher-vector products rely on grad KL(p_old, p) = 0 at p = p_old."""
    lg = jnp.asarray(logits)
    g = jax.grad(lambda q: jnp.sum(cat.kl(jax.lax.stop_gradient(lg), q)))(lg)
    np.testing.assert_allclose(g, 0.0, atol=1e-6)
    g = jax.grad(lambda q: jnp.sum(gauss.kl(jax.lax.stop_gradient(gparams), q)))(gparams)
    for leaf in jax.tree.leaves(g):
        np.testing.assert_allclose(leaf, 0.0, atol=1e-6)
