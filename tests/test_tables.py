"""benchmarks/tables.py: which MLP/LSTM pairs it lists and the ratios it prints."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import tables  # noqa: E402


def _train(method, seconds, steps, **extra):
    return {"task": "ant", "method": method, "num_envs": 4096, "rollout_length": 50, "hidden_size": 100,
            "lstm_unroll": 1, "fisher_fraction": 0.1, "seconds_per_iteration": seconds,
            "env_steps_per_second": steps, "cpu_batch_chunk": 64, "devices": None, **extra}


def _write(path, kind, date, results, commit="0123456789abcdef"):
    path.write_text(json.dumps({"device": {"platform": "gpu", "kind": kind}, "date": date, "commit": commit,
                                "results": results}))


def test_pairs_from_one_file_at_the_defaults_against_the_newest_raw_limit(tmp_path):
    _write(tmp_path / "train_throughput_a.json", "NVIDIA H100", "2026-12-18T10:00",
           [_train("rl", 0.5, 400_000.0), _train("rl+lstm", 0.55, 360_000.0),
            _train("rl+lstm", 0.45, 1.0, lstm_unroll=4),  # not at the defaults: left out
            _train("gail", 0.9, 1.0)])
    _write(tmp_path / "train_throughput_b.json", "NVIDIA H100", "2026-12-17T10:00",  # older: listed first
           [_train("rl", 0.5, 400_000.0), _train("rl+lstm", 0.6, 1.0)])
    _write(tmp_path / "train_throughput_lone.json", "NVIDIA H100", "2026-12-18T11:00", [_train("rl", 0.5, 1.0)])
    _write(tmp_path / "train_throughput_h200.json", "NVIDIA H200", "2026-12-18T10:00",
           [_train("rl", 0.1, 1.0), _train("rl+lstm", 0.1, 1.0)])
    raw = {"task": "ant", "variant": "raw", "batch_size": 4096, "steps_per_s": 500_000.0, "cpu_batch_chunk": None}
    _write(tmp_path / "env_throughput_old.json", "NVIDIA H100", "2026-12-01", [dict(raw, steps_per_s=1.0)])
    _write(tmp_path / "env_throughput_new.json", "NVIDIA H100", "2026-12-02",
           [raw, dict(raw, variant="wrapped", steps_per_s=2.0)])
    lines = tables.table(tmp_path, "H100").splitlines()
    assert lines[:2] == tables.HEADER and len(lines) == 4
    assert lines[2].startswith("| ant | 4096 | 0.1 | 0.500 | 0.600 | +20.0% |")
    assert lines[3] == ("| ant | 4096 | 0.1 | 0.500 | 0.550 | +10.0% | 400K | 360K | 500K | 0.80 | 0.72 "
                        "| 2026-12-18, 0123456 | train_throughput_a.json, env_throughput_new.json |")
    assert len(tables.table(tmp_path, "H100", since="2026-12-18").splitlines()) == 3
    assert "not measured" in tables.table(tmp_path, "H200").splitlines()[2]
