"""Demonstrations to and from other libraries' formats (optional extras: `pip install 'simile-jax[interop]'`).

imitation (`imitation.data.types.TrajectoryWithRew`, and the Hugging Face `datasets.Dataset` that
`imitation.data.serialize.save` writes with `save_to_disk`: one row per trajectory, columns `obs`
[T+1, obs], `acts` [T] or [T, act], `infos` [T] (jsonpickled dicts), `terminal`, `rews` [T]):

    demos = interop.from_imitation(trajectories, envs.make("cartpole"))       # any objects with obs, acts, rews
    demos = interop.from_imitation_dataset("path/saved/by/imitation", envs.make("cartpole"))
    interop.to_imitation_dataset(demos).save_to_disk("path")                 # imitation.data.serialize.load reads it

Minari (`minari.MinariDataset`: episodes of `observations` [T+1, obs], `actions`, `rewards`,
`terminations`, `truncations`):

    demos = interop.from_minari(minari.load_dataset("my/dataset-v0"), envs.make("hopper"))
    interop.to_minari(demos, "simile/hopper-expert-v0")                      # a local Minari dataset

Both libraries store the observation after the last action (T+1 observations); our format holds
the T observations the actions were taken on (`docs/demos-format.md`). Reading drops the last one;
writing repeats the last observation in its place. A trajectory shorter than the task's time limit
is written as terminated, one that reaches it as truncated. Only flat (vector) observations are
taken; the imitation package itself is not needed (its dataset columns are read and written here).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from simile_jax import data


def _extra(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(f"simile_jax.interop needs {module.split('.')[0]!r}: pip install "
                          f"'simile-jax[interop]'") from None


def _demos(obs_list, action_list, reward_list, env, source: str, **metadata) -> data.Demos:
    """Demos of per-trajectory arrays, with `env`'s sizes and time limit, checked to fit `env`."""
    returns = [float(np.sum(np.asarray(r, np.float64))) for r in reward_list]
    meta = data.make_metadata(task=env.name, episode_length=env.episode_length, observation_size=env.observation_size,
                              action_size=env.action_size, discrete=env.discrete,
                              expert_score_mean=float(np.mean(returns)), expert_score_std=float(np.std(returns)),
                              seed=int(metadata.pop("seed", 0)), source=source, **metadata)
    demos = data.demos_from_arrays(obs_list, action_list, reward_list, meta)
    return data.check_fits(demos, env, source=source)


def _actions(acts, discrete: bool) -> np.ndarray:
    acts = np.asarray(acts)
    return acts.astype(np.int32).reshape(-1) if discrete else acts.astype(np.float32)


def from_imitation(trajectories: Iterable[Any], env, **metadata) -> data.Demos:
    """Demos of imitation's trajectories (objects with `obs` [T+1, obs], `acts` [T] or [T, act] and
    `rews` [T], as `TrajectoryWithRew`), for `env` (our `envs.make(task)`: its name, sizes and time limit go
    into the metadata, and the arrays must fit it). `metadata`: extra metadata fields (`seed=` among them)."""
    obs, acts, rews = [], [], []
    for k, traj in enumerate(trajectories):
        if getattr(traj, "rews", None) is None:
            raise ValueError(f"from_imitation: trajectory {k} has no rewards (a Trajectory, not a TrajectoryWithRew); "
                             f"our format keeps each step's true reward")
        obs.append(np.asarray(traj.obs, np.float32)[:-1])
        acts.append(_actions(traj.acts, env.discrete))
        rews.append(np.asarray(traj.rews, np.float32))
    return _demos(obs, acts, rews, env, "imitation trajectories", **metadata)


def from_imitation_dataset(dataset, env, **metadata) -> data.Demos:
    """Demos of a `datasets.Dataset` in imitation's layout (or the folder `save_to_disk` wrote it to)."""
    datasets = _extra("datasets")
    if not isinstance(dataset, datasets.Dataset):
        dataset = datasets.load_from_disk(str(dataset))
    missing = {"obs", "acts", "rews"} - set(dataset.column_names)
    if missing:
        raise ValueError(f"from_imitation_dataset: the dataset lacks the column(s) {', '.join(sorted(missing))} of "
                         f"imitation's layout (it has {', '.join(dataset.column_names)})")
    rows = dataset.with_format("numpy", columns=["obs", "acts", "rews"])

    class Row:
        def __init__(self, row):
            self.obs, self.acts, self.rews = np.stack(row["obs"]) if row["obs"].dtype == object else row["obs"], \
                row["acts"], row["rews"]

    return from_imitation((Row(rows[k]) for k in range(len(rows))), env, **metadata)


