"""Action distributions as pure functions over their parameters.

A `Distribution` is a NamedTuple of functions, as optax's transformations are: it holds no
state. Its parameters ("dist params") are a plain array or NamedTuple of arrays with any leading
batch shape `[...]`:

- `categorical`: logits `[..., A]`; actions are int32 `[...]` in `[0, A)` (a float action is refused;
  a value out of range is not caught inside `jit`: `log_prob` gives NaN above A - 1 and wraps below 0).
- `diag_gaussian`: `GaussianParams(mean [..., A], log_std [..., A])`; actions float32 `[..., A]`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Distribution(NamedTuple):
    """Functions of one distribution family. Every function broadcasts over leading axes."""

    sample: Callable[[jax.Array, Any], jax.Array]  # (key, params) -> action [...]
    log_prob: Callable[[Any, jax.Array], jax.Array]  # (params, action) -> [...]
    entropy: Callable[[Any], jax.Array]  # params -> [...]
    kl: Callable[[Any, Any], jax.Array]  # (p, q) -> KL(p || q) [...]
    mode: Callable[[Any], jax.Array]  # params -> most likely action [...]
    discrete: bool


def _cat_sample(key, logits):
    return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)


def _cat_log_prob(logits, action):
    if not jnp.issubdtype(jnp.result_type(action), jnp.integer):
        raise ValueError(f"categorical log_prob: actions must be integers in [0, {jnp.shape(logits)[-1]}), got dtype "
                         f"{jnp.result_type(action)}")
    logp = jax.nn.log_softmax(logits, axis=-1)
    return jnp.take_along_axis(logp, action[..., None].astype(jnp.int32), axis=-1)[..., 0]


def _cat_entropy(logits):
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(logp) * logp, axis=-1)


def _cat_kl(p_logits, q_logits):
    logp = jax.nn.log_softmax(p_logits, axis=-1)
    logq = jax.nn.log_softmax(q_logits, axis=-1)
    return jnp.sum(jnp.exp(logp) * (logp - logq), axis=-1)


def _cat_mode(logits):
    return jnp.argmax(logits, axis=-1).astype(jnp.int32)


categorical = Distribution(_cat_sample, _cat_log_prob, _cat_entropy, _cat_kl, _cat_mode, True)


class GaussianParams(NamedTuple):
    """Diagonal Gaussian: `mean` and `log_std`, both `[..., A]`."""

    mean: jax.Array
    log_std: jax.Array


_LOG_2PI = math.log(2.0 * math.pi)


def _gauss_sample(key, p):
    noise = jax.random.normal(key, p.mean.shape, p.mean.dtype)
    return p.mean + jnp.exp(p.log_std) * noise


def _gauss_log_prob(p, action):
    if jnp.shape(action)[-1:] != jnp.shape(p.mean)[-1:]:
        raise ValueError(f"diag_gaussian log_prob: actions must end in the action size {jnp.shape(p.mean)[-1]} "
                         f"([..., A], as the mean {list(jnp.shape(p.mean))}), got shape {list(jnp.shape(action))}")
    z = (action - p.mean) * jnp.exp(-p.log_std)
    return jnp.sum(-0.5 * z**2 - p.log_std - 0.5 * _LOG_2PI, axis=-1)


def _gauss_entropy(p):
    return jnp.sum(p.log_std + 0.5 * (_LOG_2PI + 1.0), axis=-1)


def _gauss_kl(p, q):
    var_ratio = jnp.exp(2.0 * (p.log_std - q.log_std))
    mean_term = ((p.mean - q.mean) * jnp.exp(-q.log_std)) ** 2
    return jnp.sum(q.log_std - p.log_std + 0.5 * (var_ratio + mean_term - 1.0), axis=-1)


def _gauss_mode(p):
    return p.mean


diag_gaussian = Distribution(_gauss_sample, _gauss_log_prob, _gauss_entropy, _gauss_kl, _gauss_mode, False)


def for_action_space(discrete: bool) -> Distribution:
    """The distribution family for a discrete (categorical) or continuous (Gaussian) task."""
    return categorical if discrete else diag_gaussian
