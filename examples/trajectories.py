"""Optimise a 360° flip and a waypoint course with iLQR, then fly the flip under model mismatch with TVLQR.

    python examples/trajectories.py --out out

Saves out/flip.png and out/waypoints.png (3-D path with the body z axis, attitude over time, rotor
commands) and prints final errors and the time each solve took (compilation included).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax import control as K  # noqa: E402
from quadjax import trajopt as T  # noqa: E402
from quadjax.cli import plot_trajectory  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out"))
    ap.add_argument("--iterations", type=int, default=100, help="iLQR iterations per task (default: %(default)s)")
    args = ap.parse_args(argv)
    model = qj.Model()
    params = qj.preset("crazyflie21", dtype=jnp.float64)
    results = {}
    for name in ("flip", "waypoints"):
        t0 = time.perf_counter()
        prob, us0 = T.task(name, model, params)
        sol, gains, _ = jax.jit(lambda p, u: T.ilqr(model, params, p, u, iterations=args.iterations))(prob, us0)
        xs = np.asarray(sol.states)
        wall = time.perf_counter() - t0
        err = float(np.linalg.norm(xs[-1, :3] - np.asarray(prob.goal_pos)))
        att = 2 * math.degrees(math.acos(min(1.0, abs(float(xs[-1, 6])))))
        turned = math.degrees(float(np.sum(xs[:-1, 10]) * float(prob.dt)))
        print(
            f"{name:<9} cost {float(sol.cost):.4g}, final error {err * 100:.2f} cm / {att:.2f} deg, "
            f"roll turned {turned:.0f} deg, {wall:.1f} s"
        )
        plot_trajectory(
            args.out / f"{name}.png",
            xs,
            np.asarray(sol.commands),
            float(prob.dt),
            title=f"{name} (iLQR): cost {float(sol.cost):.4g}",
            waypoints=np.asarray(prob.waypoint_pos)[np.asarray(prob.waypoint_pos_w) > 0],
            command_unit=params.command_unit,
        )
        results[name] = {"problem": prob, "solution": sol, "error_m": err, "attitude_deg": att, "turned_deg": turned}
    # The flip flown by a vehicle 3 % heavier than planned: open loop vs time-varying LQR.
    prob, sol = results["flip"]["problem"], results["flip"]["solution"]
    heavy = params.replace(mass=params.mass * 1.03)
    open_loop = T.simulate_commands(model, heavy, prob, sol.commands)
    gains = T.tracking_gains(model, params, prob, sol.states, sol.commands)
    flown, _ = K.track(
        model,
        heavy,
        K.tvlqr(prob, sol.states, sol.commands, gains),
        lambda t: None,
        T.vec_to_state(prob.x0),
        float(prob.dt),
        prob.horizon,
        controller_params=params,
    )
    e_ol = float(jnp.linalg.norm(open_loop[-1, :3] - prob.goal_pos))
    e_cl = float(jnp.linalg.norm(flown.pos[-1] - prob.goal_pos))
    print(f"flip with +3 % mass: open loop ends {e_ol * 100:.1f} cm off, TVLQR {e_cl * 100:.1f} cm")
    results["mismatch"] = {"open_loop_m": e_ol, "tvlqr_m": e_cl}
    return results


if __name__ == "__main__":
    main()
