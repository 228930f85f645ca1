"""The residual model: windows simulated with a parameter vector in scaled coordinates, compared with every
measured signal; its jitted residuals and forward-mode linearisation.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import jax
import jax.numpy as jnp

from quadjax import dynamics
from quadjax import rotations as rot
from quadjax.dynamics import MAX_DELAY, delay_commands, specific_force
from quadjax.model import Model, State
from quadjax.params import (
    RAD_S_PER_UNIT,
    RPM_PER_PWM,
    Params,
    hover_command,
)
from quadjax.simulation import rollout
from quadjax.sysid.identification.parameters import (
    ANGLES,
    COM,
    DELAY,
    DELAY_START,
    FITTABLE,
    RATIO,
    RPM_MAP_START,
    get_value,
    motor_index,
    nuisance_of,
    set_value,
)

__all__ = [
    "Problem",
    "additive_scale",
    "linearise_jit",
    "nuisance_scale",
    "quat_error",
    "residuals",
    "residuals_jit",
    "simulate_windows",
]

Array = jax.Array


def simulate_windows(
    model: Model,
    params: Params,
    commands: Array,
    start: dict,
    dt: float,
    preroll_steps: int,
    torque_bias: Optional[Array] = None,
    acc_bias: Optional[Array] = None,
    delay: Optional[Array] = None,
    symmetric_lag: bool = False,
) -> dict:
    """Predicted signals of every window: dict signal -> (W, L, c).

    The rotors start each window where the motor model leaves them after
    ``preroll_steps`` of the window's first commands, starting from the first
    command. With ``symmetric_lag`` (``tau_up == tau_down``) the recursion
    ``r ← a r + (1 - a) u`` with ``a = exp(-dt/tau)`` is linear and its result
    is computed in closed form as one weighted sum; otherwise it is scanned.

    ``torque_bias`` (3,) or per window (W, 3), N m, acts on the body
    throughout; ``acc_bias`` (3,) or (W, 3), m/s², is added to the predicted
    accelerometer; ``delay`` (s) shifts the commands later in time (see
    :func:`delay_commands`).
    """
    if delay is not None:
        commands = delay_commands(commands, delay, dt)

    def one(cmds, s0, torque_bias, acc_bias):
        if "rotor" in s0:
            rotor = s0["rotor"]
        elif model.motor_lag and preroll_steps and symmetric_lag:
            a = jnp.exp(-dt / params.tau_up)
            w = (1.0 - a) * a ** jnp.arange(preroll_steps - 1, -1, -1, dtype=cmds.dtype)
            rotor = a**preroll_steps * cmds[0] + w @ cmds[:preroll_steps]
        elif model.motor_lag and preroll_steps:
            rotor, _ = jax.lax.scan(
                lambda r, u: (dynamics.motor_step(model, params, r, u, dt), None), cmds[0], cmds[:preroll_steps]
            )
        else:
            rotor = cmds[preroll_steps]
        state = State(pos=s0["pos"], vel=s0["vel"], quat=s0["quat"], omega=s0["omega"], rotor=rotor)
        traj = rollout(model, params, state, cmds[preroll_steps:], dt, ext_torque=torque_bias)
        acc = specific_force(model, params, traj)
        acc_world = rot.quat_rotate(traj.quat, acc) - params.gravity * jnp.array([0.0, 0.0, 1.0], acc.dtype)[None, :]
        if acc_bias is not None:
            acc = acc + acc_bias
        euler = rot.quat_to_euler(traj.quat)
        return {
            "gyro": traj.omega,
            "accel": acc,
            "pos": traj.pos,
            "vel": traj.vel,
            "quat": traj.quat,
            "roll": euler[:, :1],
            "pitch": euler[:, 1:2],
            "yaw": euler[:, 2:],
            "acc_world": acc_world,
            "rotor": traj.rotor,
        }

    axis = lambda b: 0 if b is not None and jnp.ndim(b) == 2 else None  # per window, or one for all
    return jax.vmap(one, in_axes=(0, 0, axis(torque_bias), axis(acc_bias)))(commands, start, torque_bias, acc_bias)


def quat_error(q_meas: Array, q_sim: Array) -> Array:
    """Rotation vector (rad, small-angle: ``2·vec(q_meas* ⊗ q_sim)``, sign-aligned) from measured to simulated."""
    d = rot.quat_mul(rot.quat_conj(q_meas), q_sim)
    return 2.0 * jnp.sign(d[..., :1] + 1e-30) * d[..., 1:]


def residuals(pred: dict, targets: dict) -> dict:
    """Unweighted residuals (simulated - measured) per signal, (W, L, c); angles wrapped to (-π, π]."""
    out = {}
    for s, meas in targets.items():
        if s == "quat":
            out[s] = quat_error(meas, pred[s])
        elif s in ANGLES:
            d = pred[s] - meas
            out[s] = jnp.arctan2(jnp.sin(d), jnp.cos(d))
        else:
            out[s] = pred[s] - meas
    return out


@dataclasses.dataclass(frozen=True)
class Problem:
    """The static part of an identification problem (hashable: the jitted functions' cache key)."""

    model: Model
    names: tuple  # parameters actually optimised (may contain RATIO)
    dt: float
    preroll_steps: int
    signals: tuple
    fixed_delay: Optional[float] = None
    fixed_nuisance: tuple = ()
    symmetric_lag: bool = False
    num_logs: int = 1
    rotor_speed: bool = False  # compare measured rotor speeds with the motor model (rpm_map)

    def to_params(self, theta: Array, start: Params) -> Params:
        p = start
        for i, name in enumerate(self.names):
            if name == DELAY or nuisance_of(name) or motor_index(name) is not None:
                continue
            s0 = get_value(start, name)
            if name == RATIO or FITTABLE[name].positive:
                p = set_value(p, name, s0 * jnp.exp(theta[i]))
            else:
                p = set_value(p, name, s0 + additive_scale(start, name) * theta[i])
        return p

    def nuisance(self, theta: Array, start: Params) -> dict:
        """``torque_bias`` and ``acc_bias`` as (num_logs, 3) arrays, one row per log (None when not fitted)."""
        out: dict[str, Any] = {"torque_bias": None, "acc_bias": None, "rpm_map": None, "delay": None}
        if self.fixed_delay is not None:
            out["delay"] = jnp.asarray(self.fixed_delay, theta.dtype)
        zeros = jnp.zeros((self.num_logs, 3), theta.dtype)
        base = {"rpm_map": zeros.at[:, :2].set(jnp.asarray(RPM_MAP_START, theta.dtype))}  # else 0
        for name, value in self.fixed_nuisance:
            group, axis, _ = nuisance_of(name)
            out[group] = (base.get(group, zeros) if out[group] is None else out[group]).at[:, axis].set(value)
        if self.rotor_speed and out["rpm_map"] is None:
            out["rpm_map"] = base["rpm_map"]
        for i, name in enumerate(self.names):
            if name == DELAY:
                out["delay"] = jnp.minimum(DELAY_START * jnp.exp(theta[i]), MAX_DELAY)
            elif nuisance_of(name):
                group, axis, log = nuisance_of(name)
                if out[group] is None:
                    out[group] = base.get(group, zeros)
                rows = slice(None) if log is None else log
                out[group] = out[group].at[rows, axis].add(nuisance_scale(start, name) * theta[i])
        return out

    def motor_scales(self, theta: Array) -> Optional[Array]:
        """(n,) per-rotor thrust scales with mean 1 (None when not fitted)."""
        idx = [(i, motor_index(n)) for i, n in enumerate(self.names) if motor_index(n) is not None]
        if not idx:
            return None
        logs = jnp.zeros(self.model.num_rotors, theta.dtype)
        for i, k in idx:
            logs = logs.at[k].set(theta[i])
        e = jnp.exp(logs)
        return e / jnp.mean(e)

    def residuals(self, theta: Array, start: Params, win: dict) -> dict:
        nuis = self.nuisance(theta, start)
        for group in ("torque_bias", "acc_bias", "rpm_map"):  # each window its own log's values (one log: one)
            if nuis[group] is not None:
                nuis[group] = nuis[group][0] if self.num_logs == 1 else nuis[group][win["log_index"]]
        rpm_map = nuis.pop("rpm_map")
        commands, s0 = win["commands"], win["start"]
        scales = self.motor_scales(theta)
        if scales is not None:  # thrust and moment s_k C u²: the quadratic laws with sqrt(s_k) u (exact, lag linear)
            root = jnp.sqrt(scales)
            commands = commands * root[None, None, :]
            if "rotor" in s0:
                s0 = {**s0, "rotor": s0["rotor"] * root[None, :]}
        pred = simulate_windows(
            self.model,
            self.to_params(theta, start),
            commands,
            s0,
            self.dt,
            self.preroll_steps,
            symmetric_lag=self.symmetric_lag,
            **nuis,
        )
        if self.rotor_speed:  # the sensor's law on the physical rotor (without the thrust scales)
            rotor = pred["rotor"] if scales is None else pred["rotor"] / root[None, None, :]
            g, o = (
                (rpm_map[..., 0], rpm_map[..., 1])
                if rpm_map.ndim == 1
                else (rpm_map[:, None, None, 0], rpm_map[:, None, None, 1])
            )
            pred["rotor_speed"] = RAD_S_PER_UNIT["rpm"] * (g * rotor + o)
        return residuals(pred, win["targets"])


@functools.partial(jax.jit, static_argnums=0)
def residuals_jit(problem: Problem, theta: Array, start: Params, win: dict) -> dict:
    return problem.residuals(theta, start, win)


@functools.partial(jax.jit, static_argnums=0)
def linearise_jit(problem: Problem, theta: Array, start: Params, win: dict) -> tuple[dict, dict]:
    """Residuals and their Jacobian (trailing parameter axis): one batched forward-mode JVP per parameter."""
    basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
    f = lambda th: problem.residuals(th, start, win)
    return jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)), out_axes=(None, -1))(basis)


