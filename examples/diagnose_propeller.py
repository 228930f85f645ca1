"""Which propeller is damaged? Hover trim of a flight against reference flights of the same vehicle, each rotor's
change in absolute terms (the collective thrust fixes the common factor; the real logs' PWM duty cycles scaled by
their battery voltage).

With the real CrazyPAD flights (``../shared/data/crazypad-cf21-defects``, or ``--data``): vehicle E8
with M3's propeller cut by 3 mm and by 1 mm against its three normal flights, vehicle E9 with both
blades of M1 and M2 cut and with a weight taped near M3 against its two normal flights. Without
them, synthetic hover flights of a vehicle whose M3 gives 10 % less thrust, and of one whose
centre of mass sits 3 mm towards M3, against three healthy flights.

    python examples/diagnose_propeller.py --out out
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadjax.cli import plot_diagnosis
from quadjax.sysid import diagnosis as G
from quadjax.sysid.battery import battery_scaled
from quadjax.sysid.logs import load_log

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "crazypad-cf21-defects"
CASES = {  # flight: (vehicle, references)
    "cut_M3_3mm/E8_log01": [f"normal/E8_log0{k}" for k in range(3)],
    "cut_M3_1mm/E8_log01": [f"normal/E8_log0{k}" for k in range(3)],
    "cut_M1_M2_3mm_each_blade/E9_log04": [f"normal/E9_log0{k}" for k in range(2)],
    "weight_W1_near_M3/E9_log04": [f"normal/E9_log0{k}" for k in range(2)],
}


def synthetic_cases() -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.sysid.synthetic import Imperfections, excitation_flight

    params = qj.preset("crazyflie21", dtype=jnp.float64)

    def hover(seed, **imp):
        return excitation_flight(
            params,
            duration=20.0,
            rate=100.0,
            excitation=0.0,
            box=0.05,
            setpoint_every=5.0,
            max_yaw=0.1,
            imperfections=Imperfections(**imp),
            seed=seed,
            source=f"hover{seed}",
        )

    healthy = [hover(k) for k in range(3)]
    return {
        "M3 10 % weaker": (hover(10, motor_scale=(1.0, 1.0, 0.9, 1.0)), healthy),
        "CoM 3 mm towards M3": (hover(11, com_offset=(-2.0e-3, 2.2e-3)), healthy),
    }, float(params.arm_length)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA, help="the CrazyPAD subset (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: %(default)s)")
    ap.add_argument("--synthetic", action="store_true", help="the synthetic cases even where the data are present")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.data.is_dir() and not args.synthetic:
        read = lambda name: battery_scaled(load_log(args.data / name))  # noqa: E731 (pwm.m*_pwm: duty cycles)
        cases = {f: (read(f), [read(r) for r in refs]) for f, refs in CASES.items()}
        arm = 0.046
    else:
        print(f"{args.data} not found: synthetic flights instead")
        cases, arm = synthetic_cases()
    results = {}
    for name, (flight, refs) in cases.items():
        d = G.diagnose(flight, refs, arm_length=arm, absolute=True)
        print(f"\n== {name}\n{d.summary()}")
        stem = name.replace("/", "_").replace(" ", "_").replace("%", "pct")
        plot_diagnosis(args.out / f"diagnose_{stem}.png", d, arm)
        (args.out / f"diagnose_{stem}.json").write_text(json.dumps(d.to_dict(), indent=1))
        results[name] = d
    return results


if __name__ == "__main__":
    main()
