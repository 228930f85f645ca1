"""A fleet of vehicles, each with its own parameters and set-point, flown by the cascaded PID.

Shows the two ``vmap`` axes of a fleet simulation: over vehicles (states,
set-points) and over parameters (one Params per vehicle), with the
controller believing the nominal preset (model mismatch).

    python examples/fleet_setpoints.py [--num 512] [--plot out/fleet_setpoints.png]
"""

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np

import quadjax as qj


def main(num: int = 512, duration: float = 6.0, dt: float = 0.002, plot: str | None = None, seed: int = 0) -> dict:
    model = qj.Model()
    nominal = qj.preset("crazyflie21")
    rng = np.random.default_rng(seed)
    fleet = qj.broadcast_params(nominal, num)
    fleet = fleet.replace(
        mass=fleet.mass * (1 + 0.15 * rng.uniform(-1, 1, num)),
        thrust_coef=fleet.thrust_coef * (1 + 0.1 * rng.uniform(-1, 1, num)),
        inertia=fleet.inertia * (1 + 0.1 * rng.uniform(-1, 1, (num, 3))),
    )
    qj.validate_params(fleet)
    # Vehicles start on a 2 m ring and fly to points on a 1 m ring at 1.5 m height, each with its own yaw.
    a = 2 * np.pi * np.arange(num) / num
    start = np.stack([2 * np.cos(a), 2 * np.sin(a), np.full(num, 0.5)], -1)
    goal = np.stack([np.cos(a + np.pi / 2), np.sin(a + np.pi / 2), np.full(num, 1.5)], -1)
    states = jax.vmap(lambda p, x: qj.initial_state(model, p, pos=x))(fleet, jnp.asarray(start, jnp.float32))
    setpoints = qj.Setpoint(
        pos=jnp.asarray(goal, jnp.float32), vel=jnp.zeros((num, 3)), yaw=jnp.asarray(a, jnp.float32)
    )
    controller = qj.cascaded_pid(model)
    steps = int(round(duration / dt))

    @jax.jit
    def fly(fleet, states, setpoints):
        one = functools.partial(
            qj.rollout_controlled,
            model,
            controller=controller,
            dt=dt,
            num_steps=steps,
            controller_params=nominal,
            record_every=10,
        )
        return jax.vmap(lambda p, s, sp: one(p, s, setpoint=sp))(fleet, states, setpoints)

    traj, commands, _ = fly(fleet, states, setpoints)
    err = np.linalg.norm(np.asarray(traj.pos) - goal[:, None], axis=-1)
    print(
        f"{num} vehicles, {duration} s: final distance to set-point mean {err[:, -1].mean():.4f} m, max {err[:, -1].max():.4f} m; "
        f"within 5 cm: {100 * np.mean(err[:, -1] < 0.05):.1f} %"
    )
    if plot:
        from quadjax.cli import plot_fleet

        t = dt * 10 * np.arange(1, err.shape[1] + 1)
        plot_fleet(
            __import__("pathlib").Path(plot),
            t,
            np.asarray(traj.pos),
            err,
            goal.mean(0),
            title="fleet to individual set-points",
        )
        print(f"wrote {plot}")
    return {"final_error": err[:, -1]}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--num", type=int, default=512)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--plot")
    args = ap.parse_args()
    main(num=args.num, duration=args.duration, plot=args.plot)
