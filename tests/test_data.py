"""Tests of simile_jax.data: the Demos container, the .npz format, the split and the recorders."""

from __future__ import annotations

import hashlib
import os
import pathlib
from types import SimpleNamespace

import data_corpus
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simile_jax import data
from simile_jax.data import (
    DemoFileNotFoundError,
    DemoFormatError,
    Demos,
    Metadata,
    demos_from_arrays,
    expert_stats,
    from_gymnasium,
    load_demos,
    make_metadata,
    save_demos,
    split_indices,
    train_test_split,
    validate_demos,
)

FAST = settings(deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow])


def _snapshot(path: pathlib.Path):
    """What a load must leave alone: content hash, size and mtime of a file (or a dir listing)."""
    if not os.path.lexists(path):
        return None
    if path.is_dir():
        return ("dir", sorted(p.name for p in path.iterdir()))
    stat = path.stat()
    return (hashlib.sha256(path.read_bytes()).hexdigest(), stat.st_size, stat.st_mtime_ns)


def _random_demos(
    rng: np.random.Generator, k: int, t_max: int, obs_size: int, action_size: int, discrete: bool
):
    lengths = rng.integers(1, t_max + 1, size=k)
    lengths[rng.integers(k)] = t_max
    obs_list = [rng.normal(size=(n, obs_size)) for n in lengths]
    if discrete:
        act_list = [rng.integers(0, action_size, size=n) for n in lengths]
    else:
        act_list = [rng.normal(size=(n, action_size)) for n in lengths]
    rew_list = [rng.normal(size=n) for n in lengths]
    meta = {
        "task": "toy",
        "episode_length": t_max + 3,
        "action_size": action_size,
        "discrete": discrete,
        "seed": 1,
    }
    return demos_from_arrays(obs_list, act_list, rew_list, meta), (obs_list, act_list, rew_list)


