"""Where a CPU GAIL iteration goes: ms per iteration with one inner loop at a time cut to 1 step.

    python3 benchmarks/iteration_breakdown.py

CartPole GAIL, 100 envs x 50 steps, median of 5 samples of 3 iterations each, one line per variant.
Indicative only (prints, writes no result file): see benchmarks/NOTES.md.
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from simile_jax import assets, data, envs, train  # noqa: E402

VARIANTS = {"defaults": {}, "cg_iters=1": {"cg_iters": 1}, "value_epochs=1": {"value_epochs": 1},
            "classifier_steps=1": {"classifier_steps": 1}, "backtrack_iters=1": {"backtrack_iters": 1}}


def seconds_per_iteration(config: train.TrainConfig, env, demos, iterations: int = 3, samples: int = 5) -> float:
    trainer = train.make_trainer(config, env, demos)
    state = jax.jit(trainer.init)(jax.random.key(0))
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: trainer.iteration(c), s, None, iterations))
    compiled = run.lower(state).compile()
    jax.block_until_ready(compiled(state))
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(state))
        times.append((time.perf_counter() - t0) / iterations)
    return float(np.median(times))


def main() -> None:
    env = envs.make("cartpole")
    demos, _ = data.train_test_split(data.load_demos(assets.demos_path("cartpole"), task=env))
    for name, changes in VARIANTS.items():
        config = train.TrainConfig(method="gail", num_envs=100, rollout_length=50, num_iterations=3, eval_every=3,
                                   **changes)
        print(f"{name:20s} {1000 * seconds_per_iteration(config, env, demos):6.1f} ms/iter", flush=True)


if __name__ == "__main__":
    main()
