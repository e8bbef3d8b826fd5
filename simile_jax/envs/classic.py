"""Classic control tasks in pure JAX, step for step equal to gymnasium 1.4.

- `CartPole`: gymnasium ``CartPole-v1`` (``CartPoleEnv``, Euler integrator by default).
- `Acrobot`: gymnasium ``Acrobot-v1`` (``AcrobotEnv``: book dynamics, RK4 over one ``dt``, angle
  wrapping to [-pi, pi], bounded velocities, torques -1, 0, +1).
- `MountainCar`: gymnasium ``MountainCar-v0`` (``MountainCarEnv``).

The arithmetic follows gymnasium's source line by line, in the same order, so that with jax x64
enabled trajectories agree with gymnasium's float64 ones to rounding. Physics arrays and
observations use the default float dtype at trace time (float32, or float64 under x64).

Each task is a frozen dataclass whose fields are the physical constants (names as gymnasium's
attributes, lower case); `simile_jax.envs.make` passes overrides to them, e.g.
``make("cartpole", masspole=0.2)``. Tasks are bare dynamics (no time limit, no auto-reset): `make`
wraps them in `simile_jax.envs.base.Env`. Units: SI (m, kg, s, rad, N).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from simile_jax.envs.base import float_dtype

__all__ = ["CartPole", "Acrobot", "MountainCar", "rk4", "wrap", "bound"]


def wrap(x: jax.Array, m: float, M: float) -> jax.Array:
    """gymnasium's acrobot ``wrap``: brings ``x`` into ``[m, M]`` by adding/subtracting ``M - m``.

    gymnasium loops ``while x > M: x = x - diff`` then ``while x < m: x = x + diff``. The first two
    passes of each loop are unrolled here exactly; any remainder (never reached with gymnasium's
    bounded velocities, where one step moves an angle by well under ``2 * diff``) is removed in
    closed form, which can differ from the loop by rounding only.
    """
    diff = M - m
    for _ in range(2):
        x = jnp.where(x > M, x - diff, x)
    x = jnp.where(x > M, x - jnp.ceil((x - M) / diff) * diff, x)
    for _ in range(2):
        x = jnp.where(x < m, x + diff, x)
    x = jnp.where(x < m, x + jnp.ceil((m - x) / diff) * diff, x)
    return x


def bound(x: jax.Array, m: float, M: float) -> jax.Array:
    """gymnasium's acrobot ``bound``: ``min(max(x, m), M)``."""
    return jnp.minimum(jnp.maximum(x, m), M)


def rk4(derivs, y0: jax.Array, dt: float) -> jax.Array:
    """gymnasium's acrobot ``rk4`` over the two sample times ``[0, dt]``; returns ``y(dt)``.

    Args:
      derivs: ``derivs(y) -> dy/dt``, same shape as ``y``.
      y0: ``[n]`` initial state.
      dt: step in seconds.
    """
    dt2 = dt / 2.0
    k1 = derivs(y0)
    k2 = derivs(y0 + dt2 * k1)
    k3 = derivs(y0 + dt2 * k2)
    k4 = derivs(y0 + dt * k3)
    return y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _uniform(key: jax.Array, shape: tuple[int, ...], low: float, high: float) -> jax.Array:
    return jax.random.uniform(key, shape, dtype=float_dtype(), minval=low, maxval=high)


def _physics(physics: jax.Array, size: int, name: str) -> jax.Array:
    physics = jnp.asarray(physics, dtype=float_dtype())
    if physics.shape != (size,):
        raise ValueError(f"{name}: physics state must have shape ({size},), got {physics.shape}")
    return physics


# --------------------------------------------------------------------------------------- CartPole


