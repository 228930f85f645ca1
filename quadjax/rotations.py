"""Quaternions, rotation matrices and ZYX Euler angles.

Conventions (used everywhere in quadjax):

* Quaternions are **scalar first**, ``q = (w, x, y, z)``, unit norm.
* A vehicle's attitude quaternion ``q`` maps body-frame vectors to the world
  frame: ``v_w = q ⊗ (0, v_b) ⊗ q*``. Its matrix ``quat_to_rotmat(q)`` is
  ``W_R_B``, whose columns are the body axes expressed in the world frame.
* Euler angles are ``(roll φ, pitch θ, yaw ψ)`` in the intrinsic Z-Y'-X''
  sequence: ``W_R_B = R_z(ψ) · R_y(θ) · R_x(φ)`` with right-handed elementary
  rotations. This equals scipy's ``Rotation.from_euler("ZYX", [ψ, θ, φ])``.
* Body rates ``ω_b = (p, q, r)`` are the angular velocity of the body relative
  to the world, expressed in the body frame.

All functions act on the trailing axis and broadcast over leading axes. The
formulas live once, in :mod:`quadjax._components` (the hot loop's scalar
form); these are their array front-ends.

Notes on the reference documents: Dorsey's notes §II.B.1 prints ``R_y`` with a
missing cosine and its composed ``R_zyx`` has ``s(θ)`` where ``s(φ)`` belongs
in entries (1,3) and (2,3); its quaternion matrix in §D has wrong signs in
entries (1,3) and (3,1). Seed 001 eqs. 3.15–3.18 are correct for the
world-to-body matrix ``B_R_W`` (the transpose of ``quat_to_rotmat``). The
tests check every function here against ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

import jax.numpy as jnp

from quadjax import _components as C

__all__ = [
    "body_rates_matrix",
    "cross",
    "euler_rates_matrix",
    "euler_to_quat",
    "euler_to_rotmat",
    "quat_conj",
    "quat_derivative",
    "quat_from_axis_angle",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_to_euler",
    "quat_to_rotmat",
    "rotmat_to_quat",
]

Array = jnp.ndarray


def _split(v: Array, n: int) -> tuple[Array, ...]:
    return tuple(v[..., i] for i in range(n))


def _matrix(rows) -> Array:
    return jnp.stack([C.pack(r) for r in rows], axis=-2)


def cross(a: Array, b: Array) -> Array:
    """Cross product ``a × b`` of (..., 3) vectors."""
    return C.pack(C.cross(C.unpack(a), C.unpack(b)))


def quat_mul(p: Array, q: Array) -> Array:
    """Hamilton product ``p ⊗ q`` of scalar-first quaternions (the Crazyflie modelling chapter, eq. 3.10)."""
    pw, px, py, pz = _split(p, 4)
    qw, qx, qy, qz = _split(q, 4)
    return jnp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conj(q: Array) -> Array:
    """Conjugate ``q* = (w, -x, -y, -z)``; the inverse of a unit quaternion."""
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_normalize(q: Array) -> Array:
    """``q / ‖q‖`` (Dorsey's notes §G)."""
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate body vector ``v`` into the world frame: ``q ⊗ (0, v) ⊗ q*``.

    Uses the identity ``v' = v + 2w (u × v) + 2 u × (u × v)`` with ``u`` the
    vector part, which equals the sandwich product for unit ``q``.
    """
    return C.pack(C.rotate(C.unpack(q), C.unpack(v)))


def quat_rotate_inverse(q: Array, v: Array) -> Array:
    """Rotate world vector ``v`` into the body frame: ``q* ⊗ (0, v) ⊗ q``."""
    return quat_rotate(quat_conj(q), v)


def quat_to_rotmat(q: Array) -> Array:
    """Rotation matrix ``W_R_B`` (..., 3, 3) of a unit quaternion."""
    return _matrix(C.quat_to_rotmat_rows(C.unpack(q)))


def rotmat_to_quat(m: Array) -> Array:
    """Unit quaternion (w ≥ 0) of a rotation matrix ``W_R_B`` (Shepperd's method).

    The branch with the largest pivot is selected with ``jnp.where``, so the
    result is accurate (and differentiable) for every rotation.
    """
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate (unnormalised) quaternions, each well conditioned when its
    # pivot is largest.
    c0 = jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    c1 = jnp.stack(
        [m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1
    )
    c2 = jnp.stack(
        [m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1
    )
    c3 = jnp.stack(
        [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1
    )
    pivots = jnp.stack([tr, m00, m11, m22], -1)
    best = jnp.argmax(pivots, axis=-1)[..., None]
    q = jnp.where(best == 0, c0, jnp.where(best == 1, c1, jnp.where(best == 2, c2, c3)))
    q = quat_normalize(q)
    return jnp.where(q[..., :1] < 0, -q, q)


def euler_to_quat(euler: Array) -> Array:
    """Quaternion of ZYX Euler angles ``(φ, θ, ψ)`` (the Crazyflie modelling chapter, eq. 3.18).

    ``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``.
    """
    phi, theta, psi = _split(euler, 3)
    cr, sr = jnp.cos(phi / 2), jnp.sin(phi / 2)
    cp, sp = jnp.cos(theta / 2), jnp.sin(theta / 2)
    cy, sy = jnp.cos(psi / 2), jnp.sin(psi / 2)
    return jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler(q: Array) -> Array:
    """ZYX Euler angles ``(φ, θ, ψ)`` of a unit quaternion (the Crazyflie modelling chapter, eq. 3.17).

    ``θ ∈ [-π/2, π/2]``; ``φ, ψ ∈ (-π, π]``. At ``θ = ±π/2`` (gimbal lock) only
    ``ψ ∓ φ`` is defined; the split returned there is arbitrary.
    """
    w, x, y, z = _split(q, 4)
    phi = jnp.arctan2(2 * (w * x + y * z), w * w - x * x - y * y + z * z)
    s = jnp.clip(2 * (w * y - x * z), -1.0, 1.0)
    theta = jnp.arcsin(s)
    psi = jnp.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)
    return jnp.stack([phi, theta, psi], axis=-1)


def euler_to_rotmat(euler: Array) -> Array:
    """``W_R_B = R_z(ψ) R_y(θ) R_x(φ)`` (the transpose of the Crazyflie modelling chapter, eq. 3.2)."""
    return _matrix(C.euler_rotmat(C.unpack(euler)))


def euler_rates_matrix(euler: Array) -> Array:
    """``T(φ, θ)`` with ``(φ̇, θ̇, ψ̇) = T ω_b`` (the Crazyflie modelling chapter, eq. 3.6). Singular at θ = ±π/2."""
    phi, theta = euler[..., 0], euler[..., 1]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, tt = jnp.cos(theta), jnp.tan(theta)
    zero, one = jnp.zeros_like(phi), jnp.ones_like(phi)
    rows = [[one, sf * tt, cf * tt], [zero, cf, -sf], [zero, sf / ct, cf / ct]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def body_rates_matrix(euler: Array) -> Array:
    """``T⁻¹(φ, θ)`` with ``ω_b = T⁻¹ (φ̇, θ̇, ψ̇)`` (the Crazyflie modelling chapter, eq. 3.5). Never singular."""
    phi, theta = euler[..., 0], euler[..., 1]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    zero, one = jnp.zeros_like(phi), jnp.ones_like(phi)
    rows = [[one, zero, -st], [zero, cf, sf * ct], [zero, -sf, cf * ct]]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def quat_derivative(q: Array, omega_b: Array) -> Array:
    """``q̇ = ½ q ⊗ (0, ω_b)`` for body-frame rates (the Crazyflie modelling chapter, eq. 3.19)."""
    return C.pack(C.quat_derivative(C.unpack(q), C.unpack(omega_b)))


def quat_from_axis_angle(axis: Array, angle: Array) -> Array:
    """Quaternion of a right-handed rotation by ``angle`` (rad) about unit ``axis``."""
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)
