"""The ``mujoco`` backend (MuJoCo's C library under Brax's env code): episode statistics against MJX's,
steps against gymnasium's own envs, vmapped seeds, a checkpoint round trip, and the errors. Its
step-by-step agreement with MJX is in `test_envs_mjx.py` (it reuses MJX's compiled programs there);
nothing here compiles MJX.
"""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import assert_close

from simile_jax import checkpoint, cli, envs, outputs, runner, train

FAST_COMPILE = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}

# MJX's hopper under uniformly random actions, 256 envs x 200 steps from jax.random.key(0): the episodes
# that ended (benchmarks/results/mujoco_backend_check_cpu_hopper.json, "mjx"; mean, std, count).
MJX_RANDOM_RETURN = (17.206, 13.477, 2203)
MJX_RANDOM_LENGTH = (21.357, 10.694, 2203)


def _random_episodes(env, num_envs, steps, key):
    """Returns and lengths of the episodes that end within `steps` random-action steps (numpy)."""

    def run(key):
        key_reset, key_run = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))

        def body(state, key_t):
            state = jax.vmap(env.step)(state, jax.random.uniform(key_t, (num_envs, env.action_size), minval=-1,
                                                                 maxval=1))
            return state, (state.done, state.last_return, state.last_length)

        return jax.lax.scan(body, state, jax.random.split(key_run, steps))[1]

    done, ret, length = jax.device_get(jax.jit(run, compiler_options=FAST_COMPILE)(key))
    return ret[done > 0], length[done > 0]


def test_random_policy_episodes_match_mjx_in_distribution():
    """Independent samples (another key than MJX's): the means of the episode return and length agree
    within 3.5 standard errors of their difference (a test at about the 0.05% level for each)."""
    env = envs.make("hopper", backend="mujoco")
    ret, length = _random_episodes(env, 256, 200, jax.random.key(1))
    for sample, (mean, std, n) in ((ret, MJX_RANDOM_RETURN), (length, MJX_RANDOM_LENGTH)):
        assert sample.size > 1000
        se = np.sqrt(sample.var(ddof=1) / sample.size + std**2 / n)
        assert abs(sample.mean() - mean) < 3.5 * se, (sample.mean(), mean, se)
        assert 0.8 < sample.std(ddof=1) / std < 1.25


def test_vmapped_seeds_and_checkpoint_round_trip(tmp_path):
    """[seeds, envs] batches go to the C library as one batch: the same numbers as each seed alone; an
    env state saved by `checkpoint.Checkpoints` and restored steps on exactly as the original."""
    env = envs.make("walker2d", backend="mujoco", episode_length=3)
    seeds, batch = 2, 3
    keys = jax.random.split(jax.random.PRNGKey(0), seeds * batch).reshape(seeds, batch, 2)
    actions = jax.random.uniform(jax.random.key(1), (4, seeds, batch, env.action_size), minval=-1, maxval=1)

    def rollout(state, actions):
        def body(state, action):
            state = jax.vmap(env.step)(state, action)
            return state, state.obs

        return jax.lax.scan(body, state, actions)

    both = jax.jit(jax.vmap(lambda k, a: rollout(jax.vmap(env.reset)(k), a), in_axes=(0, 1)),
                   compiler_options=FAST_COMPILE)
    state, obs = both(keys, actions)
    one = jax.jit(lambda k, a: rollout(jax.vmap(env.reset)(k), a), compiler_options=FAST_COMPILE)
    for s in range(seeds):
        _, obs_s = one(keys[s], actions[:, s])
        np.testing.assert_array_equal(obs[s], obs_s)  # the C library's float64 steps do not see the batch
    assert np.all(np.asarray(state.step_count) < 3)  # auto-resets happened (4 steps, limit 3)

    with checkpoint.Checkpoints(tmp_path) as ckpt:
        ckpt.save(4, state, {"m": {"x": np.zeros(1)}}, {"backend": "mujoco"})
        _, restored, _, _ = ckpt.restore(jax.tree.map(jnp.zeros_like, state), {"backend": "mujoco"})
    step = jax.jit(jax.vmap(jax.vmap(env.step)), compiler_options=FAST_COMPILE)
    after, after_restored = step(state, actions[0]), step(restored, actions[0])
    for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(after_restored), strict=True):
        np.testing.assert_array_equal(a, b)


