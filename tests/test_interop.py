"""simile_jax.interop: demonstrations to and from imitation's trajectories / HF dataset and Minari.

Each round trip runs on small demonstrations made here (nothing downloaded); the tests of a
format skip when its optional package (`pip install 'simile-jax[interop]'`) is missing.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from simile_jax import data, envs, interop
from tests.cartpole_helpers import cartpole_metadata


def small_demos():
    """Three CartPole trajectories of 5, 7 and 200 steps (the last reaches the time limit)."""
    rng = np.random.default_rng(0)
    lengths = (5, 7, 200)
    return data.demos_from_arrays([rng.normal(size=(n, 4)).astype(np.float32) for n in lengths],
                                  [rng.integers(0, 2, n) for n in lengths], [np.ones(n) for n in lengths],
                                  cartpole_metadata())


def assert_same_steps(a: data.Demos, b: data.Demos):
    assert a.num_trajectories == b.num_trajectories
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_allclose(a.returns, b.returns, rtol=1e-6)


def test_from_imitation_trajectories_drops_the_final_observation():
    demos = small_demos()
    trajectories = []
    for k in range(demos.num_trajectories):
        obs, acts = demos.trajectory(k)
        final = np.full((1, 4), 99.0, np.float32)  # the observation after the last action
        trajectories.append(SimpleNamespace(obs=np.concatenate([obs, final]), acts=acts,
                                            rews=np.ones(len(acts), np.float32)))
    back = interop.from_imitation(trajectories, envs.make("cartpole"))
    assert_same_steps(back, demos)
    assert back.metadata["task"] == "cartpole" and back.metadata["expert_score_mean"] == pytest.approx(212 / 3)
    with pytest.raises(ValueError, match="no rewards"):
        interop.from_imitation([SimpleNamespace(obs=trajectories[0].obs, acts=trajectories[0].acts, rews=None)],
                               envs.make("cartpole"))
    with pytest.raises(data.DemoFormatError):  # acrobot observes 6 values
        interop.from_imitation(trajectories, envs.make("acrobot"))


def test_imitation_dataset_round_trip(tmp_path):
    datasets = pytest.importorskip("datasets")
    demos = small_demos()
    dataset = interop.to_imitation_dataset(demos)
    assert dataset.column_names == ["obs", "acts", "infos", "terminal", "rews"]
    assert dataset["terminal"] == [True, True, False]
    first = dataset.with_format("numpy")[0]
    assert np.asarray(first["obs"]).shape == (6, 4) and np.asarray(first["acts"]).shape == (5,)
    dataset.save_to_disk(str(tmp_path / "trajectories"))
    assert isinstance(datasets.load_from_disk(str(tmp_path / "trajectories")), datasets.Dataset)
    assert_same_steps(interop.from_imitation_dataset(tmp_path / "trajectories", envs.make("cartpole")), demos)
    with pytest.raises(ValueError, match="lacks the column"):
        interop.from_imitation_dataset(datasets.Dataset.from_dict({"obs": [[[0.0] * 4]]}), envs.make("cartpole"))


def test_minari_round_trip(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    demos = small_demos()
    dataset = interop.to_minari(demos, "simile/cartpole-test-v0")
    episodes = list(dataset.iterate_episodes())
    assert [len(e.actions) for e in episodes] == [5, 7, 200]
    assert [bool(e.terminations[-1]) for e in episodes] == [True, True, False]
    assert [bool(e.truncations[-1]) for e in episodes] == [False, False, True]
    assert_same_steps(interop.from_minari(minari.load_dataset("simile/cartpole-test-v0"), envs.make("cartpole")), demos)
