"""Shared by the tests: CartPole demonstrations built from arrays, and a hand-written expert."""

import jax.numpy as jnp

from simile_jax import data


def controller_action(obs):
    """The hand-written expert `a = 1 if theta + 0.5 theta_dot > 0 else 0` (lasts every 200-step episode)."""
    return (obs[..., 2] + 0.5 * obs[..., 3] > 0).astype(jnp.int32)


def cartpole_metadata(episode_length=200, expert_score=200.0):
    """Metadata of CartPole demonstrations (4 observations, 2 discrete actions)."""
    return data.make_metadata(task="cartpole", episode_length=episode_length, observation_size=4, action_size=2,
                              discrete=True, expert_score_mean=expert_score, expert_score_std=0.0, seed=0)


def time_major_demos(obs, actions, episode_length=200, expert_score=200.0):
    """Demos of K whole episodes from time-major arrays obs [T, K, 4], actions [T, K]; reward 1 a step."""
    k, steps = obs.shape[1], obs.shape[0]
    return data.demos_from_arrays([obs[:, i] for i in range(k)], [actions[:, i] for i in range(k)],
                                  [jnp.ones(steps)] * k, cartpole_metadata(episode_length, expert_score))
