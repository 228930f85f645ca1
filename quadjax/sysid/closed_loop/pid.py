"""The firmware's cascaded attitude and rate PID: its gains and the rate loop's terms rebuilt from a log."""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

__all__ = [
    "AXES",
    "AttitudePID",
    "CRAZYFLIE_PID",
    "DEFAULT_TERMS",
    "TERMS",
    "check_gains",
    "check_terms",
    "clipped_integral",
    "rate_terms",
]

#: The rate loop's terms: proportional, integral, derivative.
TERMS = ("P", "I", "D")
#: The terms :func:`fit_controller` fits unless told otherwise (``quadjax.sysid.closed_loop``'s docstring says why not ``I``).
DEFAULT_TERMS = ("P", "D")
#: The axes the closed loop models (yaw is held).
AXES = ("roll", "pitch")


def check_gains(gains) -> None:
    """ValueError naming the first field of the dataclass ``gains`` that is not a finite number >= 0."""
    for f in dataclasses.fields(gains):
        v = getattr(gains, f.name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{type(gains).__name__}.{f.name} = {v!r}: expected a finite number >= 0")


@dataclasses.dataclass(frozen=True)
class AttitudePID:
    """Roll and pitch gains of a cascaded attitude and rate PID, in the firmware's units.

    The attitude loop turns the error between set-point and on-board attitude (deg) into a rate set-point
    (deg/s): ``attitude_kp·e + attitude_ki·∫e`` with ``∫e`` clipped to ``±attitude_ilimit`` (deg s). The
    rate loop's three terms act on the rate error ``r`` (deg/s): ``rate_kp·r``, ``rate_ki·∫r`` (``∫r``
    clipped to ``±rate_ilimit``, deg) and ``rate_kd·ṙ`` (a backward difference).
    """

    attitude_kp: float = 6.0
    attitude_ki: float = 3.0
    attitude_ilimit: float = 20.0
    rate_kp: float = 250.0
    rate_ki: float = 500.0
    rate_kd: float = 2.5
    rate_ilimit: float = 33.3

    def __post_init__(self) -> None:
        check_gains(self)


#: The Crazyflie firmware's defaults for roll and pitch (``platform_defaults_cf2.h``: ``PID_ROLL_KP`` 6,
#: ``_KI`` 3, integration limit 20; ``PID_ROLL_RATE_KP`` 250, ``_KI`` 500, ``_KD`` 2.5, limit 33.3). The rate
#: loop's gains only scale the terms whose torque :func:`fit_controller` fits, so a vehicle with other rate gains
#: (the Crazyflie 2.1 Brushless: 200, 400, 2.5) needs none of its own; the attitude loop's are assumed, and the
#: Brushless has the same (6, 3, 20).
CRAZYFLIE_PID = AttitudePID()


def check_terms(terms: Sequence[str]) -> tuple:
    terms = tuple(terms)
    if not terms or "P" not in terms or set(terms) - set(TERMS) or len(set(terms)) != len(terms):
        raise ValueError(
            f"terms = {terms!r}: expected distinct names from {TERMS} with 'P' among them (the proportional term "
            "carries the loop)"
        )
    return tuple(t for t in TERMS if t in terms)


def clipped_integral(x: np.ndarray, step: float, limit: float) -> np.ndarray:
    """``∫x`` from zero at the first sample (trapezoids between the log's samples), clipped to ``±limit`` at
    every step as the firmware's integrator is."""
    out = np.empty_like(x)
    acc = np.zeros(x.shape[1:])
    out[0] = acc
    for k in range(1, len(x)):
        acc = np.clip(acc + 0.5 * (x[k] + x[k - 1]) * step, -limit, limit)
        out[k] = acc
    return out


def rate_terms(part: dict, ax: int, gains: AttitudePID) -> np.ndarray:
    """The rate loop's proportional, integral and derivative terms on one axis (firmware units)."""
    return np.column_stack(
        [
            gains.rate_kp * part["e_rate"][:, ax],
            gains.rate_ki * part["i_rate"][:, ax],
            gains.rate_kd * part["d_rate"][:, ax],
        ]
    )