def _assert_same(a: Demos, b: Demos):
    for name in ("obs", "actions", "mask", "lengths", "returns"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.metadata == b.metadata


# --------------------------------------------------------------------------------------------------
# The malformed corpus


def test_corpus_is_large_and_distinct(tmp_path):
    cases = data_corpus.CASES
    assert len(cases) >= 30
    assert len({c.name for c in cases}) == len(cases)
    contents = []
    for case in cases:
        sub = tmp_path / case.name
        sub.mkdir()
        path = case.make(sub)
        if path.is_file():
            contents.append(path.read_bytes())
    assert len(contents) >= 30
    # every file differs, except those that differ only in the `task` they are loaded with
    task_cases = sum(c.task is not None for c in cases)
    assert len(set(contents)) >= len(contents) - task_cases


@pytest.mark.parametrize("discrete", [True, False])
def test_corpus_base_files_are_valid(tmp_path, discrete):
    path = data_corpus.write_valid(tmp_path, discrete)
    demos = load_demos(path)
    arrays = data_corpus.valid_arrays(discrete)
    np.testing.assert_array_equal(demos.obs, arrays["obs"])
    np.testing.assert_array_equal(demos.actions, arrays["actions"])
    np.testing.assert_array_equal(demos.lengths, arrays["lengths"])
    task = "cartpole" if discrete else "pendulum"
    assert load_demos(path, task=task).metadata["task"] == task


@pytest.mark.parametrize("case", data_corpus.CASES, ids=lambda c: c.name)
def test_malformed_file_is_rejected(tmp_path, case):
    path = case.make(tmp_path)
    before = _snapshot(path)
    with pytest.raises(DemoFormatError) as info:
        load_demos(path, task=case.task)
    message = str(info.value)
    assert info.value.field == case.field
    assert f"field '{case.field}'" in message
    assert str(path) in message
    assert "expected" in message and "found" in message
    assert _snapshot(path) == before  # never modified or deleted
    assert not (tmp_path / data_corpus.MARKER_NAME).exists()  # no pickle ran


def test_pickle_payload_is_live_but_never_runs_in_load_demos(tmp_path):
    """The corpus' pickle would run code if unpickled (checked with allow_pickle=True), and
    load_demos never runs it."""
    case = next(c for c in data_corpus.CASES if c.name == "pickled_object_obs")
    guarded, live = tmp_path / "guarded", tmp_path / "live"
    guarded.mkdir()
    live.mkdir()
    with pytest.raises(DemoFormatError, match="pickle"):
        load_demos(case.make(guarded))
    assert not (guarded / data_corpus.MARKER_NAME).exists()
    with np.load(case.make(live), allow_pickle=True) as npz:
        npz["obs"]
    assert (live / data_corpus.MARKER_NAME).read_text() == "pwned"


def test_missing_file_error_is_also_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        load_demos(tmp_path / "nope.npz")
    assert isinstance(info.value, DemoFileNotFoundError)
    assert isinstance(info.value, ValueError)


def test_metadata_as_0d_string_is_accepted(tmp_path):
    arrays = data_corpus.valid_arrays()
    arrays["metadata_json"] = np.array(arrays["metadata_json"].tobytes().decode())
    path = tmp_path / "str_meta.npz"
    path.write_bytes(data_corpus.npz_bytes(arrays))
    assert load_demos(path).metadata["task"] == "cartpole"


def test_float64_and_int64_are_converted(tmp_path):
    arrays = data_corpus.valid_arrays()
    arrays.update(
        obs=arrays["obs"].astype(np.float64),
        actions=arrays["actions"].astype(np.uint8),
        lengths=arrays["lengths"].astype(np.int64),
        returns=arrays["returns"].astype(np.float64),
    )
    path = tmp_path / "wide.npz"
    path.write_bytes(data_corpus.npz_bytes(arrays))
    demos = load_demos(path)
    assert (demos.obs.dtype, demos.actions.dtype, demos.lengths.dtype, demos.returns.dtype) == (
        np.float32,
        np.int32,
        np.int32,
        np.float32,
    )
    assert demos.mask.dtype == np.float32


def test_env_like_task_with_matching_spaces_loads(tmp_path):
    path = data_corpus.write_valid(tmp_path)
    env = SimpleNamespace(name="cartpole", observation_size=4, action_size=2, discrete=True)
    assert load_demos(path, task=env).num_trajectories == 3
    with pytest.raises(TypeError, match="Env-like"):
        load_demos(path, task=object())


@FAST
@given(
    mutation=st.one_of(
        st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(1, 255)),
        st.tuples(st.just("truncate"), st.integers(0, 10**6), st.just(0)),
    ),
    compressed=st.booleans(),
)
def test_corrupted_bytes_raise_only_demo_format_error(tmp_path_factory, mutation, compressed):
    """Any byte flip or truncation either still loads or raises DemoFormatError (never anything
    else), and leaves the file as it was."""
    directory = tmp_path_factory.mktemp("fuzz")
    if compressed:
        path = save_demos(directory / "c.npz", load_demos(data_corpus.write_valid(directory)))
    else:
        path = data_corpus.write_valid(directory)
    content = bytearray(path.read_bytes())
    kind, position, xor = mutation
    position %= len(content)
    if kind == "flip":
        content[position] ^= xor
    else:
        del content[position:]
    path.write_bytes(bytes(content))
    before = _snapshot(path)
    try:
        demos = load_demos(path)
    except DemoFormatError as e:
        assert str(path) in str(e) and e.field
    else:
        validate_demos(demos)
    assert _snapshot(path) == before


# --------------------------------------------------------------------------------------------------
# Saving and loading


@pytest.mark.parametrize("discrete", [True, False])
def test_round_trip_is_exact(tmp_path, discrete):
    demos, _ = _random_demos(np.random.default_rng(0), 4, 7, 3, 2, discrete)
    path = save_demos(tmp_path / "demos.npz", demos)
    loaded = load_demos(path, task="toy")
    _assert_same(demos, loaded)
    with np.load(path, allow_pickle=False) as npz:
        assert set(npz.files) == {"obs", "actions", "lengths", "returns", "metadata_json"}
        assert npz["metadata_json"].dtype == np.uint8


@FAST
@given(
    k=st.integers(1, 6),
    t_max=st.integers(1, 9),
    obs_size=st.integers(1, 5),
    action_size=st.integers(1, 4),
    discrete=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_round_trip_property(tmp_path_factory, k, t_max, obs_size, action_size, discrete, seed):
    demos, (obs_list, act_list, rew_list) = _random_demos(
        np.random.default_rng(seed), k, t_max, obs_size, action_size, discrete
    )
    path = save_demos(tmp_path_factory.mktemp("rt") / "d.npz", demos)
    loaded = load_demos(path)
    _assert_same(demos, loaded)
    for i in range(k):
        obs_i, act_i = loaded.trajectory(i)
        np.testing.assert_array_equal(obs_i, np.asarray(obs_list[i], np.float32))
        np.testing.assert_array_equal(act_i, np.asarray(act_list[i]).astype(act_i.dtype))
        np.testing.assert_allclose(loaded.returns[i], np.sum(rew_list[i]), rtol=1e-6, atol=1e-6)


def test_save_refuses_to_overwrite(tmp_path):
    demos, _ = _random_demos(np.random.default_rng(0), 3, 4, 2, 2, True)
    path = save_demos(tmp_path / "d.npz", demos)
    before = _snapshot(path)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_demos(path, demos)
    assert _snapshot(path) == before
    other, _ = _random_demos(np.random.default_rng(1), 2, 4, 2, 2, True)
    save_demos(path, other, overwrite=True)
    _assert_same(load_demos(path), other)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]  # no temporary files left


