""":func:`identify`: the driver over the fits (:func:`~quadjax.sysid.identification.once.fit_once`: plan,
windows, equation-error start, Adam, Levenberg-Marquardt, noise re-weighting, covariance), the refits on the
physical bounds, the cross-checks, and the refit with the closed loop's inertia held.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Optional, Sequence

import jax
import optax

from quadjax.model import Model
from quadjax.params import (
    Params,
    validate_params,
)
from quadjax.sysid.identification.bounds import binding_inertia, binding_sign, runaway_inertia
from quadjax.sysid.identification.checks import (
    band_check,
    checked_inertia,
    closed_loop_check,
    held_yaw,
)
from quadjax.sysid.identification.once import Settings, columns, fit_once
from quadjax.sysid.identification.parameters import (
    DEFAULT_FIT,
    set_value,
)
from quadjax.sysid.identification.report import IdentificationReport
from quadjax.sysid.logs import FlightLog

__all__ = ["INERTIA_SOURCES", "identify"]

Array = jax.Array

#: Where :func:`identify`'s roll and pitch inertia comes from (its ``inertia`` argument, ``--inertia``).
INERTIA_SOURCES = ("checked", "fitted")


def identify(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    fit: Sequence[str] = DEFAULT_FIT,
    *,
    fix: Optional[Mapping[str, float]] = None,
    model: Optional[Model] = None,
    dt: Optional[float] = None,
    window: float = 0.1,
    preroll: float = 0.5,
    time_ranges: Optional[Sequence[tuple[float, float]]] = None,
    validation_every: int = 5,
    min_command: Optional[float] = None,
    noise: Optional[Mapping[str, float]] = None,
    optimizer: Optional[optax.GradientTransformation] = None,
    optax_steps: int = 20,
    max_iterations: int = 50,
    tol: float = 1e-9,
    poor_std: float = 0.1,
    poor_correlation: float = 0.99,
    per_log_nuisance: bool = True,
    inertia: str = "checked",
    closed_loop_delay: Optional[float] = None,
    progress: bool = True,
    width: int = 0,
    batch: int = 0,
) -> tuple[Params, IdentificationReport]:
    """Fit named parameters of ``params`` to flight logs.

    Args:
      logs: one :class:`~quadjax.sysid.logs.FlightLog` or several (same rotors and units).
      params: the starting point and every parameter not fitted (mass, arm
        length, layout-dependent values...). Its ``command_unit`` must match
        the logs' commands, or be rpm / rad_s for logs that hold measured
        rotor speeds (then those are the commands and the motor lag is off).
      fit: names from :data:`FITTABLE` (default :data:`DEFAULT_FIT`).
      fix: name -> value set before fitting (e.g. ``{"Izz": 2.2e-5}``); a
        fixed name is not fitted.
      model: the structure to simulate (default ``Model()``: quaternion, RK4,
        motor lag, drag; drag is switched off when the logs have no velocity
        or position, since it could not be seen).
      dt: simulation and comparison step (default: the first log's median
        sample interval).
      window: window length in seconds.
      preroll: motor pre-roll length in seconds.
      time_ranges: (start, stop) pairs in log time to use in every log, and/or
        (k, start, stop) triples for log k alone (0-based; a log with triples
        uses only those); default: all of every log.
      validation_every: every k-th window is held out for validation.
      min_command: windows with a lower mean command are dropped (ground).
      noise: signal -> noise level to use as a fixed weight instead of the
        residual-based estimate.
      optimizer: optax transformation for the first stage (default
        ``optax.adam(0.02)``); ``optax_steps`` steps of it (0 to skip).
      max_iterations: Levenberg–Marquardt iteration limit.
      tol: Levenberg–Marquardt stopping tolerance (relative cost change).
      poor_std: relative standard error above which a parameter is poorly identified.
      poor_correlation: correlation above which a parameter is poorly identified.
      per_log_nuisance: with several logs, fit the torque and accelerometer
        biases of each flight on their own (``torque_bias_x[2]``: the second
        log's), since trim, battery and deck placement change between flights;
        False fits one bias shared by every log.
      inertia: ``"checked"`` (default): a roll or pitch moment the fit does not identify, and that ends more
        than :data:`~quadjax.sysid.identification.checks.BAND_DISAGREES` times off the closed loop's estimate
        where that identifies it (logs with the attitude controller's set-point), is held at that estimate,
        the yaw pair at its start, and the rest refitted
        (:func:`~quadjax.sysid.identification.checks.checked_inertia`; the report says so, with the fit's own
        verdict in ``fixed[name]["fit_verdict"]``); ``"fitted"``: the fit's values, whatever they are.
      closed_loop_delay: seconds between the attitude controller's torque and the body's in that closed loop
        (default :data:`~quadjax.sysid.closed_loop.ACTUATION_DELAY`, 10 ms, measured on NanoBench's Crazyflie 2.1;
        a whole number of the firmware's 2-ms updates).
      progress: print a progress bar to stderr.
      width: entries of the compiled parameter vector, at least (0: the fitted coordinates rounded up to a
        multiple of 4). Fits of different names on the same logs and model share one compiled program when
        given a width that covers each (:func:`~quadjax.sysid.selection.select_terms` gives every try that of
        the widest); the result does not depend on it.
      batch: windows per compiled batch, at least (0: the training windows rounded up to within 12.5 %):
        fits of shorter flights of the same structure share the program of a longer one when given its batch
        (:func:`~quadjax.sysid.consistency.identify_each` gives every flight that of the longest); the
        result does not depend on it.

    Returns:
      ``(fitted params, report)``.

    Raises:
      ValueError: unknown names, bad values, incompatible logs or units.
      LogError: no usable window in the logs.

    The inertia stays physical: when a fit ends with principal moments that break the triangle
    inequality (one larger than the sum of the other two, which :func:`quadjax.params.validate_params`
    and so ``quadjax evaluate`` refuse), the constraint is binding, and the fit is repeated on it, from
    where it ended: the moment that breaks it (or, when that one is fixed, the less determined of the
    other two) is fixed at the boundary, and the report says so (``fixed[name]["why"]`` and a note). When a moment that breaks it is
    not identified at all (it ran off, or the fit diverged), no boundary value is a measurement: that moment
    is held at its starting value instead and the fit repeated from the start, and the report says why
    (:func:`runaway_inertia`). A rate damping or rotor inertia that ends below zero is fixed at 0 the
    same way (:func:`binding_sign`). The returned set is always one that
    :func:`quadjax.params.validate_params` accepts as far as these bounds go.
    """
    settings = Settings(
        model=model,
        dt=dt,
        window=window,
        preroll=preroll,
        time_ranges=time_ranges,
        validation_every=validation_every,
        min_command=min_command,
        noise=noise,
        optimizer=optimizer,
        optax_steps=optax_steps,
        max_iterations=max_iterations,
        tol=tol,
        poor_std=poor_std,
        poor_correlation=poor_correlation,
        per_log_nuisance=per_log_nuisance,
        progress=progress,
        width=width,
        batch=batch,
    )
    for name, value, what in (("width", width, "entries of the parameter vector"), ("batch", batch, "windows")):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} = {value!r}: expected a non-negative integer ({what})")
    if inertia not in INERTIA_SOURCES:
        raise ValueError(f"inertia = {inertia!r}: expected one of {INERTIA_SOURCES}")
    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    fix = dict(fix or {})
    fitted, report, settings = _fit_within_bounds(logs, params, fit, fix, settings)
    checks = dict(model=settings.model, dt=settings.dt, time_ranges=settings.time_ranges)
    band_check(logs, fitted, report, **checks)
    closed_loop_check(logs, fitted, report, delay=closed_loop_delay, **checks)
    hold = checked_inertia(fitted, report, fit, fix) if inertia == "checked" else {}
    hold.update(held_yaw(report, params, fit, fix, hold))
    if hold and not _physical_with(params, hold):
        report.identifiability.setdefault("notes", []).append(
            "the closed loop's roll and pitch inertia not held: with the starting "
            f"{', '.join(n for n in ('Ixx', 'Iyy', 'Izz') if n not in hold)} it breaks the triangle inequality"
        )
        hold = {}
    if hold:  # the fit ran off an inertia an independent cross-check determines: refit with it held there
        before = report
        rest = fit if fit is DEFAULT_FIT else tuple(n for n in fit if n not in hold)  # the default gives way to fix
        fitted, report, settings = _fit_within_bounds(
            logs, params, rest, {**fix, **{n: v for n, (v, _) in hold.items()}}, settings
        )
        for name, (_, why) in hold.items():
            free = before.params.get(name, before.fixed.get(name, {})).get("value")  # the free fit's value
            report.fixed[name].update(
                why=why, by_fit=True, fit_verdict=before.identifiability.get(name), output_error=free
            )
        # The cross-checks that determined the held values, not run again on the refit.
        report.equation_error.update({k: v for k, v in before.equation_error.items() if k.endswith("(band)")})
        report.closed_loop = before.closed_loop
        notes = report.identifiability.setdefault("notes", [])
        notes[:0] = [why for _, why in hold.values()] + _open_loop_cost(before, report)
        notes += [n for n in before.identifiability.get("notes", []) if _about_the_closed_loop(n, hold)]
    return fitted, report


def _physical_with(params: Params, hold: Mapping) -> bool:
    """Whether ``params`` with the held values is a set :func:`validate_params` accepts (the refit starts there)."""
    held = params
    for name, (value, _) in hold.items():
        held = set_value(held, name, value)
    try:
        validate_params(held)
    except ValueError:
        return False
    return True


def _open_loop_cost(free: IdentificationReport, held: IdentificationReport) -> list:
    """The note saying what holding the inertia costs the open-loop windows' body rates."""
    a, b = (r.fit.get("validation", {}).get("gyro", {}).get("rmse") for r in (free, held))
    if a is None or b is None:
        return []
    return [
        f"with the inertia held, the held-out windows' gyro RMSE is {b:.3g} rad/s against the free fit's {a:.3g}: "
        "open loop, the model lacks the attitude controller's hold on the rates; predict other flights with "
        "quadjax evaluate --closed-loop (the logs' set-point) rather than open loop"
    ]


def _about_the_closed_loop(note: str, held: Mapping) -> bool:
    """Whether ``note`` is one of the closed-loop check's, other than the fit-is-off note of a moment now held."""
    if any(note.startswith(f"{name}: the fit gives") for name in held):
        return False
    return note.startswith(("closed loop", "no closed-loop inertia")) or "closed-loop inertias" in note


def _fit_within_bounds(
    logs: list, params: Params, fit: Sequence[str], fix: dict, settings: Settings
) -> tuple[Params, IdentificationReport, Settings]:
    """:func:`fit_once`, repeated with each parameter that ends out of its physical bounds fixed on them (or, one
    that ran off, held at its start) until none does; the report says which were bound and why."""
    fix = dict(fix)
    bound: list[str] = []
    start = params
    earlier: dict = {}  # what the fit that freed a bound or held name found about it: its cross-check and notes
    ran_off: dict = {}  # names that ran off in a fit the next one started from where it ended: their verdicts
    for _ in range(6):  # each pass can bind one more parameter, and the last refits with it bound
        fitted, report = fit_once(logs, start, fit, fix, settings)
        settings = dataclasses.replace(settings, width=columns(len(report.correlation["names"]), settings))
        binding = binding_inertia(fitted, fit, fix, report) or binding_sign(fitted, fit, fix)
        held = None if binding is not None else runaway_inertia(fitted, params, fit, fix, report)
        if binding is None and held is None:
            break
        name, value, why = binding or held
        earlier[name] = (
            report.identifiability.get(name),
            report.equation_error.get(name),
            [n for n in report.identifiability.get("notes", []) if n.startswith(f"{name}: ")],
        )
        fix[name] = value
        if held is None:  # the refit starts where this fit ended, run-off values too: remember which ran off
            ran_off.update(_ran_off(report, exclude=name))
        # The refit starts where the fit ended, on the boundary; after a run-off, from the start again.
        start = set_value(fitted if held is None else params, name, value)
        fit = tuple(n for n in fit if n not in fix)  # DEFAULT_FIT gave way to fix by identity; now explicitly
        bound.append(why)
    for why in bound:
        name = why.split(" ", 1)[0]
        if name in report.fixed:
            report.fixed[name].update(why=why, by_fit=True)  # held or bound by the fit, not by the request
    carried = []
    for name, (verdict, cross_check, notes) in earlier.items():  # the final report still says why a name was held
        if verdict is not None and name not in report.identifiability:
            report.identifiability[name] = verdict
        if cross_check is not None and name not in report.equation_error:
            report.equation_error[name] = cross_check
        carried += [n for n in notes if n not in report.identifiability.get("notes", [])]
    report.identifiability["notes"] = [*bound, *carried, *report.identifiability.get("notes", [])]
    for name, verdict in ran_off.items():  # a refit from a run-off value sees it as its start, not as a run-off
        if name in report.params and not str(report.identifiability.get(name, "")).startswith("not identified"):
            report.identifiability[name] = f"{verdict} (in the fit before the refit on the bound, which started there)"
    return fitted, report, settings


def _ran_off(report: IdentificationReport, exclude: str) -> dict:
    """The fitted names whose verdict says they ran off (moved by orders of magnitude from the start)."""
    return {
        n: v
        for n, v in report.identifiability.items()
        if n in report.params and n != exclude and str(v).startswith("not identified by these data: moved by")
    }
