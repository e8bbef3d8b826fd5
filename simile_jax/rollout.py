"""Rollouts: `lax.scan` over T steps of B environments with a (possibly recurrent) policy.

Everything is time-major: a `Trajectory` holds `[T, B, ...]` arrays. The environment states, the
policy carry, the previous action and the "next step starts an episode" flag persist from one
rollout to the next in a `RolloutState`, so consecutive iterations continue the same episodes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from simile_jax import envs, normalizer
from simile_jax.networks import Policy


class RolloutState(NamedTuple):
    """What carries over between rollouts, each with a leading env axis `[B]`."""

    env_state: Any  # batched EnvState
    carry: Any  # policy carry at the next step
    prev_action: jax.Array  # a_{t-1}: int32 [B] or float32 [B, A]
    reset: jax.Array  # float32 [B]: 1 where the next step is the first of an episode


class Trajectory(NamedTuple):
    """A rollout of T steps of B envs, time-major.

    obs, final_obs: [T, B, O] raw observations s_t and s_{t+1} (s_{t+1} before any auto-reset).
    action: [T, B] int32 or [T, B, A]; prev_action: a_{t-1}, same shape (zeroed in the policy where reset).
    reset: [T, B] 1 where s_t starts an episode. log_prob: [T, B] log pi_old(a_t | history).
    dist_params: [T, B, ...] pi_old's distribution parameters. true_reward: [T, B] env reward.
    done: [T, B] the step ended the episode; truncation: [T, B] ended by the time limit only.
    completed_return / completed_length: [T, B] return and length of the episode ended at t (0 if none).
    """

    obs: jax.Array
    final_obs: jax.Array
    action: jax.Array
    prev_action: jax.Array
    reset: jax.Array
    log_prob: jax.Array
    dist_params: Any
    true_reward: jax.Array
    done: jax.Array
    truncation: jax.Array
    completed_return: jax.Array
    completed_length: jax.Array


def zero_action(env, batch_size: int) -> jax.Array:
    """A batch of "no previous action" placeholders: int32 `[B]` or float32 `[B, A]`."""
    if env.discrete:
        return jnp.zeros((batch_size,), jnp.int32)
    return jnp.zeros((batch_size, env.action_size), jnp.float32)


def init_rollout_state(env, policy: Policy, key: jax.Array, num_envs: int) -> RolloutState:
    """Resets `num_envs` environments; every env's next step starts an episode."""
    env_state = jax.vmap(env.reset)(jax.random.split(key, num_envs))
    return RolloutState(
        env_state=env_state,
        carry=policy.initial_carry(num_envs),
        prev_action=zero_action(env, num_envs),
        reset=jnp.ones((num_envs,), jnp.float32),
    )


def rollout(
    env,
    policy: Policy,
    policy_params,
    obs_stats: normalizer.RunningStats,
    state: RolloutState,
    key: jax.Array,
    num_steps: int,
    deterministic: bool = False,
) -> tuple[RolloutState, Trajectory]:
    """Runs `num_steps` steps of every env in `state` with the policy; returns the new state and data.

    The policy sees observations normalised by `obs_stats` (not updated here). With
    `deterministic=True` it takes the distribution's mode instead of sampling.
    """

    def body(carry, key_t):
        state = carry
        obs = state.env_state.obs
        policy_carry, dist_params = policy.step(
            policy_params, state.carry, normalizer.normalize(obs_stats, obs), state.prev_action, state.reset
        )
        if deterministic:
            action = policy.distribution.mode(dist_params)
        else:
            action = policy.distribution.sample(key_t, dist_params)
        log_prob = policy.distribution.log_prob(dist_params, action)
        env_state = envs.step_batch(env, state.env_state, action)
        done = env_state.done
        step = Trajectory(
            obs=obs,
            final_obs=env_state.final_obs,
            action=action,
            prev_action=state.prev_action,
            reset=state.reset,
            log_prob=log_prob,
            dist_params=dist_params,
            true_reward=env_state.reward,
            done=done,
            truncation=env_state.truncation,
            completed_return=done * env_state.last_return,
            completed_length=(done * env_state.last_length).astype(jnp.int32),
        )
        next_state = RolloutState(env_state, policy_carry, action, done.astype(jnp.float32))
        return next_state, step

    return jax.lax.scan(body, state, jax.random.split(key, num_steps))


def select_envs(offsets: jax.Array, carry, time_major, blocks: int = 1):
    """The envs at `offsets` [K] of each of `blocks` equal contiguous blocks of a rollout's env axis
    (`blocks * K` envs, block-major; `blocks=1`: the envs `offsets`): `carry` (leaves `[B, ...]`) and
    `time_major` (leaves `[T, B, ...]`) cut to them, each kept env's carry still beside its own
    sequence. With the env axis split over devices in whole blocks, each device keeps its own envs."""

    def take(x, axis):
        shape = x.shape[:axis] + (blocks, x.shape[axis] // blocks) + x.shape[axis + 1:]
        kept = jnp.take(x.reshape(shape), offsets, axis=axis + 1)
        return kept.reshape(x.shape[:axis] + (blocks * offsets.shape[0],) + x.shape[axis + 1:])

    if blocks < 1 or any(x.shape[a] % blocks for a, tree in ((0, carry), (1, time_major))
                         for x in jax.tree.leaves(tree)):
        raise ValueError(f"select_envs: blocks ({blocks}) must be >= 1 and divide the env axis")
    return jax.tree.map(lambda x: take(x, 0), carry), jax.tree.map(lambda x: take(x, 1), time_major)


def mean_completed_return(traj: Trajectory) -> tuple[jax.Array, jax.Array]:
    """Mean true return of the episodes that ended inside the rollout, and how many did (NaN if none)."""
    count = jnp.sum(traj.done)
    mean = jnp.sum(traj.completed_return) / jnp.maximum(count, 1.0)
    return jnp.where(count > 0, mean, jnp.nan), count


def first_episode_returns(done: jax.Array, completed_return: jax.Array) -> jax.Array:
    """Return `[B]` of each env's first completed episode, from `done` and per-step completed returns `[T, B]`."""
    first_done = jnp.argmax(done, axis=0)  # [B]: index of the first episode end
    return jnp.take_along_axis(completed_return, first_done[None], axis=0)[0]


def evaluate(env, policy: Policy, policy_params, obs_stats, key: jax.Array, num_episodes: int,
             deterministic: bool = False) -> jax.Array:
    """True returns `[num_episodes]` of one whole episode in each of `num_episodes` fresh envs.

    Runs `env.episode_length` steps, enough for every env to finish its first episode, and
    reads each env's first completed episode.
    """
    key_reset, key_run = jax.random.split(key)
    state = init_rollout_state(env, policy, key_reset, num_episodes)
    _, traj = rollout(env, policy, policy_params, obs_stats, state, key_run, env.episode_length, deterministic)
    return first_episode_returns(traj.done, traj.completed_return)
