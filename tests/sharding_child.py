"""One small GAIL+SIMILE run of tests/test_sharding.py, on the devices this process sees.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/sharding_child.py OUT.npz 4

writes the final state's leaves (`leaf_00012`, typed keys as their key data) and the evaluation
returns to OUT.npz, after checking that the state really is laid out over the devices: the rollout
leaves split along the env axis, everything else replicated. test_sharding.py imports `run` for
its own one-device side, so both sides are the same run but for the devices.
"""

import sys

import jax
import numpy as np

from simile_jax import assets, data, envs, runner, train

CONFIG = train.TrainConfig(method="gail", policy="lstm", classifier="lstm", fusion="adaboost", num_envs=8,
                           rollout_length=10, num_iterations=4, eval_every=2, eval_episodes=2, hidden_size=16,
                           value_epochs=1, value_minibatches=2)
SEEDS = 2


def run(devices):
    """(state, metrics) of the run on `devices` (see `runner.run_training`), 2 chunks of 2 iterations."""
    env = envs.make("cartpole", episode_length=30)
    demos, _ = data.train_test_split(data.load_demos(assets.demos_path("cartpole")))
    return runner.run_training(CONFIG, env, demos, seeds=SEEDS, seed=3, log=lambda *_: None, devices=devices)


def leaves(state, metrics) -> dict:
    """Numpy arrays of the state's leaves (keys as key data) and the evaluation returns."""
    out = {}
    for i, x in enumerate(jax.tree.leaves(state)):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        out[f"leaf_{i:05d}"] = np.asarray(x)
    out["eval_return"] = np.asarray(metrics["eval"]["eval/return_mean"])
    return out


def check_layout(state, num_devices: int) -> None:
    """Rollout leaves [S, B, ...] split along B over `num_devices`; parameters and the rest replicated."""
    core = state.rollout_state.env_state.obs  # [S, B, O]
    assert len(core.sharding.device_set) == num_devices, core.sharding
    shard_shapes = {s.data.shape for s in core.addressable_shards}
    assert shard_shapes == {(SEEDS, CONFIG.num_envs // num_devices) + core.shape[2:]}, shard_shapes
    carry = jax.tree.leaves(state.rollout_state.carry)[0]  # LSTM h [S, B, H]
    assert {s.data.shape[1] for s in carry.addressable_shards} == {CONFIG.num_envs // num_devices}
    for x in jax.tree.leaves(state.policy_params) + jax.tree.leaves(state.classifier_state) + [state.iteration]:
        assert len(x.sharding.device_set) == num_devices and x.sharding.is_fully_replicated, x.sharding


def main(out: str, num_devices: int) -> None:
    assert jax.device_count() == num_devices, (jax.device_count(), num_devices)
    try:  # a batch that does not split evenly is refused before anything compiles
        runner.run_training(train.TrainConfig(method="rl", num_envs=num_devices + 2), envs.make("cartpole"), None,
                            seeds=1, devices=num_devices)
    except ValueError as err:
        assert "multiple of the number of devices" in str(err), err
    else:
        raise AssertionError("num_envs not a multiple of the devices was accepted")
    state, metrics = run(num_devices)
    check_layout(state, num_devices)
    np.savez(out, **leaves(state, metrics))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
