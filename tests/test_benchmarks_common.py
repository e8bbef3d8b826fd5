"""benchmarks/common.py: every result file names the code it measured."""

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402


def test_result_file_names_device_versions_command_date_commit_and_xla_flags(tmp_path, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_enable_command_buffer=")
    monkeypatch.delenv("SIMILE_JAX_COMMIT", raising=False)
    path = common.write_results(str(tmp_path / "r.json"), [{"x": 1}], config={"a": 2})
    payload = json.loads(Path(path).read_text())
    assert list(payload)[:6] == ["device", "versions", "command", "date", "commit", "xla_flags"]
    assert payload["xla_flags"] == "--xla_gpu_enable_command_buffer="
    assert payload["results"] == [{"x": 1}] and payload["config"] == {"a": 2}
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True)
    if head.returncode == 0:  # a git checkout (CI's clean clone is one)
        assert payload["commit"].removesuffix("+dirty") == head.stdout.strip()


def test_commit_named_in_the_environment_wins_over_git(monkeypatch):
    """$SIMILE_JAX_COMMIT names the commit of a copied tree (the GPU machine's .git is another's or
    none), in benchmark files and in the library's own result files alike; without it and without
    git, none."""
    from simile_jax import outputs

    monkeypatch.setenv("SIMILE_JAX_COMMIT", "abc123")
    assert common.source_commit() == "abc123" and outputs.source_commit() == "abc123"

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(common.subprocess, "run", no_git)
    monkeypatch.delenv("SIMILE_JAX_COMMIT")
    assert common.source_commit() is None


def test_env_state_size_counts_the_bytes_of_a_vmapped_reset():
    import jax

    from benchmarks import env_state_size
    from simile_jax import envs

    env = envs.make("cartpole")
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 5))
    assert env_state_size.state_bytes("cartpole", 5) == sum(x.nbytes for x in jax.tree.leaves(states)) > 0


def test_learned_state_bytes_is_what_a_checkpoint_without_envs_stores(tmp_path):
    """The estimate equals the bytes of the state leaves that `run_training(checkpoint_envs=False)`
    writes for a real run (cartpole gail+simile, 2 seeds of 4 envs)."""
    from benchmarks import env_state_size
    from simile_jax import assets, checkpoint, data, envs, methods, runner, train

    env = envs.make("cartpole")
    config = train.TrainConfig(num_envs=4, rollout_length=8, num_iterations=1, eval_every=1, eval_episodes=1,
                               **methods.method_switches("gail+simile"))
    runner.run_training(config, env, data.load_demos(assets.demos_path("cartpole")), seeds=2,
                        checkpoint_dir=tmp_path, checkpoint_envs=False, log=lambda *_: None)
    with checkpoint.Checkpoints(tmp_path) as ck:
        state, _, _ = ck.read(1)
    stored = sum(x.nbytes for x in state.values())
    assert env_state_size.learned_state_bytes("cartpole", "gail+simile", 2, 4, rollout_length=8) == stored > 0


def test_train_throughput_counts_every_vmapped_seed():
    """`train_throughput --seeds 2`: one program of two seeds, whose env steps/s count both."""
    from benchmarks import train_throughput
    from simile_jax import envs

    env = envs.make("cartpole")
    row = train_throughput.bench(env, None, "rl", num_envs=4, rollout_length=5, iterations=1, repeats=1,
                                 hidden_size=8, seeds=2)
    assert row["seeds"] == 2
    assert row["env_steps_per_second"] == 2 * 4 * 5 / row["seconds_per_iteration"]
