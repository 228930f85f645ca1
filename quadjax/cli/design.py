"""``quadjax design``: a flyable manoeuvre that pins chosen parameters (experiment design by autodiff)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadjax.cli.arguments import add_outputs, floats, positive, write_outputs
from quadjax.cli.plots import plot_design

__all__ = ["DESCRIPTION", "HELP", "add_arguments", "run"]

HELP = "design a flyable manoeuvre that pins chosen parameters (experiment design by autodiff)"
DESCRIPTION = (
    "Search a position-and-yaw trajectory, flown by the cascaded PID, that maximises the Fisher "
    "information of the identification about the chosen parameters (D_s-optimal: the other fitted "
    "parameters free), within limits on space, speed, tilt, body rates and rotor commands; write it "
    "as a CSV to fly and print the standard errors it predicts."
)


def add_arguments(des: argparse.ArgumentParser) -> None:
    from quadjax.params import PRESETS
    from quadjax.sysid.experiment_design import DEFAULT_FIT as DESIGN_FIT
    from quadjax.sysid.experiment_design import DEFAULT_INTEREST, Limits

    lim = Limits()
    des.add_argument(
        "--preset", default="crazyflie21", choices=sorted(PRESETS), help="the nominal vehicle (default: %(default)s)"
    )
    des.add_argument("--mass", type=positive(float), help="vehicle mass in kg (default: the preset's)")
    des.add_argument("--arm-length", type=positive(float), help="centre to rotor axis in m (default: the preset's)")
    des.add_argument("--duration", type=positive(float), default=20.0, help="flight length in s (default: %(default)s)")
    des.add_argument(
        "--for",
        dest="interest",
        default=",".join(DEFAULT_INTEREST),
        help="parameters the design is for (default: %(default)s)",
    )
    des.add_argument(
        "--fit",
        default=",".join(DESIGN_FIT),
        help="parameters the identification will fit; the others than --for are nuisances (default: %(default)s)",
    )
    des.add_argument(
        "--rate",
        type=positive(float),
        default=500.0,
        help="log rate in Hz, also the CSV's sample rate (default: %(default)s)",
    )
    des.add_argument(
        "--box",
        default=",".join(f"{b:g}" for b in lim.box),
        metavar="X,Y,Z",
        help="half-extent of the flight volume in m (default: %(default)s)",
    )
    des.add_argument(
        "--centre",
        default="0,0,1",
        metavar="X,Y,Z",
        help="where the flight starts and ends in hover, m (default: %(default)s)",
    )
    des.add_argument("--speed", type=positive(float), default=lim.speed, help="max speed in m/s (default: %(default)s)")
    des.add_argument(
        "--tilt", type=positive(float), default=lim.tilt_deg, help="max tilt in deg (default: %(default)s)"
    )
    des.add_argument(
        "--max-rate",
        type=positive(float),
        default=lim.rate,
        help="max roll/pitch rate in rad/s (default: %(default)s)",
    )
    des.add_argument(
        "--max-yaw-rate",
        type=positive(float),
        default=lim.yaw_rate,
        help="max yaw rate in rad/s (default: %(default)s)",
    )
    des.add_argument("--steps", type=positive(int), default=150, help="Adam steps (default: %(default)s)")
    des.add_argument("--seed", type=int, default=0, help="random start (default: %(default)s)")
    des.add_argument("--out", type=Path, default=Path("design.csv"), help="CSV to write (default: %(default)s)")
    add_outputs(
        des,
        json="write the predicted standard errors, peaks and limits to JSON",
        plot="save the designed path and its yaw to this image",
    )


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.sysid import experiment_design as D

    try:
        box = floats(args.box, 3, "--box")
        centre = floats(args.centre, 3, "--centre")
    except argparse.ArgumentTypeError as e:
        parser.error(str(e))
    try:
        params = qj.preset(args.preset, dtype=jnp.float64)
        if args.mass is not None:
            params = params.replace(mass=jnp.asarray(args.mass, jnp.float64))
        if args.arm_length is not None:
            params = params.replace(arm_length=jnp.asarray(args.arm_length, jnp.float64))
        limits = D.Limits(box=box, speed=args.speed, tilt_deg=args.tilt, rate=args.max_rate, yaw_rate=args.max_yaw_rate)
        fit = [n for n in args.fit.split(",") if n]
        interest = [n for n in args.interest.split(",") if n]
        print(
            f"quadjax design: {args.duration:g} s for {', '.join(interest)} ({args.preset}, mass "
            f"{float(params.mass):g} kg); compiling and ascending ({args.steps} steps)...",
            flush=True,
        )
        result = D.design(
            params,
            duration=args.duration,
            fit=fit,
            interest=interest,
            limits=limits,
            rate=args.rate,
            centre=centre,
            steps=args.steps,
            seed=args.seed,
        )
    except (ValueError, RuntimeError, FloatingPointError) as e:
        print(f"quadjax design: error: {e}", file=sys.stderr)
        return 2
    print(result.summary())
    path = result.to_csv(args.out)
    print(f"wrote {path} ({len(result.t)} rows: {', '.join(D.CSV_COLUMNS)})")
    fit_arg = ",".join(n for n in args.fit.split(",") if n)
    extra = "" if args.preset == "crazyflie21" else f" --preset {args.preset}"
    extra += "" if args.arm_length is None else f" --arm-length {args.arm_length:g}"
    print(f"after flying it: quadjax identify FLIGHT --mass {float(params.mass):g}{extra} --fit {fit_arg}")
    write_outputs(args, result.to_dict(), lambda path: plot_design(path, result))
    return 0
