"""AdaBoost fusion of a recurrent classifier's per-step outputs (SIMILE, Section 3.3).

Our reading (docs/simile.md): on a batch of N windows of W steps, step t of the window is weak
classifier t with output `h_t` (a logit: positive says "expert"). Walking t = 0..W-1 in order, as
discrete AdaBoost does, with weights `w` over the N windows (uniform at first):

    eps_t   = sum_n w_n m_tn [sign(h_tn) != y_n] / sum_n w_n m_tn
    alpha_t = max(0, 0.5 * log((1 - eps_t) / eps_t))      (eps_t clipped to [1e-6, 1 - 1e-6])
    w_n    <- w_n * exp(-alpha_t * y_n * sign(h_tn) * m_tn),  then normalised

with labels `y in {-1, +1}` and `m` the mask of real steps. A weak classifier worse than chance
gets weight 0 (rather than a negative weight, which would flip its sign). The fused score of
window n is `F_n = sum_t alpha_t m_tn h_tn / sum_t alpha_t m_tn`. The weights are statistics of
the batch: no gradient flows through them.

That walk is one reading (`TrainConfig.fusion_alphas="sequential"`, `adaboost_alphas`). The W weak
classifiers were never trained on the reweighted windows and are strongly correlated, so after one
accurate step the next one's weighted error is near 0.5 (its alpha near 0), and once the weighted
error reaches 0 every later alpha is clipped at 6.91: the order of the positions, not their
accuracy, sets the weights. Two rules do not depend on that order:

- `"independent"` (`independent_alphas`): each position's own error under uniform weights,
  `eps_t = sum_n m_tn [sign(h_tn) != y_n] / sum_n m_tn`, alpha_t as above. The weights permute with
  the positions, and identical positions get identical weights.
- `"greedy"` (`greedy_alphas`): AdaBoost choosing its weak classifier from the pool of the W
  positions: each round takes the position of least weighted error, adds its alpha (shared equally
  among the positions identical to it: the same predictions on the same real steps) and reweights
  the windows as above; it stops once the chosen error reaches 0 (after giving it the clipped
  alpha) or no position beats chance, and after at most W rounds. Between positions that differ but
  have the same weighted error (to `TIE`: float32 sums of the same weights differ in rounding), the
  one of larger mean margin `y h` over its real steps is taken, so that the choice does not depend
  on the order either.
"""

from __future__ import annotations

from typing import get_args

import jax
import jax.numpy as jnp

from simile_jax import switches

EPS_CLIP = 1e-6
ALPHA_RULES = get_args(switches.FusionAlphas)  # ("sequential", "independent", "greedy")
TIE = 1e-6  # weighted errors this close are a tie in the greedy rule


def _alpha_of(h_t, m_t, weights, labels):
    """alpha of one weak classifier `h_t [N]` (mask `m_t [N]`) under window weights `weights [N]`,
    and its predictions `[N]` in {-1, +1}; 0 where the step has no real entry."""
    pred = jnp.where(h_t >= 0, 1.0, -1.0)
    wm = weights * m_t
    eps = jnp.sum(wm * (pred != labels)) / jnp.maximum(jnp.sum(wm), 1e-12)
    eps = jnp.clip(eps, EPS_CLIP, 1.0 - EPS_CLIP)
    alpha = jnp.maximum(0.0, 0.5 * jnp.log((1.0 - eps) / eps))
    return jnp.where(jnp.sum(m_t) > 0, alpha, 0.0), pred


def _check_shapes(scores, labels, mask):
    if scores.ndim != 2 or mask.shape != scores.shape or labels.shape != scores.shape[1:]:
        raise ValueError(f"expected scores [W, N], mask [W, N], labels [N]; got {scores.shape}, "
                         f"{mask.shape}, {labels.shape}")


def alphas_by_rule(scores: jax.Array, labels: jax.Array, mask: jax.Array,
                   rule: switches.FusionAlphas = "sequential") -> jax.Array:
    """AdaBoost weights `alpha [W]` by `rule` (one of `ALPHA_RULES`; shapes as `adaboost_alphas`)."""
    if rule == "sequential":
        return adaboost_alphas(scores, labels, mask)
    if rule == "independent":
        return independent_alphas(scores, labels, mask)
    if rule == "greedy":
        return greedy_alphas(scores, labels, mask)
    raise ValueError(f"unknown alpha rule {rule!r}; expected one of {ALPHA_RULES}")


