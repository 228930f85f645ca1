"""Scalar-component math for the hot loop.

Inside :func:`quadjax.rollout` every (k,) field of the state is carried as a
tuple of k scalars. Under ``vmap`` each scalar becomes one contiguous (N,)
array, so a whole step fuses into a few elementwise loops with no strided
slices, stacks or small reductions. These helpers are the tuple versions of
:mod:`quadjax.rotations` (same conventions; the tests check them against each
other).
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp

Vec = tuple  # tuple of scalar arrays


def unpack(x: jax.Array) -> Vec:
    """(..., k) array -> tuple of k (...) arrays."""
    return tuple(x[..., i] for i in range(x.shape[-1]))


def pack(t: Sequence[jax.Array]) -> jax.Array:
    """Tuple of k (...) arrays -> (..., k) array.

    Written as k in-place slice updates rather than ``jnp.stack``: XLA's CPU
    fusion emitters turn a concatenate of large expressions (the end of an
    RK4 step) into code that is ~100x slower, while slice updates keep each
    component's expression in its own loop.
    """
    t = [jnp.asarray(c) for c in t]
    out = jnp.zeros(jnp.broadcast_shapes(*[c.shape for c in t]) + (len(t),), jnp.result_type(*t))
    for i, c in enumerate(t):
        out = out.at[..., i].set(c)
    return out


def unpack_tree(tree: Any) -> Any:
    """Replace every array leaf of shape (..., k) in ``tree`` by a k-tuple (None stays None)."""
    return jax.tree.map(unpack, tree)


def pack_tree(tree: Any, stack: bool = False) -> Any:
    """Inverse of :func:`unpack_tree`: every tuple of scalars becomes one array.

    ``stack=True`` uses ``jnp.stack``, right for components that are already
    materialised (e.g. trajectories coming out of ``lax.scan``).
    """
    fn = (lambda t: jnp.stack(list(t), axis=-1)) if stack else pack
    return jax.tree.map(fn, tree, is_leaf=lambda x: isinstance(x, tuple))


def cross(a: Vec, b: Vec) -> Vec:
    ax, ay, az = a
    bx, by, bz = b
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


def rotate(q: Vec, v: Vec) -> Vec:
    """Body -> world: ``v + 2w (u × v) + 2 u × (u × v)``."""
    w, x, y, z = q
    u = (x, y, z)
    t = tuple(2.0 * c for c in cross(u, v))
    c2 = cross(u, t)
    return tuple(v[i] + w * t[i] + c2[i] for i in range(3))


def rotate_inverse(q: Vec, v: Vec) -> Vec:
    """World -> body."""
    w, x, y, z = q
    return rotate((w, -x, -y, -z), v)


def quat_derivative(q: Vec, omega: Vec) -> Vec:
    """``½ q ⊗ (0, ω)``."""
    w, x, y, z = q
    p, qq, r = omega
    return (
        0.5 * (-x * p - y * qq - z * r),
        0.5 * (w * p + y * r - z * qq),
        0.5 * (w * qq - x * r + z * p),
        0.5 * (w * r + x * qq - y * p),
    )


def normalize(q: Vec) -> Vec:
    inv = jax.lax.rsqrt(sum(c * c for c in q))
    return tuple(c * inv for c in q)


def euler_rotmat(e: Vec) -> tuple[Vec, Vec, Vec]:
    """Rows of ``W_R_B = R_z(ψ) R_y(θ) R_x(φ)``."""
    phi, theta, psi = e
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cs, ss = jnp.cos(psi), jnp.sin(psi)
    return (
        (cs * ct, cs * st * sf - ss * cf, cs * st * cf + ss * sf),
        (ss * ct, ss * st * sf + cs * cf, ss * st * cf - cs * sf),
        (-st, ct * sf, ct * cf),
    )


def matvec(m: tuple[Vec, Vec, Vec], v: Vec) -> Vec:
    return tuple(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3))


def matvec_t(m: tuple[Vec, Vec, Vec], v: Vec) -> Vec:
    return tuple(m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2] for i in range(3))


def weighted_sum(xs: Sequence[Any], ws: Sequence[float]) -> Any:
    """``Σ w_i x_i`` with the static weights folded at trace time (0 skipped, ±1 without a multiply)."""
    acc = None
    for x, w in zip(xs, ws):
        w = float(w)  # a Python float is weakly typed: keeps the operands' precision
        if w == 0:
            continue
        term = x if w == 1 else (-x if w == -1 else w * x)
        acc = term if acc is None else acc + term
    return acc if acc is not None else jnp.zeros_like(xs[0])


def quat_to_rotmat_rows(q: Vec) -> tuple[Vec, Vec, Vec]:
    """Rows of ``W_R_B`` for a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (
        (w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )
