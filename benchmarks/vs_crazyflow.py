"""quadjax against crazyflow on the same workload, in one process.

Workload (both simulators): first-principles quadrotor model with rotor-speed
(rpm) commands held near hover, rotor dynamics (motor lag), linear drag and
rotor gyroscopic/reaction torques, one drone per world, N worlds, explicit
Euler at 500 Hz, float32, on the same JAX device. quadjax additionally gives
every vehicle its own parameters (crazyflow's are shared by all worlds).
Compile time is reported apart; the timed number is the best of repeats with
``block_until_ready``.

Needs the optional peer: ``pip install -e '.[peers]'`` (crazyflow 0.4.0).

    python benchmarks/vs_crazyflow.py [--n 4096] [--steps 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import quadjax as qj


def best_of(fn, args, repeats):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, out


def run_quadjax(n: int, steps: int, repeats: int, mesh=None) -> dict:
    model = qj.Model(integrator="euler", motor_lag=True, drag=True, gyroscopic=True)
    base = qj.preset("crazyflie21", dtype=jnp.float32).replace(rotor_inertia=jnp.asarray(3.893e-8, jnp.float32))
    rng = np.random.default_rng(0)
    params = qj.broadcast_params(base, n)
    j = lambda shape=(): jnp.asarray(1 + 0.05 * rng.uniform(-1, 1, (n,) + shape), jnp.float32)
    params = params.replace(mass=params.mass * j(), thrust_coef=params.thrust_coef * j(), inertia=params.inertia * j((3,)))
    states = jax.vmap(lambda p: qj.initial_state(model, p, dtype=jnp.float32))(params)
    commands = jnp.broadcast_to(jax.vmap(qj.hover_command)(params)[:, None], (n, 4)) * jnp.float32(1.001)
    if mesh is not None:
        params, states, commands = (qj.shard_vehicles(x, mesh) for x in (params, states, commands))
    fn = jax.jit(lambda p, s, u: qj.simulate(model, p, s, u, 0.002, num_steps=steps, trajectory=False))
    t0 = time.perf_counter()
    compiled = fn.lower(params, states, commands).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(params, states, commands))
    t, out = best_of(compiled, (params, states, commands), repeats)
    assert np.isfinite(np.asarray(out.pos)).all()
    return {"steps_per_s": n * steps / t, "run_s": t, "compile_s": compile_s}


def run_crazyflow(n: int, steps: int, repeats: int, mesh=None) -> dict:
    from crazyflow.control import Control
    from crazyflow.dynamics import Dynamics
    from crazyflow.sim import Sim
    from crazyflow.sim.integration import Integrator

    sim = Sim(n_worlds=n, n_drones=1, dynamics=Dynamics.first_principles, control=Control.rotor_vel,
              integrator=Integrator.euler, freq=500, device=jax.devices()[0].platform, mesh=mesh)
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
    data = sim.data
    t0 = time.perf_counter()
    compiled = jax.jit(lambda d: step(d, n_steps=steps)).lower(data).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(data))
    t, out = best_of(compiled, (data,), repeats)
    assert np.isfinite(np.asarray(out.states.pos)).all()
    return {"steps_per_s": n * steps / t, "run_s": t, "compile_s": compile_s}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json")
    parser.add_argument("--default-xla", action="store_true", help="do not apply quadjax.xla_cpu.tune()")
    parser.add_argument("--devices", type=int, default=1,
                        help="split the CPU into this many XLA devices; both simulators shard their worlds over them")
    args = parser.parse_args(argv)
    if not args.default_xla:
        qj.xla_cpu.tune(host_devices=args.devices if args.devices > 1 else None)
    elif args.devices > 1:
        import os

        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}").strip()
    import os

    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    try:
        import crazyflow  # noqa: F401
    except ImportError:
        print("vs_crazyflow: crazyflow is not installed; install the peers extra: pip install -e '.[peers]'", file=sys.stderr)
        raise SystemExit(2)
    dev = jax.devices()[0]
    ndev = len(jax.devices())
    print(f"quadjax vs crazyflow: N = {args.n}, {args.steps} Euler steps at 500 Hz, float32, jax {jax.__version__} "
          f"on {ndev} {dev.platform} device(s)")
    cf_mesh = qx_mesh = None
    if ndev > 1:
        from crazyflow.sim.sharding import world_mesh

        cf_mesh = world_mesh(jax.devices())
        qx_mesh = qj.vehicle_mesh()
    cf = run_crazyflow(args.n, args.steps, args.repeats, cf_mesh)
    qx = run_quadjax(args.n, args.steps, args.repeats, qx_mesh)
    ratio = qx["steps_per_s"] / cf["steps_per_s"]
    print(f"{'simulator':>10} {'M veh-steps/s':>14} {'run s':>8} {'compile s':>10}")
    for name, r in (("crazyflow", cf), ("quadjax", qx)):
        print(f"{name:>10} {r['steps_per_s'] / 1e6:>14.2f} {r['run_s']:>8.4f} {r['compile_s']:>10.2f}")
    print(f"ratio quadjax / crazyflow: {ratio:.2f}")
    result = {"quadjax": qx, "crazyflow": cf, "ratio": ratio, "n": args.n, "steps": args.steps, "devices": ndev, "device": str(dev), "jax": jax.__version__}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
