"""The roll and pitch inertia of closed-loop motion-capture flights: least squares, prediction error, band, loop.

Four estimates from each NanoBench flight alone (the quadratic thrust law carrying the weight at the flight's
hover command, the battery voltage in the commands, arm 0.046 m; docs/nanobench.md):

* least squares of Euler's equation, biased upwards by the feedback that answers every torque the model lacks;
* the prediction-error estimate, the same regression with an autoregressive noise model, whitened
  (:func:`quadjax.sysid.prediction_error.prediction_error_estimate`);
* the band estimate, the regression band-passed to 1.5-8 Hz (:func:`quadjax.sysid.equation_error.band_estimate`);
* the inertia whose closed loop, the attitude controller fitted on the logged commands and driven by the logged
  set-point, predicts the flight's rates best (:func:`quadjax.sysid.closed_loop.closed_loop_inertia`).

    python examples/closed_loop_inertia.py [--data ../shared/data/nanobench-cf21-vicon] [--flights B3_figure8_slow_rep1 ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import quadjax as qj
from quadjax.cli.identify import hover_command_of
from quadjax.params import preset, pwm_params
from quadjax.sysid.battery import battery_scaled
from quadjax.sysid.closed_loop import closed_loop_inertia
from quadjax.sysid.equation_error import band_estimate
from quadjax.sysid.prediction_error import PEM_LAGS, prediction_error_estimate

FIGURE8S = ("B3_figure8_slow_rep1", "B3_figure8_medium_rep1", "B3_figure8_fast_rep1")


def start_for(log: qj.sysid.FlightLog):
    """The crazyflie21 preset in PWM with the NanoBench arm and the thrust coefficient of this flight's hover."""
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
    f_h = float(start.mass * start.gravity) / 4
    return start.replace(thrust_coef=np.float64(f_h / hover_command_of([log]) ** 2))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/nanobench-cf21-vicon"
    )
    ap.add_argument("--flights", nargs="+", default=list(FIGURE8S), help="CSV names without .csv")
    ap.add_argument("--lags", type=float, nargs="+", default=list(PEM_LAGS), help="motor lags to try (s)")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"{args.data}: no such folder (NanoBench's CSVs; --data FOLDER)")
    rows = {}
    print(
        f"{'flight':26s} {'least squares':>16s} {'prediction error':>18s} {'band':>14s} {'in the loop':>14s}   "
        "(Ixx, Iyy in 1e-5 kg m^2)"
    )
    for name in args.flights:
        log = battery_scaled(qj.sysid.load_log(args.data / f"{name}.csv"))
        params = start_for(log)
        pem = prediction_error_estimate(log, params, lags=args.lags)
        band = band_estimate(log, params)
        loop = closed_loop_inertia(log, params) if log.att_setpoint is not None else None
        rows[name] = {"prediction_error": pem, "band": band, "closed_loop": loop}
        cell = lambda d, key="value": ", ".join(f"{1e5 * d[n][key]:.2f}" for n in ("Ixx", "Iyy"))  # noqa: E731
        in_loop = cell(loop) if loop else "no set-point"
        print(f"{name:26s} {cell(pem, 'least_squares'):>16s} {cell(pem):>18s} {cell(band):>14s} {in_loop:>14s}")
    return rows


if __name__ == "__main__":
    main()
