"""experiments/pilot_table.py: its numbers on a tiny hand-made run folder (no training, no jax)."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import pilot_table  # noqa: E402


def _demos(path: Path, expert: float, random: float) -> Path:
    meta = json.dumps({"expert_score_mean": expert, "random_score_mean": random}).encode()
    np.savez(path, metadata_json=np.frombuffer(meta, np.uint8))
    return path


def _run(root: Path, name: str, curve: list[tuple[int, float, float]], entropy: float, done: bool,
         seed1: list[tuple[int, float, float]] = ()) -> Path:
    run = root / name
    run.mkdir()
    lines = ["seed,iteration,return_mean,return_std"] + [f"0,{i},{m},{s}" for i, m, s in curve]
    lines += [f"1,{i},{m},{s}" for i, m, s in seed1]
    (run / "eval_curve.csv").write_text("\n".join(lines) + "\n")
    (run / "metrics.csv").write_text(f"seed,iteration,entropy\n0,1,9.0\n0,2,{entropy}\n" +
                                     (f"1,2,{entropy + 2}\n" if seed1 else ""))
    if done:
        (run / "evaluation.json").write_text("{}")
    return run


def test_row_by_hand(tmp_path):
    # expert 100, random 0: normalised = return / 100; out of order rows are sorted by iteration
    run = _run(tmp_path, "hopper_gail", [(20, 50.0, 5.0), (10, 10.0, 1.0), (30, 95.0, 3.0), (40, 80.0, 4.0)],
               entropy=4.5, done=False)
    r = pilot_table.row(run, expert=100.0, random=0.0)
    assert r["seeds"] == 1 and r["iterations"] == 40 and not r["done"]
    assert r["final"] == (80.0, 4.0) and r["final_normalized"] == 0.8
    assert np.isclose(r["last3_normalized"], (0.5 + 0.95 + 0.8) / 3)
    assert r["best_normalized"] == 0.95 and r["iterations_to_90"] == 30
    assert r["entropy"] == 4.5 and r["effective_positions"] is None  # no checkpoints: not AdaBoost


def test_row_over_seeds_by_hand(tmp_path):
    # two seeds: means over seeds, spread over the seeds' means, only iterations both have reached
    run = _run(tmp_path, "hopper_gail", [(10, 10.0, 1.0), (20, 60.0, 9.0), (30, 70.0, 9.0)], entropy=4.0,
               done=False, seed1=[(20, 40.0, 9.0), (10, 30.0, 1.0)])
    r = pilot_table.row(run, expert=100.0, random=0.0)
    assert r["seeds"] == 2 and r["iterations"] == 20
    assert r["final"] == (50.0, 10.0) and r["final_normalized"] == 0.5
    assert np.isclose(r["last3_normalized"], (0.2 + 0.5) / 2) and r["best_normalized"] == 0.5
    assert r["iterations_to_90"] == -1 and r["entropy"] == 5.0


def test_main_prints_the_tasks_runs(tmp_path, capsys):
    demos = _demos(tmp_path / "demos.npz", expert=200.0, random=-100.0)
    root = tmp_path / "runs"
    root.mkdir()
    _run(root, "hopper_gail", [(10, 50.0, 2.0), (20, 80.0, 2.0)], entropy=3.0, done=True)
    _run(root, "walker2d_gail", [(10, 0.0, 1.0)], entropy=3.0, done=True)  # another task: left out
    assert pilot_table.main([str(root), "--task", "hopper", "--demos", str(demos)]) == 0
    out = capsys.readouterr().out
    assert "expert 200.0, random -100.0" in out
    assert "| hopper_gail | 1 | 20 | 80 +- 2 | 0.600 | 0.550 | 0.600 | -1 | 3.00 | - |" in out
    assert "walker2d" not in out


def test_classifier_blocks_by_hand(tmp_path):
    run = tmp_path / "hopper_gail-simile"
    run.mkdir()
    rows = ["seed,iteration,classifier/policy_accuracy,classifier/expert_accuracy,reward_mean,entropy",
            "0,1,0.5,0.7,1.0,4.0", "1,1,0.7,0.9,3.0,2.0", "0,41,0.9,0.8,0.5,1.0", "0,45,1.0,1.0,0.25,3.0"]
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    blocks = pilot_table.classifier_blocks(run)
    assert [b for b, _ in blocks] == [(1, 1), (41, 45)]  # the last iteration logged in each block
    assert blocks[0][1] == {"classifier/policy_accuracy": 0.6, "classifier/expert_accuracy": 0.8,
                            "reward_mean": 2.0, "entropy": 3.0}
    assert blocks[1][1]["reward_mean"] == 0.375
    text = pilot_table.classifier_table([run])
    assert "| hopper_gail-simile | 41-45 | 0.950 | 0.900 | - | 0.375 | 2.000 |" in text


def test_seed_folders_grouped_as_one_run(tmp_path, capsys):
    # the same two seeds as test_row_over_seeds_by_hand, one folder each: the same row
    demos = _demos(tmp_path / "demos.npz", expert=100.0, random=0.0)
    root = tmp_path / "runs"
    root.mkdir()
    _run(root, "hopper_gail", [(10, 10.0, 1.0), (20, 60.0, 9.0), (30, 70.0, 9.0)], entropy=4.0, done=True)
    _run(root, "hopper_gail-seed1", [(20, 40.0, 9.0), (10, 30.0, 1.0)], entropy=6.0, done=True)
    r = pilot_table.row([root / "hopper_gail", root / "hopper_gail-seed1"], expert=100.0, random=0.0)
    assert r["run"] == "hopper_gail" and r["seeds"] == 2 and r["iterations"] == 20 and r["done"]
    assert r["final"] == (50.0, 10.0) and r["entropy"] == 5.0
    _run(root, "hopper_irl", [(10, 20.0, 2.0)], entropy=3.0, done=False)  # a folder without seed siblings
    assert pilot_table.main([str(root), "--task", "hopper", "--demos", str(demos), "--group-seeds"]) == 0
    out = capsys.readouterr().out
    assert "| hopper_gail | 2 | 20 | 50 +- 10 | 0.500 |" in out and "| hopper_irl | 1 | 10 (running) | 20 +- 2 |" in out


def test_a_seed_folder_alone_keeps_its_name(tmp_path):
    run = _run(tmp_path, "hopper_gail-seed1", [(10, 10.0, 1.0)], entropy=4.0, done=True)
    assert pilot_table.row(run, expert=100.0, random=0.0)["run"] == "hopper_gail-seed1"


def test_several_folders_make_one_table_naming_each_runs_folder(tmp_path, capsys):
    demos = _demos(tmp_path / "demos.npz", expert=100.0, random=0.0)
    for root, value in (("pilot_gpu", 30.0), ("pilot_cpu", 70.0)):
        (tmp_path / root).mkdir()
        _run(tmp_path / root, "hopper_gail", [(10, value, 1.0)], entropy=4.0, done=True)
    args = [str(tmp_path / "pilot_gpu"), str(tmp_path / "pilot_cpu"), "--task", "hopper", "--demos", str(demos)]
    assert pilot_table.main(args + ["--classifier"]) == 0
    out = capsys.readouterr().out
    assert "| pilot_gpu/hopper_gail | 1 | 10 | 30 +- 1 | 0.300 |" in out
    assert "| pilot_cpu/hopper_gail | 1 | 10 | 70 +- 1 | 0.700 |" in out
