"""Linear-quadratic regulators as pure ``(init, update)`` pairs.

* :func:`lqr_hover` -- LQR about hover from the autodiff linearisation of
  the discrete step (``jax.jacfwd``) and a discrete Riccati solution
  (structure-preserving doubling);
* :func:`tvlqr` -- time-varying LQR along an optimised trajectory, with the
  gains of the last iLQR backward pass.

``update(ctrl_state, state, reference, params, dt) -> (command, ctrl_state)``
as for :func:`quadjax.control.cascaded_pid`. States are of the quaternion
formulation.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp

from quadjax.control.pid import Controller
from quadjax.linearize import flat_step, from_command, state_to_vec, to_command
from quadjax.model import Model, State
from quadjax.params import Params, hover_command

__all__ = [
    "LQRInfo",
    "dare",
    "hover_linearisation",
    "lqr_hover",
    "tvlqr",
]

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
