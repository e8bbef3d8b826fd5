"""Tests of simile_jax.advantages: GAE against a plain Python loop, jit/vmap equivalence, shape checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simile_jax import advantages


def reference_gae(reward, value, next_value, terminated, truncated, gamma, lam):
    """The textbook loop, written from (gamma, terminated, truncated) rather than our conventions."""
    T = len(reward)
    adv = np.zeros(T, np.float64)
    next_adv = 0.0
    for t in reversed(range(T)):
        bootstrap = 0.0 if terminated[t] else gamma * next_value[t]
        delta = reward[t] + bootstrap - value[t]
        episode_ended = terminated[t] or truncated[t]
        next_adv = delta + (0.0 if episode_ended else gamma * lam * next_adv)
        adv[t] = next_adv
    return adv


def random_stream(seed, T):
    rng = np.random.default_rng(seed)
    reward = rng.normal(size=T).astype(np.float32)
    value = rng.normal(size=T).astype(np.float32)
    next_value = rng.normal(size=T).astype(np.float32)
    # Within an episode next_value_t is value_{t+1}; at an episode end it is V(s_T) of the state
    # reached before the auto-reset (a fresh random number here).
    next_value[:-1] = np.where(rng.random(T - 1) < 0.5, value[1:], next_value[:-1])
    terminated = rng.random(T) < 0.15
    truncated = (rng.random(T) < 0.15) & ~terminated
    return reward, value, next_value, terminated, truncated


jit_gae = jax.jit(advantages.gae)


def ours(reward, value, next_value, terminated, truncated, gamma, lam, fn=jit_gae):
    discount = (gamma * (1.0 - terminated)).astype(np.float32)
    done = terminated | truncated
    return fn(reward, discount, value, next_value, done, lam)


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    T=st.sampled_from([1, 2, 5, 33]),
    gamma=st.sampled_from([0.0, 0.9, 0.99, 1.0]),
    lam=st.sampled_from([0.0, 0.5, 0.95, 1.0]),
)
def test_gae_matches_python_loop(seed, T, gamma, lam):
    data = random_stream(seed, T)
    expected = reference_gae(*data, gamma, lam)
    got = np.asarray(ours(*data, gamma, lam))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    returns = advantages.value_targets(got, data[1])
    np.testing.assert_allclose(returns, expected + data[1], rtol=1e-5, atol=1e-5)


def test_gae_hand_worked():
    # gamma = 0.5, lambda = 0.5; step 1 truncated (bootstraps from 4, cuts the trace), step 2 terminal.
    reward = np.array([1.0, 0.0, 2.0, 1.0], np.float32)
    value = np.array([0.0, 1.0, 1.0, 0.0], np.float32)
    next_value = np.array([1.0, 4.0, 9.0, 2.0], np.float32)
    terminated = np.array([False, False, True, False])
    truncated = np.array([False, True, False, False])
    got = np.asarray(ours(reward, value, next_value, terminated, truncated, 0.5, 0.5))
    d3 = 1.0 + 0.5 * 2.0 - 0.0  # 2.0, last step bootstraps
    d2 = 2.0 + 0.0 - 1.0  # 1.0, terminal: no bootstrap, trace cut
    d1 = 0.0 + 0.5 * 4.0 - 1.0  # 1.0, truncated: bootstrap, trace cut
    d0 = 1.0 + 0.5 * 1.0 - 0.0  # 1.5
    np.testing.assert_allclose(got, [d0 + 0.25 * d1, d1, d2, d3], rtol=1e-6)


def test_gae_jit_vmap_and_batched():
    T, B = 17, 6
    streams = [random_stream(s, T) for s in range(B)]
    stack = [np.stack([s[i] for s in streams], axis=1) for i in range(5)]  # [T, B] each
    reward, value, next_value, terminated, truncated = stack
    gamma, lam = 0.97, 0.9
    discount = (gamma * (1.0 - terminated)).astype(np.float32)
    done = terminated | truncated
    loop = np.stack(
        [
            np.asarray(advantages.gae(*(x[:, b] for x in (reward, discount, value, next_value, done)), lam))
            for b in range(B)
        ],
        axis=1,
    )
    vmapped = jax.jit(jax.vmap(advantages.gae, in_axes=(1, 1, 1, 1, 1, None), out_axes=1))(
        reward, discount, value, next_value, done, lam
    )
    batched = jax.jit(advantages.batched_gae)(reward, discount, value, next_value, done, lam)
    np.testing.assert_allclose(vmapped, loop, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(batched, loop, rtol=1e-6, atol=1e-6)
    expected = np.stack([reference_gae(*s, gamma, lam) for s in streams], axis=1)
    np.testing.assert_allclose(batched, expected, rtol=1e-5, atol=1e-5)


def test_gae_lambda_traced_vmap_over_sweep():
    data = random_stream(3, 11)
    lams = jnp.array([0.0, 0.5, 0.95])
    got = jax.vmap(lambda lam: ours(*data, 0.99, lam))(lams)
    for i, lam in enumerate([0.0, 0.5, 0.95]):
        np.testing.assert_allclose(got[i], reference_gae(*data, 0.99, lam), rtol=1e-5, atol=1e-5)


def test_gae_no_recompile():
    fn = jax.jit(advantages.gae)
    data = random_stream(0, 9)
    args = ((0.9 * (1.0 - data[3])).astype(np.float32), data[3] | data[4])
    fn(data[0], args[0], data[1], data[2], args[1], 0.95)
    size = fn._cache_size()  # jit caches are shared per function, so compare before/after
    fn(data[0] + 1, args[0], data[1], data[2], args[1], 0.9)
    assert fn._cache_size() == size


def test_gae_shape_errors():
    x = np.zeros(5, np.float32)
    with pytest.raises(ValueError, match="rank-1"):
        advantages.gae(np.zeros((5, 2)), x, x, x, x, 0.9)
    with pytest.raises(ValueError, match="next_value_t"):
        advantages.gae(x, x, x, np.zeros(4), x, 0.9)
    with pytest.raises(ValueError, match="lambda_"):
        advantages.gae(x, x, x, x, x, np.ones(5))
    with pytest.raises(ValueError, match="shapes differ"):
        advantages.value_targets(x, np.zeros(4))
