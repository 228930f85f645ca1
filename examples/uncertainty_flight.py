"""What an identification's uncertainty means for a flight: fly the sets it allows and see where they end.

A synthetic Crazyflie 2.1 flies a short excited flight; ``identify`` fits C_F, Ixx, Iyy and the motor lag
to it and reports their estimate and covariance. ``parameter_samples`` draws 512 vehicles from that
estimate, and one batched rollout flies an open-loop roll doublet on all of them: the spread of their final
positions is how far the planned flight may land from where the identified vehicle lands.

    python examples/uncertainty_flight.py [--samples 512] [--duration 2] [--plot out/uncertainty.png]

The same from the command line, with an identification JSON and an ``optimize --json`` solution:

    quadjax simulate --params id.json --samples 512 --commands solution.json --plot spread.png
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.sysid import identify, parameter_samples  # noqa: E402
from quadjax.sysid.sampling import dispersion_summary  # noqa: E402
from quadjax.sysid.synthetic import excitation_flight  # noqa: E402


def roll_doublet(params: qj.Params, steps: int = 500) -> jax.Array:
    """1 s at 2 ms from hover: M1, M2 against M3, M4 by ±3 % from 0.2 to 0.32 s."""
    h = float(np.asarray(qj.hover_command(params, 4)).ravel()[0])
    u = np.full((steps, 4), h)
    u[100:130] *= np.array([0.97, 0.97, 1.03, 1.03])
    u[130:160] *= np.array([1.03, 1.03, 0.97, 0.97])
    return jnp.asarray(u)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=512)
    ap.add_argument("--duration", type=float, default=2.0, help="seconds of the identification flight")
    ap.add_argument("--plot", help="save the dispersion plot here")
    args = ap.parse_args(argv)

    nominal = qj.preset("crazyflie21", dtype=jnp.float64)
    truth = nominal.replace(
        thrust_coef=nominal.thrust_coef * 1.08, inertia=nominal.inertia * jnp.array([1.15, 0.9, 1.2])
    )
    log = excitation_flight(truth, duration=args.duration, controller_params=nominal, seed=3)
    fitted, report = identify(
        log, nominal, ("C_F", "Ixx", "Iyy", "tau"), fix={"Izz": float(truth.inertia[2])}, progress=False
    )
    draw = parameter_samples(report.to_dict(), args.samples, seed=0)
    shown = [f"{n} {report.params[n]['value']:.4g} ± {report.params[n]['std_robust']:.2g}" for n in draw.names]
    print("identified: " + ", ".join(shown))

    model = qj.Model()
    u = roll_doublet(fitted)
    start = qj.initial_state(model, fitted, pos=(0.0, 0.0, 1.0), rotor=u[0])
    fly = jax.jit(jax.vmap(lambda p: qj.rollout(model, p, start, u, 0.002)))
    fleet = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), fitted, draw.params)
    traj = fly(fleet)
    pos = np.asarray(traj.pos)  # (1 + samples, T, 3): the identified vehicle first
    q = np.asarray(traj.quat)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1, 1))).max(axis=1)
    summary = dispersion_summary(pos[1:, -1], pos[0, -1], tilt[1:], np.zeros(args.samples, bool))
    d = summary["distance_m"]
    print(
        f"{args.samples} drawn sets, 1 s open loop: final position off the identified vehicle's by p50 "
        f"{1e3 * d['p50']:.2f} mm, p95 {1e3 * d['p95']:.2f} mm, max {1e3 * d['max']:.2f} mm; "
        f"std per axis {', '.join(f'{1e3 * s:.2f}' for s in summary['std_m'])} mm"
    )
    if args.plot:
        from pathlib import Path

        from quadjax.cli.plots import plot_dispersion

        t = 0.002 * np.arange(1, pos.shape[1] + 1)
        plot_dispersion(Path(args.plot), t, pos, title=f"{args.samples} sets drawn from a 2 s identification")
        print(f"wrote {args.plot}")
    return {"summary": summary, "names": draw.names, "accepted": draw.accepted}


if __name__ == "__main__":
    main()
