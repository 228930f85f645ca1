"""Feedback control: a cascaded PID that flies a vehicle to a set-point.

The cascade follows the Crazyflie firmware's structure (seed 000 §IX asks for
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

from quadjax import rotations as rot
from quadjax._pytree import pytree_dataclass
from quadjax.dynamics import rotor_forces
from quadjax.model import AnyState, Model, attitude_quat, world_velocity
from quadjax.params import Params, thrust_to_command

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
    pinv = jnp.asarray(mixer_matrix(model), dtype=thrust.dtype)
    kappa = params.moment_coef / params.thrust_coef
    w_tau = jnp.stack([torque[0] / params.arm_length, torque[1] / params.arm_length, torque[2] / kappa])
    per_thrust = pinv[:, 0]  # force of each rotor per newton of collective thrust (> 0)
    f_tau = pinv[:, 1:] @ w_tau
    f_lo = jnp.maximum(rotor_forces(params, params.u_min), params.thrust_const)
    f_hi = rotor_forces(params, params.u_max)
    t_hi = jnp.min((f_hi - f_tau) / per_thrust)
    t_lo = jnp.max((f_lo - f_tau) / per_thrust)
    thrust = jnp.minimum(jnp.maximum(thrust, t_lo), t_hi)
    forces = per_thrust * thrust + f_tau
    u = thrust_to_command(params, jnp.maximum(forces, params.thrust_const))
    return jnp.clip(u, params.u_min, params.u_max)


def _unit(v: Array) -> Array:
    return v / jnp.linalg.norm(v)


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
        q = attitude_quat(state)
        vel = world_velocity(state)
        r_wb = rot.quat_to_rotmat(q)
        # Position -> velocity (capped) -> acceleration.
        v_cmd = g.pos_p * (sp.pos - state.pos)
        speed = jnp.linalg.norm(v_cmd)
        v_cmd = v_cmd * jnp.minimum(1.0, g.max_vel / jnp.maximum(speed, 1e-9)) + sp.vel
        e_v = v_cmd - vel
        vel_int = jnp.clip(cs.vel_int + e_v * dt, -g.vel_i_limit, g.vel_i_limit)
        acc = g.vel_p * e_v + g.vel_i * vel_int
        # Desired force (world), with the tilt capped.
        f = params.mass * (acc + jnp.asarray([0.0, 0.0, 1.0], acc.dtype) * params.gravity)
        fz = jnp.maximum(f[2], 0.1 * params.mass * params.gravity)
        fxy = f[:2]
        nxy = jnp.linalg.norm(fxy)
        cap = jnp.tan(g.max_tilt) * fz
        fxy = fxy * jnp.minimum(1.0, cap / jnp.maximum(nxy, 1e-12))
        f = jnp.concatenate([fxy, fz[None]])
        z_d = _unit(f)
        thrust = jnp.maximum(jnp.dot(f, r_wb[:, 2]), 0.0)
        # Desired attitude from z_d and the yaw set-point.
        x_c = jnp.stack([jnp.cos(sp.yaw), jnp.sin(sp.yaw), jnp.zeros_like(sp.yaw)])
        y_d = _unit(rot.cross(z_d, x_c))
        x_d = rot.cross(y_d, z_d)
        r_d = jnp.stack([x_d, y_d, z_d], axis=-1)
        e_m = r_d.T @ r_wb - r_wb.T @ r_d
        e_r = 0.5 * jnp.stack([e_m[2, 1], e_m[0, 2], e_m[1, 0]])
        omega_cmd = jnp.clip(-g.att_p * e_r, -g.max_rate, g.max_rate)
        # Rates -> torque (model-based: τ = I α + ω × I ω).
        e_w = omega_cmd - state.omega
        rate_int = jnp.clip(cs.rate_int + e_w * dt, -g.rate_i_limit, g.rate_i_limit)
        alpha = g.rate_p * e_w + g.rate_i * rate_int
        i_w = params.inertia * state.omega
        torque = params.inertia * alpha + rot.cross(state.omega, i_w)
        u = mix(model, params, thrust, torque)
        return u, PIDState(vel_int=vel_int, rate_int=rate_int)

    return Controller(init=init, update=update)
