"""Static model description and the state of one vehicle in each formulation.

Frames: the world frame is inertial with **z up** (gravity along -z); the body
frame is x forward, y left, z up (the thrust axis). See
:mod:`quadjax.rotations` for the quaternion convention and
:mod:`quadjax.layouts` for rotor numbering and spin.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Union

import jax
import jax.numpy as jnp

from quadjax import rotations as rot
from quadjax._pytree import pytree_dataclass
from quadjax.integrators import Integrator, get_integrator
from quadjax.layouts import QUAD_X, Layout, get_layout
from quadjax.params import Params, hover_command

__all__ = [
    "AnyState",
    "BodyState",
    "EulerState",
    "FORMULATIONS",
    "Ground",
    "IMPLS",
    "Model",
    "STABLE_CONTACT",
    "STATE_TYPES",
    "State",
    "attitude_quat",
    "initial_state",
    "rest_height",
    "to_quaternion_state",
    "world_velocity",
]

FORMULATIONS = ("quaternion", "euler", "body")
#: How a model's step compiles (``Model.impl``).
IMPLS = ("auto", "plain", "xla_cpu")

#: The largest ``2 ζ ω dt`` of a ground contact that RK4 integrates stably (:meth:`Ground.contact_number`).
STABLE_CONTACT = 2.5


@dataclasses.dataclass(frozen=True)
class Ground:
    """A flat ground plane at ``z = height`` (static: part of :class:`Model`).

    The contact acts at the centre of mass, per unit mass (the same for every
    vehicle mass), smooth everywhere so that gradients through a landing stay
    finite: with ``x = (height - z) / width``, penetration ``d = width ·
    softplus(x)`` and contact weight ``s = sigmoid(x)``,

        normal  a_n = relu_s(ω² d - 2 ζ ω v_z s),  ω = 2π · frequency, ζ = damping_ratio,
        friction a_t = -friction · a_n · v_xy / sqrt(|v_xy|² + slip²)   (Coulomb, viscous below ``slip``),

    with ``relu_s(f) = s · (f + sqrt(f² + (1e-3 g)²))/2`` (no pull towards the
    ground as the vehicle leaves it). A vehicle at rest rests where ``a_n = g``:
    :func:`rest_height`, within a millimetre of ``height`` for the defaults. No
    contact torque: the vehicle does not tip over or level itself on the ground.

    Attributes:
      height: m, the plane's z.
      frequency: Hz, natural frequency of the vehicle on its contact spring
        (30 Hz: 0.3 mm of static penetration). Explicit integrators need
        ``2 ζ ω dt`` below about 2.5 (RK4): ``dt`` up to 3 ms with the defaults.
      damping_ratio: of the contact's linear part (2: dropped from 0.5 m, a
        vehicle lands without leaving the ground again; 1 lets it hop 6 mm,
        as the smooth normal force cannot pull).
      friction: Coulomb coefficient.
      width: m, length over which contact sets in (smoothness).
      slip: m/s, sliding speed below which friction is viscous.
    """

    height: float = 0.0
    frequency: float = 30.0
    damping_ratio: float = 2.0
    friction: float = 0.5
    width: float = 1e-3
    slip: float = 0.01

    def __post_init__(self) -> None:
        for name in ("frequency", "width", "slip"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Ground.{name} = {v!r}: expected a positive finite number")
        for name in ("damping_ratio", "friction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"Ground.{name} = {v!r}: expected a finite number >= 0")
        if not (isinstance(self.height, (int, float)) and math.isfinite(self.height)):
            raise ValueError(f"Ground.height = {self.height!r}: expected a finite number (m)")

    def contact_number(self, dt: float) -> float:
        """``2 ζ ω dt`` of this contact at step ``dt``: RK4 integrates it stably up to :data:`STABLE_CONTACT`."""
        return 2.0 * self.damping_ratio * 2.0 * math.pi * self.frequency * dt

    @property
    def max_stable_dt(self) -> float:
        """The largest step (s) at which RK4 integrates this contact stably (``contact_number`` = 2.5)."""
        rate = self.contact_number(1.0)
        return STABLE_CONTACT / rate if rate > 0 else math.inf


def rest_height(ground: Ground, gravity: float, thrust_per_mass: float = 0.0) -> float:
    """The z at which a vehicle at rest on ``ground`` stays: where the contact carries ``gravity -
    thrust_per_mass`` (m/s²; motors off: the whole weight).

    The normal acceleration at rest increases monotonically as z falls: bisection on it, to 1e-12 m.
    """
    target = float(gravity) - float(thrust_per_mass)
    if not target > 0:
        raise ValueError(
            f"rest_height: gravity - thrust_per_mass = {target!r} m/s²: expected > 0 (the thrust lifts it off)"
        )
    w2 = (2.0 * math.pi * ground.frequency) ** 2
    eps = 1e-3 * float(gravity)

    def normal(z: float) -> float:
        x = (ground.height - z) / ground.width
        depth = ground.width * (x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x)))
        f = w2 * depth
        return 0.5 * (f + math.sqrt(f * f + eps * eps)) / (1.0 + math.exp(-x))

    lo, hi = ground.height - 1.0, ground.height + 1.0  # normal(lo) > target > normal(hi)
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if normal(mid) > target else (lo, mid)
    return 0.5 * (lo + hi)


@dataclasses.dataclass(frozen=True)
class Model:
    """What changes the program's structure (static, hashable).

    Attributes:
      layout: rotor geometry (:class:`~quadjax.layouts.Layout` or a name:
        ``"x"`` Crazyflie, ``"plus"``, ``"hexa"``, ``"octo"``).
      formulation: ``"quaternion"`` (quaternion attitude, world-frame
        velocity; the default), ``"euler"`` (ZYX Euler angles, 12 states) or
        ``"body"`` (quaternion attitude, body-frame velocity u, v, w).
      integrator: ``"euler"``, ``"semi_implicit"``, ``"midpoint"``,
        ``"heun"``, ``"rk3"``, ``"rk4"`` or any explicit
        :class:`~quadjax.integrators.Tableau`.
      motor_lag: first-order lag from command to rotor speed (exact
        exponential discretisation); when off, rotors follow the command
        instantly.
      drag: linear drag ``F_b = -params.drag · v_b``: ``True`` (the full 3×3
        matrix), ``"diagonal"`` (only its diagonal is used: about 25 % faster
        batched Euler steps on CPU, for vehicles whose drag matrix is
        diagonal, as the presets' is) or ``False`` (no drag).
      thrust: ``"polynomial"`` (``F = thrust_const + thrust_lin·u +
        thrust_coef·u²``, the default) or ``"quadratic"`` (``F =
        thrust_coef·u²``: two arrays fewer per step, for vehicles whose
        ``thrust_const`` and ``thrust_lin`` are zero, as the presets' are).
        :func:`quadjax.simulate` picks ``"quadratic"`` and ``"diagonal"``
        drag by itself when the parameters allow, and raises when they
        contradict the model.
      gyroscopic: rotor gyroscopic torque ``-ω × h_rotors`` and reaction torque
        of rotor acceleration (needs ``rotor_inertia``; with PWM commands it is
        the angular momentum per PWM count, see :func:`quadjax.params.pwm_params`).
      aero_moments: aerodynamic moments on the body (rotor drag / blade
        flapping and rate damping): ``τ += velocity_moment · v_b -
        diag(rate_damping) · ω``, with ``v_b`` the body-frame velocity
        (``params.velocity_moment`` (3, 3) N s, ``params.rate_damping`` (3,)
        N m s/rad). Off by default: zero cost, and the presets have none.
      com_offset: the centre of mass sits at ``params.com_offset`` (x, y) m
        from the rotors' centre, so the collective thrust ``T`` adds the torque
        ``(-c_y T, c_x T, 0)`` (a battery or deck off centre, a taped weight).
        Off by default: zero cost.
      gimbal_tol: the Euler formulation raises when ``|cos θ| < gimbal_tol``
        (pitch within about 0.6° of ±90° for the default 1e-2).
      ground: a :class:`Ground` plane (``True``: the default one at z = 0),
        or None (the default: no floor, zero cost).
      impl: how the step compiles (the results are the same): ``"auto"`` (the
        default) uses quadjax's code generation for XLA's CPU backend where
        JAX's default backend is the CPU (:mod:`quadjax._xla_cpu`: a fenced
        step for large batches of multi-stage integrators, per-compilation
        options and a paired loop for one-stage ones) and the plain step
        elsewhere; ``"plain"`` never uses it; ``"xla_cpu"`` always does.
    """

    layout: Layout = QUAD_X
    formulation: str = "quaternion"
    integrator: Union[str, Integrator] = "rk4"
    motor_lag: bool = True
    drag: Union[bool, str] = True
    thrust: str = "polynomial"
    gyroscopic: bool = False
    aero_moments: bool = False
    com_offset: bool = False
    gimbal_tol: float = 1e-2
    ground: Optional[Ground] = None
    impl: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "layout", get_layout(self.layout))
        if self.ground is True:
            object.__setattr__(self, "ground", Ground())
        if self.ground is not None and not isinstance(self.ground, Ground):
            raise ValueError(f"Model.ground = {self.ground!r}, expected a quadjax.model.Ground, True or None")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"Model.formulation = {self.formulation!r}, expected one of {FORMULATIONS}")
        get_integrator(self.integrator)  # raises on unknown names
        if self.drag not in (True, False, "diagonal"):
            raise ValueError(f"Model.drag = {self.drag!r}, expected True (full 3x3 matrix), 'diagonal' or False")
        if self.thrust not in ("polynomial", "quadratic"):
            raise ValueError(f"Model.thrust = {self.thrust!r}, expected 'polynomial' or 'quadratic'")
        if not isinstance(self.aero_moments, bool):
            raise ValueError(f"Model.aero_moments = {self.aero_moments!r}, expected True or False")
        if not isinstance(self.com_offset, bool):
            raise ValueError(f"Model.com_offset = {self.com_offset!r}, expected True or False")
        if not 0.0 < float(self.gimbal_tol) < 1.0:
            raise ValueError(f"Model.gimbal_tol = {self.gimbal_tol!r}, expected a number in (0, 1)")
        if self.impl not in IMPLS:
            raise ValueError(f"Model.impl = {self.impl!r}, expected one of {IMPLS}")

    @property
    def num_rotors(self) -> int:
        return self.layout.num_rotors

    def replace(self, **changes: Any) -> "Model":
        return dataclasses.replace(self, **changes)


# Model carries no arrays: register it as a leafless pytree so it can be
# passed straight through jit/vmap (it becomes part of the cache key).
jax.tree_util.register_pytree_node(Model, lambda m: ((), m), lambda m, _: m)


@pytree_dataclass
class State:
    """Quaternion formulation (the default).

    Attributes:
      pos: (3,) m, position of the centre of mass in the world frame.
      vel: (3,) m/s, velocity in the world frame.
      quat: (4,) unit quaternion (w, x, y, z), body to world.
      omega: (3,) rad/s, body rates (p, q, r) in the body frame.
      rotor: (n,) rotor speeds in the command unit.
    """

    pos: jax.Array
    vel: jax.Array
    quat: jax.Array
    omega: jax.Array
    rotor: jax.Array


@pytree_dataclass
class EulerState:
    """Euler-angle formulation, the 12-state model of the Crazyflie modelling chapter, eq. 3.22 plus rotors.

    Attributes:
      pos: (3,) m, world frame.
      vel: (3,) m/s, world frame.
      euler: (3,) rad, ZYX angles (roll φ, pitch θ, yaw ψ).
      omega: (3,) rad/s, body rates.
      rotor: (n,) rotor speeds in the command unit.
    """

    pos: jax.Array
    vel: jax.Array
    euler: jax.Array
    omega: jax.Array
    rotor: jax.Array


@pytree_dataclass
class BodyState:
    """Body-velocity formulation, Dorsey's notes §IX: Q = [u, v, w, p, q, r, q̄, x, y, z].

    Attributes:
      pos: (3,) m, world frame.
      vel_b: (3,) m/s, velocity (u, v, w) in the body frame.
      quat: (4,) unit quaternion (w, x, y, z), body to world.
      omega: (3,) rad/s, body rates.
      rotor: (n,) rotor speeds in the command unit.
    """

    pos: jax.Array
    vel_b: jax.Array
    quat: jax.Array
    omega: jax.Array
    rotor: jax.Array


AnyState = Union[State, EulerState, BodyState]
STATE_TYPES = {"quaternion": State, "euler": EulerState, "body": BodyState}


def initial_state(
    model: Model,
    params: Params,
    *,
    pos: Any = (0.0, 0.0, 0.0),
    vel: Any = (0.0, 0.0, 0.0),
    quat: Any = None,
    euler: Any = None,
    omega: Any = (0.0, 0.0, 0.0),
    rotor: Any = None,
    dtype: Any = None,
) -> AnyState:
    """A state of ``model.formulation`` for one vehicle.

    Velocity is given in the world frame. Attitude as ``quat`` (w, x, y, z) or
    ``euler`` (φ, θ, ψ); level by default. Rotors default to the hover command
    of ``params``. Shapes are always checked; values (NaN, quaternion norm)
    when they are concrete, so the function also works under ``vmap``.
    """
    if quat is not None and euler is not None:
        raise ValueError("initial_state: give quat or euler, not both")
    dtype = dtype or params.mass.dtype
    f = lambda x, n, name: _vec(x, n, name, dtype)
    pos, vel, omega = f(pos, 3, "pos"), f(vel, 3, "vel"), f(omega, 3, "omega")
    if euler is not None:
        q = rot.euler_to_quat(f(euler, 3, "euler"))
    elif quat is not None:
        q = f(quat, 4, "quat")
        norm = jnp.linalg.norm(q)
        if not isinstance(norm, jax.core.Tracer) and abs(float(norm) - 1.0) > 1e-3:
            raise ValueError(
                f"initial_state: quat = {q.tolist()} has norm {float(norm):.6f}, expected a unit quaternion"
            )
        q = q / norm
    else:
        q = jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype)
    n = model.num_rotors
    if rotor is None:
        rotor = jnp.full((n,), hover_command(params, n), dtype)
    rotor = f(rotor, n, "rotor")
    if model.formulation == "quaternion":
        return State(pos=pos, vel=vel, quat=q, omega=omega, rotor=rotor)
    if model.formulation == "body":
        return BodyState(pos=pos, vel_b=rot.quat_rotate_inverse(q, vel), quat=q, omega=omega, rotor=rotor)
    e = rot.quat_to_euler(q) if euler is None else f(euler, 3, "euler")
    return EulerState(pos=pos, vel=vel, euler=e, omega=omega, rotor=rotor)


def _vec(x: Any, n: int, name: str, dtype: Any) -> jax.Array:
    a = jnp.asarray(x, dtype=dtype)
    if a.shape != (n,):
        raise ValueError(f"initial_state: {name} has shape {a.shape}, expected ({n},)")
    if not isinstance(a, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(a))):
        raise ValueError(f"initial_state: {name} = {a.tolist()} contains NaN or inf")
    return a


def to_quaternion_state(state: AnyState) -> State:
    """Express any formulation's state as a :class:`State` (world velocity, quaternion)."""
    if isinstance(state, State):
        return state
    if isinstance(state, BodyState):
        return State(
            pos=state.pos,
            vel=rot.quat_rotate(state.quat, state.vel_b),
            quat=state.quat,
            omega=state.omega,
            rotor=state.rotor,
        )
    if isinstance(state, EulerState):
        return State(
            pos=state.pos, vel=state.vel, quat=rot.euler_to_quat(state.euler), omega=state.omega, rotor=state.rotor
        )
    raise TypeError(f"to_quaternion_state: unsupported state type {type(state).__name__}")


def attitude_quat(state: AnyState) -> jax.Array:
    """(4,) attitude quaternion of any formulation's state."""
    return rot.euler_to_quat(state.euler) if isinstance(state, EulerState) else state.quat


def world_velocity(state: AnyState) -> jax.Array:
    """(3,) world-frame velocity of any formulation's state."""
    return rot.quat_rotate(state.quat, state.vel_b) if isinstance(state, BodyState) else state.vel
