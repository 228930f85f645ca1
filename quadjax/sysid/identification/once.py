""":func:`fit_once`, one fit of :func:`~quadjax.sysid.identification.fit.identify`: the request planned, the
windows cut and batched, the objective built, the fit, its uncertainty and its report.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Mapping, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadjax.model import Model
from quadjax.params import (
    Params,
    params_to_dict,
    validate_params,
)
from quadjax.sysid import least_squares
from quadjax.sysid.identification.checks import (
    check_finite_start,
    equation_error_check,
)
from quadjax.sysid.identification.parameters import (
    SIGNAL_UNITS,
    motor_index,
)
from quadjax.sysid.identification.problem import Problem, linearise_jit, residuals_jit
from quadjax.sysid.identification.report import IdentificationReport, example_traces, fit_quality, parameter_table
from quadjax.sysid.identification.request import Plan, plan
from quadjax.sysid.identification.windows import Windows, make_windows, validation_mask, windows_to_jax
from quadjax.sysid.least_squares import WeightedResiduals, covariance
from quadjax.sysid.logs import FlightLog, rotor_speed_outliers

__all__ = [
    "Settings",
    "batch_size",
    "batched_residuals",
    "build_objective",
    "columns",
    "cut_windows",
    "fit_once",
    "padded",
    "step_of",
]

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class Settings:
    """:func:`identify`'s keyword arguments other than ``fix`` (their meaning is documented there)."""

    model: Optional[Model] = None
    dt: Optional[float] = None
    window: float = 0.1
    preroll: float = 0.5
    time_ranges: Optional[Sequence[tuple[float, float]]] = None
    validation_every: int = 5
    min_command: Optional[float] = None
    noise: Optional[Mapping[str, float]] = None
    optimizer: Optional[optax.GradientTransformation] = None
    optax_steps: int = 20
    max_iterations: int = 50
    tol: float = 1e-9
    poor_std: float = 0.1
    poor_correlation: float = 0.99
    per_log_nuisance: bool = True
    progress: bool = True
    width: int = 0  # the compiled parameter vector's entries at least (see :func:`columns`)
    batch: int = 0  # windows per compiled batch at least (see :func:`batch_size`)


def fit_once(
    logs: list[FlightLog], params: Params, fit: Sequence[str], fix: Mapping[str, float], settings: Settings
) -> tuple[Params, IdentificationReport]:
    """One fit of :func:`identify`, without the inertia constraint's refit: the request planned, the
    windows cut, the objective built, the fit, its uncertainty and its report."""
    t_start = time.perf_counter()
    s = settings
    the_plan = plan(logs, params, fit, fix=fix, model=s.model, per_log_nuisance=s.per_log_nuisance)
    notes = the_plan.notes
    dt = step_of(logs, s.dt)
    windows, log_info, val_mask = cut_windows(logs, the_plan, dt, s)
    train, val = _split(windows, val_mask, log_info)

    problem, objective = build_objective(the_plan, train, dt, len(logs), s)
    dtype = the_plan.start.mass.dtype
    theta0 = jnp.zeros(len(the_plan.names), dtype)
    res0 = objective.residuals(theta0)
    check_finite_start(res0, train, logs)
    objective.reweight(res0)

    # Fit: optax, Levenberg–Marquardt, noise re-weighted, Levenberg–Marquardt.
    result = least_squares.fit(
        objective,
        theta0,
        optimizer=s.optimizer,
        optax_steps=s.optax_steps,
        max_iterations=s.max_iterations,
        tol=s.tol,
        progress=s.progress,
        desc="identify",
    )
    theta = result.theta

    names, signals = the_plan.names, the_plan.signals
    unc, table, verdicts, fitted, nuis = _uncertainty(the_plan, problem, objective, theta, res0, train.num, dt, s)
    # Fit quality on every window (one batch, one more compilation), split afterwards; plots; cross-check.
    quality, traces = _quality(
        problem, theta, theta0, the_plan.start, windows, val_mask, dt, logs, batch_size(train.num, s.batch)
    )
    try:
        validate_params(fitted)
    except ValueError as e:
        notes.append(f"the fitted parameters are not physical: {e}")
    eq_err: dict = {}
    if "gyro" in signals:
        eq_err = equation_error_check(
            logs,
            fitted,
            the_plan,
            table,
            notes,
            dt=dt,
            delay=float(nuis["delay"] or 0.0),
            time_ranges=s.time_ranges,
            min_command=s.min_command,
        )
    report = IdentificationReport(
        params=table,
        fixed=the_plan.fixed,
        fit=quality,
        identifiability=verdicts,
        correlation={"names": list(names), "matrix": unc.corr},
        logs=log_info,
        noise={sig: {"value": result.sigma[sig], "unit": SIGNAL_UNITS[sig]} for sig in signals},
        optimizer={
            "iterations_lm": result.iterations,
            "converged": result.converged,
            "cost_history": result.history,
            "wall_time_s": time.perf_counter() - t_start,
        },
        settings=_settings_of(the_plan, params, dt, s, train.num, val.num),
        traces=traces,
        vehicle=params_to_dict(fitted),
        equation_error=eq_err,
    )
    return fitted, report


