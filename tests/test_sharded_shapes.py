"""benchmarks/sharded_shapes.py on two forced CPU devices: the shapes docs/devices.md quotes. Every
product works on a device's share: LSTM steps of its 32 envs, value-fit minibatches of its 80 rows
(of 160), and with the Fisher on a quarter its 8 kept envs (of 16); no array of the rollout is
gathered whole. GAIL+SIMILE moves between devices only arrays the size of the classifier's per-step
scores (10 steps x 64 windows), around AdaBoost's fit over expert and policy windows together."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "sharded_shapes.py"


def test_shapes_on_two_forced_cpu_devices(tmp_path):
    out = tmp_path / "shapes.json"
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    subprocess.run([sys.executable, str(SCRIPT), "--out", str(out)], check=True, capture_output=True,
                   env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"))
    full, quarter, gail = json.loads(out.read_text())["results"]
    assert (full["fisher_fraction"], quarter["fisher_fraction"], full["devices"]) == (1.0, 0.25, 2)
    assert (full["method"], gail["method"]) == ("rl+lstm", "gail+simile")
    for row in (full, quarter):
        shapes = row["dot_output_shapes"]
        assert "f32[32,64]" in shapes  # an LSTM step over a device's 32 envs
        assert "f32[80,16]" in shapes and "f32[160,16]" not in shapes  # the value fit on a device's rows
        assert row["collectives"]["all-gather"] == 0 and row["collectives"]["all-reduce"] > 0
        assert row["moved_shapes"] == {}
    assert gail["collectives"]["all-gather"] == 0 and "f32[32,64]" in gail["dot_output_shapes"]
    for shapes in gail["moved_shapes"].values():
        for shape in shapes:
            assert math.prod(int(d) for d in re.findall(r"[0-9]+", shape.split("[")[1])) <= 10 * 64, shape
    assert "f32[8,64]" in quarter["dot_output_shapes"]  # an LSTM step of the Fisher over a device's 8 kept envs
    assert "f32[16,64]" not in quarter["dot_output_shapes"] and "f32[160,64]" not in quarter["dot_output_shapes"]