def test_save_failure_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    demos, _ = _random_demos(np.random.default_rng(0), 3, 4, 2, 2, True)
    path = save_demos(tmp_path / "d.npz", demos)
    before = _snapshot(path)

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        save_demos(path, demos, overwrite=True)
    assert _snapshot(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]


def test_save_validates(tmp_path):
    demos, _ = _random_demos(np.random.default_rng(0), 3, 4, 2, 2, True)
    bad = demos.replace(actions=np.full_like(demos.actions, 5) * demos.mask.astype(np.int32))
    with pytest.raises(DemoFormatError, match="'actions'"):
        save_demos(tmp_path / "bad.npz", bad)
    wrong_mask = demos.replace(mask=np.ones_like(demos.mask))
    with pytest.raises(DemoFormatError, match="'mask'"):
        save_demos(tmp_path / "bad.npz", wrong_mask)
    assert list(tmp_path.iterdir()) == []


def test_load_leaves_valid_file_untouched(tmp_path):
    demos, _ = _random_demos(np.random.default_rng(0), 3, 4, 2, 2, False)
    path = save_demos(tmp_path / "d.npz", demos)
    before = _snapshot(path)
    for _ in range(3):
        load_demos(path)
    with pytest.raises(DemoFormatError):
        load_demos(path, task="another")
    assert _snapshot(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]


# --------------------------------------------------------------------------------------------------
# The container


def test_demos_properties_and_metadata():
    demos, _ = _random_demos(np.random.default_rng(0), 5, 6, 3, 2, True)
    assert demos.num_trajectories == 5
    assert demos.max_length == 6
    assert demos.num_steps == int(demos.lengths.sum()) == int(demos.mask.sum())
    meta = demos.metadata
    assert isinstance(meta, Metadata)
    assert meta["format_version"] == 1 and meta["observation_size"] == 3
    assert hash(meta) == hash(Metadata(meta.to_dict()))
    assert meta == meta.to_dict()
    with pytest.raises(TypeError):
        meta["task"] = "x"  # read-only
    with pytest.raises(ValueError):
        Metadata(x=float("nan"))
    assert Metadata(x=np.int64(3), y=np.float32(0.5))["x"] == 3
    assert "task='toy'" in repr(demos)


def test_demos_is_a_pytree_that_jit_does_not_recompile():
    demos, _ = _random_demos(np.random.default_rng(0), 4, 6, 3, 2, True)
    traces = []

    @jax.jit
    def steps(d: Demos):
        traces.append(1)
        return d.num_steps, jnp.sum(d.obs * d.mask[..., None])

    n1, s1 = steps(demos)
    other, _ = _random_demos(np.random.default_rng(1), 4, 6, 3, 2, True)
    other = other.replace(metadata=demos.metadata)
    n2, _ = steps(other)
    assert len(traces) == 1
    assert int(n1) == demos.num_steps and int(n2) == other.num_steps
    np.testing.assert_allclose(s1, demos.obs.sum(), rtol=1e-5)
    leaves = jax.tree_util.tree_leaves(demos)
    assert len(leaves) == 5  # metadata is static


def test_make_metadata_and_from_padded():
    meta = make_metadata(
        task="t",
        episode_length=10,
        observation_size=2,
        action_size=3,
        discrete=True,
        expert_score_mean=1.0,
        expert_score_std=0.0,
        seed=0,
        note="extra fields are kept",
    )
    assert meta["note"] == "extra fields are kept"
    obs = np.zeros((2, 3, 2))
    demos = Demos.from_padded(obs, np.zeros((2, 3), np.int64), [3, 1], [1.0, 2.0], meta)
    np.testing.assert_array_equal(demos.mask, [[1, 1, 1], [1, 0, 0]])
    with pytest.raises(DemoFormatError, match="'lengths'"):
        Demos.from_padded(obs, np.zeros((2, 3), np.int64), [4, 1], [1.0, 2.0], meta)
    with pytest.raises(TypeError):
        make_metadata(**{**meta.to_dict(), "format_version": 1})


