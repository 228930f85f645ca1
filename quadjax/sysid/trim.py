"""Hover trim: each rotor's mean command² over a flight's hover (or, where it hovers too little, over every
airborne sample at the thrust its acceleration needed), with block standard errors.

What :func:`quadjax.sysid.diagnose` compares between a flight and its references (the method is in
:mod:`quadjax.sysid.diagnosis`'s docstring).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from quadjax.sysid.logs import STANDARD_GRAVITY, FlightLog, LogError, lagged

__all__ = ["Trim", "hover_trim"]


@dataclasses.dataclass
class Trim:
    """Hover trim of one flight: per-rotor mean command², its relative scale and standard errors."""

    source: str
    samples: int
    mean_u2: np.ndarray  # (n,)
    block_u2: np.ndarray  # (blocks, n)
    scale: np.ndarray  # (n,) 1/mean(u²), normalised to mean 1
    scale_std: np.ndarray  # (n,)
    kind: str = "hover"  # or "flying": every airborne sample, its command² at the thrust 1 g needs
    halves: Optional[np.ndarray] = None  # (2, n) flying: mean u² of the steadier half of the samples, and the rest
    lags: Optional[np.ndarray] = None  # (2, n) flying: mean u² with half and twice the motor lag
    need: Optional[np.ndarray] = None  # (blocks,) hover: mean thrust the blocks' accelerations needed, in weights


def hover_trim(
    log: FlightLog,
    *,
    min_height: float = 0.15,
    max_speed: float = 0.1,
    blocks: int = 8,
    motor_tau: float = 0.05,
    time_range: Optional[tuple] = None,
) -> Trim:
    """The hover trim of ``log`` (the method: :mod:`quadjax.sysid.diagnosis`).

    A flight with fewer than ``20 * blocks`` hover samples (a damaged vehicle hovers less) is not refused: the
    trim then comes from every airborne sample (above ``min_height``, commands above a quarter of the largest)
    whose thrust is 0.5–1.5 times the weight, each rotor's command² scaled by ``g / |a + g|``, the share of the thrust its acceleration needs that 1 g
    would (``|a + g|`` the accelerometer's specific force where the log has one, else from the log's
    world-frame acceleration, else from the derivative of its velocity), and
    ``Trim.kind`` is ``"flying"``. The manoeuvres' torques average out over a flight; their scatter shows in
    the block spread, and :func:`diagnose` widens the flight's standard errors by half the difference between
    the trims of its steadier and its busier half of the samples (``Trim.halves``) and by half the difference
    that half and twice ``motor_tau`` make (``Trim.lags``: manoeuvres feel the lag, hover does not).

    Raises:
      LogError: the log has no position or velocity to find hover by, or fewer than ``20 * blocks``
        airborne samples (then nothing flies long enough to tell; fly 10 s or more).
    """
    t = log.time
    keep = np.ones(len(t), bool)
    if time_range is not None:
        keep &= (t >= time_range[0]) & (t <= time_range[1])
    if log.vel is not None:
        vel = log.vel
    elif log.pos is not None:
        vel = np.gradient(log.pos, t, axis=0)
    else:
        raise LogError(
            f"{log.source}: no position or velocity: hover cannot be found (diagnose needs "
            f"stateEstimate.x..z or .vx..vz, or motion capture)"
        )
    u = lagged(log.commands, t, motor_tau)
    airborne = keep & (u.mean(axis=1) > 0.25 * u.mean(axis=1).max())
    if log.pos is not None and np.ptp(log.pos[:, 2]) > 2 * min_height:  # the log takes off or lands
        airborne &= log.pos[:, 2] > log.pos[:, 2].min() + min_height
    ok = airborne & (np.linalg.norm(vel, axis=1) < max_speed)
    halves = lags = block_need = None
    if ok.sum() >= 20 * blocks:
        kind, u2 = "hover", u[ok] ** 2
        # the absolute comparison divides by the thrust the hover samples needed (near 1 g)
        block_need = np.array([p.mean() for p in np.array_split(_thrust_needed(log, vel)[ok], blocks)])
    else:
        kind = "flying"
        ok, need = _flying(log, vel, airborne, ok, blocks, min_height, max_speed)
        u2 = u[ok] ** 2 / need[ok, None]
        # the manoeuvres' model error: the steadier half of the samples against the rest, and the motor lag
        off = np.abs(need[ok] - 1.0) + np.linalg.norm(vel[ok], axis=1)
        calm = off <= np.median(off)
        halves = np.stack([u2[calm].mean(axis=0), u2[~calm].mean(axis=0)])
        lags = np.stack(
            [(lagged(log.commands, t, f * motor_tau)[ok] ** 2 / need[ok, None]).mean(axis=0) for f in (0.5, 2.0)]
        )
    parts = np.array([p.mean(axis=0) for p in np.array_split(u2, blocks)])
    mean = u2.mean(axis=0)
    if not np.all(mean > 0) or not np.all(np.isfinite(mean)):
        raise LogError(f"{log.source}: a rotor's hover command is zero or not finite ({mean}); check the commands")
    scale = (1.0 / mean) / np.mean(1.0 / mean)
    part_scale = (1.0 / parts) / np.mean(1.0 / parts, axis=1, keepdims=True)
    std = part_scale.std(axis=0, ddof=1) / math.sqrt(blocks)
    return Trim(log.source, int(ok.sum()), mean, parts, scale, std, kind, halves, lags, block_need)


def _flying(log: FlightLog, vel, airborne, hover, blocks: int, min_height: float, max_speed: float) -> tuple:
    """``(samples, thrust needed)`` for a trim from manoeuvres: the airborne samples whose thrust is 0.5-1.5 times
    the weight (the hardest manoeuvres, where the lag model is weakest, left out), or a LogError saying why there
    are not ``20 * blocks`` of them."""
    few = f"and {int(hover.sum())} of hover (|v| < {max_speed} m/s); need {20 * blocks}: fly 10 s or more"
    if airborne.sum() < 20 * blocks:
        raise LogError(
            f"{log.source}: only {int(airborne.sum())} airborne samples (at least {min_height} m up, "
            f"commands above a quarter of the largest) {few}"
        )
    need = _thrust_needed(log, vel)
    steady = airborne & (need > 0.5) & (need < 1.5)
    if steady.sum() < 20 * blocks:
        raise LogError(
            f"{log.source}: {int(airborne.sum())} airborne samples, but only {int(steady.sum())} with a thrust "
            f"between 0.5 and 1.5 times the weight (from the log's acceleration) {few}, or check the "
            f"acceleration's unit"
        )
    return steady, need


def _thrust_needed(log: FlightLog, vel: np.ndarray) -> np.ndarray:
    """Per sample, the rotors' collective thrust over the weight: ``|a + g| / g``, from the accelerometer's
    specific force, the world-frame acceleration or the velocity's derivative, the first the log has."""
    g = STANDARD_GRAVITY
    if log.accel is not None:
        return np.linalg.norm(log.accel, axis=1) / g
    acc = log.acc_world if log.acc_world is not None else np.gradient(vel, log.time, axis=0)
    return np.linalg.norm(acc + np.array([0.0, 0.0, g]), axis=1) / g
