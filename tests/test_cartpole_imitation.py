"""End to end on the CPU: from the shipped CartPole demonstrations, GAIL and GAIL+SIMILE reach a
true return >= 190 of 200 and BC >= 150 (issue: "On cartpole on the CPU, in CI")."""

import jax
import numpy as np
import pytest
from conftest import OPTIMISED

from simile_jax import assets, bc, data, envs, methods, train


@pytest.fixture(scope="module")
def setup():
    env = envs.make("cartpole")
    demos = data.load_demos(assets.demos_path("cartpole"), task=env)
    return env, demos, *data.train_test_split(demos)


@pytest.mark.parametrize("method", ["gail", "gail+simile"])
def test_gail_reaches_expert(setup, method):
    env, demos, train_demos, _ = setup
    config = train.TrainConfig(**methods.method_switches(method), num_envs=100, rollout_length=50,
                               num_iterations=15, eval_every=5, eval_episodes=16,
                               expert_score=float(demos.metadata["expert_score_mean"]))
    # the longest run of the suite (seeds 0-2 all reach 200 by iteration 10-15 with either method)
    train_fn = jax.jit(train.make_train(config, env), compiler_options=OPTIMISED)
    _, metrics = train_fn(jax.random.key(0), train.expert_data(train_demos, env))
    curve = np.asarray(metrics["eval"]["eval/return_mean"])
    assert curve.max() >= 190.0, f"{method} eval curve {curve}"
    assert curve[-1] >= 190.0, f"{method} eval curve {curve}"


def test_bc_reaches_150(setup):
    env, _, train_demos, test_demos = setup
    _, fn = bc.make_bc(bc.BCConfig(num_steps=1000), env, train_demos, test_demos)
    _, metrics = jax.jit(fn)(jax.random.key(0))
    assert float(metrics["eval/return_mean"]) >= 150.0