def _split(windows: Windows, val_mask: np.ndarray, log_info: list) -> tuple[Windows, Windows]:
    """The training and the held-out windows; each log's count of both goes into its ``log_info`` entry."""
    idx = np.arange(windows.num)
    train, val = windows.take(idx[~val_mask]), windows.take(idx[val_mask])
    for li, info in enumerate(log_info):
        info["windows_train"] = int((train.log_index == li).sum())
        info["windows_validation"] = int((val.log_index == li).sum())
    return train, val


def _uncertainty(the_plan: Plan, problem: Problem, objective, theta, res0, num_train: int, dt: float, s: Settings):
    """``(covariance, parameter table, verdicts, fitted params, nuisances)`` at the fit's end, the plan's notes
    completed (what the logs cannot see, how the standard errors are meant)."""
    names, signals, notes = the_plan.names, the_plan.signals, the_plan.notes
    r, jac = objective.linearise(theta)
    unc = covariance(r, jac, num_train, objective.block_sizes(res0), names, notes, poor_correlation=s.poor_correlation)
    table, verdicts, fitted, nuis = parameter_table(
        the_plan,
        problem,
        theta,
        unc,
        nonfinite=[names[i] for i in objective.nonfinite],
        dt=dt,
        poor_std=s.poor_std,
        poor_correlation=s.poor_correlation,
    )
    if any(motor_index(x) is not None for x in names) and not ({"gyro", "quat", "yaw"} & set(signals)):
        if the_plan.model.num_rotors == 4:
            notes.append(
                "the logs show no yaw (no gyro, attitude quaternion or yaw angle): the difference between the "
                "diagonal rotor pairs (M1 + M3 against M2 + M4) acts only on yaw, so that part of the motor "
                "scales is not seen; log stateEstimate.yaw (or the gyro) to determine it"
            )
    notes.append(
        "standard errors: 'std' from the Gauss-Newton information matrix, 'std_robust' allowing for "
        "residuals correlated within each window; the verdict uses the larger"
    )
    verdicts["notes"] = notes
    return unc, table, verdicts, fitted, nuis


def _quality(
    problem: Problem, theta, theta0, start: Params, windows: Windows, val_mask, dt: float, logs, size: int
) -> tuple:
    """``(fit quality, example traces)`` of the fit and of its start on every window (in batches of the
    training windows' padded ``size``: the same compiled program), split afterwards."""
    raw_fit = batched_residuals(problem, theta, start, windows, size)
    raw_start = batched_residuals(problem, theta0, start, windows, size)
    quality = fit_quality(windows.targets, raw_fit, raw_start, val_mask)
    return quality, example_traces(windows, val_mask, raw_fit, raw_start, dt, logs)


def step_of(logs: Sequence[FlightLog], dt: Optional[float]) -> float:
    """The simulation step: ``dt``, or the first log's median sample interval (to the microsecond)."""
    if dt is None:
        dt = logs[0].sample_interval
    if not dt > 0:
        raise ValueError(f"dt = {dt!r}: expected a positive step in seconds")
    return dt


def cut_windows(logs: Sequence[FlightLog], the_plan: Plan, dt: float, s: Settings) -> tuple[Windows, list, np.ndarray]:
    """The windows of every log (with the samples a misread rotor speed spoils left out), their per-log
    information and the held-out mask; what was dropped goes to the plan's notes."""
    notes = the_plan.notes
    valid = None
    if the_plan.use_rotor_speed or the_plan.compare_rpm:  # a misread rotor speed would drive or pull the fit
        valid = []
        for log in logs:
            bad = rotor_speed_outliers(log)
            valid.append(~bad)
            for i in np.flatnonzero(bad.any(axis=0)):
                notes.append(
                    f"{log.source}: rpm.m{i + 1} disagrees with its command in {bad[:, i].mean():.1%} of "
                    f"the samples (an RPM deck misreading); windows touching them are dropped"
                )
    windows, log_info = make_windows(
        logs,
        the_plan.start,
        dt=dt,
        window=s.window,
        preroll=s.preroll,
        signals=the_plan.signals,
        use_rotor_speed=the_plan.use_rotor_speed,
        time_ranges=s.time_ranges,
        min_command=s.min_command,
        valid=valid,
    )
    for info in log_info:
        if info["windows_dropped_contact"]:
            notes.append(
                f"{info['file']}: {info['windows_dropped_contact']} window(s) dropped: the measured specific force "
                f"exceeds what the rotors can give (a contact: an impact, a landing, the ground under rotors spinning up)"
            )
    return windows, log_info, validation_mask(windows.num, s.validation_every, notes)


