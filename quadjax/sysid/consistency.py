"""Consistency across flights: identify each log alone and all together, and report the spread.

On real data the formal standard errors of one fit are too small (the
residuals are not white, the model is not the vehicle); what one vehicle's
parameters do from one flight to the next is the honest uncertainty.
:func:`identify_each` fits every log on its own, then all logs together (with
per-flight biases), and reports per parameter the value each log gives, its
verdict there, the joint value, and the spread over the logs that determine
it. A log whose fit calls a parameter not (or poorly) identified is listed
with that verdict and left out of the spread.

    fitted, report = identify_each([log10, log15, log16], start, fit)
    print(report.summary())
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Sequence

import numpy as np

from quadjax.params import Params
from quadjax.sysid.identification import DEFAULT_FIT, DELAY, IdentificationReport, identify, jsonable, nuisance_of
from quadjax.sysid.identification.once import batch_size
from quadjax.sysid.logs import FlightLog, LogError, ranges_of

__all__ = [
    "ConsistencyReport",
    "identify_each",
]


@dataclasses.dataclass
class ConsistencyReport:
    """What :func:`identify_each` found (``to_dict()`` is the ``consistency`` block of ``identify --each --json``).

    Attributes:
      per_log: one entry per log: ``file``, and either ``params`` (name ->
        {"value", "std_robust", "verdict"}) and ``gyro_rmse_validation``, or
        ``error`` (why that log could not be fitted alone).
      joint: the report of the fit of all logs together (None with one log).
      spread: vehicle parameter -> {"values" (per log, None where not
        identified), "mean", "std", "min", "max", "relative_spread" (std / |mean|),
        "identified_by" (files), "not_identified_by" ({file: verdict}), "joint", "unit"}.
      notes: sentences.
    """

    per_log: list
    joint: Optional[IdentificationReport]
    spread: dict
    notes: list

    def to_dict(self) -> dict:
        return jsonable({"per_log": self.per_log, "spread": self.spread, "notes": self.notes})

    def summary(self) -> str:
        files = [p["file"].rsplit("/", 1)[-1] for p in self.per_log]
        head = f"{'parameter':<14}" + "".join(f"{f[:14]:>15}" for f in files) + f"{'joint':>15}{'spread':>10}"
        lines = ["consistency across logs (each alone; * = not identified by that log, left out of the spread)", head]
        for name, row in self.spread.items():
            cells = []
            for p, v in zip(self.per_log, row["values"]):
                got = p.get("params", {}).get(name)
                cells.append(f"{'-':>15}" if got is None else f"{got['value']:>14.4g}{' ' if v is not None else '*'}")
            joint = f"{row['joint']:>15.4g}" if row["joint"] is not None else f"{'-':>15}"
            rel = row["relative_spread"]
            spread = f"{rel * 100:>9.1f}%" if rel is not None else f"{'-':>10}"
            lines.append(f"{name:<14}" + "".join(cells) + joint + spread)
        for p in self.per_log:
            if "error" in p:
                lines.append(f"note: {p['file']}: not fitted alone: {p['error']}")
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def identify_each(
    logs: Sequence[FlightLog],
    params: Params,
    fit: Sequence[str] = DEFAULT_FIT,
    *,
    joint: bool = True,
    **kwargs: Any,
) -> tuple[Params, ConsistencyReport]:
    """Fit ``fit`` to each log alone and (``joint``) to all together; report the spread across logs.

    ``kwargs`` go to :func:`quadjax.sysid.identification.identify` for every fit
    (``time_ranges`` apply to every log). Returns the jointly fitted
    parameters (or, with one log or ``joint=False``, those of the first log
    that could be fitted) and the report.

    Raises:
      ValueError / LogError: as :func:`~quadjax.sysid.identification.identify`, when no
        log at all can be fitted.
    """
    logs = list(logs)
    if not logs:
        raise ValueError("identify_each: no logs given")
    per_log: list[dict] = []
    reports: list[Optional[IdentificationReport]] = []
    first: Optional[Params] = None
    errors = []
    ranges = kwargs.pop("time_ranges", None)
    alone = _each_alone(logs, params, fit, ranges, kwargs)
    for log, (fitted, rep) in zip(logs, alone):
        if rep is None:
            per_log.append({"file": log.source, "error": str(fitted)})
            reports.append(None)
            errors.append(fitted)
            continue
        first = first if first is not None else fitted
        per_log.append(_row(log, rep))
        reports.append(rep)
    if first is None:
        raise errors[0]
    joint_rep = None
    result = first
    if joint and len(logs) > 1:
        result, joint_rep = identify(logs, params, fit, time_ranges=ranges, **kwargs)
    names = []
    for rep in reports:
        for n in rep.params if rep is not None else {}:
            if not nuisance_of(n) and n not in names:
                names.append(n)
    spread = {n: _spread(n, per_log, reports, joint_rep) for n in names}
    notes = _notes(spread, per_log, len(logs))
    return result, ConsistencyReport(per_log, joint_rep, spread, notes)


def _row(log: FlightLog, rep: IdentificationReport) -> dict:
    """One log's entry of the report: its fitted values, robust errors and verdicts, and its held-out gyro error."""
    return {
        "file": log.source,
        "params": {
            **{
                n: {
                    "value": p["value"],
                    "std_robust": p["std_robust"],
                    "verdict": rep.identifiability.get(n, ""),
                }
                for n, p in rep.params.items()
            },
            **{  # a moment the fit held at its start or bound on a constraint, with the verdict that made it so
                n: {"value": p["value"], "std_robust": None, "verdict": rep.identifiability.get(n) or p["why"]}
                for n, p in rep.fixed.items()
                if p.get("by_fit")
            },
        },
        "gyro_rmse_validation": rep.fit["validation"].get("gyro", {}).get("rmse"),
    }


