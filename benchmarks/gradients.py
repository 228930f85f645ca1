"""Cost of gradients through long rollouts, each timed against the forward pass.

Workload: 1024 Crazyflie 2.1 vehicles x 1000 steps (dt = 2 ms), float32, motor
lag and drag on, each vehicle with its own command sequence. The scalar loss is
the mean squared distance to a target over the whole trajectory plus a small
body-rate penalty. Timed (compile apart, best of repeats, block_until_ready):

* forward: the loss alone;
* reverse wrt commands: ``jax.grad`` with respect to all 1024 x 1000 x 4 commands;
* reverse / forward wrt 5 parameters: the gradient with respect to relative
  scales of C_F, C_M, Ixx, Iyy, Izz (shared by the fleet, as in system
  identification), by ``jax.grad`` and by ``jax.jacfwd`` (5 tangents);
* the same reverse pass with ``jax.checkpoint`` on the scan body.

    python benchmarks/gradients.py [--n 1024] [--steps 1000] [--integrator euler] [--json out.json]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from _common import apply_xla_arguments, compile_and_time, compiler_options, write_json

import quadjax as qj

PARAM_NAMES = ("C_F", "C_M", "Ixx", "Iyy", "Izz")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--integrator", default="euler")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json")
    parser.add_argument(
        "--default-xla",
        action="store_true",
        help="do not apply quadjax.tune_cpu() nor quadjax's per-compilation options",
    )
    args = parser.parse_args(argv)
    args.devices = 1
    apply_xla_arguments(args)

    params = qj.preset("crazyflie21", dtype=jnp.float32)
    # The paths the preset allows (diagonal drag, quadratic thrust), as simulate picks at the top level;
    # under grad it cannot look at the values, so they are asked for here. None of the five
    # differentiated parameters is among the terms this leaves out.
    model = qj.specialize(qj.Model(integrator=args.integrator), params)
    n, steps, dt = args.n, args.steps, 0.002
    rng = np.random.default_rng(0)
    states = jax.vmap(lambda e: qj.initial_state(model, params, euler=e, dtype=jnp.float32))(
        jnp.asarray(np.radians(5) * rng.uniform(-1, 1, (n, 3)), jnp.float32)
    )
    hover = float(qj.hover_command(params))
    commands = jnp.asarray(hover * (1 + 0.01 * rng.normal(size=(n, steps, 4))), jnp.float32)
    target = jnp.asarray([0.0, 0.0, 0.1], jnp.float32)

    def loss_from(p, u, checkpoint=False):
        traj = qj.simulate(model, p, states, u, dt, checkpoint=checkpoint)
        return jnp.mean(jnp.sum((traj.pos - target[None, None]) ** 2, -1)) + 1e-3 * jnp.mean(jnp.sum(traj.omega**2, -1))

    def scaled(theta):
        return params.replace(
            thrust_coef=params.thrust_coef * theta[0],
            moment_coef=params.moment_coef * theta[1],
            inertia=params.inertia * theta[2:5],
        )

    theta = jnp.ones(5, jnp.float32)
    cases = {
        "forward": (lambda u: loss_from(params, u), (commands,)),
        "reverse_commands": (jax.grad(lambda u: loss_from(params, u)), (commands,)),
        "reverse_commands_checkpoint": (jax.grad(lambda u: loss_from(params, u, checkpoint=True)), (commands,)),
        "reverse_params5": (jax.grad(lambda th: loss_from(scaled(th), commands)), (theta,)),
        "forward_params5": (jax.jacfwd(lambda th: loss_from(scaled(th), commands)), (theta,)),
    }
    dev = jax.devices()[0]
    print(
        f"quadjax gradients: {n} vehicles x {steps} steps, {args.integrator}, float32, motor lag + drag, "
        f"jax {jax.__version__} on {dev.platform}"
    )
    print(f"{'case':>28} {'time s':>9} {'x forward':>10} {'compile s':>10}")
    records = {}
    fwd = None
    options = compiler_options(model, args.default_xla)
    for name, (fn, fargs) in cases.items():
        r = compile_and_time(fn, fargs, args.repeats, options)
        t, c, out = r["run_s"], r["compile_s"], r["out"]
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(out)), name
        fwd = t if name == "forward" else fwd
        records[name] = {"time_s": t, "ratio_to_forward": t / fwd, "compile_s": c}
        print(f"{name:>28} {t:>9.4f} {t / fwd:>10.1f} {c:>10.2f}", flush=True)
    g_rev = np.asarray(jax.jit(cases["reverse_params5"][0])(theta))
    g_fwd = np.asarray(jax.jit(cases["forward_params5"][0])(theta))
    print(
        f"  d loss / d log(theta) for {PARAM_NAMES}: reverse {np.array2string(g_rev, precision=4)}, "
        f"forward {np.array2string(g_fwd, precision=4)}"
    )
    result = {
        "n": n,
        "steps": steps,
        "integrator": args.integrator,
        "device": str(dev),
        "cases": records,
        "compiler_options": options,
    }
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
