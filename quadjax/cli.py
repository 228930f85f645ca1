"""The ``quadjax`` command line.

    quadjax simulate --preset crazyflie21 --num 1024 --duration 4 --plot out/fleet.png --out out/fleet.npz
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np


def _floats(text: str, n: int, name: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} = {text!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{name} = {text!r}: expected {n} comma-separated numbers, got {len(vals)}")
    return vals


def _positive(kind):
    def parse(text: str):
        v = kind(text)
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    from quadjax.integrators import INTEGRATORS
    from quadjax.layouts import LAYOUTS
    from quadjax.model import FORMULATIONS
    from quadjax.params import PRESETS

    parser = argparse.ArgumentParser(prog="quadjax", description="A differentiable, batched quadrotor simulator in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="fly a batch of vehicles to a set-point with the cascaded PID (or open loop)")
    sim.add_argument("--preset", default="crazyflie21", choices=sorted(PRESETS), help="vehicle parameters (default: %(default)s)")
    sim.add_argument("--num", "-n", type=_positive(int), default=256, help="number of vehicles (default: %(default)s)")
    sim.add_argument("--duration", type=_positive(float), default=4.0, help="seconds to simulate (default: %(default)s)")
    sim.add_argument("--dt", type=_positive(float), default=0.002, help="time step in seconds (default: %(default)s)")
    sim.add_argument("--integrator", default="rk4", choices=INTEGRATORS, help="(default: %(default)s)")
    sim.add_argument("--formulation", default="quaternion", choices=FORMULATIONS, help="(default: %(default)s)")
    sim.add_argument("--layout", default="x", choices=sorted(LAYOUTS), help="rotor layout (default: %(default)s)")
    sim.add_argument("--controller-setpoint", default="0,0,1", metavar="X,Y,Z",
                     help="set-point in metres, world frame, z up (default: %(default)s)")
    sim.add_argument("--open-loop", action="store_true", help="hold the hover command instead of running the controller")
    sim.add_argument("--spread", type=float, default=0.5, help="initial position spread around the set-point, m (default: %(default)s)")
    sim.add_argument("--tilt", type=float, default=20.0, help="initial attitude spread, degrees (default: %(default)s)")
    sim.add_argument("--param-spread", type=float, default=0.1,
                     help="relative per-vehicle spread of mass, C_F, C_M, inertia (default: %(default)s)")
    sim.add_argument("--no-motor-lag", action="store_true", help="rotors follow commands instantly")
    sim.add_argument("--no-drag", action="store_true", help="no linear drag")
    sim.add_argument("--x64", action="store_true", help="simulate in float64 (default float32)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    sim.add_argument("--devices", type=_positive(int), default=1,
                     help="split the CPU into this many XLA devices and shard the vehicles over them; "
                          "on a multi-core CPU, one per core is fastest (default: %(default)s)")
    sim.add_argument("--record-every", type=_positive(int), default=10, help="keep every k-th step in the output (default: %(default)s)")
    sim.add_argument("--out", type=Path, help="write the trajectories to this NPZ file")
    sim.add_argument("--plot", type=Path, help="save a plot of the trajectories to this image file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "simulate":
        try:
            setpoint = _floats(args.controller_setpoint, 3, "--controller-setpoint")
        except argparse.ArgumentTypeError as e:
            parser.error(str(e))
        return simulate_command(args, setpoint)
    parser.error(f"unknown command {args.command!r}")
    return 2


def simulate_command(args: argparse.Namespace, setpoint: tuple[float, float, float]) -> int:
    from quadjax import xla_cpu

    xla_cpu.tune(host_devices=args.devices if args.devices > 1 else None)  # before the first computation
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj

    num_steps = int(round(args.duration / args.dt))
    num_steps -= num_steps % args.record_every
    if num_steps < args.record_every:
        raise SystemExit(f"quadjax simulate: --duration {args.duration} s is shorter than one recorded step")
    dtype = jnp.float64 if args.x64 else jnp.float32
    model = qj.Model(layout=args.layout, formulation=args.formulation, integrator=args.integrator,
                     motor_lag=not args.no_motor_lag, drag=not args.no_drag)
    nominal = qj.preset(args.preset, dtype=dtype)
    n = args.num
    rng = np.random.default_rng(args.seed)

    def jitter(x, shape=()):
        return x * (1.0 + args.param_spread * rng.uniform(-1.0, 1.0, (n,) + shape)).astype(np.asarray(x).dtype)

    params = qj.broadcast_params(nominal, n)
    params = params.replace(mass=jitter(params.mass[0]), thrust_coef=jitter(params.thrust_coef[0]),
                            moment_coef=jitter(params.moment_coef[0]), inertia=jnp.asarray(jitter(np.asarray(nominal.inertia), (3,))))
    qj.validate_params(params)

    sp = np.asarray(setpoint)
    pos0 = sp + args.spread * rng.uniform(-1, 1, (n, 3))
    euler0 = np.radians(args.tilt) * rng.uniform(-1, 1, (n, 3))
    states = jax.vmap(lambda p, e, prm: qj.initial_state(model, prm, pos=p, euler=e, dtype=dtype))(
        jnp.asarray(pos0, dtype), jnp.asarray(euler0, dtype), params)
    target = qj.setpoint(pos=setpoint, dtype=dtype)

    if args.open_loop:
        hover = qj.hover_command(nominal, model.num_rotors)
        commands = jnp.full((n, model.num_rotors), hover, dtype)

        def run(params, states):
            def one(p, s, u):
                def chunk(s, _):
                    s = qj.rollout(model, p, s, u, args.dt, num_steps=args.record_every, trajectory=False)
                    return s, s
                _, traj = jax.lax.scan(chunk, s, None, length=num_steps // args.record_every)
                return traj, jnp.broadcast_to(u, (num_steps // args.record_every, model.num_rotors))
            return jax.vmap(one)(params, states, commands)
    else:
        controller = qj.cascaded_pid(model)

        def run(params, states):
            def one(p, s):
                traj, u, _ = qj.rollout_controlled(model, p, s, controller, target, args.dt, num_steps,
                                                   controller_params=nominal, record_every=args.record_every)
                return traj, u
            return jax.vmap(one)(params, states)

    run = jax.jit(run)
    ndev = len(jax.devices())
    if ndev > 1 and n % ndev == 0:
        mesh = qj.vehicle_mesh()
        params, states = qj.shard_vehicles(params, mesh), qj.shard_vehicles(states, mesh)
    t0 = time.perf_counter()
    compiled = run.lower(params, states).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj, cmds = jax.block_until_ready(compiled(params, states))
    run_s = time.perf_counter() - t0

    traj = qj.to_quaternion_state(traj)
    pos = np.asarray(traj.pos)  # (n, T, 3)
    err = np.linalg.norm(pos - sp, axis=-1)
    t = args.dt * args.record_every * np.arange(1, pos.shape[1] + 1)
    final = err[:, -1]
    print(f"quadjax simulate: {n} x {args.preset} ({model.layout.name} layout, {model.formulation}, {args.integrator}, "
          f"dt={args.dt:g} s, {num_steps} steps, {'open loop' if args.open_loop else 'cascaded PID'})")
    print(f"  compile {compile_s:.2f} s, run {run_s:.3f} s: {n * num_steps / run_s / 1e6:.2f} M vehicle-steps/s "
          f"on {len(states.pos.sharding.device_set)} device(s)")
    print(f"  distance to set-point {tuple(setpoint)} m: start mean {np.linalg.norm(pos0 - sp, axis=-1).mean():.3f}, "
          f"final mean {final.mean():.4f}, median {np.median(final):.4f}, max {final.max():.4f}")
    print(f"  within 5 cm at the end: {np.mean(final < 0.05) * 100:.1f} %; any NaN: {bool(np.isnan(pos).any())}")
    print(f"  rotor commands: min {np.asarray(cmds).min():.0f}, max {np.asarray(cmds).max():.0f} {nominal.command_unit} "
          f"(limits {float(nominal.u_min):.0f}..{float(nominal.u_max):.0f})")

    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.out, t=t, pos=pos, vel=np.asarray(traj.vel), quat=np.asarray(traj.quat),
                            omega=np.asarray(traj.omega), rotor=np.asarray(traj.rotor), commands=np.asarray(cmds),
                            setpoint=sp, **{f"params_{k}": np.asarray(getattr(params, k)) for k in qj.params.FIELD_SHAPES})
        print(f"  wrote {args.out}")
    if args.plot:
        plot_fleet(args.plot, t, pos, err, sp, title=f"{n} x {args.preset}, {model.formulation}/{args.integrator}")
        print(f"  wrote {args.plot}")
    return 0


def plot_fleet(path: Path, t: np.ndarray, pos: np.ndarray, err: np.ndarray, setpoint: np.ndarray, title: str = "") -> None:
    """3-D paths of up to 48 vehicles and the distance to the set-point over time."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the install
        raise SystemExit("--plot needs matplotlib: pip install 'quadjax[plot]'") from e
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(min(48, pos.shape[0])):
        ax.plot(pos[i, :, 0], pos[i, :, 1], pos[i, :, 2], lw=0.8, alpha=0.8)
        ax.scatter(*pos[i, 0], s=6, color="k")
    ax.scatter(*setpoint, s=60, marker="*", color="r", label="set-point")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m] (up)")
    ax.set_title("paths (dots: starts)")
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    for q, style in [(50, "-"), (95, "--"), (100, ":")]:
        ax2.semilogy(t, np.maximum(np.percentile(err, q, axis=0), 1e-6), style, label=f"{q}th percentile" if q < 100 else "max")
    ax2.axhline(0.05, color="gray", lw=0.8)
    ax2.set_xlabel("time [s]"), ax2.set_ylabel("distance to set-point [m]")
    ax2.set_title(f"{pos.shape[0]} vehicles")
    ax2.legend()
    ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
