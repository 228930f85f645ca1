"""Vehicle-steps per second of the batched simulator, compile time apart.

Workload: N Crazyflie 2.1 vehicles, each with its own parameters (mass, C_F,
inertia jittered by ±10 %), its own initial tilt and body rates, and its own
held rotor command near hover, float32,
motor lag and drag on, quaternion formulation, dt = 2 ms. Only the final state
is kept (no trajectory stored), so the number measures the dynamics. The
model is ``quadjax.specialize``d to the preset's parameters (diagonal drag,
quadratic thrust), as ``quadjax.simulate`` does at the top level; a second
table times the general path (full 3x3 drag matrix, polynomial thrust) at
N = 4096, then the public ``step`` inside a user's ``lax.scan`` and the
closed loop (``rollout_controlled`` with the cascaded PID), also at N = 4096.
The last two columns: XLA's count of one batched step's arithmetic operations
per vehicle (``cost_analysis``) and the rate the row reaches in them, against
the CPU's arithmetic limit (cores x vector lanes x pipes x clock; see
docs/performance.md). ``--max-isa AVX2`` runs the code an AVX2 CPU gets.

    python benchmarks/throughput.py [--n 1 256 4096 65536] [--integrators euler rk4] [--devices 2] [--max-isa AVX2]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import platform

import jax
import jax.numpy as jnp
import numpy as np
from _common import add_xla_arguments, apply_xla_arguments, compile_and_time, compiler_options, write_json

import quadjax as qj


def make_batch(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    base = qj.preset("crazyflie21", dtype=jnp.float32)
    params = qj.broadcast_params(base, n)
    j = lambda shape=(): jnp.asarray(1.0 + 0.1 * rng.uniform(-1, 1, (n,) + shape), jnp.float32)
    params = params.replace(
        mass=params.mass * j(), thrust_coef=params.thrust_coef * j(), inertia=params.inertia * j((3,))
    )
    model = qj.Model()
    euler = jnp.asarray(np.radians(5.0) * rng.uniform(-1, 1, (n, 3)), jnp.float32)
    omega = jnp.asarray(0.1 * rng.uniform(-1, 1, (n, 3)), jnp.float32)
    states = jax.vmap(lambda p, e, w: qj.initial_state(model, p, euler=e, omega=w, dtype=jnp.float32))(
        params, euler, omega
    )
    # Balanced rotors, each vehicle 2 % above or below its hover command: every
    # vehicle climbs or sinks while tumbling slowly (bounded for any horizon).
    hover = jax.vmap(qj.hover_command)(params)
    commands = (hover * jnp.asarray(1.0 + 0.02 * rng.uniform(-1, 1, n), jnp.float32))[:, None] * jnp.ones(
        (1, 4), jnp.float32
    )
    return params, states, commands


def step_ops(model, params, states, commands, options: dict) -> float | None:
    """XLA's count of the arithmetic operations (``cost_analysis()["flops"]``: each add, multiply, divide
    or compare one, transcendentals apart) of one batched ``step``, per vehicle; None where the backend
    does not report it."""
    compiled = (
        jax.jit(jax.vmap(lambda p, s, u: qj.step(model, p, s, u, 0.002)))
        .lower(params, states, commands)
        .compile(compiler_options=options or None)
    )
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) and cost else cost
    flops = cost.get("flops") if isinstance(cost, dict) else None
    return None if flops is None else float(flops) / params.mass.shape[0]


def bench(
    integrator: str,
    n: int,
    steps: int,
    repeats: int = 3,
    motor_lag: bool = True,
    drag: bool = True,
    default_xla: bool = False,
    general: bool = False,
) -> dict:
    model = qj.Model(integrator=integrator, motor_lag=motor_lag, drag=drag)
    params, states, commands = make_batch(n)
    if not general:
        # What qj.simulate does by itself at the top level (here it runs inside
        # a jit, so it is asked for): the presets' diagonal drag and pure
        # quadratic thrust take the paths that read fewer arrays.
        model = qj.specialize(model, params)
    devices = len(jax.devices())
    if devices > 1 and n % devices == 0:
        mesh = qj.vehicle_mesh()
        params, states, commands = (qj.shard_vehicles(x, mesh) for x in (params, states, commands))
    else:
        devices = 1
    fn = lambda p, s, u: qj.simulate(model, p, s, u, 0.002, num_steps=steps, trajectory=False)
    options = compiler_options(model, default_xla)
    t = compile_and_time(fn, (params, states, commands), repeats, options)
    out, best, compile_s = t["out"], t["run_s"], t["compile_s"]
    assert np.isfinite(np.asarray(out.pos)).all(), "simulation produced NaN"
    ops = step_ops(model, params, states, commands, options) if devices == 1 else None
    return {
        "ops_per_step": ops,
        "gops_per_s": None if ops is None else n * steps / best * ops / 1e9,
        "integrator": integrator,
        "n": n,
        "steps": steps,
        "steps_per_s": n * steps / best,
        "compile_s": compile_s,
        "first_call_s": t["first_call_s"],
        "run_s": best,
        "motor_lag": motor_lag,
        "drag": drag,
        "drag_path": model.drag,
        "thrust_path": model.thrust,
        "devices": devices,
        "compiler_options": options,
    }


def bench_loop(api: str, integrator: str, n: int, steps: int, repeats: int = 3, default_xla: bool = False) -> dict:
    """A loop written around the public API at N vehicles, vmapped, final state only.

    ``api``: ``"step"``, the single-vehicle ``step`` inside a user's own
    ``lax.scan`` (as an env or MPC loop would call it); ``"closed_loop"``,
    ``rollout_controlled`` with the cascaded PID (believing each vehicle's own
    parameters) flying to (0, 0, 1).
    """
    params, states, commands = make_batch(n)
    model = qj.specialize(qj.Model(integrator=integrator), params)
    if api == "step":
        loop = lambda p, s, u: jax.lax.scan(lambda s, _: (qj.step(model, p, s, u, 0.002), None), s, None, length=steps)[
            0
        ]
        args = (params, states, commands)
    else:
        ctrl = qj.cascaded_pid(model)
        sp = qj.setpoint(pos=(0.0, 0.0, 1.0), dtype=jnp.float32)
        loop = lambda p, s: qj.rollout_controlled(model, p, s, ctrl, sp, 0.002, steps, trajectory=False)[0]
        args = (params, states)
    t = compile_and_time(jax.vmap(loop), args, repeats, compiler_options(model, default_xla))
    assert np.isfinite(np.asarray(t["out"].pos)).all(), f"{api} loop produced NaN"
    best, compile_s = t["run_s"], t["compile_s"]
    return {
        "integrator": integrator,
        "n": n,
        "steps": steps,
        "steps_per_s": n * steps / best,
        "compile_s": compile_s,
        "run_s": best,
        "api": api,
        "devices": 1,
        "drag_path": model.drag,
        "thrust_path": model.thrust,
    }


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[1, 256, 4096, 65536])
    parser.add_argument("--integrators", nargs="+", default=["euler", "rk4"])
    parser.add_argument("--work", type=float, default=2e7, help="vehicle-steps per timed run (default: %(default)g)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="write the records to this file")
    add_xla_arguments(parser)
    args = parser.parse_args(argv)
    apply_xla_arguments(args)
    dev = jax.devices()[0]
    print(
        f"quadjax throughput: jax {jax.__version__}, {dev.platform} ({getattr(dev, 'device_kind', '')}), "
        f"{platform.processor() or platform.machine()}, float32, motor lag + drag on, dt = 2 ms"
    )
    print(
        f"{'integrator':>10} {'N':>8} {'steps':>7} {'M veh-steps/s':>14} {'compile s':>10} {'run s':>8} {'devices':>8}"
        f" {'ops/step':>9} {'G ops/s':>8}"
    )
    records = []

    def row(r: dict, note: str = "") -> None:
        records.append(r)
        print(
            f"{r['integrator']:>10} {r['n']:>8} {r['steps']:>7} {r['steps_per_s'] / 1e6:>14.2f} {r['compile_s']:>10.2f} "
            f"{r['run_s']:>8.4f} {r['devices']:>8}"
            + (f" {r['ops_per_step']:>9.0f} {r['gops_per_s']:>8.1f}" if r.get("ops_per_step") else f" {'':>9} {'':>8}")
            + note,
            flush=True,
        )

    for integrator in args.integrators:
        for n in args.n:
            steps = int(max(50, min(5000, args.work // n)))
            row(bench(integrator, n, steps, args.repeats, default_xla=args.default_xla))
    for integrator in args.integrators:
        row(
            bench(integrator, 4096, 1000, args.repeats, default_xla=args.default_xla, general=True),
            "  (general path: full drag matrix, polynomial thrust)",
        )
    for api, note in (
        ("step", "public step() in a user scan"),
        ("closed_loop", "closed loop: rollout_controlled, cascaded PID"),
    ):
        for integrator in args.integrators:
            row(bench_loop(api, integrator, 4096, 500, args.repeats, default_xla=args.default_xla), f"  ({note})")
    write_json(args.json, {"device": str(dev), "jax": jax.__version__, "records": records})
    return records


if __name__ == "__main__":
    main()
