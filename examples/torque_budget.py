"""How precisely the logged commands give the roll and pitch torque, against what a 0.2 s prediction needs.

On NanoBench (docs/nanobench.md, *Why the inertia that predicts is not the vehicle's*), with the band estimate's
inertia: the torque of the logged commands below ``--cutoff`` Hz less ``I dω/dt`` (the moment the rigid body
lacks), regressed on the body velocity (the rotor-drag moment) and a constant, fitted on the figure-8s and judged
on the other flights, with and without a trim per flying stretch; then the rates 0.2 s ahead predicted with that
moment and a trim averaged over the seconds before each window, against persistence.

    python examples/torque_budget.py [--data ../shared/data/nanobench-cf21-vicon] [--inertia 2.6e-5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import signal

import quadjax as qj
from quadjax.cli.identify import hover_command_of
from quadjax.model import Model
from quadjax.params import preset, pwm_params
from quadjax.sysid.battery import battery_scaled
from quadjax.sysid.equation_error import body_velocity, rotor_torque, runs_of, segments

DELAY = 3  # samples (30 ms: the band estimate's and the cross-correlation's on these flights)
HORIZON = 20  # samples (0.2 s)


def stretches(log, params, min_samples: int = 600) -> list:
    """Each flying stretch of a log: (commands' roll/pitch torque, body rates, body velocity x/y), 100 Hz."""
    model = Model(motor_lag=False)
    out = []
    for _, lg, step, grid, cmds, w, rotor in segments([log], model, params, None, 0.0, None, False):
        tau = rotor_torque(model, params, rotor, w, step)
        vb = body_velocity(lg, grid)[:, :2]
        for a, b in runs_of(cmds.min(axis=1) >= 0.25 * hover_command_of([log])):
            if b - a >= min_samples:
                out.append((tau[a:b, :2], w[a:b, :2], vb[a:b], step))
    return out


def lacking(tau, w, step, inertia):
    """The roll/pitch moment the rigid body lacks at t = DELAY..n-1: the torque DELAY samples before, less I dω/dt."""
    t = np.arange(DELAY, len(w))
    return t, tau[t - DELAY] - inertia * (w[t] - w[t - 1]) / step


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/nanobench-cf21-vicon"
    )
    ap.add_argument("--inertia", type=float, default=2.6e-5, help="Ixx = Iyy, kg m^2 (the band estimate's)")
    ap.add_argument("--cutoff", type=float, default=1.5, help="Hz: the band the trim and the rotor-drag moment own")
    ap.add_argument("--trims", type=float, nargs="+", default=[0.5, 2.0, 10.0], help="trim averaging windows (s)")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        raise SystemExit(f"{args.data}: no such folder (NanoBench's CSVs; --data FOLDER)")
    logs = {p.stem: battery_scaled(qj.sysid.load_log(p)) for p in sorted(args.data.glob("*.csv"))}
    train = [n for n in logs if "figure8" in n]
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
    f_h = float(start.mass * start.gravity) / 4
    params = start.replace(thrust_coef=np.float64(f_h / hover_command_of([logs[n] for n in train]) ** 2))
    parts = {n: stretches(log, params) for n, log in logs.items()}
    sos = signal.butter(2, args.cutoff, btype="low", fs=100.0, output="sos")
    edge = 100  # samples dropped at each end of a filtered stretch

    def low(x):
        return signal.sosfiltfilt(sos, x, axis=0)[edge:-edge]

    out: dict = {"inertia": args.inertia, "r2": {}, "rms": {}, "prediction": {}}
    print(f"the moment the rigid body lacks below {args.cutoff:g} Hz (I = {args.inertia:.3g} kg m^2), regressed on the")
    print("body velocity: R^2 (figure-8s, where fitted / the other flights) and what is left (N m RMS, other flights)")
    moment = None
    for trim in (False, True):
        rows = {}
        for name, ps in parts.items():
            ys, xs = [], []
            for tau, w, vb, step in ps:
                t, y = lacking(tau, w, step, args.inertia)
                y, x = low(y), low(vb[t])
                if trim:  # a trim per flying stretch: its mean out
                    y, x = y - y.mean(axis=0), x - x.mean(axis=0)
                ys.append(y)
                xs.append(np.column_stack([x, np.ones(len(x))]))
            rows[name] = (np.concatenate(ys), np.concatenate(xs))
        y_tr = np.concatenate([rows[n][0] for n in train])
        x_tr = np.concatenate([rows[n][1] for n in train])
        beta = np.linalg.lstsq(x_tr, y_tr, rcond=None)[0]  # (3, 2): v_x, v_y, constant -> roll, pitch
        y_te = np.concatenate([rows[n][0] for n in rows if n not in train])
        x_te = np.concatenate([rows[n][1] for n in rows if n not in train])
        r2 = [
            [float(1 - np.mean((x @ beta[:, a] - y[:, a]) ** 2) / np.var(y[:, a])) for a in (0, 1)]
            for x, y in ((x_tr, y_tr), (x_te, y_te))
        ]
        left = [float(np.sqrt(np.mean((x_te @ beta[:, a] - y_te[:, a]) ** 2))) for a in (0, 1)]
        key = "per_stretch_trim" if trim else "one_constant"
        out["r2"][key], out["rms"][key] = r2, left
        if trim:
            moment = beta[:2]
        print(
            f"  {'a trim per stretch' if trim else 'one constant':<20s} roll {r2[0][0]:.2f} / {r2[1][0]:.2f}, "
            f"pitch {r2[0][1]:.2f} / {r2[1][1]:.2f}; left {left[0]:.2g}, {left[1]:.2g}"
        )
    print(
        f"the other flights' rates {HORIZON / 100:g} s ahead (rad/s per axis, RMS over the horizon), the rigid body with"
    )
    print(f"that rotor-drag moment, a {DELAY * 10} ms delay and a trim averaged over the seconds before each window:")
    for trim_s in args.trims:
        err, held = [], []
        for name, ps in parts.items():
            if name in train:
                continue
            for tau, w, vb, step in ps:
                t, y = lacking(tau, w, step, args.inertia)
                y = y - vb[t] @ moment
                cum = np.concatenate([np.zeros((1, 2)), np.cumsum(y, axis=0)])  # cum[i]: sum of y[:i]
                span = int(round(trim_s / step))
                for i in range(span, len(t) - HORIZON - 1, 5):
                    t0 = t[i]
                    trim = (cum[i + 1] - cum[i + 1 - span]) / span  # mean of the lacking moment up to t0
                    k = np.arange(1, HORIZON + 1)
                    torque = tau[t0 + k - DELAY] - vb[t0 + k] @ moment - trim
                    pred = w[t0] + step * np.cumsum(torque, axis=0) / args.inertia
                    err.append(pred - w[t0 + k])
                    held.append(w[t0] - w[t0 + k])
        model_rms, held_rms = (float(np.sqrt(np.mean(np.square(e)))) for e in (err, held))
        out["prediction"][trim_s] = {"model": model_rms, "persistence": held_rms}
        print(f"  trim over {trim_s:>4g} s: {model_rms:.3f} against persistence's {held_rms:.3f}")
    return out


if __name__ == "__main__":
    main()
