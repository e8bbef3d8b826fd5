"""benchmarks/profile_iteration.py: ops are attributed to the named stages of the iteration."""

import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import test_train  # noqa: E402

from benchmarks import profile_iteration  # noqa: E402
from simile_jax import train  # noqa: E402

env, demos = test_train.env, test_train.demos  # the small cartpole and its demos (fixtures)


def test_stage_of_reads_the_scope_path():
    assert profile_iteration.stage_of("jit(f)/while/body/closed_call/trpo/conjugate_gradient/while/dot") == \
        "trpo/conjugate_gradient"
    assert profile_iteration.stage_of("jit(f)/while/body/trpo/transpose(jvp(_MLP))/dot_general") == "trpo"
    assert profile_iteration.stage_of("jit(f)/while/body/value_fit/while/body/add") == "value_fit"
    assert profile_iteration.stage_of("jit(f)/while/body/rollout/while/body/tanh") == "rollout"
    assert profile_iteration.stage_of("jit(f)/while/body/reduce_sum") == "other"


def test_every_stage_of_the_iteration_has_ops(env, demos):
    """The compiled iteration holds ops in each named stage, so a profile can split it."""
    trainer = train.make_trainer(test_train.small_config(**test_train.SIMILE, fisher_fraction=0.5), env)
    state = jax.jit(trainer.init)(jax.random.key(0))
    text = jax.jit(trainer.iteration).lower(state, train.expert_data(demos, env)).compile().as_text()
    found = set(profile_iteration.op_stages(text).values())
    assert set(profile_iteration.STAGES) <= found, set(profile_iteration.STAGES) - found


def test_stage_seconds_skips_container_ops():
    events = [{"ph": "X", "name": "dot.1", "dur": 2000.0}, {"ph": "X", "name": "while.3", "dur": 9000.0},
              {"ph": "X", "name": "fusion.2", "dur": 500.0}, {"ph": "i", "name": "dot.1"}]
    stages = {"dot.1": "trpo", "while.3": "trpo", "fusion.2": "rollout"}
    assert profile_iteration.stage_seconds(events, stages) == {"trpo": 0.002, "rollout": 0.0005}


def test_on_a_gpu_only_kernels_count_matched_by_their_hlo_op():
    events = [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "M", "name": "process_name", "pid": 7, "args": {"name": "/device:GPU:0"}},
        {"ph": "X", "pid": 1, "name": "fusion.2", "dur": 9000.0},  # the host's launch: not counted
        {"ph": "X", "pid": 7, "name": "loop_add_fusion", "dur": 500.0, "args": {"hlo_op": "fusion.2"}},
        {"ph": "X", "pid": 7, "name": "gemm_kernel", "dur": 2000.0, "args": {"hlo_op": "dot.1"}},
        {"ph": "X", "pid": 7, "name": "memcpy", "dur": 100.0},
        {"ph": "X", "pid": 7, "name": "memcpy", "dur": 100.0},
    ]
    stages = {"dot.1": "trpo", "fusion.2": "rollout"}
    assert profile_iteration.device_pids(events) == {7}
    seconds = profile_iteration.stage_seconds(events, stages)
    assert seconds.keys() == {"trpo", "rollout", "unattributed"}
    assert (seconds["trpo"], seconds["rollout"]) == (0.002, 0.0005)
    assert abs(seconds["unattributed"] - 0.0002) < 1e-12
    assert profile_iteration.unattributed_names(events, stages) == [["memcpy", 2]]
