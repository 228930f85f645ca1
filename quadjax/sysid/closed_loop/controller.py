"""The fitted controller: the torque of the logged commands as the rate loop's terms."""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params
from quadjax.sysid.closed_loop.flights import (
    ACTUATION_DELAY,
    as_list,
    check_delay,
    check_firmware,
    flying_stretches,
    flying_threshold,
    grid_step,
    loop_model,
    moving_setpoint,
    with_setpoint,
)
from quadjax.sysid.closed_loop.mellinger import attitude_loop
from quadjax.sysid.closed_loop.pid import (
    AXES,
    CRAZYFLIE_PID,
    DEFAULT_TERMS,
    TERMS,
    AttitudePID,
    check_terms,
    rate_terms,
)
from quadjax.sysid.closed_loop.position import can_rebuild_setpoint
from quadjax.sysid.logs import FlightLog

__all__ = [
    "CONTROLLER_FACTOR",
    "LABELS",
    "controller_mismatch",
    "fit_controller",
    "fit_on_stretches",
    "fit_alone",
    "flown_by",
    "for_firmware",
    "gain_ratios",
    "which_firmware",
]

#: The firmware controllers' names in messages.
LABELS = {"pid": "PID", "mellinger": "Mellinger"}
#: :func:`controller_mismatch`: a flight whose own proportional gain is more than this factor off the fitted
#: controller's (or of the other sign) was flown by another controller or other gains.
CONTROLLER_FACTOR = 2.0


def fit_controller(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    model: Optional[Model] = None,
    gains: AttitudePID = CRAZYFLIE_PID,
    terms: Sequence[str] = DEFAULT_TERMS,
    dt: Optional[float] = None,
    min_command: Optional[float] = None,
    settle: float = 0.5,
    delay: float = ACTUATION_DELAY,
) -> dict:
    """The roll and pitch torque of the logged commands as the rate loop's ``terms`` and a constant.

    Every sample of each flying stretch (every command at least ``min_command``, default a quarter of
    ``params``' hover command) from ``settle`` seconds after its start, on one grid of ``dt`` (default the
    first log's median sample interval).

    Returns the controller :func:`closed_loop_prediction` simulates: ``{"roll": {...}, "pitch": {...},
    "trim": [roll, pitch] (N m), "terms", "pid" (the gains, as a dict), "dt", "settle", "delay", "samples"}``, per
    axis ``"gain"`` (N m per firmware unit of the proportional, integral and derivative terms, 0 for a term
    not fitted), ``"constant"`` (N m) and ``"r2"`` (the torque's variance explained). ``"trim"`` is the mean
    torque, the plant's balance; ``"delay"`` the seconds between the controller's torque and the body's in the
    loop (:data:`~quadjax.sysid.closed_loop.flights.ACTUATION_DELAY`; a controller without it has none). Plain
    numbers: it goes into an identification JSON as it is.

    Raises:
      LogError: a log with no gyro, attitude set-point or on-board attitude (named, with what to log).
      ValueError: ``terms`` not a subset of :data:`TERMS` with ``"P"`` in it, no flying sample after
        ``settle``, or terms the data cannot tell apart.
    """
    terms = check_terms(terms)
    logs = as_list(logs, "fit_controller")
    model = loop_model(model)
    step = grid_step(logs, dt)
    thr = flying_threshold(params, model, min_command)
    return fit_on_stretches(
        logs,
        [flying_stretches(log, model, params, step, thr, gains) for log in logs],
        gains,
        terms,
        step,
        thr,
        settle,
        delay,
    )


