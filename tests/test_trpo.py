"""Tests of simile_jax.trpo: CG, Fisher-vector products, the TRPO step and value regression."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax import lax
from jax.flatten_util import ravel_pytree

from simile_jax import networks, trpo

# ---------------------------------------------------------------------------------------------
# Helpers.
# ---------------------------------------------------------------------------------------------


def bitwise_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    return all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(la, lb, strict=True))


def random_spd(rng, n):
    m = rng.normal(size=(n, n))
    return (m @ m.T / n + 0.5 * np.eye(n)).astype(np.float32)


def mlp_init(key, sizes):
    params = []
    for fan_in, fan_out, k in zip(sizes[:-1], sizes[1:], jax.random.split(key, len(sizes) - 1), strict=True):
        kw, kb = jax.random.split(k)
        params.append(
            {
                "w": jax.random.normal(kw, (fan_in, fan_out)) / np.sqrt(fan_in),
                "b": 0.1 * jax.random.normal(kb, (fan_out,)),
            }
        )
    return params


def mlp_apply(params, x):
    for layer in params[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def categorical_kl(p_logits, q_logits):
    logp, logq = jax.nn.log_softmax(p_logits), jax.nn.log_softmax(q_logits)
    return jnp.sum(jnp.exp(logp) * (logp - logq), axis=-1)


def gaussian_kl(p_mean, p_log_std, q_mean, q_log_std):
    return jnp.sum(
        q_log_std
        - p_log_std
        + 0.5 * (jnp.exp(2 * (p_log_std - q_log_std)) + ((p_mean - q_mean) * jnp.exp(-q_log_std)) ** 2 - 1),
        axis=-1,
    )


def explicit_fisher_check(kl_fn, params, key, damping=0.1, linearized=True, outputs=None):
    """Fisher-vector products == (jax.hessian of the flattened KL) @ v + damping v, all in one jit.
    `outputs=(outputs_fn, output_kl_fn)` with kl_fn = output_kl_fn . outputs_fn also checks the
    Gauss-Newton product."""
    flat, unravel = ravel_pytree(params)
    v_flat = jax.random.normal(key, flat.shape)
    v = unravel(v_flat)

    @jax.jit
    def compute(params, v):
        hessian = jax.hessian(lambda f: kl_fn(unravel(f)))(ravel_pytree(params)[0])
        products = [ravel_pytree(trpo.fisher_vector_product(kl_fn, params, v, damping))[0]]
        if linearized:
            products.append(ravel_pytree(trpo.make_fisher_vector_product(kl_fn, params, damping)(v))[0])
        if outputs is not None:
            products.append(ravel_pytree(trpo.make_gauss_newton_fvp(*outputs, params, damping)(v))[0])
        return kl_fn(params), hessian, products

    kl_at_old, hessian, products = compute(params, v)
    np.testing.assert_allclose(kl_at_old, 0.0, atol=1e-6)
    hessian = np.asarray(hessian, np.float64)
    np.testing.assert_allclose(hessian, hessian.T, rtol=1e-4, atol=1e-6 * np.abs(hessian).max())
    expected = hessian @ np.asarray(v_flat, np.float64) + damping * np.asarray(v_flat, np.float64)
    scale = np.abs(expected).max()
    for g in products:
        np.testing.assert_allclose(g, expected, rtol=1e-4, atol=1e-5 * scale)
    # The Fisher part is not trivially zero (so the check means something).
    assert np.abs(expected - damping * np.asarray(v_flat)).max() > 1e-3 * scale


# ---------------------------------------------------------------------------------------------
# Conjugate gradient.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 5, 20, 40])
def test_cg_matches_numpy_solve(n):
    rng = np.random.default_rng(n)
    a = random_spd(rng, n)
    b = rng.normal(size=n).astype(np.float32)
    x = trpo.conjugate_gradient(lambda v: jnp.asarray(a) @ v, jnp.asarray(b), iters=2 * n + 5)
    expected = np.linalg.solve(a.astype(np.float64), b.astype(np.float64))
    assert np.linalg.norm(np.asarray(x) - expected) <= 1e-4 * np.linalg.norm(expected)


def test_cg_pytree_jit_vmap_and_masked_tail():
    rng = np.random.default_rng(0)
    n = 12
    systems = [(random_spd(rng, n), rng.normal(size=n).astype(np.float32)) for _ in range(4)]
    to_tree = lambda v: {"a": v[:5], "b": v[5:].reshape(7, 1)}
    from_tree = lambda t: jnp.concatenate([t["a"], t["b"].reshape(-1)])

    def solve(a, b, iters):
        return trpo.conjugate_gradient(lambda t: to_tree(a @ from_tree(t)), to_tree(b), iters=iters)

    # Many more iterations than needed: the converged tail is a masked no-op, never NaN.
    loop = [np.asarray(from_tree(jax.jit(solve, static_argnums=2)(a, b, 200))) for a, b in systems]
    for (a, b), x in zip(systems, loop, strict=True):
        expected = np.linalg.solve(a.astype(np.float64), b.astype(np.float64))
        assert np.all(np.isfinite(x))
        assert np.linalg.norm(x - expected) <= 1e-4 * np.linalg.norm(expected)
    stacked_a = jnp.stack([a for a, _ in systems])
    stacked_b = jnp.stack([b for _, b in systems])
    batched = jax.jit(jax.vmap(lambda a, b: from_tree(solve(a, b, 200))))(stacked_a, stacked_b)
    np.testing.assert_allclose(batched, np.stack(loop), rtol=1e-5, atol=1e-6)
    # A zero right-hand side gives exactly zero.
    zero = trpo.conjugate_gradient(lambda t: to_tree(systems[0][0] @ from_tree(t)), to_tree(jnp.zeros(n)))
    assert all(np.all(np.asarray(leaf) == 0) for leaf in jax.tree.leaves(zero))


def test_cg_iteration_count_matters():
    # Few iterations on an ill-conditioned system: not solved yet, but finite; it is the CG iterate.
    a = np.diag(np.logspace(0, 3, 30)).astype(np.float32)
    b = np.ones(30, np.float32)
    x2 = np.asarray(trpo.conjugate_gradient(lambda v: jnp.asarray(a) @ v, jnp.asarray(b), iters=2))
    x60 = np.asarray(trpo.conjugate_gradient(lambda v: jnp.asarray(a) @ v, jnp.asarray(b), iters=60))
    exact = 1.0 / np.diag(a)
    assert np.linalg.norm(x60 - exact) <= 1e-3 * np.linalg.norm(exact)
    assert np.linalg.norm(x2 - exact) > 1e-1 * np.linalg.norm(exact)


def test_cg_residual_is_b_minus_ax_and_gives_the_curvature():
    """The residual CG returns is b - A x (so trpo_step reads x.Fx = x.(g - r) without another
    Fisher product), also after a few iterations and once converged (masked iterations)."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(12, 12))
    a = (m @ m.T / 12 + 0.1 * np.eye(12)).astype(np.float32)
    b = rng.normal(size=12).astype(np.float32)
    for iters in (3, 40):
        x, r = trpo.conjugate_gradient(lambda v: jnp.asarray(a) @ v, jnp.asarray(b), iters=iters, with_residual=True)
        x, r = np.asarray(x, np.float64), np.asarray(r, np.float64)
        np.testing.assert_allclose(r, b - a @ x, rtol=0, atol=1e-4 * np.linalg.norm(b))
        np.testing.assert_allclose(x @ (b - r), x @ a @ x, rtol=1e-4)


