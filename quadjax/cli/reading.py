"""The log-reading flags of ``identify``, ``evaluate`` and ``diagnose`` (files, units, column names, time
ranges, dead reckoning), defined once, and the dead reckoning they share."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

from quadjax.cli.arguments import positive

__all__ = [
    "UNITS",
    "add_battery",
    "add_command_unit",
    "add_dead_reckoning",
    "add_logs",
    "add_map",
    "add_mass",
    "add_motor_unit",
    "add_time",
    "dead_reckon",
    "drag_text",
]

#: The units a log's rotor commands can be in.
UNITS = ("pwm", "rpm", "rad_s")


def add_logs(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "logs", nargs="+", type=Path, metavar="LOG", help="log files (.csv, .npz, or Crazyflie micro-SD binary)"
    )


def add_mass(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--mass", type=positive(float), required=True, help=help)


def add_motor_unit(
    parser: argparse.ArgumentParser, help: str = "unit of the logged commands (default: %(default)s)"
) -> None:
    parser.add_argument("--motor-unit", default="pwm", choices=UNITS, help=help)


def add_command_unit(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--command-unit", choices=UNITS, help=help)


def add_time(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--time", action="append", default=[], metavar="[K@]START:STOP", help=help)


def add_map(parser: argparse.ArgumentParser, help: str = "as for identify (repeatable)") -> None:
    parser.add_argument("--map", action="append", default=[], metavar="SIGNAL=COLUMN", help=help)


def add_battery(parser: argparse.ArgumentParser, help: str = "") -> None:
    parser.add_argument(
        "--battery",
        action="store_true",
        help="multiply every PWM command by the logged battery voltage / 4.2 V: the motor sees the duty cycle "
        f"times the battery voltage, so the thrust law holds across a draining battery{help}",
    )


def add_dead_reckoning(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument(
        "--dead-reckoning",
        action="store_true",
        help="for logs without velocity or pose: start every window from an attitude and velocity dead-reckoned "
        f"from the log's gyro and accelerometer {help}",
    )


def dead_reckon(logs: list, drag: Optional[dict] = None, ranges: Optional[list] = None) -> tuple[list, Optional[dict]]:
    """``--dead-reckoning``: :func:`quadjax.sysid.logs.dead_reckoning` on every log without velocity or pose.

    The horizontal velocity is drag-aided with ``drag`` (a calibration from an identification JSON) or, where
    none is given, with :func:`quadjax.sysid.logs.imu_drag` calibrated on the first log (in its time ranges);
    where that log shows no drag to calibrate on, the velocity stays leaky, as said. Returns the logs and the
    calibration used (None for leaky)."""
    from quadjax.sysid.logs import LogError, dead_reckoning, imu_drag, ranges_of

    todo = [i for i, log in enumerate(logs) if log.vel is None and log.pos is None]
    if not todo:
        return logs, None
    out = list(logs)
    if drag is None:
        first = logs[todo[0]]
        own = ranges_of(ranges, todo[0]) if ranges else None
        try:
            drag = imu_drag(dead_reckoning(first), time_ranges=own)
            fit = f" (R² {drag['r2'][0]:.2f} / {drag['r2'][1]:.2f})"
            print(f"dead reckoning: rotor drag calibrated on {first.source}: {drag_text(drag)}{fit}")
        except LogError as e:
            print(f"dead reckoning: no drag calibration, the horizontal velocity is leaky: {e}")
    else:
        print(f"dead reckoning: rotor drag from {drag.get('source', 'the parameter set')}: {drag_text(drag)}")
    for i in todo:
        log = dead_reckoning(logs[i], drag=drag)
        info = log.meta["dead_reckoning"]
        how = f"drag-aided horizontal velocity (time constant {info['drag_tau_s']:g} s)" if drag else "leaky velocity"
        print(
            f"dead reckoning: {log.source}: attitude and velocity from the gyro and accelerometer "
            f"(at rest for the first {info['rest_s']:.2f} s; {how}, leak {info['leak_s']:g} s)"
        )
        out[i] = log
    return out, drag


def drag_text(drag: dict) -> str:
    """An accelerometer drag calibration (:func:`quadjax.sysid.logs.imu_drag`) in words."""
    (kx, ky), (bx, by) = drag["drag_per_mass"], drag["accel_bias"]
    return f"{kx:.3g} / {ky:.3g} 1/s per unit mass (x / y), accelerometer offset {bx:.3g} / {by:.3g} m/s²"
