"""trpo_objective: TRPO's surrogate and KL on a rollout, checked against numpy, and the Fisher's envs."""

import jax
import jax.numpy as jnp
import numpy as np

from simile_jax import networks, trpo, trpo_objective

T, B, OBS, A = 4, 6, 3, 2


def log_softmax(x):
    x = np.asarray(x, np.float64)
    x = x - x.max(-1, keepdims=True)
    return x - np.log(np.exp(x).sum(-1, keepdims=True))


def batch_of(policy, params, key):
    """A random rollout-shaped batch whose behaviour distribution is `params`' own, from random start
    carries and with no reset (so each env's replay depends on its own carry)."""
    k_obs, k_act, k_adv, k_carry = jax.random.split(key, 4)
    obs = jax.random.normal(k_obs, (T, B, OBS))
    action = jax.random.randint(k_act, (T, B), 0, A)
    prev_action = jnp.zeros((T, B), jnp.int32).at[1:].set(action[:-1])
    reset = jnp.zeros((T, B))
    carry = jax.tree.map(lambda x: jax.random.normal(k_carry, x.shape), policy.initial_carry(B))
    old = policy.sequence(params, carry, obs, prev_action, reset)
    log_prob = policy.distribution.log_prob(old, action)
    return trpo_objective.PolicyBatch(carry, obs, prev_action, reset, action, log_prob, old,
                                      jax.random.normal(k_adv, (T, B)))


def test_surrogate_and_kl_against_numpy():
    """At other parameters: surrogate = mean(ratio * A) + c * mean(H), KL = mean KL(old || new),
    from the logits by hand; at the behaviour's own parameters the ratio is 1 and the KL 0."""
    policy = networks.make_policy("mlp", OBS, A, True, 8)
    params = policy.init(jax.random.key(0))
    batch = batch_of(policy, params, jax.random.key(1))
    other = jax.tree.map(lambda p: p + 0.3 * jax.random.normal(jax.random.key(2), p.shape), params)
    new = trpo_objective.replay(other, batch, policy)
    logp_new, logp_old = log_softmax(new), log_softmax(batch.old_dist)
    a = np.asarray(batch.action)[..., None]
    ratio = np.exp(np.take_along_axis(logp_new, a, -1)[..., 0] - np.asarray(batch.log_prob, np.float64))
    entropy = -(np.exp(logp_new) * logp_new).sum(-1)
    expected = np.mean(ratio * np.asarray(batch.advantage)) + 0.01 * entropy.mean()
    np.testing.assert_allclose(float(trpo_objective.surrogate(new, batch, policy, 0.01)), expected, rtol=1e-5)
    kl = (np.exp(logp_old) * (logp_old - logp_new)).sum(-1).mean()
    np.testing.assert_allclose(float(trpo_objective.mean_kl(new, batch, policy)), kl, rtol=1e-5)
    same = trpo_objective.replay(params, batch, policy)
    np.testing.assert_allclose(float(trpo_objective.surrogate(same, batch, policy, 0.0)),
                               float(jnp.mean(batch.advantage)), rtol=1e-5)
    assert abs(float(trpo_objective.mean_kl(same, batch, policy))) < 1e-6


def test_fisher_envs_keep_each_carry_with_its_sequence():
    """The Fisher's envs are whole env sequences with their own start carries: replaying the cut
    batch gives the kept columns of the whole batch's replay (an LSTM from random carries, no reset
    at t = 0, so a carry beside another env's sequence would show). All envs: the batch itself."""
    policy = networks.make_policy("lstm", OBS, A, True, 8)
    params = policy.init(jax.random.key(3))
    batch = batch_of(policy, params, jax.random.key(4))
    assert trpo_objective.fisher_envs(batch, jax.random.key(5), B, 1) is batch
    whole = np.asarray(trpo_objective.replay(params, batch, policy))
    for blocks in (1, 2):
        key = jax.random.key(6)
        cut = trpo_objective.fisher_envs(batch, key, 2, blocks)
        offsets = np.asarray(jax.random.permutation(key, B // blocks)[:2 // blocks])
        kept = (np.arange(blocks)[:, None] * (B // blocks) + offsets[None, :]).ravel()
        assert cut.obs.shape == (T, 2, OBS) and not np.array_equal(kept, np.arange(2))
        np.testing.assert_allclose(np.asarray(trpo_objective.replay(params, cut, policy)), whole[:, kept],
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(cut.advantage), np.asarray(batch.advantage)[:, kept])


def test_policy_step_keeps_the_trust_region():
    """One step from the behaviour's parameters improves the surrogate within the KL bound."""
    policy = networks.make_policy("mlp", OBS, A, True, 8)
    params = policy.init(jax.random.key(7))
    batch = batch_of(policy, params, jax.random.key(8))
    config = trpo.TRPOConfig(max_kl=0.01)
    new, info = trpo_objective.policy_step(params, batch, jax.random.key(9), policy=policy, config=config,
                                           entropy_coef=0.0, fisher_num_envs=B, fisher_blocks=1)
    assert bool(info.accepted) and float(info.improvement) > 0
    kl = float(trpo_objective.mean_kl(trpo_objective.replay(new, batch, policy), batch, policy))
    np.testing.assert_allclose(kl, float(info.kl), rtol=1e-4)
    assert 0 < kl <= 0.01 * (1 + 1e-4)
