"""Synthetic flight logs: fly a vehicle in simulation and record what its sensors would.

Used to test identification against known parameters and by ``make demo``.
The vehicle flies with the cascaded PID between random set-points while a
multisine excitation is added to each rotor command (saturated to the command
range, as a real motor driver would). The controller runs at the log rate and
believes ``controller_params`` (the nominal preset), while the plant uses the
"true" ``params``; the physics is integrated with a step four times finer than
the log's, so an identification at the log rate does not share its
discretisation.

Sensor models (each optional, Gaussian, independent per sample):
gyro (rad/s), accelerometer (m/s², body-frame specific force), position (m)
and attitude (small rotation of σ rad about a random axis) as from a
motion-capture system, and optionally measured rotor speeds (rad/s).

:class:`Imperfections` makes the flight a replica of a real vehicle's: per-motor
thrust differences, a centre-of-mass offset, battery sag, gyro vibration noise
that is not white, a rotor-speed sensor with quantisation, lag and a faulty
channel, and (``torque_bias``) a trim torque that differs between flights. The
model that identification fits has none of them, as a real vehicle's would not.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import control
from quadjax import rotations as rot
from quadjax.control import figure_eight
from quadjax.dynamics import specific_force
from quadjax.model import Model, initial_state
from quadjax.params import RAD_S_PER_UNIT, Params, has_com_offset, hover_command
from quadjax.simulation import rollout
from quadjax.sysid.logs import FlightLog

__all__ = [
    "Imperfections",
    "SensorNoise",
    "excitation_flight",
    "replica",
]


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the simulated sensors (0 for noiseless, None to not log the signal).

    Defaults are those of a Crazyflie in flight with a motion-capture system:
    gyro about 1 deg/s and accelerometer about 0.2 m/s² (propeller vibration
    dominates the datasheet noise), position 0.5 mm, attitude 0.3 deg.
    """

    gyro: Optional[float] = 0.02
    accel: Optional[float] = 0.2
    pos: Optional[float] = 5e-4
    quat: Optional[float] = 5e-3
    rotor_speed: Optional[float] = None  # rad/s; None: no rotor-speed sensor


@dataclasses.dataclass(frozen=True)
class Imperfections:
    """What a real vehicle has and the identified model does not (all off by default).

    Attributes:
      motor_scale: (n,) thrust and yaw moment of each rotor relative to the
        model's at the same rotor speed (props and motors differ by several
        per cent; a chipped prop gives less).
      com_offset: (x, y) m, centre of mass from the rotors' centre in the body
        frame, added to the plant's ``params.com_offset`` (``Model(com_offset=True)``:
        the thrust acts about it, a torque ``(-c_y T, c_x T, 0)`` that grows
        with the collective thrust ``T``).
      battery_sag: fractional loss of thrust per command² from the start to the
        end of the flight (linear in time), as a battery empties under PWM
        commands; ``vbat`` the logged battery voltage at start and end.
      gyro_vibration: rad/s, standard deviation of coloured gyro noise (first
        order, correlation time ``vibration_time`` s) on top of the white noise:
        propeller vibration that a low-pass in the sensor leaves correlated.
      rpm_quantum: rad/s, resolution of the rotor-speed sensor; ``rpm_lag``
        its delay in samples; ``rpm_fault`` ``(rotor, lo, hi, factor)``: that
        channel reads ``factor`` times the true speed between ``lo`` and ``hi``
        rad/s (a deck that misreads a range, as some do).

    Per-motor scales and battery sag act on the plant through its commands
    (``u·sqrt(scale)``), which is exact for the pure quadratic thrust and moment
    laws; they need ``thrust_const = thrust_lin = 0``.
    """

    motor_scale: Optional[tuple] = None
    com_offset: tuple = (0.0, 0.0)
    battery_sag: float = 0.0
    vbat: tuple = (4.15, 3.75)
    gyro_vibration: float = 0.0
    vibration_time: float = 0.02
    rpm_quantum: float = 0.0
    rpm_lag: int = 0
    rpm_fault: Optional[tuple] = None


