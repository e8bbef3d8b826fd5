"""benchmarks/plots.py: which rows it draws, and that it writes the figures and their sources."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import plots  # noqa: E402

H100 = {"platform": "gpu", "kind": "NVIDIA H100 80GB HBM3", "count": 1}


def write(directory, name, date, rows, device=H100):
    (directory / name).write_text(json.dumps({"device": device, "date": date, "results": rows}))


def env_row(batch, steps_per_s, variant="raw"):
    return {"task": "hopper", "variant": variant, "batch_size": batch, "steps_per_s": steps_per_s}


def train_row(num_envs, seconds, method="rl", **settings):
    return {"task": "hopper", "method": method, "num_envs": num_envs, "rollout_length": 50, "hidden_size": 100,
            "seconds_per_iteration": seconds, "env_steps_per_second": num_envs * 50 / seconds, **settings}


def test_rows_of_the_device_newest_file_first_and_only_at_the_defaults(tmp_path):
    write(tmp_path, "env_throughput_h100_old.json", "2026-12-13T00:00", [env_row(4096, 1.0), env_row(16384, 2.0)])
    write(tmp_path, "env_throughput_h100.json", "2026-12-14T00:00", [env_row(4096, 3.0)])
    write(tmp_path, "env_throughput_cpu.json", "2026-12-15T00:00", [env_row(4096, 9.0)],
          device={"platform": "cpu", "kind": "cpu"})
    write(tmp_path, "train_throughput_h100.json", "2026-12-14T00:00",
          [train_row(4096, 1.0), train_row(16384, 2.0), train_row(16384, 5.0, devices=1),
           train_row(16384, 3.0, fisher_fraction=0.1), train_row(16384, 4.0, rollout_length=25)])
    write(tmp_path, "train_throughput_h100_chunk.json", "2026-12-14T00:00",
          [train_row(16384, 6.0, hidden_size=50, cpu_batch_chunk=64)])
    write(tmp_path, "train_throughput_cpu.json", "2026-12-14T00:00",
          [train_row(64, 7.0, hidden_size=50, cpu_batch_chunk=64)], device={"platform": "cpu", "kind": "cpu"})
    env_rows, train_rows = plots.load_rows(tmp_path, "H100")
    lines = plots.lines_by_num_envs(env_rows, train_rows)["hopper"]
    assert [p[:2] for p in lines["env (raw)"]] == [(4096, 3.0), (16384, 2.0)]  # 4096 from the newer file
    assert [p[:2] for p in lines["train: rl"]] == [(4096, 4096 * 50 / 1.0), (16384, 16384 * 50 / 2.0)]
    assert {p[2] for p in lines["train: rl"]} == {"train_throughput_h100.json"}
    by_length = plots.lines_by("rollout_length", train_rows)
    assert [p[:2] for p in by_length["hopper rl, 16384 envs"]] == [(25, 4.0), (50, 2.0)]
    # the CPU-only group size of a GPU row does not keep it from the figures
    by_width = plots.lines_by("hidden_size", train_rows)
    assert [p[:2] for p in by_width["hopper rl, 16384 envs"]] == [(50, 6.0), (100, 2.0)]
    _, cpu_rows = plots.load_rows(tmp_path, "cpu")
    assert plots.lines_by("hidden_size", cpu_rows) == {}  # on the CPU the group size counts
    env_rows, _ = plots.load_rows(tmp_path, "H100", since="2026-12-14")
    assert [r["batch_size"] for r in env_rows] == [4096]
    env_rows, _ = plots.load_rows(tmp_path, "cpu")
    assert [r["steps_per_s"] for r in env_rows] == [9.0]


def test_plot_writes_figures_and_names_their_sources(tmp_path, capsys):
    results = tmp_path / "results"
    results.mkdir()
    write(results, "env_throughput_h100.json", "2026-12-14T00:00", [env_row(4096, 1.0), env_row(16384, 2.0)])
    write(results, "train_throughput_h100.json", "2026-12-14T00:00", [train_row(16384, 2.0)])
    written = plots.plot(results, "H100", tmp_path / "figures")
    assert written == ["h100_num_envs.png"]
    assert (tmp_path / "figures" / "h100_num_envs.png").read_bytes()[:4] == b"\x89PNG"
    sources = (tmp_path / "figures" / "SOURCES_h100.md").read_text()
    assert "`h100_num_envs.png`: `results/env_throughput_h100.json`, `results/train_throughput_h100.json`" in sources
    out = capsys.readouterr().out
    assert "rollout_length: fewer than two values" in out and "hidden_size: fewer than two values" in out
