"""Experts (TRPO on the true reward) and the demonstrations sampled from them.

Partially observed tasks (`envs.PO_NAMES`): the expert is trained on the full-state task
(`envs.full_env(po_env)`, e.g. ``cartpole``) and ``sample_demos(po_env, ..., full_state_expert=True)``
runs it there while recording only what ``po_env`` observes.
"""

from __future__ import annotations

import jax
import numpy as np

from simile_jax import data, envs, rollout


def sample_trajectories(env, policy, params, obs_stats, key, num_trajectories: int, deterministic: bool = False,
                        record=None):
    """The first whole episode of each of `num_trajectories` fresh envs under the policy.

    Args:
      record: ``obs [T, O] -> [T, O']``, applied to each trajectory's observations before they are
        returned (e.g. `PartialObservation.observe`); None keeps them whole.

    Returns per-trajectory numpy lists: obs [T_k, O] (or [T_k, O']), actions [T_k] or [T_k, A], rewards [T_k].
    """
    key_reset, key_run = jax.random.split(key)
    state = rollout.init_rollout_state(env, policy, key_reset, num_trajectories)
    run = jax.jit(lambda s, k: rollout.rollout(env, policy, params, obs_stats, s, k, env.episode_length,
                                               deterministic)[1])
    traj = jax.device_get(run(state, key_run))
    done = np.asarray(traj.done) > 0
    obs_list, action_list, reward_list = [], [], []
    for k in range(num_trajectories):
        ends = np.flatnonzero(done[:, k])
        length = int(ends[0]) + 1 if ends.size else env.episode_length
        obs = np.asarray(traj.obs[:length, k], np.float32)
        obs_list.append(obs if record is None else np.asarray(record(obs), np.float32))
        action_list.append(np.asarray(traj.action[:length, k]))
        reward_list.append(np.asarray(traj.true_reward[:length, k], np.float64))
    return obs_list, action_list, reward_list


def sample_demos(env, policy, params, obs_stats, key, num_trajectories: int, seed: int,
                 deterministic: bool = False, full_state_expert: bool = False, **extra) -> data.Demos:
    """`num_trajectories` expert demonstrations of `env` as validated `Demos`.

    Args:
      env: the env whose observations are recorded; its name, ``observation_size`` and spaces go in
        the metadata, so ``data.load_demos(path, task=env)`` validates.
      full_state_expert: the policy sees the full state: it acts in `envs.full_env` ``(env)`` (same
        dynamics, e.g. ``cartpole`` for ``cartpole-po``, whose observation its ``obs_stats`` and
        input size fit) and the demos keep only what ``env`` observes (``obs[..., keep]``). The
        episodes are those of a rollout of ``env`` itself from the same key with the same actions.
        Metadata gains ``expert_task`` (the full task's name) and ``observation_index`` (``keep``).
        No effect for a fully observed ``env``.
      **extra: further metadata fields (e.g. ``expert_dir``).
    """
    act_env, record = env, None
    if full_state_expert and isinstance(env.task, envs.PartialObservation):
        act_env, record = envs.full_env(env), env.task.observe
        extra = {"expert_task": act_env.name, "observation_index": list(env.task.keep), **extra}
    stats_size = int(np.shape(obs_stats.mean)[-1])
    if stats_size != act_env.observation_size:
        hint = (" (a full-state expert? pass full_state_expert=True)"
                if stats_size == envs.full_env(env).observation_size else "")
        raise ValueError(f"the policy's observation statistics have size {stats_size}, but it would act on "
                         f"{act_env.name!r}, which observes {act_env.observation_size}{hint}")
    obs_list, action_list, reward_list = sample_trajectories(act_env, policy, params, obs_stats, key,
                                                             num_trajectories, deterministic, record)
    returns = np.array([r.sum() for r in reward_list])
    random_mean, random_std = random_score(env, jax.random.fold_in(key, 1))
    meta = data.make_metadata(task=env.name, episode_length=env.episode_length,
                              observation_size=env.observation_size, action_size=env.action_size,
                              discrete=env.discrete, expert_score_mean=float(returns.mean()),
                              expert_score_std=float(returns.std()), seed=seed,
                              deterministic=deterministic, random_score_mean=random_mean,
                              random_score_std=random_std, **extra)
    return data.demos_from_arrays(obs_list, action_list, reward_list, meta, max_length=env.episode_length)


def random_score(env, key, num_episodes: int = 100) -> tuple[float, float]:
    """Mean and std of the true return of a uniformly random policy (the normalised score's 0)."""

    def act(key):
        if env.discrete:
            return jax.random.randint(key, (num_episodes,), 0, env.action_size)
        return jax.random.uniform(key, (num_episodes, env.action_size), minval=-1.0, maxval=1.0)

    def run(key):
        key_reset, key_steps = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, num_episodes))

        def body(state, key_t):
            state = envs.step_batch(env, state, act(key_t))
            return state, (state.done, state.last_return)

        _, (done, last_return) = jax.lax.scan(body, state, jax.random.split(key_steps, env.episode_length))
        return rollout.first_episode_returns(done, last_return)

    returns = np.asarray(jax.jit(run)(key))
    return float(returns.mean()), float(returns.std())
