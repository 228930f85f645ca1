"""Minimum-snap references through waypoints, the states and commands that fly them by differential
flatness, and the commands of a feedback controller flying them (a warm start)."""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import control
from quadjax import rotations as rot
from quadjax.linearize import vec_to_state
from quadjax.model import Model
from quadjax.params import Params
from quadjax.trajopt.problems import Problem

__all__ = [
    "PiecewisePolynomial",
    "flat_states_and_commands",
    "min_snap",
    "tracked_commands",
]

Array = jax.Array


# Minimum snap and differential flatness
# --------------------------------------------------------------------------


class PiecewisePolynomial(NamedTuple):
    """Piecewise 7th-order polynomial in 3-D: ``coefs`` (M, 8, 3) in local time, ``times`` (M+1,)."""

    coefs: np.ndarray
    times: np.ndarray

    def __call__(self, t: Any, derivative: int = 0) -> np.ndarray:
        t = np.clip(np.asarray(t, float), self.times[0], self.times[-1])
        seg = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        tau = t - self.times[seg]
        out = np.zeros(t.shape + (3,))
        for i in range(derivative, 8):
            fac = math.factorial(i) / math.factorial(i - derivative)
            out += fac * (tau ** (i - derivative))[..., None] * self.coefs[seg, i]
        return out


def min_snap(waypoints: Any, times: Any) -> PiecewisePolynomial:
    """The minimum-snap path through ``waypoints`` (K, 3) at ``times`` (K,), at rest at both ends.

    Piecewise 7th-order polynomials, one per segment, minimising ``∫ |d⁴p/dt⁴|²``
    subject to passing through every waypoint, continuity of velocity,
    acceleration, jerk and snap at interior waypoints, and zero velocity,
    acceleration and jerk at the ends (Mellinger & Kumar 2011), solved as
    one equality-constrained QP (KKT system) per axis.
    """
    wp = np.asarray(waypoints, float)
    ts = np.asarray(times, float)
    if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2 or ts.shape != (wp.shape[0],):
        raise ValueError(f"min_snap: waypoints {wp.shape} and times {ts.shape}: expected (K, 3) and (K,), K >= 2")
    if np.any(np.diff(ts) <= 0):
        raise ValueError(f"min_snap: times {ts.tolist()} must increase")
    m = wp.shape[0] - 1
    nc = 8 * m

    def basis(tau, d):
        row = np.zeros(8)
        for i in range(d, 8):
            row[i] = math.factorial(i) / math.factorial(i - d) * tau ** (i - d)
        return row

    q = np.zeros((nc, nc))
    for s in range(m):
        h = ts[s + 1] - ts[s]
        for i in range(4, 8):
            for j in range(4, 8):
                ci = math.factorial(i) / math.factorial(i - 4)
                cj = math.factorial(j) / math.factorial(j - 4)
                q[8 * s + i, 8 * s + j] = ci * cj * h ** (i + j - 7) / (i + j - 7)
    rows, rhs = [], []

    def add(row, val):
        rows.append(row)
        rhs.append(val)

    for s in range(m):
        h = ts[s + 1] - ts[s]
        r = np.zeros(nc)
        r[8 * s : 8 * s + 8] = basis(0.0, 0)
        add(r, wp[s])
        r = np.zeros(nc)
        r[8 * s : 8 * s + 8] = basis(h, 0)
        add(r, wp[s + 1])
    for d in (1, 2, 3):
        r = np.zeros(nc)
        r[0:8] = basis(0.0, d)
        add(r, np.zeros(3))
        r = np.zeros(nc)
        r[8 * (m - 1) : 8 * m] = basis(ts[-1] - ts[-2], d)
        add(r, np.zeros(3))
    for s in range(m - 1):
        h = ts[s + 1] - ts[s]
        for d in (1, 2, 3, 4):
            r = np.zeros(nc)
            r[8 * s : 8 * s + 8] = basis(h, d)
            r[8 * (s + 1) : 8 * (s + 1) + 8] = -basis(0.0, d)
            add(r, np.zeros(3))
    a = np.asarray(rows)
    b = np.asarray(rhs)
    kkt = np.block([[2 * q, a.T], [a, np.zeros((a.shape[0], a.shape[0]))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros((nc, 3)), b]), rcond=None)[0]
    return PiecewisePolynomial(sol[:nc].reshape(m, 8, 3), ts)


