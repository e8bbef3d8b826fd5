"""benchmarks/scaling.py: device counts, the efficiency against one device, and one run over two
forced CPU devices (the program, not the scaling: both share this machine's cores)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import scaling  # noqa: E402

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "scaling.py"


def test_default_device_counts():
    assert scaling.default_device_counts(1) == [1]
    assert scaling.default_device_counts(4) == [1, 2, 4]
    assert scaling.default_device_counts(6) == [1, 2, 4, 6]


def test_efficiency_against_one_device_by_hand():
    rows = [{"task": "ant", "method": "gail+simile", "devices": n, "env_steps_per_second": s}
            for n, s in ((1, 100.0), (2, 180.0), (4, 340.0))]
    rows.append({"task": "humanoid", "method": "gail+simile", "devices": 2, "env_steps_per_second": 50.0})
    got = [r["efficiency"] for r in scaling.add_efficiency(rows)]
    assert got[:3] == pytest.approx([1.0, 0.9, 0.85])
    assert got[3] is None  # no one-device row of humanoid


def test_more_devices_than_visible_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        scaling.main(["--tasks", "cartpole", "--devices", "1", "999"])
    assert exit_info.value.code == 2
    assert "--devices [999]" in capsys.readouterr().err


def test_two_forced_cpu_devices(tmp_path):
    out = tmp_path / "scaling.json"
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    subprocess.run([sys.executable, str(SCRIPT), "--tasks", "cartpole", "--methods", "rl", "--envs-per-device", "4",
                    "--rollout-length", "10", "--iterations", "1", "--repeats", "1", "--out", str(out)],
                   check=True, capture_output=True, env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"))
    result = json.loads(out.read_text())
    assert result["device"]["count"] == 2 and "scaling.py" in result["command"]
    rows = result["results"]
    assert [(r["devices"], r["num_envs"], r["envs_per_device"]) for r in rows] == [(1, 4, 4), (2, 8, 4)]
    assert rows[0]["efficiency"] == 1.0
    one, two = (r["env_steps_per_second"] for r in rows)
    assert rows[1]["efficiency"] == pytest.approx(two / (2 * one))
