"""The geometric tracking controller on SE(3) of Lee, Leok & McClamroch (2010), adapted to z up.

:func:`geometric` returns an ``(init, update)`` pair like
:func:`quadjax.control.cascaded_pid`, with rotor-lag feed-forward; its
reference is a :class:`quadjax.control.Reference`.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp

from quadjax import rotations as rot
from quadjax._pytree import pytree_dataclass
from quadjax.control.pid import Controller, mix
from quadjax.control.reference import Reference
from quadjax.model import Model, State
from quadjax.params import Params

__all__ = [
    "GeometricGains",
    "GeometricState",
    "geometric",
    "geometric_gains",
]

Array = jax.Array


@pytree_dataclass
class GeometricGains:
    kx: Array
    kv: Array
    kr: Array
    kw: Array


def geometric_gains(
    dtype: Any = None, kx: float = 16.0, kv: float = 5.6, kr: float = 1500.0, kw: float = 80.0
) -> GeometricGains:
    """Gains per unit mass (kx, kv: 1/s², 1/s) and per unit inertia (kr, kw: 1/s², 1/s)."""
    dtype = dtype or jnp.zeros(()).dtype
    return GeometricGains(*(jnp.asarray(v, dtype) for v in (kx, kv, kr, kw)))


class GeometricState(NamedTuple):
    omega_d: Array  # previous desired body rates (for their derivative)
    u_des: Array  # previous rotor target (for the lag feed-forward)
    started: Array


def geometric(model: Model, gains: Optional[GeometricGains] = None, lag_feedforward: bool = True) -> Controller:
    """Lee, Leok & McClamroch (2010), "Geometric tracking control of a quadrotor UAV on SE(3)", with z up.

    ``F_d = m (-kx e_x - kv e_v + g e3 + a_d)``, thrust ``f = F_d · R e3``,
    ``R_d = [b1_d, b3_d × b1_d... ]`` from ``b3_d = F_d/|F_d|`` and the yaw,
    ``e_R = ½ vee(R_dᵀR - RᵀR_d)``, ``e_Ω = Ω - RᵀR_d Ω_d``,
    ``M = J(-kr e_R - kw e_Ω) + Ω × JΩ - J(Ω̂ RᵀR_d Ω_d - RᵀR_d Ω̇_d)``.
    The desired rates come from the reference's jerk (differential flatness),
    their derivative from consecutive steps. Thrust and moments go through
    the attitude-priority mixer; with ``lag_feedforward`` the rotor target is
    advanced by ``tau · du/dt`` to cancel the first-order motor lag.
    """
    g_ = geometric_gains() if gains is None else gains
    e3 = jnp.array([0.0, 0.0, 1.0])

    def init(params: Params) -> GeometricState:
        z = jnp.zeros(3, params.mass.dtype)
        return GeometricState(z, jnp.zeros(model.num_rotors, params.mass.dtype), jnp.asarray(False))

    def update(cs: GeometricState, state: State, ref: Reference, params: Params, dt: Any):
        m, grav = params.mass, params.gravity
        inertia = params.inertia
        rmat = rot.quat_to_rotmat(state.quat)
        e_x = state.pos - ref.pos
        e_v = state.vel - ref.vel
        f_d = m * (-g_.kx * e_x - g_.kv * e_v + grav * e3.astype(m.dtype) + ref.acc)
        thrust = jnp.maximum(f_d @ rmat[:, 2], 0.0)
        b3 = f_d / jnp.linalg.norm(f_d)
        b1c = jnp.stack([jnp.cos(ref.yaw), jnp.sin(ref.yaw), jnp.zeros_like(ref.yaw)])
        b2 = jnp.cross(b3, b1c)
        b2 = b2 / jnp.linalg.norm(b2)
        b1 = jnp.cross(b2, b3)
        rd = jnp.stack([b1, b2, b3], axis=-1)
        # Desired rates from the jerk (flatness): ḃ3 = (j - (b3·j) b3) m / |F_d| = Ω_d × b3 in the world frame.
        h = (m / jnp.linalg.norm(f_d)) * (ref.jerk - (b3 @ ref.jerk) * b3)
        omega_d = jnp.stack([-h @ b2, h @ b1, jnp.zeros_like(thrust)])
        omega_d_dot = jnp.where(cs.started, (omega_d - cs.omega_d) / dt, 0.0)
        rt_rd = rmat.T @ rd
        e_r = 0.5 * _vee(rd.T @ rmat - rmat.T @ rd)
        e_w = state.omega - rt_rd @ omega_d
        jw = inertia * state.omega
        moment = (
            inertia * (-g_.kr * e_r - g_.kw * e_w)
            + jnp.cross(state.omega, jw)
            - inertia * (jnp.cross(state.omega, rt_rd @ omega_d) - rt_rd @ omega_d_dot)
        )
        u_des = mix(model, params, thrust, moment)
        u = u_des
        if lag_feedforward and model.motor_lag:
            rate = jnp.where(cs.started, (u_des - cs.u_des) / dt, 0.0)
            u = jnp.clip(u_des + params.tau_up * rate, params.u_min, params.u_max)
        return u, GeometricState(omega_d, u_des, jnp.asarray(True))

    return Controller(init, update)


def _vee(m: Array) -> Array:
    return jnp.stack([m[2, 1], m[0, 2], m[1, 0]])
