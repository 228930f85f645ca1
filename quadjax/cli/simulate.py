"""``quadjax simulate``: fly a batch of vehicles to a set-point with the cascaded PID (or open loop)."""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from quadjax.cli import simulate_checks, simulate_samples
from quadjax.cli.arguments import add_outputs, floats, in_range, positive
from quadjax.cli.plots import plot_dispersion, plot_fleet

__all__ = ["HELP", "add_arguments", "run", "simulate_command"]

HELP = "fly a batch of vehicles to a set-point with the cascaded PID (or open loop)"
DESCRIPTION = None


def add_arguments(sim: argparse.ArgumentParser) -> None:
    from quadjax.integrators import INTEGRATORS
    from quadjax.layouts import LAYOUTS
    from quadjax.model import FORMULATIONS
    from quadjax.params import PRESETS

    sim.add_argument(
        "--preset", default="crazyflie21", choices=sorted(PRESETS), help="vehicle parameters (default: %(default)s)"
    )
    sim.add_argument("--num", "-n", type=positive(int), default=256, help="number of vehicles (default: %(default)s)")
    sim.add_argument("--duration", type=positive(float), default=4.0, help="seconds to simulate (default: %(default)s)")
    sim.add_argument("--dt", type=positive(float), default=0.002, help="time step in seconds (default: %(default)s)")
    sim.add_argument("--integrator", default="rk4", choices=INTEGRATORS, help="(default: %(default)s)")
    sim.add_argument("--formulation", default="quaternion", choices=FORMULATIONS, help="(default: %(default)s)")
    sim.add_argument("--layout", default="x", choices=sorted(LAYOUTS), help="rotor layout (default: %(default)s)")
    sim.add_argument(
        "--controller-setpoint",
        default="0,0,1",
        metavar="X,Y,Z",
        help="set-point in metres, world frame, z up (default: %(default)s)",
    )
    sim.add_argument(
        "--open-loop", action="store_true", help="hold the hover command instead of running the controller"
    )
    sim.add_argument(
        "--ground",
        action="store_true",
        help="a ground plane at z = 0 (spring-damper contact with friction): vehicles land, slide and rest "
        "instead of falling through; needs --dt <= 0.003",
    )
    sim.add_argument(
        "--spread",
        type=in_range(0.0, math.inf),
        default=0.5,
        help="initial position spread around the set-point, m (default: %(default)s)",
    )
    sim.add_argument(
        "--tilt",
        type=in_range(0.0, 90.0),
        default=20.0,
        help="initial attitude spread, degrees (default: %(default)s)",
    )
    sim.add_argument(
        "--param-spread",
        type=in_range(0.0, 1.0),
        default=0.1,
        help="relative per-vehicle spread of mass, C_F, C_M, inertia (default: %(default)s)",
    )
    sim.add_argument("--no-motor-lag", action="store_true", help="rotors follow commands instantly")
    sim.add_argument("--no-drag", action="store_true", help="no linear drag")
    sim.add_argument("--x64", action="store_true", help="simulate in float64 (default float32)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    _add_processes(sim)
    sim.add_argument(
        "--record-every",
        type=positive(int),
        default=10,
        help="keep every k-th step in the output (default: %(default)s)",
    )
    sim.add_argument(
        "--tolerance",
        type=positive(float),
        default=0.05,
        help="closed loop: the run fails (exit 1) when the median final distance to the set-point is larger, "
        "m (default: %(default)s)",
    )
    simulate_samples.add_arguments(sim)
    add_outputs(
        sim,
        out="write the trajectories to this NPZ file",
        json="with --samples: write where the drawn sets end (the dispersion summary) to this JSON file",
        plot="save a plot of the trajectories to this image file",
    )


def _add_processes(sim: argparse.ArgumentParser) -> None:
    """The flags that split the fleet over devices and processes."""
    sim.add_argument(
        "--devices",
        type=positive(int),
        default=1,
        help="split the CPU into this many XLA devices and shard the vehicles over them; "
        "on a multi-core CPU, one per core is fastest (default: %(default)s)",
    )
    sim.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="one process of a multi-process run (one per host): process 0's address, the same on every "
        "process; with --num-processes and --process-id. Every process builds the same fleet (--seed) and "
        "flies its share of it on its own devices",
    )
    sim.add_argument("--num-processes", type=positive(int), help="with --coordinator: how many processes")
    sim.add_argument("--process-id", type=int, help="with --coordinator: this process's id, 0 .. N-1")
    sim.add_argument(
        "--distributed",
        action="store_true",
        help="a multi-process run whose coordinator, size and id JAX reads from the launcher (SLURM's srun, Open MPI)",
    )


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    try:
        setpoint = floats(args.controller_setpoint, 3, "--controller-setpoint")
    except argparse.ArgumentTypeError as e:
        parser.error(str(e))
    if args.samples and args.params is None:
        parser.error("--samples draws from an identified estimate: give it with --params ID.json")
    if args.json and not args.samples:
        parser.error("--json writes the dispersion of --samples; without --samples there is none")
    if args.commands and args.open_loop:
        parser.error("--commands flies a solution open loop already; leave out --open-loop")
    joined = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    if any(joined) and not all(joined):
        parser.error("--coordinator, --num-processes and --process-id go together (or --distributed alone)")
    if args.samples and (any(joined) or args.distributed):
        parser.error("--samples runs in one process (the drawn sets are compared with vehicle 0 there)")
    if all(joined) and args.distributed:
        parser.error("--distributed reads the coordinator from the launcher; leave out --coordinator")
    if all(joined) and not 0 <= args.process_id < args.num_processes:
        parser.error(f"--process-id {args.process_id}: expected 0 .. {args.num_processes - 1}")
    return simulate_command(args, setpoint)