# ---------------------------------------------------------------------------------------------
# Fisher-vector products against the explicit Hessian of the KL.
# ---------------------------------------------------------------------------------------------


def test_fvp_categorical_mlp_matches_hessian():
    key_p, key_o, key_v = jax.random.split(jax.random.key(0), 3)
    params = mlp_init(key_p, [3, 5, 4])
    obs = jax.random.normal(key_o, (16, 3))
    old_logits = lax.stop_gradient(mlp_apply(params, obs))
    kl_fn = lambda p: jnp.mean(categorical_kl(old_logits, mlp_apply(p, obs)))
    explicit_fisher_check(kl_fn, params, key_v)


def test_fvp_gaussian_mlp_matches_hessian():
    key_p, key_o, key_v = jax.random.split(jax.random.key(1), 3)
    params = {"net": mlp_init(key_p, [3, 5, 2]), "log_std": jnp.array([-0.3, 0.2])}
    obs = jax.random.normal(key_o, (16, 3))
    old_mean = lax.stop_gradient(mlp_apply(params["net"], obs))
    old_log_std = lax.stop_gradient(params["log_std"])

    def kl_fn(p):
        mean = mlp_apply(p["net"], obs)
        return jnp.mean(gaussian_kl(old_mean, old_log_std, mean, jnp.broadcast_to(p["log_std"], mean.shape)))

    explicit_fisher_check(kl_fn, params, key_v)


