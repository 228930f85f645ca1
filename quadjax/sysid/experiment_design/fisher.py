"""What a flight says about the parameters: the flight flown by the cascaded PID, the Fisher information of
the identification's windows, its Schur complement and the Cramér–Rao standard errors, and the figure-8
yardstick."""

from __future__ import annotations

import functools
import math
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import control
from quadjax.control import Reference
from quadjax.dynamics import specific_force
from quadjax.model import Model, State, initial_state
from quadjax.params import Params
from quadjax.simulation import rollout
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import SensorNoise

__all__ = [
    "BIAS_SCALE",
    "COM_SCALE",
    "DEFAULT_FIT",
    "DEFAULT_INTEREST",
    "additive_unit",
    "figure8_standard_errors",
    "fly",
    "fly_jit",
    "information",
    "information_jit",
    "marginal_information",
    "standard_errors",
    "theta_to_params",
]

Array = jax.Array


#: The parameters a design is for, unless told otherwise; the other fitted ones are nuisances.
DEFAULT_INTEREST = ("Ixx", "Iyy", "Izz", "C_M")


DEFAULT_FIT = ("C_F", "C_M", "Ixx", "Iyy", "Izz", "tau", "torque_bias", "motor_scale", "com")


#: Signed parameters enter the information additively, in these units (N m, m); positive ones relatively.
BIAS_SCALE = 1e-5


COM_SCALE = 1e-3


def additive_unit(name: str) -> Optional[tuple[float, str]]:
    if I.nuisance_of(name):
        return BIAS_SCALE, "N m"
    if name in I.COM:
        return COM_SCALE, "m"
    return None


def fly(model: Model, params: Params, ref: Reference, dt: float) -> tuple[State, Array]:
    """Fly ``ref`` (sampled every ``dt``) with the cascaded PID; returns states before each step and the commands."""
    ctrl = control.cascaded_pid(model)
    s0 = initial_state(model, params, pos=ref.pos[0])

    def one(carry, xs):
        s, cs = carry
        p, v, y = xs
        u, cs = ctrl.update(cs, s, control.Setpoint(pos=p, vel=v, yaw=y), params, dt)
        u = jnp.clip(u, params.u_min, params.u_max)
        s_next = rollout(model, params, s, u, dt, num_steps=1, trajectory=False, loop_stages=True)
        return (s_next, cs), (s, u)

    _, (states, commands) = jax.lax.scan(one, (s0, ctrl.init(params)), (ref.pos, ref.vel, ref.yaw))
    return states, commands


def theta_to_params(names: Sequence[str], params: Params, theta: Array, num_rotors: int) -> tuple[Params, Array, Array]:
    """Params at ``theta`` (relative for positive parameters, 1e-5 N m units for the torque bias), the bias, and
    the square roots of the per-rotor thrust scales (mean-1 scales, applied to the commands as identify does)."""
    bias = jnp.zeros(3, params.mass.dtype)
    log_scale = jnp.zeros(num_rotors, params.mass.dtype)
    p = params
    for i, name in enumerate(names):
        nb, k = I.nuisance_of(name), I.motor_index(name)
        if nb is not None:
            bias = bias.at[nb[1]].set(BIAS_SCALE * theta[i])
        elif k is not None:
            log_scale = log_scale.at[k].set(theta[i])
        elif name in I.COM:
            p = I.set_value(p, name, I.get_value(params, name) + COM_SCALE * theta[i])
        else:
            p = I.set_value(p, name, I.get_value(params, name) * jnp.exp(theta[i]))
    e = jnp.exp(log_scale)
    return p, bias, jnp.sqrt(e / jnp.mean(e))


