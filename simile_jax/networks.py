"""Networks as pure `(init, apply)` pairs over plain parameter pytrees.

Everything here is time-major: sequences are `[T, B, ...]`, single steps `[B, ...]`.

Two torsos share one interface, so that a policy or a classifier is "feed-forward" or
"recurrent" by a switch and nothing else:

- `mlp`: the GAIL paper's two hidden layers of 100 tanh units; its carry is an empty `[B, 0]`
  array, so feed-forward and recurrent models flow through the same scans.
- `lstm`: a vanilla LSTM (Greff et al. 2017, gates i, f, g, o; forget bias 1). `sequence` projects
  the inputs of all T steps in one matrix product outside the scan and keeps only the recurrent
  product `h @ W_h` inside it.

`reset[t] = 1` marks step t as the first step of an episode: the carry is zeroed before step t
is processed. SIMILE's policy (docs/simile.md) feeds the LSTM `[s_t, a_{t-1}]`, with a zero action
where an episode starts; the MLP policy sees `s_t` alone.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple, get_args

import flax.linen as nn
import jax
import jax.numpy as jnp

from simile_jax import distributions, switches

Params = Any
Carry = Any

TORSOS = get_args(switches.Torso)  # ("mlp", "lstm")


class LSTMCarry(NamedTuple):
    """LSTM state, each `[B, H]`."""

    cell: jax.Array
    hidden: jax.Array


class Torso(NamedTuple):
    """A feature extractor over a sequence of inputs `x [T, B, I]` with episode resets."""

    init: Callable[[jax.Array], Params]  # key -> params
    initial_carry: Callable[[int], Carry]  # batch size -> carry with leading [B]
    step: Callable[..., tuple[Carry, jax.Array]]  # (params, carry, x [B, I], reset [B]) -> (carry, feat [B, F])
    sequence: Callable[..., tuple[Carry, jax.Array]]  # (params, carry, x [T,B,I], reset [T,B]) -> (carry, feat)
    feature_size: int
    recurrent: bool


class _MLP(nn.Module):
    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = jnp.tanh(nn.Dense(width)(x))
        return x


def mlp_torso(input_size: int, hidden: tuple[int, ...] = (100, 100)) -> Torso:
    """Feed-forward torso: `len(hidden)` tanh layers. Its carry is an empty `[B, 0]` array."""
    module = _MLP(tuple(hidden))

    def init(key):
        return module.init(key, jnp.zeros((1, input_size)))["params"]

    def initial_carry(batch_size):
        return jnp.zeros((batch_size, 0), jnp.float32)

    def step(params, carry, x, reset):
        del reset
        return carry, module.apply({"params": params}, x)

    def sequence(params, carry, x, reset):
        del reset
        return carry, module.apply({"params": params}, x)

    return Torso(init, initial_carry, step, sequence, hidden[-1], False)


def _lstm_step(w_h, carry: LSTMCarry, x_proj_t, keep_t):
    """One LSTM step: `x_proj_t [B, 4H]` (input projection with bias), `keep_t [B, 1]` (0 where the
    carry is reset) -> `(carry, h_t, saved)`, where `saved` holds what the JVP rule's tangent step
    reads: the gates i, f, g, o, the reset carry `(c_{t-1}, h_{t-1})` and `tanh(c_t)`."""
    cell_prev, hidden_prev = carry.cell * keep_t, carry.hidden * keep_t
    gi, gf, gg, go = jnp.split(x_proj_t + hidden_prev @ w_h, 4, axis=-1)
    i, f, g, o = jax.nn.sigmoid(gi), jax.nn.sigmoid(gf), jnp.tanh(gg), jax.nn.sigmoid(go)
    cell = f * cell_prev + i * g
    tanh_cell = jnp.tanh(cell)
    hidden = o * tanh_cell
    return LSTMCarry(cell, hidden), hidden, (i, f, g, o, cell_prev, hidden_prev, tanh_cell)


def _lstm_cell(w_h, carry: LSTMCarry, x_proj_t, reset_t):
    """One LSTM step: `x_proj_t [B, 4H]` (input projection with bias), `reset_t [B]` -> (carry, h_t)."""
    carry, hidden, _ = _lstm_step(w_h, carry, x_proj_t, (1.0 - reset_t.astype(x_proj_t.dtype))[:, None])
    return carry, hidden


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def lstm_sequence(w_h, carry: LSTMCarry, x_proj, reset, unroll: int = 1):
    """The LSTM recurrence over T steps: `w_h [H, 4H]`, `carry` of `[B, H]`, `x_proj [T, B, 4H]` (the
    inputs' projection with bias), `reset [T, B]` -> `(final carry, hidden states [T, B, H])`.

    Differentiated by a hand-written JVP rule (numerically the same as autodiff of the scan, to
    rounding) that keeps one matrix product per step in its loops. Autodiff of the plain scan puts two
    in each: the tangent loop computes `h_{t-1} @ dW_h` at every step, and its transpose (every
    gradient and every Gauss-Newton Fisher product of TRPO) accumulates `h_{t-1}^T dgates_t` into
    `dW_h` at every step. Here the `dW_h` term is one product over all T steps outside the loop, and
    so is its transpose; only the truly recurrent `dh_{t-1} @ W_h` stays inside.
    """
    return jax.lax.scan(lambda c, xs: _lstm_cell(w_h, c, *xs), carry, (x_proj, reset), unroll=unroll)


@lstm_sequence.defjvp
def _lstm_sequence_jvp(unroll, primals, tangents):
    w_h, carry, x_proj, reset = primals
    dw_h, dcarry, dx_proj, _ = tangents  # reset is data: its tangent (float0) is ignored
    keep = (1.0 - reset.astype(x_proj.dtype))[..., None]  # [T, B, 1]

    def forward(c, xs):  # the primal step, keeping what the tangent step needs
        c, hidden, saved = _lstm_step(w_h, c, *xs)
        return c, (hidden, saved)

    carry_out, (hidden, saved) = jax.lax.scan(forward, carry, (x_proj, keep), unroll=unroll)
    i, f, g, o, cell_prev, hidden_prev, tanh_cell = saved
    # every step's tangent input that does not depend on the tangent carry, in one product
    d_inputs = dx_proj + jnp.einsum("tbh,hk->tbk", hidden_prev, dw_h)

    def tangent(dc, xs):  # linear in (dc, d_inputs_t)
        d_inputs_t, keep_t, i, f, g, o, cell_prev, tanh_cell = xs
        dcell_prev, dhidden_prev = dc.cell * keep_t, dc.hidden * keep_t
        dgi, dgf, dgg, dgo = jnp.split(d_inputs_t + dhidden_prev @ w_h, 4, axis=-1)
        dcell = (f * (1 - f) * dgf) * cell_prev + f * dcell_prev + (i * (1 - i) * dgi) * g + i * (1 - g * g) * dgg
        dhidden = (o * (1 - o) * dgo) * tanh_cell + o * (1 - tanh_cell * tanh_cell) * dcell
        return LSTMCarry(dcell, dhidden), dhidden

    dcarry_out, dhidden = jax.lax.scan(tangent, dcarry, (d_inputs, keep, i, f, g, o, cell_prev, tanh_cell),
                                       unroll=unroll)
    return (carry_out, hidden), (dcarry_out, dhidden)


def lstm_torso(input_size: int, hidden_size: int = 100, unroll: int = 1) -> Torso:
    """Vanilla LSTM torso with `hidden_size` units; features are the hidden state `h_t`.

    `unroll`: steps per iteration of the `lax.scan` in `sequence` (the same numbers, a different
    loop: fewer loop iterations cost less on a GPU, more code costs compile time)."""
    h = hidden_size

    def init(key):
        key_x, key_h = jax.random.split(key)
        bias = jnp.zeros((4 * h,), jnp.float32).at[h : 2 * h].set(1.0)  # forget gate
        return {
            "w_x": nn.initializers.lecun_normal()(key_x, (input_size, 4 * h), jnp.float32),
            "w_h": orthogonal(key_h, (h, 4 * h)),
            "bias": bias,
        }

    def initial_carry(batch_size):
        zeros = jnp.zeros((batch_size, h), jnp.float32)
        return LSTMCarry(zeros, zeros)

    def step(params, carry, x, reset):
        return _lstm_cell(params["w_h"], carry, x @ params["w_x"] + params["bias"], reset)

    def sequence(params, carry, x, reset):
        x_proj = x @ params["w_x"] + params["bias"]  # [T, B, 4H], all steps at once
        return lstm_sequence(params["w_h"], carry, x_proj, reset, unroll)

    return Torso(init, initial_carry, step, sequence, h, True)


def make_torso(kind: str, input_size: int, hidden_size: int = 100, unroll: int = 1) -> Torso:
    """`kind="mlp"`: two tanh layers of `hidden_size`; `kind="lstm"`: an LSTM of `hidden_size`
    (`unroll`: see `lstm_torso`; the MLP ignores it)."""
    if kind == "mlp":
        return mlp_torso(input_size, (hidden_size, hidden_size))
    if kind == "lstm":
        return lstm_torso(input_size, hidden_size, unroll)
    raise ValueError(f"unknown network kind {kind!r}; expected one of {TORSOS}")


def check_inputs(where: str, obs, action, reset, carry, obs_size: int, action_size: int, discrete: bool,
                 time_major: bool) -> None:
    """ValueError (at trace time, so free under `jit`) unless `obs` is `[T, B, O]` (`time_major`) or
    `[B, O]`, `action` `[T, B]` / `[B]` of integers (discrete) or with a trailing `[A]`, `reset` the
    leading shape, and every `carry` leaf `[B, ...]`. `action=None` skips the action."""
    lead = "[T, B]" if time_major else "[B]"
    shape = jnp.shape(obs)
    if len(shape) != (3 if time_major else 2) or shape[-1] != obs_size:
        raise ValueError(f"{where}: obs must be {lead[:-1]}, {obs_size}] (observation_size {obs_size}), got shape "
                         f"{list(shape)}")
    batch = shape[:-1]
    if action is not None:
        want = batch if discrete else batch + (action_size,)
        if tuple(jnp.shape(action)) != want:
            raise ValueError(f"{where}: {'discrete' if discrete else 'continuous'} actions must be "
                             f"{list(want)} (obs {list(shape)}), got shape {list(jnp.shape(action))}")
        if discrete and not jnp.issubdtype(jnp.result_type(action), jnp.integer):
            raise ValueError(f"{where}: discrete actions must be integers in [0, {action_size}), got dtype "
                             f"{jnp.result_type(action)}")
    if tuple(jnp.shape(reset)) != batch:
        raise ValueError(f"{where}: reset must be {list(batch)} (obs {list(shape)}), got shape "
                         f"{list(jnp.shape(reset))}")
    for leaf in jax.tree.leaves(carry):
        if jnp.shape(leaf)[:1] != batch[-1:]:
            raise ValueError(f"{where}: the carry must have the obs' batch of {batch[-1]} (initial_carry(B)), got "
                             f"a leaf of shape {list(jnp.shape(leaf))}")


def encode_action(action: jax.Array, action_size: int, discrete: bool) -> jax.Array:
    """Action as network input: one-hot `[..., A]` when discrete, clipped to [-1, 1] when continuous."""
    if discrete:
        return jax.nn.one_hot(action, action_size, dtype=jnp.float32)
    return jnp.clip(action, -1.0, 1.0).astype(jnp.float32)


def orthogonal(key: jax.Array, shape: tuple[int, int], scale: float = 1.0) -> jax.Array:
    """A random `[rows, cols]` matrix with orthonormal columns (or rows, if rows < cols), times `scale`.

    The same matrix as `jax.nn.initializers.orthogonal(scale)(key, shape)`, up to rounding, but
    built by Gram-Schmidt (applied twice, for float32 accuracy) in plain jnp rather than by
    LAPACK's QR. Under `vmap` over seeds on the CPU, jaxlib 0.10's batched QR kernel fans its
    batch out into the thread pool it already runs on and, with 2 cores, can deadlock with every
    worker waiting (seen: tests/test_docs.py hung in CI). This keeps `init` free of custom calls.
    """
    rows, cols = shape
    tall = (rows, cols) if rows >= cols else (cols, rows)
    a = jax.random.normal(key, tall, jnp.float32)

    def add_column(j, q):
        v = a[:, j]
        for _ in range(2):  # unfilled columns of q are zero, so they project out nothing
            v = v - q @ (q.T @ v)
        return q.at[:, j].set(v / jnp.linalg.norm(v))

    q = jax.lax.fori_loop(0, tall[1], add_column, jnp.zeros(tall, jnp.float32))
    return scale * (q if rows >= cols else q.T)


def _dense_init(key, fan_in, fan_out, scale):
    return {
        "kernel": orthogonal(key, (fan_in, fan_out), scale),
        "bias": jnp.zeros((fan_out,), jnp.float32),
    }


def _dense(p, x):
    return x @ p["kernel"] + p["bias"]


class Policy(NamedTuple):
    """A stochastic policy `pi(a_t | s_t, history)`.

    `step(params, carry, obs [B, O], prev_action [B, ...], reset [B]) -> (carry, dist_params [B, ...])`
    `sequence(params, carry0, obs [T, B, O], prev_action [T, B, ...], reset [T, B]) -> dist_params [T, B, ...]`
    replays a whole rollout from its start carry (TRPO's surrogate and KL for the LSTM).
    `prev_action` is a_{t-1}; it is zeroed where `reset` is set, so callers may pass anything there.
    """

    init: Callable[[jax.Array], Params]
    initial_carry: Callable[[int], Carry]
    step: Callable[..., tuple[Carry, Any]]
    sequence: Callable[..., Any]
    distribution: distributions.Distribution
    recurrent: bool


def make_policy(kind: str, obs_size: int, action_size: int, discrete: bool, hidden_size: int = 100,
                unroll: int = 1, prev_action: bool = True) -> Policy:
    """The paper's policies: `kind="mlp"` (sees `s_t`) or `kind="lstm"` (SIMILE, sees `[s_t, a_{t-1}]`;
    with `prev_action=False` it sees `s_t` alone: no action input, its `w_x` `[O, 4H]` instead of
    `[O + A, 4H]`, and `step` and `sequence` take a `prev_action` that they check and ignore).

    Heads: categorical logits `[..., A]` when `discrete`, else a diagonal Gaussian with a
    state-independent log-std (initialised at 0).
    """
    recurrent = kind == "lstm"
    reads_action = recurrent and prev_action
    input_size = obs_size + (action_size if reads_action else 0)
    torso = make_torso(kind, input_size, hidden_size, unroll)
    dist = distributions.for_action_space(discrete)

    def init(key):
        key_torso, key_head = jax.random.split(key)
        params = {"torso": torso.init(key_torso), "head": _dense_init(key_head, torso.feature_size, action_size, 0.01)}
        if not discrete:
            params["log_std"] = jnp.zeros((action_size,), jnp.float32)
        return params

    def _inputs(obs, prev_action, reset):
        if not reads_action:
            return obs
        keep = (1.0 - reset.astype(jnp.float32))[..., None]
        return jnp.concatenate([obs, encode_action(prev_action, action_size, discrete) * keep], axis=-1)

    def _head(params, feat):
        out = _dense(params["head"], feat)
        if discrete:
            return out
        return distributions.GaussianParams(out, jnp.broadcast_to(params["log_std"], out.shape))

    def step(params, carry, obs, prev_action, reset):
        check_inputs("Policy.step", obs, prev_action if recurrent else None, reset, carry, obs_size, action_size,
                     discrete, time_major=False)
        carry, feat = torso.step(params["torso"], carry, _inputs(obs, prev_action, reset), reset)
        return carry, _head(params, feat)

    def sequence(params, carry, obs, prev_action, reset):
        check_inputs("Policy.sequence", obs, prev_action if recurrent else None, reset, carry, obs_size,
                     action_size, discrete, time_major=True)
        _, feat = torso.sequence(params["torso"], carry, _inputs(obs, prev_action, reset), reset)
        return _head(params, feat)

    return Policy(init, torso.initial_carry, step, sequence, dist, recurrent)


class ValueNet(NamedTuple):
    """State value `V(s)`: `apply(params, obs [..., O]) -> [...]`."""

    init: Callable[[jax.Array], Params]
    apply: Callable[[Params, jax.Array], jax.Array]


def make_value(obs_size: int, hidden_size: int = 100) -> ValueNet:
    """A value network of two tanh layers of `hidden_size` units."""
    torso = mlp_torso(obs_size, (hidden_size, hidden_size))

    def init(key):
        key_torso, key_head = jax.random.split(key)
        return {"torso": torso.init(key_torso), "head": _dense_init(key_head, hidden_size, 1, 1.0)}

    def apply(params, obs):
        _, feat = torso.sequence(params["torso"], None, obs, None)
        return _dense(params["head"], feat)[..., 0]

    return ValueNet(init, apply)


class Classifier(NamedTuple):
    """A per-step score over state-action sequences: the GAIL discriminator or the IRL reward net.

    `sequence(params, carry0, obs [T, B, O], action [T, B, ...], reset [T, B]) -> out [T, B]`
    gives one output per step (a logit, or an unbounded reward before its bound). The `mlp`
    kind scores each `(s_t, a_t)` alone; the `lstm` kind (SIMILE's recurrent classifier) scores
    `(s_t, a_t)` given the pairs before it in the episode.
    """

    init: Callable[[jax.Array], Params]
    initial_carry: Callable[[int], Carry]
    sequence: Callable[..., jax.Array]
    recurrent: bool


def make_classifier(kind: str, obs_size: int, action_size: int, discrete: bool, hidden_size: int = 100,
                    unroll: int = 1) -> Classifier:
    """A classifier over `(s, a)` pairs with an `mlp` or `lstm` torso and a scalar head (`unroll`:
    see `lstm_torso`)."""
    torso = make_torso(kind, obs_size + action_size, hidden_size, unroll)

    def init(key):
        key_torso, key_head = jax.random.split(key)
        return {"torso": torso.init(key_torso), "head": _dense_init(key_head, torso.feature_size, 1, 1.0)}

    def sequence(params, carry, obs, action, reset):
        check_inputs("Classifier.sequence", obs, action, reset, carry, obs_size, action_size, discrete,
                     time_major=True)
        x = jnp.concatenate([obs, encode_action(action, action_size, discrete)], axis=-1)
        _, feat = torso.sequence(params["torso"], carry, x, reset)
        return _dense(params["head"], feat)[..., 0]

    return Classifier(init, torso.initial_carry, sequence, torso.recurrent)