# (mlp, discrete) is left out for time: the tiny categorical MLP above covers that path.
@pytest.mark.parametrize("kind, discrete", [("lstm", True), ("lstm", False), ("mlp", False)])
def test_fvp_project_policies_match_hessian(kind, discrete):
    T, B, OBS_SIZE, A = 4, 3, 3, 2
    policy = networks.make_policy(kind, OBS_SIZE, A, discrete, hidden_size=4)

    @jax.jit  # one compile instead of dozens of eager ops
    def setup(key):
        key_p, key_n, key_o, key_a, key_r = jax.random.split(key, 5)
        params = policy.init(key_p)
        # Move away from the near-uniform initial head so that the Fisher is not nearly degenerate.
        flat, unravel = ravel_pytree(params)
        params = unravel(flat + 0.3 * jax.random.normal(key_n, flat.shape))
        obs = jax.random.normal(key_o, (T, B, OBS_SIZE))
        if discrete:
            prev_action = jax.random.randint(key_a, (T, B), 0, A)
        else:
            prev_action = jax.random.normal(key_a, (T, B, A))
        reset = (jax.random.uniform(key_r, (T, B)) < 0.3).at[0].set(True)
        carry0 = policy.initial_carry(B)
        old = policy.sequence(params, carry0, obs, prev_action, reset)
        return params, carry0, obs, prev_action, reset, old

    key_setup, key_v = jax.random.split(jax.random.key(2))
    params, carry0, obs, prev_action, reset, old = setup(key_setup)

    def outputs_fn(p):
        return policy.sequence(p, carry0, obs, prev_action, reset)

    def output_kl_fn(new):
        return jnp.mean(policy.distribution.kl(lax.stop_gradient(old), new))

    def kl_fn(p):
        return output_kl_fn(outputs_fn(p))

    explicit_fisher_check(kl_fn, params, key_v, linearized=False, outputs=(outputs_fn, output_kl_fn))


