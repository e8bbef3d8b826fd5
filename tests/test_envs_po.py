"""Partially observed variants (`envs.PO_NAMES`): the base task's observation at the kept indices.

Classic control only here (cheap); the MJX variants hopper-po and walker2d-po are checked in
tests/test_envs_mjx.py (marked ``mjx``).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import assets, data, envs

CLASSIC_PO = {"cartpole-po": ("cartpole", [0, 2]), "acrobot-po": ("acrobot", [0, 1, 2, 3]),
              "mountaincar-po": ("mountaincar", [0])}
VELOCITY_FIELDS = {"cartpole": [1, 3], "acrobot": [2, 3], "mountaincar": [1]}  # indices into the physics state


def test_names_sizes_and_full_env():
    assert envs.PO_NAMES == ("cartpole-po", "acrobot-po", "mountaincar-po", "hopper-po", "walker2d-po")
    for name, (base, keep) in CLASSIC_PO.items():
        env, full = envs.make(name, episode_length=77), envs.make(base)
        assert (env.name, env.observation_size, env.action_size, env.discrete, env.episode_length) == (
            name, len(keep), full.action_size, True, 77)
        assert env.task.keep == tuple(keep) and env.task.task == full.task
        assert envs.override_names(name) == envs.override_names(base)
        inner = envs.full_env(env)
        assert (inner.name, inner.observation_size, inner.episode_length) == (base, full.observation_size, 77)
        assert envs.full_env(full) is full
    assert envs.make("acrobot-po", link_mass_2=2.0).task.task.link_mass_2 == 2.0
    with pytest.raises(ValueError, match="valid names: cartpole, .*, cartpole-po, acrobot-po, mountaincar-po"):
        envs.make("ant-po")
    with pytest.raises(ValueError) as err:
        envs.make("cartpole-po", mass_pole=0.2)
    assert "'mass_pole'" in str(err.value) and "masspole" in str(err.value)


@pytest.mark.parametrize("name", CLASSIC_PO)
def test_po_obs_is_the_base_obs_at_kept_indices_under_jit_vmap(name):
    base, keep = CLASSIC_PO[name]
    env, full = envs.make(name, episode_length=40), envs.make(base, episode_length=40)
    n_env, n_step = 16, 120  # several episodes each: auto-resets included
    keys = jax.random.split(jax.random.PRNGKey(0), n_env)
    actions = jax.random.randint(jax.random.PRNGKey(1), (n_step, n_env), 0, env.action_size)

    def run(e):
        def body(s, a):
            s = jax.vmap(e.step)(s, a)
            return s, s

        s0 = jax.vmap(e.reset)(keys)
        return s0, jax.lax.scan(body, s0, actions)[1]

    (po0, po), (full0, fu) = jax.device_get(jax.jit(lambda: (run(env), run(full)))())
    np.testing.assert_array_equal(po0.obs, full0.obs[:, keep])
    np.testing.assert_array_equal(po.obs, fu.obs[..., keep])
    np.testing.assert_array_equal(po.final_obs, fu.final_obs[..., keep])
    for field in ("core", "reward", "done", "truncation", "last_return", "last_length"):
        np.testing.assert_array_equal(getattr(po, field), getattr(fu, field), err_msg=field)
    assert po.obs.shape == (n_step, n_env, len(keep)) and po.obs.dtype == jnp.float32
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(po) if np.issubdtype(x.dtype, np.floating))
    assert po.done.sum() > n_env  # episodes ended and restarted


@pytest.mark.parametrize("name", CLASSIC_PO)
def test_states_differing_only_in_velocity_look_the_same(name):
    base, keep = CLASSIC_PO[name]
    env, full = envs.make(name), envs.make(base)
    rng = np.random.default_rng(0)
    velocity = VELOCITY_FIELDS[base]
    assert [full.task.physics_fields[i] for i in velocity] == {
        "cartpole": ["x_dot", "theta_dot"], "acrobot": ["dtheta1", "dtheta2"], "mountaincar": ["velocity"]}[base]
    a = rng.uniform(-0.05, 0.05, (50, len(full.task.physics_fields)))
    b = a.copy()
    b[:, velocity] = rng.uniform(-0.05, 0.05, (50, len(velocity)))
    observe = jax.jit(jax.vmap(lambda p: env.from_physics(p).obs))
    observe_full = jax.jit(jax.vmap(lambda p: full.from_physics(p).obs))
    np.testing.assert_array_equal(observe(a), observe(b))
    assert np.all(np.any(np.asarray(observe_full(a)) != np.asarray(observe_full(b)), axis=1))
    assert observe(a).shape == (50, len(keep))


@pytest.mark.parametrize("name", CLASSIC_PO)
def test_shipped_po_demos_are_partial(name):
    env = envs.make(name)
    demos = data.load_demos(assets.demos_path(name), task=env)
    assert demos.obs.shape[-1] == len(CLASSIC_PO[name][1]) == env.observation_size
    assert demos.metadata["expert_task"] == CLASSIC_PO[name][0]
    assert list(demos.metadata["observation_index"]) == list(CLASSIC_PO[name][1])
