"""The cross-checks beside a fit: the equation-error estimates and the band-limited inertia, and the check
that the starting parameters simulate to finite numbers."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params
from quadjax.sysid.identification.parameters import get_value
from quadjax.sysid.identification.report import IdentificationReport
from quadjax.sysid.identification.request import Plan
from quadjax.sysid.identification.windows import Windows
from quadjax.sysid.logs import FlightLog

__all__ = [
    "BAND_DISAGREES",
    "band_check",
    "check_finite_start",
    "checked_inertia",
    "closed_loop_check",
    "held_yaw",
    "equation_error_check",
]


#: How far the fitted roll or pitch inertia may be from the band estimate before the report says so.
BAND_DISAGREES = 1.5


def checked_inertia(fitted: Params, report: IdentificationReport, fit: Sequence[str], fix: dict) -> dict:
    """The roll and pitch moments to hold at the closed loop's estimate: ``{name: (value, why)}``.

    A moment qualifies when it was fitted (not fixed by the request), the fit does not identify it (its verdict
    is not "identified", or the fit bound it on the triangle inequality), and the closed loop
    (:func:`closed_loop_check`, where the logs carry the attitude controller's set-point) identifies it with
    the fit more than :data:`BAND_DISAGREES` times off and outside its 68 % interval. On closed-loop flights
    under motion capture the output-error fit raises the inertia to absorb the torque its open-loop model lacks
    (``docs/nanobench.md``); the closed loop does not. The band estimate is not used: on a replica whose
    measured rotor speeds drive the simulation it reads Iyy 7x high with its two regression directions within
    1.5x of each other, so a trustworthy-looking band can still be wrong; its note gives its value instead.
    """
    out = {}
    for name in ("Ixx", "Iyy"):
        if name in fix or name not in fit:
            continue
        if _fit_determines(report, name):
            continue
        verdict = report.identifiability.get(name)
        bound = _bound_by_fit(report, name)
        got = float(get_value(fitted, name))
        loop = (report.closed_loop or {}).get(name)
        if loop is None or loop["verdict"] != "identified" or _closed_loop_note(name, got, loop) is None:
            continue
        value, interval = loop["value"], loop.get("interval")
        source = "the closed loop's (identified" + (
            f"; 68 % interval {interval[0]:.3g} .. {interval[1]:.3g})" if interval else ")"
        )
        fit_said = "bound on the triangle inequality" if bound else str(verdict or "not reported")
        out[name] = (
            float(value),
            f"{name} held at {value:.4g} kg m^2, {source}: the output-error fit ended at {got:.4g} ({got / value:.2g} "
            f"times that; {fit_said.split(':')[0]}), raised to absorb a torque its open-loop model lacks; the rest "
            "refitted with it held (inertia='fitted', --inertia fitted, keeps the fit's)",
        )
    return out


def _bound_by_fit(report: IdentificationReport, name: str) -> bool:
    """Whether the fit (not the request) fixed ``name`` on a bound, or held it after it ran off."""
    return bool(name in report.fixed and report.fixed[name].get("by_fit"))


def _fit_determines(report: IdentificationReport, name: str) -> bool:
    """Whether the fit identified ``name``: its verdict says so and it did not end on a bound."""
    return str(report.identifiability.get(name, "")) == "identified" and not _bound_by_fit(report, name)


def held_yaw(report: IdentificationReport, start: Params, fit: Sequence[str], fix: dict, held: dict) -> dict:
    """With the roll and pitch moments held (:func:`checked_inertia`), the yaw pair to hold at its start too:
    ``{name: (value, why)}`` for ``C_M`` and ``Izz``, where both were fitted and the fit identified neither (or
    bound one on the triangle inequality). The fit that runs the roll and pitch inertia off runs the yaw one off
    as well; refitted beside held roll and pitch moments it drives ``C_M`` to zero instead, a vehicle with no yaw
    authority. Izz starts no higher than the held moments' sum (the triangle inequality)."""
    names = ("C_M", "Izz")
    if not held or any(n in fix or n not in fit for n in names):
        return {}

    if _fit_determines(report, "Izz") or (_fit_determines(report, "C_M") and "Izz" not in report.fixed):
        return {}
    out = {}
    for n in names:
        value = float(get_value(start, n))
        what = (
            "the fit bound it on the triangle inequality"
            if report.fixed.get(n, {}).get("by_fit")
            else (str(report.identifiability.get(n) or "not determined").split(":")[0])
        )
        out[n] = (
            value,
            f"{n} held at its starting value {value:.4g}: {what}, beside roll and pitch moments that "
            "ran off; fly yaw excitation (yaw-rate set-point steps or chirps of 1-3 rad/s) to determine it",
        )
    roll_pitch = sum(v for v, _ in held.values()) if len(held) == 2 else None
    if roll_pitch is not None and out["Izz"][0] > roll_pitch:
        out["Izz"] = (
            roll_pitch,
            f"Izz held at {roll_pitch:.4g} kg m^2, the held Ixx + Iyy (its start "
            f"{out['Izz'][0]:.4g} breaks the triangle inequality with them): not determined by these logs; "
            "fly yaw excitation (yaw-rate set-point steps or chirps of 1-3 rad/s) to determine it",
        )
    return out


def band_check(
    logs: Sequence[FlightLog],
    fitted: Params,
    report: IdentificationReport,
    *,
    model: Optional[Model],
    dt: Optional[float],
    time_ranges: Optional[Sequence[tuple]],
) -> None:
    """The band-limited equation error of the roll and pitch inertia (:func:`quadjax.sysid.equation_error.
    band_estimate`, with the fitted thrust law) as ``"Ixx (band)"``, ``"Iyy (band)"`` beside the other
    cross-checks, and a note where the fitted moment is more than :data:`BAND_DISAGREES` times off it."""
    from quadjax.sysid.equation_error import band_estimate

    if not any(log.gyro is not None for log in logs):
        return
    try:
        out = band_estimate(logs, fitted, model=model, dt=dt, time_ranges=time_ranges)
    except ValueError:
        return  # too short for the band: the other cross-checks stand
    notes = report.identifiability.setdefault("notes", [])
    for name, e in out.items():
        if not math.isfinite(e["value"]) or e["value"] <= 0:
            continue
        report.equation_error[f"{name} (band)"] = e
        got = float(get_value(fitted, name))
        ratio = got / e["value"]
        if ratio > BAND_DISAGREES or ratio < 1 / BAND_DISAGREES:
            lo, hi = e["band"]
            notes.append(
                f"{name}: the fit gives {got:.3g} kg m^2, {ratio:.2g} times the {lo:g}-{hi:g} Hz band's "
                f"{e['value']:.3g} ± {e['std']:.2g} (correlation {e['correlation']:.2f}, commands {1e3 * e['delay']:.0f} "
                f"ms late); where the motor and IMU streams are logged apart (motion capture over the radio) the "
                f"band's is the inertia to report (--fix {name}={e['value']:.3g} holds it), while the fit's may "
                f"still predict better: it absorbs what the model lacks"
            )


def closed_loop_check(
    logs: Sequence[FlightLog],
    fitted: Params,
    report: IdentificationReport,
    *,
    model: Optional[Model],
    dt: Optional[float],
    time_ranges: Optional[Sequence[tuple]],
    delay: Optional[float] = None,
) -> None:
    """The roll and pitch inertia with the attitude controller in the loop (:func:`quadjax.sysid.closed_loop.
    closed_loop_inertia`, with the fitted thrust law) as ``report.closed_loop``, where every log carries the
    controller's set-point and the on-board attitude, the body ``delay`` seconds behind the controller (default
    :data:`~quadjax.sysid.closed_loop.ACTUATION_DELAY`); a note where the fitted moment is more than
    :data:`BAND_DISAGREES` times off it, and one saying why when the check cannot run."""
    from quadjax.sysid.closed_loop import (
        ACTUATION_DELAY,
        carries_closed_loop,
        closed_loop_inertia,
        in_time_ranges,
        which_firmware,
    )
    from quadjax.sysid.closed_loop.controller import LABELS

    if not logs:
        return
    delay = ACTUATION_DELAY if delay is None else delay
    notes = report.identifiability.setdefault("notes", [])
    if not all(carries_closed_loop(log) for log in logs):
        note = _what_the_closed_loop_needs(logs, report)
        if note:
            notes.append(note)
        return
    each = [which_firmware([log], fitted, model=model, dt=dt) for log in logs]
    counts = {name: each.count(name) for name in dict.fromkeys(each)}
    firmware = max(counts, key=lambda name: (counts[name], name == "pid"))  # the most logs' (the PID's on a tie)
    if firmware != "pid":
        notes.append(
            f"closed loop: the logs' commands follow the firmware's {LABELS[firmware]} attitude controller (not the "
            "PID's): its set-point rebuilt from the position set-point by its own law, its loop closed"
        )
    if len(counts) > 1:
        others = [log.source for log, name in zip(logs, each) if name != firmware]
        notes.append(
            f"closed loop: {', '.join(others)} flown by another of the firmware's attitude controllers than the "
            f"{LABELS[firmware]} the other logs' commands follow: the closed-loop inertia is the {LABELS[firmware]} "
            "flights' (identify the others apart for theirs)"
        )
    keep = [i for i, name in enumerate(each) if name == firmware]
    split = in_time_ranges(logs, time_ranges, per_log=True, firmware=each)
    logs, per_log = [logs[i] for i in keep], [split[i] for i in keep]
    pieces = [part for parts in per_log for part in parts]
    try:
        out = closed_loop_inertia(pieces, fitted, model=model, dt=dt, firmware=firmware, delay=delay)
    except ValueError as e:
        notes.append(f"no closed-loop inertia: {e}")
        return
    report.closed_loop = out
    late = out["controller"]["delay"]
    notes.append(
        DELAY_NOTE.format(ms=1e3 * late)
        if late == ACTUATION_DELAY
        else f"closed loop: the body {1e3 * late:g} ms behind the controller, as given (the default, measured on "
        f"NanoBench's Crazyflie 2.1, is {1e3 * ACTUATION_DELAY:g} ms; the inertia moves with that delay)"
    )
    if len(logs) > 1:
        out["per_log"] = _closed_loop_each(logs, per_log, fitted, model, dt, firmware, delay)
        notes.extend(_disagreement(out["per_log"]))
    elif any(out[name].get("interval") for name in ("Ixx", "Iyy")):
        notes.append(ONE_FLIGHT)
    for name in ("Ixx", "Iyy"):
        note = _closed_loop_note(name, float(get_value(fitted, name)), out[name])
        if note:
            notes.append(note)


#: identify's note on the closed loop's actuation delay (:data:`quadjax.sysid.closed_loop.ACTUATION_DELAY`), which the
#: inertia it reads depends on.
DELAY_NOTE = (
    "closed loop: the body {ms:g} ms behind the controller (the motors' response; quadjax.sysid.closed_loop."
    "ACTUATION_DELAY, measured on NanoBench's Crazyflie 2.1, docs/nanobench.md); the inertia moves with that delay "
    "(with none NanoBench's figure-8s read 9-15 % lower)"
)
#: identify's note where the closed-loop inertia comes from one flight: its bootstrap interval is that flight's
#: sampling error, and flights of one vehicle differ by more (docs/nanobench.md, the nine PID flights each alone).
ONE_FLIGHT = (
    "closed loop, one flight: its 68 % interval is how far resampling this flight moves the inertia, not how far "
    "another flight of the vehicle would; on NanoBench's nine flights of one Crazyflie, each alone, the values "
    "scatter +-11 % (Ixx) and +-9 % (Iyy) around their median, where most flights' own intervals are +-2-6 % "
    "(docs/nanobench.md): identify two or more flights together to see their spread"
)


def _what_the_closed_loop_needs(logs: Sequence[FlightLog], report: IdentificationReport) -> Optional[str]:
    """Where the fit does not identify the roll or pitch moment (its verdict, or bound on the triangle inequality)
    and a log lacks what the closed loop needs: the note that says which firmware variables to log."""
    from quadjax.sysid.closed_loop import missing_for_closed_loop

    undetermined = [n for n in ("Ixx", "Iyy") if n in report.identifiability and not _fit_determines(report, n)]
    lacking = [(log.source, missing_for_closed_loop(log)) for log in logs]
    lacking = [(source, missing) for source, missing in lacking if missing]
    if not undetermined or not lacking:
        return None
    each = "; ".join(f"{source} lacks {', '.join(missing)}" for source, missing in lacking)
    return (
        f"closed loop not run: the fit does not identify {' and '.join(undetermined)}, which on a closed-loop flight "
        f"the attitude controller in the loop does (docs/nanobench.md), but {each}: log those (the firmware's "
        "names) and identify again"
    )


def _closed_loop_note(name: str, got: float, e: dict) -> Optional[str]:
    """The note where the fitted ``got`` is more than :data:`BAND_DISAGREES` times off the closed loop's value
    ``e`` and outside its 68 % interval (None otherwise, and where the closed loop does not identify it)."""
    ratio = got / e["value"]
    interval = e.get("interval")
    inside = interval is not None and interval[0] <= got <= interval[1]
    if e["verdict"] == "not identified" or inside or 1 / BAND_DISAGREES <= ratio <= BAND_DISAGREES:
        return None
    how = ""
    if e["verdict"] != "identified":  # poorly determined, yet far closer than a fit many times off
        how = f" ({e['verdict']}: " + (
            f"its 68 % interval is {interval[0]:.3g} .. {interval[1]:.3g})" if interval else "no interval)"
        )
    return (
        f"{name}: the fit gives {got:.3g} kg m^2, {ratio:.2g} times the {e['value']:.3g}{how} whose closed loop "
        f"(the attitude controller fitted on the logged commands, driven by the flights' set-point) predicts "
        f"these flights' rates best; that is the inertia to report (--fix {name}={e['value']:.3g} holds it), "
        f"and quadjax evaluate --closed-loop predicts other flights with it"
    )


def _closed_loop_each(logs, per_log, fitted, model, dt, firmware: str, delay: float) -> list:
    """Each log's closed-loop inertia alone (``per_log``: its parts inside the time ranges): ``{"source", "Ixx",
    "Iyy"}`` with each axis's ``"value"``, ``"interval"`` and ``"verdict"``, or ``{"source", "error"}`` where that
    log alone has no window."""
    from quadjax.sysid.closed_loop import closed_loop_inertia

    each = []
    for log, parts in zip(logs, per_log):
        try:
            r = closed_loop_inertia(parts, fitted, model=model, dt=dt, firmware=firmware, delay=delay)
        except ValueError as e:
            each.append({"source": log.source, "error": str(e)})
            continue
        each.append(
            {"source": log.source} | {n: {k: r[n][k] for k in ("value", "interval", "verdict")} for n in ("Ixx", "Iyy")}
        )
    return each


def _disagreement(each: list) -> list:
    """A note per axis where the logs' closed-loop inertias, each alone, disagree beyond their 68 % intervals."""
    notes = []
    for name in ("Ixx", "Iyy"):
        rows = [e[name] for e in each if name in e and e[name]["interval"] is not None]
        if len(rows) < 2 or max(r["interval"][0] for r in rows) <= min(r["interval"][1] for r in rows):
            continue
        values = [r["value"] for r in rows]
        notes.append(
            f"{name}: the logs' closed-loop inertias, each alone, disagree beyond their 68 % intervals "
            f"({min(values):.3g} .. {max(values):.3g} kg m^2, a factor {max(values) / min(values):.2f}): something "
            "the closed loop lacks differs between the flights, so the pooled value's interval understates its "
            "uncertainty; report the spread with it"
        )
    return notes


def equation_error_check(
    logs: Sequence[FlightLog],
    fitted: Params,
    the_plan: Plan,
    table: dict,
    notes: list,
    **kwargs: Any,
) -> dict:
    """The equation-error estimates beside the fit (:func:`quadjax.sysid.equation_error.estimate`), with notes where
    its two regression directions disagree by more than a factor 2."""
    from quadjax.sysid.equation_error import estimate

    try:
        out = estimate(logs, fitted, model=the_plan.model, use_rotor_speed=the_plan.use_rotor_speed, **kwargs)
    except ValueError as e:
        notes.append(f"no equation-error cross-check: {e}")
        return {}
    for name, e in out.items():
        lo, hi = e["bracket"]
        if name in table and math.isfinite(lo) and math.isfinite(hi) and lo > 0 and hi > 2 * lo:
            notes.append(
                f"{name}: the equation-error regressions disagree by a factor {hi / lo:.2g} "
                f"(correlation {e['correlation']:.2f}): the commanded torque explains little of the "
                f"measured angular acceleration"
            )
    return out


def check_finite_start(res: dict, windows: "Windows", logs: Sequence[FlightLog]) -> None:
    """Raise a clear error when the starting parameters already simulate to NaN or inf."""
    for sig, r in res.items():
        r = np.asarray(r)
        bad = ~np.isfinite(r).reshape(r.shape[0], -1).all(axis=1)
        if bad.any():
            w = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"identify: the simulation with the starting parameters is not finite ({sig}) in {int(bad.sum())} of "
                f"{r.shape[0]} windows, first at t = {windows.t0[w]:.3f} s of {logs[windows.log_index[w]].source}; "
                f"start from values closer to the vehicle (--preset, --fix), check --command-unit, or shorten --window"
            )
