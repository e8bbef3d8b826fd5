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


# ---------------------------------------------------------------------------------------------
# Order-free rules (issue 38): "independent" and "greedy".
# ---------------------------------------------------------------------------------------------


def np_independent(scores, labels, mask, clip=1e-6):
    """Each step's alpha from its own error under uniform weights, in float64."""
    scores, labels, mask = (np.asarray(x, np.float64) for x in (scores, labels, mask))
    out = np.zeros(scores.shape[0])
    for t in range(scores.shape[0]):
        m = mask[t]
        if m.sum() == 0:
            continue
        eps = np.sum(m * (np.where(scores[t] >= 0, 1.0, -1.0) != labels)) / m.sum()
        eps = min(max(eps, clip), 1 - clip)
        out[t] = max(0.0, 0.5 * np.log((1 - eps) / eps))
    return out


def np_greedy(scores, labels, mask, clip=1e-6):
    """AdaBoost over the pool of steps, round by round (the module docstring), in float64."""
    scores, labels, mask = (np.asarray(x, np.float64) for x in (scores, labels, mask))
    w_steps, n = scores.shape
    pred = np.where(scores >= 0, 1.0, -1.0)
    real = mask.sum(axis=1) > 0
    w = np.full(n, 1.0 / n)
    out = np.zeros(w_steps)
    for _ in range(w_steps):
        eps = np.array([np.sum(w * mask[t] * (pred[t] != labels)) / np.sum(w * mask[t]) if real[t] else np.inf
                        for t in range(w_steps)])
        margin = (scores * labels * mask).sum(1) / np.maximum(mask.sum(1), 1.0)
        best = max(np.flatnonzero(eps <= eps.min() + 1e-6), key=lambda t: margin[t])  # ties: the widest margin
        if not real[best]:
            break
        e = min(max(eps[best], clip), 1 - clip)
        alpha = max(0.0, 0.5 * np.log((1 - e) / e))
        if alpha == 0:
            break
        group = [t for t in range(w_steps) if real[t] and np.array_equal(mask[t], mask[best])
                 and np.array_equal(pred[t][mask[t] > 0], pred[best][mask[best] > 0])]
        out[group] += alpha / len(group)
        w = w * np.exp(-alpha * labels * pred[best] * mask[best])
        w = w / w.sum()
        if eps[best] <= clip:
            break
    return out


def rising_accuracy_batch(seed, errors=(0.3, 0.2, 0.1, 0.05, 0.02, 0.01), n=2000, nested=False):
    """Step t of each window is wrong with probability errors[t] (|h| random): independently, or
    `nested` (as a recurrent classifier's steps are correlated: window n has a difficulty d_n ~ U(0, 1)
    and step t is wrong where d_n < errors[t], so an accurate step's mistakes are a less accurate one's too)."""
    rng = np.random.default_rng(seed)
    labels = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    draws = rng.random((1 if nested else len(errors), n))
    wrong = draws < np.asarray(errors)[:, None]
    scores = np.where(wrong, -1.0, 1.0) * labels * rng.uniform(0.1, 2.0, (len(errors), n))
    return scores.astype(np.float32), labels.astype(np.float32), np.ones(scores.shape, np.float32)


RULES = {"independent": np_independent, "greedy": np_greedy}


@pytest.mark.parametrize("rule", list(RULES))
@pytest.mark.parametrize("seed", range(3))
def test_order_free_rules_match_numpy(rule, seed):
    scores, labels, mask = random_batch(seed)
    got = np.asarray(jax.jit(adaboost.alphas_by_rule, static_argnums=3)(scores, labels, mask, rule))
    np.testing.assert_allclose(got, RULES[rule](scores, labels, mask), rtol=1e-4, atol=1e-5)


def test_independent_alphas_are_each_steps_uniform_error_alpha():
    # step t's alpha is what the sequential rule gives it as its first step (uniform weights)
    scores, labels, mask = random_batch(5)
    got = np.asarray(adaboost.independent_alphas(scores, labels, mask))
    for t in range(scores.shape[0]):
        first = np.asarray(alphas_jit(scores[t:t + 1], labels, mask[t:t + 1]))[0]
        np.testing.assert_allclose(got[t], first, rtol=1e-6)


@pytest.mark.parametrize("rule", list(RULES))
def test_order_free_rules_give_the_most_accurate_steps_the_most_weight(rule):
    """Accuracy rising along the window, with correlated mistakes: the order-free weights rise with
    it; the sequential rule's do not (the most accurate step comes after others that made the same
    mistakes, so its weighted error is near 0.5)."""
    scores, labels, mask = rising_accuracy_batch(0, nested=True)
    got = np.asarray(adaboost.alphas_by_rule(scores, labels, mask, rule))
    assert int(np.argmax(got)) == scores.shape[0] - 1, got
    if rule == "independent":
        assert np.all(np.diff(got) > 0), got
    sequential = np.asarray(adaboost.adaboost_alphas(scores, labels, mask))
    assert int(np.argmax(sequential)) != scores.shape[0] - 1, sequential