def simulate_command(args: argparse.Namespace, setpoint: tuple[float, float, float]) -> int:
    from quadjax import tune_cpu

    tune_cpu(host_devices=args.devices if args.devices > 1 else None)  # before the first computation
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj

    if args.coordinator or args.distributed:  # before the first computation
        qj.distributed.initialize(args.coordinator, args.num_processes, args.process_id)

    solution = simulate_samples.load_solution(args) if args.commands else None
    if args.samples:
        args.num = args.samples + 1  # the identified vehicle first, then the drawn sets
    num_steps = _checked_steps(args)
    dtype = jnp.float64 if args.x64 else jnp.float32
    _check_ground(args, qj)
    model, nominal, params, states, pos0 = _fleet(args, qj, setpoint, dtype, solution)
    sp = np.asarray(setpoint)
    target = qj.setpoint(pos=setpoint, dtype=dtype)
    if solution is not None:
        run = jax.jit(simulate_samples.solution_runner(qj, model, solution, dtype))
    else:
        run = jax.jit(_runner(args, qj, model, nominal, target, num_steps, dtype))
    params, states = _shard(args, jax, qj, params, states)
    # the batched open-loop rollout is simulate's workload: compile it with simulate's options
    options = qj.compiler_options(model) if args.open_loop else {}
    t0 = time.perf_counter()
    compiled = run.lower(params, states).compile(compiler_options=options or None)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj, cmds = jax.block_until_ready(compiled(params, states))
    run_s = time.perf_counter() - t0

    traj = qj.to_quaternion_state(traj)
    if jax.process_count() > 1:  # the whole fleet's final distances here; the trajectories where they lie
        traj, cmds, params, pos0 = _this_process(args, qj, jnp, traj, cmds, params, pos0, setpoint, dtype)
    pos = np.asarray(traj.pos)  # (n, T, 3)
    err = np.linalg.norm(pos - sp, axis=-1)
    t = args.dt * args.record_every * np.arange(1, pos.shape[1] + 1)
    n, final = len(pos), err[:, -1]
    flown = "open loop" if args.open_loop else ("the solution's commands" if solution is not None else "cascaded PID")
    print(
        f"quadjax simulate: {n} x {args.params or args.preset} ({model.layout.name} layout, {model.formulation}, "
        f"{args.integrator}, dt={args.dt:g} s, {num_steps} steps, {flown})"
    )
    print(
        f"  compile {compile_s:.2f} s, run {run_s:.3f} s: {n * num_steps / run_s / 1e6:.2f} M vehicle-steps/s "
        f"on {len(states.pos.sharding.device_set)} device(s)"
    )
    print(
        f"  distance to set-point {tuple(setpoint)} m: start mean {np.linalg.norm(pos0 - sp, axis=-1).mean():.3f}, "
        f"final mean {final.mean():.4f}, median {np.median(final):.4f}, max {final.max():.4f}"
    )
    print(f"  within 5 cm at the end: {np.mean(final < 0.05) * 100:.1f} %; any NaN: {bool(np.isnan(pos).any())}")
    if args.samples:  # crashes of drawn sets are the answer, not a failure of the run
        simulate_samples.report(args, traj, sp)
        failure = None
    else:
        failure = simulate_checks.fleet_failure(
            args, qj, model, nominal, target, sp, traj, err, t, dtype, solution is not None
        )
    print(
        f"  rotor commands: min {np.asarray(cmds).min():.0f}, max {np.asarray(cmds).max():.0f} {nominal.command_unit} "
        f"(limits {float(nominal.u_min):.0f}..{float(nominal.u_max):.0f})"
    )
    _write(args, qj, model, params, t, pos, err, sp, traj, cmds)
    if failure:
        print(f"quadjax simulate: {failure}", file=sys.stderr)
        return 1
    return 0


