"""gymnasium adapter: check_env, spaces, episode-end semantics (no auto-reset)."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from simile_jax import envs
from simile_jax.envs.gym_adapter import JaxToGymnasium

# cheaper XLA CPU code for the slow MJX compile (as in test_envs_mjx.py)
FAST_COMPILE = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}


def test_check_env_cartpole():
    adapter = envs.to_gymnasium(envs.make("cartpole"), seed=0)
    assert isinstance(adapter, gymnasium.Env)
    assert adapter.action_space == gymnasium.spaces.Discrete(2)
    assert adapter.observation_space.shape == (4,) and adapter.observation_space.dtype == np.float32
    check_env(adapter, skip_render_check=True)


@pytest.mark.mjx
def test_check_env_hopper():
    adapter = JaxToGymnasium(envs.make("hopper"), seed=0, compiler_options=FAST_COMPILE)
    assert adapter.action_space == gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
    check_env(adapter, skip_render_check=True)


@pytest.mark.parametrize("episode_length", [200, 12])
def test_episode_ends_like_gymnasium(episode_length):
    env = envs.make("cartpole", episode_length=episode_length)
    adapter = envs.to_gymnasium(env)
    rng = np.random.default_rng(0)
    seen = set()
    for seed in range(6):
        obs, info = adapter.reset(seed=seed)
        assert obs.dtype == np.float32 and info == {}
        total, t = 0.0, 0
        while True:
            obs, reward, terminated, truncated, _ = adapter.step(int(rng.integers(2)))
            total += reward
            t += 1
            assert obs in adapter.observation_space
            if terminated or truncated:
                break
        # the terminal observation is returned, not the auto-reset one
        assert terminated == (abs(obs[0]) > 2.4 or abs(obs[2]) > 12 * 2 * np.pi / 360)
        assert truncated == (t == episode_length and not terminated)
        assert float(adapter._state.last_return) == total and int(adapter._state.last_length) == t
        seen.add("truncated" if truncated else "terminated")
    assert seen == ({"terminated", "truncated"} if episode_length == 12 else {"terminated"})
    obs_a, _ = adapter.reset(seed=5)
    obs_b, _ = adapter.reset(seed=5)
    np.testing.assert_array_equal(obs_a, obs_b)
