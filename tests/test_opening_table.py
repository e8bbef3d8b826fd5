"""experiments/opening_table.py: cells against hand computations on tiny results folders."""

import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import opening_table  # noqa: E402
from simile_jax import report  # noqa: E402


def _folder(root: Path, runs: list[tuple[str, str, list[float], str]]) -> Path:
    """A results folder whose index.json holds `(task, method, normalised values, device)` runs."""
    root.mkdir()
    index = [{"task": t, "method": m, "path": f"{t}/{m}",
              "summary": {"normalized_score": {"values": v}, "expert_score": 100.0, "random_score": 0.0,
                          "final_return": {"mean": 0.0, "std": 0.0, "values": [0.0] * len(v)},
                          "environment": {"device": d}}}
             for t, m, v, d in runs]
    (root / "index.json").write_text(json.dumps({"runs": index}))
    return root


def test_device_names():
    assert opening_table.device_name({"environment": {"device": "cpu:cpu"}}) == "CPU"
    assert opening_table.device_name({"environment": {"device": "gpu:NVIDIA H100 80GB HBM3"}}) == "H100"
    assert opening_table.device_name({"environment": {"device": "gpu:NVIDIA H200"}}) == "H200"
    assert opening_table.device_name({"environment": {"device": "cpu:cpu"}, "backend": "mujoco"}) == "CPU, MuJoCo C"
    calls = [{"device": "gpu:NVIDIA H100 80GB HBM3"}, {"device": "gpu:NVIDIA H200"}, {"device": "gpu:NVIDIA H200"}]
    assert opening_table.device_name({"environment": {"device": "gpu:NVIDIA H200"}, "calls": calls}) == "H100+H200"


def test_paper_normalized_by_hand():
    # Hopper GAIL 3560.85, expert 3571.38, random 14.47 (anchors/simile_table1.csv)
    assert math.isclose(report.paper_normalized("hopper", "gail"), (3560.85 - 14.47) / (3571.38 - 14.47))
    assert report.paper_normalized("hopper", "gail+simile") is None  # illegible in the paper


def test_first_folder_wins_and_missing_cells_say_so(tmp_path):
    gpu = _folder(tmp_path / "grid", [("hopper", "gail", [0.5, 0.7, 0.6], "gpu:NVIDIA H200")])
    cpu = _folder(tmp_path / "cpu", [("hopper", "gail", [0.1, 0.1], "cpu:cpu"),
                                     ("hopper", "bc", [0.2, 0.4], "cpu:cpu")])
    (cpu / "mean_action.jsonl").write_text("".join(
        json.dumps({"policy": f"x/cpu/hopper/bc/policies/seed_{i}", "env": "hopper", "return_mean": r}) + "\n"
        for i, r in enumerate([90.0, 70.0])))
    found = opening_table.collect([gpu, cpu])
    text = opening_table.table(found)
    # mean 0.6, sample std 0.1, t(0.975, 2) = 4.3027: half-width 4.3027 * 0.1 / sqrt(3) = 0.248
    bc = "| hopper | **0.300** +- 1.271 (return 0 +- 0; mean action 0.800); paper 0.947; `cpu`, CPU, 2 seeds |"
    assert bc in text
    assert "**0.600** +- 0.248 (return 0 +- 0); paper 0.997; `grid`, H200, 3 seeds" in text
    assert "| cartpole | not run; paper 0.874 |" in text
    assert text.count("\n") == 9  # header, rule, 8 tasks


def test_a_run_still_going_shows_its_iterations(tmp_path):
    """A run with metrics.csv rows but no index entry is "running"; a finished run elsewhere wins."""
    gpu = _folder(tmp_path / "grid", [("hopper", "irl", [0.5, 0.5], "gpu:NVIDIA H100")])
    cpu = _folder(tmp_path / "cpu", [])
    for task, method in (("hopper", "gail"), ("hopper", "irl")):
        (cpu / task / method).mkdir(parents=True)
        (cpu / task / method / "metrics.csv").write_text("seed,iteration,loss\n0,25,1\n1,25,1\n0,50,1\n1,50,1\n")
    found = opening_table.collect([gpu, cpu])
    going = opening_table.running([gpu, cpu], found)
    assert going == {("hopper", "gail"): (50, "cpu")}
    text = opening_table.table(found, going)
    assert "running, 50 iterations so far; paper 0.997; `cpu` |" in text
    assert "`grid`, H100, 2 seeds" in text
