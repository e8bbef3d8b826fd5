"""Tests of simile_jax.adaboost against a plain numpy AdaBoost written from the module docstring."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import adaboost


def np_alphas(scores, labels, mask, clip=1e-6):
    """The recurrence of the module docstring, step by step in float64.

    Prediction: +1 where h >= 0 (a zero logit counts as "expert", as in the module), else -1.
    """
    scores, labels, mask = (np.asarray(x, np.float64) for x in (scores, labels, mask))
    w_steps, n = scores.shape
    w = np.full(n, 1.0 / n)
    alphas = np.zeros(w_steps)
    for t in range(w_steps):
        pred = np.where(scores[t] >= 0, 1.0, -1.0)
        m = mask[t]
        if m.sum() == 0:
            alphas[t] = 0.0  # no real step: no weak classifier; weights unchanged (exp(0) = 1)
            continue
        eps = np.sum(w * m * (pred != labels)) / np.sum(w * m)
        eps = min(max(eps, clip), 1 - clip)
        alphas[t] = max(0.0, 0.5 * np.log((1 - eps) / eps))
        w = w * np.exp(-alphas[t] * labels * pred * m)
        w = w / w.sum()
    return alphas


def np_fuse(scores, alphas, mask):
    scores, mask = np.asarray(scores, np.float64), np.asarray(mask, np.float64)
    out = np.zeros(scores.shape[1])
    for n in range(scores.shape[1]):
        wts = np.asarray(alphas, np.float64) * mask[:, n]
        if wts.sum() > 0:
            out[n] = np.sum(wts * scores[:, n]) / wts.sum()
        else:
            out[n] = np.sum(mask[:, n] * scores[:, n]) / max(mask[:, n].sum(), 1.0)
    return out


alphas_jit = jax.jit(adaboost.adaboost_alphas)
fuse_jit = jax.jit(adaboost.fuse)


def random_batch(seed, w=8, n=30, masked_frac=0.3):
    """Per-step scores of varying quality: informative, useless and worse-than-chance steps."""
    rng = np.random.default_rng(seed)
    labels = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    quality = rng.uniform(-1.0, 2.5, size=(w, 1))  # < 0: worse than chance
    scores = quality * labels[None, :] + rng.normal(size=(w, n))
    mask = (rng.random((w, n)) > masked_frac).astype(np.float32)
    mask[rng.integers(0, w)] = 0.0  # one step with no real entry at all
    return scores.astype(np.float32), labels.astype(np.float32), mask


# ---------------------------------------------------------------------------------------------
# A tiny example worked by hand.
# ---------------------------------------------------------------------------------------------

# W = 2 steps, N = 4 windows, labels y = [+1, +1, -1, -1].
#
# Step 0: h = [ 1,  2, -1,  1], mask [1, 1, 1, 1]: window 3 is wrong (says +1, is -1).
#   w = [1/4]*4, eps_0 = 1/4, alpha_0 = 0.5 log(0.75 / 0.25) = 0.5 log 3 = 0.549306.
#   Reweight: right ones times exp(-alpha_0) = 1/sqrt 3, the wrong one times sqrt 3;
#   normalised: w = [1/6, 1/6, 1/6, 1/2] (the misclassified window carries half the weight).
# Step 1: h = [-1,  3, -2, -0.5], mask [1, 1, 1, 0]: window 0 wrong, window 3 padding.
#   eps_1 = (1/6) / (1/6 + 1/6 + 1/6) = 1/3, alpha_1 = 0.5 log((2/3) / (1/3)) = 0.5 log 2 = 0.346574.
#   (Without the mask eps_1 would be 1/6 and alpha_1 = 0.5 log 5.)
# Fused F_n = sum_t alpha_t m_tn h_tn / sum_t alpha_t m_tn, with a0 + a1 = 0.5 log 6:
#   F_0 = (a0 - a1) / (a0 + a1)     = log 1.5 / log 6   =  0.226294
#   F_1 = (2 a0 + 3 a1) / (a0 + a1) = log 72 / log 6    =  2.386853
#   F_2 = -(a0 + 2 a1) / (a0 + a1)  = -log 12 / log 6   = -1.386853
#   F_3 = (a0 * 1) / a0 (step 1 is padding)            =  1
# Step weights alpha / mean(alpha): [2 log 3 / log 6, 2 log 2 / log 6] = [1.226294, 0.773706].

HAND_SCORES = np.array([[1.0, 2.0, -1.0, 1.0], [-1.0, 3.0, -2.0, -0.5]], np.float32)
HAND_LABELS = np.array([1.0, 1.0, -1.0, -1.0], np.float32)
HAND_MASK = np.array([[1, 1, 1, 1], [1, 1, 1, 0]], np.float32)


def test_hand_worked_alphas():
    alphas = alphas_jit(HAND_SCORES, HAND_LABELS, HAND_MASK)
    np.testing.assert_allclose(alphas, [0.5 * math.log(3), 0.5 * math.log(2)], rtol=1e-6)
    np.testing.assert_allclose(alphas, [0.549306, 0.346574], atol=1e-6)
    unmasked = alphas_jit(HAND_SCORES, HAND_LABELS, np.ones_like(HAND_MASK))
    np.testing.assert_allclose(unmasked[1], 0.5 * math.log(5), rtol=1e-6)


def test_hand_worked_fuse_and_step_weights():
    alphas = alphas_jit(HAND_SCORES, HAND_LABELS, HAND_MASK)
    fused = fuse_jit(HAND_SCORES, alphas, HAND_MASK)
    l6 = math.log(6)
    np.testing.assert_allclose(
        fused, [math.log(1.5) / l6, math.log(72) / l6, -math.log(12) / l6, 1.0], rtol=1e-6
    )
    np.testing.assert_allclose(fused, [0.226294, 2.386853, -1.386853, 1.0], atol=1e-6)
    np.testing.assert_allclose(
        adaboost.step_weights(alphas), [2 * math.log(3) / l6, 2 * math.log(2) / l6], rtol=1e-6
    )


# ---------------------------------------------------------------------------------------------
# Against numpy.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_alphas_and_fuse_match_numpy_on_random_batches(seed):
    scores, labels, mask = random_batch(seed)
    alphas = np.asarray(alphas_jit(scores, labels, mask))
    ref = np_alphas(scores, labels, mask)
    np.testing.assert_allclose(alphas, ref, rtol=1e-4, atol=1e-5)
    assert np.all(alphas >= 0)
    np.testing.assert_allclose(
        fuse_jit(scores, alphas, mask), np_fuse(scores, ref, mask), rtol=1e-4, atol=1e-5
    )
    if seed == 0:  # the batch exercises every branch: a useless step (alpha 0) and a fully masked one
        assert np.any(ref == 0) and np.any(ref > 0.3)


def test_fixed_batch_against_numpy_with_clipping_and_worse_than_chance():
    labels = np.array([1, 1, 1, -1, -1, -1], np.float32)
    scores = np.array(
        [
            [2.0, 1.0, 3.0, -1.0, -2.0, -0.5],  # perfect: eps clipped to 1e-6
            [-1.0, -1.0, 1.0, 1.0, 1.0, -1.0],  # mostly wrong: alpha 0, weights unchanged
            [0.0, 1.0, -1.0, -1.0, 0.0, -1.0],  # a zero logit counts as +1
            [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],  # all +1, half masked away
        ],
        np.float32,
    )
    mask = np.ones_like(scores)
    mask[3, 3:] = 0.0
    alphas = np.asarray(alphas_jit(scores, labels, mask))
    np.testing.assert_allclose(alphas, np_alphas(scores, labels, mask), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(alphas[0], 0.5 * math.log((1 - 1e-6) / 1e-6), rtol=1e-4)
    assert alphas[1] == 0.0
    assert alphas[3] > 0  # on its real steps (all expert windows) it is right


def test_all_masked_step_gets_zero_and_changes_nothing():
    scores, labels, _ = random_batch(7, w=4, n=10)
    scores[1] = 0.8 * labels + scores[1]  # informative but imperfect: its reweighting matters
    mask = np.ones_like(scores)
    alphas = np.asarray(alphas_jit(scores, labels, mask))
    m2 = mask.copy()
    m2[1] = 0.0
    a2 = np.asarray(alphas_jit(scores, labels, m2))
    assert a2[1] == 0.0
    # removing step 1 entirely gives the same alphas for the other steps
    keep = [0, 2, 3]
    a3 = np.asarray(alphas_jit(scores[keep], labels, m2[keep]))
    np.testing.assert_allclose(a2[keep], a3, rtol=1e-6)
    assert not np.allclose(alphas[keep], a3)  # whereas step 1's reweighting did matter


def test_no_gradient_through_alphas():
    scores, labels, mask = random_batch(1)
    g = jax.grad(lambda s: jnp.sum(adaboost.adaboost_alphas(s, labels, mask)))(jnp.asarray(scores))
    np.testing.assert_array_equal(g, np.zeros_like(scores))
    # the fused score is differentiable in the scores, with the alpha weights as its gradient
    alphas = alphas_jit(scores, labels, mask)
    g = jax.grad(lambda s: jnp.sum(adaboost.fuse(s, alphas, mask)))(jnp.asarray(scores))
    wts = np.asarray(alphas)[:, None] * mask
    expected = np.where(
        wts.sum(0) > 0, wts / np.maximum(wts.sum(0), 1e-12), mask / np.maximum(mask.sum(0), 1.0)
    )
    np.testing.assert_allclose(g, expected, rtol=1e-5, atol=1e-7)


def test_vmap_matches_loop():
    batches = [random_batch(s) for s in range(3)]
    stacked = [np.stack(x) for x in zip(*batches, strict=True)]
    out = jax.vmap(adaboost.adaboost_alphas)(*stacked)
    for i, (sc, lb, mk) in enumerate(batches):
        np.testing.assert_allclose(out[i], alphas_jit(sc, lb, mk), rtol=1e-6)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"scores \[W, N\]"):
        adaboost.adaboost_alphas(jnp.zeros((3,)), jnp.zeros((3,)), jnp.zeros((3,)))
    with pytest.raises(ValueError):
        adaboost.adaboost_alphas(jnp.zeros((2, 3)), jnp.zeros((2,)), jnp.zeros((2, 3)))


# ---------------------------------------------------------------------------------------------
# fuse and step_weights.
# ---------------------------------------------------------------------------------------------


def test_fuse_falls_back_to_plain_mean_when_alphas_vanish():
    scores, _, mask = random_batch(3, w=5, n=7, masked_frac=0.2)
    fused = np.asarray(fuse_jit(scores, np.zeros(5, np.float32), mask))
    np.testing.assert_allclose(fused, np_fuse(scores, np.zeros(5), mask), rtol=1e-5, atol=1e-6)
    # a window with no real step: 0
    mask0 = mask.copy()
    mask0[:, 0] = 0.0
    assert float(fuse_jit(scores, np.ones(5, np.float32), mask0)[0]) == 0.0


def test_fuse_with_uniform_alphas_is_masked_mean():
    scores, _, mask = random_batch(4, w=5, n=9, masked_frac=0.2)
    mask[:, 3] = 1.0
    fused = np.asarray(fuse_jit(scores, np.full(5, 0.3, np.float32), mask))
    np.testing.assert_allclose(fused[3], scores[:, 3].mean(), rtol=1e-5)
    np.testing.assert_allclose(fused, np_fuse(scores, np.full(5, 0.3), mask), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_step_weights_mean_one(seed):
    scores, labels, mask = random_batch(seed)
    alphas = alphas_jit(scores, labels, mask)
    w = np.asarray(adaboost.step_weights(alphas))
    np.testing.assert_allclose(w.mean(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(w, np.asarray(alphas) / np.asarray(alphas).mean(), rtol=1e-6)
    np.testing.assert_array_equal(adaboost.step_weights(jnp.zeros(4)), np.ones(4))