def fit_on_stretches(
    logs: list,
    stretches: list,
    gains: AttitudePID,
    terms: tuple,
    step: float,
    thr: float,
    settle: float,
    delay: float = ACTUATION_DELAY,
) -> dict:
    """:func:`fit_controller` on the logs' flying stretches (a list per log)."""
    delay = check_delay(delay, None, 1, "fit_controller")
    parts = [p for per_log in stretches for p in per_log]
    keep = int(round(settle / step))
    rows = [p for p in parts if len(p["tau"]) > keep + 1]
    if not rows:
        raise ValueError(
            f"fit_controller: no flying sample {settle:g} s after the start of a flying stretch (commands above "
            f"{thr:.4g}) in {', '.join(log.source for log in logs)}"
        )
    used = [TERMS.index(t) for t in terms]
    out: dict = {}
    trim = []
    for ax, name in enumerate(AXES):
        x = np.concatenate([rate_terms(p, ax, gains)[keep:, used] for p in rows])
        y = np.concatenate([p["tau"][keep:, ax] for p in rows])
        x1 = np.column_stack([x, np.ones(len(y))])
        scale = np.sqrt(np.mean(x1 * x1, axis=0))
        if not np.all(scale > 0) or np.linalg.matrix_rank(x1 / scale) < x1.shape[1]:
            raise ValueError(
                f"fit_controller: the {name} rate loop's terms {list(terms)} do not vary independently in these "
                "logs (a set-point or attitude that never changes?): their gains cannot be told apart"
            )
        beta = np.linalg.lstsq(x1 / scale, y, rcond=None)[0] / scale
        gain = np.zeros(len(TERMS))
        gain[used] = beta[:-1]
        out[name] = {
            "gain": [float(b) for b in gain],
            "constant": float(beta[-1]),
            "r2": float(1.0 - np.var(y - x1 @ beta) / np.var(y)),
        }
        trim.append(float(np.mean(y)))
    out.update(
        trim=trim,
        terms=list(terms),
        pid=dataclasses.asdict(gains),
        dt=step,
        settle=float(settle),
        delay=delay,
        samples=int(sum(len(p["tau"]) - keep for p in rows)),
    )
    return out


def controller_mismatch(
    log: FlightLog, params: Params, controller: dict, *, model: Optional[Model] = None
) -> Optional[str]:
    """Why ``controller`` (:func:`fit_controller`'s, fitted on other flights) does not fly ``log``, or None.

    The controller is fitted on ``log`` alone, with the same terms, grid and gains; where its proportional
    gain on roll or pitch is more than :data:`CONTROLLER_FACTOR` off the given one, or of the other sign, the
    logged commands do not follow the rate loop the closed loop models (another controller flew it, or other
    gains), and a prediction with it would say nothing about the vehicle. NanoBench's trefoil, whose
    ``controller.*`` stream holds zeros (the firmware's Mellinger controller flew it), is such a flight: its
    gains come out 7.4e-9 and 1.1e-8 N m per unit against 2.4-3.2e-8 on the nine others, its derivative gain
    positive where theirs are negative. :func:`flown_by` asks the same of each of the firmware's controllers.
    """
    try:
        own = fit_alone(log, params, controller, "pid", model)
    except ValueError as e:
        return f"its own controller cannot be fitted ({e})"
    for axis, ratio in zip(AXES, gain_ratios(own, controller)):
        if not (1 / CONTROLLER_FACTOR <= ratio <= CONTROLLER_FACTOR):
            got, want = own[axis]["gain"][0], controller[axis]["gain"][0]
            return (
                f"its commands do not follow the fitted rate loop: the {axis} proportional gain fitted on it is "
                f"{got:.3g} N m per unit against {want:.3g} (another controller flew it, or other gains)"
            )
    return None


def fit_alone(log: FlightLog, params: Params, controller: dict, firmware: str, model: Optional[Model]) -> dict:
    """:func:`fit_controller` on ``log`` alone, with ``firmware``'s set-point and loop and ``controller``'s terms,
    grid and settling time."""
    return fit_controller(
        with_setpoint(log, firmware),
        params,
        model=model,
        gains=AttitudePID(**for_firmware(controller, firmware)["pid"]),
        terms=controller["terms"],
        dt=float(controller["dt"]),
        settle=float(controller["settle"]),
    )


def gain_ratios(own: dict, controller: dict) -> list:
    """Roll's and pitch's proportional gain in ``own`` over ``controller``'s (inf where the latter is 0)."""
    return [own[a]["gain"][0] / controller[a]["gain"][0] if controller[a]["gain"][0] else float("inf") for a in AXES]


def for_firmware(controller: dict, firmware: str) -> dict:
    """``controller`` (:func:`fit_controller`'s) for a flight of ``firmware``'s attitude controller: its gains in N m
    per firmware unit are the vehicle's (the mixer, the motors) and carry over; the loop's structure becomes the
    firmware's (its default gains: :data:`CRAZYFLIE_PID`, or
    :func:`~quadjax.sysid.closed_loop.mellinger.attitude_loop` for ``"mellinger"``), with the constant that stands
    for the PID's integrators (the balance torque, ``"trim"``) or without it."""
    if check_firmware(firmware) == controller.get("firmware", "pid"):
        return controller
    loop = CRAZYFLIE_PID if firmware == "pid" else attitude_loop()
    out = {**controller, "firmware": firmware, "pid": dataclasses.asdict(loop)}
    for ax, axis in enumerate(AXES):  # the PID's integrators hold the balance: its constant is the balance
        out[axis] = {**controller[axis], "constant": float(controller["trim"][ax]) if firmware == "pid" else 0.0}
    return out