def information(
    model: Model,
    params: Params,
    states: State,
    commands: Array,
    dt: Any,
    names: Sequence[str],
    window: float,
    noise: SensorNoise,
    scale: Any = 1.0,
    window_steps: Optional[int] = None,
) -> Array:
    """Fisher information of ``names`` from a flight (states before each command), in the identification's windows.

    Each window of ``window`` seconds starts from the true state (rotor speeds
    included) and is simulated open loop with the flight's commands, as
    :func:`quadjax.sysid.identification.identify` does; the sensitivities of its gyro and
    accelerometer samples to ``names`` (relative for positive parameters) are
    weighted by the sensor noise. ``scale`` multiplies the result (e.g. the
    number of times the flight is repeated). ``window_steps`` gives the window
    in steps where ``dt`` is traced.
    """
    L = int(round(window / dt)) if window_steps is None else window_steps
    start, cmds = _windows(states, commands, L)
    return _gram(model, params, start, cmds, dt, names, noise, scale)


def _windows(states: State, commands: Array, steps: int) -> tuple[State, Array]:
    """The windows of ``steps`` commands each: their start states and (W, steps, n) commands."""
    num = (commands.shape[0] - 1) // steps
    start = jax.tree.map(lambda x: x[jnp.arange(num) * steps], states)
    return start, commands[: num * steps].reshape(num, steps, -1)


def _gram(
    model: Model,
    params: Params,
    start: State,
    cmds: Array,
    dt: Any,
    names: Sequence[str],
    noise: SensorNoise,
    scale: Any = 1.0,
    weight: Optional[Array] = None,
) -> Array:
    """``scale JᵀJ`` of the windows' noise-weighted gyro and accelerometer samples, ``weight`` (W,) 0 or 1 per
    window."""
    sig = [(s, getattr(noise, s)) for s in ("gyro", "accel") if getattr(noise, s)]
    if not sig:
        raise ValueError("information: the sensor noise has neither gyro nor accelerometer (nothing is measured)")

    def outputs(theta):
        p, bias, root = theta_to_params(names, params, theta, model.num_rotors)

        def one(s0, u):
            s0 = s0.replace(rotor=s0.rotor * root)
            traj = rollout(model, p, s0, u * root[None, :], dt, ext_torque=bias, loop_stages=True)
            out = {"gyro": traj.omega, "accel": specific_force(model, p, traj)}
            return jnp.concatenate([out[s].reshape(-1) / sd for s, sd in sig])

        out = jax.vmap(one)(start, cmds)
        return (out if weight is None else out * weight[:, None]).reshape(-1)

    theta0 = jnp.zeros(len(names), cmds.dtype)
    jac = jax.jacfwd(outputs)(theta0)
    return scale * jac.T @ jac


def marginal_information(info: Array, names: Sequence[str], interest: Sequence[str]) -> Array:
    """The information about ``interest`` with the other parameters free: the Schur complement."""
    i = np.array([names.index(n) for n in interest])
    o = np.array([k for k in range(len(names)) if names[k] not in interest], int)
    a = info[np.ix_(i, i)]
    if len(o) == 0:
        return a
    b, c = info[np.ix_(i, o)], info[np.ix_(o, o)]
    c = c + 1e-9 * jnp.trace(c) / len(o) * jnp.eye(len(o), dtype=c.dtype)
    return a - b @ jnp.linalg.solve(c, b.T)


def standard_errors(info: np.ndarray, names: Sequence[str]) -> dict:
    """Standard errors from an information matrix (inf where it is singular), plus ``C_M/Izz``: relative for
    positive parameters, absolute for the torque bias (N m) and the centre-of-mass offset (m)."""
    info = np.asarray(info, float)
    d = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    w, v = np.linalg.eigh(info / np.outer(d, d))  # correlation form: the scales drop out
    good = w > 1e-12 * max(float(w.max()), 1e-300)
    cov = (v[:, good] / w[good]) @ v[:, good].T / np.outer(d, d)
    var = np.diag(cov).copy()
    if not good.all():  # a direction without information: every parameter with a share in it is undetermined
        var[np.abs(v[:, ~good]).max(axis=1) > 1e-3] = np.inf
    out = {}
    for k, name in enumerate(names):
        s = float(np.sqrt(var[k])) if np.isfinite(var[k]) else math.inf
        add = additive_unit(name)
        out[name] = s * add[0] if add else s  # signed parameters: absolute (N m, m)
    if "C_M" in names and "Izz" in names:
        a, b = names.index("C_M"), names.index("Izz")
        r = var[a] + var[b] - 2 * cov[a, b]
        out[I.RATIO] = float(np.sqrt(max(r, 0.0))) if np.isfinite(r) else math.inf
    return out