def test_fisher_of_env_subsets_averages_to_the_full_fisher():
    """`fisher_fraction < 1` (`trpo_objective.fisher_envs`) takes the Fisher of K of B whole env
    sequences from their start carries (`rollout.select_envs`); over all K-subsets those products
    average to the full batch's, and so they do over the subsets of K / 2 places taken alike in each
    half of the envs (`blocks=2`). With random start carries and no reset at t = 0, a carry paired
    with another env's sequence would break the equality."""
    import itertools

    from simile_jax import networks, rollout

    T, B, K, OBS_SIZE, A = 3, 4, 2, 3, 2
    policy = networks.make_policy("lstm", OBS_SIZE, A, False, hidden_size=4)
    key_p, key_c, key_o, key_a, key_v = jax.random.split(jax.random.key(5), 5)
    params = policy.init(key_p)
    carry = jax.tree.map(lambda x: jax.random.normal(key_c, x.shape), policy.initial_carry(B))
    obs = jax.random.normal(key_o, (T, B, OBS_SIZE))
    prev_action = jax.random.normal(key_a, (T, B, A))
    reset = jnp.zeros((T, B))
    old = policy.sequence(params, carry, obs, prev_action, reset)
    v = jax.tree.map(lambda x: jax.random.normal(key_v, x.shape), params)

    def fvp_of(carry, obs, prev_action, reset, old):
        def outputs_fn(p):
            return policy.sequence(p, carry, obs, prev_action, reset)

        def kl(d):
            return jnp.mean(policy.distribution.kl(lax.stop_gradient(old), d))

        return ravel_pytree(trpo.make_gauss_newton_fvp(outputs_fn, kl, params, 0.1)(v))[0]

    full = fvp_of(carry, obs, prev_action, reset, old)
    for blocks in (1, 2):  # K of all B envs; K / 2 at the same places of each half (train.py's blocks)
        subsets = [jnp.array(s) for s in itertools.combinations(range(B // blocks), K // blocks)]
        means = []
        for kept in subsets:
            c, (o, pa, r, d) = rollout.select_envs(kept, carry, (obs, prev_action, reset, old), blocks)
            means.append(fvp_of(c, o, pa, r, d))
        np.testing.assert_allclose(np.mean(means, axis=0), full, rtol=2e-4, atol=1e-6)
        assert not np.allclose(means[0], full, rtol=1e-2), "one subset alone should not give the full product"


# ---------------------------------------------------------------------------------------------
# TRPO step on a contextual bandit with a categorical MLP policy.
# ---------------------------------------------------------------------------------------------

OBS, ACTIONS, N = 4, 3, 256


@functools.partial(jax.jit, static_argnames="n")
def bandit_batch(key, params, n=N):
    """Contexts, actions sampled from the policy, and centred rewards (1 for the right arm)."""
    key_o, key_a = jax.random.split(key)
    obs = jax.random.normal(key_o, (n, OBS))
    logits = mlp_apply(params, obs)
    act = jax.random.categorical(key_a, logits)
    best = jnp.argmax(obs[:, :ACTIONS], axis=-1)
    reward = (act == best).astype(jnp.float32)
    adv = (reward - reward.mean()) / (reward.std() + 1e-8)
    return obs, act, adv


@jax.jit
def expected_reward(params, obs):
    probs = jax.nn.softmax(mlp_apply(params, obs))
    best = jnp.argmax(obs[:, :ACTIONS], axis=-1)
    return jnp.mean(probs[jnp.arange(obs.shape[0]), best])


def bandit_fns(params_old, obs, act, adv):
    old_logits = lax.stop_gradient(mlp_apply(params_old, obs))
    old_logp = jax.nn.log_softmax(old_logits)[jnp.arange(obs.shape[0]), act]

    def surrogate_fn(p):
        logp = jax.nn.log_softmax(mlp_apply(p, obs))[jnp.arange(obs.shape[0]), act]
        return jnp.mean(jnp.exp(logp - old_logp) * adv)

    def kl_fn(p):
        return jnp.mean(categorical_kl(old_logits, mlp_apply(p, obs)))

    return surrogate_fn, kl_fn


def bandit_step(params, obs, act, adv, config):
    surrogate_fn, kl_fn = bandit_fns(params, obs, act, adv)
    return trpo.trpo_step(surrogate_fn, kl_fn, params, config)


jit_bandit_step = jax.jit(bandit_step)


def numpy_kl(params_old, params_new, obs):
    p = np.asarray(jax.nn.log_softmax(mlp_apply(params_old, obs)), np.float64)
    q = np.asarray(jax.nn.log_softmax(mlp_apply(params_new, obs)), np.float64)
    return float(np.mean(np.sum(np.exp(p) * (p - q), axis=-1)))


def init_policy(seed):
    return mlp_init(jax.random.key(seed), [OBS, 8, ACTIONS])


def test_trpo_bandit_respects_trust_region_and_improves():
    max_kl = 0.01
    config = trpo.TRPOConfig(max_kl=max_kl)
    params = init_policy(0)
    key = jax.random.key(1)
    eval_obs = jax.random.normal(jax.random.key(99), (1024, OBS))
    start = float(expected_reward(params, eval_obs))
    accepted = 0
    cache_size = None
    for _ in range(8):
        key, key_batch = jax.random.split(key)
        obs, act, adv = bandit_batch(key_batch, params)
        new_params, info = jit_bandit_step(params, obs, act, adv, config)
        cache_size = cache_size or jit_bandit_step._cache_size()
        assert not bool(info.nonfinite)
        if bool(info.accepted):
            accepted += 1
            kl = numpy_kl(params, new_params, obs)
            assert kl <= 1.5 * max_kl
            assert kl <= max_kl * (1 + 1e-4)
            np.testing.assert_allclose(kl, info.kl, rtol=1e-3, atol=1e-7)
            assert float(info.improvement) > 0
            assert 0 < float(info.step_fraction) <= 1
            assert float(info.step_fraction) == pytest.approx(0.8 ** int(info.num_backtracks))
            assert float(info.expected_improvement) > 0
        else:
            assert bitwise_equal(new_params, params)
        params = new_params
    assert accepted >= 6
    assert jit_bandit_step._cache_size() == cache_size  # no recompilation across calls with new data
    assert float(expected_reward(params, eval_obs)) > start + 0.1


def test_trpo_vmap_over_problems_and_max_kl_equals_loop():
    seeds = [10, 11, 12, 13]
    max_kls = jnp.array([0.001, 0.01, 0.05, 0.0])
    problems = []
    for s in seeds:
        params = init_policy(s)
        problems.append((params, *bandit_batch(jax.random.key(100 + s), params)))
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *problems)
    config = trpo.TRPOConfig(max_kl=max_kls, cg_damping=jnp.full((4,), 0.1))
    axes = trpo.TRPOConfig(max_kl=0, cg_damping=0, backtrack_ratio=None)
    batched_params, batched_info = jax.jit(jax.vmap(bandit_step, in_axes=(0, 0, 0, 0, axes)))(
        *stacked, config
    )
    for i, problem in enumerate(problems):
        cfg = trpo.TRPOConfig(max_kl=float(max_kls[i]))  # Python floats: shares jit_bandit_step's cache
        loop_params, loop_info = jit_bandit_step(*problem, cfg)
        assert bool(batched_info.accepted[i]) == bool(loop_info.accepted)
        assert int(batched_info.num_backtracks[i]) == int(loop_info.num_backtracks)
        for field in ("kl", "improvement", "expected_improvement", "step_fraction", "grad_norm"):
            np.testing.assert_allclose(
                getattr(batched_info, field)[i],
                getattr(loop_info, field),
                rtol=1e-4,
                atol=1e-7,
                err_msg=field,
            )
        got = jax.tree.map(lambda x: x[i], batched_params)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(loop_params), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        if bool(loop_info.accepted):
            assert float(loop_info.kl) <= float(max_kls[i]) * (1 + 1e-5)
    # max_kl = 0 can't move: rejected, bitwise the old params even inside the vmap.
    assert not bool(batched_info.accepted[3])
    assert bitwise_equal(jax.tree.map(lambda x: x[3], batched_params), problems[3][0])
    assert bool(batched_info.accepted[:3].all())


# ---------------------------------------------------------------------------------------------
# Rejections: the old params come back bitwise.
# ---------------------------------------------------------------------------------------------


def _same_point(p, q):
    return jnp.all(
        jnp.stack([jnp.all(a == b) for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(q), strict=True)])
    )


REJECTION_CASES = {
    # case: (nonfinite, num_backtracks)
    "zero_gradient": (False, 0),
    "never_improves": (False, 10),  # correct gradient at the old point, every other point worse
    "max_kl_zero": (False, 10),
    "nan_surrogate_off_old": (True, 10),
    "inf_kl_off_old": (True, 10),
    "nan_gradient": (True, 0),
    "nan_kl_hessian": (True, 0),
}


@functools.cache
def _rejection_runner():
    """One compiled program for all rejection cases: the case index picks the branch (lax.switch)."""
    names = list(REJECTION_CASES)
    params = init_policy(5)
    obs, act, adv = bandit_batch(jax.random.key(6), params)
    surrogate_fn, kl_fn = bandit_fns(params, obs, act, adv)
    poison = lambda p: 0.0 * jnp.sqrt(p[0]["b"][0] - 100.0)  # NaN value and NaN derivatives
    at_old = lambda p: _same_point(p, params)
    surrogates = {
        "zero_gradient": lambda p: 0.0 * surrogate_fn(p) + 1.0,
        "never_improves": lambda p: jnp.where(at_old(p), surrogate_fn(p), surrogate_fn(p) - 1.0),
        "nan_surrogate_off_old": lambda p: jnp.where(at_old(p), surrogate_fn(p), jnp.nan),
        "nan_gradient": lambda p: surrogate_fn(p) + poison(p),
    }
    kls = {
        "inf_kl_off_old": lambda p: jnp.where(at_old(p), kl_fn(p), jnp.inf),
        "nan_kl_hessian": lambda p: kl_fn(p) + poison(p),
    }

    @jax.jit
    def run(p, case, max_kl):
        surr = lambda q: lax.switch(case, [surrogates.get(n, surrogate_fn) for n in names], q)
        kl = lambda q: lax.switch(case, [kls.get(n, kl_fn) for n in names], q)
        return trpo.trpo_step(surr, kl, p, trpo.TRPOConfig(max_kl=max_kl))

    return params, names, run


@pytest.mark.parametrize("case", list(REJECTION_CASES))
def test_trpo_rejection_returns_old_params_bitwise(case):
    params, names, run = _rejection_runner()
    nonfinite, backtracks = REJECTION_CASES[case]
    new_params, info = run(params, names.index(case), 0.0 if case == "max_kl_zero" else 0.01)
    assert not bool(info.accepted)
    assert bitwise_equal(new_params, params)
    assert bool(info.nonfinite) == nonfinite
    assert int(info.num_backtracks) == backtracks
    assert float(info.kl) == 0.0 and float(info.improvement) == 0.0 and float(info.step_fraction) == 0.0
    # The same program accepts the honest problem (so the rejections above are the cases' doing).
    _, ok = run(params, names.index("max_kl_zero"), 0.01)
    assert bool(ok.accepted)


def test_trpo_combined_line_search_function_gives_the_same_step_and_replaces_both():
    """`surrogate_and_kl_fn` serves the line search alone (the two functions are then traced only for
    the gradient and the Fisher) and yields the step the two separate functions give (up to rounding:
    XLA fuses the two programs differently)."""
    params = init_policy(11)
    obs, act, adv = bandit_batch(jax.random.key(12), params)
    surrogate_fn, kl_fn = bandit_fns(params, obs, act, adv)
    config = trpo.TRPOConfig(max_kl=0.005)
    traced = {"surrogate": 0, "kl": 0, "both": 0}

    def counted(name, fn):
        def wrapped(p):
            traced[name] += 1
            return fn(p)
        return wrapped

    both = counted("both", lambda p: (surrogate_fn(p), kl_fn(p)))
    step = jax.jit(lambda p: trpo.trpo_step(counted("surrogate", surrogate_fn), counted("kl", kl_fn), p, config,
                                            surrogate_and_kl_fn=both))
    combined, info = step(params)
    assert traced == {"surrogate": 1, "kl": 1, "both": 1}  # gradient, Fisher, one line-search body
    separate, info_separate = jit_bandit_step(params, obs, act, adv, config)
    assert bool(info.accepted) and float(info.step_fraction) == float(info_separate.step_fraction)
    for a, b in zip(jax.tree.leaves(combined), jax.tree.leaves(separate), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(float(info.kl), float(info_separate.kl), rtol=1e-4)


def test_trpo_info_types():
    params = init_policy(7)
    _, info = jit_bandit_step(params, *bandit_batch(jax.random.key(8), params), trpo.TRPOConfig())
    assert info.accepted.dtype == jnp.bool_ and info.nonfinite.dtype == jnp.bool_
    assert info.num_backtracks.dtype == jnp.int32
    assert all(x.shape == () for x in info)


# ---------------------------------------------------------------------------------------------
# Value regression.
# ---------------------------------------------------------------------------------------------


def _value_problem():
    obs = jax.random.normal(jax.random.key(20), (16, 8, 3))  # [T, B, O]
    targets = jnp.sin(obs[..., 0]) + 0.5 * obs[..., 1] ** 2 - obs[..., 2] + 2.0  # [T, B]
    value = networks.make_value(3, hidden_size=16)
    return obs, targets, value


@functools.partial(jax.jit, static_argnames=("apply", "epochs", "num_minibatches"))
def _fit(params, obs, targets, key, mask, apply, epochs, num_minibatches):
    optimizer = optax.adam(1e-2)
    return trpo.value_regression(
        apply, optimizer, params, optimizer.init(params), obs, targets, key, epochs, num_minibatches, mask
    )


def test_value_regression_reduces_mse_and_is_deterministic():
    obs, targets, value = _value_problem()
    params = value.init(jax.random.key(21))
    mse = lambda p: float(jnp.mean((value.apply(p, obs) - targets) ** 2))
    before = mse(params)
    fitted, _, loss = _fit(params, obs, targets, jax.random.key(22), None, value.apply, 40, 4)
    after = mse(fitted)
    assert after < 0.1 * before
    assert np.isfinite(float(loss)) and float(loss) < 0.2 * before
    again, _, loss_again = _fit(params, obs, targets, jax.random.key(22), None, value.apply, 40, 4)
    assert bitwise_equal(fitted, again) and float(loss) == float(loss_again)


def test_value_regression_mask_ignores_invalid_rows():
    obs, targets, value = _value_problem()
    params = value.init(jax.random.key(23))
    mask = jax.random.uniform(jax.random.key(24), targets.shape) < 0.7
    poisoned = jnp.where(mask, targets, 1e6)
    fitted, _, loss = _fit(params, obs, poisoned, jax.random.key(25), mask, value.apply, 40, 4)
    err = (value.apply(fitted, obs) - targets) ** 2
    before = float(jnp.mean(jnp.where(mask, (value.apply(params, obs) - targets) ** 2, 0.0)) / mask.mean())
    valid_mse = float(jnp.sum(jnp.where(mask, err, 0.0)) / mask.sum())
    assert valid_mse < 0.15 * before
    assert float(loss) < 1e3  # the poisoned rows never entered the loss


def test_value_regression_shape_errors():
    obs, targets, value = _value_problem()
    params = value.init(jax.random.key(0))
    opt = optax.adam(1e-3)
    with pytest.raises(ValueError, match="leading dims"):
        trpo.value_regression(
            value.apply, opt, params, opt.init(params), obs[:, :4], targets, jax.random.key(0), 1, 2
        )
    with pytest.raises(ValueError, match="minibatches"):
        trpo.value_regression(
            value.apply, opt, params, opt.init(params), obs, targets, jax.random.key(0), 1, 1000
        )


def test_value_regression_blocks_draw_each_block_alike():
    """With `blocks=G` each minibatch holds the rows at the same permuted places of every block of
    B / G envs: the same updates as plain SGD over minibatches built by hand in a Python loop. At
    `blocks=1` the places are one permutation of all rows, as before blocks existed."""
    T, B, D, G, M = 3, 8, 2, 4, 2
    obs = jax.random.normal(jax.random.key(30), (T, B, D))
    targets = obs[..., 0] - 2.0 * obs[..., 1] + 1.0
    apply = lambda p, o: o @ p["w"] + p["b"]
    params = {"w": jnp.zeros(D), "b": jnp.zeros(())}
    opt = optax.sgd(0.1)
    key = jax.random.key(31)
    for blocks in (1, G):
        fitted, _, _ = trpo.value_regression(apply, opt, params, opt.init(params), obs, targets, key, 2, M,
                                             blocks=blocks)
        width = B // blocks
        ref = {k: np.asarray(v, np.float64) for k, v in params.items()}
        obs_np, targets_np = np.asarray(obs, np.float64), np.asarray(targets, np.float64)
        for key_epoch in jax.random.split(key, 2):
            perm = np.asarray(jax.random.permutation(key_epoch, T * width))
            per_minibatch = T * width // M
            for m in range(M):
                rows = [(p // width, g * width + p % width) for g in range(blocks)
                        for p in perm[m * per_minibatch:(m + 1) * per_minibatch]]
                o = np.array([obs_np[t, b] for t, b in rows])
                err = o @ ref["w"] + ref["b"] - np.array([targets_np[t, b] for t, b in rows])
                ref = {"w": ref["w"] - 0.1 * 2 * o.T @ err / len(rows), "b": ref["b"] - 0.1 * 2 * err.mean()}
        np.testing.assert_allclose(fitted["w"], ref["w"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(fitted["b"], ref["b"], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="divide the env axis"):
        trpo.value_regression(apply, opt, params, opt.init(params), obs, targets, key, 1, M, blocks=3)


def test_select_envs_in_blocks():
    """`blocks=G`: the same places `offsets` in each of G blocks of B / G envs, carry beside sequence."""
    from simile_jax import rollout

    T, B = 2, 6
    carry = jnp.arange(B * 3.0).reshape(B, 3)
    seq = jnp.arange(T * B * 1.0).reshape(T, B)
    offsets = jnp.array([2, 0])
    c, s = rollout.select_envs(offsets, carry, seq, blocks=2)
    envs = [2, 0, 5, 3]
    np.testing.assert_array_equal(c, carry[jnp.array(envs)])
    np.testing.assert_array_equal(s, seq[:, jnp.array(envs)])
    c1, s1 = rollout.select_envs(offsets, carry, seq)
    np.testing.assert_array_equal(c1, carry[offsets])
    with pytest.raises(ValueError, match="divide the env axis"):
        rollout.select_envs(offsets, carry, seq, blocks=4)
