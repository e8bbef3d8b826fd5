"""Classic control envs: step-for-step agreement with gymnasium 1.4, wrappers, jit/vmap behaviour."""

import subprocess
import sys

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import envs
from simile_jax.envs import base

GYM_IDS = {"cartpole": "CartPole-v1", "acrobot": "Acrobot-v1", "mountaincar": "MountainCar-v0"}


# Hand-made policies on gymnasium's observation that reach both outcomes (termination and the
# 200-step limit) within a handful of episodes; mixed with uniformly random actions.
def _policy(name, obs, rng, eps):
    n = {"cartpole": 2, "acrobot": 3, "mountaincar": 3}[name]
    if rng.random() < eps:
        return int(rng.integers(n))
    if name == "cartpole":  # balances for 200 steps
        return int(obs[2] + 0.5 * obs[3] + 0.02 * obs[0] + 0.1 * obs[1] > 0)
    if name == "acrobot":  # pumps energy, swings up in ~100 steps
        return 2 if obs[5] > 0 else 0
    return 2 if obs[1] >= 0 else 0  # mountaincar: pushes along the velocity, reaches the flag


def _gym(name, episode_length=200, **attrs):
    env = gymnasium.make(GYM_IDS[name], max_episode_steps=episode_length)
    for k, v in attrs.items():
        setattr(env.unwrapped, k, v)
    return env


def _episode(name, env, step, gym_env, seed, eps, max_steps, rtol, atol):
    """Plays one episode in both envs from gymnasium's reset state; returns (length, terminated)."""
    rng = np.random.default_rng(seed)
    obs_gym, _ = gym_env.reset(seed=seed)
    state = env.from_physics(np.asarray(gym_env.unwrapped.state, dtype=np.float64))
    np.testing.assert_allclose(np.asarray(state.obs), obs_gym, rtol=rtol, atol=atol)
    for t in range(1, max_steps + 1):
        action = _policy(name, obs_gym, rng, eps)
        obs_gym, reward, terminated, truncated, _ = gym_env.step(action)
        state = step(state, jnp.int32(action))
        where = f"{name} seed {seed} step {t}"
        np.testing.assert_allclose(np.asarray(state.final_obs), obs_gym, rtol=rtol, atol=atol, err_msg=where)
        assert float(state.reward) == reward, where
        assert bool(state.done) == (terminated or truncated), where
        assert bool(state.truncation) == (truncated and not terminated), where
        if terminated or truncated:
            assert int(state.last_length) == t, where
            return t, terminated
    return max_steps, False


@pytest.mark.parametrize("name", envs.CLASSIC_NAMES)
def test_whole_episodes_match_gymnasium_float64(name):
    with jax.enable_x64(True):
        env = envs.make(name)
        step = jax.jit(env.step)
        gym_env = _gym(name)
        outcomes = set()
        for seed in range(16):
            eps = (0.1, 0.5, 1.0)[seed % 3]
            length, terminated = _episode(name, env, step, gym_env, seed, eps, 10_000, 1e-5, 1e-7)
            assert length <= 200
            outcomes.add("terminated" if terminated else "truncated")
            assert terminated or length == 200
        assert outcomes == {"terminated", "truncated"}, outcomes
        assert env.reset(jax.random.PRNGKey(0)).obs.dtype == jnp.float64
    assert env.reset(jax.random.PRNGKey(0)).obs.dtype == jnp.float32  # x64 did not leak


@pytest.mark.parametrize("name", envs.CLASSIC_NAMES)
def test_first_50_steps_match_gymnasium_float32(name):
    env = envs.make(name)
    step = jax.jit(env.step)
    gym_env = _gym(name)
    for seed in range(8):
        _episode(name, env, step, gym_env, 100 + seed, (0.1, 1.0)[seed % 2], 50, 1e-4, 1e-5)


def _random_physics(name, rng, n):
    """Physics states over wide ranges, to reach wrapping, velocity bounds, the wall, thresholds."""
    if name == "cartpole":
        return rng.uniform([-2.5, -3, -0.25, -4], [2.5, 3, 0.25, 4], (n, 4))
    if name == "acrobot":
        high = np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi])
        return rng.uniform(-high, high, (n, 4))
    return rng.uniform([-1.2, -0.07], [0.6, 0.07], (n, 2))