#: Windows per compiled piece of :func:`information_jit`.
PIECE = 64


def information_jit(model, names, window_steps, noise, params, states, commands, dt, scale):
    """:func:`information` of a flight of concrete arrays, ``window_steps`` steps per window, compiled in pieces
    of :data:`PIECE` windows (the last filled with windows of zero weight), so that flights of every length (the
    design and its figure-8 yardstick) share one compiled program."""
    start, cmds = _windows(states, commands, window_steps)
    num = cmds.shape[0]
    total = jnp.zeros((len(names), len(names)), cmds.dtype)
    dt, scale = (jnp.asarray(x, cmds.dtype) for x in (dt, scale))  # Python numbers or arrays: one program
    for lo in range(0, num, PIECE):
        idx = np.minimum(np.arange(lo, lo + PIECE), num - 1)
        weight = jnp.asarray(np.arange(lo, lo + PIECE) < num, cmds.dtype)
        part = jax.tree.map(lambda x, idx=idx: x[idx], start)
        total = total + _gram_jit(model, tuple(names), noise, params, part, cmds[idx], dt, scale, weight)
    return total


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _gram_jit(model, names, noise, params, start, cmds, dt, scale, weight):
    return _gram(model, params, start, cmds, dt, names, noise, scale, weight)


def figure8_standard_errors(
    params: Params,
    *,
    duration: float = 20.0,
    fit: Sequence[str] = DEFAULT_FIT,
    model: Optional[Model] = None,
    rate: float = 500.0,
    window: float = 0.1,
    noise: SensorNoise = SensorNoise(),
    centre: Sequence[float] = (0.0, 0.0, 1.0),
    design_rate: float = 250.0,
    size: tuple = (1.0, 0.5),
    period: float = 8.0,
    max_yaw: float = 1.0,
    yaw_period: float = 6.0,
) -> dict:
    """Predicted relative standard errors from a closed-loop figure-8 (with slow yaw) of ``duration`` s.

    The yardstick for :func:`design`: the lemniscate of
    :func:`quadjax.control.figure_eight` with its velocity as
    feed-forward, heading swinging ±``max_yaw`` rad, the flight of
    :func:`quadjax.sysid.synthetic.excitation_flight` with ``path="figure8"``.
    """
    from quadjax.control import figure_eight

    model = Model() if model is None else model
    names = I.expand_names(list(fit), model.num_rotors)
    if any(n in I.COM for n in names):
        model = model.replace(com_offset=True)
    dt = 1.0 / design_rate
    t = jnp.asarray(dt * np.arange(int(round(duration / dt)) + 1), params.mass.dtype)
    ref = figure_eight(t, size=size, period=period, height=float(centre[2]))
    ref = ref.replace(
        pos=ref.pos + jnp.asarray([centre[0], centre[1], 0.0], ref.pos.dtype)[None, :],
        yaw=max_yaw * jnp.sin(2 * jnp.pi * t / yaw_period),
    )
    states, cmds = fly_jit(model, params, ref, dt)
    # The vehicle starts on the lemniscate at rest: skip the first second of catching up.
    skip = int(round(1.0 / dt))
    info = information_jit(
        model,
        tuple(names),
        int(round(window / dt)),
        noise,
        params,
        jax.tree.map(lambda x: x[skip:], states),
        cmds[skip:],
        dt,
        rate / design_rate,
    )
    return standard_errors(np.asarray(info), names)


@functools.partial(jax.jit, static_argnames=("model",))
def fly_jit(model, params, ref, dt):
    return fly(model, params, ref, dt)
