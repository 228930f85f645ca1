"""Feedback control: a cascaded PID that flies a vehicle to a set-point.

The cascade follows the Crazyflie firmware's structure (Dorsey's notes §IX asks for
feedback that guides the vehicle to desired positions)::

    position --P--> velocity --PI--> acceleration --> thrust vector
        --> attitude (desired z-axis and yaw) --P--> body rates --PI--> torques
        --> mixer --> rotor forces --> rotor commands (saturated)

It works in SI units: the model-based parts (mass, inertia, mixer, thrust
law) use the ``params`` handed to ``update`` -- the controller's belief, which
may differ from the plant's. The attitude error is the rotation-matrix error
``e_R = ½ vee(R_dᵀR - RᵀR_d)``, valid for any attitude (no Euler angles).
The mixer is exact for the quadratic thrust law (it allocates forces with the
moment-to-thrust ratio ``C_M/C_F``, then inverts the full thrust polynomial).

Everything is a pure function of arrays; ``update`` vmaps and jits with the
plant. Saturation (tilt, rates, rotor commands) is a real limit of the
controller, so it clips.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import _components as C
from quadjax._pytree import pytree_dataclass
from quadjax.dynamics import rotor_forces
from quadjax.model import AnyState, Model, attitude_quat, world_velocity
from quadjax.params import Params, thrust_to_command

__all__ = [
    "Controller",
    "PIDGains",
    "PIDState",
    "Setpoint",
    "body_rate_command",
    "cascaded_pid",
    "default_gains",
    "mix",
    "mixer_matrix",
    "setpoint",
]

Array = jax.Array


@pytree_dataclass
class Setpoint:
    """Where to fly.

    Attributes:
      pos: (3,) m, world frame.
      vel: (3,) m/s, feed-forward velocity in the world frame.
      yaw: () rad, desired heading.
    """

    pos: Array
    vel: Array
    yaw: Array


def setpoint(pos: Any = (0.0, 0.0, 0.0), vel: Any = (0.0, 0.0, 0.0), yaw: Any = 0.0, dtype: Any = None) -> Setpoint:
    dtype = dtype or jnp.zeros(()).dtype
    return Setpoint(pos=jnp.asarray(pos, dtype), vel=jnp.asarray(vel, dtype), yaw=jnp.asarray(yaw, dtype))


@pytree_dataclass
class PIDGains:
    """Gains of :func:`cascaded_pid` (each axis separately where a (3,) is given).

    Attributes:
      pos_p: (3,) 1/s, position error to velocity.
      vel_p: (3,) 1/s, velocity error to acceleration.
      vel_i: (3,) 1/s², integral of velocity error to acceleration.
      att_p: (3,) 1/s, attitude error (rad) to body rate.
      rate_p: (3,) 1/s, body-rate error to angular acceleration.
      rate_i: (3,) 1/s², integral of body-rate error to angular acceleration.
      max_vel: () m/s, cap on the commanded velocity.
      max_tilt: () rad, cap on the commanded tilt.
      max_rate: (3,) rad/s, cap on the commanded body rates.
      vel_i_limit: () m/s, anti-windup bound on the velocity integral.
      rate_i_limit: () rad, anti-windup bound on the rate integral.
    """

    pos_p: Array
    vel_p: Array
    vel_i: Array
    att_p: Array
    rate_p: Array
    rate_i: Array
    max_vel: Array
    max_tilt: Array
    max_rate: Array
    vel_i_limit: Array
    rate_i_limit: Array


def default_gains(dtype: Any = None) -> PIDGains:
    """Gains tuned for a Crazyflie-sized vehicle with ~0.05–0.07 s motor lag."""
    a = lambda x: jnp.asarray(x, dtype or jnp.zeros(()).dtype)
    return PIDGains(
        pos_p=a([3.0, 3.0, 3.6]),
        vel_p=a([6.0, 6.0, 7.2]),
        vel_i=a([2.0, 2.0, 3.0]),
        att_p=a([10.0, 10.0, 3.0]),
        rate_p=a([25.0, 25.0, 8.0]),
        rate_i=a([0.0, 0.0, 0.0]),
        max_vel=a(1.5),
        max_tilt=a(np.deg2rad(35.0)),
        max_rate=a([6.0, 6.0, 3.0]),
        vel_i_limit=a(2.0),
        rate_i_limit=a(0.5),
    )


@pytree_dataclass
class PIDState:
    """Integrators of :func:`cascaded_pid`: (3,) velocity and (3,) body-rate error integrals."""

    vel_int: Array
    rate_int: Array


class Controller(NamedTuple):
    """A controller as a pair of pure functions.

    ``init(params) -> ctrl_state``;
    ``update(ctrl_state, state, setpoint, params, dt) -> (command, ctrl_state)``.
    """

    init: Callable[..., Any]
    update: Callable[..., tuple[Array, Any]]


def mixer_matrix(model: Model) -> np.ndarray:
    """Static (n, 4) map from (T, τx/L, τy/L, τz/κ) to per-rotor forces.

    The pseudo-inverse of the allocation ``[1; y_i; -x_i; -spin_i]`` (rows:
    thrust, roll, pitch, yaw), with positions in units of the arm length and
    ``κ = C_M/C_F``. Exact for any layout whose allocation has rank 4.
    """
    xy = np.asarray(model.layout.xy, dtype=float)
    spin = np.asarray(model.layout.spin, dtype=float)
    alloc = np.stack([np.ones(len(spin)), xy[:, 1], -xy[:, 0], -spin])
    if np.linalg.matrix_rank(alloc) < 4:
        raise ValueError(f"layout {model.layout.name!r}: allocation matrix has rank < 4; cannot control all axes")
    return np.linalg.pinv(alloc)


def mix(model: Model, params: Params, thrust: Array, torque: Array) -> Array:
    """Rotor commands (n,) realising collective ``thrust`` (N) and body ``torque`` (3,) N m.

    Attitude has priority: when some rotor would leave its range, the
    collective thrust is moved (as the Crazyflie firmware does) so that the
    torques are still produced; only if that is impossible are the commands
    clipped to ``[params.u_min, params.u_max]``.
    """
    pinv = mixer_matrix(model)  # static (n, 4)
    kappa = params.moment_coef / params.thrust_coef
    w_tau = (torque[0] / params.arm_length, torque[1] / params.arm_length, torque[2] / kappa)
    # Per-rotor forces from the torques, with the static pseudo-inverse folded in
    # (explicit sums: tiny batched matmuls are slow on XLA's CPU backend).
    f_tau = jnp.stack([C.weighted_sum(list(w_tau), pinv[i, 1:]) for i in range(pinv.shape[0])])
    per_thrust = jnp.asarray(pinv[:, 0], thrust.dtype)  # force of each rotor per newton of collective thrust (> 0)
    f_lo = jnp.maximum(rotor_forces(params, params.u_min), params.thrust_const)
    f_hi = rotor_forces(params, params.u_max)
    t_hi = jnp.min((f_hi - f_tau) / per_thrust)
    t_lo = jnp.max((f_lo - f_tau) / per_thrust)
    thrust = jnp.minimum(jnp.maximum(thrust, t_lo), t_hi)
    forces = per_thrust * thrust + f_tau
    u = thrust_to_command(params, jnp.maximum(forces, params.thrust_const))
    return jnp.clip(u, params.u_min, params.u_max)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(v):
    inv = jax.lax.rsqrt(_dot(v, v))
    return tuple(c * inv for c in v)


def _rate_torque(inertia, omega, alpha):
    """Model-based torque for an angular acceleration: ``τ = I α + ω × I ω`` (tuples)."""
    gyro = C.cross(omega, tuple(i * w for i, w in zip(inertia, omega)))
    return tuple(i * a + c for i, a, c in zip(inertia, alpha, gyro))


def body_rate_command(
    model: Model, params: Params, thrust: Array, rate_cmd: Array, omega: Array, rate_p: Any = (25.0, 25.0, 8.0)
) -> Array:
    """The innermost loop alone: collective thrust and body rates to rotor commands.

    The rate loop of :func:`cascaded_pid` (``τ = I k_p (ω_cmd - ω) + ω × I ω``)
    followed by :func:`mix`; the input of "collective thrust and body rates"
    (CTBR) policies and of pilots' acro mode.

    Args:
      thrust: () N, collective thrust along the body z axis.
      rate_cmd: (3,) rad/s, desired body rates.
      omega: (3,) rad/s, measured body rates.
      rate_p: (3,) 1/s, proportional gains of the rate loop.

    Returns:
      (n,) rotor commands in ``params.command_unit``, saturated as :func:`mix` does.
    """
    w, wc = C.unpack(omega), C.unpack(rate_cmd)
    k = C.unpack(jnp.broadcast_to(jnp.asarray(rate_p, omega.dtype), (3,)))
    alpha = [kp * (a - b) for kp, a, b in zip(k, wc, w)]
    torque = _rate_torque(C.unpack(params.inertia), w, alpha)
    return mix(model, params, thrust, torque)


def cascaded_pid(model: Model, gains: PIDGains | None = None) -> Controller:
    """Build the cascaded position/attitude/rate controller for ``model``'s layout.

    Examples:
      >>> import quadjax as qj
      >>> model, params = qj.Model(), qj.preset("crazyflie21")
      >>> ctrl = qj.control.cascaded_pid(model)
      >>> s0 = qj.initial_state(model, params, pos=(0.3, 0.0, 0.0))
      >>> states, _, _ = qj.rollout_controlled(model, params, s0, ctrl, qj.control.setpoint(), 0.002, 2000)
      >>> bool(abs(states.pos[-1]).max() < 0.02)
      True
    """
    gains = default_gains() if gains is None else gains

    def init(params: Params) -> PIDState:
        z = jnp.zeros(3, params.mass.dtype)
        return PIDState(vel_int=z, rate_int=z)

    def update(cs: PIDState, state: AnyState, sp: Setpoint, params: Params, dt: Any) -> tuple[Array, PIDState]:
        dtype = state.pos.dtype
        g = jax.tree.map(lambda x: jnp.asarray(x, dtype), gains)  # gains follow the state's precision
        q = C.unpack(attitude_quat(state))
        vel = C.unpack(world_velocity(state))
        pos, omega = C.unpack(state.pos), C.unpack(state.omega)
        sp_pos, sp_vel = C.unpack(sp.pos), C.unpack(sp.vel)
        pos_p, vel_p, vel_i = C.unpack(g.pos_p), C.unpack(g.vel_p), C.unpack(g.vel_i)
        # Position -> velocity (capped) -> acceleration.
        v_cmd = [k * (a - b) for k, a, b in zip(pos_p, sp_pos, pos)]
        speed = jnp.sqrt(jnp.maximum(sum(v * v for v in v_cmd), 1e-18))  # floored inside: finite gradients at rest
        scale = jnp.minimum(1.0, g.max_vel / speed)
        e_v = [v * scale + f - w for v, f, w in zip(v_cmd, sp_vel, vel)]
        vel_int = [jnp.clip(i + e * dt, -g.vel_i_limit, g.vel_i_limit) for i, e in zip(C.unpack(cs.vel_int), e_v)]
        acc = [kp * e + ki * i for kp, e, ki, i in zip(vel_p, e_v, vel_i, vel_int)]
        # Desired force (world), with the tilt capped.
        m, grav = params.mass, params.gravity
        fz = jnp.maximum(m * (acc[2] + grav), 0.1 * m * grav)
        fx, fy = m * acc[0], m * acc[1]
        nxy = jnp.sqrt(jnp.maximum(fx * fx + fy * fy, 1e-24))
        cap = jnp.minimum(1.0, jnp.tan(g.max_tilt) * fz / nxy)
        f = (fx * cap, fy * cap, fz)
        inv_f = jax.lax.rsqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        z_d = tuple(c * inv_f for c in f)
        r_wb = C.quat_to_rotmat_rows(q)
        body_z = (r_wb[0][2], r_wb[1][2], r_wb[2][2])
        thrust = jnp.maximum(_dot(f, body_z), 0.0)
        # Desired attitude from z_d and the yaw set-point: columns x_d, y_d, z_d.
        x_c = (jnp.cos(sp.yaw), jnp.sin(sp.yaw), jnp.zeros_like(sp.yaw))
        y_d = _unit(C.cross(z_d, x_c))
        x_d = C.cross(y_d, z_d)
        d = (x_d, y_d, z_d)
        r = tuple((r_wb[0][j], r_wb[1][j], r_wb[2][j]) for j in range(3))  # body axes in the world frame
        # e_R = ½ vee(R_dᵀR - RᵀR_d), with (R_dᵀR)_ij = d_i · r_j.
        e_r = (
            0.5 * (_dot(d[2], r[1]) - _dot(d[1], r[2])),
            0.5 * (_dot(d[0], r[2]) - _dot(d[2], r[0])),
            0.5 * (_dot(d[1], r[0]) - _dot(d[0], r[1])),
        )
        att_p, max_rate = C.unpack(g.att_p), C.unpack(g.max_rate)
        omega_cmd = [jnp.clip(-k * e, -mr, mr) for k, e, mr in zip(att_p, e_r, max_rate)]
        e_w = [a - b for a, b in zip(omega_cmd, omega)]
        rate_int = [jnp.clip(i + e * dt, -g.rate_i_limit, g.rate_i_limit) for i, e in zip(C.unpack(cs.rate_int), e_w)]
        alpha = [kp * e + ki * i for kp, e, ki, i in zip(C.unpack(g.rate_p), e_w, C.unpack(g.rate_i), rate_int)]
        torque = _rate_torque(C.unpack(params.inertia), omega, alpha)
        vel_int, rate_int = C.pack(vel_int), C.pack(rate_int)
        u = mix(model, params, thrust, torque)
        return u, PIDState(vel_int=vel_int, rate_int=rate_int)

    return Controller(init=init, update=update)
