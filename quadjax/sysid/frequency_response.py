"""What the commands' torque does to the body, per frequency: the transfer function from a parameter set's
rotor torque to the gyro's angular acceleration (``quadjax evaluate --response``; docs/nanobench.md)."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params, hover_command, with_terms_of
from quadjax.sysid.equation_error import body_velocity, rotor_torque, runs_of, segments
from quadjax.sysid.logs import FlightLog

__all__ = ["torque_response"]


def torque_response(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    model: Optional[Model] = None,
    dt: Optional[float] = None,
    delay: float = 0.0,
    segment: float = 2.0,
    time_ranges: Optional[Sequence[tuple]] = None,
    min_command: Optional[float] = None,
    use_rotor_speed: bool = False,
) -> dict:
    """How the torque a parameter set computes from the commands reaches the body, per frequency.

    The frequency-domain form of the equation-error check, and the first
    thing to look at when a model predicts a real flight worse than holding
    its body rates: per body axis, the transfer function from the set's rotor
    torque (commands through its motor model and thrust law) to the torque
    the body shows, ``I ω̇ − (I ω) × ω`` with the set's inertia, estimated
    from Welch cross-spectra (:func:`scipy.signal.csd`, segments of
    ``segment`` seconds, Hann window) over every stretch where all commands
    stay above ``min_command`` (default a quarter of the hover command) for at
    least one segment. On a vehicle the set describes, the gain is 1, the
    phase 0 and the coherence near 1 wherever the manoeuvres excite it. Gain
    below 1 with low coherence at low frequency is a torque the commands
    carry and the body does not feel: a moment the controller cancels and the
    model lacks (rotor drag with the body velocity, ground effect); a gain off
    1 in a coherent band is a wrong inertia or thrust slope; a phase that
    drifts with frequency is a wrong lag or delay. Above the controller's
    bandwidth the coherence comes from the controller reacting to the gyro,
    not from the rotors driving the body.

    Returns ``{"frequency": (n,) Hz, "segments": int, "seconds": float,
    axis: {"gain", "phase_deg", "coherence", "model_psd", "body_psd"}}`` for
    the axes ``roll``, ``pitch`` and ``yaw`` (arrays over frequency; the
    spectral densities in (N m)²/Hz).

    Raises:
      ValueError: no log with a gyro, or no flying stretch as long as ``segment``.
    """
    from scipy import signal

    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    model = Model() if model is None else model
    model = with_terms_of(model, params)  # every term the set carries acts
    if use_rotor_speed:
        model = model.replace(motor_lag=False)
    if not (math.isfinite(segment) and segment > 0):
        raise ValueError(f"segment = {segment!r} s: expected > 0")
    hover = float(np.max(np.asarray(hover_command(params, model.layout.num_rotors))))
    thr = 0.25 * hover if min_command is None else min_command
    inertia = np.asarray(params.inertia, float)
    sums = None
    freq = None
    count = 0
    seconds = 0.0
    step0 = None
    vel_moment = np.asarray(params.velocity_moment, float) if model.aero_moments else np.zeros((3, 3))
    for _, log, step, grid, cmds, w, rotor in segments(logs, model, params, dt, delay, time_ranges, use_rotor_speed):
        if step0 is None:
            step0 = step
        elif abs(step - step0) > 1e-9 * step0:
            raise ValueError(f"torque_response: logs sampled at {step0:g} s and {step:g} s; pass dt to resample")
        n = max(8, int(round(segment / step)))
        tau = rotor_torque(model, params, rotor, w, step)
        if model.aero_moments:  # the simulator's aerodynamic moments: rate damping, and rotor drag with the velocity
            tau = tau - np.asarray(params.rate_damping, float) * w
            if vel_moment.any():
                if log.vel is None or log.quat is None:
                    raise ValueError(
                        f"{log.source}: the parameter set has a velocity_moment, which needs the body velocity, "
                        f"but the log has no {'velocity' if log.vel is None else 'attitude'}; "
                        f"set velocity_moment to 0 to check the rest"
                    )
                tau = tau + body_velocity(log, grid) @ vel_moment.T
        wd = np.gradient(w, step, axis=0)
        body = wd * inertia - np.cross(inertia * w, w)  # the torque Euler's equations say acted
        for a, b in runs_of(cmds.min(axis=1) >= thr):
            if b - a < n:
                continue
            k = (b - a) // n  # Welch segments of this stretch (half-overlapped: about 2k - 1)
            spec = []
            for i in range(3):
                f, pxy = signal.csd(tau[a:b, i], body[a:b, i], fs=1.0 / step, nperseg=n)
                _, pxx = signal.welch(tau[a:b, i], fs=1.0 / step, nperseg=n)
                _, pyy = signal.welch(body[a:b, i], fs=1.0 / step, nperseg=n)
                spec.append(np.stack([pxy, pxx + 0j, pyy + 0j]))
            spec = np.stack(spec) * k
            sums = spec if sums is None else sums + spec
            freq, count, seconds = f, count + k, seconds + (b - a) * step
    if sums is None:
        raise ValueError(
            f"torque_response: no flying stretch of at least {segment:g} s with a gyro "
            f"(commands above {thr:.4g} {params.command_unit}); use a shorter segment or other time ranges"
        )
    out: dict = {"frequency": freq, "segments": count, "seconds": seconds}
    for i, axis in enumerate(("roll", "pitch", "yaw")):
        pxy, pxx, pyy = sums[i]
        pxx, pyy = pxx.real, pyy.real
        with np.errstate(divide="ignore", invalid="ignore"):
            h = pxy / pxx
            coh = np.abs(pxy) ** 2 / (pxx * pyy)
        out[axis] = {
            "gain": np.abs(h),
            "phase_deg": np.degrees(np.angle(h)),
            "coherence": coh,
            "model_psd": pxx / count,
            "body_psd": pyy / count,
        }
    return out