@pytest.mark.parametrize("name", envs.CLASSIC_NAMES)
def test_single_steps_from_random_states_match_gymnasium_float64(name):
    rng = np.random.default_rng(0)
    n = 400
    physics = _random_physics(name, rng, n)
    if name == "mountaincar":  # at the left wall moving left, and at the goal
        physics[:50] = np.stack([np.full(50, -1.19), rng.uniform(-0.07, 0, 50)], 1)
        physics[50:100] = np.stack([rng.uniform(0.45, 0.55, 50), rng.uniform(-0.01, 0.07, 50)], 1)
    actions = rng.integers(0, 2 if name == "cartpole" else 3, n)
    with jax.enable_x64(True):
        env = envs.make(name)
        out = jax.jit(jax.vmap(lambda p, a: env.step(env.from_physics(p), a)))(physics, actions)
        out = jax.device_get(out)
    gym_env = _gym(name).unwrapped
    gym_env.reset(seed=0)
    dones = 0
    for i in range(n):
        gym_env.state = physics[i].copy()
        gym_env.steps_beyond_terminated = None  # CartPole pays 0 for steps after a termination
        obs, reward, terminated, _, _ = gym_env.step(int(actions[i]))
        np.testing.assert_allclose(out.final_obs[i], obs, rtol=1e-5, atol=1e-7, err_msg=f"{i}")
        if not terminated:
            ref = np.asarray(gym_env.state, np.float64)
            np.testing.assert_allclose(out.core[i], ref, rtol=1e-12, atol=1e-12)
        assert out.reward[i] == reward and bool(out.done[i]) == terminated, i
        dones += terminated
    assert 0 < dones < n


@pytest.mark.parametrize(
    "name, ours, theirs",
    [
        ("cartpole", {"masspole": 0.2, "length": 0.7}, {"masspole": 0.2, "length": 0.7,
                                                        "total_mass": 1.2, "polemass_length": 0.2 * 0.7}),
        ("acrobot", {"link_mass_2": 2.0, "link_moi": 1.5}, {"LINK_MASS_2": 2.0, "LINK_MOI": 1.5}),
        ("mountaincar", {"force": 0.0015, "gravity": 0.003}, {"force": 0.0015, "gravity": 0.003}),
    ],
)
def test_physical_overrides_match_gymnasium(name, ours, theirs):
    with jax.enable_x64(True):
        env = envs.make(name, **ours)
        step = jax.jit(env.step)
        gym_env = _gym(name, **theirs)
        for seed in range(4):
            _episode(name, env, step, gym_env, seed, 0.3, 10_000, 1e-5, 1e-7)


def test_acrobot_second_link_mass_matches_gymnasium_and_changes_the_dynamics():
    """The paper's shifted Acrobot (LINK_MASS_2 = 2): one step from 200 random states against gymnasium.

    (Whole episodes of this chaotic system drift apart by rounding after ~200 steps; one step agrees
    to 1e-12.)
    """
    rng = np.random.default_rng(0)
    n = 200
    physics = _random_physics("acrobot", rng, n)
    actions = rng.integers(0, 3, n)

    def step(env):  # the physics reached (the fresh episode's where the step terminated) and done
        out = jax.jit(jax.vmap(lambda p, a: env.step(env.from_physics(p), a)))(physics, actions)
        return np.asarray(out.core), np.asarray(out.done) > 0

    with jax.enable_x64(True):
        (default, _), (heavy, done) = step(envs.make("acrobot")), step(envs.make("acrobot", link_mass_2=2.0))
        heavy_po, done_po = step(envs.make("acrobot-po", link_mass_2=2.0))
    gym_env = _gym("acrobot", LINK_MASS_2=2.0).unwrapped
    gym_env.reset(seed=0)
    for i in range(n):
        gym_env.state = physics[i].copy()
        _, _, terminated, _, _ = gym_env.step(int(actions[i]))
        assert done[i] == terminated, i
        if not terminated:
            np.testing.assert_allclose(heavy[i], np.asarray(gym_env.state), rtol=1e-12, atol=1e-12, err_msg=f"{i}")
    changed = np.abs(default - heavy).max(axis=1)[~done] > 1e-3
    assert changed.mean() > 0.95, changed.mean()
    np.testing.assert_array_equal(heavy_po, heavy)
    np.testing.assert_array_equal(done_po, done)


def test_sutton_barto_reward_and_episode_length_override():
    with jax.enable_x64(True):
        env = envs.make("cartpole", sutton_barto_reward=True, episode_length=60)
        assert env.episode_length == 60
        step = jax.jit(env.step)
        gym_env = gymnasium.make("CartPole-v1", sutton_barto_reward=True, max_episode_steps=60)
        lengths = {_episode("cartpole", env, step, gym_env, s, (0.0, 1.0)[s % 2], 10_000, 1e-5, 1e-7)[0]
                   for s in range(4)}
    assert 60 in lengths and min(lengths) < 60


