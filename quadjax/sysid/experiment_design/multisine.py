"""The designed reference: a periodic multisine in x, y, z and yaw, faded in and out, with its exact
derivatives."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from quadjax.control import Reference

__all__ = [
    "fade_window",
    "multisine_offsets",
    "reference_at",
    "yaw_rate_at",
]

Array = jax.Array


def fade_window(t: Array, ramp: float, duration: float) -> Array:
    """0 -> 1 over ``ramp`` s at the start, 1 -> 0 over the last ``ramp`` s (C² smoothstep)."""

    def s(x):
        x = jnp.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x * x)

    return s(t / ramp) * s((duration - t) / ramp)


def multisine_offsets(coef: Array, t: Array, period: float, ramp: float, duration: float) -> Array:
    """(4,) x, y, z, yaw offsets at scalar time ``t``."""
    k = jnp.arange(1, coef.shape[1] + 1, dtype=coef.dtype)
    ph = 2 * jnp.pi * k * (t - ramp) / period
    wave = coef[..., 0] @ jnp.sin(ph) + coef[..., 1] @ jnp.cos(ph)
    return fade_window(t, ramp, duration) * wave


def reference_at(coef: Array, t: Array, period: float, ramp: float, duration: float, centre: Array) -> Reference:
    def f(tt):
        return multisine_offsets(coef, tt, period, ramp, duration)

    def derivs(tt):
        one = jnp.ones_like(tt)
        v_fn = lambda s: jax.jvp(f, (s,), (one,))[1]
        x, v = jax.jvp(f, (tt,), (one,))
        _, a = jax.jvp(v_fn, (tt,), (one,))
        return x, v, a

    x, v, a = jax.vmap(derivs)(t)
    return Reference(
        pos=centre[None, :] + x[:, :3], vel=v[:, :3], acc=a[:, :3], jerk=jnp.zeros_like(a[:, :3]), yaw=x[:, 3]
    )


def yaw_rate_at(coef: Array, t: Array, period: float, ramp: float, duration: float) -> Array:
    yaw = lambda u: multisine_offsets(coef, u, period, ramp, duration)[3]
    return jax.vmap(lambda s: jax.jvp(yaw, (s,), (jnp.ones_like(s),))[1])(t)
