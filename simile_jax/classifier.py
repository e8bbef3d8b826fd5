"""The learned signal of imitation: GAIL's discriminator and vanilla IRL's reward network.

Both are a `networks.Classifier` (per-step output `h_t` over windows of `(s, a)` pairs, MLP or
LSTM) trained on windows of expert steps against windows of the current policy's steps by an
`optax.GradientTransformation`, and both give the policy a per-step reward. Each is a learner in
the optax style: `init(key) -> state`, `update(state, expert, policy) -> (state, metrics)`, plus
`reward(state, policy) -> [W, N]`. `make_gail` and `make_irl` take the same keyword arguments
(IRL's `r_max` aside).

Sign conventions (docs/simile.md):
- GAIL: `D = sigmoid(h)` is the probability of "expert". The discriminator minimises the
  logistic loss with expert label 1. The policy's reward is `-log(1 - D) = softplus(h) > 0`
  (`reward_form="positive"`, for tasks that end on failure) or `log D = -softplus(-h) < 0`
  (`"negative"`, for tasks that end on success: MountainCar, Acrobot).
- IRL (Algorithm 1): `R = r_max * tanh(h)`; the reward net minimises
  `mean R(policy steps) - mean R(expert steps)` (the paper's total-reward gap, per step). What
  keeps it stable: the tanh bound, the optimizer's decoupled weight decay (`train.py` gives both
  learners `optax.adamw`), a small learning rate and few steps per iteration (docs/simile.md).
- `fusion="adaboost"`: the loss trains the AdaBoost-fused score of each window (adaboost.py)
  and the policy's per-step rewards are weighted by the normalised `alpha_t`; `fusion_alphas`
  names the rule that makes the alphas (`switches.FusionAlphas`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from simile_jax import adaboost, switches
from simile_jax.networks import Classifier


class SequenceBatch(NamedTuple):
    """N windows of W steps: obs [W, N, O] (normalised), action [W, N] or [W, N, A], reset/mask [W, N]."""

    obs: jax.Array
    action: jax.Array
    reset: jax.Array
    mask: jax.Array


class ClassifierState(NamedTuple):
    params: Any
    opt_state: Any
    alphas: jax.Array  # [W] AdaBoost weights from the last update (ones when fusion is "none")


class ClassifierLearner(NamedTuple):
    init: Callable[[jax.Array], ClassifierState]
    update: Callable[[ClassifierState, SequenceBatch, SequenceBatch], tuple[ClassifierState, dict]]
    reward: Callable[[ClassifierState, SequenceBatch], jax.Array]
    # the per-step outputs h [W, N] of a batch (> 0: "expert"), unfused, as the accuracies use them
    scores: Callable[[ClassifierState, SequenceBatch], jax.Array]


def _scores(classifier: Classifier, params, batch: SequenceBatch) -> jax.Array:
    carry = classifier.initial_carry(batch.obs.shape[1])
    return classifier.sequence(params, carry, batch.obs, batch.action, batch.reset)


def _masked_mean(x, mask):
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def _metrics(loss, expert_scores, policy_scores, expert: SequenceBatch, policy: SequenceBatch) -> dict:
    """Loss, per-step accuracy on each side (sign of the score) and the count of non-finite scores."""
    return {
        "loss": loss,
        "expert_accuracy": _masked_mean(expert_scores > 0, expert.mask),
        "policy_accuracy": _masked_mean(policy_scores < 0, policy.mask),
        "nonfinite": jnp.sum(~jnp.isfinite(expert_scores)) + jnp.sum(~jnp.isfinite(policy_scores)),
    }


def _alphas(fusion: str, expert_scores, policy_scores, expert: SequenceBatch, policy: SequenceBatch,
            rule: str = "sequential"):
    window = expert_scores.shape[0]
    if fusion == "none":
        return jnp.ones((window,), jnp.float32)
    scores = jnp.concatenate([expert_scores, policy_scores], axis=1)
    labels = jnp.concatenate([jnp.ones(expert_scores.shape[1]), -jnp.ones(policy_scores.shape[1])])
    mask = jnp.concatenate([expert.mask, policy.mask], axis=1)
    return adaboost.alphas_by_rule(scores, labels, mask, rule)


def _check(fusion, reward_form, fusion_reward, fusion_alphas):
    switches.check("fusion", fusion, switches.Fusion)
    switches.check("fusion_alphas", fusion_alphas, switches.FusionAlphas)
    switches.check("fusion_reward", fusion_reward, switches.FusionReward)
    switches.check("reward_form", reward_form, switches.RewardForm)


def _learner(classifier, window, optimizer, num_steps, loss_fn, reward_fn, fusion_reward) -> ClassifierLearner:
    """Shared plumbing: `num_steps` full-batch optimiser steps on `loss_fn`, then fresh alphas.

    The policy's per-step rewards are weighted by `alpha_t / mean(alpha)` (`fusion_reward="alpha"`;
    all 1 without fusion) or left unweighted (`"uniform"`).
    """

    def init(key):
        params = classifier.init(key)
        return ClassifierState(params, optimizer.init(params), jnp.ones((window,), jnp.float32))

    def update(state, expert, policy):
        def one_step(carry, _):
            params, opt_state = carry
            (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, expert, policy)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            metrics["grad_norm"] = optax.tree.norm(grads)
            return (optax.apply_updates(params, updates), opt_state), metrics

        (params, opt_state), metrics = jax.lax.scan(one_step, (state.params, state.opt_state), None, num_steps)
        metrics = jax.tree.map(lambda x: x[-1], metrics)
        _, alphas = loss_fn(params, expert, policy, return_alphas=True)
        weights = adaboost.step_weights(alphas)
        metrics["step_weight_max"], metrics["step_weight_min"] = jnp.max(weights), jnp.min(weights)
        return ClassifierState(params, opt_state, alphas), metrics

    def reward(state, policy):
        scores = _scores(classifier, state.params, policy)
        if fusion_reward == "uniform":
            return reward_fn(scores)
        return reward_fn(scores) * adaboost.step_weights(state.alphas)[:, None]

    def scores(state, batch):
        return _scores(classifier, state.params, batch)

    return ClassifierLearner(init, update, reward, scores)


def make_gail(classifier: Classifier, *, window: int, optimizer: optax.GradientTransformation, num_steps: int = 1,
              fusion: switches.Fusion = "none", fusion_alphas: switches.FusionAlphas = "sequential",
              fusion_reward: switches.FusionReward = "alpha",
              reward_form: switches.RewardForm = "positive") -> ClassifierLearner:
    """GAIL's discriminator (Algorithm 2): logistic regression, expert (label 1) against policy.

    `window`: W, steps per window; `optimizer` (e.g. `optax.adamw(1e-3, weight_decay=1e-4)`) takes
    `num_steps` full-batch steps per `update`; `fusion`, `fusion_alphas`, `fusion_reward`: the
    AdaBoost fusion (module docstring); `reward_form`: the reward's sign (module docstring).
    """
    _check(fusion, reward_form, fusion_reward, fusion_alphas)

    def loss_fn(params, expert, policy, return_alphas=False):
        h_e, h_p = _scores(classifier, params, expert), _scores(classifier, params, policy)
        alphas = _alphas(fusion, h_e, h_p, expert, policy, fusion_alphas)
        if return_alphas:
            return None, alphas
        if fusion == "adaboost":
            f_e, f_p = adaboost.fuse(h_e, alphas, expert.mask), adaboost.fuse(h_p, alphas, policy.mask)
            loss = jnp.mean(jax.nn.softplus(-f_e)) + jnp.mean(jax.nn.softplus(f_p))
        else:
            loss = _masked_mean(jax.nn.softplus(-h_e), expert.mask) + _masked_mean(jax.nn.softplus(h_p), policy.mask)
        return loss, _metrics(loss, h_e, h_p, expert, policy)

    def reward_fn(scores):
        return jax.nn.softplus(scores) if reward_form == "positive" else -jax.nn.softplus(-scores)

    return _learner(classifier, window, optimizer, num_steps, loss_fn, reward_fn, fusion_reward)


def make_irl(classifier: Classifier, *, window: int, optimizer: optax.GradientTransformation, num_steps: int = 1,
             fusion: switches.Fusion = "none", fusion_alphas: switches.FusionAlphas = "sequential",
             fusion_reward: switches.FusionReward = "alpha", reward_form: switches.RewardForm = "positive",
             r_max=1.0) -> ClassifierLearner:
    """Vanilla IRL's reward network (Algorithm 1): `R = r_max * tanh(h)`, minimising the reward gap.

    The arguments are `make_gail`'s, and `r_max`, the bound of `|R|`. The policy is given
    `R + r_max` in [0, 2 r_max] (`reward_form="positive"`) or `R - r_max` in [-2 r_max, 0]
    (`"negative"`): the gap is blind to a constant, but where episodes end the sign decides whether
    the agent seeks or avoids the end (docs/simile.md).
    """
    _check(fusion, reward_form, fusion_reward, fusion_alphas)
    shift = r_max if reward_form == "positive" else -r_max

    def loss_fn(params, expert, policy, return_alphas=False):
        r_e = r_max * jnp.tanh(_scores(classifier, params, expert))
        r_p = r_max * jnp.tanh(_scores(classifier, params, policy))
        alphas = _alphas(fusion, r_e, r_p, expert, policy, fusion_alphas)
        if return_alphas:
            return None, alphas
        if fusion == "adaboost":
            gap = jnp.mean(adaboost.fuse(r_p, alphas, policy.mask)) - jnp.mean(adaboost.fuse(r_e, alphas, expert.mask))
        else:
            gap = _masked_mean(r_p, policy.mask) - _masked_mean(r_e, expert.mask)
        return gap, _metrics(gap, r_e, r_p, expert, policy)

    def reward_fn(scores):
        return r_max * jnp.tanh(scores) + shift

    return _learner(classifier, window, optimizer, num_steps, loss_fn, reward_fn, fusion_reward)


def expert_stream(obs, actions, lengths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The K expert trajectories laid end to end, as `sample_expert_windows` reads them (numpy, once).

    Args:
      obs: [K, T_max, O] trajectory-major and padded (`data.Demos`), already normalised.
      actions: [K, T_max] or [K, T_max, A].
      lengths: [K] real lengths.
    Returns:
      `(obs [N, O], actions [N] or [N, A], reset [N])`, N = sum(lengths): the real steps of trajectory
      0, then 1, ..., with reset 1.0 at each trajectory's first step.
    """
    obs, actions, lengths = np.asarray(obs), np.asarray(actions), np.asarray(lengths)
    real = np.arange(obs.shape[1])[None, :] < lengths[:, None]  # [K, T_max], row-major = trajectory order
    reset = np.zeros(real.shape, np.float32)
    reset[:, 0] = 1.0
    return obs[real], actions[real], reset[real]


