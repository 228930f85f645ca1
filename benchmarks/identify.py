"""Time to identify parameters from a 60 s, 500 Hz log, compile time apart.

The log is synthetic (``quadjax.sysid.synthetic.excitation_flight``: a "true"
Crazyflie 2.1 whose C_F, C_M, inertia and motor lag differ from the preset,
PID + multisine excitation, IMU and motion-capture noise), so the result can
be checked against the truth. Each configuration is identified twice in the
same process: the first call compiles and runs, the second reuses the
compiled functions; the table reports the second call's wall time as the
identification time and the difference as compile time. Float64, RK4, motor
lag, 0.1 s windows, 0.5 s motor pre-roll, every 5th window held out.

Configurations:

* ``five``: C_F, C_M, Ixx, Iyy, Izz (C_M and Izz fitted as C_M/Izz and Izz),
  the motor time constant fixed at its true value;
* ``default``: the CLI default, five + motor time constant + 3 torque biases;
* ``imu-only``: the default set from gyro + accelerometer alone (Izz fixed).

    python benchmarks/identify.py [--duration 60] [--rate 500] [--json out.json]
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
from _common import write_json  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.sysid import identification as ident  # noqa: E402
from quadjax.sysid.synthetic import excitation_flight  # noqa: E402


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=500.0)
    parser.add_argument("--json")
    args = parser.parse_args(argv)

    nominal = qj.preset("crazyflie21", dtype=jnp.float64)
    truth = nominal.replace(
        thrust_coef=nominal.thrust_coef * 1.08,
        moment_coef=nominal.moment_coef * 0.9,
        inertia=nominal.inertia * jnp.array([1.15, 0.9, 1.2]),
        tau_up=jnp.asarray(0.05),
        tau_down=jnp.asarray(0.05),
    )
    t0 = time.perf_counter()
    log = excitation_flight(truth, duration=args.duration, rate=args.rate, controller_params=nominal, seed=3)
    print(
        f"log: {log.duration:.1f} s at {args.rate:g} Hz, {log.num_samples} samples, signals {log.signals} "
        f"(simulated in {time.perf_counter() - t0:.1f} s)"
    )
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {jax.device_count()} device(s)")
    configs = [
        ("five", log, ("C_F", "C_M", "Ixx", "Iyy", "Izz"), {"tau": 0.05}),
        ("default", log, ident.DEFAULT_FIT, {}),
        (
            "imu-only",
            log.replace(pos=None, quat=None),
            ("C_F", "C_M", "Ixx", "Iyy", "tau", "torque_bias"),
            {"Izz": float(truth.inertia[2])},
        ),
    ]
    rows = []
    header = (
        f"{'config':<9} {'params':>6} {'windows':>7} {'residuals':>10} {'compile s':>10} {'identify s':>11} "
        f"{'LM iters':>8}  worst error vs truth"
    )
    print(header)
    print("-" * len(header))
    for name, lg, fit, fix in configs:
        t0 = time.perf_counter()
        ident.identify(lg, nominal, fit, fix=fix, progress=False)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        fitted, report = ident.identify(lg, nominal, fit, fix=fix, progress=False)
        second = time.perf_counter() - t0
        errs = {}
        for p in report.params:
            if p.startswith("torque_bias"):
                continue
            errs[p] = report.params[p]["value"] / float(ident.get_value(truth, p)) - 1.0
        worst = max(errs, key=lambda k: abs(errs[k]))
        steps = int(round(report.settings["window"] / report.settings["dt"]))
        n_res = report.settings["windows_train"] * steps * 3 * len(report.settings["signals"])
        row = {
            "config": name,
            "num_params": len(report.params),
            "windows": report.settings["windows_train"],
            "residuals": int(n_res),
            "compile_s": first - second,
            "identify_s": second,
            "lm_iterations": report.optimizer["iterations_lm"],
            "errors": errs,
        }
        rows.append(row)
        print(
            f"{name:<9} {row['num_params']:>6} {row['windows']:>7} {row['residuals']:>10} {row['compile_s']:>10.1f} "
            f"{second:>11.2f} {row['lm_iterations']:>8}  {worst} {errs[worst] * 100:+.2f}%"
        )
    write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
