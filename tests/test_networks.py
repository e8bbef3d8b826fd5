"""Tests of simile_jax.networks: scans against step loops, LSTM resets, the LSTM cell against numpy.

Policies are checked in all four kinds (mlp / lstm x discrete / continuous). Parameters are
perturbed after `init` (the action head is initialised at scale 0.01, which would make every
comparison pass trivially), so that outputs differ clearly between histories.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import distributions, networks

OBS, ACT, HID, T, B = 3, 2, 5, 7, 4
TOL = dict(rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Helpers.
# ---------------------------------------------------------------------------------------------


def spread(params, seed, scale=0.7):
    """Params plus noise: non-trivial heads, biases and log-stds (numpy noise: no per-shape compiles)."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=x.shape), x.dtype), params
    )


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def np_lstm(params, x, reset, cell=None, hidden=None):
    """Plain numpy LSTM over x [T, B, I] (float64); gates i, f, g, o; carry zeroed where reset."""
    w_x, w_h, bias = (np.asarray(params[k], np.float64) for k in ("w_x", "w_h", "bias"))
    h = w_h.shape[0]
    steps, batch = x.shape[:2]
    cell = np.zeros((batch, h)) if cell is None else np.asarray(cell, np.float64)
    hidden = np.zeros((batch, h)) if hidden is None else np.asarray(hidden, np.float64)
    out = []
    for t in range(steps):
        keep = (1.0 - np.asarray(reset[t], np.float64))[:, None]
        cell, hidden = cell * keep, hidden * keep
        z = np.asarray(x[t], np.float64) @ w_x + hidden @ w_h + bias
        i, f, g, o = z[:, :h], z[:, h : 2 * h], z[:, 2 * h : 3 * h], z[:, 3 * h :]
        cell = sigmoid(f) * cell + sigmoid(i) * np.tanh(g)
        hidden = sigmoid(o) * np.tanh(cell)
        out.append(hidden)
    return np.stack(out), cell, hidden


def assert_tree_close(a, b, **tol):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **(tol or TOL))