def test_demos_from_arrays_pads_and_sums():
    obs = [np.ones((3, 2)), 2 * np.ones((1, 2))]
    actions = [np.array([0, 1, 2]), np.array([1])]
    rewards = [np.array([1.0, 2.0, 3.0]), np.array([-1.0])]
    meta = {"task": "t", "episode_length": 5, "action_size": 3, "discrete": True, "seed": 4}
    demos = demos_from_arrays(obs, actions, rewards, meta)
    assert demos.obs.shape == (2, 3, 2) and demos.actions.shape == (2, 3)
    np.testing.assert_array_equal(demos.obs[1], [[2, 2], [0, 0], [0, 0]])
    np.testing.assert_array_equal(demos.actions, [[0, 1, 2], [1, 0, 0]])
    np.testing.assert_array_equal(demos.returns, [6.0, -1.0])
    assert demos.metadata["expert_score_mean"] == 2.5 and demos.metadata["expert_score_std"] == 3.5
    assert demos_from_arrays(obs, actions, rewards, meta, max_length=4).max_length == 4
    with pytest.raises(ValueError, match="one entry per trajectory"):
        demos_from_arrays(obs, actions[:1], rewards, meta)
    with pytest.raises(DemoFormatError, match="'actions'"):
        demos_from_arrays(obs, [np.array([0, 1]), np.array([1])], rewards, meta)
    with pytest.raises(DemoFormatError, match="'metadata.task'"):
        demos_from_arrays(obs, actions, rewards, {k: v for k, v in meta.items() if k != "task"})


# --------------------------------------------------------------------------------------------------
# Split and statistics


def test_split_is_deterministic_disjoint_and_pinned():
    train, test = split_indices(10, 0.7, seed=0)
    # pinned: np.random.RandomState(0).permutation(10) = [2 8 4 9 1 6 7 3 0 5]
    np.testing.assert_array_equal(train, [1, 2, 4, 6, 7, 8, 9])
    np.testing.assert_array_equal(test, [0, 3, 5])
    assert [len(split_indices(k)[0]) for k in (2, 3, 5, 10, 25, 240)] == [1, 2, 4, 7, 18, 168]
    with pytest.raises(ValueError, match="at least 2"):
        split_indices(1)
    with pytest.raises(ValueError, match="train_fraction"):
        split_indices(10, 1.0)


@FAST
@given(k=st.integers(2, 300), fraction=st.floats(0.01, 0.99), seed=st.integers(0, 2**31 - 1))
def test_split_property(k, fraction, seed):
    train, test = split_indices(k, fraction, seed)
    again = split_indices(k, fraction, seed)
    np.testing.assert_array_equal(train, again[0])
    np.testing.assert_array_equal(test, again[1])
    assert len(train) >= 1 and len(test) >= 1
    assert not set(train) & set(test)
    assert sorted([*train, *test]) == list(range(k))
    expected = min(max(fraction * k, 1), k - 1)  # round to nearest, clipped to [1, K - 1]
    assert abs(len(train) - expected) <= 0.5 + 1e-6


def test_train_test_split_by_trajectory():
    demos, _ = _random_demos(np.random.default_rng(0), 10, 6, 3, 2, True)
    train, test = train_test_split(demos, 0.7, seed=3)
    assert (train.num_trajectories, test.num_trajectories) == (7, 3)
    train_idx, test_idx = train.metadata["split"]["indices"], test.metadata["split"]["indices"]
    assert train.metadata["split"]["part"] == "train" and test.metadata["split"]["part"] == "test"
    assert sorted(train_idx + test_idx) == list(range(10))
    np.testing.assert_array_equal(train.obs, demos.obs[train_idx])
    np.testing.assert_array_equal(test.actions, demos.actions[test_idx])
    np.testing.assert_array_equal(test.returns, demos.returns[test_idx])
    validate_demos(train)
    validate_demos(test)
    again = train_test_split(demos, 0.7, seed=3)
    _assert_same(train, again[0])
    two, _ = _random_demos(np.random.default_rng(0), 2, 3, 1, 2, True)
    assert [p.num_trajectories for p in train_test_split(two)] == [1, 1]


def test_expert_stats_over_real_steps_only():
    demos, (obs_list, _, _) = _random_demos(np.random.default_rng(0), 6, 8, 3, 2, True)
    flat = np.concatenate(obs_list).astype(np.float32)
    mean, std = expert_stats(demos)
    assert mean.dtype == std.dtype == np.float32
    np.testing.assert_allclose(mean, flat.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, flat.std(0) + 1e-3, rtol=1e-5, atol=1e-6)
    constant = demos.replace(obs=np.zeros_like(demos.obs))
    assert np.all(expert_stats(constant)[1] == np.float32(1e-3))


# --------------------------------------------------------------------------------------------------
# Recording from gymnasium