def _spread(n: str, per_log: list, reports: list, joint_rep: Optional[IdentificationReport]) -> dict:
    """The spread of one parameter over the logs that identify it, and which do not and why."""
    values, ok_files, bad = [], [], {}
    for p, rep in zip(per_log, reports):
        got = None if rep is None else rep.params.get(n)
        verdict = "" if rep is None else rep.identifiability.get(n, "")
        if got is not None and verdict == "identified" and math.isfinite(got["value"]):
            values.append(got["value"])
            ok_files.append(p["file"])
        else:
            values.append(None)
            if got is not None:
                bad[p["file"]] = verdict
            elif rep is not None and rep.fixed.get(n, {}).get("by_fit"):  # held or bound by that log's fit
                bad[p["file"]] = verdict or rep.fixed[n]["why"]
    vals = np.asarray([v for v in values if v is not None], float)
    mean = float(vals.mean()) if vals.size else None
    std = float(vals.std(ddof=1)) if vals.size > 1 else None
    unit = next(rep.params[n]["unit"] for rep in reports if rep is not None and n in rep.params)
    return {
        "values": values,
        "mean": mean,
        "std": std,
        "min": float(vals.min()) if vals.size else None,
        "max": float(vals.max()) if vals.size else None,
        "relative_spread": (std / abs(mean)) if std is not None and mean else None,
        "identified_by": ok_files,
        "not_identified_by": bad,
        "joint": joint_rep.params[n]["value"] if joint_rep is not None and n in joint_rep.params else None,
        "unit": unit,
    }


def _notes(spread: dict, per_log: list, num_logs: int) -> list:
    """What the spread says: the logs that do not determine a parameter, one alone that does, and each
    parameter's spread against the formal error of one fit."""
    notes = []
    for n, row in spread.items():
        if row["not_identified_by"]:
            for f, v in row["not_identified_by"].items():
                notes.append(f"{n}: {f.rsplit('/', 1)[-1]} does not determine it ({v})")
        rel = row["relative_spread"]
        if len(row["identified_by"]) == 1 and num_logs > 1:
            notes.append(
                f"{n}: only {row['identified_by'][0].rsplit('/', 1)[-1]} determines it, so there is no spread "
                f"across logs to judge it by; fly another flight that excites it"
            )
        elif not row["identified_by"]:
            notes.append(f"{n}: no log determines it on its own")
        if rel is not None and n != DELAY:
            notes.append(
                f"{n}: {row['mean']:.4g} {row['unit']} ± {rel * 100:.1f} % across "
                f"{len(row['identified_by'])} logs (sample standard deviation; the honest uncertainty "
                f"on real data, against a formal robust standard error of "
                f"{_median_rel_std(per_log, n) * 100:.2g} % of one fit)"
            )
    return notes


def _median_rel_std(per_log: list, name: str) -> float:
    rel = [
        p["params"][name]["std_robust"] / abs(p["params"][name]["value"])
        for p in per_log
        if "params" in p
        and name in p["params"]
        and p["params"][name]["value"]
        and p["params"][name]["std_robust"] is not None  # a moment that log's fit held has no standard error
    ]
    return float(np.median(rel)) if rel else float("nan")


def _each_alone(logs: list, params: Params, fit: Sequence[str], ranges, kwargs: dict) -> list[tuple[Any, Any]]:
    """``(fitted, report)`` of each log fitted alone, or ``(error, None)``, in the logs' order. The longest
    flight is fitted first and the others get its batch of windows (``identify(batch=...)``): one compiled
    program for all of them where they share a structure, the results as each alone."""

    def flown(k: int) -> float:
        t = np.asarray(logs[k].time, float)
        spans = ranges_of(ranges, k) or [(t[0], t[-1])]
        return sum(max(0.0, min(b, t[-1]) - max(a, t[0])) for a, b in spans)

    out: dict[int, tuple[Any, Any]] = {}
    batch = kwargs.get("batch", 0)
    for k in sorted(range(len(logs)), key=lambda k: -flown(k)):
        own = {**kwargs, "batch": batch, "time_ranges": ranges_of(ranges, k) or None}
        try:
            fitted, rep = identify(logs[k], params, fit, **own)
        except (LogError, ValueError) as e:
            out[k] = (e, None)
            continue
        batch = max(batch, batch_size(rep.settings["windows_train"]))
        out[k] = (fitted, rep)
    return [out[k] for k in range(len(logs))]