def _with_final_obs(obs: np.ndarray) -> np.ndarray:
    return np.concatenate([obs, obs[-1:]], axis=0)


def to_imitation_dataset(demos: data.Demos):
    """`datasets.Dataset` of `demos` in imitation's layout (one row per trajectory; `obs` with the last
    observation repeated as the final one, `infos` of empty dicts, `terminal` True for a trajectory that
    ended before the time limit). `save_to_disk(path)` writes what `imitation.data.serialize.load` reads."""
    datasets = _extra("datasets")
    limit = int(demos.metadata["episode_length"])
    rows = {"obs": [], "acts": [], "infos": [], "terminal": [], "rews": []}
    rewards = _step_rewards(demos)
    for k in range(demos.num_trajectories):
        obs, acts = demos.trajectory(k)
        rows["obs"].append(_with_final_obs(obs))
        rows["acts"].append(acts)
        rows["infos"].append(["{}"] * len(acts))  # jsonpickle.encode({})
        rows["terminal"].append(bool(len(acts) < limit))
        rows["rews"].append(rewards[k])
    return datasets.Dataset.from_dict(rows)


def _step_rewards(demos: data.Demos) -> list[np.ndarray]:
    """Per-step rewards [T_k] of each trajectory. Our format keeps returns only, so each trajectory's
    return is spread evenly over its steps (their sum is the return, up to float32 rounding)."""
    lengths = np.asarray(demos.lengths)
    returns = np.asarray(demos.returns, np.float64)
    return [np.full(int(n), r / n, np.float32) for n, r in zip(lengths, returns, strict=True)]


def from_minari(dataset, env, **metadata) -> data.Demos:
    """Demos of a `minari.MinariDataset`'s episodes (observations [T+1, obs], actions, rewards) for `env`."""
    obs, acts, rews = [], [], []
    for episode in dataset.iterate_episodes():
        episode_obs = episode.observations
        if isinstance(episode_obs, dict):
            raise ValueError("from_minari: the dataset's observations are a dict space; only flat (Box) observations "
                             "are taken")
        obs.append(np.asarray(episode_obs, np.float32)[:-1])
        acts.append(_actions(episode.actions, env.discrete))
        rews.append(np.asarray(episode.rewards, np.float32))
    return _demos(obs, acts, rews, env, f"minari dataset {getattr(dataset.spec, 'dataset_id', '')}".strip(),
                  **metadata)


def to_minari(demos: data.Demos, dataset_id: str, **kwargs):
    """A local Minari dataset `dataset_id` ("namespace/name-v0") of `demos`; returns the `MinariDataset`.
    Observation and action spaces are Boxes of the demos' sizes (actions in [-1, 1]) or `Discrete`;
    `kwargs` go to `minari.create_dataset_from_buffers` (author, description, ...)."""
    minari = _extra("minari")
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    meta = demos.metadata
    limit = int(meta["episode_length"])
    observation_space = spaces.Box(-np.inf, np.inf, (int(meta["observation_size"]),), np.float32)
    action_space = (spaces.Discrete(int(meta["action_size"])) if demos.discrete
                    else spaces.Box(-1.0, 1.0, (int(meta["action_size"]),), np.float32))
    buffers = []
    for k, rewards in enumerate(_step_rewards(demos)):
        obs, acts = demos.trajectory(k)
        ended = np.zeros(len(acts), bool)
        ended[-1] = True
        buffers.append(EpisodeBuffer(id=k, observations=_with_final_obs(obs), actions=acts, rewards=rewards,
                                     terminations=ended & (len(acts) < limit),
                                     truncations=ended & (len(acts) >= limit), infos={}))
    kwargs.setdefault("algorithm_name", f"simile-jax demonstrations of {meta['task']}")
    kwargs.setdefault("description", f"{demos.num_trajectories} expert trajectories of {meta['task']} (simile-jax)")
    kwargs.setdefault("data_format", "arrow")  # pyarrow (minari[arrow]); "hdf5" needs h5py
    return minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=observation_space,
                                              action_space=action_space, **kwargs)
