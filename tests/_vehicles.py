"""The vehicles the identification tests fly: the preset the fits start from and the "true" vehicle they
should find (float64: tests/conftest.py enables it before any test module is imported)."""

import jax.numpy as jnp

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