def nuisance_scale(params: Params, name: str) -> Array:
    group, axis, _ = nuisance_of(name)
    if group == "torque_bias":
        return 0.01 * params.mass * params.gravity * params.arm_length  # 1 % of the weight at the arm
    if group == "rpm_map":  # 1 % of the gain, 100 rpm
        return (0.01 * RPM_MAP_START[0] if axis == 0 else 100.0) * jnp.ones_like(params.mass)
    return 0.1 * jnp.ones_like(params.mass)  # m/s²


def additive_scale(params: Params, name: str) -> Array:
    """Scale of a signed parameter: its hover-level magnitude (thrust per rotor, or that over the command).

    Aerodynamic moments: rate damping that halves a body rate in 0.1 s
    (I / 0.1 s), and a velocity moment of 1 % of the weight at the arm per m/s;
    a centre-of-mass offset: 1 mm.
    """
    if name.startswith("rate_damping"):
        return params.inertia["xyz".index(name[-1])] / 0.1
    if name.startswith("velocity_moment"):
        return 0.01 * params.mass * params.gravity * params.arm_length
    if name in COM:
        return 1e-3 * jnp.ones_like(params.mass)  # 1 mm
    if name == "rotor_inertia":  # 1e-7 kg m² (a Crazyflie rotor and propeller: about 4e-8), per count in PWM
        per_count = 1.0 if params.command_unit in RAD_S_PER_UNIT else RPM_PER_PWM * RAD_S_PER_UNIT["rpm"]
        return 1e-7 * per_count * jnp.ones_like(params.mass)
    u_h = hover_command(params)
    f_h = params.mass * params.gravity / 4.0
    return f_h if name == "thrust_const" else f_h / u_h
