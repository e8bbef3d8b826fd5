"""Where a CPU GAIL iteration goes: ms per iteration with one inner loop at a time cut to 1 step.

    python3 benchmarks/iteration_breakdown.py

CartPole GAIL from the shipped demonstrations, 100 envs x 50 steps, timed by `train_throughput.bench`
(median of 5 samples of 3 iterations after a warm-up), one line per variant. Indicative only (it
prints and writes no result file): see benchmarks/NOTES.md.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.train_throughput import bench  # noqa: E402
from simile_jax import assets, data, envs  # noqa: E402

VARIANTS = {"defaults": {}, "cg_iters=1": {"cg_iters": 1}, "value_epochs=1": {"value_epochs": 1},
            "classifier_steps=1": {"classifier_steps": 1}, "backtrack_iters=1": {"backtrack_iters": 1}}


def main() -> None:
    env = envs.make("cartpole")
    demos, _ = data.train_test_split(data.load_demos(assets.demos_path("cartpole"), task=env))
    for name, changes in VARIANTS.items():
        row = bench(env, demos, "gail", num_envs=100, rollout_length=50, iterations=3, repeats=5, hidden_size=100,
                    **changes)
        print(f"{name:20s} {1000 * row['seconds_per_iteration']:6.1f} ms/iter", flush=True)


if __name__ == "__main__":
    main()
