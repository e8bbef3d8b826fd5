"""benchmarks/sharded_shapes.py on two forced CPU devices: the shapes docs/devices.md quotes (per-device
LSTM steps of 32 envs; the value fit's minibatches of the whole batch and, with the Fisher on a quarter,
its 16 kept envs on every device). When those stages are drawn per device, this test changes with the docs."""

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "sharded_shapes.py"


def test_shapes_on_two_forced_cpu_devices(tmp_path):
    out = tmp_path / "shapes.json"
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    subprocess.run([sys.executable, str(SCRIPT), "--out", str(out)], check=True, capture_output=True,
                   env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"))
    full, quarter = json.loads(out.read_text())["results"]
    assert (full["fisher_fraction"], quarter["fisher_fraction"], full["devices"]) == (1.0, 0.25, 2)
    for row in (full, quarter):
        assert "f32[32,64]" in row["dot_output_shapes"]  # an LSTM step over a device's 32 envs
        assert "f32[160,16]" in row["dot_output_shapes"]  # the value fit over a whole-batch minibatch
    assert "f32[16,64]" in quarter["dot_output_shapes"] and "f32[16,64]" not in full["dot_output_shapes"]
