"""The MuJoCo tasks with their physics stepped by MuJoCo's C library on the host (``backend="mujoco"``).

`make_task` builds the same Brax env as `simile_jax.envs.mjx.make_task` (same model, frame skip,
reset noise, observation, reward and termination code) and replaces only its two physics calls,
``pipeline_init(q, qd)`` and ``pipeline_step(pipeline_state, action)``, by one ``jax.pure_callback``
each. The callback steps the batch with ``mujoco.mj_forward`` / ``mujoco.mj_step`` (float64, the
frame skip's ``n_frames`` steps in one call) on host threads (``mujoco.batch.Batch``, MuJoCo's own
batched stepper) and returns the fields Brax's env code reads; that code then runs in JAX unchanged.
Under ``jax.vmap`` (envs, seeds, any number of batch axes) the callback is called once with the
whole batch (``vmap_method="broadcast_all"``), so a jitted rollout stays one XLA program. The task's
``reset_where(key, where)``, through which `Env.step` auto-resets every step, runs the host's
``mj_forward`` only for the envs whose episode ended.

The pipeline state (`PhysicsState`) is small: ``q``, ``qd``, ``x``, ``xd`` as Brax's MJX pipeline
defines them (``x``, ``xd`` of the kinematics at the start of the last physics step, as MJX's and
MuJoCo's ``mj_step`` leave them) and ``qacc_warmstart``, the solver's warm start, which MuJoCo
carries from one physics step to the next. MJX's ``Data`` (the ``mjx`` backend's pipeline state)
holds every field of the physics; this one holds what the next step and Brax's env code need.

The C library gets ``sys.mj_model`` with the solver options Brax set on the MJX model after loading
(ant, humanoid: ``iterations=1``, ``ls_iterations=4``, ``disableflags=EULERDAMP``); any other field
in which the MJX model differs from ``sys.mj_model`` is refused (`c_model`).
"""

from __future__ import annotations

import copy
import dataclasses
import os
import threading

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["CPhysics", "PhysicsState", "c_model", "make_task"]


@struct.dataclass
class PhysicsState:
    """One env's physics for the ``mujoco`` backend (float32; ``L = nbody - 1`` links, the world left out).

    Attributes:
      q: ``[nq]`` joint positions (``qpos``).
      qd: ``[nv]`` joint velocities (``qvel``).
      x: Brax ``Transform``: ``pos [L, 3]`` (``xpos[1:]``), ``rot [L, 4]`` (``xquat[1:]``).
      xd: Brax ``Motion``: ``vel``, ``ang [L, 3]``, the link velocities at ``x.pos``, computed from
        ``cvel`` and ``subtree_com`` as Brax's MJX pipeline does.
      qacc_warmstart: ``[nv]`` the constraint solver's warm start for the next physics step.
    """

    q: jax.Array
    qd: jax.Array
    x: object
    xd: object
    qacc_warmstart: jax.Array


