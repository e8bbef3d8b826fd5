"""Trust region policy optimisation (Schulman et al., 2015) as pure functions over parameter pytrees.

The caller closes over the batch and the old policy's distribution and hands in two scalar functions
of the (candidate) policy parameters ``p``:

- ``surrogate_fn(p)``: the objective to MAXIMISE, e.g. ``mean(exp(logp_p - logp_old) * adv) +
  ent_coef * mean(entropy_p)``; at ``p = old`` it is the value of the old policy.
- ``kl_fn(p)``: ``mean KL(pi_old || pi_p)`` over the batch, with ``pi_old`` fixed
  (``lax.stop_gradient``); it is 0 with zero gradient at ``p = old``, and its Hessian there is the
  Fisher information matrix.

``trpo_step`` takes one natural-gradient step: ``g = grad surrogate``, ``x = CG(F + damping I, g)``,
``full_step = sqrt(2 max_kl / x.(F + damping I)x) x``, then a backtracking line search that accepts
the first ``fraction = backtrack_ratio**k`` whose surrogate improves and whose KL is within
``max_kl``; otherwise the old parameters come back bitwise unchanged. Everything is jittable and
vmappable (``max_kl`` and ``cg_damping`` may be traced, e.g. a sweep ``vmap``-ed over them).

Example (categorical policy, one batch)::

    def surrogate_fn(p):
        logits = policy_apply(p, obs)
        logp = jax.nn.log_softmax(logits)[jnp.arange(n), act]
        return jnp.mean(jnp.exp(logp - old_logp) * adv)

    def kl_fn(p):
        old = jax.nn.log_softmax(lax.stop_gradient(old_logits))
        new = jax.nn.log_softmax(policy_apply(p, obs))
        return jnp.mean(jnp.sum(jnp.exp(old) * (old - new), -1))

    params, info = trpo_step(surrogate_fn, kl_fn, params, TRPOConfig())
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax import lax
from jax.flatten_util import ravel_pytree

from simile_jax import checks

__all__ = [
    "TRPOConfig",
    "TRPOInfo",
    "conjugate_gradient",
    "fisher_vector_product",
    "make_fisher_vector_product",
    "make_gauss_newton_fvp",
    "trpo_step",
    "value_regression",
]

Params = Any


# ---------------------------------------------------------------------------------------------
# Conjugate gradient and Fisher-vector products.
# ---------------------------------------------------------------------------------------------


def conjugate_gradient(
    matvec: Callable[[Params], Params],
    b: Params,
    iters: int = 10,
    residual_tol: float | jax.Array = 1e-10,
    with_residual: bool = False,
) -> Params | tuple[Params, Params]:
    """Approximately solve ``A x = b`` for symmetric positive-definite ``A`` given by ``matvec``.

    Args:
      matvec: ``v -> A v`` over pytrees shaped like ``b``.
      b: right-hand side, any pytree of float arrays.
      iters: static number of CG iterations (a ``lax.fori_loop``); the loop always runs ``iters``
        times, and once the squared residual ``r.r <= residual_tol`` the remaining iterations are
        masked no-ops, so the function is jittable, vmappable and differentiable.
      residual_tol: tolerance on the squared residual norm (Schulman's convention).
      with_residual: also return CG's residual ``r = b - A x`` (kept by the recursion, so that
        ``x.Ax = x.(b - r)`` costs no further product).

    Returns:
      x: pytree shaped like ``b``, starting from ``x0 = 0``; ``(x, r)`` if ``with_residual``.
    """
    iters = int(iters)
    if iters < 0:
        raise ValueError(f"conjugate_gradient: iters must be >= 0, got {iters}")
    b_flat, unravel = ravel_pytree(b)
    b_structure = jax.tree.structure(b)

    def mv(v_flat):
        out = matvec(unravel(v_flat))
        out_flat = ravel_pytree(out)[0]
        if jax.tree.structure(out) != b_structure or out_flat.shape != b_flat.shape:
            raise ValueError(f"conjugate_gradient: matvec must return a pytree shaped like b "
                             f"({b_structure}, {b_flat.size} numbers); got {jax.tree.structure(out)} of "
                             f"{out_flat.size}")
        return out_flat

    tol = jnp.asarray(residual_tol, b_flat.dtype)

    def body(_, carry):
        x, r, p, rr = carry
        active = rr > tol
        z = mv(p)
        pz = jnp.vdot(p, z)
        alpha = rr / jnp.where(active, pz, 1.0)
        x_new = x + alpha * p
        r_new = r - alpha * z
        rr_new = jnp.vdot(r_new, r_new)
        beta = rr_new / jnp.where(active, rr, 1.0)
        p_new = r_new + beta * p
        keep = lambda new, old: jnp.where(active, new, old)
        return keep(x_new, x), keep(r_new, r), keep(p_new, p), keep(rr_new, rr)

    init = (jnp.zeros_like(b_flat), b_flat, b_flat, jnp.vdot(b_flat, b_flat))
    x, r, _, _ = lax.fori_loop(0, iters, body, init)
    return (unravel(x), unravel(r)) if with_residual else unravel(x)


def _add_damping(hv: Params, v: Params, damping) -> Params:
    return jax.tree.map(lambda h, u: h + jnp.asarray(damping, h.dtype) * u, hv, v)


def fisher_vector_product(
    kl_fn: Callable[[Params], jax.Array], params: Params, v: Params, damping: float | jax.Array
) -> Params:
    """``F v + damping * v`` with ``F`` the Hessian of ``kl_fn`` at ``params`` (forward-over-reverse).

    ``kl_fn(p) = mean KL(pi_old || pi_p)`` with ``pi_old`` fixed; at ``p = old params`` its Hessian is
    the Fisher information matrix. Computed as ``jvp(grad(kl_fn))``, never materialising ``F``.
    ``v`` is a pytree shaped like ``params``.
    """
    hv = jax.jvp(jax.grad(kl_fn), (params,), (v,))[1]
    return _add_damping(hv, v, damping)


def make_fisher_vector_product(
    kl_fn: Callable[[Params], jax.Array], params: Params, damping: float | jax.Array
) -> Callable[[Params], Params]:
    """Like :func:`fisher_vector_product` but linearised once (``jax.linearize``), returning ``v -> Fv +
    damping v``; repeated products (CG) then skip the primal forward/backward pass."""
    _, hvp = jax.linearize(jax.grad(kl_fn), params)
    return lambda v: _add_damping(hvp(v), v, damping)


def make_gauss_newton_fvp(
    outputs_fn: Callable[[Params], Any],
    output_kl_fn: Callable[[Any], jax.Array],
    params: Params,
    damping: float | jax.Array,
) -> Callable[[Params], Params]:
    """``v -> J^T H J v + damping v``: the Fisher-vector product through the policy's outputs.

    ``outputs_fn(p)`` gives the distribution parameters of the whole batch (any pytree) and
    ``output_kl_fn(d) = mean KL(pi_old || pi_d)`` is the KL as a function of them, so that
    ``kl_fn = output_kl_fn . outputs_fn``. ``J`` is the Jacobian of ``outputs_fn`` at ``params`` and
    ``H`` the Hessian of ``output_kl_fn`` at ``outputs_fn(params)``. Where ``params`` are the old
    policy's, ``output_kl_fn`` has zero gradient, so ``J^T H J`` is exactly the Hessian of ``kl_fn``
    that :func:`make_fisher_vector_product` gives, but each product costs one linear pass forward and
    one transposed pass through the network instead of forward-over-reverse through its gradient
    (for an LSTM policy: two scans over time instead of four).
    """
    outputs, jvp = jax.linearize(outputs_fn, params)
    transpose = jax.linear_transpose(jvp, params)
    _, output_hvp = jax.linearize(jax.grad(output_kl_fn), outputs)

    def fvp(v):
        (jt,) = transpose(output_hvp(jvp(v)))
        return _add_damping(jt, v, damping)

    return fvp


# ---------------------------------------------------------------------------------------------
# TRPO step.
# ---------------------------------------------------------------------------------------------


@flax.struct.dataclass
class TRPOConfig:
    """TRPO hyper-parameters. A frozen pytree: ``max_kl``, ``cg_damping`` and ``backtrack_ratio`` are
    array leaves (vmap a sweep over them); iteration counts and the CG tolerance are static."""

    max_kl: float | jax.Array = 0.01
    """Trust-region bound on mean KL(pi_old || pi_new)."""
    cg_damping: float | jax.Array = 0.1
    """Damping added to the Fisher matrix: CG solves (F + cg_damping I) x = g."""
    backtrack_ratio: float | jax.Array = 0.8
    """Line-search shrink factor: candidate k uses fraction backtrack_ratio**k of the full step."""
    cg_iters: int = flax.struct.field(pytree_node=False, default=10)
    """Conjugate-gradient iterations (static)."""
    backtrack_iters: int = flax.struct.field(pytree_node=False, default=10)
    """Maximum line-search candidates k = 0 .. backtrack_iters - 1 (static)."""
    cg_residual_tol: float = flax.struct.field(pytree_node=False, default=1e-10)
    """CG stops (masked no-op) once the squared residual is at most this (static)."""


class TRPOInfo(NamedTuple):
    """Diagnostics of one ``trpo_step`` (all scalars)."""

    accepted: jax.Array
    """bool: a line-search candidate was accepted (else the old params were returned)."""
    kl: jax.Array
    """kl_fn at the accepted params, or 0."""
    improvement: jax.Array
    """surrogate(new) - surrogate(old) of the accepted step, or 0."""
    expected_improvement: jax.Array
    """Linear prediction g.step at the accepted fraction (at the full step if none accepted)."""
    step_fraction: jax.Array
    """backtrack_ratio**k of the accepted candidate, or 0."""
    grad_norm: jax.Array
    """Euclidean norm of the surrogate gradient."""
    num_backtracks: jax.Array
    """int32: candidates evaluated and rejected (backtrack_iters when none accepted, 0 if skipped)."""
    nonfinite: jax.Array
    """bool: a non-finite value was seen (surrogate, gradient, CG step, or a candidate's surrogate/KL)."""


class _Search(NamedTuple):
    """Line-search carry."""

    k: jax.Array  # int32 candidates evaluated so far
    accepted: jax.Array
    candidate: Params
    kl: jax.Array
    improvement: jax.Array
    fraction: jax.Array
    nonfinite: jax.Array


def _all_finite(x: jax.Array) -> jax.Array:
    return jnp.all(jnp.isfinite(x))


def check_config(config: TRPOConfig) -> None:
    """ValueError naming the field of a `TRPOConfig` under which no step could be taken."""
    for name in ("cg_iters", "backtrack_iters"):
        value = getattr(config, name)
        if not checks.is_count(value):
            raise ValueError(f"TRPOConfig.{name} must be an integer >= 1, got {value!r}")
    bounds = {"max_kl": (lambda v: v > 0, "> 0"), "cg_damping": (lambda v: v >= 0, ">= 0"),
              "backtrack_ratio": (lambda v: 0 < v < 1, "in (0, 1)")}
    for name, (ok, what) in bounds.items():
        value = getattr(config, name)
        if isinstance(value, (int, float)) and not (math.isfinite(value) and ok(value)):
            raise ValueError(f"TRPOConfig.{name} must be {what}, got {value}")


def trpo_step(
    surrogate_fn: Callable[[Params], jax.Array],
    kl_fn: Callable[[Params], jax.Array],
    params: Params,
    config: TRPOConfig = TRPOConfig(),  # noqa: B008 - frozen, immutable default
    fvp: Callable[[Params], Params] | None = None,
    surrogate_and_kl_fn: Callable[[Params], tuple[jax.Array, jax.Array]] | None = None,
) -> tuple[Params, TRPOInfo]:
    """One TRPO update of ``params`` (any pytree of float arrays).

    Args:
      surrogate_fn: ``p -> scalar`` to maximise (see module docstring).
      kl_fn: ``p -> mean KL(pi_old || pi_p)`` with ``pi_old`` held fixed.
      params: the old policy parameters.
      config: :class:`TRPOConfig`.
      fvp: ``v -> (F + cg_damping I) v`` at ``params``, e.g. :func:`make_gauss_newton_fvp`; by default
        :func:`make_fisher_vector_product` of ``kl_fn`` with ``config.cg_damping``.
      surrogate_and_kl_fn: ``p -> (surrogate_fn(p), kl_fn(p))`` in one pass, for the line search's
        candidates; by default the two functions are called apart. Give it where both come from the
        same forward pass (a recurrent policy replays its sequences once per candidate, not twice).

    Returns:
      ``(new_params, info)``. A candidate ``params + backtrack_ratio**k * full_step`` is accepted, for
      the smallest ``k < backtrack_iters``, when its surrogate and KL are finite, the surrogate
      improvement is > 0 and the KL is <= max_kl. If none is, or the gradient / natural step is
      non-finite or degenerate (``x.Fx <= 0``, e.g. a zero gradient), ``new_params`` is ``params``
      bitwise (selected with ``jnp.where``, not recomputed).

    Raises ValueError for a config no step could pass (checked where its values are Python numbers;
    array leaves under a sweep are not checked).
    """
    check_config(config)
    with jax.named_scope("gradient"):  # scopes name the ops of each part in profiles
        surr_old, grad = jax.value_and_grad(surrogate_fn)(params)
    dtype = jnp.result_type(surr_old, jnp.float32)
    surr_old = surr_old.astype(dtype)
    g_flat, unravel = ravel_pytree(grad)
    grad_norm = jnp.sqrt(jnp.vdot(g_flat, g_flat)).astype(dtype)

    if fvp is None:
        fvp = make_fisher_vector_product(kl_fn, params, config.cg_damping)
    with jax.named_scope("conjugate_gradient"):
        step_dir, residual = conjugate_gradient(fvp, grad, config.cg_iters, config.cg_residual_tol,
                                                with_residual=True)
        x_flat = ravel_pytree(step_dir)[0]
        # x.Fx from CG's own residual (Fx = g - r): one Fisher product fewer than evaluating it
        xfx = jnp.vdot(x_flat, g_flat - ravel_pytree(residual)[0]).astype(dtype)

    finite_dir = jnp.isfinite(surr_old) & _all_finite(g_flat) & _all_finite(x_flat) & jnp.isfinite(xfx)
    usable = finite_dir & (xfx > 0)
    max_kl = jnp.asarray(config.max_kl, dtype)
    scale = jnp.sqrt(jnp.maximum(2.0 * max_kl, 0.0) / jnp.where(usable, xfx, 1.0))
    full_flat = jnp.where(usable, scale.astype(x_flat.dtype) * x_flat, 0.0)
    full_step = unravel(full_flat)
    expected_full = jnp.where(usable, jnp.vdot(g_flat, full_flat), 0.0).astype(dtype)
    ratio = jnp.asarray(config.backtrack_ratio, dtype)
    backtrack_iters = int(config.backtrack_iters)

    def cond(s: _Search):
        return usable & ~s.accepted & (s.k < backtrack_iters)

    if surrogate_and_kl_fn is None:
        surrogate_and_kl_fn = lambda p: (surrogate_fn(p), kl_fn(p))  # noqa: E731

    def body(s: _Search):
        fraction = ratio ** s.k.astype(dtype)
        candidate = jax.tree.map(lambda p, d: p + fraction.astype(p.dtype) * d, params, full_step)
        surr, kl = surrogate_and_kl_fn(candidate)
        surr, kl = jnp.asarray(surr).astype(dtype), jnp.asarray(kl).astype(dtype)
        improvement = surr - surr_old
        finite = jnp.isfinite(surr) & jnp.isfinite(kl)
        ok = finite & (improvement > 0) & (kl <= max_kl)
        return _Search(s.k + 1, ok, candidate, kl, improvement, fraction, s.nonfinite | ~finite)

    zero = jnp.zeros((), dtype)
    init = _Search(jnp.zeros((), jnp.int32), jnp.zeros((), bool), params, zero, zero, zero, ~finite_dir)
    with jax.named_scope("line_search"):
        s = lax.while_loop(cond, body, init)

    accepted = s.accepted
    new_params = jax.tree.map(lambda c, p: jnp.where(accepted, c, p), s.candidate, params)
    info = TRPOInfo(
        accepted=accepted,
        kl=jnp.where(accepted, s.kl, zero),
        improvement=jnp.where(accepted, s.improvement, zero),
        expected_improvement=jnp.where(accepted, s.fraction * expected_full, expected_full),
        step_fraction=jnp.where(accepted, s.fraction, zero),
        grad_norm=grad_norm,
        num_backtracks=jnp.where(accepted, s.k - 1, s.k).astype(jnp.int32),
        nonfinite=s.nonfinite,
    )
    return new_params, info


# ---------------------------------------------------------------------------------------------
# Value function regression.
# ---------------------------------------------------------------------------------------------


def value_regression(
    value_apply: Callable[[Params, jax.Array], jax.Array],
    optimizer: optax.GradientTransformation,
    value_params: Params,
    opt_state: optax.OptState,
    obs: jax.Array,
    targets: jax.Array,
    key: jax.Array,
    epochs: int,
    num_minibatches: int,
    mask: jax.Array | None = None,
    blocks: int = 1,
) -> tuple[Params, optax.OptState, jax.Array]:
    """Fit ``value_apply(params, obs_rows) -> [M]`` to ``targets`` by minibatch MSE with ``optimizer``.

    Args:
      value_apply: ``(params, obs[M, ...]) -> values [M]`` (``[M, 1]`` is accepted too).
      optimizer: an optax transformation (e.g. ``optax.adam(1e-3)``); ``opt_state`` is its state.
      obs: ``[*L, ...]`` observations whose leading dims ``L`` equal ``targets.shape`` (e.g.
        ``[T, B, O]`` with targets ``[T, B]``); they are flattened to ``N = prod(L)`` rows.
      targets: ``[*L]`` regression targets (e.g. :func:`simile_jax.advantages.value_targets`).
      key: shuffles the rows, a fresh permutation per epoch.
      epochs, num_minibatches: static Python ints. Each epoch splits one permutation into
        ``num_minibatches`` minibatches of ``N // num_minibatches`` rows (the remainder of that
        permutation is skipped this epoch).
      mask: optional ``[*L]`` bool / 0-1 weights of valid rows; the loss is the masked mean.
      blocks: static int dividing ``L[-1]`` (the env axis ``B``): the rows are drawn alike from
        ``blocks`` equal contiguous blocks of that axis, one permutation of a block's ``N / blocks``
        rows per epoch serving every block, so each minibatch takes ``N // (blocks *
        num_minibatches)`` rows from each block. With the env axis split over devices in whole
        blocks, each device gathers its minibatch rows from its own envs, and the rows drawn do not
        depend on how many devices there are. ``blocks=1`` is one permutation of all ``N`` rows.

    Returns:
      ``(value_params, opt_state, loss)`` with ``loss`` the (valid-row weighted) mean of the
      minibatch losses of the last epoch, each measured before its update.

    Jittable with ``value_apply``, ``optimizer``, ``epochs``, ``num_minibatches``, ``blocks`` static (closed
    over or ``static_argnames``).
    """
    epochs = int(epochs)
    num_minibatches = int(num_minibatches)
    targets = jnp.asarray(targets)
    obs = jnp.asarray(obs)
    lead = targets.shape
    if obs.shape[: len(lead)] != lead:
        raise ValueError(
            f"value_regression: obs leading dims {obs.shape[: len(lead)]} must equal targets.shape {lead}"
        )
    if mask is not None and jnp.shape(mask) != lead:
        raise ValueError(f"value_regression: mask shape {jnp.shape(mask)} must equal targets.shape {lead}")
    if epochs < 1 or num_minibatches < 1:
        raise ValueError(f"value_regression: epochs ({epochs}) and num_minibatches ({num_minibatches}) >= 1")
    blocks = int(blocks)
    if blocks < 1 or (blocks > 1 and (not lead or lead[-1] % blocks)):
        raise ValueError(f"value_regression: blocks ({blocks}) must be >= 1 and divide the env axis (targets.shape "
                         f"{lead}, last dim)")
    n = 1
    for d in lead:
        n *= d
    per_block = n // blocks
    if per_block < num_minibatches:
        raise ValueError(f"value_regression: {n} rows in {blocks} block(s) cannot fill {num_minibatches} minibatches")
    batch = per_block // num_minibatches  # rows of each block in each minibatch

    def as_blocks(x):
        """``[*L, ...] -> [blocks, N / blocks, ...]``, block ``g`` holding envs ``g B / blocks ..`` of every
        leading index."""
        width = lead[-1] if lead else 1
        x = jnp.asarray(x).reshape((n // width, blocks, width // blocks) + x.shape[len(lead):])
        return jnp.moveaxis(x, 1, 0).reshape((blocks, per_block) + x.shape[3:])

    obs_rows = as_blocks(obs)
    target_rows = as_blocks(targets)
    weight_rows = as_blocks(
        jnp.ones(lead, targets.dtype) if mask is None else jnp.asarray(mask).astype(targets.dtype))

    def loss_fn(p, o, t, w):
        v = value_apply(p, o)
        if v.size != t.size:
            raise ValueError(f"value_regression: value_apply returned shape {v.shape} for {t.shape[0]} rows")
        err = jnp.reshape(v, t.shape) - t
        return jnp.sum(w * err * err) / jnp.maximum(jnp.sum(w), 1.0)

    def rows(x, idx):  # the minibatch's rows of every block, block-major: [blocks * batch, ...]
        return x[:, idx].reshape((blocks * batch,) + x.shape[2:])

    def minibatch(carry, idx):
        p, s = carry
        w = rows(weight_rows, idx)
        loss, grads = jax.value_and_grad(loss_fn)(p, rows(obs_rows, idx), rows(target_rows, idx), w)
        updates, s = optimizer.update(grads, s, p)
        p = optax.apply_updates(p, updates)
        count = jnp.sum(w)
        return (p, s), (loss * count, count)

    def epoch(carry, key_epoch):
        perm = jax.random.permutation(key_epoch, per_block)[: batch * num_minibatches]
        carry, (weighted, counts) = lax.scan(minibatch, carry, perm.reshape(num_minibatches, batch))
        return carry, jnp.sum(weighted) / jnp.maximum(jnp.sum(counts), 1.0)

    (value_params, opt_state), losses = lax.scan(
        epoch, (value_params, opt_state), jax.random.split(key, epochs)
    )
    return value_params, opt_state, losses[-1]
