"""Wall time to solve the 360° flip with each solver, and problems per second when batched.

Flip: 150 steps of 10 ms, quaternion RK4 model with motor lag and drag, float64, from the task's
warm start; iLQR 100 iterations, single shooting (L-BFGS) 300, multiple shooting (5 segments,
augmented Lagrangian, L-BFGS) 300. Batched: N rest-to-rest goto problems to random goals within
±1 m (0.6 s, 30 steps of 20 ms), iLQR 30 iterations, one ``jax.vmap``-ed solve. Compile time apart,
best of repeats, ``block_until_ready``.

    python benchmarks/trajopt.py [--json out.json]
"""

from __future__ import annotations

import argparse
import math

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import compile_and_time, write_json  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax import trajopt as T  # noqa: E402


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    model = qj.Model()
    params = qj.preset("crazyflie21", dtype=jnp.float64)
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}")
    rows = []
    prob, us0 = T.task("flip", model, params)
    iterations = {"ilqr": 100, "shooting": 300, "multiple_shooting": 300}
    solvers = {
        name: (lambda p, u, name=name: T.solve(model, params, p, u, name, iterations[name])) for name in T.SOLVERS
    }
    print(
        f"{'flip solver':<18} {'compile s':>9} {'solve s':>8} {'cost':>10} {'final cm':>9} {'final deg':>9} {'turned':>7}"
    )
    for name, fn in solvers.items():
        r = compile_and_time(fn, (prob, us0), args.repeats)
        sol = r["out"]
        xs = np.asarray(sol.states)
        err = float(np.linalg.norm(xs[-1, :3] - np.asarray(prob.goal_pos))) * 100
        att = 2 * math.degrees(math.acos(min(1.0, abs(float(xs[-1, 6])))))
        turned = math.degrees(float(np.sum(xs[:-1, 10]) * float(prob.dt)))
        rows.append(
            {
                "case": f"flip/{name}",
                "compile_s": r["compile_s"],
                "run_s": r["run_s"],
                "cost": float(sol.cost),
                "final_error_cm": err,
                "final_attitude_deg": att,
                "turned_deg": turned,
            }
        )
        print(
            f"{name:<18} {r['compile_s']:>9.1f} {r['run_s']:>8.2f} {float(sol.cost):>10.4g} {err:>9.2f} {att:>9.2f} "
            f"{turned:>7.0f}"
        )
    print(
        f"\n{'batched goto (iLQR)':<20} {'N':>5} {'compile s':>9} {'solve s':>8} {'problems/s':>11} {'mean final cm':>13}"
    )
    rng = np.random.default_rng(0)
    for n in args.batch:
        goals = np.c_[rng.uniform(-1, 1, (n, 2)), 1.0 + rng.uniform(-0.5, 0.5, (n, 1))]
        probs = [T.task("goto", model, params, goal=tuple(g), duration=0.6) for g in goals]
        batch = jax.tree.map(lambda *x: jnp.stack(x), *[p for p, _ in probs])
        us = jnp.stack([u for _, u in probs])
        r = compile_and_time(
            jax.vmap(lambda p, u: T.ilqr(model, params, p, u, iterations=30)[0]), (batch, us), args.repeats
        )
        err = np.linalg.norm(np.asarray(r["out"].states)[:, -1, :3] - goals, axis=-1).mean() * 100
        rows.append(
            {
                "case": "goto-batch",
                "n": n,
                "compile_s": r["compile_s"],
                "run_s": r["run_s"],
                "problems_per_s": n / r["run_s"],
                "mean_final_error_cm": float(err),
            }
        )
        print(f"{'':<20} {n:>5} {r['compile_s']:>9.1f} {r['run_s']:>8.2f} {n / r['run_s']:>11.1f} {err:>13.2f}")
    write_json(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
