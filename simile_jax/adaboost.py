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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

EPS_CLIP = 1e-6


def adaboost_alphas(scores: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """AdaBoost weights `alpha [W]` of the W per-step weak classifiers.

    Args:
      scores: [W, N] per-step outputs h_t (sign = predicted class).
      labels: [N] +1 (expert) or -1 (policy).
      mask: [W, N] 1 for real steps, 0 for padding.
    """
    if scores.ndim != 2 or mask.shape != scores.shape or labels.shape != scores.shape[1:]:
        raise ValueError(f"expected scores [W, N], mask [W, N], labels [N]; got {scores.shape}, "
                         f"{mask.shape}, {labels.shape}")
    scores = jax.lax.stop_gradient(scores)
    n = scores.shape[1]

    def body(weights, inputs):
        h_t, m_t = inputs
        pred = jnp.where(h_t >= 0, 1.0, -1.0)
        wm = weights * m_t
        eps = jnp.sum(wm * (pred != labels)) / jnp.maximum(jnp.sum(wm), 1e-12)
        eps = jnp.clip(eps, EPS_CLIP, 1.0 - EPS_CLIP)
        alpha = jnp.maximum(0.0, 0.5 * jnp.log((1.0 - eps) / eps))
        alpha = jnp.where(jnp.sum(m_t) > 0, alpha, 0.0)
        weights = weights * jnp.exp(-alpha * labels * pred * m_t)
        return weights / jnp.sum(weights), alpha

    _, alphas = jax.lax.scan(body, jnp.full((n,), 1.0 / n, scores.dtype), (scores, mask))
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
