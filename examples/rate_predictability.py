"""How well the logged commands can predict the body rates of other flights at all: the linear ceiling.

Fits the linear rate predictors of :func:`quadjax.sysid.predictability.rate_predictability` on NanoBench's three
figure-8s and judges them on the seven other flights, beside persistence and zero rates (the battery voltage in
the commands, the quadratic thrust law carrying the weight at the figure-8s' hover command, arm 0.046 m;
docs/nanobench.md). A parameter set's ``quadjax evaluate`` gyro RMSE on the same flights sits between the
baselines and ``rates_and_torque``: how far below the baselines a model of these logs can get.

    python examples/rate_predictability.py [--data ../shared/data/nanobench-cf21-vicon] [--horizons 0.05 0.1 0.2 0.5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import quadjax as qj
from quadjax.cli.identify import hover_command_of
from quadjax.params import preset, pwm_params
from quadjax.sysid.battery import battery_scaled
from quadjax.sysid.predictability import PREDICTORS, rate_predictability


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/nanobench-cf21-vicon"
    )
    ap.add_argument("--train", default="figure8", help="the flights whose CSV name contains this are fitted")
    ap.add_argument("--horizons", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5], help="seconds")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"{args.data}: no such folder (NanoBench's CSVs; --data FOLDER)")
    logs = {p.stem: battery_scaled(qj.sysid.load_log(p)) for p in sorted(args.data.glob("*.csv"))}
    train = [log for name, log in logs.items() if args.train in name]
    test = [log for name, log in logs.items() if args.train not in name]
    if not train or not test:
        raise SystemExit(f"--train {args.train!r}: {len(train)} training and {len(test)} test flights; need both")
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
    params = start.replace(thrust_coef=np.float64(float(start.mass * start.gravity) / 4 / hover_command_of(train) ** 2))
    print(f"fitted on {len(train)} flight(s), judged on {len(test)}: gyro RMSE (rad/s, vector norm) over the horizon")
    print(f"{'horizon':>8s}" + "".join(f"{name:>18s}" for name in PREDICTORS))
    out = {}
    for horizon in args.horizons:
        r = rate_predictability(train, test, params, horizon=horizon)
        held = r["rmse"]["persistence"]
        print(
            f"{horizon:>7g}s" + "".join(f"{r['rmse'][n]:>10.4f} ({r['rmse'][n] / held - 1:+4.0%})" for n in PREDICTORS)
        )
        out[horizon] = r
    return out


if __name__ == "__main__":
    main()
