"""The report of an identification: tables, JSON, summary, the fit quality and the example traces of
held-out windows.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.params import (
    Params,
)
from quadjax.sysid.identification.parameters import (
    DELAY,
    DELAY_START,
    FITTABLE,
    RATIO,
    RPM_MAP_START,
    SIGNAL_UNITS,
    get_value,
    motor_index,
    nuisance_of,
    unit_of,
)
from quadjax.sysid.identification.problem import Problem, additive_scale, nuisance_scale
from quadjax.sysid.identification.request import Plan
from quadjax.sysid.identification.uncertainty import (
    group_names,
    implausible_parameters,
    motor_scale_report,
    runaway_parameters,
    verdict,
    what_to_fly,
)
from quadjax.sysid.identification.windows import Windows
from quadjax.sysid.least_squares import Uncertainty
from quadjax.sysid.logs import FlightLog

__all__ = [
    "IdentificationReport",
    "example_traces",
    "fit_quality",
    "jsonable",
    "parameter_table",
]

Array = jax.Array


@dataclasses.dataclass
class IdentificationReport:
    """What :func:`identify` found. ``to_dict()`` gives the JSON layout of ``quadjax identify --json``.

    Attributes:
      params: name -> {"value", "std", "std_robust", "unit", "start"} for every fitted parameter.
      fixed: name -> {"value", "unit", "why"} for the parameters held fixed.
      fit: {"train", "validation"} -> signal -> {"rmse", "r2", "rmse_start", "r2_start", "unit"}.
      identifiability: name -> verdict, plus "notes" (a list of sentences).
      correlation: {"names": [...], "matrix": [[...]]} of the fitted parameters.
      logs: per log: file, duration, samples, signals, windows.
      noise: signal -> noise level (residual RMS at the fit) used as weight.
      optimizer: iterations, cost history, convergence, wall time.
      settings: dt, window, signals, model.
      traces: a few held-out windows: ``time`` (k, L), and per signal
        ``measured``, ``fitted``, ``start`` (k, L, 3) -- for plots.
      equation_error: the equation-error cross-check
        (:func:`quadjax.sysid.equation_error.estimate` with the fitted thrust law,
        lag and delay): name -> {"value", "bracket", "correlation", "samples", "unit"};
        and ``"Ixx (band)"``, ``"Iyy (band)"``: the band-limited estimate
        (:func:`quadjax.sysid.equation_error.band_estimate`, with ``"std"``, ``"delay"``,
        ``"lag"`` and ``"band"`` too).
      closed_loop: the roll and pitch inertia with the attitude controller in the loop
        (:func:`quadjax.sysid.closed_loop.closed_loop_inertia`: ``"Ixx"``, ``"Iyy"`` with ``"value"``,
        ``"interval"`` and ``"rel_std"`` (block bootstrap), ``"range"``, ``"verdict"``, ``"why"``, the
        fitted ``"controller"``, and with several logs ``"per_log"``: each alone) where the logs carry the
        controller's set-point and the on-board attitude; empty otherwise. ``quadjax evaluate --closed-loop``
        predicts with it.
      selection: what :func:`quadjax.sysid.selection.select_terms` tried and kept (empty
        when no selection ran).
      vehicle: every field of the fitted :class:`Params`
        (:func:`quadjax.params.params_to_dict`): what ``quadjax evaluate
        --params FILE.json`` simulates.
    """

    params: dict
    fixed: dict
    fit: dict
    identifiability: dict
    correlation: dict
    logs: list
    noise: dict
    optimizer: dict
    settings: dict
    traces: dict = dataclasses.field(default_factory=dict, repr=False)
    vehicle: dict = dataclasses.field(default_factory=dict)
    equation_error: dict = dataclasses.field(default_factory=dict)
    closed_loop: dict = dataclasses.field(default_factory=dict)
    selection: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        """Everything but ``traces`` (the plotted held-out windows), as JSON-ready values."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "traces"}
        return jsonable(d)

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    def _output_error(self, name: str) -> str:
        """The output-error fit's value of ``name`` beside a cross-check's: the free fit's where the set holds
        another (``fixed[name]["output_error"]``), else the set's own."""
        entry = self.params.get(name, self.fixed.get(name, {}))
        value = entry.get("output_error", entry.get("value"))
        return f" (output error: {value:.4g})" if value is not None else ""

    def summary(self) -> str:
        """A plain-text table of the estimates, verdicts and fit quality."""
        lines = [f"{'parameter':<12} {'value':>13} {'std':>11} {'std (robust)':>13} {'start':>13}  unit       verdict"]
        for name, p in self.params.items():
            lines.append(
                f"{name:<12} {p['value']:>13.6g} {p['std']:>11.3g} {p['std_robust']:>13.3g} {p['start']:>13.6g}"
                f"  {p['unit']:<10} {self.identifiability.get(name, '')}"
            )
        for name, p in self.fixed.items():
            lines.append(f"{name:<12} {p['value']:>13.6g} {'fixed':>11} {'':>13} {'':>13}  {p['unit']:<10} {p['why']}")
        names, corr = self.correlation["names"], np.asarray(self.correlation["matrix"])
        strong = [
            (abs(corr[i, j]), names[i], names[j], corr[i, j])
            for i in range(len(names))
            for j in range(i + 1, len(names))
            if abs(corr[i, j]) >= 0.3
        ]
        for _, a, b, c in sorted(strong, reverse=True):
            lines.append(f"correlation {a} / {b}: {c:+.2f}")
        for note in self.identifiability.get("notes", []):
            lines.append(f"note: {note}")
        for name, e in self.equation_error.items():
            base = name.split(" ", 1)[0]  # "Ixx (band)": the band-limited estimate of Ixx
            vs = self._output_error(base)
            lines.append(
                f"equation error {name}: {e['value']:.4g} {e['unit']}, the two regression directions "
                f"{e['bracket'][0]:.4g} .. {e['bracket'][1]:.4g}, correlation {e['correlation']:.2f}{vs}"
            )
        for name in ("Ixx", "Iyy") if self.closed_loop else ():
            e = self.closed_loop[name]
            vs = self._output_error(name)
            lines.append(f"closed loop {name}: {e['value']:.4g} kg m^2, {e['verdict']}: {e['why']}{vs}")
            each = [p[name]["value"] for p in self.closed_loop.get("per_log", []) if name in p]
            if len(each) > 1:
                lines.append(
                    f"closed loop {name}, each log alone: {', '.join(f'{v:.3g}' for v in each)} kg m^2 (a factor "
                    f"{max(each) / min(each):.2f} apart)"
                )
        lines.append(f"{'fit':<12} {'signal':<7} {'RMSE':>11} {'R^2':>8}   {'RMSE start':>11} {'R^2 start':>9}")
        for split in ("train", "validation"):
            for s, q in self.fit[split].items():
                lines.append(
                    f"{split:<12} {s:<7} {q['rmse']:>11.4g} {q['r2']:>8.4f}   {q['rmse_start']:>11.4g} "
                    f"{q['r2_start']:>9.4f}  {q['unit']}"
                )
        return "\n".join(lines)


