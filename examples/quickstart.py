"""Quickstart: one vehicle, then a batch of 1024 with their own parameters, then a gradient.

python examples/quickstart.py
"""

import jax
import jax.numpy as jnp
import numpy as np

import quadjax as qj


def main(num_vehicles: int = 1024, num_steps: int = 500) -> dict:
    model = qj.Model()  # quaternion attitude, RK4, Crazyflie X layout, motor lag and drag on
    params = qj.preset("crazyflie21")  # rotor commands in rpm
    state = qj.initial_state(model, params, pos=(0.0, 0.0, 1.0))

    # One vehicle: hold a command 1 % above hover on every rotor for 1 s at 500 Hz.
    u = jnp.full(4, 1.01 * qj.hover_command(params))
    traj = qj.rollout(model, params, state, u, 0.002, num_steps=num_steps)
    print(f"single vehicle: climbed {float(traj.pos[-1, 2] - 1.0):.3f} m in {num_steps * 0.002:.1f} s")

    # A batch: every vehicle has its own mass (±10 %) and the same command.
    n = num_vehicles
    masses = params.mass * (1 + 0.1 * jnp.linspace(-1, 1, n))
    fleet = qj.broadcast_params(params, n).replace(mass=masses)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), state)
    final = qj.simulate(model, fleet, states, jnp.broadcast_to(u, (n, 4)), 0.002, num_steps=num_steps, trajectory=False)
    print(f"{n} vehicles: final height from {float(final.pos[:, 2].min()):.3f} to {float(final.pos[:, 2].max()):.3f} m")

    # A gradient: how the final height depends on C_F, through the whole rollout.
    def height(c_f):
        p = params.replace(thrust_coef=c_f)
        return qj.rollout(model, p, state, u, 0.002, num_steps=num_steps, trajectory=False).pos[2]

    dz_dcf = jax.grad(height)(params.thrust_coef)
    print(
        f"d(height)/d(C_F) = {float(dz_dcf):.4g} m per N/rpm^2 (relative: {float(dz_dcf * params.thrust_coef):.3f} m)"
    )
    return {"climb": float(traj.pos[-1, 2] - 1.0), "heights": np.asarray(final.pos[:, 2]), "dz_dcf": float(dz_dcf)}


if __name__ == "__main__":
    main()
