"""MuJoCo locomotion tasks through Brax's environments on the MJX backend.

``brax.envs.get_environment(brax_name, backend="mjx", **kwargs)`` gives the bare dynamics; `MJXTask`
adapts it to the `simile_jax.envs.base.Task` protocol (core = Brax ``State``) and `make` wraps it in
our own `simile_jax.envs.base.Env` (time limit, auto-reset, episode tracking; Brax's training
wrappers are not used). Brax is imported only when an MJX task is made.

Shifted dynamics: ``torso_mass_scale`` (`SYSTEM_OVERRIDES`) scales the mass of the ``torso`` body
after Brax built its ``System`` (MuJoCo's mass-derived constants recomputed; inertia unchanged).
`position_indices` gives the joint-position part of hopper's and walker2d's observation (the
``*-po`` variants).

Start height: Brax's ant model starts its torso at z = 0.55 (``init_qpos`` in its ant.xml), where the
reset noise (+-0.1) puts the legs into the floor; MJX's one-iteration contact solve then throws the
body up or sinks it, and 14% of episodes end within 60 steps under the zero action (256 resets;
none at 0.65 or 0.75). Our ant starts at z = 0.75, the height of its XML body and of gymnasium's
Ant-v5 (`DEFAULT_SYSTEM_OVERRIDES`; ``start_height=0.55`` gives Brax's).

Rewards, terminations and observations are Brax's (``terminate_when_unhealthy`` etc. as in each
Brax class; they differ from Gym's MuJoCo v4/v5 tasks). Actions are float32 ``[action_size]`` in
[-1, 1] (Brax's actuator ranges).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import io
import math
import sys
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["MJXTask", "BRAX_NAMES", "DEFAULT_SYSTEM_OVERRIDES", "SYSTEM_OVERRIDES", "make_task", "override_names",
           "position_indices", "scale_body_mass", "set_start_height"]

# our name -> Brax registry name (brax.envs._envs)
BRAX_NAMES = {
    "ant": "ant",
    "halfcheetah": "halfcheetah",
    "hopper": "hopper",
    "humanoid": "humanoid",
    "walker2d": "walker2d",
}


# what mujoco.mjx prints on stdout at its import when NVIDIA Warp (an optional GPU backend we do not use) is missing
_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> None:
    """Imports `mujoco.mjx` once, dropping the `Failed to import warp` lines it prints without NVIDIA Warp;
    anything else it prints passes through. Brax imports `mujoco.mjx`: call this before importing Brax."""
    if "mujoco.mjx" in sys.modules:
        return
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        import mujoco.mjx  # noqa: F401
    sys.stdout.write("".join(line for line in printed.getvalue().splitlines(keepends=True)
                             if not line.startswith(_WARP_LINES)))


def scale_body_mass(sys, body: str, scale: float):
    """Brax ``System`` ``sys`` with the mass of body ``body`` (a MuJoCo body name) times ``scale``.

    The mass is scaled in a copy of ``sys.mj_model`` (float64), MuJoCo's ``mj_setConst`` recomputes
    what depends on it (subtree masses, ``invweight0``, ``dof_M0``, ``actuator_acc0``, ...), and
    every MJX field of ``sys`` that changed is replaced, as are Brax's own copies
    (``link.inertia.mass``, ``link.invweight``, ``dof.invweight``) and ``sys.mj_model``. The body's
    inertia tensor and every other field are kept (including any Brax set after loading the model).

    Raises:
      ValueError: ``scale`` is not a finite number > 0, or the model has no body ``body``.
    """
    import_mjx()
    import mujoco
    from mujoco import mjx

    if isinstance(scale, bool) or not isinstance(scale, int | float | np.floating | np.integer) \
            or not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"{body}_mass_scale must be a finite number > 0, got {scale!r}")
    old = sys.mj_model
    body_id = mujoco.mj_name2id(old, mujoco.mjtObj.mjOBJ_BODY, body)
    if body_id < 0:
        names = [old.body(i).name for i in range(old.nbody)]
        raise ValueError(f"the model has no body {body!r}; bodies: {', '.join(names)}")
    new = copy.deepcopy(old)
    new.body_mass[body_id] *= float(scale)
    mujoco.mj_setConst(new, mujoco.MjData(new))
    before, after = mjx.put_model(old), mjx.put_model(new)
    changed = {}
    for name in before.__dataclass_fields__:
        a, b = getattr(before, name), getattr(after, name)
        if not all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)):
            changed[name] = b
    link = sys.link.replace(inertia=sys.link.inertia.replace(mass=jnp.asarray(new.body_mass[1:], jnp.float32)),
                            invweight=jnp.asarray(new.body_invweight0[1:, 0], jnp.float32))
    dof = sys.dof.replace(invweight=jnp.asarray(new.dof_invweight0, jnp.float32))
    return sys.replace(**changed, link=link, dof=dof, mj_model=new)


def set_start_height(sys, height: float):
    """Brax ``System`` ``sys`` whose initial state (``init_q``) has its free root body at height ``height`` (m).

    Raises:
      ValueError: ``height`` is not a finite number > 0, or the model's first joint is not a free joint
        (hopper, walker2d and halfcheetah stand on slide and hinge joints).
    """
    import mujoco

    if isinstance(height, bool) or not isinstance(height, int | float | np.floating | np.integer) \
            or not (math.isfinite(height) and height > 0):
        raise ValueError(f"start_height must be a finite number > 0, got {height!r}")
    if sys.mj_model.njnt == 0 or sys.mj_model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("start_height needs a model whose root joint is free (ant, humanoid)")
    return sys.replace(init_q=jnp.asarray(sys.init_q).at[2].set(float(height)))


# Overrides of our own that change the Brax ``System`` after construction, for shifted-dynamics
# experiments. Each maps an override name to ``fn(sys, value) -> sys``; `_apply_system_overrides`
# applies them.
SYSTEM_OVERRIDES: dict[str, Any] = {
    "torso_mass_scale": lambda sys, scale: scale_body_mass(sys, "torso", scale),
    "start_height": set_start_height,
}

# System overrides every task gets unless the caller gives its own value (module docstring).
DEFAULT_SYSTEM_OVERRIDES: dict[str, dict[str, Any]] = {"ant": {"start_height": 0.75}}


def _brax_env_class(name: str):
    import_mjx()
    from brax import envs as brax_envs

    return brax_envs._envs[BRAX_NAMES[name]]


def _constructor_params(cls) -> tuple[str, ...]:
    """Keyword arguments Brax's env class accepts: its own and those of ``PipelineEnv.__init__``, less
    ``backend`` (always ``"mjx"``; `simile_jax.envs.make`'s own ``backend`` picks the physics)."""
    from brax.envs.base import PipelineEnv

    names: list[str] = []
    for fn in (cls.__init__, PipelineEnv.__init__):
        for p in inspect.signature(fn).parameters.values():
            if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL) or p.name in ("self", "sys", "backend"):
                continue
            if p.name not in names:
                names.append(p.name)
    return tuple(names)


