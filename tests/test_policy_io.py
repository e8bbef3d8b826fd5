"""Tests of simile_jax.policy_io: bitwise round trips, refusals to overwrite, and clear load errors."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from simile_jax import assets, networks, normalizer, policy_io
from simile_jax.policy_io import PolicyFileError

CASES = {
    "mlp-discrete": dict(kind="mlp", observation_size=4, action_size=2, discrete=True, hidden_size=8),
    "lstm-continuous": dict(kind="lstm", observation_size=3, action_size=2, discrete=False, hidden_size=6),
}


def bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def make(case, seed=0):
    spec = CASES[case]
    policy = networks.make_policy(
        spec["kind"], spec["observation_size"], spec["action_size"], spec["discrete"], spec["hidden_size"]
    )
    rng = np.random.default_rng(seed)
    params = jax.tree.map(
        lambda x: jnp.asarray(rng.normal(size=x.shape), x.dtype), policy.init(jax.random.key(seed))
    )
    obs = rng.normal(size=(100, spec["observation_size"])) * 3.0 + 1.0
    stats = normalizer.update_stats(
        normalizer.init_stats(spec["observation_size"]), jnp.asarray(obs, jnp.float32)
    )
    return policy, params, stats, spec


def save(directory, case, seed=0, task="cartpole", **kw):
    _, params, stats, spec = make(case, seed)
    return policy_io.save_policy(directory, params, stats, task=task, **spec, **kw), params, stats


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A saved mlp policy: (folder, params, stats). Tests that damage it work on copies."""
    folder = tmp_path_factory.mktemp("policies") / "mlp"
    return save(folder, "mlp-discrete", extra={"trained_by": "test", "iterations": 3})


