"""The residual model: windows simulated with a parameter vector in scaled coordinates, compared with every
measured signal; its jitted residuals and forward-mode linearisation.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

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
    MOTOR_SCALE,
    NUISANCE,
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
        traj = rollout(model, params, state, cmds[preroll_steps:], dt, ext_torque=torque_bias, loop_stages=True)
        acc = specific_force(model, params, traj)
        acc_world = rot.quat_rotate(traj.quat, acc) - params.gravity * jnp.array([0.0, 0.0, 1.0], acc.dtype)[None, :]
        if acc_bias is not None:
            acc = acc + acc_bias[None, :]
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


#: The nuisance groups a fit can hold, each an array of (log, axis) values.
GROUPS_OF_NUISANCE = ("torque_bias", "acc_bias", "rpm_map")


def slots(num_logs: int, num_rotors: int) -> tuple:
    """Every name a fit of ``num_logs`` logs and ``num_rotors`` rotors can optimise, in the order they are
    applied: the vehicle's parameters (C_M/Izz after Izz), the delay, the nuisances shared by every log, then
    each log's own (``torque_bias_x[1]`` ...), then the rotors' thrust scales."""
    per_log = tuple(f"{b}[{k + 1}]" for b in NUISANCE for k in range(num_logs))
    motors = tuple(f"{MOTOR_SCALE}_{k + 1}" for k in range(num_rotors - 1))
    return (*FITTABLE, RATIO, DELAY, *NUISANCE, *per_log, *motors)


@dataclasses.dataclass(frozen=True)
class Structure:
    """What a compiled residual program depends on (the jitted functions' cache key). Which names are
    fitted, fixed nuisance values and a fixed delay are data (:meth:`Problem.layout`), so fits of different
    parameter sets on the same windows, such as a refit with one more name held, share one program."""

    model: Model
    dt: float
    preroll_steps: int
    signals: tuple
    symmetric_lag: bool
    num_logs: int
    rotor_speed: bool
    groups: tuple  # the nuisance groups present (fitted or fixed)
    delay: bool  # a delay, fitted or fixed
    motor_scales: bool
    width: int  # entries of the parameter vector (the fitted names, then zeros)

    @property
    def slots(self) -> tuple:
        return slots(self.num_logs, self.model.num_rotors)


def _where(on: Array, new: Params, old: Params) -> Params:
    """``new`` where ``on``, else ``old``: only the leaves ``new`` replaced are selected."""
    return jax.tree.map(lambda a, b: a if a is b else jnp.where(on, a, b), new, old)


def _vehicle(full: Array, active: Array, start: Params) -> Params:
    """The parameters with every active slot of ``full`` applied (:data:`FITTABLE` in order, then C_M/Izz)."""
    p = start
    for i, name in enumerate(FITTABLE):
        s0 = get_value(start, name)
        new = s0 * jnp.exp(full[i]) if FITTABLE[name].positive else s0 + additive_scale(start, name) * full[i]
        p = _where(active[i], set_value(p, name, new), p)
    i = len(FITTABLE)  # C_M/Izz: after Izz, so that C_M = ratio * (fitted Izz)
    return _where(active[i], set_value(p, RATIO, get_value(start, RATIO) * jnp.exp(full[i])), p)


def _nuisance(st: Structure, layout: dict, full: Array, active: Array, start: Params) -> dict:
    """``torque_bias``, ``acc_bias``, ``rpm_map`` as (num_logs, 3) arrays (None when absent) and the delay."""
    names, dtype = st.slots, full.dtype
    at = {n: i for i, n in enumerate(names)}
    out: dict[str, Any] = dict.fromkeys(GROUPS_OF_NUISANCE)
    out["delay"] = None
    if st.delay:
        i = at[DELAY]
        fitted = jnp.minimum(DELAY_START * jnp.exp(full[i]), MAX_DELAY)
        out["delay"] = jnp.where(active[i], fitted, layout["delay"])
    zeros = jnp.zeros((st.num_logs, 3), dtype)
    base = {"rpm_map": zeros.at[:, :2].set(jnp.asarray(RPM_MAP_START, dtype))}  # else 0
    for group in st.groups:
        values, mask = layout["fixed"][group]
        v = jnp.where(mask, values, base.get(group, zeros))
        for name in NUISANCE:  # each log's and the shared value of every axis: zero unless fitted
            g, axis, _ = nuisance_of(name)
            if g != group:
                continue
            scale = nuisance_scale(start, name)
            own = jnp.stack([full[at[f"{name}[{k + 1}]"]] for k in range(st.num_logs)])
            v = v.at[:, axis].add(scale * full[at[name]] + scale * own)
        out[group] = v
    return out


def _motor_scales(st: Structure, full: Array) -> Optional[Array]:
    """(n,) per-rotor thrust scales with mean 1 (None when not fitted); the last rotor's log-scale is 0."""
    if not st.motor_scales:
        return None
    n = st.model.num_rotors
    first = len(st.slots) - (n - 1)
    e = jnp.exp(jnp.concatenate([full[first:], jnp.zeros(1, full.dtype)]))
    return e / jnp.mean(e)


def _expand(st: Structure, layout: dict, theta: Array) -> tuple[Array, Array]:
    """``(full, active)``: the parameter vector spread over :attr:`Structure.slots` (zero where not fitted)."""
    size = len(st.slots)
    index = layout["index"]
    full = jnp.zeros(size + 1, theta.dtype).at[index].add(theta)[:size]  # padding entries land on the last
    active = jnp.zeros(size + 1, bool).at[index].set(True)[:size]
    return full, active


def structure_residuals(st: Structure, layout: dict, theta: Array, start: Params, win: dict) -> dict:
    """Unweighted residuals of every window at ``theta`` (``st.width`` entries, laid out by ``layout``)."""
    full, active = _expand(st, layout, theta)
    nuis = _nuisance(st, layout, full, active, start)
    for group in GROUPS_OF_NUISANCE:  # each window its own log's values (one log: one)
        if nuis[group] is not None:
            nuis[group] = nuis[group][0] if st.num_logs == 1 else nuis[group][win["log_index"]]
    rpm_map = nuis.pop("rpm_map")
    commands, s0 = win["commands"], win["start"]
    scales = _motor_scales(st, full)
    if scales is not None:  # thrust and moment s_k C u²: the quadratic laws with sqrt(s_k) u (exact, lag linear)
        root = jnp.sqrt(scales)
        commands = commands * root[None, None, :]
        if "rotor" in s0:
            s0 = {**s0, "rotor": s0["rotor"] * root[None, :]}
    pred = simulate_windows(
        st.model,
        _vehicle(full, active, start),
        commands,
        s0,
        st.dt,
        st.preroll_steps,
        symmetric_lag=st.symmetric_lag,
        **nuis,
    )
    if st.rotor_speed:  # the sensor's law on the physical rotor (without the thrust scales)
        rotor = pred["rotor"] if scales is None else pred["rotor"] / root[None, None, :]
        g, o = (
            (rpm_map[..., 0], rpm_map[..., 1])
            if rpm_map.ndim == 1
            else (rpm_map[:, None, None, 0], rpm_map[:, None, None, 1])
        )
        pred["rotor_speed"] = RAD_S_PER_UNIT["rpm"] * (g * rotor + o)
    return residuals(pred, win["targets"])


@dataclasses.dataclass(frozen=True)
class Problem:
    """The static part of an identification problem: the names fitted, the windows' step and signals.

    Its :attr:`structure` is what the jitted programs are compiled for; :meth:`layout` carries the rest
    (which slots the names fill, fixed values) as arrays, and :meth:`pad` the parameter vector to
    ``width`` entries (at least the number of names), so that problems differing only there share one
    program.
    """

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
    width: int = 0  # entries of the compiled parameter vector (0: as many as names)

    @functools.cached_property
    def structure(self) -> Structure:
        groups = {nuisance_of(n)[0] for n in self.names if nuisance_of(n)}
        groups |= {nuisance_of(n)[0] for n, _ in self.fixed_nuisance}
        if self.rotor_speed:
            groups.add("rpm_map")
        return Structure(
            model=self.model,
            dt=self.dt,
            preroll_steps=self.preroll_steps,
            signals=self.signals,
            symmetric_lag=self.symmetric_lag,
            num_logs=self.num_logs,
            rotor_speed=self.rotor_speed,
            groups=tuple(g for g in GROUPS_OF_NUISANCE if g in groups),
            delay=DELAY in self.names or self.fixed_delay is not None,
            motor_scales=any(motor_index(n) is not None for n in self.names),
            width=max(self.width, len(self.names)),
        )

    def layout(self, dtype: Any) -> dict:
        """The names' slots (padding: one past the last) and the fixed delay and nuisances, as arrays."""
        cache = self.__dict__.setdefault("_layouts", {})  # per dtype: identify asks for it at every step
        key = jnp.dtype(dtype)
        if key not in cache:
            cache[key] = self._layout(key)
        return cache[key]

    def _layout(self, dtype: Any) -> dict:
        st = self.structure
        at = {n: i for i, n in enumerate(st.slots)}
        unknown = [n for n in self.names if n not in at]
        if unknown:
            raise ValueError(
                f"parameters {unknown}: not fittable with {self.num_logs} log(s) and {self.model.num_rotors} rotors"
            )
        index = [at[n] for n in self.names] + [len(at)] * (st.width - len(self.names))
        fixed = {}
        for group in st.groups:
            values, mask = np.zeros(3), np.zeros(3, bool)
            for name, value in self.fixed_nuisance:
                g, axis, _ = nuisance_of(name)
                if g == group:
                    values[axis], mask[axis] = value, True
            fixed[group] = (jnp.asarray(values, dtype), jnp.asarray(mask))
        return {
            "index": jnp.asarray(index, jnp.int32),
            "delay": jnp.asarray(0.0 if self.fixed_delay is None else self.fixed_delay, dtype),
            "fixed": fixed,
        }

    def pad(self, theta: Array) -> Array:
        """``theta`` with zeros appended to the structure's width."""
        theta = np.asarray(theta)
        return jnp.asarray(np.concatenate([theta, np.zeros(self.structure.width - theta.shape[0], theta.dtype)]))

    def _expanded(self, theta: Array) -> tuple:
        """``(layout, full, active)`` of ``theta`` (see :func:`_expand`)."""
        layout = self.layout(jnp.asarray(theta).dtype)
        return (layout, *_expand(self.structure, layout, self.pad(theta)))

    def to_params(self, theta: Array, start: Params) -> Params:
        _, full, active = self._expanded(theta)
        return _vehicle(full, active, start)

    def nuisance(self, theta: Array, start: Params) -> dict:
        """``torque_bias``, ``acc_bias`` and ``rpm_map`` as (num_logs, 3) arrays, one row per log (None when not
        fitted), and the ``delay``."""
        layout, full, active = self._expanded(theta)
        return _nuisance(self.structure, layout, full, active, start)

    def motor_scales(self, theta: Array) -> Optional[Array]:
        """(n,) per-rotor thrust scales with mean 1 (None when not fitted)."""
        _, full, _ = self._expanded(theta)
        return _motor_scales(self.structure, full)

    def residuals(self, theta: Array, start: Params, win: dict) -> dict:
        return structure_residuals(self.structure, self.layout(jnp.asarray(theta).dtype), self.pad(theta), start, win)


@functools.partial(jax.jit, static_argnums=0)
def _residuals_jit(st: Structure, layout: dict, theta: Array, start: Params, win: dict) -> dict:
    return structure_residuals(st, layout, theta, start, win)


@functools.partial(jax.jit, static_argnums=0)
def _linearise_jit(st: Structure, layout: dict, theta: Array, start: Params, win: dict) -> tuple[dict, dict]:
    basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
    f = lambda th: structure_residuals(st, layout, th, start, win)
    return jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)), out_axes=(None, -1))(basis)


def residuals_jit(problem: Problem, theta: Array, start: Params, win: dict) -> dict:
    """Residuals of every window (jitted per :attr:`Problem.structure` and window shapes)."""
    layout = problem.layout(jnp.asarray(theta).dtype)
    return _residuals_jit(problem.structure, layout, problem.pad(theta), start, win)


def linearise_jit(problem: Problem, theta: Array, start: Params, win: dict) -> tuple[dict, dict]:
    """Residuals and their Jacobian (trailing parameter axis, one column per name): one batched
    forward-mode JVP per entry of the padded parameter vector, the padding's zero columns dropped."""
    layout = problem.layout(jnp.asarray(theta).dtype)
    res, jac = _linearise_jit(problem.structure, layout, problem.pad(theta), start, win)
    p = len(problem.names)
    return res, {k: np.asarray(v)[..., :p] for k, v in jac.items()}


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
