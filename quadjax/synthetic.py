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
from quadjax.dynamics import specific_force
from quadjax.logs import FlightLog
from quadjax.model import Model, initial_state
from quadjax.params import RAD_S_PER_UNIT, Params, hover_command
from quadjax.simulate import rollout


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
    seed: int = 0,
    source: str = "<synthetic>",
) -> FlightLog:
    """Simulate a flight and return its log.

    Args:
      params: the true parameters of the simulated vehicle.
      duration, rate: log length (s) and rate (Hz); the controller runs at ``rate``.
      model: plant structure (default ``Model()``).
      controller_params: what the controller believes (default ``params``).
      excitation: amplitude of each rotor's multisine, as a fraction of the hover command.
      setpoint_every, box, max_yaw: a new random set-point every so many
        seconds, within ±box m of (0, 0, 1) and ±max_yaw rad of heading.
      noise: sensor noise levels.
      torque_bias: (3,) N m, a constant body torque the vehicle flies with
        (a centre-of-mass offset, a bent motor mount: the trim a real flight
        has and the controller's integral terms absorb); None for none.
      seed: everything random derives from it.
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
    s0 = initial_state(model, params, pos=(0.0, 0.0, 1.0))
    tb = jnp.zeros(3, dtype) if torque_bias is None else jnp.asarray(torque_bias, dtype)
    states, commands = _fly(model, params, cparams, s0, jnp.asarray(exc, dtype), jnp.asarray(sp_pos[sp_idx], dtype),
                            jnp.asarray(sp_yaw[sp_idx], dtype), dt, tb)
    truth = jax.tree.map(np.asarray, states)
    accel = np.asarray(specific_force(model, params, states))
    fields: dict[str, Any] = {"time": t, "commands": np.asarray(commands, float)}

    def noisy(x: np.ndarray, sigma: float) -> np.ndarray:
        return x + sigma * rng.standard_normal(x.shape) if sigma else x.copy()

    if noise.gyro is not None:
        fields["gyro"] = noisy(truth.omega, noise.gyro)
    if noise.accel is not None:
        fields["accel"] = noisy(accel, noise.accel)
    if noise.pos is not None:
        fields["pos"] = noisy(truth.pos, noise.pos)
    if noise.rotor_speed is not None:
        if params.command_unit == "pwm":
            raise ValueError("excitation_flight: a rotor-speed sensor needs params in rpm or rad_s")
        fields["rotor_speed"] = noisy(truth.rotor * RAD_S_PER_UNIT[params.command_unit], noise.rotor_speed)
    if noise.quat is not None:
        q = truth.quat
        if noise.quat:
            axis = rng.standard_normal((num, 3))
            axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
            dq = np.asarray(rot.quat_from_axis_angle(axis, noise.quat * rng.standard_normal(num)))
            q = np.asarray(rot.quat_mul(q, dq))
        fields["quat"] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(truth.pos)) or np.abs(truth.pos - np.array([0, 0, 1.0])).max() > 5.0:
        raise RuntimeError("excitation_flight: the simulated vehicle left the flight volume; lower the excitation")
    return FlightLog(command_unit=params.command_unit, source=source,
                     meta={"format": "synthetic", "seed": seed, "excitation": excitation}, **fields)


@functools.partial(jax.jit, static_argnames=("model",))
def _fly(model: Model, params: Params, cparams: Params, s0: Any, exc: jax.Array, sp_pos: jax.Array,
         sp_yaw: jax.Array, dt: float, torque_bias: jax.Array):
    ctrl = control.cascaded_pid(model)
    substeps = 4

    def one(carry, xs):
        s, cs = carry
        e, p, y = xs
        u, cs = ctrl.update(cs, s, control.Setpoint(pos=p, vel=jnp.zeros_like(p), yaw=y), cparams, dt)
        u = jnp.clip(u + e, params.u_min, params.u_max)
        s_next = rollout(model, params, s, u, dt / substeps, num_steps=substeps, trajectory=False,
                         ext_torque=torque_bias)
        return (s_next, cs), (s, u)

    (_, _), (states, commands) = jax.lax.scan(one, (s0, ctrl.init(cparams)), (exc, sp_pos, sp_yaw))
    return states, commands
