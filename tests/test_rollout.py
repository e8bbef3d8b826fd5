"""Tests of simile_jax.rollout on cartpole: carry resets at episode ends, replay from the stored start
carry, episode bookkeeping against Python loops, evaluation, and state carried across rollouts.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import envs, networks, normalizer, rollout

B, T, HID = 6, 40, 8
TOL = dict(rtol=1e-5, atol=1e-5)


def spread(params, seed, scale=0.7):
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=x.shape), x.dtype), params
    )


class Setup:
    def __init__(self):
        self.env = envs.make("cartpole")
        self.policy = networks.make_policy("lstm", 4, 2, True, HID)
        self.params = spread(self.policy.init(jax.random.key(0)), 1)
        # non-trivial normaliser, so that a replay that forgot to normalise would fail
        obs = np.random.default_rng(2).normal(size=(500, 4)) * [0.5, 0.8, 0.1, 0.7] + [0.1, 0.0, 0.02, -0.1]
        self.stats = normalizer.update_stats(normalizer.init_stats(4), jnp.asarray(obs, jnp.float32))
        env, policy, params, stats = self.env, self.policy, self.params, self.stats
        self.run = jax.jit(lambda s, k: rollout.rollout(env, policy, params, stats, s, k, T))
        self.state0 = rollout.init_rollout_state(self.env, self.policy, jax.random.key(3), B)
        self.state1, self.traj1 = self.run(self.state0, jax.random.key(4))
        self.state2, self.traj2 = self.run(self.state1, jax.random.key(5))
        self.sequence = jax.jit(self.policy.sequence)
        self.step = jax.jit(self.policy.step)


@pytest.fixture(scope="module")
def s():
    return Setup()


def replay(s, carry, traj):
    return s.sequence(s.params, carry, normalizer.normalize(s.stats, traj.obs), traj.prev_action, traj.reset)


def concat(a, b):
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y], axis=0), a, b)


def test_rollout_crosses_episode_boundaries(s):
    traj = s.traj1
    assert traj.obs.shape == (T, B, 4) and traj.action.shape == (T, B) and traj.dist_params.shape == (T, B, 2)
    assert traj.action.dtype == jnp.int32
    done = np.asarray(traj.done)
    assert done.sum() >= 3, "the test needs episodes that end inside the rollout"
    np.testing.assert_array_equal(traj.reset[0], np.ones(B))  # fresh envs
    np.testing.assert_array_equal(traj.reset[1:], done[:-1])  # an episode starts after each done
    np.testing.assert_array_equal(traj.prev_action[0], np.zeros(B))
    np.testing.assert_array_equal(traj.prev_action[1:], traj.action[:-1])
    # obs and final_obs: s_{t+1} is the next obs unless the episode ended (then the env auto-reset)
    same = np.asarray(traj.final_obs[:-1] == traj.obs[1:]).all(-1)
    np.testing.assert_array_equal(same, done[:-1] == 0)
    # an episode ends on the cartpole failure condition
    x, theta = np.asarray(traj.final_obs[..., 0]), np.asarray(traj.final_obs[..., 2])
    failed = (np.abs(x) > 2.4) | (np.abs(theta) > 12 * 2 * np.pi / 360)
    np.testing.assert_array_equal(failed, done > 0)
    np.testing.assert_array_equal(traj.true_reward, np.ones((T, B)))


def test_log_prob_matches_dist_params(s):
    traj = s.traj1
    np.testing.assert_allclose(
        traj.log_prob, s.policy.distribution.log_prob(traj.dist_params, traj.action), **TOL
    )


def test_replay_from_start_carry_reproduces_dist_params(s):
    np.testing.assert_allclose(replay(s, s.state0.carry, s.traj1), s.traj1.dist_params, **TOL)
    # without the resets the replay differs after the first episode end: the reset is what matters
    no_reset = s.traj1._replace(reset=s.traj1.reset.at[1:].set(0.0))
    assert float(jnp.max(jnp.abs(replay(s, s.state0.carry, no_reset) - s.traj1.dist_params))) > 1e-3


def test_dist_params_after_done_equal_a_fresh_carry(s):
    traj = s.traj1
    fresh = s.policy.initial_carry(B)
    garbage_prev = (traj.prev_action + 1) % 2  # ignored at a reset
    count = 0
    for t in range(1, T):
        if not np.any(np.asarray(traj.done[t - 1])):
            continue
        _, d = s.step(
            s.params, fresh, normalizer.normalize(s.stats, traj.obs[t]), garbage_prev[t], jnp.ones(B)
        )
        for b in np.flatnonzero(np.asarray(traj.done[t - 1])):
            np.testing.assert_allclose(d[b], traj.dist_params[t, b], **TOL)
            count += 1
    assert count >= 3


def test_mean_completed_return_equals_python_loop(s):
    traj = jax.device_get(s.traj1)
    returns, lengths = [], []
    for b in range(B):
        acc, n = 0.0, 0
        for t in range(T):
            acc += float(traj.true_reward[t, b])
            n += 1
            if traj.done[t, b]:
                returns.append(acc)
                lengths.append(n)
                np.testing.assert_allclose(traj.completed_return[t, b], acc)
                assert int(traj.completed_length[t, b]) == n
                acc, n = 0.0, 0
            else:
                assert traj.completed_return[t, b] == 0 and traj.completed_length[t, b] == 0
    mean, count = rollout.mean_completed_return(s.traj1)
    assert int(count) == len(returns)
    np.testing.assert_allclose(float(mean), np.mean(returns), rtol=1e-6)


def test_mean_completed_return_nan_without_episode_ends(s):
    short = jax.tree.map(lambda x: x[:3], s.traj1)  # no cartpole episode ends within 3 steps
    assert float(jnp.sum(short.done)) == 0
    mean, count = rollout.mean_completed_return(short)
    assert np.isnan(float(mean)) and float(count) == 0


def test_state_persists_across_rollouts(s):
    t1, t2 = s.traj1, s.traj2
    np.testing.assert_array_equal(t2.obs[0], s.state1.env_state.obs)
    # the second rollout starts where the first ended
    last_next_obs = jnp.where(t1.done[-1][:, None] > 0, t2.obs[0], t1.final_obs[-1])
    np.testing.assert_array_equal(t2.obs[0], last_next_obs)
    np.testing.assert_array_equal(t2.prev_action[0], t1.action[-1])
    np.testing.assert_array_equal(t2.reset[0], t1.done[-1])
    np.testing.assert_array_equal(s.state1.prev_action, t1.action[-1])
    # the carry flows on: replaying both rollouts from the first start carry reproduces the second
    both = concat(t1, t2)
    np.testing.assert_allclose(replay(s, s.state0.carry, both), both.dist_params, **TOL)
    np.testing.assert_allclose(replay(s, s.state1.carry, t2), t2.dist_params, **TOL)
    # episode lengths count across the two rollouts (episodes that span the boundary)
    done = np.asarray(both.done)
    for b in range(B):
        n = 0
        for t in range(2 * T):
            n += 1
            if done[t, b]:
                assert int(both.completed_length[t, b]) == n
                np.testing.assert_allclose(both.completed_return[t, b], n)  # reward 1 per step
                n = 0
    spanning = [b for b in range(B) if done[:T, b].any() and done[T:, b].any()]
    assert spanning, "need an env whose episode spans the two rollouts"


def test_second_rollout_does_not_recompile(s):
    assert s.run._cache_size() == 1


def test_deterministic_rollout_takes_the_mode(s):
    env, policy, params, stats = s.env, s.policy, s.params, s.stats
    _, traj = jax.jit(
        lambda st, k: rollout.rollout(env, policy, params, stats, st, k, 10, deterministic=True)
    )(s.state0, jax.random.key(7))
    np.testing.assert_array_equal(traj.action, jnp.argmax(traj.dist_params, -1))


def test_evaluate_returns_first_episode_per_env(s):
    env, policy, params, stats = s.env, s.policy, s.params, s.stats
    n = 5
    key = jax.random.key(11)
    returns = jax.jit(lambda k: rollout.evaluate(env, policy, params, stats, k, n))(key)
    assert returns.shape == (n,)
    # the same rollout by hand (evaluate's key split), first episode read by a Python loop
    key_reset, key_run = jax.random.split(key)
    state = rollout.init_rollout_state(env, policy, key_reset, n)
    _, traj = jax.jit(lambda st, k: rollout.rollout(env, policy, params, stats, st, k, env.episode_length))(
        state, key_run
    )
    traj = jax.device_get(traj)
    for b in range(n):
        total = 0.0
        for t in range(env.episode_length):
            total += float(traj.true_reward[t, b])
            if traj.done[t, b]:
                break
        assert float(returns[b]) == total
    assert len(set(np.asarray(returns).tolist())) > 1  # different envs, different episodes


def controller_mlp():
    """An MLP policy (hidden 2) with hand-set weights.

    logits = 5 * [-1, 1] * tanh(5 tanh(10 (theta + 0.5 theta'))): its mode is the controller.
    """
    policy = networks.make_policy("mlp", 4, 2, True, 2)
    params = policy.init(jax.random.key(0))
    params = jax.tree.map(jnp.zeros_like, params)
    params["torso"]["Dense_0"]["kernel"] = jnp.array([[0, 0], [0, 0], [10.0, 0], [5.0, 0]])
    params["torso"]["Dense_1"]["kernel"] = jnp.array([[5.0, 0], [0, 0]])
    params["head"]["kernel"] = jnp.array([[-5.0, 5.0], [0, 0]])
    return policy, params


def test_evaluate_caps_at_the_time_limit():
    """A good controller (mode of a hand-set MLP) lasts the 200 steps: every return is exactly 200."""
    env = envs.make("cartpole")
    policy, params = controller_mlp()
    stats = normalizer.init_stats(4)
    returns = jax.jit(lambda k: rollout.evaluate(env, policy, params, stats, k, 8, deterministic=True))(
        jax.random.key(0)
    )
    np.testing.assert_array_equal(returns, np.full(8, 200.0))
    # and with a shorter time limit, the cap follows the env
    short = envs.make("cartpole", episode_length=30)
    returns = jax.jit(lambda k: rollout.evaluate(short, policy, params, stats, k, 4, deterministic=True))(
        jax.random.key(0)
    )
    np.testing.assert_array_equal(returns, np.full(4, 30.0))


def test_zero_action_and_init_state():
    env = envs.make("cartpole")
    np.testing.assert_array_equal(rollout.zero_action(env, 3), np.zeros(3, np.int32))
    assert rollout.zero_action(env, 3).dtype == jnp.int32
    policy = networks.make_policy("mlp", 4, 2, True, 4)
    state = rollout.init_rollout_state(env, policy, jax.random.key(0), 3)
    np.testing.assert_array_equal(state.reset, np.ones(3))
    assert state.env_state.obs.shape == (3, 4) and state.carry.shape == (3, 0)
