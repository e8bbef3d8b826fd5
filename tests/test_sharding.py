"""One code path for one device or many (docs/devices.md): the env batch sharded over a `Mesh`.

The multi-device side runs in a subprocess (tests/sharding_child.py) with
`XLA_FLAGS=--xla_force_host_platform_device_count=4`, which must be set before JAX starts: four
CPU devices, each holding 2 of the 8 envs. It checks the layout there (rollout leaves split along
the env axis, parameters replicated) and writes its final state; this process runs the same
GAIL+SIMILE run on one device meanwhile and compares.

Not bitwise: every mean over the batch (classifier and TRPO gradients, Fisher-vector products, KL,
advantages' normalisation, value regression, normaliser moments) becomes per-device partial sums
and an all-reduce, another order of float additions; TRPO's conjugate gradient and line search
amplify the 1e-7 rounding. Measured after 4 iterations: at most 3.7e-5 of a leaf's largest
magnitude (the policy head's kernel; 1.9e-5 before the value fit and Fisher drew from blocks of
envs, commit 2c1624b; the envs' own states and the evaluation returns equal; `pytest -rP` prints
it); the bound is 5x that.
"""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
import sharding_child

from simile_jax import assets, cli, envs, train

CHILD = Path(__file__).parent / "sharding_child.py"
RTOL = 2e-4  # of each leaf's largest magnitude


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="compares with 4 forced CPU devices")
def test_four_devices_equal_one_device(tmp_path):
    out = tmp_path / "four.npz"
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    child = subprocess.Popen([sys.executable, str(CHILD), str(out), "4"], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"))
    try:
        one = sharding_child.leaves(*sharding_child.run(devices=1))  # meanwhile, here on one device
        text, _ = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 0, text[-4000:]
    four = np.load(out)
    assert sorted(four.files) == sorted(one)
    worst, worst_leaf = 0.0, None
    for name, a in one.items():
        b = four[name]
        assert a.shape == b.shape and a.dtype == b.dtype, name
        if a.dtype.kind == "f" and a.size:
            diff, scale = float(np.max(np.abs(a - b))), float(np.max(np.abs(a)))
            assert diff <= RTOL * scale, (name, diff)
            if diff > worst * scale:
                worst, worst_leaf = diff / scale, name
        else:  # keys, counters, flags
            np.testing.assert_array_equal(a, b, err_msg=name)
    print(f"largest difference: {worst:.2g} of {worst_leaf}'s largest magnitude")  # shown by pytest -rP


def test_state_shardings_split_rollout_leaves_only():
    """The per-leaf layout follows the TrainState's fields: every rollout leaf [S, B, ...] along B, the rest
    replicated (from `jax.eval_shape`: nothing compiles)."""
    mesh = train.make_mesh(1)
    config = sharding_child.CONFIG
    env = envs.make("cartpole", episode_length=30)
    trainer = train.make_trainer(config.replace(method="rl", classifier="mlp", fusion="none"), env, mesh=mesh)
    state = jax.eval_shape(jax.vmap(trainer.init), jax.random.split(jax.random.key(0), 2))
    specs = train.state_shardings(state, mesh, env_axis=1)
    batch = jax.sharding.PartitionSpec(None, train.ENV_AXIS)
    rollout_specs = jax.tree.leaves(specs.rollout_state)
    assert len(rollout_specs) == len(jax.tree.leaves(state.rollout_state)) > 0
    assert all(s.spec == batch for s in rollout_specs)
    rest = jax.tree.leaves(specs.replace(rollout_state=()))
    assert rest and all(s.spec == jax.sharding.PartitionSpec() for s in rest)


def test_more_devices_than_visible_is_refused():
    with pytest.raises(ValueError, match="devices asked for"):
        train.make_mesh(jax.device_count() + 1)
    with pytest.raises(ValueError, match=">= 1"):
        train.make_mesh(0)


@pytest.mark.parametrize("command", ["train", "expert"])
def test_cli_devices_beyond_visible_is_one_line(command, tmp_path, capsys):
    out = tmp_path / "run"
    args = {"train": ["train", "--env", "cartpole", "--method", "gail", "--demos", str(assets.demos_path("cartpole"))],
            "expert": ["expert", "--env", "cartpole"]}[command]
    n = jax.device_count() + 1
    assert cli.main(args + ["--out", str(out), "--devices", str(n)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--devices: {n} devices asked for" in err, err
    assert not out.exists()
