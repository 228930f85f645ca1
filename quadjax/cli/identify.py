"""``quadjax identify``: fit C_F, C_M, the inertia, the motor lag... to flight logs by multiple shooting."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Optional

from quadjax.cli.arguments import add_outputs, count, in_range, pairs, positive, time_ranges
from quadjax.cli.plots import plot_identification
from quadjax.cli.reading import (
    add_battery,
    add_command_unit,
    add_dead_reckoning,
    add_logs,
    add_map,
    add_mass,
    add_motor_unit,
    add_time,
    dead_reckon,
)

__all__ = ["DESCRIPTION", "HELP", "add_arguments", "hover_command_of", "run", "thrust_law"]

HELP = "fit C_F, C_M, inertia, motor lag... to flight logs (Crazyflie micro-SD, CSV or NPZ)"


DESCRIPTION = None  # set in add_arguments: it names the fittable parameters


def add_arguments(ide: argparse.ArgumentParser) -> None:
    from quadjax.layouts import LAYOUTS
    from quadjax.params import PRESETS
    from quadjax.sysid.identification import FITTABLE, GROUPS, NUISANCE

    ide.description = (
        "Identify physical parameters from flight logs by multiple shooting through the simulator. "
        f"Fittable: {', '.join(sorted(FITTABLE))}, motor_scale (per-rotor thrust scales, mean 1); "
        f"nuisance: {', '.join(sorted(NUISANCE))} (groups {', '.join(sorted(GROUPS))})."
    )
    add_logs(ide)
    add_mass(ide, "vehicle mass in kg (an input, not fitted)")
    ide.add_argument(
        "--preset",
        default="crazyflie21",
        metavar="P",
        help=f"starting values and fixed parameters: a preset ({', '.join(sorted(PRESETS))}) or a JSON from "
        "quadjax identify --json, e.g. to fit yaw terms on a yaw flight with the rest from another "
        "(its fitted delay is held unless fitted; default: %(default)s)",
    )
    ide.add_argument("--layout", default="x", choices=sorted(LAYOUTS), help="rotor layout (default: %(default)s)")
    ide.add_argument("--arm-length", type=positive(float), help="centre to rotor axis in m (default: the preset's)")
    add_motor_unit(ide, "unit of the motor.m* commands in the files (default: %(default)s, as the Crazyflie logs them)")
    add_command_unit(
        ide,
        "unit to identify in (default: --motor-unit); rpm or rad_s with PWM logs uses the "
        "measured rotor speeds (rpm.m*) as the commands",
    )
    _add_model_flags(ide)
    _add_data_flags(ide)
    _add_fit_flags(ide)


def _add_model_flags(ide: argparse.ArgumentParser) -> None:
    """What to fit and how the thrust follows the command."""
    from quadjax.sysid.identification import DEFAULT_FIT

    ide.add_argument("--fit", default=",".join(DEFAULT_FIT), help="comma-separated names to fit (default: %(default)s)")
    ide.add_argument(
        "--fix", action="append", default=[], metavar="NAME=VALUE", help="hold a parameter at a value (repeatable)"
    )
    ide.add_argument(
        "--thrust-law",
        default="auto",
        choices=("auto", "quadratic", "linear"),
        help="how rotor thrust follows a PWM-unit command: quadratic (F = C_F u^2, a raw PWM), linear (F = "
        "thrust_lin u, a battery-compensated thrust command such as firmware motor.m*: starts at the logs' "
        "hover command and fits thrust_lin in place of C_F); auto: linear where every log's format says "
        "its commands are thrusts (NanoBench), else quadratic (default: %(default)s)",
    )


def _add_data_flags(ide: argparse.ArgumentParser) -> None:
    """The windows, the time ranges and the CSV columns and units."""
    ide.add_argument(
        "--window", type=positive(float), default=0.1, help="multiple-shooting window in s (default: %(default)s)"
    )
    ide.add_argument(
        "--preroll",
        type=in_range(0.0, 10.0, hi_open=False),
        default=0.5,
        help="motor-model pre-roll before each window in s (default: %(default)s)",
    )
    ide.add_argument(
        "--dt", type=positive(float), help="simulation step in s (default: the log's median sample interval)"
    )
    add_time(
        ide,
        "use only this range of log time in s, of every log or of log K (1-based) (repeatable; default: the whole log)",
    )
    add_map(ide, "read a signal from a differently named column/variable, e.g. gyro.x=gyro_x (repeatable)")
    profile_note = "; a file whose columns match a known profile (NanoBench, cflib names) sets its own"
    ide.add_argument("--time-unit", choices=("s", "ms", "us"), help=f"CSV time unit (default: s{profile_note})")
    ide.add_argument("--gyro-unit", choices=("rad_s", "deg_s"), help=f"CSV gyro unit (default: rad_s{profile_note})")
    ide.add_argument("--acc-unit", choices=("m_s2", "g"), help=f"CSV accelerometer unit (default: m_s2{profile_note})")
    ide.add_argument(
        "--quat-order", choices=("wxyz", "xyzw"), help=f"CSV quaternion order (default: wxyz{profile_note})"
    )


def _add_fit_flags(ide: argparse.ArgumentParser) -> None:
    """The optimiser, the per-log and dead-reckoning options, the battery, and the outputs."""
    ide.add_argument(
        "--validation-every",
        type=positive(int),
        default=5,
        help="hold out every k-th window for validation (default: %(default)s)",
    )
    ide.add_argument(
        "--optax-steps", type=count, default=20, help="Adam steps before Levenberg-Marquardt (default: %(default)s)"
    )
    ide.add_argument(
        "--max-iterations",
        type=positive(int),
        default=50,
        help="Levenberg-Marquardt iterations (default: %(default)s)",
    )
    ide.add_argument(
        "--select",
        metavar="TERMS",
        help="comma-separated terms to try beyond --fit (names or groups: velocity_moment, rate_damping, delay, "
        "com, ...): each is kept only if it lowers the held-out windows' error by 2 %% or more, chosen "
        "greedily; the report says what was tried and kept (one fit per try)",
    )
    ide.add_argument(
        "--select-on",
        nargs="+",
        type=Path,
        metavar="LOG",
        help="with --select: judge each try by the body-rate error on these other flights (read as the fitted "
        "ones) instead of the held-out windows: what a set that is to predict other flights should be judged on",
    )
    ide.add_argument(
        "--select-horizon",
        type=positive(float),
        default=0.2,
        help="with --select-on: the prediction horizon in s (default: %(default)s)",
    )
    ide.add_argument(
        "--select-observer",
        type=in_range(0.0, 10.0),
        default=0.0,
        help="with --select-on: evaluate's disturbance observer in s, 0 for none (default: %(default)s)",
    )
    ide.add_argument(
        "--inertia",
        choices=("checked", "fitted"),
        default="checked",
        help="checked: a roll or pitch inertia the fit does not identify and that ends 1.5x or more off the "
        "closed loop's (logs with the attitude set-point) is held there, the yaw pair at its start, and the rest "
        "refitted; fitted: the fit's, whatever it is (default: %(default)s)",
    )
    ide.add_argument(
        "--closed-loop-delay",
        type=_delay,
        default=None,
        metavar="S",
        help="seconds between the attitude controller's torque and the body's in the closed loop (the motors' "
        "response; a whole number of the firmware's 2-ms updates; default 0.01, measured on NanoBench's "
        "Crazyflie 2.1)",
    )
    ide.add_argument(
        "--each",
        action="store_true",
        help="also fit every log alone and print the spread across logs (the honest uncertainty)",
    )
    ide.add_argument(
        "--shared-nuisance",
        action="store_true",
        help="one torque/accelerometer bias for all logs (default: each flight its own, NAME[K] for log K)",
    )
    add_dead_reckoning(
        ide,
        "(the log must start at rest, motors off); makes velocity_moment fittable from IMU-only logs",
    )
    add_battery(ide, " (C_F and C_M are then per command at 4.2 V; the JSON records it; implies a quadratic law)")
    add_outputs(
        ide,
        json="write the report to this JSON file",
        plot="save measured-vs-simulated traces of held-out windows to this image",
    )
    ide.add_argument("--quiet", action="store_true", help="no progress bar")


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # identification is done in float64
    from quadjax.sysid import identification as ident
    from quadjax.sysid.logs import LogError, describe_variables

    fix = pairs(parser, args.fix, "--fix", number=True)
    mapping = pairs(parser, args.map, "--map", number=False)
    ranges = time_ranges(parser, args.time, len(args.logs))
    fit = [f.strip() for f in args.fit.split(",") if f.strip()]
    if fit == list(ident.DEFAULT_FIT):
        fit = ident.DEFAULT_FIT  # the default set gives way to --fix; an explicit --fit must not overlap it
    try:
        logs = _read_logs(args, mapping)
        start_set = _start_set(args)
        drag = None
        if args.dead_reckoning:
            logs, drag = dead_reckon(logs, start_set.imu_drag, ranges)
        start, fit = _start_and_fit(args, logs, start_set, fit, fix)
        kw = _settings(args, fix, ranges)
        consistency = None
        if args.select and args.each:
            raise ValueError("--select and --each: select the terms first, then run --each with --fit of the kept ones")
        if args.select_on and not args.select:
            raise ValueError("--select-on judges the terms of --select; give the terms to try with --select")
        if args.select:
            from quadjax.sysid.selection import select_terms

            candidates = [c.strip() for c in args.select.split(",") if c.strip()]
            judge = None
            if args.select_on:
                if args.dead_reckoning:
                    raise ValueError("--select-on with --dead-reckoning: judge on logs with attitude and velocity")
                judge = _read_logs(argparse.Namespace(**{**vars(args), "logs": args.select_on}), mapping)
            fitted, report = select_terms(
                logs,
                start,
                fit,
                candidates,
                judge=judge,
                horizon=args.select_horizon,
                observer=args.select_observer,
                **kw,
            )
        elif args.each and len(logs) > 1:
            from quadjax.sysid.consistency import identify_each

            fitted, consistency = identify_each(logs, start, fit, **kw)
            report = consistency.joint
        else:
            fitted, report = ident.identify(logs, start, fit, **kw)
    except (LogError, ValueError) as e:
        print(f"quadjax identify: error: {e}", file=sys.stderr)
        return 2
    total = sum(l.duration for l in logs)
    for log in logs:
        print(f"signals: {describe_variables(log)}")
    if start_set.source != f"preset {args.preset}":
        held = f"; its delay {fix[ident.DELAY]:.4g} s held" if start_set.delay and ident.DELAY in fix else ""
        print(f"start: every parameter from {start_set.source}{held}")
    print(
        f"quadjax identify: {len(logs)} log(s), {total:.1f} s, signals {report.settings['signals']}, "
        f"{report.settings['windows_train']} training + {report.settings['windows_validation']} held-out windows "
        f"of {args.window} s; {report.optimizer['wall_time_s']:.1f} s"
    )
    print(report.summary())
    if consistency is not None:
        print(consistency.summary())
    if args.json:
        _write_json(args, report, consistency, drag)
    if args.plot:
        plot_identification(args.plot, report)
        print(f"wrote {args.plot}")
    return 0


def _read_logs(args: argparse.Namespace, mapping: dict) -> list:
    """The logs, in their units and column names, scaled by the battery voltage with ``--battery``."""
    from quadjax.sysid.battery import battery_scaled
    from quadjax.sysid.logs import load_log

    logs = []
    for path in args.logs:
        kw = dict(command_unit=args.motor_unit, mapping=mapping or None)
        if path.suffix.lower() == ".csv":
            kw.update(
                time_unit=args.time_unit, gyro_unit=args.gyro_unit, acc_unit=args.acc_unit, quat_order=args.quat_order
            )
        logs.append(load_log(path, **kw))
    return [battery_scaled(log) for log in logs] if args.battery else logs


def _start_set(args: argparse.Namespace) -> Any:
    from quadjax.sysid.param_sets import load_param_set

    unit = args.command_unit or args.motor_unit
    return load_param_set(args.preset, mass=args.mass, command_unit=unit, flag="--preset")


def _start_and_fit(args: argparse.Namespace, logs: list, start_set: Any, fit: Any, fix: dict) -> tuple:
    """The start parameters (arm length, thrust law) and the names to fit with that law; the start set's delay
    goes into ``fix`` unless fitted (the command path's delay travels with the vehicle)."""
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.sysid import identification as ident

    start = start_set.params
    if args.arm_length:
        start = start.replace(arm_length=jnp.asarray(args.arm_length, jnp.float64))
    law = thrust_law("quadratic" if args.battery and args.thrust_law == "auto" else args.thrust_law, logs, start)
    if law == "linear":
        hover = hover_command_of(logs)
        start = qj.params.linear_thrust(start, hover)
        if fit is ident.DEFAULT_FIT:  # a new tuple loses the default's giving way to --fix: do it here
            fit = tuple(n for n in fit if n not in fix)
        fit = tuple(ident.THRUST_LIN if n == "C_F" else n for n in fit)
        print(f"thrust law: linear in the command (hover at {hover:.0f} from the logs), thrust_lin fitted for C_F")
    elif start.command_unit == "pwm":
        print(f"thrust law: {quadratic_law_reason(args)}")
    if start_set.delay and ident.DELAY not in fit and ident.DELAY not in fix:
        fix[ident.DELAY] = start_set.delay
    return start, fit


def _settings(args: argparse.Namespace, fix: dict, ranges: list) -> dict:
    """identify()'s keyword arguments from the flags."""
    import quadjax as qj

    return dict(
        fix=fix,
        model=qj.Model(layout=args.layout),
        dt=args.dt,
        window=args.window,
        preroll=args.preroll,
        time_ranges=ranges or None,
        validation_every=args.validation_every,
        optax_steps=args.optax_steps,
        max_iterations=args.max_iterations,
        per_log_nuisance=not args.shared_nuisance,
        inertia=args.inertia,
        closed_loop_delay=args.closed_loop_delay,
        progress=not args.quiet,
    )


def _write_json(args: argparse.Namespace, report: Any, consistency: Any, drag: Optional[dict]) -> None:
    """The report's JSON, with what evaluate reads back: the accelerometer's drag calibration of
    ``--dead-reckoning`` and the battery reference of ``--battery`` (evaluate then asks for --battery)."""
    import json

    from quadjax.sysid.battery import BATTERY_REFERENCE

    args.json.parent.mkdir(parents=True, exist_ok=True)
    data = report.to_dict()
    if consistency is not None:
        data["consistency"] = consistency.to_dict()
    if drag is not None:
        data["dead_reckoning"] = {"drag": drag}
    if args.battery:
        data["battery"] = {"reference_v": BATTERY_REFERENCE, "commands": "PWM x vbat / reference_v"}
    args.json.write_text(json.dumps(data, indent=2))
    print(f"wrote {args.json}")


def thrust_law(choice: str, logs: list, start: Any) -> str:
    """``quadratic`` or ``linear``: the choice, or for ``auto`` what every log's format says its commands are."""
    if start.command_unit != "pwm":
        if choice == "linear":
            raise ValueError(f"--thrust-law linear: the commands are in {start.command_unit}, a rotor speed")
        return "quadratic"
    if choice != "auto":
        return choice
    laws = {log.meta.get("command_law", "quadratic") for log in logs}
    return "linear" if laws == {"linear"} else "quadratic"


def quadratic_law_reason(args: argparse.Namespace) -> str:
    """What ``identify`` prints when the PWM commands are read with the quadratic law: why, and what it does to the
    inertia (at hover the quadratic law's torque per command difference is twice the linear law's, ``2F/u``
    against ``F/u``, so every inertia comes out twice as large as under ``--thrust-law linear``)."""
    if args.battery:
        why = "--battery: the commands times the battery voltage"
    elif args.thrust_law == "quadratic":
        why = "--thrust-law quadratic"
    else:
        why = "--thrust-law auto, from the logs' format: NanoBench's CSVs alone are read as linear"
    return (
        f"quadratic in the command, F = C_F u^2 ({why}); at hover its torque per command difference is twice the "
        "linear law's, and so is every inertia fitted with it: where the commands are the firmware's "
        "battery-compensated motor.m* (a recent Crazyflie firmware), --thrust-law linear reads them as NanoBench's "
        "are (docs/nanobench.md, the thrust law)"
    )


def hover_command_of(logs: list) -> float:
    """The median mean rotor command over the logs' flying samples (mean command above half its 95th percentile)."""
    import numpy as np

    mean = np.concatenate([log.commands.mean(axis=1) for log in logs])
    flying = mean[mean > 0.5 * np.percentile(mean, 95)]
    return float(np.median(flying))


def _delay(text: str) -> float:
    """``--closed-loop-delay``: seconds in [0, 0.1), a whole number of the firmware's 2-ms controller updates."""
    v = in_range(0.0, 0.1)(text)
    if abs(v / 0.002 - round(v / 0.002)) > 1e-6:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of the firmware's 2-ms updates (0.002 s)")
    return v
