"""Small geometric helpers of the environments: rotation matrices, tilt, random directions and points."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from quadjax import _components as C

Array = jax.Array


def rotmat(q: Array) -> Array:
    rows = C.quat_to_rotmat_rows(C.unpack(q))
    return jnp.stack([jnp.stack(r) for r in rows])


def tilt_deg(rot: Array) -> Array:
    """Angle between the body z axis and the world z axis, from ``W_R_B``."""
    return jnp.rad2deg(jnp.arccos(jnp.clip(rot[2, 2], -1.0, 1.0)))


def unit_vector(rng: Array, dtype: Any) -> Array:
    v = jax.random.normal(rng, (3,), dtype)
    return v / jnp.maximum(jnp.linalg.norm(v), 1e-12)


def in_ball(rng: Array, radius: float, dtype: Any) -> Array:
    k_dir, k_r = jax.random.split(rng)
    r = radius * jax.random.uniform(k_r, (), dtype) ** (1.0 / 3.0)
    return r * unit_vector(k_dir, dtype)