def _check_ground(args: argparse.Namespace, qj) -> None:
    """--ground needs a step the contact integrates stably."""
    # The default contact's stable RK4 step (3.3 ms), rounded down to whole milliseconds.
    max_dt = math.floor(qj.model.Ground().max_stable_dt * 1e3) / 1e3
    if args.ground and args.dt > max_dt:
        raise SystemExit(
            f"quadjax simulate: --ground with --dt {args.dt:g} s: the contact (30 Hz, damping ratio 2) needs "
            f"--dt <= {max_dt:g} s to integrate stably"
        )


def _shard(args: argparse.Namespace, jax, qj, params, states) -> tuple:
    """The fleet sharded over the devices where it splits evenly (it must, over several processes)."""
    ndev = len(jax.devices())
    if jax.process_count() > 1 and args.num % ndev:
        raise SystemExit(
            f"quadjax simulate: --num {args.num} vehicles cannot be split evenly over the {ndev} devices of the "
            f"{jax.process_count()} processes; use a multiple of {ndev}"
        )
    if ndev > 1 and args.num % ndev == 0:
        mesh = qj.vehicle_mesh()
        params, states = qj.shard_vehicles(params, mesh), qj.shard_vehicles(states, mesh)
    return params, states


def _this_process(args, qj, jnp, traj, cmds, params, pos0, setpoint, dtype) -> tuple:
    """A multi-process run: print the whole fleet's final distances (gathered), and return this process's
    vehicles (trajectories, commands, parameters and starts, numpy), which it reports on and writes."""
    import jax

    final = qj.distributed.gather(jnp.linalg.norm(traj.pos[:, -1] - jnp.asarray(setpoint, dtype), axis=-1))
    index, (traj, cmds, params) = qj.distributed.local_part((traj, cmds, params))
    pid, count = jax.process_index(), jax.process_count()
    if pid == 0:
        print(
            f"quadjax simulate: {len(final)} vehicles over {count} processes: final distance to the set-point mean "
            f"{final.mean():.4f}, median {np.median(final):.4f}, max {final.max():.4f} m; within 5 cm "
            f"{np.mean(final < 0.05) * 100:.1f} %"
        )
    print(f"process {pid} of {count}: vehicles {index.min()}..{index.max()} (reported below)")
    args.vehicle_index = index
    return traj, cmds, params, np.asarray(pos0)[index]