def replica(seed: int = 0, num_rotors: int = 4) -> Imperfections:
    """Imperfections of the size a real Crazyflie shows: motors ±5 %, CoM 1-2 mm off, 6 % sag, vibration."""
    rng = np.random.default_rng(seed)
    scale = 1.0 + rng.uniform(-0.05, 0.05, num_rotors)
    ang = rng.uniform(0, 2 * np.pi)
    r = rng.uniform(1e-3, 2e-3)
    return Imperfections(
        motor_scale=tuple(float(s) for s in scale / scale.mean()),
        com_offset=(r * math.cos(ang), r * math.sin(ang)),
        battery_sag=0.06,
        gyro_vibration=0.05,
        rpm_quantum=10.0 * RAD_S_PER_UNIT["rpm"],
        rpm_lag=2,
    )


def excitation_flight(
    params: Params,
    *,
    duration: float = 30.0,
    rate: float = 500.0,
    model: Optional[Model] = None,
    controller_params: Optional[Params] = None,
    excitation: float = 0.15,
    setpoint_every: float = 1.5,
    box: float = 0.5,
    max_yaw: float = 1.0,
    noise: SensorNoise = SensorNoise(),
    torque_bias: Any = None,
    imperfections: Optional[Imperfections] = None,
    path: Any = "setpoints",
    seed: int = 0,
    source: str = "<synthetic>",
    pwm_map: Optional[tuple[float, float]] = None,
) -> FlightLog:
    """Simulate a flight and return its log.

    Args:
      params: the true parameters of the simulated vehicle.
      duration: log length (s).
      rate: log rate (Hz); the controller runs at ``rate``.
      model: plant structure (default ``Model()``).
      controller_params: what the controller believes (default ``params``).
      excitation: amplitude of each rotor's multisine, as a fraction of the hover command.
      setpoint_every: a new random set-point every so many seconds,
      box: within ±box m of (0, 0, 1)
      max_yaw: and ±max_yaw rad of heading.
      noise: sensor noise levels.
      torque_bias: (3,) N m, a constant body torque the vehicle flies with
        (a centre-of-mass offset, a bent motor mount: the trim a real flight
        has and the controller's integral terms absorb); None for none.
      imperfections: see :class:`Imperfections` (None: an ideal vehicle).
      path: ``"setpoints"`` (a new random set-point every ``setpoint_every``
        s) or ``"figure8"`` (a 2 m x 1 m lemniscate every 8 s with its velocity
        as feed-forward, heading swinging ±``max_yaw`` over 6 s: the
        closed-loop figure-8s and slow yaw of a real identification flight), or
        a function of the log's times returning a
        :class:`quadjax.control.Reference` to track (its position,
        velocity as feed-forward, and yaw), such as
        :meth:`quadjax.sysid.experiment_design.Design.reference`.
      seed: everything random derives from it.
      pwm_map: ``(rpm_per_pwm, rpm_offset)``: log the commands as PWM counts,
        ``pwm = (rpm - rpm_offset) / rpm_per_pwm``, as a motor driver that sets
        PWM does (``params`` in rpm; the rotor-speed sensor still reads rpm).
        In PWM the plant's thrust law is then the full quadratic
        ``C_F (a·pwm + b)²``, its yaw moment ``C_M (a·pwm + b)²``.
    """
    model = Model() if model is None else model
    cparams = params if controller_params is None else controller_params
    dt = 1.0 / rate
    num = int(round(duration * rate))
    rng = np.random.default_rng(seed)
    n = model.num_rotors
    u_h = float(hover_command(params, n))
    # Multisine per rotor: 6 random frequencies in 0.3-12 Hz, random phases.
    t = dt * np.arange(num)
    freqs = rng.uniform(0.3, 12.0, size=(n, 6))
    phases = rng.uniform(0, 2 * np.pi, size=(n, 6))
    exc = excitation * u_h * np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None]).sum(-1) / math.sqrt(3.0)
    hold = max(1, int(round(setpoint_every * rate)))
    num_sp = num // hold + 1
    sp_pos = np.c_[rng.uniform(-box, box, (num_sp, 2)), 1.0 + rng.uniform(-box, box, (num_sp, 1))]
    sp_yaw = rng.uniform(-max_yaw, max_yaw, num_sp)
    sp_idx = np.arange(num) // hold
    dtype = params.mass.dtype
    imp = imperfections or Imperfections()
    sp_p, sp_v, sp_y, s0 = _path(path, t, num, model, params, max_yaw, sp_pos[sp_idx], sp_yaw[sp_idx])
    plant_scale = _plant_scale(imp, params, n, t, dt)
    tb = jnp.zeros(3, dtype) if torque_bias is None else jnp.asarray(torque_bias, dtype)
    plant = params.replace(com_offset=params.com_offset + jnp.asarray(imp.com_offset, dtype))
    plant_model = model.replace(com_offset=True) if has_com_offset(plant) else model
    states, commands = _fly(
        plant_model,
        plant,
        cparams,
        s0,
        jnp.asarray(exc, dtype),
        jnp.asarray(sp_p, dtype),
        jnp.asarray(sp_v, dtype),
        jnp.asarray(sp_y, dtype),
        dt,
        tb,
        jnp.asarray(plant_scale, dtype),
    )
    truth = jax.tree.map(np.asarray, states)
    accel = np.asarray(specific_force(model, params, states))
    fields: dict[str, Any] = {"time": t, "commands": np.asarray(commands, float)}
    unit = params.command_unit
    if pwm_map is not None:
        if params.command_unit != "rpm" or not (len(pwm_map) == 2 and float(pwm_map[0]) > 0):
            raise ValueError(
                f"excitation_flight: pwm_map = {pwm_map!r} needs params in rpm (got {params.command_unit!r}) "
                f"and (rpm_per_pwm > 0, rpm_offset)"
            )
        fields["commands"] = (fields["commands"] - float(pwm_map[1])) / float(pwm_map[0])
        unit = "pwm"

    fields.update(_sensors(truth, accel, noise, imp, rng, dt, params, plant_scale))
    if imperfections is not None:
        fields["vbat"] = np.linspace(imp.vbat[0], imp.vbat[1], num)
    if not np.all(np.isfinite(truth.pos)) or np.abs(truth.pos - np.array([0, 0, 1.0])).max() > 5.0:
        raise RuntimeError("excitation_flight: the simulated vehicle left the flight volume; lower the excitation")
    meta = {
        "format": "synthetic",
        "seed": seed,
        "excitation": excitation,
        "path": path if isinstance(path, str) else "reference",
    }
    if imperfections is not None:
        meta["imperfections"] = dataclasses.asdict(imperfections)
    return FlightLog(command_unit=unit, source=source, meta=meta, **fields)


