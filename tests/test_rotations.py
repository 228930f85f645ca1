"""Rotations against scipy.spatial.transform.Rotation (an independent implementation)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadjax import rotations as rot

TOL = 1e-12
rng = np.random.default_rng(0)
QUATS_XYZW = Rotation.random(64, random_state=1).as_quat()  # scipy is scalar last
QUATS = np.roll(QUATS_XYZW, 1, axis=-1)  # ours is scalar first
VECS = rng.normal(size=(64, 3))


def test_quat_to_rotmat_matches_scipy():
    np.testing.assert_allclose(rot.quat_to_rotmat(QUATS), Rotation.from_quat(QUATS_XYZW).as_matrix(), atol=TOL)


def test_rotate_and_inverse_match_scipy():
    r = Rotation.from_quat(QUATS_XYZW)
    np.testing.assert_allclose(rot.quat_rotate(QUATS, VECS), r.apply(VECS), atol=TOL)
    np.testing.assert_allclose(rot.quat_rotate_inverse(QUATS, VECS), r.inv().apply(VECS), atol=TOL)


def test_sandwich_product_equals_rotate():
    vq = np.concatenate([np.zeros((64, 1)), VECS], axis=-1)
    sandwich = rot.quat_mul(rot.quat_mul(QUATS, vq), rot.quat_conj(QUATS))
    np.testing.assert_allclose(sandwich[:, 0], 0.0, atol=TOL)
    np.testing.assert_allclose(sandwich[:, 1:], rot.quat_rotate(QUATS, VECS), atol=TOL)


def test_quat_mul_composes_like_scipy():
    a, b = QUATS[:32], QUATS[32:]
    ref = (Rotation.from_quat(QUATS_XYZW[:32]) * Rotation.from_quat(QUATS_XYZW[32:])).as_matrix()
    np.testing.assert_allclose(rot.quat_to_rotmat(rot.quat_mul(a, b)), ref, atol=TOL)


def test_euler_conversions_match_scipy_zyx():
    r = Rotation.from_quat(QUATS_XYZW)
    ypr = r.as_euler("ZYX")  # (yaw, pitch, roll), intrinsic
    euler = ypr[:, ::-1]  # ours is (roll, pitch, yaw)
    np.testing.assert_allclose(rot.quat_to_euler(QUATS), euler, atol=1e-10)
    np.testing.assert_allclose(rot.euler_to_rotmat(euler), r.as_matrix(), atol=TOL)
    q = rot.euler_to_quat(euler)
    np.testing.assert_allclose(rot.quat_to_rotmat(q), r.as_matrix(), atol=TOL)


def test_rotmat_to_quat_matches_scipy_including_near_pi():
    mats = Rotation.from_quat(QUATS_XYZW).as_matrix()
    # Rotations by almost pi stress the branch selection.
    near_pi = Rotation.from_rotvec(
        np.array([[np.pi - 1e-9, 0, 0], [0, np.pi, 0], [0, 0, -np.pi], [1.0, 1.0, 1.0]])
    ).as_matrix()
    mats = np.concatenate([mats, near_pi])
    q = rot.rotmat_to_quat(mats)
    np.testing.assert_allclose(rot.quat_to_rotmat(q), mats, atol=1e-10)
    np.testing.assert_allclose(jnp.linalg.norm(q, axis=-1), 1.0, atol=TOL)


def test_euler_rate_matrices_are_inverse_and_match_differentiation():
    euler = np.array([0.3, -0.7, 2.1])
    t = rot.euler_rates_matrix(euler)
    tinv = rot.body_rates_matrix(euler)
    np.testing.assert_allclose(t @ tinv, np.eye(3), atol=TOL)
    # ω_b from the rotation matrix: [ω]x = Rᵀ Ṙ, with Ṙ by forward-mode autodiff.
    rates = np.array([0.4, -1.1, 0.9])
    r, rdot = jax.jvp(rot.euler_to_rotmat, (jnp.asarray(euler),), (jnp.asarray(rates),))
    w = r.T @ rdot
    omega = np.array([w[2, 1], w[0, 2], w[1, 0]])
    np.testing.assert_allclose(tinv @ rates, omega, atol=TOL)


def test_quat_derivative_matches_rotation_kinematics():
    q = QUATS[3]
    omega = np.array([0.5, -2.0, 1.5])
    qdot = rot.quat_derivative(q, omega)
    _, rdot = jax.jvp(rot.quat_to_rotmat, (jnp.asarray(q),), (qdot,))
    r = rot.quat_to_rotmat(q)
    skew = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    np.testing.assert_allclose(rdot, r @ skew, atol=TOL)  # Ṙ = R [ω]x for body rates


@pytest.mark.parametrize(
    "axis", [np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([1.0, -2.0, 0.5]) / np.sqrt(5.25)]
)
def test_axis_angle_matches_scipy(axis):
    q = rot.quat_from_axis_angle(jnp.asarray(axis), 0.8)
    np.testing.assert_allclose(rot.quat_to_rotmat(q), Rotation.from_rotvec(0.8 * axis).as_matrix(), atol=TOL)
