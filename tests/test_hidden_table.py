"""experiments/hidden_table.py: the t interval against a hand computation, and the table on a tiny folder."""

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import hidden_table  # noqa: E402


def test_mean_halfwidth_by_hand():
    # mean 2, sample std 1, t(0.975, 2) = 4.303: half-width 4.303 / sqrt(3)
    assert hidden_table.mean_halfwidth([1.0, 2.0, 3.0]) == f"2.000 +- {4.303 / math.sqrt(3):.3f}"
    assert hidden_table.mean_halfwidth([0.5, 0.5]) == "0.500 +- 0.000"
    with pytest.raises(ValueError, match="need 2 to 10 seeds"):
        hidden_table.mean_halfwidth([1.0])


def test_table_reads_runs_and_marks_missing(tmp_path, capsys):
    run = {
        "normalized_score": {"values": [0.9, 1.0]},
        "convergence": {"iterations_to_90": [10, -1]},
        "seconds_per_iteration": 1.5,
        "wall_seconds": 30.0,
        "shifted": {"masspole=0.5": {"expert_score": 200.0, "return": {"values": [190.0, 200.0]},
                                     "normalized_score": {"values": [0.9, 1.0]}}},
    }
    (tmp_path / "cartpole-po" / "gail").mkdir(parents=True)
    (tmp_path / "cartpole-po" / "gail" / "evaluation.json").write_text(json.dumps(run))
    hidden_table.main(tmp_path)
    out = capsys.readouterr().out
    cell = hidden_table.mean_halfwidth([0.9, 1.0])
    assert f"| GAIL | MLP / MLP / none | {cell} | not run |" in out
    assert "| IRL | MLP / MLP / none | not run | not run |" in out
    assert "cartpole-po GAIL: [10, -1], 1.50 s, 30 s in all" in out
    assert f"cartpole-po masspole=0.5 GAIL: expert 200.00, {cell} (returns 190.0, 200.0)" in out