def override_names(name: str) -> tuple[str, ...]:
    """Overrides `make` accepts for MJX task ``name`` (besides ``episode_length``)."""
    return _constructor_params(_brax_env_class(name)) + tuple(SYSTEM_OVERRIDES)


def _apply_system_overrides(brax_env, overrides: dict[str, Any]):
    sys = brax_env.sys
    for key, value in overrides.items():
        sys = SYSTEM_OVERRIDES[key](sys, value)
    if overrides:
        brax_env.sys = sys
    return brax_env


def position_indices(task: MJXTask) -> tuple[int, ...]:
    """Indices of the joint positions in hopper's or walker2d's observation (the ``*-po`` variants).

    Brax's ``_get_obs`` for both is ``concatenate([qpos, clip(qvel, -10, 10)])`` with ``qpos[1]`` set
    to the torso height and ``qpos[0]`` (the x position) dropped when
    ``exclude_current_positions_from_observation`` (the default): the first ``nq - 1`` entries
    (hopper 5 of 11, walker2d 8 of 17), or ``nq`` with that flag off.
    """
    if task.name not in ("hopper", "walker2d"):
        raise ValueError(f"no partially observed variant of {task.name!r}")
    env = task.brax_env
    return tuple(range(int(env.sys.nq) - int(bool(env._exclude_current_positions_from_observation))))


class MJXTask:
    """A Brax environment as a bare `Task`: ``core`` is the Brax ``State``.

    Attributes:
      name: our task name.
      brax_env: the Brax ``PipelineEnv`` (Brax's ``backend="mjx"``).
      backend: ``"mjx"`` (`simile_jax.envs.mujoco_c` makes ``"mujoco"`` ones).
      discrete: False.
      action_size: actuator count.
      observation_size: length of Brax's observation (found by abstract evaluation of ``reset`` on
        first use; no compilation).
    """

    discrete = False
    backend = "mjx"

    def __init__(self, name: str, brax_env):
        self.name = name
        self.brax_env = brax_env
        self.action_size = int(brax_env.action_size)

    @functools.cached_property
    def observation_size(self) -> int:
        shape = jax.eval_shape(self.brax_env.reset, jax.random.PRNGKey(0)).obs.shape
        return int(shape[-1])

    def reset(self, key: jax.Array):
        """``key -> (brax State, obs [observation_size] float32)``."""
        core = self.brax_env.reset(key)
        return core, core.obs

    def step(self, core, action: jax.Array):
        """``(brax State, action [action_size]) -> (brax State, obs, reward [], terminated [])``."""
        # Brax updates ``state.metrics`` in place; hand it copies so that the caller's state is kept.
        core = core.replace(metrics=dict(core.metrics), info=dict(core.info))
        core = self.brax_env.step(core, jnp.asarray(action, dtype=jnp.float32))
        return core, core.obs, core.reward, core.done > 0.5


def make_task(name: str, **overrides) -> MJXTask:
    """Builds the Brax env for our task ``name`` with ``overrides`` (validated by the caller)."""
    cls = _brax_env_class(name)
    system = {**DEFAULT_SYSTEM_OVERRIDES.get(name, {}),
              **{k: overrides.pop(k) for k in list(overrides) if k in SYSTEM_OVERRIDES}}
    kwargs = {"backend": "mjx", **overrides}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Brax System, piplines and environments")
            brax_env = cls(**kwargs)
    except Exception as e:  # Brax raises TypeError / ValueError / AssertionError on bad values
        raise ValueError(f"brax {cls.__name__} rejected the overrides {overrides}: {e!r}") from e
    brax_env = _apply_system_overrides(brax_env, system)
    return MJXTask(name, brax_env)