def tree_max_diff(a, b):
    return max(
        float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def take_t(tree, sl):
    return jax.tree.map(lambda x: x[sl], tree)


def random_actions(seed, discrete, shape):
    rng = np.random.default_rng(seed)
    if discrete:
        return jnp.asarray(rng.integers(0, ACT, shape), jnp.int32)
    return jnp.asarray(rng.uniform(-1.5, 1.5, shape + (ACT,)), jnp.float32)  # some beyond the clip


def normal(seed, shape):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def inputs(seed, discrete):
    obs = normal(seed, (T, B, OBS))
    prev_action = random_actions(seed + 1000, discrete, (T, B))
    # resets: all at t = 0, one mid-sequence in envs 0 and 2, two in env 3
    reset = np.zeros((T, B), np.float32)
    reset[0] = 1.0
    reset[3, 0] = reset[2, 2] = reset[2, 3] = reset[5, 3] = 1.0
    return obs, prev_action, jnp.asarray(reset)


_CASES = {}


def policy_case(kind, discrete):
    """One PolicyCase (and so one compile of step and sequence) per kind for the whole module."""
    if (kind, discrete) not in _CASES:
        _CASES[kind, discrete] = PolicyCase(kind, discrete)
    return _CASES[kind, discrete]


class PolicyCase:
    def __init__(self, kind, discrete):
        self.kind, self.discrete = kind, discrete
        self.policy = networks.make_policy(kind, OBS, ACT, discrete, HID)
        self.params = spread(self.policy.init(jax.random.key(1)), 2)
        self.step = jax.jit(self.policy.step)
        self.sequence = jax.jit(self.policy.sequence)

    def loop(self, carry, obs, prev_action, reset):
        outs = []
        for t in range(obs.shape[0]):
            carry, d = self.step(self.params, carry, obs[t], take_t(prev_action, t), reset[t])
            outs.append(d)
        return carry, jax.tree.map(lambda *xs: jnp.stack(xs), *outs)


CASES = [("mlp", True), ("mlp", False), ("lstm", True), ("lstm", False)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-{'discrete' if c[1] else 'continuous'}")
def case(request):
    return policy_case(*request.param)


@pytest.fixture(scope="module", params=[True, False], ids=["discrete", "continuous"])
def lstm_case(request):
    return policy_case("lstm", request.param)


# ---------------------------------------------------------------------------------------------
# Policies.
# ---------------------------------------------------------------------------------------------


def test_sequence_equals_step_loop(case):
    obs, prev_action, reset = inputs(3, case.discrete)
    carry0 = case.policy.initial_carry(B)
    seq = case.sequence(case.params, carry0, obs, prev_action, reset)
    _, loop = case.loop(carry0, obs, prev_action, reset)
    assert_tree_close(seq, loop)
    if case.discrete:
        assert seq.shape == (T, B, ACT)
    else:
        assert isinstance(seq, distributions.GaussianParams)
        assert seq.mean.shape == seq.log_std.shape == (T, B, ACT)
        # state-independent log-std: the parameter, broadcast
        np.testing.assert_array_equal(seq.log_std, jnp.broadcast_to(case.params["log_std"], (T, B, ACT)))
    assert float(np.std(np.asarray(jax.tree.leaves(seq)[0]))) > 0.05  # outputs are not trivially constant


def test_policy_is_recurrent_only_for_lstm(case):
    assert case.policy.recurrent == (case.kind == "lstm")
    assert case.policy.distribution is distributions.for_action_space(case.discrete)


def test_mlp_policy_ignores_carry_reset_and_prev_action():
    for discrete in (True, False):
        c = policy_case("mlp", discrete)
        obs, prev_action, reset = inputs(4, discrete)
        carry0 = c.policy.initial_carry(B)
        assert carry0.shape == (B, 0)
        base = c.sequence(c.params, carry0, obs, prev_action, reset)
        other_prev = random_actions(5, discrete, (T, B))
        assert_tree_close(c.sequence(c.params, carry0, obs, other_prev, 1.0 - reset), base, rtol=0, atol=0)
        # the output at t is a function of s_t alone: reversing time reverses the outputs
        rev = c.sequence(c.params, carry0, obs[::-1], prev_action, reset)
        assert_tree_close(take_t(rev, slice(None, None, -1)), base)
        carry, _ = c.step(c.params, carry0, obs[0], take_t(prev_action, 0), reset[0])
        assert carry.shape == (B, 0)


def test_lstm_carry_is_zeroed_at_reset(lstm_case):
    """After a reset at step r, outputs equal those of a fresh sequence that starts at r."""
    c = lstm_case
    obs, prev_action, reset = inputs(6, c.discrete)
    # a non-zero start carry, so that the reset at t = 0 matters too
    carry0 = networks.LSTMCarry(normal(7, (B, HID)), normal(8, (B, HID)))
    full = c.sequence(c.params, carry0, obs, prev_action, reset)
    fresh_carry = c.policy.initial_carry(B)
    for b, r in [(0, 3), (2, 2), (3, 2), (3, 5), (1, 0)]:
        assert float(reset[r, b]) == 1.0
        end = next((t for t in range(r + 1, T) if reset[t, b]), T)
        # a fresh sequence that starts at r: the inputs rolled to the front (same shapes, one compile),
        # from the zero carry, with a *different* prev_action at its first step (zero instead)
        roll = lambda x, r=r: jnp.roll(x, -r, axis=0)
        fresh_prev = jax.tree.map(
            lambda x: x.at[0].set(jnp.zeros_like(x[0])), jax.tree.map(roll, prev_action)
        )
        fresh = c.sequence(c.params, fresh_carry, roll(obs), fresh_prev, roll(reset))
        assert_tree_close(take_t(fresh, (slice(0, end - r), b)), take_t(full, (slice(r, end), b)))
    # the reset has an effect: without it the outputs after step 3 of env 0 differ
    no_reset = c.sequence(c.params, carry0, obs, prev_action, reset.at[3, 0].set(0.0))
    assert tree_max_diff(take_t(no_reset, (slice(3, T), 0)), take_t(full, (slice(3, T), 0))) > 1e-3
    # and the start carry matters where no reset hides it (env 1 from t = 0 is reset, so use reset[0] = 0)
    kept = c.sequence(c.params, carry0, obs, prev_action, reset.at[0].set(0.0))
    assert tree_max_diff(take_t(kept, 0), take_t(full, 0)) > 1e-3


def test_lstm_prev_action_ignored_at_resets_only(lstm_case):
    c = lstm_case
    obs, prev_action, reset = inputs(8, c.discrete)
    carry0 = c.policy.initial_carry(B)
    base = c.sequence(c.params, carry0, obs, prev_action, reset)
    other = random_actions(9, c.discrete, (T, B))
    if c.discrete:
        other = (prev_action + 1) % ACT  # differs everywhere
    at_resets = jax.tree.map(
        lambda new, old: jnp.where((reset > 0).reshape(reset.shape + (1,) * (old.ndim - 2)), new, old),
        other,
        prev_action,
    )
    assert_tree_close(c.sequence(c.params, carry0, obs, at_resets, reset), base, rtol=0, atol=1e-7)
    # elsewhere a_{t-1} is an input: changing it changes the output
    assert tree_max_diff(c.sequence(c.params, carry0, obs, other, reset), base) > 1e-3
    # the single step agrees: at a reset, prev_action is irrelevant
    ones = jnp.ones((B,))
    _, d1 = c.step(c.params, carry0, obs[0], take_t(prev_action, 0), ones)
    _, d2 = c.step(c.params, carry0, obs[0], take_t(other, 0), ones)
    assert_tree_close(d1, d2, rtol=0, atol=1e-7)


def test_lstm_policy_against_numpy(lstm_case):
    """Policy = numpy LSTM over [s_t, enc(a_{t-1}) * (1 - reset_t)] + dense head."""
    c = lstm_case
    obs, prev_action, reset = inputs(10, c.discrete)
    seq = c.sequence(c.params, c.policy.initial_carry(B), obs, prev_action, reset)
    if c.discrete:
        enc = np.eye(ACT)[np.asarray(prev_action)]
    else:
        enc = np.clip(np.asarray(prev_action, np.float64), -1, 1)
    x = np.concatenate([np.asarray(obs, np.float64), enc * (1 - np.asarray(reset))[..., None]], axis=-1)
    feats, _, _ = np_lstm(c.params["torso"], x, np.asarray(reset))
    head = (
        np.asarray(c.params["head"]["kernel"], np.float64),
        np.asarray(c.params["head"]["bias"], np.float64),
    )
    out = feats @ head[0] + head[1]
    np.testing.assert_allclose(np.asarray(seq if c.discrete else seq.mean), out, **TOL)


def test_policy_init_shapes():
    p = networks.make_policy("lstm", OBS, ACT, False, HID).init(jax.random.key(0))
    assert p["torso"]["w_x"].shape == (OBS + ACT, 4 * HID)
    assert p["head"]["kernel"].shape == (HID, ACT)
    np.testing.assert_array_equal(p["log_std"], np.zeros(ACT))
    # small head: the initial policy is near uniform / near zero mean
    assert float(jnp.max(jnp.abs(p["head"]["kernel"]))) < 0.05
    p = networks.make_policy("mlp", OBS, ACT, True, HID).init(jax.random.key(0))
    assert "log_std" not in p


# ---------------------------------------------------------------------------------------------
# The LSTM torso.
# ---------------------------------------------------------------------------------------------


def test_lstm_init_forget_bias_and_shapes():
    torso = networks.lstm_torso(3, 2)
    p = torso.init(jax.random.key(0))
    assert p["w_x"].shape == (3, 8) and p["w_h"].shape == (2, 8)
    np.testing.assert_array_equal(p["bias"], [0, 0, 1, 1, 0, 0, 0, 0])  # i, f (= 1), g, o
    assert torso.recurrent and torso.feature_size == 2
    carry = torso.initial_carry(4)
    assert carry.cell.shape == carry.hidden.shape == (4, 2)


def test_lstm_cell_against_numpy_by_hand():
    """One step with hand-picked weights, H = 1, I = 1: gate order i, f, g, o."""
    torso = networks.lstm_torso(1, 1)
    params = {
        "w_x": jnp.array([[0.5, -1.0, 2.0, 0.3]]),
        "w_h": jnp.array([[0.1, 0.2, -0.4, 0.6]]),
        "bias": jnp.array([0.0, 1.0, 0.2, -0.1]),
    }
    carry = networks.LSTMCarry(cell=jnp.array([[0.7]]), hidden=jnp.array([[-0.2]]))
    x, h, c = 1.5, -0.2, 0.7
    i = sigmoid(0.5 * x + 0.1 * h + 0.0)
    f = sigmoid(-1.0 * x + 0.2 * h + 1.0)
    g = np.tanh(2.0 * x - 0.4 * h + 0.2)
    o = sigmoid(0.3 * x + 0.6 * h - 0.1)
    c_new = f * c + i * g
    h_new = o * np.tanh(c_new)
    new, feat = torso.step(params, carry, jnp.array([[x]]), jnp.zeros((1,)))
    np.testing.assert_allclose(
        [float(new.cell[0, 0]), float(new.hidden[0, 0]), float(feat[0, 0])], [c_new, h_new, h_new], rtol=1e-6
    )
    # reset: the carry is zeroed first
    new, _ = torso.step(params, carry, jnp.array([[x]]), jnp.ones((1,)))
    c0 = sigmoid(0.5 * x) * np.tanh(2.0 * x + 0.2)
    np.testing.assert_allclose(float(new.cell[0, 0]), c0, rtol=1e-6)


def test_lstm_torso_sequence_against_numpy():
    torso = networks.lstm_torso(3, 4)
    params = spread(torso.init(jax.random.key(0)), 1, 0.5)
    x = normal(2, (6, 3, 3))
    reset = np.zeros((6, 3), np.float32)
    reset[0, 1:] = reset[2, 1] = reset[4, 2] = 1.0  # env 0 starts from the given carry
    reset = jnp.asarray(reset)
    carry0 = networks.LSTMCarry(normal(3, (3, 4)), normal(4, (3, 4)))
    carry, feats = jax.jit(torso.sequence)(params, carry0, x, reset)
    ref, ref_c, ref_h = np_lstm(params, np.asarray(x), np.asarray(reset), carry0.cell, carry0.hidden)
    np.testing.assert_allclose(feats, ref, **TOL)
    np.testing.assert_allclose(carry.cell, ref_c, **TOL)
    np.testing.assert_allclose(carry.hidden, ref_h, **TOL)
    # and the step loop
    c, step = carry0, jax.jit(torso.step)
    for t in range(6):
        c, f = step(params, c, x[t], reset[t])
        np.testing.assert_allclose(f, ref[t], **TOL)


@pytest.mark.parametrize("unroll", [2, 6])
def test_lstm_unroll_gives_the_same_sequence(unroll):
    """`unroll` changes the loop, not the numbers: 6 steps with resets, against numpy."""
    torso = networks.lstm_torso(3, 4, unroll=unroll)
    params = spread(torso.init(jax.random.key(0)), 1, 0.5)
    x = normal(2, (6, 3, 3))
    reset = jnp.zeros((6, 3)).at[3, 1].set(1.0)
    carry0 = networks.LSTMCarry(normal(3, (3, 4)), normal(4, (3, 4)))
    _, feats = jax.jit(torso.sequence)(params, carry0, x, reset)
    ref, _, _ = np_lstm(params, np.asarray(x), np.asarray(reset), carry0.cell, carry0.hidden)
    np.testing.assert_allclose(feats, ref, **TOL)


def _autodiff_lstm_sequence(w_h, carry, x_proj, reset):
    """The same recurrence as `networks.lstm_sequence`, differentiated by plain autodiff of the scan."""
    return jax.lax.scan(lambda c, xs: networks._lstm_cell(w_h, c, *xs), carry, (x_proj, reset))


@pytest.mark.parametrize("unroll", [1, 3])
def test_lstm_sequence_derivatives_equal_autodiff_of_the_scan(unroll):
    """The hand-written JVP rule against autodiff: values, JVP, VJP (every input, resets included),
    under vmap, and second order (a Hessian-vector product, as TRPO's default Fisher product takes)."""
    t, b, h = 6, 3, 4
    w_h = 0.5 * normal(0, (h, 4 * h))
    carry = networks.LSTMCarry(normal(1, (b, h)), normal(2, (b, h)))
    x_proj = normal(3, (t, b, 4 * h))
    reset = jnp.zeros((t, b), bool).at[0, 1].set(True).at[2, 0].set(True).at[4, 2].set(True)
    primals = (w_h, carry, x_proj)
    tangents = (normal(4, (h, 4 * h)), networks.LSTMCarry(normal(5, (b, h)), normal(6, (b, h))),
                normal(7, (t, b, 4 * h)))
    fast = lambda w, c, x: networks.lstm_sequence(w, c, x, reset, unroll)  # noqa: E731
    slow = lambda w, c, x: _autodiff_lstm_sequence(w, c, x, reset)  # noqa: E731
    assert_tree_close(jax.jit(fast)(*primals), slow(*primals), rtol=1e-6, atol=1e-6)
    assert_tree_close(jax.jvp(fast, primals, tangents), jax.jvp(slow, primals, tangents), rtol=1e-5, atol=1e-6)
    out, vjp_fast = jax.vjp(fast, *primals)
    cotangent = jax.tree.map(lambda a: jnp.cos(jnp.arange(a.size, dtype=a.dtype).reshape(a.shape)), out)
    assert_tree_close(vjp_fast(cotangent), jax.vjp(slow, *primals)[1](cotangent), rtol=1e-5, atol=1e-6)

    def loss(seq):
        return lambda w, c, x: jnp.sum(jnp.sin(seq(w, c, x)[1])) + jnp.sum(seq(w, c, x)[0].cell ** 2)

    grads_fast = jax.vmap(jax.grad(loss(fast), argnums=(0, 1, 2)), in_axes=(0, None, None))(
        jnp.stack([w_h, -w_h]), carry, x_proj)
    for k, w in enumerate((w_h, -w_h)):
        assert_tree_close(jax.tree.map(lambda g: g[k], grads_fast), jax.grad(loss(slow), argnums=(0, 1, 2))(
            w, carry, x_proj), rtol=1e-5, atol=1e-6)
    hvp = lambda seq: jax.jvp(jax.grad(loss(seq)), (w_h, carry, x_proj), tangents)[1]  # noqa: E731
    assert_tree_close(hvp(fast), hvp(slow), rtol=1e-4, atol=1e-5)


def test_make_torso_kinds():
    assert not networks.make_torso("mlp", 3, 7).recurrent
    assert networks.make_torso("mlp", 3, 7).feature_size == 7
    with pytest.raises(ValueError, match="unknown network kind 'gru'"):
        networks.make_torso("gru", 3)


# ---------------------------------------------------------------------------------------------
# Classifiers and value nets.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "continuous"])
def test_mlp_classifier_scores_each_step_alone(discrete):
    clf = networks.make_classifier("mlp", OBS, ACT, discrete, HID)
    params = spread(clf.init(jax.random.key(0)), 1)
    obs, action, reset = inputs(2, discrete)
    seq = jax.jit(clf.sequence)
    out = seq(params, clf.initial_carry(B), obs, action, reset)
    assert out.shape == (T, B) and not clf.recurrent
    for t in range(T):
        one = seq(params, clf.initial_carry(B), obs[t : t + 1], action[t : t + 1], reset[t : t + 1])
        np.testing.assert_allclose(one[0], out[t], **TOL)
    # against numpy: two tanh layers and a linear head on [s, enc(a)]
    enc = np.eye(ACT)[np.asarray(action)] if discrete else np.clip(np.asarray(action, np.float64), -1, 1)
    x = np.concatenate([np.asarray(obs, np.float64), enc], -1)
    tp = params["torso"]
    for layer in ("Dense_0", "Dense_1"):
        x = np.tanh(
            x @ np.asarray(tp[layer]["kernel"], np.float64) + np.asarray(tp[layer]["bias"], np.float64)
        )
    ref = x @ np.asarray(params["head"]["kernel"], np.float64)[:, 0] + float(params["head"]["bias"][0])
    np.testing.assert_allclose(out, ref, **TOL)


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "continuous"])
def test_lstm_classifier_per_step_outputs_against_numpy(discrete):
    clf = networks.make_classifier("lstm", OBS, ACT, discrete, HID)
    params = spread(clf.init(jax.random.key(0)), 1)
    obs, action, reset = inputs(2, discrete)
    out = jax.jit(clf.sequence)(params, clf.initial_carry(B), obs, action, reset)
    assert out.shape == (T, B) and clf.recurrent
    enc = np.eye(ACT)[np.asarray(action)] if discrete else np.clip(np.asarray(action, np.float64), -1, 1)
    x = np.concatenate([np.asarray(obs, np.float64), enc], -1)  # a_t itself, never masked
    feats, _, _ = np_lstm(params["torso"], x, np.asarray(reset))
    ref = feats @ np.asarray(params["head"]["kernel"], np.float64)[:, 0] + float(params["head"]["bias"][0])
    np.testing.assert_allclose(out, ref, **TOL)
    # the output at t depends on earlier pairs of the episode: change a_0 of env 1 (no reset until the end)
    assert not np.any(np.asarray(reset[1:, 1]))
    changed = action.at[0, 1].set((action[0, 1] + 1) % ACT if discrete else -action[0, 1])
    out2 = clf.sequence(params, clf.initial_carry(B), obs, changed, reset)
    assert float(jnp.max(jnp.abs(out2[1:, 1] - out[1:, 1]))) > 1e-4
    np.testing.assert_allclose(out2[:, 0], out[:, 0], **TOL)  # other envs untouched


