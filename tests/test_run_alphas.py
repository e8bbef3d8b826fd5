"""experiments/run_alphas.py: the alphas read back from a run's checkpoint are the run's own."""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import run_alphas  # noqa: E402
from simile_jax import assets, cli  # noqa: E402


def tiny_run(out, method):
    argv = ["train", "--env", "cartpole", "--method", method, "--demos", str(assets.demos_path("cartpole")),
            "--out", str(out), "--iterations", "4", "--eval-every", "2", "--num-envs", "8",
            "--rollout-length", "10", "--classifier-window", "5", "--hidden-size", "16",
            "--eval-episodes", "2", "--seeds", "2"]
    assert cli.main(argv) == 0


def test_alphas_match_the_last_iterations_step_weights(tmp_path):
    tiny_run(tmp_path / "run", "gail+simile")
    result = run_alphas.run_alphas(tmp_path / "run")
    assert result["iteration"] == 4
    alphas, weights = np.asarray(result["alphas"]), np.asarray(result["step_weights"])
    assert alphas.shape == (2, 5) and np.all(alphas >= 0)
    assert np.ptp(weights, axis=1).min() > 0.01  # uneven weights, so the comparison below can fail
    with open(tmp_path / "run" / "metrics.csv") as f:
        last = [r for r in csv.DictReader(f) if r["iteration"] == "4"]
    for seed, row in enumerate(last):
        np.testing.assert_allclose(weights[seed].max(), float(row["classifier/step_weight_max"]), atol=2e-3)
        np.testing.assert_allclose(weights[seed].min(), float(row["classifier/step_weight_min"]), atol=2e-3)


def test_a_run_without_fusion_is_refused(tmp_path):
    tiny_run(tmp_path / "run", "gail")
    with pytest.raises(SystemExit, match="fusion='none'"):
        run_alphas.run_alphas(tmp_path / "run")
    with pytest.raises(SystemExit, match="no intact checkpoint"):
        run_alphas.run_alphas(tmp_path)