def _differences(a, b, path: str) -> list[str]:
    """Paths of the fields (static ones too) in which two MJX models (or parts of them) differ."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return [p for f in dataclasses.fields(a) for p in _differences(getattr(a, f.name), getattr(b, f.name),
                                                                        f"{path}.{f.name}" if path else f.name)]
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)) and len(a) == len(b):
        return [p for i, (x, y) in enumerate(zip(a, b, strict=True)) for p in _differences(x, y, f"{path}[{i}]")]
    try:
        same = np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    except (TypeError, ValueError):  # not numbers: equal_nan cannot apply
        try:
            same = np.array_equal(np.asarray(a), np.asarray(b))
        except (TypeError, ValueError):
            same = a == b
    return [] if same else [path]


def c_model(sys):
    """The ``mujoco.MjModel`` the C library steps for Brax ``System`` ``sys`` (its MJX model's twin).

    A copy of ``sys.mj_model`` with every ``opt.*`` field set to ``sys``'s where they differ (Brax sets
    the solver's options on the MJX model only).

    Raises:
      ValueError: the MJX model differs from ``sys.mj_model`` in a field other than ``opt.*`` (a
        change the C library would not see).
    """
    from mujoco import mjx

    model = copy.deepcopy(sys.mj_model)
    for path in _differences(mjx.put_model(model), sys, ""):
        if path.startswith("opt.") and path.count(".") == 1:
            name = path.split(".")[1]
            setattr(model.opt, name, type(getattr(model.opt, name))(getattr(sys.opt, name)))
    left = _differences(mjx.put_model(model), sys, "")
    if left:
        raise ValueError(f"the MJX model differs from its MuJoCo model in {', '.join(left)}: the mujoco backend "
                         f"would step another model; use backend='mjx'")
    return model


class CPhysics:
    """Steps batches of states of one ``mujoco.MjModel`` with MuJoCo's C library on host threads.

    A ``mujoco.batch.Batch`` of each batch size seen (its rows: ``mjSTATE_INTEGRATION``) does the work:
    each call writes the states into the rows, runs ``mj_forward`` or ``nstep`` ``mj_step`` of every
    row on ``threads`` threads, and reads the new states and the bound kinematic fields back. Calls are
    serialized (XLA may run the reset's and the step's callbacks at once).

    Attributes:
      model: the ``MjModel`` (float64).
      n_frames: physics steps per env step.
      threads: host threads a batch is split over (default: the CPUs this process may use).
    """

    def __init__(self, model, n_frames: int, threads: int | None = None):
        import mujoco

        self.model = model
        self.n_frames = int(n_frames)
        self.threads = int(threads or len(os.sched_getaffinity(0)) or 1)
        self._root = np.asarray(model.body_rootid[1:])
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._default = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, mujoco.MjData(model), self._default, spec)  # the model's defaults
        # first qpos entry of each free joint's quaternion and of each ball joint's
        free, ball = mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL
        adr, kind = np.asarray(model.jnt_qposadr), np.asarray(model.jnt_type)
        self._quats = np.concatenate([adr[kind == free] + 3, adr[kind == ball]]).astype(int)
        self._batches: dict[int, object] = {}
        self._lock = threading.Lock()

    def _batch(self, n: int):
        from mujoco import batch

        if n not in self._batches:
            b = batch.Batch(self.model, n, self.threads)
            for name in ("xpos", "xquat", "cvel", "subtree_com"):
                b.bind(name)
            self._batches[n] = b
        return self._batches[n]

    def _shapes(self) -> list[tuple[int, ...]]:
        """Shapes of one env's outputs of `run`."""
        m, links = self.model, self.model.nbody - 1
        return [(m.nq,), (m.nv,), (m.nv,), (links, 3), (links, 4), (links, 6), (links, 3)]

    def _normalize_quaternions(self, qpos) -> None:
        """Normalizes the joint quaternions of ``qpos [n, nq]`` in place, as MJX's ``forward`` does (MuJoCo's
        ``mj_forward`` normalizes a copy and leaves ``qpos`` as it was; ``mj_step`` normalizes it when it
        integrates)."""
        for a in self._quats:
            quat = qpos[:, a:a + 4]
            quat /= np.linalg.norm(quat, axis=1, keepdims=True)

    def run(self, nstep: int, qpos, qvel, warm, ctrl, where=None):
        """``nstep`` physics steps (0: ``mj_forward`` only, joint quaternions normalized first) of each
        state of a batch, in numpy.

        Args:
          qpos ``[..., nq]``, qvel ``[..., nv]``, warm ``[..., nv]`` (``qacc_warmstart``), ctrl ``[..., nu]``:
            the same leading batch shape.
          where: None, or bool ``[...]``: only the states where it is true are computed; the outputs of
            the others are zeros.

        Returns:
          ``(qpos, qvel, qacc_warmstart, xpos [..., L, 3], xquat [..., L, 4], cvel [..., L, 6],
          root_com [..., L, 3])`` in ``qpos``'s dtype (``xpos``... of the links, the world body left out;
          ``root_com``: ``subtree_com`` of each link's root body).
        """
        # numpy views of the callback's arguments (JAX arrays: indexing one would dispatch a JAX op)
        qpos, qvel, warm, ctrl = (np.asarray(a) for a in (qpos, qvel, warm, ctrl))
        batch = qpos.shape[:-1]
        n = int(np.prod(batch, dtype=np.int64))
        dtype = qpos.dtype
        rows = slice(None) if where is None else np.flatnonzero(np.asarray(where).reshape(n))
        if n == 0 or (where is not None and rows.size == 0):
            return tuple(np.zeros(batch + s, dtype) for s in self._shapes())
        with self._lock:
            b = self._batch(n)
            b.state[rows] = self._default  # time, act, applied forces, mocap, ...: the model's defaults
            for name, value in (("qpos", qpos), ("qvel", qvel), ("qacc_warmstart", warm), ("ctrl", ctrl)):
                b.bind(name)[rows] = value.reshape(n, -1)[rows]
            ids = None if where is None else rows
            if nstep == 0:
                q = b.bind("qpos")[rows]  # a copy where rows are ids
                self._normalize_quaternions(q)
                b.bind("qpos")[rows] = q
                b.forward(ids=ids)
            else:
                b.step(ids=ids, nstep=nstep)
            out = [b.bind(name) for name in ("qpos", "qvel", "qacc_warmstart")]
            out += [b.bind(name)[:, 1:] for name in ("xpos", "xquat", "cvel")]
            out.append(b.bind("subtree_com")[:, self._root])
            if where is not None:  # the other rows hold earlier calls' values
                full = [np.zeros((n,) + o.shape[1:], dtype) for o in out]
                for f, o in zip(full, out, strict=True):
                    f[rows] = o[rows]
                out = full
            return tuple(np.asarray(o, dtype).reshape(batch + o.shape[1:]) for o in out)

    def __call__(self, nstep: int, q, qd, warm, ctrl, where=None) -> PhysicsState:
        """The same as `run`, called from JAX (traced arrays, one unbatched env; vmap batches it).

        ``where``: None, or a bool scalar: whether this env's state is needed (zeros where it is not).
        """
        from brax import base

        result = [jax.ShapeDtypeStruct(s, q.dtype) for s in self._shapes()]
        args = (q, qd, warm, ctrl) if where is None else (q, qd, warm, ctrl, jnp.asarray(where, bool))
        qpos, qvel, warm, xpos, xquat, cvel, root_com = jax.pure_callback(
            lambda *a: self.run(nstep, *a), result, *args, vmap_method="broadcast_all")
        x = base.Transform(pos=xpos, rot=xquat)
        motion = base.Motion(vel=cvel[:, 3:], ang=cvel[:, :3])
        xd = base.Transform.create(pos=xpos - root_com).vmap().do(motion)
        return PhysicsState(q=qpos, qd=qvel, x=x, xd=xd, qacc_warmstart=warm)


def make_task(name: str, **overrides):
    """`simile_jax.envs.mjx.make_task`'s task with the physics stepped by `CPhysics` (``task.physics``)."""
    from simile_jax.envs import mjx

    task = mjx.make_task(name, **overrides)
    env = task.brax_env
    physics = CPhysics(c_model(env.sys), env._n_frames)
    nu, nv = int(env.sys.nu), int(env.sys.nv)
    reset_mask = []  # while reset_where traces Brax's reset: its `where`

    def pipeline_init(q, qd, act=None, ctrl=None, *_):
        if act is not None and np.size(act):
            raise NotImplementedError("the mujoco backend does not take actuator activations")
        ctrl = jnp.zeros((nu,), q.dtype) if ctrl is None else ctrl
        return physics(0, q, qd, jnp.zeros((nv,), q.dtype), ctrl, where=reset_mask[-1] if reset_mask else None)

    def reset_where(key, where):
        """`Task.reset_where`: Brax's reset, its ``mj_forward`` run on the host only where ``where``."""
        reset_mask.append(where)
        try:
            return task.reset(key)
        finally:
            reset_mask.pop()

    def pipeline_step(state, action):
        return physics(physics.n_frames, state.q, state.qd, state.qacc_warmstart, action.astype(state.q.dtype))

    env.pipeline_init, env.pipeline_step = pipeline_init, pipeline_step  # Brax's env code calls these
    task.physics = physics
    task.reset_where = reset_where
    task.backend = "mujoco"
    return task
