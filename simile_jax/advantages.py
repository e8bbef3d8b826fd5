"""Generalised advantage estimation (Schulman et al., 2016) for one unbatched, time-major stream.

rlax style: the math is written for a single stream of length ``T``; callers ``jax.vmap`` over the
environment axis (or use :func:`batched_gae` for time-major ``[T, B]`` arrays).

Conventions (no separate ``gamma`` argument is needed):

- ``discount_t = gamma * (1 - terminated_t)``: 0 where the episode truly terminated at step t,
  ``gamma`` where it continues or was only truncated (time limit).
- ``next_value_t = V(s_{t+1})`` where ``s_{t+1}`` is the state the step reached BEFORE any
  auto-reset, so a truncated step bootstraps from the value of the state it actually reached.
- ``done_t = 1`` where the episode ended at step t (terminated OR truncated): the GAE recursion is cut
  there, because ``A_{t+1}`` belongs to the next episode.

Then

    delta_t = r_t + discount_t * next_value_t - value_t
    A_t     = delta_t + lambda_ * discount_t * (1 - done_t) * A_{t+1},      A_T = 0.

Where ``done_t = 0`` the episode did not terminate, so ``discount_t = gamma`` and the recursion
coefficient is the usual ``gamma * lambda_``; where ``done_t = 1`` it is 0. A per-step ``discount_t``
that is not constant (e.g. ``gamma ** dt``) is honoured as well.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["gae", "batched_gae", "value_targets"]


def _check_rank1(name: str, x: jax.Array, length: int | None) -> int:
    if x.ndim != 1:
        raise ValueError(f"gae: `{name}` must be a rank-1 time-major array [T]; got shape {x.shape}")
    if length is not None and x.shape[0] != length:
        raise ValueError(f"gae: `{name}` has length {x.shape[0]}, expected T={length} like `reward_t`")
    return x.shape[0]


def gae(
    reward_t: jax.Array,
    discount_t: jax.Array,
    value_t: jax.Array,
    next_value_t: jax.Array,
    done_t: jax.Array,
    lambda_: float | jax.Array,
) -> jax.Array:
    """GAE(lambda) advantages of one stream.

    Args:
      reward_t: [T] rewards r_t.
      discount_t: [T] ``gamma * (1 - terminated_t)``.
      value_t: [T] V(s_t).
      next_value_t: [T] V(s_{t+1}) of the state reached before any auto-reset.
      done_t: [T] bool or float, 1 where the episode ended (terminated or truncated) at step t.
      lambda_: scalar GAE lambda (may be a traced array, e.g. under a sweep ``vmap``).

    Returns:
      advantage_t: [T], in the floating dtype of the inputs.

    Batched use: ``jax.vmap(gae, in_axes=(1, 1, 1, 1, 1, None), out_axes=1)`` over ``[T, B]``
    (that is :func:`batched_gae`).
    """
    reward_t = jnp.asarray(reward_t)
    discount_t = jnp.asarray(discount_t)
    value_t = jnp.asarray(value_t)
    next_value_t = jnp.asarray(next_value_t)
    done_t = jnp.asarray(done_t)
    lambda_ = jnp.asarray(lambda_)
    length = _check_rank1("reward_t", reward_t, None)
    _check_rank1("discount_t", discount_t, length)
    _check_rank1("value_t", value_t, length)
    _check_rank1("next_value_t", next_value_t, length)
    _check_rank1("done_t", done_t, length)
    if lambda_.ndim != 0:
        raise ValueError(f"gae: `lambda_` must be a scalar; got shape {lambda_.shape}")

    dtype = jnp.result_type(reward_t, discount_t, value_t, next_value_t, jnp.float32)
    reward_t, discount_t, value_t, next_value_t = (
        x.astype(dtype) for x in (reward_t, discount_t, value_t, next_value_t)
    )
    continuing_t = 1.0 - done_t.astype(dtype)
    delta_t = reward_t + discount_t * next_value_t - value_t
    coeff_t = lambda_.astype(dtype) * discount_t * continuing_t

    def backward(adv_tp1, xs):
        delta, coeff = xs
        adv = delta + coeff * adv_tp1
        return adv, adv

    _, advantage_t = lax.scan(backward, jnp.zeros((), dtype), (delta_t, coeff_t), reverse=True)
    return advantage_t


def batched_gae(
    reward_tb: jax.Array,
    discount_tb: jax.Array,
    value_tb: jax.Array,
    next_value_tb: jax.Array,
    done_tb: jax.Array,
    lambda_: float | jax.Array,
) -> jax.Array:
    """:func:`gae` over time-major ``[T, B]`` arrays (vmapped over the env axis 1). Returns [T, B]."""
    args = {"reward_tb": reward_tb, "discount_tb": discount_tb, "value_tb": value_tb, "next_value_tb": next_value_tb,
            "done_tb": done_tb}
    shapes = {name: tuple(jnp.shape(x)) for name, x in args.items()}
    if len(shapes["reward_tb"]) != 2 or len(set(shapes.values())) != 1:
        raise ValueError(f"batched_gae: every input must be time-major [T, B] of one shape; got "
                         f"{', '.join(f'{k} {list(v)}' for k, v in shapes.items())}")
    return jax.vmap(gae, in_axes=(1, 1, 1, 1, 1, None), out_axes=1)(
        reward_tb, discount_tb, value_tb, next_value_tb, done_tb, lambda_
    )


def value_targets(advantage_t: jax.Array, value_t: jax.Array) -> jax.Array:
    """Value-regression targets (lambda-returns) ``return_t = advantage_t + value_t``; any equal shapes."""
    advantage_t = jnp.asarray(advantage_t)
    value_t = jnp.asarray(value_t)
    if advantage_t.shape != value_t.shape:
        raise ValueError(
            f"value_targets: shapes differ, advantage_t {advantage_t.shape} vs value_t {value_t.shape}"
        )
    return advantage_t + value_t