def test_auto_reset_runs_the_host_forward_only_where_episodes_end():
    """`CPhysics.run` with ``where`` gives the unmasked rows' numbers there and zeros elsewhere; an `Env`
    whose envs end their episodes at different steps (so that each auto-reset resets some of them) steps
    exactly as it does when every env is reset on the host each step (the task without ``reset_where``)."""
    env, plain = (envs.make("hopper", backend="mujoco", episode_length=3) for _ in range(2))
    del plain.task.reset_where
    physics, rng = env.task.physics, np.random.default_rng(0)
    m = physics.model
    q = m.qpos0 + 0.1 * rng.standard_normal((2, 3, m.nq))
    qd, warm, ctrl = rng.standard_normal((2, 3, m.nv)), np.zeros((2, 3, m.nv)), np.zeros((2, 3, m.nu))
    where = np.array([[True, False, True], [False, False, True]])
    full = physics.run(0, q, qd, warm, ctrl)
    for got, want in zip(physics.run(0, q, qd, warm, ctrl, where), full, strict=True):
        np.testing.assert_array_equal(got[where], want[where])
        assert got.shape == want.shape and not np.any(got[~where])
    assert not any(np.any(o) for o in physics.run(0, q, qd, warm, ctrl, np.zeros((2, 3), bool)))

    actions = jax.random.uniform(jax.random.key(2), (5, 4, env.action_size), minval=-1, maxval=1)

    def rollout(env):
        def run(actions):
            state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
            state = state.replace(step_count=jnp.arange(4, dtype=jnp.int32) % 3)  # episodes end out of step

            def body(state, action):
                state = jax.vmap(env.step)(state, action)
                return state, (state.obs, state.done, state.reward)

            return jax.lax.scan(body, state, actions)[1]

        return jax.jit(run, compiler_options=FAST_COMPILE)(actions)

    got, want = rollout(env), rollout(plain)
    done = np.asarray(got[1])
    assert np.all((done.sum(axis=1) > 0) & (done.sum(axis=1) < 4)), done  # every step resets some envs, not all
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_hopper_po_with_heavier_torso_observes_the_kept_columns():
    """hopper-po over the C library with `torso_mass_scale` (once an MJX test; the PO wrapper and the mass
    are the same code over either backend, test_envs_mjx.py checks the mass and the kept indices): each
    observation is the kept columns of the Brax state's full one, also at the auto-reset."""
    env = envs.make("hopper-po", episode_length=2, torso_mass_scale=1.5, backend="mujoco")
    heavy, plain = env.task.task.brax_env.sys.mj_model, envs.make("hopper").task.brax_env.sys.mj_model
    torso = plain.body("torso").id
    assert heavy.body_mass[torso] == 1.5 * plain.body_mass[torso]
    keep = list(env.task.keep)
    reset = jax.jit(jax.vmap(env.reset), compiler_options=FAST_COMPILE)
    vstep = jax.jit(jax.vmap(env.step), compiler_options=FAST_COMPILE)
    states = [reset(jax.random.split(jax.random.PRNGKey(0), 2))]
    for a in jax.random.uniform(jax.random.PRNGKey(1), (3, 2, env.action_size), minval=-1.0, maxval=1.0):
        states.append(vstep(states[-1], a))
    for s in states:
        assert s.obs.shape == (2, 5) and np.all(np.isfinite(np.asarray(s.obs)))
        np.testing.assert_array_equal(s.obs, np.asarray(s.core.obs)[:, keep])  # core.obs: Brax's full obs
    s1 = states[1]
    np.testing.assert_array_equal(s1.final_obs[s1.done == 0], np.asarray(s1.core.obs)[s1.done == 0][:, keep])
    assert np.all(np.asarray(states[2].done) == 1.0)


