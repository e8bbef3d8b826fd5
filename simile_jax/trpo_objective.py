"""TRPO's objective on one rollout of a (recurrent) policy, and the policy step it makes.

`trpo.py` is TRPO over any two scalar functions of the parameters; this module writes them for the
rollouts of `train.py`. The policy's distribution over the whole rollout comes from replaying its T
steps from the start carry (`Policy.sequence`; for an LSTM policy one scan), and on it

    surrogate = mean_t,b exp(log pi(a_t | h_t) - log pi_old(a_t | h_t)) * A_t + entropy_coef * mean H(pi)
    kl        = mean_t,b KL(pi_old || pi)

with `A` the normalised advantages and `pi_old` the rollout's own distribution, held fixed. The
Fisher-vector products of the step's conjugate gradient take the Hessian of that KL through the
policy's outputs (`trpo.make_gauss_newton_fvp`), over all B envs or a random subset of whole env
sequences (`fisher_num_envs < B`, the GAIL paper's code's 0.1 of the samples).

`train.make_trainer` binds the static arguments of `policy_step` with `functools.partial` and calls
the result once an iteration.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from simile_jax import rollout, trpo
from simile_jax.networks import Policy


class PolicyBatch(NamedTuple):
    """A rollout as TRPO reads it, time-major: `carry` the policy's carry at the rollout's first
    step (leaves `[B, ...]`), `obs` `[T, B, O]` normalised, `prev_action` and `action` `[T, B]` or
    `[T, B, A]`, `reset` `[T, B]`, `log_prob` `[T, B]` and `old_dist` (leaves `[T, B, ...]`) of the
    policy that acted (held fixed), `advantage` `[T, B]` normalised."""

    carry: Any
    obs: jax.Array
    prev_action: jax.Array
    reset: jax.Array
    action: jax.Array
    log_prob: jax.Array
    old_dist: Any
    advantage: jax.Array


def replay(params, batch: PolicyBatch, policy: Policy):
    """The distribution parameters `[T, B, ...]` of policy `params` over the batch's steps."""
    return policy.sequence(params, batch.carry, batch.obs, batch.prev_action, batch.reset)


def surrogate(dist_params, batch: PolicyBatch, policy: Policy, entropy_coef) -> jax.Array:
    """The importance-weighted advantage plus the entropy bonus, of distribution `dist_params`
    (scalar, to maximise)."""
    dist = policy.distribution
    ratio = jnp.exp(dist.log_prob(dist_params, batch.action) - batch.log_prob)
    return jnp.mean(ratio * batch.advantage) + entropy_coef * jnp.mean(dist.entropy(dist_params))


def mean_kl(dist_params, batch: PolicyBatch, policy: Policy) -> jax.Array:
    """`mean KL(pi_old || pi)` over the batch's steps, of distribution `dist_params` (scalar)."""
    return jnp.mean(policy.distribution.kl(batch.old_dist, dist_params))


def fisher_envs(batch: PolicyBatch, key: jax.Array, num_envs: int, blocks: int) -> PolicyBatch:
    """The batch cut to `num_envs` of its B envs, whole sequences with their start carries: the
    same random places in each of `blocks` equal contiguous blocks of envs (`rollout.select_envs`);
    the batch itself when `num_envs` is B."""
    B = batch.obs.shape[1]
    if num_envs == B:
        return batch
    offsets = jax.random.permutation(key, B // blocks)[:num_envs // blocks]
    carry, time_major = rollout.select_envs(offsets, batch.carry, batch[1:], blocks)
    return PolicyBatch(carry, *time_major)


def policy_step(params, batch: PolicyBatch, key: jax.Array, *, policy: Policy, config: trpo.TRPOConfig,
                entropy_coef, fisher_num_envs: int, fisher_blocks: int):
    """One TRPO step of the policy `params` on `batch`: `(params, trpo.TRPOInfo)`.

    The gradient and the line search read the whole batch; the Fisher-vector products read
    `fisher_envs(batch, key, fisher_num_envs, fisher_blocks)`. Each line-search candidate replays
    the sequences once for both its surrogate and its KL.
    """

    def surrogate_of(p):
        return surrogate(replay(p, batch, policy), batch, policy, entropy_coef)

    def kl_of(p):
        return mean_kl(replay(p, batch, policy), batch, policy)

    def surrogate_and_kl(p):
        dist_params = replay(p, batch, policy)
        return surrogate(dist_params, batch, policy, entropy_coef), mean_kl(dist_params, batch, policy)

    fisher = fisher_envs(batch, key, fisher_num_envs, fisher_blocks)
    fvp = trpo.make_gauss_newton_fvp(lambda p: replay(p, fisher, policy), lambda d: mean_kl(d, fisher, policy),
                                     params, config.cg_damping)
    return trpo.trpo_step(surrogate_of, kl_of, params, config, fvp, surrogate_and_kl)
