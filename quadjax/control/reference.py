"""References to track: a flat-output reference at one instant and the figure-eight."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from quadjax._pytree import pytree_dataclass

__all__ = [
    "Reference",
    "figure_eight",
]

Array = jax.Array


@pytree_dataclass
class Reference:
    """A flat-output reference at one instant: position and its derivatives, yaw.

    Attributes:
      pos, vel, acc, jerk: (3,) world frame, m, m/s, m/s², m/s³.
      yaw: () rad.
    """

    pos: Array
    vel: Array
    acc: Array
    jerk: Array
    yaw: Array


def figure_eight(t: Array, *, size: tuple = (1.0, 0.5), period: float = 8.0, height: float = 1.0) -> Reference:
    """Lemniscate ``(a sin ωt, b sin 2ωt, height)`` with its derivatives (yaw 0)."""
    w = 2.0 * math.pi / period
    a, b = size
    t = jnp.asarray(t)
    s1, c1, s2, c2 = jnp.sin(w * t), jnp.cos(w * t), jnp.sin(2 * w * t), jnp.cos(2 * w * t)
    z = jnp.zeros_like(t)
    return Reference(
        pos=jnp.stack([a * s1, b * s2, z + height], -1),
        vel=jnp.stack([a * w * c1, 2 * b * w * c2, z], -1),
        acc=jnp.stack([-a * w**2 * s1, -4 * b * w**2 * s2, z], -1),
        jerk=jnp.stack([-a * w**3 * c1, -8 * b * w**3 * c2, z], -1),
        yaw=z,
    )