def sample_expert_steps(key: jax.Array, obs: jax.Array, actions: jax.Array, reset: jax.Array,
                        window: int, num_windows: int) -> SequenceBatch:
    """`window * num_windows` expert steps drawn independently and uniformly from the N, laid out as
    `num_windows` windows of `window` steps (time-major, [W, num_windows]) with the carry reset at
    every step: the expert batch of a classifier that reads each step alone (an MLP torso without
    fusion), as GAIL's code and `imitation` draw theirs. Arguments as `sample_expert_windows`
    (`reset` is unused: every step starts afresh)."""
    del reset
    t = jax.random.randint(key, (window, num_windows), 0, obs.shape[0])
    ones = jnp.ones(t.shape, jnp.float32)
    return SequenceBatch(obs[t], actions[t], ones, ones)


def sample_expert_windows(key: jax.Array, obs: jax.Array, actions: jax.Array, reset: jax.Array,
                          window: int, num_windows: int) -> SequenceBatch:
    """`num_windows` random windows of `window` consecutive expert steps, time-major.

    Args:
      obs: [N, O], actions: [N] or [N, A], reset: [N]: the trajectories end to end (`expert_stream`).
    Each window starts at a uniformly drawn step of the N and runs on into the next trajectories,
    wrapping from the last step to the first, so every expert step is drawn equally often and at every
    position of a window alike, as the policy's rollout windows are (they cross episode boundaries
    too). The carry resets at a window's start and where a trajectory starts; no step is masked.
    Windows that stayed inside one trajectory would see its first and last steps far less often than
    its middle ones (a start state once in every L - W + 1 windows of its trajectory).
    """
    n = obs.shape[0]
    start = jax.random.randint(key, (num_windows,), 0, n)
    t = (start[None, :] + jnp.arange(window)[:, None]) % n  # [W, N]
    return SequenceBatch(obs[t], actions[t], reset[t].at[0].set(1.0), jnp.ones(t.shape, jnp.float32))