def _checked_steps(args: argparse.Namespace) -> int:
    """The number of steps to simulate (a whole number of recorded samples), after checking that the
    request can run: at least one recorded sample, vehicles that divide over the devices, memory."""
    total = int(round(args.duration / args.dt))
    num_steps = total - total % args.record_every
    if num_steps < args.record_every:
        raise SystemExit(
            f"quadjax simulate: --duration {args.duration:g} s at --dt {args.dt:g} s is {total} step(s), fewer than "
            f"--record-every {args.record_every}: lower --record-every or --dt, or fly longer"
        )
    if args.devices > 1 and args.num % args.devices:
        raise SystemExit(
            f"quadjax simulate: --num {args.num} vehicles cannot be split evenly over --devices {args.devices}; "
            f"use a multiple of {args.devices}"
        )
    import jax

    # In a multi-process run each process records only its own share of the fleet.
    need = (
        simulate_checks.trajectory_bytes(args.num, num_steps // args.record_every, 8 if args.x64 else 4)
        // jax.process_count()
    )
    have = simulate_checks.available_memory()
    if have is not None and need > 0.8 * have:
        fits = int(args.num * 0.8 * have / need)
        raise SystemExit(
            f"quadjax simulate: recording {args.num} vehicles x {num_steps // args.record_every} samples needs about "
            f"{need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB is available: about {fits} vehicles fit; "
            f"raise --record-every, lower --num or --duration"
        )
    return num_steps


def _fleet(args: argparse.Namespace, qj, setpoint: tuple[float, float, float], dtype, solution=None):
    """The model, the nominal vehicle (the preset or ``--params``), the fleet's parameters (jittered, or with
    ``--samples`` drawn from the identification) and its initial states (around the set-point, one shared
    start with ``--samples``, the solution's first state with ``--commands``) and their positions."""
    import jax
    import jax.numpy as jnp

    model = qj.Model(
        layout=args.layout,
        formulation=args.formulation,
        integrator=args.integrator,
        motor_lag=not args.no_motor_lag,
        drag=not args.no_drag,
        ground=True if args.ground else None,
    )
    nominal = simulate_samples.nominal_vehicle(args, qj, dtype)
    n = args.num
    rng = np.random.default_rng(args.seed)

    def jitter(x, shape=()):
        return x * (1.0 + args.param_spread * rng.uniform(-1.0, 1.0, (n,) + shape)).astype(np.asarray(x).dtype)

    params = qj.broadcast_params(nominal, n)
    params = params.replace(
        mass=jitter(params.mass[0]),
        thrust_coef=jitter(params.thrust_coef[0]),
        moment_coef=jitter(params.moment_coef[0]),
        inertia=jnp.asarray(jitter(np.asarray(nominal.inertia), (3,))),
    )
    if args.samples or solution is not None:
        one = (
            simulate_samples.solution_state(qj, model, nominal, solution, dtype)
            if solution is not None
            else _starts(args, qj, model, nominal, setpoint, 1, rng, dtype)[0]
        )
        one = jax.tree_util.tree_map(lambda a: a[0] if a.ndim and solution is None else a, one)
        if args.samples:
            params, states = simulate_samples.fleet(args, qj, model, nominal, one, dtype)
        else:
            states = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), one)
        qj.validate_params(params)
        model = qj.specialize(model, params)
        return model, nominal, params, states, np.asarray(states.pos)
    qj.validate_params(params)
    model = qj.specialize(model, params)  # the presets' zero thrust terms / off-diagonal drag: cheaper paths

    states, pos0 = _starts(args, qj, model, params, setpoint, n, rng, dtype)
    return model, nominal, params, states, pos0


