"""Running observation normaliser as pure functions.

``RunningStats`` holds the count, mean and population variance (``ddof=0``) of every row seen so far;
``update_stats`` merges a batch in with the parallel algorithm of Chan, Golub and LeVeque (1979), so
after any sequence of updates the stats equal ``numpy.mean`` / ``numpy.var`` of the concatenated
(valid) rows, up to float rounding.

Usage::

    stats = init_stats(obs_size)
    stats = update_stats(stats, obs_tbo, mask=valid_tb)   # any leading dims [..., D]
    obs_n = normalize(stats, obs_tbo)

Note: ``count`` is float32, exact up to 2**24 rows; past that the count itself rounds (relative error
~1e-7), which changes the merge weights negligibly.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

__all__ = ["RunningStats", "init_stats", "batch_stats", "merge_stats", "update_stats", "normalize"]


@flax.struct.dataclass
class RunningStats:
    """Running moments. count: [] float32 rows seen; mean: [D]; var: [D] population variance."""

    count: jax.Array
    mean: jax.Array
    var: jax.Array


def init_stats(size: int, dtype=jnp.float32) -> RunningStats:
    """Empty stats of dimension ``size`` (count 0, mean 0, var 1 so that normalize is ~identity)."""
    return RunningStats(
        count=jnp.zeros((), dtype), mean=jnp.zeros((size,), dtype), var=jnp.ones((size,), dtype)
    )


def batch_stats(x: jax.Array, mask: jax.Array | None = None, dtype=jnp.float32) -> RunningStats:
    """Stats of the (valid) rows of one batch. x: [..., D]; mask: [...] (bool or 0/1), None = all."""
    x = jnp.asarray(x)
    if x.ndim < 1:
        raise ValueError(f"batch_stats: x must have a trailing feature axis [..., D]; got shape {x.shape}")
    x = x.astype(dtype)
    lead = tuple(range(x.ndim - 1))  # reduced in place, not flattened: a batch split over devices stays split
    if mask is None:
        valid = jnp.ones(x.shape[:-1], bool)
    else:
        mask = jnp.asarray(mask)
        if mask.shape != x.shape[:-1]:
            raise ValueError(f"batch_stats: mask shape {mask.shape} must equal x.shape[:-1] = {x.shape[:-1]}")
        valid = mask.astype(bool)
    x = jnp.where(valid[..., None], x, 0.0)  # garbage (even NaN) in masked rows cannot leak
    count = jnp.sum(valid.astype(dtype))
    safe_count = jnp.maximum(count, 1.0)
    mean = jnp.sum(x, axis=lead) / safe_count
    centred = jnp.where(valid[..., None], x - mean, 0.0)
    var = jnp.sum(centred * centred, axis=lead) / safe_count
    return RunningStats(count=count, mean=mean, var=var)


def merge_stats(a: RunningStats, b: RunningStats) -> RunningStats:
    """Exact merge of two sets of moments (Chan et al.). Either may be empty (count 0)."""
    total = a.count + b.count
    safe_total = jnp.where(total > 0, total, 1.0)
    delta = b.mean - a.mean
    w_b = b.count / safe_total
    mean = a.mean + delta * w_b
    m2 = a.var * a.count + b.var * b.count + delta * delta * a.count * w_b
    var = m2 / safe_total
    has_b = b.count > 0
    has_a = a.count > 0
    # Keep a untouched if b is empty; take b exactly if a is empty (keeps init var out of it).
    mean = jnp.where(has_b, jnp.where(has_a, mean, b.mean), a.mean)
    var = jnp.where(has_b, jnp.where(has_a, var, b.var), a.var)
    return RunningStats(count=total, mean=mean, var=var)


def update_stats(stats: RunningStats, x: jax.Array, mask: jax.Array | None = None) -> RunningStats:
    """Merge the rows of ``x`` [..., D] (those with ``mask`` [...] true, if given) into ``stats``."""
    x = jnp.asarray(x)
    if x.ndim < 1 or x.shape[-1] != stats.mean.shape[-1]:
        raise ValueError(
            f"update_stats: x must be [..., D] with D={stats.mean.shape[-1]}; got shape {x.shape}"
        )
    return merge_stats(stats, batch_stats(x, mask, dtype=stats.mean.dtype))


def normalize(stats: RunningStats, x: jax.Array, clip: float | None = 10.0, eps: float = 1e-8) -> jax.Array:
    """``clip((x - mean) / sqrt(var + eps), -clip, clip)`` over x [..., D]; ``clip=None`` disables it."""
    x = jnp.asarray(x)
    if x.ndim < 1 or x.shape[-1] != stats.mean.shape[-1]:
        raise ValueError(f"normalize: x must be [..., D] with D={stats.mean.shape[-1]}; got shape {x.shape}")
    y = (x - stats.mean) / jnp.sqrt(stats.var + eps)
    if clip is not None:
        y = jnp.clip(y, -clip, clip)
    return y
