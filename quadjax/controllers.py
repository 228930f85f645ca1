"""Model-based controllers as pure ``(init, update)`` pairs, next to the cascaded PID of :mod:`quadjax.control`.

* :func:`lqr_hover` -- LQR about hover from the autodiff linearisation of
  the discrete step (``jax.jacfwd``) and a discrete Riccati solution
  (structure-preserving doubling);
* :func:`tvlqr` -- time-varying LQR along an optimised trajectory, with the
  gains of the last iLQR backward pass;
* :func:`geometric` -- the geometric tracking controller on SE(3) of Lee,
  Leok & McClamroch (2010), adapted to z up, with rotor-lag feed-forward;
* :func:`track` -- a closed-loop rollout of any of them against a
  time-varying reference (batch it with ``vmap``; per-vehicle params work).

``update(ctrl_state, state, reference, params, dt) -> (command, ctrl_state)``
as for :func:`quadjax.control.cascaded_pid`. States are of the quaternion
formulation.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from quadjax import control
from quadjax import rotations as rot
from quadjax._pytree import pytree_dataclass
from quadjax.control import Controller
from quadjax.linearize import flat_step, from_command, state_to_vec, to_command
from quadjax.model import Model, State
from quadjax.params import Params, hover_command

Array = jax.Array


# --------------------------------------------------------------------------
# LQR about hover
# --------------------------------------------------------------------------


def _error(x: Array, pos_sp: Array, u_h: Array) -> Array:
    """(16,) error coordinates: position, velocity, rotation vector (small angle), rates, rotor - hover."""
    q = x[6:10] * jnp.sign(x[6] + 1e-30)
    return jnp.concatenate([x[0:3] - pos_sp, x[3:6], 2.0 * q[1:4], x[10:13], x[13:] - u_h])


def _from_error(e: Array, pos_sp: Array, u_h: Array) -> Array:
    v = 0.5 * e[6:9]
    q = jnp.concatenate([jnp.sqrt(jnp.maximum(1.0 - jnp.sum(v * v), 0.0))[None], v])
    return jnp.concatenate([e[0:3] + pos_sp, e[3:6], q, e[9:12], e[12:] + u_h])


def dare(a: Array, b: Array, q: Array, r: Array, iterations: int = 60) -> Array:
    """Stabilising solution P of ``P = Q + AᵀPA - AᵀPB (R + BᵀPB)⁻¹ BᵀPA`` (structure-preserving doubling)."""
    n = a.shape[0]
    eye = jnp.eye(n, dtype=a.dtype)
    g0 = b @ jnp.linalg.solve(r, b.T)

    def body(_, c):
        ak, gk, hk = c
        w = jnp.linalg.inv(eye + gk @ hk)
        return ak @ w @ ak, gk + ak @ w @ gk @ ak.T, hk + ak.T @ hk @ w @ ak

    _, _, p = jax.lax.fori_loop(0, iterations, body, (a, g0, q))
    return 0.5 * (p + p.T)


class LQRInfo(NamedTuple):
    """The linear model and the solution: ``e_next = A e + B du``, ``du = -K e``."""

    a: Array
    b: Array
    k: Array
    p: Array
    closed_loop_eigenvalues: Array


def hover_linearisation(model: Model, params: Params, dt: float) -> tuple[Array, Array]:
    """(A, B) of the discrete step about hover at the origin, in the error coordinates of :func:`lqr_hover`."""
    n = model.num_rotors
    u_h = jnp.full((n,), hover_command(params, n), params.mass.dtype)
    zero = jnp.zeros(3, params.mass.dtype)

    def g(e, du):
        x = _from_error(e, zero, u_h)
        return _error(flat_step(model, params, x, u_h + du, dt), zero, u_h)

    e0 = jnp.zeros(12 + n, params.mass.dtype)
    a, b = jax.jacfwd(g, argnums=(0, 1))(e0, jnp.zeros(n, params.mass.dtype))
    return a, b


def lqr_hover(
    model: Model, params: Params, dt: float, q: Optional[Any] = None, r: Optional[Any] = None
) -> tuple[Controller, LQRInfo]:
    """Discrete LQR about hover for ``params`` (the controller's belief) at control period ``dt``.

    State error (16,) = position (m), velocity (m/s), attitude (rad, rotation
    vector), body rates (rad/s), rotor speeds minus hover (command unit); input:
    rotor commands minus hover. Default weights: ``Q = diag(100, 100, 100, 10,
    10, 10, 10, 10, 1, 0.1, 0.1, 0.1, 0, 0, 0, 0)`` and ``R = I / u_hover²``.
    The set-point is a :class:`quadjax.control.Setpoint` (position; yaw 0).

    Returns:
      ``(controller, info)`` with ``A, B, K, P`` and the closed-loop
      eigenvalues of ``A - BK`` (all inside the unit circle when stabilising).
    """
    n = model.num_rotors
    dtype = params.mass.dtype
    u_h = hover_command(params, n)
    a, b = hover_linearisation(model, params, dt)
    qm = (
        jnp.diag(jnp.asarray([100.0] * 3 + [10.0] * 3 + [10.0, 10.0, 1.0] + [0.1] * 3 + [0.0] * n, dtype))
        if q is None
        else jnp.asarray(q, dtype)
    )
    rm = jnp.eye(n, dtype=dtype) / u_h**2 if r is None else jnp.asarray(r, dtype)
    p = dare(a, b, qm, rm)
    k = jnp.linalg.solve(rm + b.T @ p @ b, b.T @ p @ a)
    eig = jnp.linalg.eigvals(a - b @ k)
    u_hv = jnp.full((n,), u_h, dtype)

    def init(params_: Params) -> Array:
        return jnp.zeros((), dtype)

    def update(cs: Array, state: State, sp: Any, params_: Params, dt_: Any) -> tuple[Array, Array]:
        e = _error(state_to_vec(state), sp.pos, u_hv)
        u = jnp.clip(u_hv - k @ e, params_.u_min, params_.u_max)
        return u, cs

    return Controller(init, update), LQRInfo(a, b, k, p, eig)


# --------------------------------------------------------------------------
# Time-varying LQR along an optimised trajectory
# --------------------------------------------------------------------------


def tvlqr(p: Any, states: Array, commands: Array, gains: Array) -> Controller:
    """Track an iLQR solution with its own feedback gains.

    ``u_t = to_command(z̄_t + K_t (x - x̄_t))`` with the nominal ``x̄, z̄`` of
    the solution and gains ``K`` (T, n, 17): those of the last iLQR backward
    pass (:func:`quadjax.trajopt.ilqr`) or, more robust under model mismatch,
    :func:`quadjax.trajopt.tracking_gains` (a positive-definite tracking
    cost along the same linearisation). The controller state is the step
    index (after the last step the last command is held). ``p`` is the
    :class:`quadjax.trajopt.Problem` that was solved (its command bounds
    and step).
    """
    zs = from_command(p, commands)
    T = commands.shape[0]

    def init(params_: Params) -> Array:
        return jnp.zeros((), jnp.int32)

    def update(cs: Array, state: State, sp: Any, params_: Params, dt_: Any) -> tuple[Array, Array]:
        i = jnp.minimum(cs, T - 1)
        x = state_to_vec(state)
        dx = x - states[i]
        u = to_command(p, zs[i] + gains[i] @ dx)
        return u, cs + 1

    return Controller(init, update)


# --------------------------------------------------------------------------
# Geometric SE(3) tracking
# --------------------------------------------------------------------------


@pytree_dataclass
class Reference:
    """A flat-output reference at one instant: position and its derivatives, yaw.

    Attributes:
      pos, vel, acc, jerk: (3,) world frame, m, m/s, m/s², m/s³.
      yaw: () rad.
    """

    pos: Array
    vel: Array
    acc: Array
    jerk: Array
    yaw: Array


def figure_eight(t: Array, *, size: tuple = (1.0, 0.5), period: float = 8.0, height: float = 1.0) -> Reference:
    """Lemniscate ``(a sin ωt, b sin 2ωt, height)`` with its derivatives (yaw 0)."""
    w = 2.0 * math.pi / period
    a, b = size
    t = jnp.asarray(t)
    s1, c1, s2, c2 = jnp.sin(w * t), jnp.cos(w * t), jnp.sin(2 * w * t), jnp.cos(2 * w * t)
    z = jnp.zeros_like(t)
    return Reference(
        pos=jnp.stack([a * s1, b * s2, z + height], -1),
        vel=jnp.stack([a * w * c1, 2 * b * w * c2, z], -1),
        acc=jnp.stack([-a * w**2 * s1, -4 * b * w**2 * s2, z], -1),
        jerk=jnp.stack([-a * w**3 * c1, -8 * b * w**3 * c2, z], -1),
        yaw=z,
    )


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
        u_des = control.mix(model, params, thrust, moment)
        u = u_des
        if lag_feedforward and model.motor_lag:
            rate = jnp.where(cs.started, (u_des - cs.u_des) / dt, 0.0)
            u = jnp.clip(u_des + params.tau_up * rate, params.u_min, params.u_max)
        return u, GeometricState(omega_d, u_des, jnp.asarray(True))

    return Controller(init, update)


def _vee(m: Array) -> Array:
    return jnp.stack([m[2, 1], m[0, 2], m[1, 0]])


# --------------------------------------------------------------------------
# Closed-loop rollouts against a time-varying reference
# --------------------------------------------------------------------------


def track(
    model: Model,
    params: Params,
    controller: Controller,
    reference: Callable[[Array], Any],
    state: State,
    dt: float,
    num_steps: int,
    *,
    controller_params: Optional[Params] = None,
    substeps: int = 1,
) -> tuple[State, Array]:
    """Fly ``controller`` against ``reference(t)`` for ``num_steps`` control periods of ``dt``.

    The plant uses ``params``; the controller believes ``controller_params``
    (default the same). The physics takes ``substeps`` steps per control
    period. Returns the states after each period (T, ...) and the commands
    (T, n). Pure: ``vmap`` it over initial states and per-vehicle params.
    """
    from quadjax.simulate import rollout

    cparams = params if controller_params is None else controller_params

    def body(carry, k):
        s, cs = carry
        u, cs = controller.update(cs, s, reference(k * dt), cparams, dt)
        s = rollout(model, params, s, u, dt / substeps, num_steps=substeps, trajectory=False)
        return (s, cs), (s, u)

    (_, _), (states, commands) = jax.lax.scan(body, (state, controller.init(cparams)), jnp.arange(num_steps))
    return states, commands