def jsonable(x: Any) -> Any:
    """``x`` with arrays as lists, numpy scalars as Python numbers and non-finite floats as None (JSON null)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.ndarray, jax.Array)):
        return jsonable(np.asarray(x).tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def parameter_table(
    the_plan: Plan,
    problem: Problem,
    theta: Array,
    unc: Uncertainty,
    *,
    nonfinite: Sequence[str],
    dt: float,
    poor_std: float,
    poor_correlation: float,
) -> tuple[dict, dict, Params, dict]:
    """Values, standard errors and verdicts of every fitted name: ``(table, verdicts, fitted params, nuisances)``."""
    names, start, n = the_plan.names, the_plan.start, the_plan.model.num_rotors
    p = len(names)
    theta_j = jnp.asarray(theta, start.mass.dtype)
    theta_np = np.asarray(theta, float)
    fitted = problem.to_params(theta_j, start)
    nuis = problem.nuisance(theta_j, start)
    scales = problem.motor_scales(theta_j)
    runaway = runaway_parameters(names, theta_np)
    implausible = implausible_parameters(
        names,
        unc.corr,
        motor_scales=None if scales is None else np.asarray(scales),
        com_offset=np.asarray(fitted.com_offset, float) if the_plan.model.com_offset else None,
        arm_length=float(start.arm_length),
    )
    verdicts = dict(the_plan.verdicts)
    table: dict[str, dict] = {}
    unit = start.command_unit
    for i, name in enumerate(names):
        if motor_index(name) is not None:
            continue  # reported below, all n of them
        if nuisance_of(name):
            table[name], verdicts[name] = _nuisance_row(start, name, nuis, unc.std[i], unc.std_robust[i])
            continue
        v, sd, sdr, s0, rel = _value_and_std(name, fitted, start, nuis, unc.std[i], unc.std_robust[i])
        table[name] = {
            "value": v,
            "std": sd,
            "std_robust": sdr,
            "unit": "s" if name == DELAY else unit_of(name, unit),
            "start": s0,
        }
        verdicts[name] = verdict(
            name,
            v,
            rel,
            coordinate=theta_np[i],
            runaway=name in runaway,
            partners=[names[j] for j in range(p) if j != i and abs(unc.corr[i, j]) > poor_correlation],
            collinear_with=group_names(names, unc.collinear.get(i, [])),
            implausible=implausible.get(name),
            dt=dt,
            cm_and_izz=the_plan.cm_and_izz,
            poor_std=poor_std,
            poor_correlation=poor_correlation,
        )
    table.update(
        motor_scale_report(names, theta_np, unc.cov, unc.cov_robust, n, poor_std, verdicts, implausible=implausible)
    )
    for name in sorted(nonfinite):
        verdicts[name] = (
            "not identified: the simulation's sensitivity to it overflowed (NaN or inf) during "
            "the fit; fix it (--fix) or start closer to a physical value"
            + (f"; to determine it, {what_to_fly(name)}" if what_to_fly(name) else "")
        )
    return table, verdicts, fitted, nuis


def _nuisance_row(start: Params, name: str, nuis: dict, std: float, std_robust: float) -> tuple[dict, str]:
    """A per-flight bias's (or the rotor-speed sensor law's) table row and verdict."""
    group, axis, log = nuisance_of(name)
    scale = float(nuisance_scale(start, name))
    row = {
        "value": float(nuis[group][0 if log is None else log, axis]),
        "std": scale * std,
        "std_robust": scale * std_robust,
        "unit": unit_of(name, ""),
        "start": RPM_MAP_START[axis] if group == "rpm_map" else 0.0,
    }
    what = "rotor-speed sensor law" if group == "rpm_map" else "nuisance"
    return row, f"{what} (not a vehicle parameter)"


def _value_and_std(name: str, fitted: Params, start: Params, nuis: dict, std: float, std_robust: float) -> tuple:
    """``(value, std, robust std, start, relative std)`` of a fitted vehicle parameter: the coordinate's
    standard errors through the delta method from log space (positive ones) or its additive scale."""
    if name == DELAY:
        v = float(nuis["delay"])
        return v, v * std, v * std_robust, DELAY_START, std_robust
    v = float(get_value(fitted, name))
    if name == RATIO or FITTABLE[name].positive:
        sd, sdr = v * std, v * std_robust
    else:
        scale = float(additive_scale(start, name))
        sd, sdr = scale * std, scale * std_robust
    return v, sd, sdr, float(get_value(start, name)), max(sd, sdr) / abs(v) if v else float("inf")


def example_traces(
    windows: Windows,
    validation: np.ndarray,
    raw_fit: dict,
    raw_start: dict,
    dt: float,
    logs: Sequence[FlightLog],
    count: int = 4,
) -> dict:
    """Measured, fitted and starting-point traces of a few held-out windows (the most excited in gyro), for plots."""
    signals = list(raw_fit)
    pick = np.flatnonzero(validation) if np.any(validation) else np.arange(windows.num)
    if "gyro" in signals:
        pick = pick[np.argsort(-np.abs(windows.targets["gyro"][pick]).max(axis=(1, 2)))]
    pick = np.sort(pick[:count])
    traces = {
        "time": windows.t0[pick, None] + dt * np.arange(1, windows.targets[signals[0]].shape[1] + 1),
        "log": [logs[i].source for i in windows.log_index[pick]],
    }
    for s in signals:
        if s == "quat":
            continue
        meas = np.asarray(windows.targets[s][pick], float)
        traces[s] = {
            "measured": meas,
            "fitted": meas + np.asarray(raw_fit[s], float)[pick],
            "start": meas + np.asarray(raw_start[s], float)[pick],
        }
    return traces


def fit_quality(targets: dict, raw_fit: dict, raw_start: dict, validation: np.ndarray) -> dict:
    """RMSE and R² per signal of the fitted and the starting parameters, on training and validation windows.

    ``targets``: signal -> (W, L, c) measurements; ``raw_fit`` / ``raw_start``: the unweighted residuals
    (:func:`residuals`) of every window; ``validation``: (W,) mask of held-out windows. R² is against each
    channel's mean over the split's windows (none for attitude quaternions); RMSE over the residual's own
    channels. Returns ``{"train": {signal: {"rmse", "r2", "rmse_start", "r2_start", "unit"}}, "validation": ...}``.
    """
    validation = np.asarray(validation, bool)
    quality: dict[str, dict] = {}
    for split, sel in (("train", ~validation), ("validation", validation)):
        quality[split] = {}
        if not sel.any():
            continue
        for s, meas_all in targets.items():
            meas = np.asarray(meas_all[sel], float)
            if s == "quat":
                tot = float("nan")  # R² of an attitude error has no natural baseline
            else:
                tot = float(np.sum((meas - meas.reshape(-1, meas.shape[-1]).mean(0)) ** 2))
            fit_s, start_s = np.asarray(raw_fit[s], float)[sel], np.asarray(raw_start[s], float)[sel]
            sse_f, sse_s, cnt = float(np.sum(fit_s**2)), float(np.sum(start_s**2)), fit_s.size
            quality[split][s] = {
                "rmse": math.sqrt(sse_f / cnt),
                "r2": 1.0 - sse_f / tot if tot else float("nan"),
                "rmse_start": math.sqrt(sse_s / cnt),
                "r2_start": 1.0 - sse_s / tot if tot else float("nan"),
                "unit": SIGNAL_UNITS[s],
            }
    return quality