def test_auto_reset_and_episode_tracking_against_python_loop():
    env = envs.make("cartpole", episode_length=25)
    n_env, n_step = 6, 120
    key_reset, key_act = jax.random.split(jax.random.PRNGKey(3))
    actions = jax.random.randint(key_act, (n_step, n_env), 0, 2)

    def rollout(state, actions_t):
        def body(s, a):
            s2 = jax.vmap(env.step)(s, a)
            return s2, (s, s2)

        return jax.lax.scan(body, state, actions_t)

    state0 = jax.vmap(env.reset)(jax.random.split(key_reset, n_env))
    final, (prev, traj) = jax.device_get(jax.jit(rollout)(state0, actions))

    # the same steps one by one through a jitted unbatched step agree with the scanned rollout
    step = jax.jit(env.step)
    s = jax.tree.map(lambda x: x[2], state0)
    for t in range(n_step):
        s = step(s, actions[t, 2])
    np.testing.assert_allclose(np.asarray(s.obs), final.obs[2], rtol=1e-6, atol=1e-6)

    task_reset = jax.jit(env.task.reset)
    task_step = jax.jit(env.task.step)
    n_done = n_trunc = 0
    for i in range(n_env):
        ret, length, last_ret, last_len = 0.0, 0, 0.0, 0
        for t in range(n_step):
            p = jax.tree.map(lambda x: x[t, i], prev)
            q = jax.tree.map(lambda x: x[t, i], traj)
            _, obs_reached, reward, terminated = task_step(p.core, actions[t, i])
            np.testing.assert_allclose(q.final_obs, obs_reached, rtol=1e-6)
            ret += float(reward)
            length += 1
            assert q.reward == reward
            assert bool(q.done) == (bool(terminated) or length == 25)
            assert bool(q.truncation) == (length == 25 and not bool(terminated))
            if q.done:
                last_ret, last_len, ret, length = ret, length, 0.0, 0
                _, key_r = jax.random.split(p.key)
                np.testing.assert_array_equal(q.obs, task_reset(key_r)[1])  # fresh reset obs
                assert not np.allclose(q.obs, q.final_obs)
                n_done += 1
                n_trunc += int(q.truncation)
            else:
                np.testing.assert_array_equal(q.obs, q.final_obs)
            assert q.step_count == length and q.episode_return == pytest.approx(ret)
            assert q.last_return == pytest.approx(last_ret) and q.last_length == last_len
    assert n_done > n_trunc > 0  # both terminations and time limits were seen


@pytest.mark.parametrize("name", envs.CLASSIC_NAMES)
def test_jit_vmap_reset_step_no_nan_and_no_retrace(name):
    env = envs.make(name)
    traces = []

    def step(state, action):
        traces.append(1)
        return env.step(state, action)

    reset = jax.jit(jax.vmap(env.reset))
    vstep = jax.jit(jax.vmap(step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 64))
    assert state.obs.shape == (64, env.observation_size) and state.obs.dtype == jnp.float32
    assert state.step_count.dtype == jnp.int32 and state.reward.dtype == jnp.float32
    actions = np.random.default_rng(1).integers(0, env.action_size, (250, 64)).astype(np.int32)
    for a in actions:
        state = vstep(state, a)
    assert len(traces) == 1
    for leaf in jax.tree.leaves(state):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert bool(jnp.all(jnp.isfinite(leaf)))
    assert bool(jnp.all(state.last_length > 0))


def test_typed_keys_and_action_checks():
    env = envs.make("acrobot")
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 3))
    state = jax.jit(jax.vmap(env.step))(state, jnp.array([0, 1, 2]))
    assert state.obs.shape == (3, 6)
    with pytest.raises(ValueError, match="scalar"):
        env.step(env.reset(jax.random.PRNGKey(0)), jnp.array([1]))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.from_physics(jnp.zeros(3))


def test_make_errors_list_valid_options():
    with pytest.raises(ValueError, match="valid names: cartpole, acrobot, mountaincar, ant"):
        envs.make("pendulum")
    with pytest.raises(ValueError) as err:
        envs.make("cartpole", mass_pole=0.2)
    assert "'mass_pole'" in str(err.value) and "masspole" in str(err.value)
    assert "episode_length" in str(err.value)
    with pytest.raises(ValueError, match="positive int"):
        envs.make("mountaincar", episode_length=0)
    assert envs.NAMES == ("cartpole", "acrobot", "mountaincar", "ant", "halfcheetah", "hopper",
                          "humanoid", "walker2d")


@pytest.mark.parametrize(
    "name, obs_size, n_actions, length",
    [("cartpole", 4, 2, 200), ("acrobot", 6, 3, 200), ("mountaincar", 2, 3, 200)],
)
def test_sizes(name, obs_size, n_actions, length):
    env = envs.make(name)
    assert (env.name, env.observation_size, env.action_size, env.discrete, env.episode_length) == (
        name, obs_size, n_actions, True, length)
    assert envs.make(name, episode_length=500).episode_length == 500