def adaboost_alphas(scores: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """AdaBoost weights `alpha [W]` of the W per-step weak classifiers.

    Args:
      scores: [W, N] per-step outputs h_t (sign = predicted class).
      labels: [N] +1 (expert) or -1 (policy).
      mask: [W, N] 1 for real steps, 0 for padding.
    """
    _check_shapes(scores, labels, mask)
    scores = jax.lax.stop_gradient(scores)
    n = scores.shape[1]

    def body(weights, inputs):
        h_t, m_t = inputs
        alpha, pred = _alpha_of(h_t, m_t, weights, labels)
        weights = weights * jnp.exp(-alpha * labels * pred * m_t)
        return weights / jnp.sum(weights), alpha

    _, alphas = jax.lax.scan(body, jnp.full((n,), 1.0 / n, scores.dtype), (scores, mask))
    return alphas


def independent_alphas(scores: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Order-free weights `alpha [W]`: each step's alpha from its own error under uniform window
    weights (the module docstring; shapes as `adaboost_alphas`)."""
    _check_shapes(scores, labels, mask)
    scores = jax.lax.stop_gradient(scores)
    uniform = jnp.full(scores.shape[1:], 1.0 / scores.shape[1], scores.dtype)
    return jax.vmap(lambda h_t, m_t: _alpha_of(h_t, m_t, uniform, labels)[0])(scores, mask)


def greedy_alphas(scores: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Weights `alpha [W]` of AdaBoost choosing, round by round, the position of least weighted
    error from the pool of the W (the module docstring; shapes as `adaboost_alphas`)."""
    scores, labels, mask = jnp.asarray(scores), jnp.asarray(labels), jnp.asarray(mask)
    _check_shapes(scores, labels, mask)
    scores = jax.lax.stop_gradient(scores)
    w, n = scores.shape
    pred = jnp.where(scores >= 0, 1.0, -1.0)  # [W, N]
    wrong = (pred != labels).astype(scores.dtype)
    real = jnp.sum(mask, axis=1) > 0  # [W]
    margin = jnp.sum(scores * labels * mask, axis=1) / jnp.maximum(jnp.sum(mask, axis=1), 1.0)
    # identical positions: the same real steps and the same predictions on them ([W, W], weight-free)
    same = jnp.all((mask[:, None] == mask[None]) & ((pred[:, None] == pred[None]) | (mask[None] == 0)), axis=-1)

    def round_(carry, _):
        weights, alphas, stopped = carry
        wm = weights * mask
        eps = jnp.sum(wm * wrong, axis=1) / jnp.maximum(jnp.sum(wm, axis=1), 1e-12)
        eps = jnp.where(real, eps, jnp.inf)
        best = jnp.argmax(jnp.where(eps <= jnp.min(eps) + TIE, margin, -jnp.inf))  # least error, then widest margin
        e = jnp.clip(eps[best], EPS_CLIP, 1.0 - EPS_CLIP)
        alpha = jnp.maximum(0.0, 0.5 * jnp.log((1.0 - e) / e))
        alpha = jnp.where(stopped | ~real[best], 0.0, alpha)
        group = same[best] & real
        alphas = alphas + alpha * group / jnp.maximum(jnp.sum(group), 1)
        weights = weights * jnp.exp(-alpha * labels * pred[best] * mask[best])
        stopped = stopped | (eps[best] <= EPS_CLIP) | (alpha == 0)
        return (weights / jnp.sum(weights), alphas, stopped), None

    init = (jnp.full((n,), 1.0 / n, scores.dtype), jnp.zeros((w,), scores.dtype), jnp.zeros((), bool))
    (_, alphas, _), _ = jax.lax.scan(round_, init, None, w)
    return alphas


def fuse(scores: jax.Array, alphas: jax.Array, mask: jax.Array) -> jax.Array:
    """Fused score `[N]` of each window: the alpha-weighted mean of its real steps' outputs.

    Falls back to the plain mean over real steps where every alpha is 0.
    """
    if jnp.ndim(scores) != 2 or jnp.shape(mask) != jnp.shape(scores) or jnp.shape(alphas) != jnp.shape(scores)[:1]:
        raise ValueError(f"expected scores [W, N], alphas [W], mask [W, N]; got {jnp.shape(scores)}, "
                         f"{jnp.shape(alphas)}, {jnp.shape(mask)}")
    weights = alphas[:, None] * mask
    total = jnp.sum(weights, axis=0)
    plain = jnp.sum(scores * mask, axis=0) / jnp.maximum(jnp.sum(mask, axis=0), 1.0)
    fused = jnp.sum(scores * weights, axis=0) / jnp.maximum(total, 1e-12)
    return jnp.where(total > 0, fused, plain)


def step_weights(alphas: jax.Array) -> jax.Array:
    """Per-step reward weights `[W]`: alpha over its mean, so they average to 1 (all 1 if alpha is 0)."""
    if jnp.ndim(alphas) != 1:
        raise ValueError(f"expected alphas [W], got shape {jnp.shape(alphas)}")
    mean = jnp.mean(alphas)
    return jnp.where(mean > 0, alphas / jnp.maximum(mean, 1e-12), jnp.ones_like(alphas))