def build_objective(
    the_plan: Plan, train: Windows, dt: float, num_logs: int, s: Settings
) -> tuple[Problem, WeightedResiduals]:
    """The residual model and the weighted residuals of the training windows, compiled once per problem
    structure and shapes (a second :func:`identify` of the same kind reuses them)."""
    start, names = the_plan.start, the_plan.names
    problem = Problem(
        width=columns(len(names), s),
        model=the_plan.model,
        names=tuple(names),
        dt=dt,
        preroll_steps=0 if the_plan.use_rotor_speed else int(round(s.preroll / dt)),
        signals=tuple(the_plan.signals),
        fixed_delay=the_plan.fixed_delay,
        symmetric_lag=(
            "tau_up" not in names and "tau_down" not in names and float(start.tau_up) == float(start.tau_down)
        ),
        fixed_nuisance=the_plan.fixed_nuisance,
        num_logs=num_logs,
        rotor_speed=the_plan.compare_rpm,
    )
    n = train.num
    train_j = windows_to_jax(padded(train, batch_size(n, s.batch)), start.mass.dtype)

    def linearise(th):
        res, jac = linearise_jit(problem, th, start, train_j)
        return _first(res, n), _first(jac, n)

    objective = WeightedResiduals(
        lambda th: _first(residuals_jit(problem, th, start, train_j), n), linearise, the_plan.signals, s.noise
    )
    return problem, objective


def columns(num_names: int, s: Settings) -> int:
    """Entries of the compiled parameter vector: the names rounded up to a multiple of 4, and at least the
    first pass's (:func:`identify`'s refits, one name fewer each, then share its compiled programs)."""
    return max(s.width, -(-num_names // 4) * 4)


def batch_size(num_windows: int, least: int = 0) -> int:
    """Windows per compiled batch: ``num_windows`` rounded up to within 12.5 % (so that fits of similar
    flights share a program), and at least ``least``."""
    step = 2 ** max(0, int(num_windows).bit_length() - 4)
    return max(-(-num_windows // step) * step, int(least))


def padded(windows: Windows, size: int) -> Windows:
    """``windows`` with its last window repeated up to ``size`` (the repeats' residuals are dropped)."""
    idx = np.arange(windows.num)
    return windows.take(np.concatenate([idx, np.full(size - windows.num, windows.num - 1)]))


def _first(res: dict, n: int) -> dict:
    """The first ``n`` windows of every signal, as numpy arrays."""
    return {k: np.asarray(v)[:n] for k, v in res.items()}


def batched_residuals(problem: Problem, theta, start: Params, windows: Windows, size: int) -> dict:
    """Residuals of every window, ``size`` windows per call (the last batch padded)."""
    parts = []
    for lo in range(0, windows.num, size):
        part = windows.take(np.arange(lo, min(lo + size, windows.num)))
        res = residuals_jit(problem, theta, start, windows_to_jax(padded(part, size), start.mass.dtype))
        parts.append(_first(res, part.num))
    return {k: np.concatenate([p[k] for p in parts]).astype(float) for k in parts[0]}


def _settings_of(the_plan: Plan, params: Params, dt: float, s: Settings, num_train: int, num_val: int) -> dict:
    """The report's ``settings``: the step, windows, signals and model structure the fit used."""
    model = the_plan.model
    return {
        "dt": dt,
        "window": s.window,
        "preroll": s.preroll,
        "signals": list(the_plan.signals),
        "windows_train": num_train,
        "windows_validation": num_val,
        "model": {
            "formulation": model.formulation,
            "integrator": str(model.integrator),
            "motor_lag": model.motor_lag,
            "drag": model.drag,
            "layout": model.layout.name,
            "aero_moments": model.aero_moments,
            "com_offset": model.com_offset,
            "gyroscopic": model.gyroscopic,
        },
        "command_unit": params.command_unit,
        "uses_measured_rotor_speed": the_plan.use_rotor_speed,
    }
