"""The AdaBoost alphas of a training run, read from its last intact checkpoint.

    python3 experiments/run_alphas.py RUN        # RUN: a `simile-jax train --out` folder

Writes `RUN/alphas.json`: the iteration, the alphas `[seeds, W]` (one per step of the classifier
window) and the per-step reward weights `alpha / mean(alpha)` that `fusion_reward="alpha"` gives
the policy (docs/simile.md).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from simile_jax import adaboost, checkpoint


def run_alphas(run: Path) -> dict:
    steps = [s for s in checkpoint.steps_in(run / "checkpoints")
             if checkpoint.verify(run / "checkpoints" / str(s)) is None]
    if not steps:
        raise SystemExit(f"{run}/checkpoints holds no intact checkpoint; train with checkpoints kept")
    step_dir = run / "checkpoints" / str(max(steps))
    meta = json.loads((step_dir / "run" / "metadata").read_text())
    if meta["config"].get("fusion") != "adaboost":
        raise SystemExit(f"{run} was trained with fusion={meta['config'].get('fusion')!r}: no alphas to read")
    state = ocp.PyTreeCheckpointer().restore(str((step_dir / "state").resolve()))
    index = [path for path, _, _ in meta["state"]].index(".classifier_state.alphas")
    alphas = np.asarray(state[f"{index:05d}"], np.float64)  # checkpoint items are named by leaf index
    weights = np.asarray(jax.vmap(adaboost.step_weights)(alphas), np.float64)  # per seed
    return {"iteration": max(steps), "alphas": alphas.round(4).tolist(), "step_weights": weights.round(3).tolist(),
            "command": "python3 experiments/run_alphas.py " + str(run)}


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    result = run_alphas(Path(sys.argv[1]))
    (Path(sys.argv[1]) / "alphas.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
