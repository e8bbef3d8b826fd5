"""Shared helpers for benchmark scripts: device description, versions, result JSON.

    from benchmarks.common import write_results, device_slug
    write_results(path, results, config={...})

The JSON holds: ``device`` (platform, kind, count), ``versions`` (python, jax, jaxlib, brax, mujoco,
mujoco-mjx, flax, optax, gymnasium, numpy; ``null`` when not installed), ``command`` (the command
line), ``date`` (ISO 8601, UTC), ``commit`` (the code's git commit, ``+dirty`` when tracked files
differ from it; ``$SIMILE_JAX_COMMIT`` when set, as on the GPU machine, whose copy of the tree has
no ``.git`` or another commit's; ``null`` outside a checkout), then ``results`` and any extra keys.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

__all__ = ["device_info", "device_slug", "versions", "source_commit", "command_line", "write_results", "median_seconds"]

_PACKAGES = ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax", "gymnasium", "numpy")


def device_info() -> dict[str, Any]:
    """``{"platform": "cpu"|"gpu"|..., "kind": device_kind, "count": n, "cpu_count": os cores}``."""
    import jax

    devices = jax.devices()
    return {
        "platform": devices[0].platform,
        "kind": devices[0].device_kind,
        "count": len(devices),
        "cpu_count": os.cpu_count(),
        "host": platform.machine(),
    }


def device_slug() -> str:
    """A short file-name tag for the default device: ``cpu``, ``h100``, ``h200``, ``a100``, ..."""
    info = device_info()
    if info["platform"] == "cpu":
        return "cpu"
    kind = info["kind"].lower()
    match = re.search(r"\b([a-z]\d{2,4})\b", kind)
    slug = match.group(1) if match else re.sub(r"[^a-z0-9]+", "_", kind).strip("_")
    return slug + (f"x{info['count']}" if info["count"] > 1 else "")


def versions() -> dict[str, str | None]:
    """Installed versions of the packages that matter for timings (no imports of them)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def source_commit() -> str | None:
    """The git commit of the code being measured (see the module docstring)."""
    if os.environ.get("SIMILE_JAX_COMMIT"):
        return os.environ["SIMILE_JAX_COMMIT"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def command_line() -> str:
    """The command that ran this process, shell-quoted."""
    return " ".join(shlex.quote(a) for a in [os.path.basename(sys.executable), *sys.argv])


def median_seconds(fn: Callable[[], Any], repeats: int) -> tuple[float, list[float]]:
    """Runs ``fn`` (which must block until its work is done) ``repeats`` times.

    Returns:
      ``(median seconds, all timings in seconds)``.
    """
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def write_results(path: str, results: Any, **extra: Any) -> str:
    """Writes ``results`` with device, versions, command, date, commit and the XLA_FLAGS it ran under
    (an empty string when unset: flags change the programs' speed) to ``path`` (JSON); returns path."""
    payload = {
        "device": device_info(),
        "versions": versions(),
        "command": command_line(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": source_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        **extra,
        "results": results,
    }
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=1, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)
    return path


def chunk_setting(text: str):
    """``--cpu-batch-chunk`` value, as `envs.make` takes it: "auto", "none" (None) or a positive int."""
    if text in ("auto", "none"):
        return None if text == "none" else text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected auto, none or a positive int, got {text!r}")
    return value
