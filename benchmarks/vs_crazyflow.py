"""quadjax against crazyflow on the same workload, in one process.

Workload (both simulators): first-principles quadrotor model with rotor-speed
(rpm) commands held near hover, rotor dynamics (motor lag), linear drag and
rotor gyroscopic/reaction torques, one drone per world, N worlds, explicit
Euler at 500 Hz, float32, on the same JAX device. crazyflow's drag matrix is
diagonal, its thrust quadratic and its parameters are shared by all worlds;
quadjax runs with per-vehicle parameters (the headline), with shared
parameters (exactly crazyflow's workload), both on the paths
``quadjax.specialize`` picks for these parameters (diagonal drag, quadratic
thrust: what ``quadjax.simulate`` does by itself at the top level), and with
per-vehicle parameters on the general path (full 3x3 drag matrix, polynomial
thrust) for reference.
Compile time is reported apart; the timed number is the best of repeats with
``block_until_ready``.

Needs the optional peer: ``pip install -e '.[peers]'`` (crazyflow 0.4.0).

    python benchmarks/vs_crazyflow.py [--n 4096] [--steps 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np
from _common import add_xla_arguments, apply_xla_arguments, compile_and_time, compiler_options, write_json

import quadjax as qj


def run_quadjax(
    n: int, steps: int, repeats: int, mesh=None, general=False, shared_params=False, default_xla=False
) -> dict:
    model = qj.Model(integrator="euler", motor_lag=True, drag=True, gyroscopic=True)
    base = qj.preset("crazyflie21", dtype=jnp.float32).replace(rotor_inertia=jnp.asarray(3.893e-8, jnp.float32))
    rng = np.random.default_rng(0)
    params = qj.broadcast_params(base, n)
    j = lambda shape=(): jnp.asarray(1 + 0.05 * rng.uniform(-1, 1, (n,) + shape), jnp.float32)
    params = params.replace(
        mass=params.mass * j(), thrust_coef=params.thrust_coef * j(), inertia=params.inertia * j((3,))
    )
    states = jax.vmap(lambda p: qj.initial_state(model, p, dtype=jnp.float32))(params)
    commands = jnp.broadcast_to(jax.vmap(qj.hover_command)(params)[:, None], (n, 4)) * jnp.float32(1.001)
    if shared_params:  # one parameter set for the whole fleet, as crazyflow has
        params = base
    if not general:  # simulate runs inside the timed jit here, so the specialisation is asked for
        model = qj.specialize(model, params)
    if mesh is not None:
        states, commands = (qj.shard_vehicles(x, mesh) for x in (states, commands))
        if not shared_params:
            params = qj.shard_vehicles(params, mesh)
    options = compiler_options(model, default_xla)
    r = compile_and_time(
        lambda p, s, u: qj.simulate(model, p, s, u, 0.002, num_steps=steps, trajectory=False),
        (params, states, commands),
        repeats,
        options,
    )
    assert np.isfinite(np.asarray(r["out"].pos)).all()
    return {
        "steps_per_s": n * steps / r["run_s"],
        "run_s": r["run_s"],
        "compile_s": r["compile_s"],
        "drag_path": model.drag,
        "thrust_path": model.thrust,
        "shared_params": shared_params,
    }


def run_crazyflow(n: int, steps: int, repeats: int, mesh=None, options=None) -> dict:
    """crazyflow's own jitted step loop; ``options`` compiles it with the given XLA options instead of the defaults."""
    from crazyflow.control import Control
    from crazyflow.dynamics import Dynamics
    from crazyflow.sim import Sim
    from crazyflow.sim.integration import Integrator

    sim = Sim(
        n_worlds=n,
        n_drones=1,
        dynamics=Dynamics.first_principles,
        control=Control.rotor_vel,
        integrator=Integrator.euler,
        freq=500,
        device=jax.devices()[0].platform,
        mesh=mesh,
    )
    sim.reset()
    p = sim.data.params
    mass, g = float(np.asarray(p.mass).ravel()[0]), 9.81
    k0, k1, k2 = (float(c) for c in np.asarray(p.rpm2thrust).ravel())
    hover = (-k1 + np.sqrt(k1 * k1 - 4 * k2 * (k0 - mass * g / 4))) / (2 * k2)
    cmd = np.full((n, 1, 4), 1.001 * hover, np.float32)
    if mesh is not None:
        from jax.sharding import NamedSharding, PartitionSpec

        cmd = jax.device_put(cmd, NamedSharding(mesh, PartitionSpec(mesh.axis_names[0])))
    sim.rotor_vel_control(cmd)
    step = sim._step
    r = compile_and_time(lambda d: step(d, n_steps=steps), (sim.data,), repeats, options)
    assert np.isfinite(np.asarray(r["out"].states.pos)).all()
    return {"steps_per_s": n * steps / r["run_s"], "run_s": r["run_s"], "compile_s": r["compile_s"]}