@pytest.mark.parametrize("rule", list(RULES))
@pytest.mark.parametrize("duplicate", [(1, 4), (5, 2)], ids=["weak", "best"])
def test_identical_steps_share_their_weight_equally(rule, duplicate):
    """Step `dst` a copy of step `src`: both get one weight. For "greedy" the pair shares what one
    of them alone would get (the copy adds no weak classifier)."""
    src, dst = duplicate
    scores, labels, mask = rising_accuracy_batch(1)
    copied = scores.copy()
    copied[dst] = scores[src]
    got = np.asarray(adaboost.alphas_by_rule(copied, labels, mask, rule))
    assert got[src] > 0 and got[src] == got[dst], got
    sequential = np.asarray(adaboost.adaboost_alphas(copied, labels, mask))
    assert sequential[max(duplicate)] < 0.1 * sequential[min(duplicate)]  # the later copy: error near 0.5
    if rule == "greedy":
        alone = np.asarray(adaboost.greedy_alphas(np.delete(copied, dst, 0), labels, mask[:-1]))
        np.testing.assert_allclose(got[src] * 2, alone[src if src < dst else src - 1], rtol=1e-5)


@pytest.mark.parametrize("rule", list(RULES))
@pytest.mark.parametrize("seed", range(3))
def test_order_free_weights_permute_with_the_steps(rule, seed):
    scores, labels, _ = rising_accuracy_batch(seed, errors=(0.45, 0.3, 0.35, 0.2, 0.1, 0.25, 0.05, 0.15), n=300)
    mask = (np.random.default_rng(seed + 10).random(scores.shape) > 0.2).astype(np.float32)
    perm = np.random.default_rng(seed).permutation(8)
    got = np.asarray(adaboost.alphas_by_rule(scores, labels, mask, rule))
    permuted = np.asarray(adaboost.alphas_by_rule(scores[perm], labels, mask[perm], rule))
    np.testing.assert_allclose(permuted, got[perm], rtol=1e-5, atol=1e-6)
    assert np.count_nonzero(got) >= 2
    sequential = np.asarray(alphas_jit(scores, labels, mask))
    assert not np.allclose(np.asarray(alphas_jit(scores[perm], labels, mask[perm])), sequential[perm])


def test_greedy_stops_once_the_weighted_error_reaches_zero():
    scores, labels, mask = rising_accuracy_batch(2)
    scores[3] = np.abs(scores[3]) * labels  # step 3 separates the batch
    got = np.asarray(adaboost.greedy_alphas(scores, labels, mask))
    np.testing.assert_allclose(got[3], 0.5 * math.log((1 - 1e-6) / 1e-6), rtol=1e-4)
    assert np.all(np.delete(got, 3) == 0), got
    # and no step better than chance: no weight at all
    coin = np.where(np.arange(scores.shape[1]) % 2 == 0, 1.0, -1.0).astype(np.float32)
    np.testing.assert_array_equal(adaboost.greedy_alphas(np.tile(coin, (6, 1)), np.ones_like(coin),
                                                         np.ones((6, coin.size), np.float32)), np.zeros(6))


def test_sequential_rule_by_name_is_adaboost_alphas_bitwise():
    scores, labels, mask = random_batch(4)
    np.testing.assert_array_equal(adaboost.alphas_by_rule(scores, labels, mask, "sequential"),
                                  adaboost.adaboost_alphas(scores, labels, mask))
    with pytest.raises(ValueError, match="unknown alpha rule 'vote'"):
        adaboost.alphas_by_rule(scores, labels, mask, "vote")


def test_greedy_breaks_ties_between_different_steps_by_margin_not_order():
    """Two steps with the same number of mistakes on different windows: which goes first (and so
    their weights) follows the wider margin, whichever comes first in the window."""
    n = 100
    labels = np.where(np.arange(n) % 2 == 0, 1.0, -1.0).astype(np.float32)
    scores = np.tile(labels, (3, 1))
    scores[0, :10] *= -1  # step 0 wrong on windows 0..9
    scores[1, 10:20] *= -1  # step 1 wrong on windows 10..19, with a wider margin elsewhere
    scores[1] *= 2.0
    scores[2, :40] *= -1  # step 2 worse
    mask = np.ones_like(scores)
    got = np.asarray(adaboost.greedy_alphas(scores, labels, mask))
    swapped = np.asarray(adaboost.greedy_alphas(scores[[1, 0, 2]], labels, mask))
    np.testing.assert_allclose(swapped, got[[1, 0, 2]], rtol=1e-6)
    assert got[0] > 0 and got[1] > 0 and abs(got[0] - got[1]) > 0.1  # which goes first matters
    np.testing.assert_allclose(got, np_greedy(scores, labels, mask), rtol=1e-5)