def test_value_net_against_numpy():
    """Two tanh layers and a linear head, per row, for [T, B, O] and [rows, O] alike."""
    value = networks.make_value(OBS, HID)
    params = spread(value.init(jax.random.key(0)), 1)
    obs = normal(2, (T, B, OBS))
    v = value.apply(params, obs)
    assert v.shape == (T, B)
    np.testing.assert_allclose(value.apply(params, obs.reshape(-1, OBS)), v.reshape(-1), **TOL)
    x = np.asarray(obs, np.float64)
    for layer in ("Dense_0", "Dense_1"):
        tp = params["torso"][layer]
        x = np.tanh(x @ np.asarray(tp["kernel"], np.float64) + np.asarray(tp["bias"], np.float64))
    ref = x @ np.asarray(params["head"]["kernel"], np.float64)[:, 0] + float(params["head"]["bias"][0])
    assert np.ptp(ref) > 0.1
    np.testing.assert_allclose(v, ref, **TOL)


def test_encode_action():
    np.testing.assert_array_equal(
        networks.encode_action(jnp.array([0, 2, 1]), 3, True), [[1, 0, 0], [0, 0, 1], [0, 1, 0]]
    )
    np.testing.assert_array_equal(networks.encode_action(jnp.array([[-3.0, 0.5]]), 2, False), [[-1.0, 0.5]])


