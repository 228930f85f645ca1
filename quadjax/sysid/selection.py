"""Which terms the data ask for: forward selection on the held-out windows.

:func:`select_terms` fits the base structure, then each candidate term added to it, and keeps the candidate
that lowers the held-out windows' error the most, as long as it lowers it by at least ``min_gain``; then it
tries the remaining candidates on top, and so on. A term that does not predict the held-out windows better
is not kept, however well it fits the training windows. The error compared is the held-out RMSE of every
signal divided by the base fit's noise level of that signal, squared and summed (the base fit's weights, so
that fits with re-estimated noise levels are compared on one scale).

With ``judge`` flights the score is instead the body-rate error ``horizon`` seconds ahead on those other
flights (:func:`quadjax.sysid.evaluation.evaluate`, with its disturbance ``observer``): the measure of a set
that is to predict flights it was not fitted to. The held-out windows of one flight are correlated with its
training windows and judge every signal; on the NanoBench figure-8s they keep a different structure than the
other flights do (``docs/nanobench.md``).

The report of the selected fit says what was tried and kept (``selection`` in its JSON, and a note).

Every try is fitted with the model of the widest one (base and every candidate: the aerodynamic moments, centre
of mass or rotor gyroscopics a candidate needs are in every try's model, at their starting values where not
fitted) and with its width of the parameter vector, so that all tries share one compiled program instead of
compiling one per structure; the values do not depend on it.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence

from quadjax.model import Model
from quadjax.params import Params
from quadjax.sysid.evaluation import ParamSet, evaluate
from quadjax.sysid.identification import (
    DEFAULT_FIT,
    DELAY,
    GROUPS,
    IdentificationReport,
    expand_names,
    identify,
    plan,
)
from quadjax.sysid.logs import FlightLog

__all__ = ["MIN_GAIN", "held_out_error", "other_flights_error", "select_terms"]

#: The least relative drop of the held-out error that keeps a term.
MIN_GAIN = 0.02


def held_out_error(report: IdentificationReport, noise: Mapping[str, float]) -> float:
    """Σ over signals of (held-out RMSE / noise level)², ``noise`` the reference fit's (its report's ``noise``)."""
    val = report.fit["validation"]
    if not val:
        raise ValueError("select_terms: the fit has no held-out windows (validation_every too large for the logs)")
    level = {s: (n["value"] if isinstance(n, Mapping) else n) for s, n in noise.items()}
    return float(sum((q["rmse"] / level[s]) ** 2 for s, q in val.items() if level.get(s)))


def other_flights_error(
    fitted: Params, report: IdentificationReport, judge: Sequence[FlightLog], horizon: float, observer: float
) -> float:
    """The gyro RMSE (rad/s) of the fitted set ``horizon`` s ahead on the ``judge`` flights, with its fitted delay."""
    d = (report.params.get(DELAY) or report.fixed.get(DELAY) or {}).get("value")
    s = ParamSet("candidate", fitted, delay=float(d or 0.0))
    return float(evaluate(list(judge), [s], horizon=horizon, observer=observer).sets["candidate"]["gyro_rmse"])


def select_terms(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    fit: Sequence[str],
    candidates: Sequence[str],
    *,
    min_gain: float = MIN_GAIN,
    fix: Optional[Mapping[str, float]] = None,
    judge: Optional[Sequence[FlightLog]] = None,
    horizon: float = 0.2,
    observer: float = 0.0,
    **kwargs: Any,
) -> tuple[Params, IdentificationReport]:
    """:func:`~quadjax.sysid.identification.identify` with ``fit`` and the ``candidates`` (names or groups such as
    ``velocity_moment``, ``rate_damping``, ``delay``) that lower the held-out error by at least ``min_gain``
    each, chosen greedily; ``kwargs`` go to every fit. With ``judge`` (other flights, read and scaled as the fitted
    ones), the error is the body-rate RMSE ``horizon`` s ahead on them (``observer``: the disturbance observer's
    seconds, 0 for none) instead of the held-out windows'.

    Returns the selected fit and its report, whose ``selection`` holds ``{"base", "base_error", "judged_on",
    "judge_flights", "tried": [{"term", "added_to", "error", "gain"}], "kept", "dropped", "error", "min_gain"}``
    and whose notes say the same.

    Raises:
      ValueError: a candidate that is already fitted or fixed, or unknown (as identify does), or no held-out
        windows.
    """
    fix = dict(fix or {})
    fit = tuple(n for n in fit if n not in fix) if fit is DEFAULT_FIT else tuple(fit)  # the default gives way to fix
    for c in candidates:
        names = GROUPS.get(c, (c,))
        expand_names(names)  # unknown names are refused here, before any fit
        if any(n in fit or n in fix for n in names) or c in fit:
            raise ValueError(f"select_terms: candidate {c!r} is already in the fit or fixed; leave it out of --select")
    kwargs.update(_shared_structure(logs, params, fit + tuple(candidates), fix, kwargs))
    fitted, report = identify(logs, params, fit, fix=fix, **kwargs)
    noise = dict(report.noise)

    def score(f: Params, r: IdentificationReport) -> float:
        return other_flights_error(f, r, judge, horizon, observer) if judge else held_out_error(r, noise)

    best_err = score(fitted, report)
    judged = (
        f"gyro RMSE {horizon:g} s ahead on {len(judge)} other flight(s)"
        + (f", observer {observer:g} s" if observer else "")
        if judge
        else "held-out windows"
    )
    selection: dict = {
        "base": list(fit),
        "base_error": best_err,
        "judged_on": judged,
        "judge_flights": [getattr(j, "source", "") for j in judge or []],
        "tried": [],
        "min_gain": min_gain,
    }
    kept: list[str] = []
    remaining = list(candidates)
    while remaining:
        trials = []
        for c in remaining:
            f, r = identify(logs, params, fit + tuple(kept) + (c,), fix=fix, **kwargs)
            err = score(f, r)
            gain = (best_err - err) / best_err
            selection["tried"].append({"term": c, "added_to": [*fit, *kept], "error": err, "gain": gain})
            trials.append((gain, c, f, r, err))
        gain, c, f, r, err = max(trials, key=lambda t: t[0])
        if gain < min_gain:
            break
        kept.append(c)
        remaining.remove(c)
        fitted, report, best_err = f, r, err
    selection.update(kept=kept, dropped=[c for c in candidates if c not in kept], error=best_err)
    report.selection = selection
    tried = ", ".join(f"{t['term']} {-100 * t['gain']:+.1f} %" for t in selection["tried"])  # the error's change
    report.identifiability.setdefault("notes", []).append(
        f"term selection on the {judged} (a term stays if it lowers the error by {100 * min_gain:g} % "
        f"or more): the error changed by {tried}; kept {', '.join(kept) or 'none'}"
    )
    return fitted, report


def _shared_structure(
    logs: FlightLog | Sequence[FlightLog], params: Params, widest: tuple, fix: dict, kwargs: Mapping[str, Any]
) -> dict:
    """``model`` and ``width`` for every try: the terms and the parameter-vector width of the fit of ``widest``
    (nothing shared where that fit is not a valid request, e.g. two candidates that exclude each other)."""
    model = kwargs.get("model") or Model()
    try:
        widest_plan = plan(
            [logs] if isinstance(logs, FlightLog) else list(logs),
            params,
            widest,
            fix=fix,
            model=model,
            per_log_nuisance=kwargs.get("per_log_nuisance", True),
        )
    except ValueError:
        return {}
    terms = widest_plan.model
    model = model.replace(
        aero_moments=model.aero_moments or terms.aero_moments,
        com_offset=model.com_offset or terms.com_offset,
        gyroscopic=model.gyroscopic or terms.gyroscopic,
    )
    return {"model": model, "width": max(kwargs.get("width", 0), -(-len(widest_plan.names) // 4) * 4)}
