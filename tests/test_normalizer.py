"""Tests of simile_jax.normalizer against numpy over sequential (masked) updates."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import normalizer


def test_sequential_updates_match_numpy():
    rng = np.random.default_rng(0)
    D = 3
    stats = normalizer.init_stats(D)
    seen = []
    update = jax.jit(normalizer.update_stats)
    for i, shape in enumerate([(7,), (4, 5), (1,), (2, 3, 2), (50,)]):
        x = (rng.normal(size=shape + (D,)) * [1.0, 10.0, 0.1] + [5.0, -3.0, 100.0 * i]).astype(np.float32)
        seen.append(x.reshape(-1, D))
        stats = update(stats, x) if len(shape) == 1 else normalizer.update_stats(stats, x)
        data = np.concatenate(seen).astype(np.float64)
        assert float(stats.count) == len(data)
        np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-4, atol=1e-6)


def test_large_offset_is_stable():
    rng = np.random.default_rng(1)
    stats = normalizer.init_stats(2)
    seen = []
    for _ in range(20):
        x = (1e3 + rng.normal(size=(64, 2))).astype(np.float32)
        seen.append(x)
        stats = normalizer.update_stats(stats, x)
    data = np.concatenate(seen).astype(np.float64)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=2e-3)


def test_masked_update_equals_update_on_valid_rows():
    rng = np.random.default_rng(2)
    D = 4
    stats = normalizer.init_stats(D)
    ref = normalizer.init_stats(D)
    seen = []
    for _ in range(4):
        x = rng.normal(size=(6, 5, D)).astype(np.float32)
        mask = rng.random((6, 5)) < 0.6
        x_garbage = np.where(mask[..., None], x, np.nan).astype(np.float32)  # masked rows can't leak
        stats = jax.jit(normalizer.update_stats)(stats, x_garbage, mask)
        ref = normalizer.update_stats(ref, x[mask])
        seen.append(x[mask])
    data = np.concatenate(seen).astype(np.float64)
    assert float(stats.count) == len(data)
    np.testing.assert_allclose(stats.mean, ref.mean, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(stats.var, ref.var, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-4, atol=1e-6)


def test_empty_updates_keep_stats():
    stats = normalizer.init_stats(2)
    same = normalizer.update_stats(stats, jnp.ones((3, 2)), mask=jnp.zeros(3, bool))
    for a, b in zip(jax.tree.leaves(stats), jax.tree.leaves(same), strict=True):
        np.testing.assert_array_equal(a, b)
    stats = normalizer.update_stats(stats, jnp.array([[1.0, 2.0], [3.0, 6.0]]))
    same = normalizer.update_stats(stats, jnp.full((3, 2), jnp.nan), mask=jnp.zeros(3))
    for a, b in zip(jax.tree.leaves(stats), jax.tree.leaves(same), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(stats.mean, [2.0, 4.0])
    np.testing.assert_allclose(stats.var, [1.0, 4.0])


def test_normalize_values_clip_and_jit():
    stats = normalizer.RunningStats(
        count=jnp.float32(10), mean=jnp.array([1.0, -2.0]), var=jnp.array([4.0, 0.0])
    )
    x = jnp.array([[3.0, -2.0], [1.0, -1.0], [-1000.0, -2.0]])
    got = jax.jit(normalizer.normalize)(stats, x)
    expected = np.clip((np.asarray(x) - [1.0, -2.0]) / np.sqrt(np.array([4.0, 0.0]) + 1e-8), -10, 10)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert float(got[1, 1]) == 10.0 and float(got[2, 0]) == -10.0
    np.testing.assert_allclose(normalizer.normalize(stats, x, clip=None)[2, 0], -1001.0 / 2.0, rtol=1e-6)
    # Fresh stats normalise to (almost) the identity.
    np.testing.assert_allclose(normalizer.normalize(normalizer.init_stats(2), x[:2]), x[:2], rtol=1e-6)


def test_vmap_over_independent_stats():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(3, 8, 2)).astype(np.float32)
    stats = jax.vmap(lambda xi: normalizer.update_stats(normalizer.init_stats(2), xi))(x)
    np.testing.assert_allclose(stats.mean, x.mean(1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats.var, x.var(1), rtol=1e-5, atol=1e-6)


def test_shape_errors():
    stats = normalizer.init_stats(3)
    with pytest.raises(ValueError, match="D=3"):
        normalizer.update_stats(stats, jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="mask shape"):
        normalizer.update_stats(stats, jnp.zeros((4, 3)), mask=jnp.ones(5))
    with pytest.raises(ValueError, match="D=3"):
        normalizer.normalize(stats, jnp.zeros((4, 2)))
