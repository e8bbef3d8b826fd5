"""benchmarks/gpu_batch.sh's grid parts (`R`, `RC`), with a stand-in `python3` that writes what
`simile-jax reproduce` would: device time is too scarce to find a broken path there."""

import json
import os
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# `reproduce --tasks T --methods M... --out DIR ...`: every method checkpointed at 25, `DONE` finished
FAKE_REPRODUCE = r'''#!/usr/bin/env bash
out=; task=; methods=()
while [ $# -gt 0 ]; do
  case $1 in
    --out) out=$2; shift ;;
    --tasks) task=$2; shift ;;
    --methods) shift; while [ $# -gt 0 ] && [[ $1 != --* ]]; do methods+=("$1"); shift; done; continue ;;
  esac; shift
done
mkdir -p "$out"; echo "reproduce into $out: $task ${methods[*]} on ${JAX_PLATFORMS:-default} $*"
runs=
for m in "${methods[@]}"; do
  mkdir -p "$out/$task/$m/checkpoints/25"; echo step > "$out/$task/$m/checkpoints/25/state"
  echo '{"calls": []}' > "$out/$task/$m/checkpoints/calls.json"
  printf 'seed,iteration\n0,25\n' > "$out/$task/$m/metrics.csv"
  [ "$m" = "$DONE" ] && runs="{\"path\": \"$task/$m\"}"
done
printf '{\n  "runs": [%s]\n}\n' "$runs" > "$out/index.json"
'''


@pytest.fixture
def sandbox(tmp_path):
    if shutil.which("tar") is None or shutil.which("timeout") is None:
        pytest.skip("needs tar and timeout")
    (tmp_path / "bin").mkdir()
    fake = tmp_path / "bin" / "python3"
    fake.write_text(FAKE_REPRODUCE)
    fake.chmod(0o755)
    for d in ("out", "state", "tmp"):
        (tmp_path / d).mkdir()
    env = {**os.environ, "PATH": f"{tmp_path / 'bin'}:{os.environ['PATH']}", "OUT": str(tmp_path / "out"),
           "STATE": str(tmp_path / "state"), "GRID_TMP": str(tmp_path / "tmp"),
           "RUNLOG": str(tmp_path / "run.log"), "DONE": "gail"}
    return tmp_path, env


def _gpu_batch(env, *args):
    return subprocess.run(["bash", "benchmarks/gpu_batch.sh", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=60)


def test_r_returns_the_results_and_only_unfinished_runs_checkpoints(sandbox):
    """A fresh machine starts from the committed folder and the checkpoint tars of $STATE."""
    tmp, env = sandbox
    step = tmp / "grid" / "hopper" / "gail+simile" / "checkpoints" / "10"
    step.mkdir(parents=True)
    (step / "state").write_text("committed")
    with tarfile.open(tmp / "state" / "grid_hopper_gail-simile_checkpoint.tar", "w") as t:
        t.add(tmp / "grid", arcname="grid")
    done = _gpu_batch(env, "R", "hopper", "gail gail+simile", "5")
    assert (tmp / "tmp" / "grid" / "hopper" / "gail+simile" / "checkpoints" / "10" / "state").read_text() == "committed"
    assert done.returncode == 0, done.stderr
    out = tmp / "out"
    assert sorted(p.name for p in out.iterdir()) == ["grid_hopper_gail-simile_checkpoint.tar", "grid_results.tar",
                                                      "run.log"]
    with tarfile.open(out / "grid_hopper_gail-simile_checkpoint.tar") as t:
        assert sorted(t.getnames()) == ["grid/hopper/gail+simile/checkpoints/25",
                                        "grid/hopper/gail+simile/checkpoints/25/state",
                                        "grid/hopper/gail+simile/checkpoints/calls.json"]
    with tarfile.open(out / "grid_results.tar") as t:
        names = t.getnames()
    assert "table1_gpu/index.json" in names and "table1_gpu/hopper/gail/metrics.csv" in names
    assert not any("checkpoints" in n for n in names)
    assert "--checkpoint-without-envs" in (out / "run.log").read_text()


def test_rc_runs_a_c_library_program_on_the_cpu_beside_the_gpus(sandbox):
    tmp, env = sandbox
    done = _gpu_batch(env, "RC", "hopper", "gail+simile", "walker2d", "gail irl", "5")
    assert done.returncode == 0, done.stderr
    out = tmp / "out"
    names = {p.name for p in out.iterdir()}
    assert {"grid_results.tar", "gridc_results.tar", "gridc_walker2d_irl_checkpoint.tar", "run.log",
            "runc.log"} <= names and "gridc_walker2d_gail_checkpoint.tar" not in names
    line = (out / "runc.log").read_text()
    assert "--backend mujoco" in line and "on cpu" in line and "--checkpoint-without-envs" not in line
    with tarfile.open(out / "gridc_results.tar") as t:
        assert "table1_gpuhost_mujoco/index.json" in t.getnames()
    index = json.loads((tmp / "tmp" / "gridc" / "index.json").read_text())
    assert index["runs"] == [{"path": "walker2d/gail"}]
