"""Files shipped with the package: experts (classic control and the MuJoCo tasks), the classic tasks' K = 10
demonstrations and the MuJoCo tasks' K = 25.

The MuJoCo demonstrations live in experiments/demos/ (where they are made and documented);
assets/demos/TASK.npz are symbolic links to them, which a wheel or sdist build copies as files
(8.6 MB for the six), so an installed package holds whatever those files hold when it is built.
"""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).parent / "assets"


def expert_path(task: str) -> Path:
    """Folder of the shipped expert policy of `task` (policy_io format)."""
    return ASSETS / "experts" / task


def demos_path(task: str) -> Path:
    """The shipped demonstrations of `task` (`simile_jax.data` format, docs/demos-format.md)."""
    path = ASSETS / "demos" / f"{task}.npz"
    if not path.exists():
        shipped = sorted(p.stem for p in (ASSETS / "demos").glob("*.npz"))
        expert = expert_path(task)
        make = (f"make them from the shipped expert with `simile-jax demos --env {task} --expert {expert} "
                f"--trajectories K --out {task}.npz`" if (expert / "policy.json").exists()
                else "make them with `simile-jax expert` and `simile-jax demos`")
        raise FileNotFoundError(f"no demonstrations are shipped for {task!r} (shipped: {', '.join(shipped) or 'none'});"
                                f" {make}, then pass them with --demos (train, compare) or as TASK.npz in a folder "
                                f"passed with --demos-dir (reproduce)")
    return path
