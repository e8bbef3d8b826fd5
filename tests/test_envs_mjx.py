"""MJX (Brax) envs: batch-2 jit(vmap(reset/step)), wrappers over a Brax State, no retrace; the
``mujoco`` backend (MuJoCo's C library) against MJX on the same states and actions.

MJX compiles slowly on CPU (15 s+ per function at XLA's default optimisation), so these tests are
few, use batch 2 and 3 steps, and compile with XLA's cheapest CPU settings (`FAST_COMPILE`); the
``mujoco`` backend's check reuses the MJX programs of `test_jit_vmap_reset_step_batch2`.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import assert_close

from simile_jax import envs
from simile_jax.envs import mujoco_c

pytestmark = pytest.mark.mjx

# Cheaper, not different, XLA CPU code: used only to keep the test suite's compile time down.
FAST_COMPILE = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}

SIZES = {  # name: (observation_size, action_size) of Brax's tasks
    "ant": (27, 8),
    "halfcheetah": (17, 6),
    "hopper": (11, 3),
    "humanoid": (244, 17),
    "walker2d": (17, 6),
}


# The mujoco backend against MJX (float64 C library vs float32 XLA, the same model): one env step from
# the same state and action agrees to |diff| <= ONE_STEP_TOL * max(1, |mjx|) in the observation, the
# reward and the final observation (measured: ~1e-6 relative for hopper and humanoid, up to ~1e-5 for
# walker2d, halfcheetah and ant; a contact that begins in one and not the other moves a velocity
# further, ~1e-2, in a few percent of ant's steps, none in these). Three steps run apart from the same
# reset agree to FREE_RUN_TOL.
ONE_STEP_TOL = 1e-4
FREE_RUN_TOL = 1e-3


def _as_mujoco(state):
    """An MJX env state with its Brax pipeline state cut down to the mujoco backend's `PhysicsState`."""
    p = state.core.pipeline_state
    physics = mujoco_c.PhysicsState(q=p.q, qd=p.qd, x=p.x, xd=p.xd, qacc_warmstart=p.qacc_warmstart)
    return state.replace(core=state.core.replace(pipeline_state=physics))