def _path(path, t: np.ndarray, num: int, model: Model, params: Params, max_yaw: float, sp_pos, sp_yaw) -> tuple:
    """The flight's position, velocity and yaw set-points at the log's times (``sp_pos``, ``sp_yaw``: the
    random set-points held, for ``"setpoints"``), and the state it starts from."""
    if path == "figure8":
        ref = figure_eight(jnp.asarray(t), size=(1.0, 0.5), period=8.0, height=1.0)
        sp_p, sp_v = np.asarray(ref.pos), np.asarray(ref.vel)
        sp_y = max_yaw * np.sin(2 * np.pi * t / 6.0)
        s0 = initial_state(model, params, pos=tuple(sp_p[0]), vel=tuple(sp_v[0]))
    elif callable(path):
        ref = path(t)
        sp_p, sp_v, sp_y = (np.asarray(x, float) for x in (ref.pos, ref.vel, ref.yaw))
        if sp_p.shape != (num, 3) or sp_v.shape != (num, 3) or sp_y.shape != (num,):
            raise ValueError(
                f"path: the reference at the log's {num} times has positions {sp_p.shape}, velocities "
                f"{sp_v.shape}, yaw {sp_y.shape}; expected ({num}, 3), ({num}, 3), ({num},)"
            )
        s0 = initial_state(model, params, pos=tuple(sp_p[0]), vel=tuple(sp_v[0]))
    elif path == "setpoints":
        sp_p, sp_v, sp_y = sp_pos, np.zeros((num, 3)), sp_yaw
        s0 = initial_state(model, params, pos=(0.0, 0.0, 1.0))
    else:
        raise ValueError(
            f"path = {path!r}, expected 'setpoints', 'figure8' or a function of time returning a Reference"
        )
    return sp_p, sp_v, sp_y, s0


