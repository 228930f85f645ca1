"""``quadjax diagnose``: find a damaged propeller or a moved centre of mass from the hover trim against
reference flights."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadjax.cli.arguments import add_outputs, pairs, positive, write_outputs
from quadjax.cli.plots import plot_diagnosis
from quadjax.cli.reading import add_battery, add_map, add_mass, add_motor_unit

__all__ = ["DESCRIPTION", "HELP", "add_arguments", "run"]

HELP = "find a damaged propeller or a moved centre of mass: hover trim against reference flights"
DESCRIPTION = (
    "Compare the hover trim of a flight with reference flights of the same vehicle: per rotor the "
    "change of thrust per command² against the references' own (absolute: the vehicle's weight and "
    "each flight's acceleration fix the common factor; with the healthy spread between the references), "
    "and the centre-of-mass shift that would explain the same trim with the motors unchanged. A flight "
    "with too little steady hover is trimmed from all its airborne samples instead of refused."
)


def add_arguments(dia: argparse.ArgumentParser) -> None:
    from quadjax.layouts import LAYOUTS

    dia.add_argument("log", type=Path, metavar="LOG", help="the flight to diagnose")
    dia.add_argument(
        "--reference",
        action="append",
        required=True,
        type=Path,
        metavar="REF_LOG",
        help="a flight of the same vehicle in health (repeatable; two or more give the healthy spread)",
    )
    add_mass(dia, "vehicle mass in kg (to state each change in grams of thrust at the hover command)")
    dia.add_argument("--layout", default="x", choices=sorted(LAYOUTS), help="rotor layout (default: %(default)s)")
    dia.add_argument(
        "--arm-length",
        type=positive(float),
        default=0.046,
        help="centre to rotor axis in m (default: %(default)s, the Crazyflie's)",
    )
    dia.add_argument(
        "--threshold",
        type=positive(float),
        default=3.0,
        help="a change is significant beyond this many standard deviations (default: %(default)s)",
    )
    add_motor_unit(dia)
    add_battery(dia, " (for PWM duty-cycle commands such as pwm.m1_pwm: the rotors' changes are absolute)")
    add_map(dia)
    add_outputs(
        dia,
        json="write the diagnosis to this JSON file",
        plot="save the per-rotor changes and the centre-of-mass shift to this image",
    )


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from quadjax.sysid import diagnosis as dg
    from quadjax.sysid.battery import battery_scaled
    from quadjax.sysid.logs import LogError, describe_variables, load_log

    mapping = pairs(parser, args.map, "--map", number=False)
    try:
        flight = load_log(args.log, command_unit=args.motor_unit, mapping=mapping or None)
        refs = [load_log(p, command_unit=args.motor_unit, mapping=mapping or None) for p in args.reference]
        if args.battery:
            flight, refs = battery_scaled(flight), [battery_scaled(r) for r in refs]
        result = dg.diagnose(
            flight, refs, layout=args.layout, arm_length=args.arm_length, threshold=args.threshold, absolute=True
        )
    except (LogError, ValueError) as e:
        print(f"quadjax diagnose: error: {e}", file=sys.stderr)
        return 2
    for log in [flight, *refs]:
        print(f"signals: {describe_variables(log)}")
    print(result.summary())
    logs = [flight, *refs]
    if not args.battery and all(l.vbat is not None and l.command_unit == "pwm" for l in logs):
        print(
            "note: the logs carry the battery voltage and PWM commands; if these are duty cycles (pwm.m1_pwm, "
            "NanoBench's motor columns), pass --battery, or the battery's state shows as a change of every rotor"
        )
    quarter = 1000.0 * args.mass / 4.0  # grams each rotor carries in hover
    print(
        f"thrust at the hover command (mass {args.mass:g} kg, {quarter:.2f} g per rotor): "
        + ", ".join(f"M{r['motor']} {quarter * r['change']:+.2f} g" for r in result.motors)
    )
    write_outputs(args, result.to_dict(), lambda path: plot_diagnosis(path, result, args.arm_length))
    return 0
