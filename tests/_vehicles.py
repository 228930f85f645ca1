"""The vehicles the tests fly: the preset the fits start from, the "true" vehicle they should find, and the
random fleets the batching tests simulate (float64: tests/conftest.py enables it before any test module is
imported)."""

import jax
import jax.numpy as jnp
import numpy as np

import quadjax as qj

NOMINAL = qj.preset("crazyflie21", dtype=jnp.float64)
# "True" vehicle: every identified quantity differs from the preset the fit starts from.
TRUE = NOMINAL.replace(
    thrust_coef=NOMINAL.thrust_coef * 1.08,
    moment_coef=NOMINAL.moment_coef * 0.9,
    inertia=NOMINAL.inertia * jnp.array([1.15, 0.9, 1.2]),
    tau_up=jnp.asarray(0.05),
    tau_down=jnp.asarray(0.05),
)


def random_fleet(model, n, seed=0):
    """``n`` vehicles around the preset (mass, C_F, inertia ±10 %, motor lag ±30 %), random starts, 30 commands
    near hover each: (params, states, commands (n, 30, 4))."""
    rng = np.random.default_rng(seed)
    base = NOMINAL
    params = qj.broadcast_params(base, n)
    params = params.replace(
        mass=params.mass * (1 + 0.1 * rng.uniform(-1, 1, n)),
        thrust_coef=params.thrust_coef * (1 + 0.1 * rng.uniform(-1, 1, n)),
        inertia=params.inertia * (1 + 0.1 * rng.uniform(-1, 1, (n, 3))),
        tau_up=params.tau_up * (1 + 0.3 * rng.uniform(-1, 1, n)),
    )
    states = [
        qj.initial_state(model, base, pos=rng.normal(size=3), euler=0.2 * rng.normal(size=3), omega=rng.normal(size=3))
        for _ in range(n)
    ]
    states = jax.tree.map(lambda *x: jnp.stack(x), *states)
    hover = float(qj.hover_command(base))
    commands = jnp.asarray(hover * (1 + 0.05 * rng.normal(size=(n, 30, 4))))
    return params, states, commands