def gradient_quadjax(n: int, steps: int, repeats: int) -> dict:
    """Loss on the final positions after ``steps`` held commands; gradient w.r.t. the (n, 4) commands."""
    base = qj.preset("crazyflie21", dtype=jnp.float32).replace(rotor_inertia=jnp.asarray(3.893e-8, jnp.float32))
    model = qj.specialize(qj.Model(integrator="euler", motor_lag=True, drag=True, gyroscopic=True), base)
    states = jax.vmap(lambda _: qj.initial_state(model, base, dtype=jnp.float32))(jnp.arange(n))
    u0 = jnp.full((n, 4), 1.001 * qj.hover_command(base), jnp.float32)

    def loss(u):
        final = qj.simulate(model, base, states, u, 0.002, num_steps=steps, trajectory=False)
        return jnp.mean(jnp.sum(final.pos**2, -1))

    fwd = compile_and_time(loss, (u0,), repeats)
    rev = compile_and_time(jax.grad(loss), (u0,), repeats)
    assert np.isfinite(np.asarray(rev["out"])).all()
    return {"forward_s": fwd["run_s"], "reverse_s": rev["run_s"], "compile_reverse_s": rev["compile_s"]}


def gradient_crazyflow(n: int, steps: int, repeats: int) -> dict:
    from crazyflow.control import Control
    from crazyflow.dynamics import Dynamics
    from crazyflow.sim import Sim
    from crazyflow.sim.functional import rotor_vel_control
    from crazyflow.sim.integration import Integrator

    sim = Sim(
        n_worlds=n,
        n_drones=1,
        dynamics=Dynamics.first_principles,
        control=Control.rotor_vel,
        integrator=Integrator.euler,
        freq=500,
        device=jax.devices()[0].platform,
    )
    sim.reset()
    p = sim.data.params
    mass = float(np.asarray(p.mass).ravel()[0])
    k0, k1, k2 = (float(c) for c in np.asarray(p.rpm2thrust).ravel())
    hover = (-k1 + np.sqrt(k1 * k1 - 4 * k2 * (k0 - mass * 9.81 / 4))) / (2 * k2)
    data, step = sim.data, sim._step
    u0 = jnp.full((n, 1, 4), 1.001 * hover, jnp.float32)

    def loss(u):
        d = step(rotor_vel_control(data, u), n_steps=steps)
        return jnp.mean(jnp.sum(d.states.pos**2, -1))

    fwd = compile_and_time(loss, (u0,), repeats)
    rev = compile_and_time(jax.grad(loss), (u0,), repeats)
    assert np.isfinite(np.asarray(rev["out"])).all()
    return {"forward_s": fwd["run_s"], "reverse_s": rev["run_s"], "compile_reverse_s": rev["compile_s"]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json")
    parser.add_argument("--grad-n", type=int, default=1024, help="worlds for the gradient comparison (0 skips it)")
    parser.add_argument("--grad-steps", type=int, default=1000)
    add_xla_arguments(parser)  # with --devices > 1 both simulators shard their worlds
    args = parser.parse_args(argv)
    apply_xla_arguments(args)
    try:
        import crazyflow  # noqa: F401
    except ImportError:
        print(
            "vs_crazyflow: crazyflow is not installed; install the peers extra: pip install -e '.[peers]'",
            file=sys.stderr,
        )
        raise SystemExit(2) from None
    dev = jax.devices()[0]
    ndev = len(jax.devices())
    print(
        f"quadjax vs crazyflow: N = {args.n}, {args.steps} Euler steps at 500 Hz, float32, jax {jax.__version__} "
        f"on {ndev} {dev.platform} device(s)"
    )
    cf_mesh = qx_mesh = None
    if ndev > 1:
        from crazyflow.sim.sharding import world_mesh

        cf_mesh = world_mesh(jax.devices())
        qx_mesh = qj.vehicle_mesh()
    euler_options = compiler_options(qj.Model(integrator="euler"), args.default_xla)
    cf = run_crazyflow(args.n, args.steps, args.repeats, cf_mesh)
    # crazyflow compiled with the options quadjax uses for itself, so the ratio is not a compiler setting
    cf_same = run_crazyflow(args.n, args.steps, args.repeats, cf_mesh, euler_options) if euler_options else cf
    qx = run_quadjax(args.n, args.steps, args.repeats, qx_mesh, default_xla=args.default_xla)
    qx_shared = run_quadjax(args.n, args.steps, args.repeats, qx_mesh, shared_params=True, default_xla=args.default_xla)
    qx_general = run_quadjax(args.n, args.steps, args.repeats, qx_mesh, general=True, default_xla=args.default_xla)
    cf_best = max(cf["steps_per_s"], cf_same["steps_per_s"])
    ratio = qx["steps_per_s"] / cf["steps_per_s"]
    print(f"quadjax's XLA options: {euler_options}")
    print(f"{'simulator':>50} {'M veh-steps/s':>14} {'run s':>8} {'compile s':>10} {'ratio':>6} {'vs best cf':>10}")
    rows = (
        ("crazyflow (shared params), its own compile", cf),
        ("crazyflow (shared params), quadjax's XLA options", cf_same),
        ("quadjax (per-vehicle params)", qx),
        ("quadjax (shared params: crazyflow's workload)", qx_shared),
        ("quadjax (per-vehicle, general path: 3x3 drag)", qx_general),
    )
    for name, r in rows:
        print(
            f"{name:>50} {r['steps_per_s'] / 1e6:>14.2f} {r['run_s']:>8.4f} {r['compile_s']:>10.2f} "
            f"{r['steps_per_s'] / cf['steps_per_s']:>6.2f} {r['steps_per_s'] / cf_best:>10.2f}"
        )
    print(
        f"ratio quadjax / crazyflow: {ratio:.2f} (per-vehicle), {qx_shared['steps_per_s'] / cf['steps_per_s']:.2f} "
        f"(shared: crazyflow's workload), {qx_general['steps_per_s'] / cf['steps_per_s']:.2f} (general path); "
        f"against crazyflow's faster compile: {qx['steps_per_s'] / cf_best:.2f}, {qx_shared['steps_per_s'] / cf_best:.2f}, "
        f"{qx_general['steps_per_s'] / cf_best:.2f}"
    )
    grads = {}
    if args.grad_n:
        grads = {
            "crazyflow": gradient_crazyflow(args.grad_n, args.grad_steps, args.repeats),
            "quadjax": gradient_quadjax(args.grad_n, args.grad_steps, args.repeats),
        }
        print(
            f"reverse-mode gradient of a final-position loss w.r.t. the held commands, {args.grad_n} worlds x "
            f"{args.grad_steps} steps:"
        )
        for name, r in grads.items():
            print(
                f"{name:>10}: forward {r['forward_s']:.4f} s, reverse {r['reverse_s']:.4f} s "
                f"({r['reverse_s'] / r['forward_s']:.1f}x forward)"
            )
        grads["ratio_reverse"] = grads["crazyflow"]["reverse_s"] / grads["quadjax"]["reverse_s"]
        print(f"quadjax reverse mode is {grads['ratio_reverse']:.1f}x faster")
    result = {
        "quadjax": qx,
        "crazyflow": cf,
        "ratio": ratio,
        "gradients": grads,
        "compiler_options": euler_options,
        "crazyflow_same_options": cf_same,
        "ratio_vs_best_crazyflow": qx["steps_per_s"] / cf_best,
        "quadjax_shared_params": qx_shared,
        "ratio_shared_params": qx_shared["steps_per_s"] / cf["steps_per_s"],
        "quadjax_general_path": qx_general,
        "ratio_general_path": qx_general["steps_per_s"] / cf["steps_per_s"],
        "n": args.n,
        "steps": args.steps,
        "devices": ndev,
        "device": str(dev),
        "jax": jax.__version__,
    }
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