@dataclasses.dataclass(frozen=True)
class CartPole:
    """gymnasium CartPole-v1 dynamics.

    Physics state (``core``) and observation: ``[x (m), x_dot (m/s), theta (rad), theta_dot (rad/s)]``.
    Actions: 0 pushes the cart left with ``force_mag`` N, 1 pushes it right. Reward 1 on every step,
    the terminating one included (gymnasium's default); with ``sutton_barto_reward=True``, 0 on
    non-terminating steps and -1 on the terminating one. Terminates when ``|x| > x_threshold`` or
    ``|theta| > theta_threshold_radians``. Reset: every coordinate uniform in
    ``[reset_low, reset_high]``.
    """

    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5  # half the pole's length
    force_mag: float = 10.0
    tau: float = 0.02  # seconds between state updates
    kinematics_integrator: str = "euler"  # anything else: semi-implicit Euler, as gymnasium
    theta_threshold_radians: float = 12 * 2 * math.pi / 360
    x_threshold: float = 2.4
    sutton_barto_reward: bool = False
    reset_low: float = -0.05
    reset_high: float = 0.05

    name = "cartpole"
    discrete = True
    observation_size = 4
    action_size = 2
    physics_fields = ("x", "x_dot", "theta", "theta_dot")

    @property
    def total_mass(self) -> float:
        return self.masspole + self.masscart

    @property
    def polemass_length(self) -> float:
        return self.masspole * self.length

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``key -> (physics [4], obs [4])``."""
        state = _uniform(key, (4,), self.reset_low, self.reset_high)
        return state, state

    def from_physics(self, physics: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``[4] physics -> (physics, obs)``."""
        state = _physics(physics, 4, self.name)
        return state, state

    def step(self, core: jax.Array, action: jax.Array):
        """``(physics [4], int action) -> (physics [4], obs [4], reward [], terminated [] bool)``."""
        x, x_dot, theta, theta_dot = core[0], core[1], core[2], core[3]
        force = jnp.where(action == 1, self.force_mag, -self.force_mag).astype(core.dtype)
        costheta = jnp.cos(theta)
        sintheta = jnp.sin(theta)
        temp = (force + self.polemass_length * jnp.square(theta_dot) * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * jnp.square(costheta) / self.total_mass)
        )
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        if self.kinematics_integrator == "euler":
            x = x + self.tau * x_dot
            x_dot = x_dot + self.tau * xacc
            theta = theta + self.tau * theta_dot
            theta_dot = theta_dot + self.tau * thetaacc
        else:  # semi-implicit euler
            x_dot = x_dot + self.tau * xacc
            x = x + self.tau * x_dot
            theta_dot = theta_dot + self.tau * thetaacc
            theta = theta + self.tau * theta_dot
        state = jnp.stack([x, x_dot, theta, theta_dot])
        terminated = (
            (x < -self.x_threshold)
            | (x > self.x_threshold)
            | (theta < -self.theta_threshold_radians)
            | (theta > self.theta_threshold_radians)
        )
        if self.sutton_barto_reward:
            reward = jnp.where(terminated, -1.0, 0.0)
        else:
            reward = jnp.ones(())
        return state, state, reward, terminated


# ---------------------------------------------------------------------------------------- Acrobot


@dataclasses.dataclass(frozen=True)
class Acrobot:
    """gymnasium Acrobot-v1 dynamics.

    Physics state (``core``): ``[theta1, theta2 (rad), dtheta1, dtheta2 (rad/s)]``, angles wrapped to
    [-pi, pi], velocities bounded by ``max_vel_1``, ``max_vel_2``. Observation:
    ``[cos theta1, sin theta1, cos theta2, sin theta2, dtheta1, dtheta2]``. Actions 0, 1, 2 apply
    the torques ``avail_torque`` (N m) at the second joint. Reward -1 per step, 0 on the terminating
    step; terminates when the tip is above the bar by more than one link length
    (``-cos(theta1) - cos(theta1 + theta2) > 1``). Reset: every coordinate uniform in
    ``[reset_low, reset_high]``. ``link_length_2`` is kept for completeness; as in gymnasium the
    dynamics do not use it. gymnasium's ``torque_noise_max`` (0 there) is not supported.
    """

    dt: float = 0.2
    link_length_1: float = 1.0
    link_length_2: float = 1.0
    link_mass_1: float = 1.0
    link_mass_2: float = 1.0
    link_com_pos_1: float = 0.5
    link_com_pos_2: float = 0.5
    link_moi: float = 1.0
    max_vel_1: float = 4 * math.pi
    max_vel_2: float = 9 * math.pi
    gravity: float = 9.8
    avail_torque: tuple[float, float, float] = (-1.0, 0.0, 1.0)
    book_or_nips: str = "book"
    reset_low: float = -0.1
    reset_high: float = 0.1

    name = "acrobot"
    discrete = True
    observation_size = 6
    action_size = 3
    physics_fields = ("theta1", "theta2", "dtheta1", "dtheta2")

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``key -> (physics [4], obs [6])``."""
        state = _uniform(key, (4,), self.reset_low, self.reset_high)
        return state, self._get_ob(state)

    def from_physics(self, physics: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``[4] physics -> (physics, obs [6])``."""
        state = _physics(physics, 4, self.name)
        return state, self._get_ob(state)

    def step(self, core: jax.Array, action: jax.Array):
        """``(physics [4], int action) -> (physics [4], obs [6], reward [], terminated [] bool)``."""
        torque = jnp.asarray(self.avail_torque, dtype=core.dtype)[action]
        s_augmented = jnp.concatenate([core, torque[None]])
        ns = rk4(self._dsdt, s_augmented, self.dt)[:4]
        ns = jnp.stack(
            [
                wrap(ns[0], -math.pi, math.pi),
                wrap(ns[1], -math.pi, math.pi),
                bound(ns[2], -self.max_vel_1, self.max_vel_1),
                bound(ns[3], -self.max_vel_2, self.max_vel_2),
            ]
        )
        terminated = -jnp.cos(ns[0]) - jnp.cos(ns[1] + ns[0]) > 1.0
        reward = jnp.where(terminated, 0.0, -1.0)
        return ns, self._get_ob(ns), reward, terminated

    @staticmethod
    def _get_ob(s: jax.Array) -> jax.Array:
        return jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), jnp.cos(s[1]), jnp.sin(s[1]), s[2], s[3]])

    def _dsdt(self, s_augmented: jax.Array) -> jax.Array:
        m1 = self.link_mass_1
        m2 = self.link_mass_2
        l1 = self.link_length_1
        lc1 = self.link_com_pos_1
        lc2 = self.link_com_pos_2
        I1 = self.link_moi
        I2 = self.link_moi
        g = self.gravity
        a = s_augmented[-1]
        s = s_augmented[:-1]
        theta1 = s[0]
        theta2 = s[1]
        dtheta1 = s[2]
        dtheta2 = s[3]
        cos, sin, pi = jnp.cos, jnp.sin, math.pi
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos(theta2)) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos(theta2)) + I2
        phi2 = m2 * lc2 * g * cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dtheta2**2 * sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * cos(theta1 - pi / 2)
            + phi2
        )
        if self.book_or_nips == "nips":
            ddtheta2 = (a + d2 / d1 * phi1 - phi2) / (m2 * lc2**2 + I2 - d2**2 / d1)
        else:
            ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * sin(theta2) - phi2) / (
                m2 * lc2**2 + I2 - d2**2 / d1
            )
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return jnp.stack([dtheta1, dtheta2, ddtheta1, ddtheta2, jnp.zeros_like(a)])