def _check_mujoco_backend(name, keys, actions, mjx_states):
    """The mujoco backend's reset and steps against MJX's (`mjx_states`: reset, then one per action)."""
    env = envs.make(name, episode_length=2, backend="mujoco")
    assert env.cpu_batch_chunk is None and envs.backend_of(env) == "mujoco"
    reset = jax.jit(jax.vmap(env.reset), compiler_options=FAST_COMPILE)
    vstep = jax.jit(jax.vmap(env.step), compiler_options=FAST_COMPILE)
    state = reset(keys)
    assert jax.tree.structure(state) == jax.tree.structure(_as_mujoco(mjx_states[0]))
    np.testing.assert_allclose(state.obs, mjx_states[0].obs, rtol=1e-6, atol=1e-7)  # Brax's reset noise, in JAX
    free = state
    for t, action in enumerate(actions):
        want = mjx_states[t + 1]
        got = vstep(_as_mujoco(mjx_states[t]), action)
        for field in ("obs", "final_obs", "reward"):
            assert_close(getattr(got, field), getattr(want, field), ONE_STEP_TOL, f"{name} step {t} {field}")
        for field in ("done", "truncation", "step_count", "last_length"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
        free = vstep(free, action)
        assert_close(free.final_obs, want.final_obs, FREE_RUN_TOL, f"{name} free-running step {t}")
        np.testing.assert_array_equal(free.done, want.done)


def _finite(tree):  # in numpy: eager jnp ops would compile a kernel for each of MJX's many shapes
    leaves = [np.asarray(x) for x in jax.tree.leaves(tree)]
    return all(np.all(np.isfinite(x)) for x in leaves if np.issubdtype(x.dtype, np.floating))


@pytest.mark.parametrize("name", envs.MJX_NAMES)
def test_jit_vmap_reset_step_batch2(name):
    env = envs.make(name, episode_length=2)
    assert (env.name, env.discrete, env.episode_length) == (name, False, 2)
    assert (env.observation_size, env.action_size) == SIZES[name]
    traces = []

    def step(state, action):
        traces.append(1)
        return env.step(state, action)

    reset = jax.jit(jax.vmap(env.reset), compiler_options=FAST_COMPILE)
    vstep = jax.jit(jax.vmap(step), compiler_options=FAST_COMPILE)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    assert state.obs.shape == (2, env.observation_size) and state.obs.dtype == jnp.float32
    assert _finite(state)

    actions = jax.random.uniform(jax.random.PRNGKey(1), (3, 2, env.action_size), minval=-1.5, maxval=1.5)
    s1 = vstep(state, actions[0])
    s1_clipped = vstep(state, jnp.clip(actions[0], -1.0, 1.0))  # actions are clipped inside
    np.testing.assert_array_equal(s1.obs, s1_clipped.obs)
    np.testing.assert_array_equal(s1.reward, s1_clipped.reward)  # the control cost sees the clipped action
    s2 = vstep(s1, actions[1])  # hits the 2-step time limit (or terminates): auto-reset of a Brax State
    s3 = vstep(s2, actions[2])
    assert len(traces) == 1, "jitted step traced again"
    for s in (s1, s2, s3):
        assert _finite(s)
        assert s.reward.dtype == jnp.float32 and s.step_count.dtype == jnp.int32

    assert np.all(np.asarray(s2.done) == 1.0)
    assert np.all(np.asarray(s2.step_count) == 0)
    np.testing.assert_array_equal(s2.truncation, 1.0 - np.asarray(s1.done))  # unless it ended at step 1
    ended_at_1 = np.asarray(s1.done) == 1
    expected_len = np.where(ended_at_1, 1, 2)
    np.testing.assert_array_equal(s2.last_length, expected_len)
    expected_ret = np.where(ended_at_1, s2.reward, np.asarray(s1.reward) + np.asarray(s2.reward))
    np.testing.assert_allclose(s2.last_return, expected_ret, rtol=1e-6)
    # after the reset the Brax core and our obs agree, and final_obs is the reached (terminal) one
    np.testing.assert_array_equal(s2.obs, s2.core.obs)
    assert not np.allclose(s2.obs, s2.final_obs)
    assert np.all(np.asarray(s3.step_count) == 1 - np.asarray(s3.done))
    _check_mujoco_backend(name, jax.random.split(jax.random.PRNGKey(0), 2), actions, [state, s1, s2, s3])


def test_mjx_overrides_pass_through_and_errors_list_valid_ones():
    env = envs.make("hopper", ctrl_cost_weight=0.0, episode_length=50)
    assert env.task.brax_env._ctrl_cost_weight == 0.0 and env.episode_length == 50
    assert env.task.brax_env.backend == "mjx"
    with pytest.raises(ValueError) as err:
        envs.make("hopper", torso_mass=2.0)
    msg = str(err.value)
    assert "'torso_mass'" in msg and "ctrl_cost_weight" in msg and "episode_length" in msg
    with pytest.raises(ValueError, match="unknown backend 'positional'.*valid backends: mjx, mujoco"):
        envs.make("walker2d", backend="positional")  # Brax's own pipelines are not offered
    with pytest.raises(ValueError, match="classic control task.*leave backend out"):
        envs.make("cartpole", backend="mjx")


@pytest.mark.parametrize("name, scale", [("hopper", 1.5), ("walker2d", 0.75)])
def test_torso_mass_scale_scales_exactly_the_torso_mass(name, scale):
    sys0 = envs.make(name).task.brax_env.sys
    sys1 = envs.make(name, torso_mass_scale=scale).task.brax_env.sys
    mj0, mj1 = sys0.mj_model, sys1.mj_model
    torso = mj0.body("torso").id
    assert mj1.body_mass[torso] == scale * mj0.body_mass[torso]  # float64, exactly
    others = np.arange(mj0.nbody) != torso
    np.testing.assert_array_equal(mj1.body_mass[others], mj0.body_mass[others])
    np.testing.assert_array_equal(mj1.body_inertia, mj0.body_inertia)
    # what MJX and Brax step with (float32): the new mass, and MuJoCo's constants derived from it
    np.testing.assert_allclose(sys1.body_mass, mj1.body_mass, rtol=1e-7)
    np.testing.assert_allclose(sys1.link.inertia.mass, mj1.body_mass[1:], rtol=1e-7)
    np.testing.assert_allclose(sys1.body_subtreemass[0] - sys0.body_subtreemass[0],
                               (scale - 1) * mj0.body_mass[torso], rtol=1e-5)
    assert not np.allclose(sys1.dof_invweight0, sys0.dof_invweight0)
    np.testing.assert_array_equal(sys1.dof_damping, sys0.dof_damping)  # the rest is kept
    assert mj0.body_mass[torso] == envs.make(name).task.brax_env.sys.mj_model.body_mass[torso]  # no aliasing


def test_torso_mass_scale_errors():
    with pytest.raises(ValueError, match="finite number > 0"):
        envs.make("hopper", torso_mass_scale=0.0)
    with pytest.raises(ValueError) as err:
        envs.make("walker2d-po", torso_mass=1.5)
    assert "'torso_mass'" in str(err.value) and "torso_mass_scale" in str(err.value)


def test_po_variants_keep_the_joint_positions():
    """Brax's observation is [qpos[1:], clip(qvel)]: the -po variants keep its first nq - 1 entries."""
    for name, (obs_size, _) in (("hopper", SIZES["hopper"]), ("walker2d", SIZES["walker2d"])):
        env = envs.make(f"{name}-po")
        sys = env.task.task.brax_env.sys
        assert env.task.keep == tuple(range(sys.nq - 1)) and obs_size == sys.nq - 1 + sys.nv
        assert (env.name, env.observation_size, envs.full_env(env).name) == (f"{name}-po", sys.nq - 1, name)
    assert envs.make("hopper-po", exclude_current_positions_from_observation=False).observation_size == 6


def test_ant_starts_at_the_height_of_its_xml_body():
    """Brax's ant.xml starts the torso at 0.55 (`init_qpos`), legs in the floor, and 14% of zero-action
    episodes end within 60 steps; from ours, 0.75 (its body's XML height, gymnasium's Ant-v5), none do
    (`benchmarks/ant_start.py`, `benchmarks/results/ant_start_cpu.json`: a rollout too slow to compile
    for this suite)."""
    ours, brax_start = envs.make("ant"), envs.make("ant", start_height=0.55)
    assert float(ours.task.brax_env.sys.init_q[2]) == 0.75
    assert float(brax_start.task.brax_env.sys.init_q[2]) == pytest.approx(0.55)
    np.testing.assert_array_equal(np.asarray(ours.task.brax_env.sys.init_q)[3:],
                                  np.asarray(brax_start.task.brax_env.sys.init_q)[3:])  # only the height moves
    assert float(envs.make("ant", start_height=0.6).task.brax_env.sys.init_q[2]) == pytest.approx(0.6)
    assert float(envs.make("humanoid", start_height=1.5).task.brax_env.sys.init_q[2]) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="root joint is free"):
        envs.make("hopper", start_height=1.0)
    with pytest.raises(ValueError, match="finite number > 0"):
        envs.make("ant", start_height=-1.0)