def test_import_does_not_load_brax_or_gymnasium():
    code = (
        "import sys, simile_jax.envs as e; e.make('cartpole'); "
        "bad = [m for m in ('brax', 'mujoco', 'gymnasium') if m in sys.modules]; assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("typed_key", [False, True])
def test_step_batch_in_groups_equals_vmapped_step(typed_key):
    """`envs.step_batch` with `cpu_batch_chunk` steps 12 envs as 3 groups of 4 (envs g, g+3, g+6, g+9)
    and gives what `vmap(env.step)` gives, auto-resets and episode tracking included."""
    grouped, whole = envs.make("cartpole", cpu_batch_chunk=4, episode_length=5), envs.make("cartpole")
    assert (grouped.cpu_batch_chunk, whole.cpu_batch_chunk) == (4, None)
    keys = jax.random.split(jax.random.key(0) if typed_key else jax.random.PRNGKey(0), 12)
    state = jax.vmap(grouped.reset)(keys)
    actions = jax.random.randint(jax.random.PRNGKey(1), (8, 12), 0, 2)

    def run(step):
        return jax.jit(lambda s: jax.lax.scan(lambda s, a: (step(s, a), s.obs), s, actions))(state)

    (end_g, obs_g), (end_v, obs_v) = run(lambda s, a: envs.step_batch(grouped, s, a)), run(jax.vmap(grouped.step))
    assert float(jnp.sum(end_g.last_length > 0)) == 12  # every env crossed an episode end
    if typed_key:
        end_g, end_v = (s.replace(key=jax.random.key_data(s.key)) for s in (end_g, end_v))
    for a, b in zip(jax.tree.leaves((end_g, obs_g)), jax.tree.leaves((end_v, obs_v)), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)
    # a batch the chunk does not divide, or no larger than it, is stepped whole
    for batch in (4, 6):
        s = jax.vmap(grouped.reset)(jax.random.split(jax.random.PRNGKey(2), batch))
        a = jnp.zeros((batch,), jnp.int32)
        grouped_obs = jax.jit(lambda s, a: envs.step_batch(grouped, s, a))(s, a).obs
        np.testing.assert_array_equal(grouped_obs, jax.jit(jax.vmap(grouped.step))(s, a).obs)


def _scan_lengths(fn, *args) -> list[int]:
    """The lengths of the top-level scans in `fn`'s jaxpr (`lax.map` is a scan)."""
    return [int(e.params["length"]) for e in jax.make_jaxpr(fn)(*args).jaxpr.eqns if e.primitive.name == "scan"]


def test_step_batch_groups_and_their_layout():
    """12 envs in chunks of 4 are stepped as one scan over 3 groups, group g holding envs g, g+3,
    g+6, g+9; 4 and 6 envs (no larger than the chunk, not divided by it) are stepped whole."""
    env = envs.make("cartpole", cpu_batch_chunk=4)
    for batch, lengths in ((12, [3]), (4, []), (6, [])):
        state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
        action = jnp.zeros((batch,), jnp.int32)
        assert _scan_lengths(lambda s, a: envs.step_batch(env, s, a), state, action) == lengths, batch
    x = jnp.arange(24).reshape(12, 2)
    groups = np.asarray(base.split_groups(x, 3))
    np.testing.assert_array_equal(groups[:, :, 0], [[0, 6, 12, 18], [2, 8, 14, 20], [4, 10, 16, 22]])
    np.testing.assert_array_equal(base.join_groups(base.split_groups(x, 3)), x)


def test_cpu_batch_chunk_defaults_and_errors():
    assert envs.make("cartpole").cpu_batch_chunk is None
    assert envs.make("cartpole", cpu_batch_chunk=None).cpu_batch_chunk is None
    assert envs.full_env(envs.make("cartpole-po", cpu_batch_chunk=8)).cpu_batch_chunk == 8
    assert set(envs.CPU_BATCH_CHUNK) <= set(envs.MJX_NAMES)
    for bad in (0, -1, 2.5, True, "16"):
        with pytest.raises(ValueError, match="cpu_batch_chunk must be a positive int or None"):
            envs.make("acrobot", cpu_batch_chunk=bad)


def test_step_batch_calls_the_objects_own_step_in_groups_too():
    """A wrapper that overrides `step` (and delegates the rest, `cpu_batch_chunk` included) is stepped
    through its own `step`, grouped or not."""

    class ZeroReward:
        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            return getattr(self.env, name)

        def step(self, state, action):
            return self.env.step(state, action).replace(reward=jnp.float32(-7.0))

    for chunk in (None, 2):
        env = ZeroReward(envs.make("cartpole", cpu_batch_chunk=chunk))
        state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 8))
        out = jax.jit(lambda s, a, env=env: envs.step_batch(env, s, a))(state, jnp.zeros((8,), jnp.int32))
        np.testing.assert_array_equal(out.reward, -7.0)