def copy_of(saved, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(saved[0], dst)
    return dst


def one_line(err):
    msg = str(err.value)
    assert "\n" not in msg and msg
    return msg


@pytest.mark.parametrize("case", list(CASES))
def test_round_trip_is_bitwise(case, tmp_path):
    folder, params, stats = save(tmp_path / "p", case, task="pendulum-ish")
    policy, params2, stats2, meta = policy_io.load_policy(folder)
    bitwise_equal(params2, params)
    bitwise_equal(stats2, stats)
    spec = CASES[case]
    for k, v in spec.items():
        assert meta[k] == v
    assert meta["task"] == "pendulum-ish" and "simile_jax_version" in meta
    # the loaded policy is the same function
    orig = make(case)[0]
    obs = jnp.ones((2, 3, spec["observation_size"]))
    prev = jnp.zeros((2, 3), jnp.int32) if spec["discrete"] else jnp.zeros((2, 3, spec["action_size"]))
    reset = jnp.ones((2, 3))
    bitwise_equal(
        policy.sequence(params2, policy.initial_carry(3), obs, prev, reset),
        orig.sequence(params, orig.initial_carry(3), obs, prev, reset),
    )
    assert policy.recurrent == (spec["kind"] == "lstm")


def test_meta_file_and_extra(saved):
    folder = saved[0]
    meta = json.loads((folder / policy_io.POLICY_FILE).read_text())
    assert meta["trained_by"] == "test" and meta["iterations"] == 3
    assert policy_io.read_policy_meta(folder) == meta
    assert (folder / "params").is_dir()
    assert not (folder / (policy_io.POLICY_FILE + ".tmp")).exists()


def test_save_refuses_a_folder_holding_a_policy(saved):
    folder, params, stats = saved
    before = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    _, other, other_stats, spec = make("mlp-discrete", seed=5)
    with pytest.raises(FileExistsError, match="already holds a policy"):
        policy_io.save_policy(folder, other, other_stats, task="cartpole", **spec)
    after = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    assert after == before  # nothing touched
    bitwise_equal(policy_io.load_policy(folder)[1], params)


def test_save_into_an_existing_folder_without_a_policy(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    _, params, _ = save(folder, "mlp-discrete")
    assert (folder / "notes.txt").read_text() == "keep me"
    bitwise_equal(policy_io.load_policy(folder)[1], params)


def test_load_missing_folder(tmp_path):
    with pytest.raises(PolicyFileError, match="is not a policy folder: policy.json is missing") as err:
        policy_io.load_policy(tmp_path / "nowhere")
    assert str(tmp_path / "nowhere") in one_line(err)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(PolicyFileError, match="policy.json is missing"):
        policy_io.load_policy(empty)


def test_load_garbled_json(saved, tmp_path):
    folder = copy_of(saved, tmp_path)
    (folder / "policy.json").write_text('{"task": "cartpole", "kind": ')
    with pytest.raises(PolicyFileError, match="is not valid JSON") as err:
        policy_io.load_policy(folder)
    one_line(err)


@pytest.mark.parametrize(
    "text,message",
    [
        ("{}", "is incomplete: it lacks task, kind, hidden_size"),
        ('{"task": "cartpole", "kind": "mlp"}', "is incomplete: it lacks hidden_size, observation_size"),
        ("[1, 2]", "is not a JSON object"),
    ],
)
def test_load_incomplete_meta(saved, tmp_path, text, message):
    folder = copy_of(saved, tmp_path)
    (folder / "policy.json").write_text(text)
    with pytest.raises(PolicyFileError, match=message) as err:
        policy_io.load_policy(folder)
    one_line(err)


def test_load_without_params(saved, tmp_path):
    folder = copy_of(saved, tmp_path)
    shutil.rmtree(folder / "params")
    with pytest.raises(PolicyFileError, match="does not hold the policy its policy.json describes") as err:
        policy_io.load_policy(folder)
    one_line(err)


@pytest.mark.parametrize("field,value", [("hidden_size", 16), ("kind", "lstm"), ("kind", "gru")])
def test_load_meta_that_does_not_match_the_params(saved, tmp_path, field, value):
    folder = copy_of(saved, tmp_path)
    meta = json.loads((folder / "policy.json").read_text())
    meta[field] = value
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="does not hold the policy") as err:
        policy_io.load_policy(folder)
    one_line(err)


def test_load_corrupt_checkpoint(saved, tmp_path):
    folder = copy_of(saved, tmp_path)
    (folder / "params" / "manifest.ocdbt").write_bytes(b"garbage")
    with pytest.raises(PolicyFileError, match="does not hold the policy") as err:
        policy_io.load_policy(folder)
    one_line(err)


def test_task_mismatch(saved):
    with pytest.raises(PolicyFileError, match="holds a policy for 'cartpole', not 'acrobot'") as err:
        policy_io.load_policy(saved[0], task="acrobot")
    one_line(err)
    assert policy_io.load_policy(saved[0], task="cartpole")[3]["task"] == "cartpole"


def test_policy_file_error_is_a_value_error():
    assert issubclass(PolicyFileError, ValueError)


def test_final_policies_per_seed_are_replaced_whole(tmp_path):
    """outputs.save_final_policies: one folder per seed, bitwise; a second write replaces the first."""
    from simile_jax import envs, outputs

    env = envs.make("cartpole")
    policy = networks.make_policy("mlp", 4, 2, True, 8)
    keys = jax.random.split(jax.random.key(0), 3)
    stats = jax.vmap(lambda _: normalizer.init_stats(4))(keys)
    for params in (jax.vmap(policy.init)(keys), jax.vmap(policy.init)(keys[::-1])):
        paths = outputs.save_final_policies(tmp_path, params, stats, task="cartpole", env=env, kind="mlp",
                                           hidden_size=8, method="gail")
        for i, path in enumerate(paths):
            _, loaded, _, meta = policy_io.load_policy(path, task="cartpole")
            expected = jax.tree.map(lambda x: np.asarray(x[i]), params)
            jax.tree.map(np.testing.assert_array_equal, loaded, expected)
            assert meta["seed_index"] == i and meta["trained_by"] == "gail"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policies"]


@pytest.mark.parametrize("task", sorted(p.name for p in (assets.ASSETS / "experts").iterdir()))
def test_every_shipped_expert_loads_for_its_task(task):
    """Each expert under simile_jax/assets/experts loads with the task's shapes and says how it was made."""
    from simile_jax import envs

    _, _, _, meta = policy_io.load_policy(assets.expert_path(task), task=task)
    env = envs.make(task)
    assert (meta["observation_size"], meta["action_size"]) == (env.observation_size, env.action_size)
    assert meta["trained_by"] == "trpo"
    assert (assets.expert_path(task) / "evaluation.json").exists()


def test_lstm_policy_without_prev_action_round_trips(tmp_path):
    """`prev_action=False` is written to policy.json and read back: the loaded policy has the
    smaller input (w_x [O, 4H]) and restores bitwise; policies with the input write no such key."""
    policy = networks.make_policy("lstm", 3, 2, False, 6, prev_action=False)
    params = policy.init(jax.random.key(0))
    stats = normalizer.init_stats(3)
    spec = dict(kind="lstm", observation_size=3, action_size=2, discrete=False, hidden_size=6)
    folder = policy_io.save_policy(tmp_path / "p", params, stats, task="t", **spec, prev_action=False)
    loaded, params2, _, meta = policy_io.load_policy(folder)
    assert meta["prev_action"] is False
    bitwise_equal(params2, params)
    assert params2["torso"]["w_x"].shape == (3, 24)
    with_input = policy_io.save_policy(tmp_path / "q", *make("lstm-continuous")[1:3], task="t",
                                       **CASES["lstm-continuous"])
    assert "prev_action" not in policy_io.read_policy_meta(with_input)
