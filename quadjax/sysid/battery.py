"""The battery voltage in the motor command: a PWM duty cycle drives the motor with ``duty × vbat``.

A brushed Crazyflie's motor command is the PWM duty cycle of the battery voltage, so the same command gives less
thrust as the battery drains (and as it sags under load). A log that carries the voltage (``vbat``) lets the
thrust law see what the motor sees: :func:`battery_scaled` multiplies every command by ``vbat / reference``, the
duty that would give the same motor voltage on a battery at ``reference`` volts (a full cell, 4.2 V, by
default). ``C_F`` and ``C_M`` of a set identified that way are per such *reference-voltage* command, the same on a
full battery and an empty one; ``quadjax identify --battery`` records the reference in its JSON, and ``quadjax
evaluate`` asks for ``--battery`` with such a set.

On the ten NanoBench flights the hover duty rises from 0.80 to 0.91 as the battery drops from 3.68 to 3.05 V
(relative standard deviation 3.7 % across the flights), while ``duty × vbat`` varies by 2.1 %; the slope of log
duty on log vbat is −0.79 (−1 when the thrust follows ``duty × vbat`` alone): the logged commands are duty
cycles, and the thrust follows the motor voltage (``docs/nanobench.md``).

    log = battery_scaled(load_log("flight.csv"))   # commands × vbat / 4.2 V
"""

from __future__ import annotations

import numpy as np

from quadjax.sysid.logs import FlightLog, LogError

__all__ = ["BATTERY_REFERENCE", "battery_scaled", "hover_duty_and_voltage"]

#: Volts: the battery voltage a reference-voltage command is expressed at (a full LiPo cell).
BATTERY_REFERENCE = 4.2


def battery_scaled(log: FlightLog, reference: float = BATTERY_REFERENCE) -> FlightLog:
    """``log`` with its PWM commands multiplied by ``vbat / reference`` (the input log is not changed).

    The result carries ``meta["battery_reference"] = reference``; a log scaled already is refused (scaling twice
    would square the voltage in).

    Raises:
      LogError: commands not in PWM (a rotor speed is not a duty cycle), no ``vbat`` in the log, a voltage that
        is not finite or not positive (named with its first time and count: nothing is filled in or clipped), or
        a log scaled already.
      ValueError: a reference that is not a positive finite voltage.
    """
    if not (np.isfinite(reference) and reference > 0):
        raise ValueError(f"battery reference = {reference!r} V: expected a positive voltage")
    if log.command_unit != "pwm":
        raise LogError(
            f"{log.source}: --battery scales PWM duty cycles by the battery voltage; these commands are in "
            f"{log.command_unit}, a rotor speed, which the voltage does not enter"
        )
    if "battery_reference" in log.meta:
        raise LogError(f"{log.source}: the commands are scaled by the battery voltage already")
    if log.vbat is None:
        raise LogError(
            f"{log.source}: --battery needs the battery voltage in the log (vbat: pm.vbat, pwr_pm_vbat, "
            f"or --map vbat=COLUMN); the log has {', '.join(log.signals) or 'no optional signals'}"
        )
    v = np.asarray(log.vbat, float)
    bad = ~(np.isfinite(v) & (v > 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise LogError(
            f"{log.source}: vbat = {float(v[k])!r} V at t = {log.time[k]:.3f} s ({int(bad.sum())} of {len(v)} samples): "
            f"expected a positive battery voltage on every sample; cut the range with --time"
        )
    meta = {**log.meta, "battery_reference": float(reference)}
    return log.replace(commands=np.asarray(log.commands, float) * (v / reference)[:, None], meta=meta)


def hover_duty_and_voltage(log: FlightLog, speed: float = 0.5) -> tuple[float, float, float]:
    """``(median command, median vbat, median command × vbat)`` over the samples flown at under ``speed`` m/s
    (with every command above a quarter of the largest): the check that the commands are duty cycles, whose
    product with the voltage is what stays constant across a draining battery.

    Raises:
      LogError: no ``vbat``, no velocity, or no such sample.
    """
    if log.vbat is None or log.vel is None:
        raise LogError(f"{log.source}: the hover check needs vbat and velocity in the log")
    u = np.asarray(log.commands, float).mean(axis=1)
    sel = (np.linalg.norm(log.vel, axis=1) < speed) & (np.asarray(log.commands).min(axis=1) > 0.25 * u.max())
    if not sel.any():
        raise LogError(f"{log.source}: no flying sample under {speed} m/s")
    v = np.asarray(log.vbat, float)[sel]
    return float(np.median(u[sel])), float(np.median(v)), float(np.median(u[sel] * v))