def _starts(args: argparse.Namespace, qj, model, params, setpoint, n: int, rng, dtype) -> tuple:
    """``n`` initial states around the set-point (``--spread``, ``--tilt``), rotors at each vehicle's hover, and
    their positions; ``params`` batched over ``n`` or a single vehicle."""
    import jax
    import jax.numpy as jnp

    sp = np.asarray(setpoint)
    pos0 = sp + args.spread * rng.uniform(-1, 1, (n, 3))
    if args.ground and (pos0[:, 2] < 0).any():
        raise SystemExit(
            f"quadjax simulate: --ground: set-point z {sp[2]:g} m with --spread {args.spread:g} m starts "
            f"{int((pos0[:, 2] < 0).sum())} vehicle(s) below the ground; raise the set-point or lower --spread"
        )
    euler0 = np.radians(args.tilt) * rng.uniform(-1, 1, (n, 3))
    batched = np.ndim(params.mass) > 0
    states = jax.vmap(
        lambda p, e, prm: qj.initial_state(model, prm, pos=p, euler=e, dtype=dtype),
        in_axes=(0, 0, 0 if batched else None),
    )(jnp.asarray(pos0, dtype), jnp.asarray(euler0, dtype), params)
    return states, pos0


def _runner(args: argparse.Namespace, qj, model, nominal, target, num_steps: int, dtype):
    """The fleet's flight as a function of (params, states) -> (recorded states, commands): the hover
    command held (open loop) or the cascaded PID to the set-point."""
    import jax
    import jax.numpy as jnp

    if args.open_loop:
        hover = qj.hover_command(nominal, model.num_rotors)
        commands = jnp.full((args.num, model.num_rotors), hover, dtype)

        def run(params, states):
            def one(p, s, u):
                def chunk(s, _):
                    s = qj.rollout(model, p, s, u, args.dt, num_steps=args.record_every, trajectory=False)
                    return s, s

                _, traj = jax.lax.scan(chunk, s, None, length=num_steps // args.record_every)
                return traj, jnp.broadcast_to(u, (num_steps // args.record_every, model.num_rotors))

            return jax.vmap(one)(params, states, commands)

        return run
    controller = qj.cascaded_pid(model)

    def run(params, states):
        def one(p, s):
            traj, u, _ = qj.rollout_controlled(
                model,
                p,
                s,
                controller,
                target,
                args.dt,
                num_steps,
                controller_params=nominal,
                record_every=args.record_every,
            )
            return traj, u

        return jax.vmap(one)(params, states)

    return run


def _write(args: argparse.Namespace, qj, model, params, t, pos, err, sp, traj, cmds) -> None:
    """``--out`` (the trajectories, commands and per-vehicle parameters as NPZ) and ``--plot``."""
    if args.out:
        out = args.out
        extra = {}
        index = getattr(args, "vehicle_index", None)
        if index is not None:  # a multi-process run: each process writes its own vehicles, with their indices
            import jax

            out = out.with_name(f"{out.stem}.p{jax.process_index()}of{jax.process_count()}{out.suffix}")
            extra["vehicle_index"] = index
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            out,
            **extra,
            t=t,
            pos=pos,
            vel=np.asarray(traj.vel),
            quat=np.asarray(traj.quat),
            omega=np.asarray(traj.omega),
            rotor=np.asarray(traj.rotor),
            commands=np.asarray(cmds),
            setpoint=sp,
            **{f"params_{k}": np.asarray(getattr(params, k)) for k in qj.params.FIELD_SHAPES},
        )
        print(f"  wrote {out}")
    if args.plot and args.samples:
        plot_dispersion(args.plot, t, pos, title=f"{args.samples} sets drawn from {args.params}")
        print(f"  wrote {args.plot}")
    elif args.plot:
        plot_fleet(
            args.plot,
            t,
            pos,
            err,
            sp,
            title=f"{args.num} x {args.preset}, {model.formulation}/{args.integrator}",
            tolerance=args.tolerance,
        )
        print(f"  wrote {args.plot}")