# ------------------------------------------------------------------------------------ MountainCar


@dataclasses.dataclass(frozen=True)
class MountainCar:
    """gymnasium MountainCar-v0 dynamics.

    Physics state (``core``) and observation: ``[position (m), velocity (m/step)]``. Actions: 0
    accelerates left, 1 does nothing, 2 accelerates right. Reward -1 per step; terminates when
    ``position >= goal_position`` and ``velocity >= goal_velocity``. Reset: position uniform in
    ``[reset_low, reset_high]``, velocity 0.
    """

    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    goal_velocity: float = 0.0
    force: float = 0.001
    gravity: float = 0.0025
    reset_low: float = -0.6
    reset_high: float = -0.4

    name = "mountaincar"
    discrete = True
    observation_size = 2
    action_size = 3
    physics_fields = ("position", "velocity")

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``key -> (physics [2], obs [2])``."""
        position = _uniform(key, (), self.reset_low, self.reset_high)
        state = jnp.stack([position, jnp.zeros_like(position)])
        return state, state

    def from_physics(self, physics: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``[2] physics -> (physics, obs)``."""
        state = _physics(physics, 2, self.name)
        return state, state

    def step(self, core: jax.Array, action: jax.Array):
        """``(physics [2], int action) -> (physics [2], obs [2], reward [], terminated [] bool)``."""
        position, velocity = core[0], core[1]
        push = (action - 1).astype(core.dtype)
        velocity = velocity + (push * self.force + jnp.cos(3 * position) * (-self.gravity))
        velocity = jnp.clip(velocity, -self.max_speed, self.max_speed)
        position = position + velocity
        position = jnp.clip(position, self.min_position, self.max_position)
        velocity = jnp.where((position == self.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.goal_position) & (velocity >= self.goal_velocity)
        reward = -jnp.ones(())
        state = jnp.stack([position, velocity])
        return state, state, reward, terminated


CLASSIC_TASKS = {"cartpole": CartPole, "acrobot": Acrobot, "mountaincar": MountainCar}


# physical constants that must be > 0 (a mass, length, time step or speed bound of 0 or below gives NaN or
# frozen dynamics rather than an error)
POSITIVE_FIELDS = ("masscart", "masspole", "length", "tau", "dt", "link_length_1", "link_length_2",
                   "link_mass_1", "link_mass_2", "link_moi", "max_vel_1", "max_vel_2", "max_speed")


def check_overrides(name: str, overrides: dict) -> None:
    """ValueError naming the override of classic task ``name`` whose value has the wrong type (a number
    for a float field, True/False for a flag, a string for a string) or is not finite, or is <= 0 where
    the constant must be positive (`POSITIVE_FIELDS`)."""
    types = {f.name: f.type for f in dataclasses.fields(CLASSIC_TASKS[name])}
    for key, value in overrides.items():
        kind = types[key]
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"override {key} of {name!r} must be a finite number, got {value!r}")
            if key in POSITIVE_FIELDS and value <= 0:
                raise ValueError(f"override {key} of {name!r} must be > 0, got {value}")
        elif kind == "bool" and not isinstance(value, bool):
            raise ValueError(f"override {key} of {name!r} must be True or False, got {value!r}")
        elif kind == "str" and not isinstance(value, str):
            raise ValueError(f"override {key} of {name!r} must be a string, got {value!r}")


def override_names(name: str) -> tuple[str, ...]:
    """Names of the physical constants of classic task ``name`` that `make` accepts."""
    return tuple(f.name for f in dataclasses.fields(CLASSIC_TASKS[name]))
