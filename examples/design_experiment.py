"""Design the flight that pins the inertia, then check it in simulation against a figure-8.

1. ``quadjax.sysid.experiment_design.design`` searches a 20 s position-and-yaw trajectory for
   the nominal Crazyflie 2.1 (the ``crazyflie21`` preset) that maximises the
   Fisher information of the identification about Ixx, Iyy, Izz and C_M, with
   the thrust coefficient, motor lag, per-flight torque bias, per-motor thrust
   scales and centre-of-mass offset as nuisances; it is written as the CSV a
   user flies (``t,x,y,z,vx,vy,vz,ax,ay,az,yaw,yaw_rate``).
2. A replica of a real vehicle (a "true" vehicle off the preset, motors ±5 %,
   centre of mass 1-2 mm off, battery sag, coloured gyro vibration, a trim)
   flies that CSV with the cascaded PID, and, for comparison, a closed-loop
   figure-8 of the same length; neither has any excitation added to its rotors.
3. ``quadjax.sysid.identification`` fits both flights with the design's parameter list;
   the errors against the truth are printed side by side.

    python examples/design_experiment.py --out out
    python examples/design_experiment.py --design design.csv --seed 2   # fly a design you have (its JSON beside it)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.sysid import experiment_design as D  # noqa: E402
from quadjax.sysid import identification as I  # noqa: E402
from quadjax.sysid.synthetic import excitation_flight, replica  # noqa: E402


def true_vehicle(nominal: qj.Params) -> qj.Params:
    return nominal.replace(
        thrust_coef=nominal.thrust_coef * 1.08,
        moment_coef=nominal.moment_coef * 0.9,
        inertia=nominal.inertia * jnp.array([1.15, 0.9, 1.2]),
        tau_up=jnp.asarray(0.05),
        tau_down=jnp.asarray(0.05),
    )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: %(default)s)")
    ap.add_argument("--duration", type=float, default=20.0, help="flight length in s (default: %(default)s)")
    ap.add_argument("--steps", type=int, default=150, help="Adam steps of the design (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="replica and noise seed (default: %(default)s)")
    ap.add_argument(
        "--design",
        type=Path,
        help="fly this design instead of designing one: a CSV from `quadjax design --out X.csv --json X.json` "
        "(the JSON beside it names the parameters to fit)",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    nominal = qj.preset("crazyflie21", dtype=jnp.float64)
    truth = true_vehicle(nominal)

    if args.design is None:
        design = D.design(nominal, duration=args.duration, steps=args.steps)
        print(design.summary())
        csv = design.to_csv(args.out / "design.csv")
        print(f"wrote {csv}; designed in {design.elapsed_s:.0f} s")
        fit, peaks, std, pos = design.fit, design.peaks, design.std, design.pos
    else:
        csv, meta = args.design, args.design.with_suffix(".json")
        if not meta.is_file():
            ap.error(f"--design {csv}: no {meta.name} beside it (quadjax design --json writes it; it names the fit)")
        info = json.loads(meta.read_text())
        fit, peaks, std = tuple(info["fit"]), info["peaks"], info["std"]
        pos = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)[:, 1:4]
        print(f"flying {csv} (fit: {', '.join(fit)})")

    flights = {}
    common = dict(
        duration=args.duration,
        controller_params=nominal,
        seed=60 + args.seed,
        imperfections=replica(args.seed),
        excitation=0.0,
        torque_bias=(2e-5, -1e-5, 5e-6),
    )
    for label, path in (("designed", D.read_csv(csv)), ("figure-8", "figure8")):
        log = excitation_flight(truth, path=path, source=label, **common)
        fitted, report = I.identify(log, nominal, fit, progress=False)
        flights[label] = {
            n: float(I.get_value(fitted, n)) / float(I.get_value(truth, n)) - 1.0
            for n in ("Ixx", "Iyy", "Izz", "C_M/Izz")
        }
        flights[label]["verdict_Ixx"] = report.identifiability["Ixx"]
    print(f"\nidentified from {args.duration:g} s of each flight (error against the truth):")
    print(f"  {'parameter':<9} {'designed':>10} {'figure-8':>10}")
    for n in ("Ixx", "Iyy", "Izz", "C_M/Izz"):
        print(f"  {n:<9} {flights['designed'][n]:>+10.2%} {flights['figure-8'][n]:>+10.2%}")
    print(f"  Ixx verdict, figure-8: {flights['figure-8']['verdict_Ixx']}")
    return {
        "design": design if args.design is None else None,
        "errors": flights,
        "worst_designed": max(abs(flights["designed"][n]) for n in ("Ixx", "Iyy", "Izz")),
        "worst_figure8": max(abs(flights["figure-8"][n]) for n in ("Ixx", "Iyy")),
        "csv": csv,
        "peaks": peaks,
        "std": std,
        "mean_pos": np.mean(pos, axis=0),
    }


if __name__ == "__main__":
    main()
