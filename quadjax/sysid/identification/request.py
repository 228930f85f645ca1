"""The request checked against the logs: the fitted coordinates, the compared signals, the model structure
and the notes the report carries.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Optional, Sequence

import jax
import jax.numpy as jnp

from quadjax.dynamics import MAX_DELAY
from quadjax.model import Model
from quadjax.params import (
    Params,
    has_aero_moments,
    has_com_offset,
    validate_params,
)
from quadjax.sysid.identification.parameters import (
    AERO,
    ANGLES,
    COM,
    DEFAULT_FIT,
    DELAY,
    FITTABLE,
    FIXABLE_ONLY,
    NUISANCE,
    RATIO,
    SIGNALS,
    expand_names,
    get_value,
    motor_index,
    nuisance_of,
    set_value,
    unit_of,
)
from quadjax.sysid.identification.starts import starts_from_angles
from quadjax.sysid.identification.windows import check_distinct
from quadjax.sysid.logs import FlightLog, LogError, euler_estimate

__all__ = [
    "Plan",
    "plan",
]

Array = jax.Array


@dataclasses.dataclass
class Plan:
    """What :func:`identify` fits, compares and simulates: the request checked against the logs (:func:`plan`).

    Attributes:
      model: the structure simulated (drag off without velocity; aerodynamic moments, the
        centre-of-mass offset on when fitted; no motor lag when measured rotor speeds are the commands).
      start: the starting parameters, with the fixed values set.
      names: the fitted coordinates in order (per-flight nuisances expanded to ``NAME[K]``, ``C_M/Izz``
        in place of C_M when both C_M and Izz are asked for).
      signals: the measured signals compared (``rotor_speed`` included with ``rpm_gain``/``rpm_offset``).
      fixed: name -> ``{"value", "unit", "why"}`` for every parameter of the model that is not fitted.
      fixed_delay: a delay fixed by the user (s), else None.
      fixed_nuisance: ``(name, value)`` of the nuisances fixed by the user.
      use_rotor_speed: the measured rotor speeds are the commands.
      compare_rpm: the measured rotor speeds are compared with the motor model (the PWM drives it).
      cm_and_izz: both C_M and Izz were asked for (their ratio is fitted).
      verdicts: verdicts settled before any fit (C_M beside Izz).
      notes: what was decided and why, in order.
    """

    model: Model
    start: Params
    names: list
    signals: list
    fixed: dict
    fixed_delay: Optional[float]
    fixed_nuisance: tuple
    use_rotor_speed: bool
    compare_rpm: bool
    cm_and_izz: bool
    verdicts: dict
    notes: list


def plan(
    logs: Sequence[FlightLog],
    params: Params,
    fit: Sequence[str] = DEFAULT_FIT,
    *,
    fix: Optional[Mapping[str, float]] = None,
    model: Optional[Model] = None,
    per_log_nuisance: bool = True,
) -> Plan:
    """Check a request (``fit``, ``fix``, ``model``) against the logs and decide what :func:`identify` does.

    Every contradiction is a ValueError naming the flag and the way out (a parameter both fitted and
    fixed, a drag coefficient without velocity in the logs, per-motor scales with a thrust polynomial...);
    every decision the user did not ask for explicitly is a note (drag switched off without velocity,
    C_M/Izz fitted in place of both, biases per flight). See :func:`identify` for the arguments.
    """
    logs = list(logs)
    model = _checked_inputs(logs, params, model)
    notes: list[str] = []
    use_rotor_speed, model = _command_source(logs, params, model, notes)
    signals, have = _compared_signals(logs, notes)
    sees_velocity = any(s in signals for s in ("pos", "vel"))
    # A velocity moment needs a start velocity: measured, or dead-reckoned from the IMU (logs.dead_reckoning).
    starts_with_velocity = sees_velocity or all(log.vel_estimate is not None for log in logs)
    if model.drag and not sees_velocity:
        model = model.replace(drag=False)
        notes.append("drag not modelled: the logs have no velocity or pose, so it cannot be seen")
    fix = dict(fix or {})
    start, fixed, fixed_delay = _apply_fix(params, fix)
    fit, model = _fitted_names(
        fit,
        fix,
        start,
        model,
        logs,
        signals,
        have,
        notes,
        use_rotor_speed=use_rotor_speed,
        sees_velocity=sees_velocity,
        starts_with_velocity=starts_with_velocity,
        per_log_nuisance=per_log_nuisance,
    )
    compare_rpm = _compares_rotor_speed(fit, fix, params, logs, signals, notes, use_rotor_speed)
    if not fit:
        raise ValueError("fit: nothing left to fit")
    names, both, identifiability = _coordinates(fit, start, params.command_unit, notes)
    if not use_rotor_speed and model.motor_lag and not any(x in names for x in ("tau", "tau_up", "tau_down")):
        notes.append("the motor time constant is held fixed; inertia estimates depend on it strongly")
    _not_fitted(fixed, names, start, model, params.command_unit)
    return Plan(
        model=model,
        start=start,
        names=names,
        signals=signals,
        fixed=fixed,
        fixed_delay=fixed_delay,
        fixed_nuisance=tuple((k, float(v)) for k, v in fix.items() if k in NUISANCE),
        use_rotor_speed=use_rotor_speed,
        compare_rpm=compare_rpm,
        cm_and_izz=both,
        verdicts=identifiability,
        notes=notes,
    )


def _checked_inputs(logs: list, params: Params, model: Optional[Model]) -> Model:
    """The logs (at least one, no two the same, each with the model's rotors) and the parameters (one
    physical vehicle) checked; the model (``Model()`` by default)."""
    if not logs:
        raise ValueError("identify: no logs given")
    check_distinct(logs)
    validate_params(params)
    if jnp.ndim(params.mass) != 0:
        raise ValueError("identify: params must describe one vehicle (no batch axis)")
    model = Model() if model is None else model
    n = model.num_rotors
    for log in logs:
        if log.num_rotors != n:
            raise ValueError(f"{log.source}: {log.num_rotors} rotor commands, but the model's layout has {n} rotors")
    return model


def _command_source(logs: list, params: Params, model: Model, notes: list) -> tuple[bool, Model]:
    """Whether the measured rotor speeds are the commands (parameters in rpm or rad/s for PWM logs), and the
    model (no motor lag then)."""
    units = {log.command_unit for log in logs}
    if params.command_unit in units and len(units) == 1:
        return False, model
    if params.command_unit in ("rpm", "rad_s") and all(log.rotor_speed is not None for log in logs):
        notes.append(f"commands are the measured rotor speeds (in {params.command_unit}); motor lag not modelled")
        return True, model.replace(motor_lag=False)
    raise ValueError(
        f"identify: params.command_unit = {params.command_unit!r} but the logs' commands are in {sorted(units)}"
        + ("" if params.command_unit == "pwm" else " and not every log has measured rotor speeds")
        + "; start from parameters in the logs' unit (e.g. quadjax.params.pwm_params(preset))"
    )


def _compared_signals(logs: list, notes: list) -> tuple[list, list]:
    """The signals every log has that the windows can be compared on (Euler angles only without a
    quaternion; pose, velocity and world acceleration only with an attitude to start from), and the
    signals each log has."""
    have = [set(log.signals) for log in logs]
    signals = [s for s in SIGNALS if all(s in h for h in have)]
    if "quat" in signals:
        signals = [s for s in signals if s not in ANGLES]
    else:
        for log in logs:
            if starts_from_angles(log):
                how = euler_estimate(log)[1]
                notes.append(
                    f"{log.source}: no quaternion: windows start from the logged angles ("
                    + ", ".join(f"{k} {v}" for k, v in how.items())
                    + "), body rates from their slopes"
                    + ("" if log.gyro is None else " (gyro: measured)")
                )
        if not all(l.quat is not None or starts_from_angles(l) for l in logs):
            for s in ("pos", "vel", "acc_world", *ANGLES):
                if s in signals:
                    signals.remove(s)
                    notes.append(f"{s} not compared: the logs have no attitude to start the windows from")
    if not ({"gyro", "accel"} & set(signals)) and not signals:
        raise LogError(
            f"{', '.join(l.source for l in logs)}: missing required signals: need gyro, accelerometer "
            f"or pose to compare with (found {sorted(set().union(*have))})"
        )
    return signals, have


def _apply_fix(params: Params, fix: dict) -> tuple[Params, dict, Optional[float]]:
    """The starting parameters with the fixed values set, the fixed table, and the fixed delay (or None)."""
    start = params
    fixed: dict[str, dict] = {}
    fixed_delay = None
    for name, value in fix.items():
        if name == DELAY:
            if not 0.0 <= float(value) <= MAX_DELAY:
                raise ValueError(f"fix: delay = {value} s, expected a value in [0, {MAX_DELAY}]")
            fixed_delay = float(value)
            fixed[name] = {"value": fixed_delay, "unit": "s", "why": "fixed by the user"}
            continue
        if name not in FITTABLE and name not in FIXABLE_ONLY and name not in NUISANCE:
            raise ValueError(
                f"fix: unknown parameter {name!r}; expected one of {sorted(FITTABLE) + sorted(FIXABLE_ONLY)}"
            )
        if name in NUISANCE:
            fixed[name] = {"value": float(value), "unit": NUISANCE[name][2], "why": "fixed by the user"}
            continue
        start = set_value(start, name, float(value))
        fixed[name] = {"value": float(value), "unit": unit_of(name, params.command_unit), "why": "fixed by the user"}
    validate_params(start)
    return start, fixed, fixed_delay


def _fitted_names(
    fit: Sequence[str],
    fix: dict,
    start: Params,
    model: Model,
    logs: list,
    signals: list,
    have: list,
    notes: list,
    *,
    use_rotor_speed: bool,
    sees_velocity: bool,
    starts_with_velocity: bool,
    per_log_nuisance: bool,
) -> tuple[list, Model]:
    """The names to fit (groups expanded, the fixed ones out, nuisances per flight), each checked against the
    logs and the model, and the model with the structure they need switched on."""
    n = model.num_rotors
    if fit is not DEFAULT_FIT:  # the default set gives way to --fix; an explicit fit and fix must not overlap
        both_ways = [f for f in expand_names(fit, n) if f in fix]
        if both_ways:
            raise ValueError(
                f"fit and fix both name {', '.join(both_ways)}: a parameter is either fitted or held fixed; "
                f"drop it from one of them"
            )
    fit = [f for f in expand_names(fit, n) if f not in fix]
    if any(motor_index(f) is not None for f in fit):
        poly = [f for f in ("thrust_const", "thrust_lin") if f in fit or float(get_value(start, f)) != 0.0]
        if poly:
            raise ValueError(
                f"fit: motor_scale needs the pure quadratic thrust law (F = C_F u^2), but {poly} "
                f"{'is' if len(poly) == 1 else 'are'} fitted or non-zero; fit one or the other"
            )
    if any(f in AERO for f in fit) or has_aero_moments(start):
        model = model.replace(aero_moments=True)
    if any(f in COM for f in fit) or has_com_offset(start):
        model = model.replace(com_offset=True)
    if "rotor_inertia" in fit or float(start.rotor_inertia) != 0.0:
        model = model.replace(gyroscopic=True)
    if any(f.startswith("velocity_moment") for f in fit) and not starts_with_velocity:
        raise ValueError(
            "fit: velocity_moment_* needs velocity or pose in the logs (the moment is linear in the "
            "body-frame velocity, which an IMU-only log does not give), or a velocity dead-reckoned from "
            "the IMU (quadjax.sysid.logs.dead_reckoning, identify --dead-reckoning)"
        )
    if per_log_nuisance and len(logs) > 1:
        fit = [g for f in fit for g in ([f"{f}[{k + 1}]" for k in range(len(logs))] if nuisance_of(f) else [f])]
        if any(nuisance_of(f) for f in fit):
            notes.append(f"biases are fitted per flight: NAME[K] belongs to log K of {len(logs)} (per_log_nuisance)")
    if use_rotor_speed:
        for name in ("tau", "tau_up", "tau_down"):
            if name in fit:
                fit.remove(name)
                notes.append(f"{name} not fitted: the commands are measured rotor speeds")
    elif not model.motor_lag:
        for name in ("tau", "tau_up", "tau_down"):
            if name in fit:
                raise ValueError(f"fit: {name!r} needs Model(motor_lag=True)")
    if "tau" in fit and ("tau_up" in fit or "tau_down" in fit):
        raise ValueError("fit: give 'tau' (one time constant) or 'tau_up'/'tau_down', not both")
    for name in ("drag_x", "drag_y", "drag_z"):
        if name in fit and not sees_velocity:
            raise ValueError(f"fit: {name!r} needs velocity or pose in the logs (found {sorted(set().union(*have))})")
        if name in fit and not model.drag:
            raise ValueError(f"fit: {name!r} needs Model(drag=True or 'diagonal')")
    for name in fit:
        if name.startswith("acc_bias") and "accel" not in signals:
            raise ValueError(f"fit: {name!r} needs an accelerometer in the logs")
        if name.startswith("torque_bias") and not ({"gyro", "quat", *ANGLES} & set(signals)):
            raise ValueError(f"fit: {name!r} needs gyro or attitude in the logs")
    return fit, model


def _compares_rotor_speed(
    fit: list, fix: dict, params: Params, logs: list, signals: list, notes: list, use_rotor_speed: bool
) -> bool:
    """Whether the measured rotor speeds are compared with the motor model (``rpm_gain``/``rpm_offset`` fitted
    or fixed); then ``rotor_speed`` joins the compared signals."""
    compare_rpm = any(nuisance_of(f) and nuisance_of(f)[0] == "rpm_map" for f in [*fit, *fix])
    if compare_rpm:
        if params.command_unit != "pwm" or use_rotor_speed:
            raise ValueError(
                f"fit: rpm_gain / rpm_offset compare measured rotor speeds with the motor model driven by PWM; "
                f"the parameters are in {params.command_unit} (start from quadjax.params.pwm_params(...))"
            )
        missing = [l.source for l in logs if l.rotor_speed is None]
        if missing:
            raise ValueError(f"fit: rpm_gain / rpm_offset need measured rotor speeds (rpm.m1..), not in {missing}")
        signals.append("rotor_speed")
        notes.append(
            "measured rotor speeds compared with the motor model (rpm = rpm_gain * rotor + rpm_offset); the PWM "
            "commands drive the simulation, so rotor-speed noise does not"
        )
    return compare_rpm


def _coordinates(fit: list, start: Params, command_unit: str, notes: list) -> tuple[list, bool, dict]:
    """The fitted coordinates: C_M/Izz in place of C_M when both C_M and Izz are asked for (and the verdict
    that says so), with the notes on what the yaw terms are identified through."""
    identifiability: dict[str, Any] = {}
    names = list(fit)
    both = "C_M" in names and "Izz" in names
    if both:
        # Izz before the ratio, so that C_M = ratio * (fitted Izz) in to_params.
        names = [x for x in names if x != "C_M"]
        names.insert(names.index("Izz") + 1, RATIO)
        identifiability["C_M"] = (
            "not identifiable separately from Izz: rigid-body motion sees the yaw torque only through C_M/Izz, "
            "which is reported instead; fix Izz (or C_M) to report the other"
        )
        notes.append(
            "C_M and Izz were both requested: fitted C_M/Izz, and Izz only through the gyroscopic coupling "
            "of roll and pitch ((Izz - Iyy) q r, (Ixx - Izz) p r); fix one of them to report both"
        )
    for name in ("C_M", "Izz"):
        if name in names and not both:
            other = "Izz" if name == "C_M" else "C_M"
            notes.append(
                f"{name} identified through C_M/Izz, given {other} = {float(get_value(start, other)):.6g} "
                f"{unit_of(other, command_unit)}"
            )
    return names, both, identifiability


def _not_fitted(fixed: dict, names: list, start: Params, model: Model, command_unit: str) -> None:
    """Every parameter of the model that is neither fitted nor fixed by the user, into the fixed table with
    its value: the inputs (mass, arm length, gravity), then the fittable ones left at their start."""
    for name in sorted(FIXABLE_ONLY):
        if name not in fixed:
            fixed[name] = {
                "value": float(get_value(start, name)),
                "unit": unit_of(name, command_unit),
                "why": "input (not fitted)",
            }
    for name in FITTABLE:
        if (
            name not in names
            and name not in fixed
            and not (name in ("tau_up", "tau_down") and "tau" in names)
            and not (name == "tau" and ("tau_up" in names or "tau_down" in names))
        ):
            if name.startswith("drag") and not model.drag:
                continue
            if name in AERO and not model.aero_moments:
                continue
            if name in COM and not model.com_offset:
                continue
            if name == "rotor_inertia" and not model.gyroscopic:
                continue
            if name.startswith("tau") and not model.motor_lag:
                continue
            fixed[name] = {
                "value": float(get_value(start, name)),
                "unit": unit_of(name, command_unit),
                "why": "not fitted (starting value)",
            }