def flat_states_and_commands(
    model: Model, params: Params, ref: Callable[[np.ndarray, int], np.ndarray], times: np.ndarray, yaw: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Differential flatness: states (N, 17) and rotor commands (N, n) that fly ``ref`` (yaw held).

    ``ref(t, d)`` gives the d-th derivative of the position (N, 3). Thrust and
    attitude from the acceleration, body rates from the jerk, angular
    acceleration by differentiating the rates numerically, torques from
    Euler's equations, rotor forces from the mixer, and the motor lag
    inverted (``u_cmd = u + tau u̇``).
    """
    g = float(params.gravity)
    m = float(params.mass)
    acc = ref(times, 2) + np.array([0.0, 0.0, g])
    jerk = ref(times, 3)
    thrust = m * np.linalg.norm(acc, axis=-1)
    zb = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=-1, keepdims=True)
    xb = np.cross(yb, zb)
    rmat = np.stack([xb, yb, zb], axis=-1)
    h = (m / thrust)[:, None] * (jerk - np.sum(zb * jerk, axis=-1, keepdims=True) * zb)
    omega = np.stack([-np.sum(h * yb, -1), np.sum(h * xb, -1), np.zeros_like(thrust)], axis=-1)
    omega_dot = np.gradient(omega, times, axis=0)
    inertia = np.asarray(params.inertia, float)
    torque = inertia * omega_dot + np.cross(omega, inertia * omega)
    mix = jax.vmap(lambda f, tq: control.mix(model, params, f, tq))
    u = np.asarray(mix(jnp.asarray(thrust, params.mass.dtype), jnp.asarray(torque, params.mass.dtype)))
    if model.motor_lag:
        u_cmd = u + float(params.tau_up) * np.gradient(u, times, axis=0)
    else:
        u_cmd = u
    u_cmd = np.clip(u_cmd, float(params.u_min), float(params.u_max))
    quat = np.asarray(rot.rotmat_to_quat(jnp.asarray(rmat)))
    states = np.concatenate([ref(times, 0), ref(times, 1), quat, omega, u], axis=-1)
    return states, u_cmd


def tracked_commands(model: Model, params: Params, p: Problem, poly: "PiecewisePolynomial", t0: float = 0.0) -> Array:
    """Commands (T, n) of the geometric controller tracking ``poly`` from ``p.x0`` at the problem's step.

    Flatness gives the reference's thrust, attitude and rates; closing the
    loop keeps the open-loop-unstable vehicle on it, so the commands are a
    warm start that stays near the reference for the whole horizon.
    """

    dt = float(p.dt)
    ts = t0 + dt * np.arange(p.horizon + 1)
    dtype = p.x0.dtype
    ref = control.Reference(
        pos=jnp.asarray(poly(ts), dtype),
        vel=jnp.asarray(poly(ts, 1), dtype),
        acc=jnp.asarray(poly(ts, 2), dtype),
        jerk=jnp.asarray(poly(ts, 3), dtype),
        yaw=jnp.zeros(len(ts), dtype),
    )
    at = lambda t: jax.tree.map(lambda a: a[jnp.clip(jnp.round(t / dt).astype(jnp.int32), 0, len(ts) - 1)], ref)
    gains = control.geometric_gains(dtype, kr=200.0, kw=25.0)  # tame enough for a 20 ms control period
    _, us = control.track(
        model, params, control.geometric(model, gains), at, vec_to_state(p.x0), dt, p.horizon, substeps=4
    )
    return us


# --------------------------------------------------------------------------