def _cartpole_policy(obs: np.ndarray) -> int:
    """Push in the direction the pole is falling (its angular velocity)."""
    return int(obs[3] > 0)


def test_from_gymnasium_cartpole(tmp_path):
    demos = from_gymnasium("CartPole-v1", _cartpole_policy, num_trajectories=3, seed=5)
    k, t_max = demos.num_trajectories, demos.max_length
    assert k == 3 and demos.obs.shape == (3, t_max, 4) and demos.actions.shape == (3, t_max)
    assert demos.actions.dtype == np.int32 and demos.obs.dtype == np.float32
    assert t_max == int(demos.lengths.max()) and np.all(demos.lengths <= 500)
    np.testing.assert_array_equal(demos.returns, demos.lengths.astype(np.float32))  # +1 per step
    np.testing.assert_array_equal(demos.mask.sum(1), demos.lengths)
    meta = demos.metadata
    assert (meta["task"], meta["episode_length"], meta["observation_size"]) == ("CartPole-v1", 500, 4)
    assert (meta["action_size"], meta["discrete"], meta["seed"]) == (2, True, 5)
    assert meta["expert_score_mean"] == pytest.approx(float(demos.returns.mean()))
    validate_demos(
        demos, task=SimpleNamespace(name="CartPole-v1", observation_size=4, action_size=2, discrete=True)
    )

    # step t pairs the observation seen with the action then taken: replaying reproduces trajectory 0
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=5)
    obs_0, act_0 = demos.trajectory(0)
    for t in range(int(demos.lengths[0])):
        np.testing.assert_array_equal(np.float32(obs), obs_0[t])
        assert act_0[t] == _cartpole_policy(obs)
        obs, _, terminated, truncated, _ = env.step(int(act_0[t]))
    assert terminated or truncated
    env.close()

    again = from_gymnasium("CartPole-v1", _cartpole_policy, num_trajectories=3, seed=5)
    np.testing.assert_array_equal(again.obs, demos.obs)
    path = save_demos(tmp_path / "cartpole.npz", demos)
    _assert_same(load_demos(path, task="CartPole-v1"), demos)


def test_from_gymnasium_continuous_with_max_steps_and_own_env():
    env = gym.make("Pendulum-v1")
    demos = from_gymnasium(env, lambda o: np.array([-2.0 * o[2]]), 2, seed=1, max_steps=20, task="pendulum")
    assert demos.obs.shape == (2, 20, 3) and demos.actions.shape == (2, 20, 1)
    assert demos.actions.dtype == np.float32
    np.testing.assert_array_equal(demos.lengths, [20, 20])
    assert demos.metadata["episode_length"] == 20 and demos.metadata["task"] == "pendulum"
    assert demos.metadata["discrete"] is False and demos.metadata["action_size"] == 1
    assert np.all(demos.returns < 0)
    env.reset()  # the caller's env is left open
    env.close()


def test_from_gymnasium_rejects_bad_policies_and_spaces():
    with pytest.raises(ValueError, match="integer"):
        from_gymnasium("CartPole-v1", lambda o: 0.5, 1)
    with pytest.raises(ValueError, match="outside"):
        from_gymnasium("CartPole-v1", lambda o: 2, 1)
    with pytest.raises(ValueError, match="floats"):
        from_gymnasium("Pendulum-v1", lambda o: np.zeros(2), 1, max_steps=3)
    with pytest.raises(ValueError, match="num_trajectories"):
        from_gymnasium("CartPole-v1", _cartpole_policy, 0)
    env = gym.make("CartPole-v1", max_episode_steps=None).unwrapped
    with pytest.raises(ValueError, match="max_steps"):
        from_gymnasium(env, _cartpole_policy, 1)
    env.close()


@pytest.mark.parametrize("path", sorted(pathlib.Path(__file__).parents[1].glob("experiments/demos/*.npz")),
                         ids=lambda p: p.name)
def test_committed_mujoco_demos_load_and_match_their_task(path):
    """Every file of experiments/demos validates as its task's (the file's stem names it): the
    paper's K trajectories (`methods.TASK_DEFAULTS`: 25; humanoid 240, a file too large to commit
    that `simile-jax demos` makes there) whose mean return is the recorded expert score, from a task
    with a shipped expert."""
    from simile_jax import assets, methods

    task = path.stem
    demos = data.load_demos(path, task=task)
    assert demos.obs.shape[0] == methods.TASK_DEFAULTS[task].num_trajectories
    assert demos.metadata["expert_score_mean"] == pytest.approx(float(np.mean(demos.returns)), rel=1e-5)
    assert (assets.expert_path(task.removesuffix("-po")) / "policy.json").exists()