def flown_by(log: FlightLog, params: Params, controller: dict, *, model: Optional[Model] = None) -> tuple:
    """Which firmware controller of :data:`~quadjax.sysid.closed_loop.flights.FIRMWARE` flew ``log``, judged by
    its own commands: ``(firmware, note)``, or ``(None, why)`` where none fits.

    A log with the PID's attitude set-point logged is the PID's; one that only has the position set-point (or a
    logged attitude set-point that never moves: the PID's stream, left at zero while another controller flies)
    is tried with each controller's set-point rebuilt. For each, the rate loop is fitted on ``log`` alone (as
    :func:`controller_mismatch` does); a controller is kept where its proportional gain on roll and pitch is
    within :data:`CONTROLLER_FACTOR` of ``controller``'s (the torque per firmware unit is the vehicle's, whichever
    controller flies it), and of those the one whose terms explain the commands' torque best (the mean R²).
    NanoBench's trefoil is the Mellinger controller's: its gains come out 2.6e-8 and 3.0e-8 N m per unit against
    the figure-8s' 2.85e-8 (R² 0.85 on both axes), the PID's about 7e-9 and 1e-8.
    """
    candidates = ["pid"] if moving_setpoint(log) or not can_rebuild_setpoint(log) else ["pid", "mellinger"]
    kept, tried = [], []
    for firmware in candidates:
        try:
            own = fit_alone(log, params, controller, firmware, model)
        except ValueError as e:
            tried.append(f"the {LABELS[firmware]} loop cannot be fitted ({e})")
            continue
        got = [own[a]["gain"][0] for a in AXES]
        want = [controller[a]["gain"][0] for a in AXES]
        r2 = float(np.mean([own[a]["r2"] for a in AXES]))
        ratios = gain_ratios(own, controller)
        summary = (
            f"the {LABELS[firmware]} loop's roll and pitch proportional gains fitted on it {got[0]:.3g}, {got[1]:.3g} "
            f"N m per unit against {want[0]:.3g}, {want[1]:.3g} (R² {own['roll']['r2']:.2f}, {own['pitch']['r2']:.2f})"
        )
        if all(1 / CONTROLLER_FACTOR <= r <= CONTROLLER_FACTOR for r in ratios):
            kept.append((r2, firmware, summary))
        else:
            tried.append(summary)
    if not kept:
        return None, (
            "its commands follow none of the firmware's attitude controllers at this vehicle's torque per unit "
            "(another controller flew it, or other gains): " + "; ".join(tried)
        )
    r2, firmware, summary = max(kept)
    return firmware, f"flown by the firmware's {LABELS[firmware]} controller: {summary}"


def which_firmware(
    logs: FlightLog | Sequence[FlightLog], params: Params, *, model: Optional[Model] = None, dt: Optional[float] = None
) -> str:
    """The firmware controller that flew ``logs`` (one for all), judged by their commands alone: ``"pid"`` where
    a log carries the PID's attitude set-point or none can be rebuilt; otherwise the controller whose loop, fitted
    on the logs with its own set-point rebuilt, explains the commands' torque best (the mean R² over roll and
    pitch; NanoBench's trefoil: 0.85 Mellinger, 0.26 PID). What
    :func:`~quadjax.sysid.closed_loop.inertia.closed_loop_inertia` takes as ``firmware``."""
    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    if not logs or any(moving_setpoint(log) or not can_rebuild_setpoint(log) for log in logs):
        return "pid"
    best, name = -np.inf, "pid"
    for firmware in ("pid", "mellinger"):
        gains = CRAZYFLIE_PID if firmware == "pid" else attitude_loop()
        try:
            fit = fit_controller(
                [with_setpoint(log, firmware) for log in logs], params, model=model, gains=gains, dt=dt
            )
        except ValueError:
            continue
        r2 = float(np.mean([fit[a]["r2"] for a in AXES]))
        if r2 > best:
            best, name = r2, firmware
    return name