@pytest.mark.parametrize("shape, scale", [((100, 100), 1.0), ((100, 400), 1.0), ((100, 2), 0.01), ((7, 3), 2.0)])
def test_orthogonal_matches_flax_initializer(shape, scale):
    key = jax.random.key(5)
    ours = networks.orthogonal(key, shape, scale)
    reference = nn.initializers.orthogonal(scale)(key, shape, jnp.float32)
    np.testing.assert_allclose(ours, reference, atol=1e-5 * scale)
    small = min(shape)
    gram = ours.T @ ours if shape[0] >= shape[1] else ours @ ours.T
    np.testing.assert_allclose(gram, scale**2 * np.eye(small), atol=1e-5 * scale**2)


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "continuous"])
def test_lstm_policy_without_prev_action_reads_the_state_alone(discrete):
    """`prev_action=False`: no action input (w_x [O, 4H]); step and sequence give the same whatever
    a_{t-1} is, and the same as an LSTM over s_t alone; with the input the outputs do move."""
    policy = networks.make_policy("lstm", OBS, ACT, discrete, HID, prev_action=False)
    params = spread(policy.init(jax.random.key(1)), 2)
    assert params["torso"]["w_x"].shape == (OBS, 4 * HID)
    obs, prev_action, reset = inputs(11, discrete)
    other = random_actions(99, discrete, (T, B))
    carry0 = policy.initial_carry(B)
    base = policy.sequence(params, carry0, obs, prev_action, reset)
    assert_tree_close(policy.sequence(params, carry0, obs, other, reset), base, rtol=0, atol=0)
    _, step = policy.step(params, carry0, obs[1], take_t(prev_action, 1), reset[1])
    _, step_other = policy.step(params, carry0, obs[1], take_t(other, 1), reset[1])
    assert_tree_close(step, step_other, rtol=0, atol=0)
    hidden, _, _ = np_lstm(params["torso"], np.asarray(obs), np.asarray(reset))
    head = hidden @ np.asarray(params["head"]["kernel"], np.float64) + np.asarray(params["head"]["bias"])
    np.testing.assert_allclose(base if discrete else base.mean, head, **TOL)
    # the policy with the input, same torso weights for s_t: a_{t-1} changes its outputs
    reading = networks.make_policy("lstm", OBS, ACT, discrete, HID)
    w_x = jnp.concatenate([params["torso"]["w_x"], normal(5, (ACT, 4 * HID))], axis=0)
    full = {**params, "torso": {**params["torso"], "w_x": w_x}}
    moved = tree_max_diff(reading.sequence(full, carry0, obs, prev_action, reset),
                          reading.sequence(full, carry0, obs, other, reset))
    assert moved > 1e-3
