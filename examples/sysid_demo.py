"""End-to-end system identification on a simulated Crazyflie (what ``make demo`` runs).

1. A "true" Crazyflie 2.1 whose thrust and moment coefficients, inertia and
   motor time constant all differ from the ``crazyflie21`` preset flies for
   30 s: the cascaded PID (believing the preset) chases random set-points
   while a multisine excites every motor; PWM commands, motor lag, gyro and
   accelerometer noise at 500 Hz, motion capture (0.5 mm, 0.3 deg) at 100 Hz.
2. The flight is written as a Crazyflie micro-SD binary log, as the real
   vehicle's SD-card deck would write it (g, deg/s, PWM; two event streams).
3. ``quadjax identify`` reads it back and fits C_F, C_M/Izz, Ixx, Iyy, Izz,
   the motor time constant and a torque bias, starting from the preset.
4. True and identified values are printed side by side with standard errors;
   the report goes to JSON and held-out windows to a plot.
5. ``quadjax evaluate`` predicts a second flight (not used for the fit) 0.2 s
   ahead from its measured state with the identified set and two presets, next
   to the persistence baseline (rates and velocity held), and how each set's rotor torque
   reaches the body per frequency (``--response``).

    python examples/sysid_demo.py --out out
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax import cli  # noqa: E402
from quadjax.params import pwm_params  # noqa: E402
from quadjax.sysid import identification as ident  # noqa: E402
from quadjax.sysid.logs import write_crazyflie_log  # noqa: E402
from quadjax.sysid.synthetic import excitation_flight  # noqa: E402


def true_vehicle() -> qj.Params:
    nominal = pwm_params(qj.preset("crazyflie21", dtype=jnp.float64))
    return nominal.replace(
        thrust_coef=nominal.thrust_coef * 1.08,
        moment_coef=nominal.moment_coef * 0.90,
        inertia=nominal.inertia * jnp.array([1.15, 0.90, 1.20]),
        tau_up=jnp.asarray(0.05),
        tau_down=jnp.asarray(0.05),
    )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: %(default)s)")
    ap.add_argument("--duration", type=float, default=30.0, help="flight length in s (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    truth = true_vehicle()
    nominal = pwm_params(qj.preset("crazyflie21", dtype=jnp.float64))
    log = excitation_flight(truth, duration=args.duration, controller_params=nominal, seed=args.seed)
    path = args.out / "demo_flight.sdlog"
    write_crazyflie_log(path, log, pose_every=5)
    print(f"flew {log.duration:.1f} s at 500 Hz (mocap at 100 Hz), wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")

    report_path = args.out / "identify.json"
    argv_id = [
        "identify",
        str(path),
        "--mass",
        "0.027",
        "--preset",
        "crazyflie21",
        "--motor-unit",
        "pwm",
        "--json",
        str(report_path),
        "--plot",
        str(args.out / "identify.png"),
    ]
    if args.quiet:
        argv_id.append("--quiet")
    print("$ quadjax " + " ".join(argv_id))
    rc = cli.main(argv_id)
    if rc:
        sys.exit(rc)
    report = json.loads(report_path.read_text())

    print(f"\n{'parameter':<10} {'true':>12} {'identified':>12} {'std':>10} {'error':>8}  {'start (preset)':>14}")
    for name, p in report["params"].items():
        if name.startswith("torque_bias"):
            continue
        true = float(ident.get_value(truth, name))
        err = p["value"] / true - 1.0
        print(
            f"{name:<10} {true:>12.5g} {p['value']:>12.5g} {max(p['std'], p['std_robust']):>10.2g} "
            f"{err * 100:>7.2f}%  {p['start']:>14.5g}"
        )
    print(f"(C_M itself: {report['identifiability']['C_M']})")

    # A second flight of the same vehicle, not seen by the fit: which set predicts it best?
    other = excitation_flight(truth, duration=min(args.duration, 10.0), controller_params=nominal, seed=args.seed + 1)
    other_path = args.out / "demo_flight_2.sdlog"
    write_crazyflie_log(other_path, other, pose_every=5)
    argv_ev = [
        "evaluate",
        str(other_path),
        "--mass",
        "0.027",
        "--params",
        str(report_path),
        "--params",
        "crazyflie21",
        "--params",
        "eschmann2024",
        "--response",
        "--json",
        str(args.out / "evaluate.json"),
        "--plot",
        str(args.out / "evaluate.png"),
    ]
    print("\n$ quadjax " + " ".join(argv_ev))
    rc = cli.main(argv_ev)
    if rc:
        sys.exit(rc)
    report["evaluation"] = json.loads((args.out / "evaluate.json").read_text())
    return report


if __name__ == "__main__":
    main()