def _plant_scale(imp: Imperfections, params: Params, n: int, t: np.ndarray, dt: float) -> np.ndarray:
    """(num, n): the factor on the commands the ideal plant needs for the imperfect rotors and the battery's sag."""
    scale = np.ones(n) if imp.motor_scale is None else np.asarray(imp.motor_scale, float)
    if scale.shape != (n,) or not (scale > 0).all():
        raise ValueError(f"imperfections.motor_scale = {imp.motor_scale!r}: expected {n} positive factors")
    gain = 1.0 - imp.battery_sag * t / max(t[-1], dt)
    plant_scale = np.sqrt(scale[None, :] * gain[:, None])  # (num, n): commands the ideal plant needs
    if (imp.motor_scale is not None or imp.battery_sag) and (
        np.any(np.asarray(params.thrust_const)) or np.any(np.asarray(params.thrust_lin))
    ):
        raise ValueError(
            "imperfections.motor_scale / battery_sag need the pure quadratic thrust law (thrust_const = thrust_lin = 0)"
        )
    return plant_scale


def _sensors(truth, accel, noise: SensorNoise, imp: Imperfections, rng, dt: float, params: Params, plant_scale) -> dict:
    """The measured signals, noise drawn from ``rng`` in a fixed order (gyro, its vibration, accelerometer,
    position, rotor speed, attitude): those ``noise`` gives a level for."""
    num = len(truth.pos)
    out: dict[str, Any] = {}

    def noisy(x: np.ndarray, sigma: float) -> np.ndarray:
        return x + sigma * rng.standard_normal(x.shape) if sigma else x.copy()

    if noise.gyro is not None:
        out["gyro"] = noisy(truth.omega, noise.gyro)
        if imp.gyro_vibration:  # first-order coloured noise with the stated standard deviation
            a = math.exp(-dt / imp.vibration_time)
            w = rng.standard_normal((num, 3)) * imp.gyro_vibration * math.sqrt(1 - a * a)
            c = np.zeros((num, 3))
            c[0] = imp.gyro_vibration * rng.standard_normal(3)
            for k in range(1, num):
                c[k] = a * c[k - 1] + w[k]
            out["gyro"] = out["gyro"] + c
    if noise.accel is not None:
        out["accel"] = noisy(accel, noise.accel)
    if noise.pos is not None:
        out["pos"] = noisy(truth.pos, noise.pos)
    if noise.rotor_speed is not None:
        if params.command_unit == "pwm":
            raise ValueError("excitation_flight: a rotor-speed sensor needs params in rpm or rad_s")
        speed = truth.rotor / plant_scale * RAD_S_PER_UNIT[params.command_unit]  # the physical rotor speed
        if imp.rpm_lag:
            speed = np.concatenate([np.repeat(speed[:1], imp.rpm_lag, axis=0), speed[: -imp.rpm_lag]])
        meas = noisy(speed, noise.rotor_speed)
        if imp.rpm_fault is not None:
            i, lo, hi, factor = imp.rpm_fault
            bad = (speed[:, i] >= lo) & (speed[:, i] <= hi)
            meas[bad, i] *= factor
        if imp.rpm_quantum:
            meas = np.round(meas / imp.rpm_quantum) * imp.rpm_quantum
        out["rotor_speed"] = meas
    if noise.quat is not None:
        q = truth.quat
        if noise.quat:
            axis = rng.standard_normal((num, 3))
            axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
            dq = np.asarray(rot.quat_from_axis_angle(axis, noise.quat * rng.standard_normal(num)))
            q = np.asarray(rot.quat_mul(q, dq))
        out["quat"] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


@functools.partial(jax.jit, static_argnames=("model",))
def _fly(
    model: Model,
    params: Params,
    cparams: Params,
    s0: Any,
    exc: jax.Array,
    sp_pos: jax.Array,
    sp_vel: jax.Array,
    sp_yaw: jax.Array,
    dt: float,
    torque_bias: jax.Array,
    plant_scale: jax.Array,
):
    ctrl = control.cascaded_pid(model)
    substeps = 4

    def one(carry, xs):
        s, cs = carry
        e, p, v, y, k = xs
        u, cs = ctrl.update(cs, s, control.Setpoint(pos=p, vel=v, yaw=y), cparams, dt)
        u = jnp.clip(u + e, params.u_min, params.u_max)
        s_next = rollout(
            model,
            params,
            s,
            u * k,
            dt / substeps,
            num_steps=substeps,
            trajectory=False,
            ext_torque=torque_bias,
            loop_stages=True,
        )
        return (s_next, cs), (s, u)

    (_, _), (states, commands) = jax.lax.scan(one, (s0, ctrl.init(cparams)), (exc, sp_pos, sp_vel, sp_yaw, plant_scale))
    return states, commands