def test_refusals(monkeypatch, capsys, tmp_path):
    """Several devices, and a backend for a classic task on the command line, are refused in one line."""
    env = envs.make("hopper", backend="mujoco")
    assert outputs.backend_entry(env) == {"backend": "mujoco"} and outputs.backend_entry(envs.make("hopper")) == {}
    assert "backend" not in envs.override_names("hopper")
    # several devices: refused before anything is built (a stand-in mesh of two; the CPU here has one device)
    monkeypatch.setattr(train, "make_mesh", lambda devices: types.SimpleNamespace(devices=np.zeros(2)))
    config = train.TrainConfig(method="rl", num_envs=2, rollout_length=2, num_iterations=1, eval_every=1)
    with pytest.raises(ValueError, match="mujoco backend .* cannot shard the env batch over 2 devices"):
        runner.run_training(config, env, None, seeds=1, devices=2)
    parser = cli._build_parser()
    for argv in (["train", "--env", "hopper", "--method", "gail", "--demos", "d.npz", "--out", "o"],
                 ["expert", "--env", "hopper", "--out", "o"], ["eval", "--policy", "p", "--env", "hopper"],
                 ["demos", "--env", "hopper", "--expert", "e", "--trajectories", "2", "--out", "o"], ["compare"]):
        assert parser.parse_args(argv).backend is None and parser.parse_args([*argv, "--backend", "mujoco"]).backend
    assert cli.main(["train", "--env", "cartpole", "--backend", "mujoco", "--method", "bc", "--demos", "x.npz",
                     "--out", str(tmp_path / "o")]) == 2
    assert "leave backend out" in capsys.readouterr().err


# gymnasium's v4 twin of each task, and whether our observation reads the torso height as Brax does
# (`data.xpos` of the torso, from the start of the last physics step) where gymnasium reads `qpos[1]`.
GYM_TWINS = {"hopper": ("Hopper-v4", True), "walker2d": ("Walker2d-v4", True), "halfcheetah": ("HalfCheetah-v4", False)}


@pytest.mark.parametrize("name", list(GYM_TWINS))
def test_steps_match_gymnasium_given_our_solver_options(name):
    """Our task on the C library against gymnasium's own env, from the same state with the same
    actions, 60 steps (docs/tasks.md says what differs): with gymnasium's model given our solver
    options (Euler, 4 iterations; it integrates with RK4 and 100), the joint positions (gymnasium's
    offset by its `init_qpos` minus Brax's `init_q`, the height of the torso's slide joint), the
    velocities, the observation and the reward agree to float32 rounding, once two readings are
    Brax's: the torso height in the observation and the forward reward's x both come from
    `data.xpos`, the kinematics at the start of the last physics step, not from `qpos`."""
    gymnasium = pytest.importorskip("gymnasium")
    gym_id, brax_height = GYM_TWINS[name]
    env = envs.make(name, backend="mujoco")
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.key(0))
    theirs = gymnasium.make(gym_id).unwrapped
    theirs.reset(seed=0)
    for field in ("integrator", "iterations"):
        setattr(theirs.model.opt, field, getattr(env.task.physics.model.opt, field))
    offset = theirs.init_qpos - np.asarray(env.task.brax_env.sys.init_q)
    physics = state.core.pipeline_state
    theirs.set_state(np.asarray(physics.q, np.float64) + offset, np.asarray(physics.qd, np.float64))
    np.testing.assert_allclose(physics.x.pos[0], theirs.data.xpos[1], atol=1e-6)  # the offset is no shift
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (60, env.action_size)).astype(np.float32)
    for t, action in enumerate(actions):
        state = step(state, jnp.asarray(action))
        qpos_x, xpos_x = theirs.data.qpos[0], theirs.data.xpos[1][0]
        obs, reward, terminated, _, _ = theirs.step(action)
        reward += ((theirs.data.xpos[1][0] - xpos_x) - (theirs.data.qpos[0] - qpos_x)) / theirs.dt
        if brax_height:
            obs[0] = theirs.data.xpos[1][2]
        physics = state.core.pipeline_state
        assert not terminated and float(state.done) == 0.0, f"{name} ended at step {t}"
        assert_close(np.asarray(physics.q) + offset, theirs.data.qpos, 1e-5, f"{name} step {t} q")
        assert_close(physics.qd, theirs.data.qvel, 1e-4, f"{name} step {t} qd")
        assert_close(state.obs, obs, 1e-4, f"{name} step {t} obs")
        assert_close(state.reward, reward, 1e-5, f"{name} step {t} reward")
