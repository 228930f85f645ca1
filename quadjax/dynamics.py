"""The wrench model, the motor model and the vector fields of each formulation.

One wrench model feeds all three kinematic formulations:

* rotor ``i`` with speed ``u_i`` (command unit) at body position
  ``(x_i, y_i) = arm_length · layout.xy[i]`` pushes ``F_i`` along body +z and
  applies ``-spin_i · M_i`` about body +z (see :mod:`quadjax.params`);
* thrust ``T = Σ F_i``; torque ``τ = Σ r_i × F_i ẑ`` gives
  ``τx = Σ y_i F_i``, ``τy = -Σ x_i F_i``; ``τz = -Σ spin_i M_i``;
* with ``Model.gyroscopic``: the rotors' angular momentum
  ``h = I_r Σ spin_i Ω_i`` (Ω in rad/s) adds ``-ω × (0, 0, h)`` and their
  acceleration adds ``-I_r Σ spin_i Ω̇_i`` about z (seed 000 §VII.B.2: Γ and
  ``I_M ω̇``);
* drag ``F_b = -D v_b`` in the body frame (seed 000 §VII.A.3 is the isotropic
  case ``D = k_d·I``, for which body and world forms coincide);
* gravity ``(0, 0, -m g)`` in the world frame.

Rigid body (Newton–Euler, seed 000 §V, diagonal inertia ``I``)::

    quaternion:  ṗ = v,        v̇ = g + R(q) F_b / m,             q̇ = ½ q ⊗ (0, ω)
    euler:       ṗ = v,        v̇ = g + R(φ,θ,ψ) F_b / m,         (φ̇, θ̇, ψ̇) = T(φ, θ) ω
    body:        ṗ = R(q) v_b, v̇_b = F_b/m + Rᵀ g - ω × v_b,      q̇ = ½ q ⊗ (0, ω)
    all:         ω̇ = I⁻¹ (τ - ω × I ω)

Motor lag: ``u̇_rotor = (u_cmd - u_rotor)/τ`` with ``τ = tau_up`` when the
command is above the rotor speed, ``tau_down`` otherwise. For a command held
over the step the solution ``u(s) = u_cmd + (u0 - u_cmd)·exp(-s/τ)`` is exact
(the sign of ``u_cmd - u`` never changes along it), so the rotor state is
advanced exactly and the integrator's stages read the rotor speed at their own
times: stable for any ``dt/τ`` and without lowering the method's order.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp

from quadjax import rotations as rot
from quadjax.model import BodyState, EulerState, Model, State
from quadjax.params import RAD_S_PER_UNIT, Params

Array = jax.Array
_E_Z = jnp.asarray([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------
# Motor model
# --------------------------------------------------------------------------


def motor_profile(model: Model, params: Params, rotor0: Array, command: Array) -> Callable[[float, Any], tuple[Array, Array]]:
    """Rotor speed and its rate at fraction ``c`` of a step of length ``dt``.

    Returns ``profile(c, dt) -> (u(c·dt), u̇(c·dt))``; results are cached per
    ``c`` so RK stages that share a time share the exponential.
    """
    if not model.motor_lag:
        zero = jnp.zeros_like(command)
        return lambda c, dt: (command, zero)
    inv_tau = jnp.where(command >= rotor0, 1.0 / params.tau_up, 1.0 / params.tau_down)
    delta = rotor0 - command
    cache: dict[float, tuple[Array, Array]] = {}

    def profile(c: float, dt: Any) -> tuple[Array, Array]:
        if c not in cache:
            if c == 0.0:
                cache[c] = (rotor0, -delta * inv_tau)
            else:
                d = delta * jnp.exp(-(c * dt) * inv_tau)
                cache[c] = (command + d, -d * inv_tau)
        return cache[c]

    return profile


def motor_step(model: Model, params: Params, rotor: Array, command: Array, dt: Any) -> Array:
    """Rotor speeds after holding ``command`` for ``dt`` (exact)."""
    return motor_profile(model, params, rotor, command)(1.0, dt)[0]


# --------------------------------------------------------------------------
# Wrench
# --------------------------------------------------------------------------


def rotor_forces(params: Params, rotor: Array) -> Array:
    """(n,) thrust of each rotor in N."""
    return params.thrust_const + rotor * (params.thrust_lin + params.thrust_coef * rotor)


def body_wrench(model: Model, params: Params, rotor: Array, rotor_rate: Array, omega: Array) -> tuple[Array, Array]:
    """Collective thrust (N, along body +z) and body torque (3,) N m from the rotors."""
    layout = model.layout
    n = layout.num_rotors
    if rotor.shape[-1] != n:
        raise ValueError(f"rotor speeds have shape {rotor.shape}, expected ({n},) for layout {layout.name!r}")
    u = [rotor[..., i] for i in range(n)]
    f = [params.thrust_const + ui * (params.thrust_lin + params.thrust_coef * ui) for ui in u]
    thrust = _weighted_sum(f, [1.0] * n)
    tx = params.arm_length * _weighted_sum(f, [p[1] for p in layout.xy])
    ty = -params.arm_length * _weighted_sum(f, [p[0] for p in layout.xy])
    tz = -params.moment_coef * _weighted_sum([ui * ui for ui in u], layout.spin)
    if model.gyroscopic:
        k = RAD_S_PER_UNIT.get(params.command_unit)
        if k is None:
            raise ValueError(
                f"Model.gyroscopic needs rotor speeds in rpm or rad/s, but params.command_unit = {params.command_unit!r}"
            )
        h = params.rotor_inertia * k * _weighted_sum(u, layout.spin)
        hdot = params.rotor_inertia * k * _weighted_sum([rotor_rate[..., i] for i in range(n)], layout.spin)
        p, q = omega[..., 0], omega[..., 1]
        tx = tx - q * h
        ty = ty + p * h
        tz = tz - hdot
    return thrust, jnp.stack([tx, ty, tz], axis=-1)


def _weighted_sum(xs: list, ws) -> Array:
    acc = None
    for x, w in zip(xs, ws):
        if w == 0:
            continue
        term = x if w == 1 else (-x if w == -1 else w * x)
        acc = term if acc is None else acc + term
    return acc if acc is not None else jnp.zeros_like(xs[0])


def body_force(model: Model, params: Params, thrust: Array, vel_b: Optional[Array]) -> Array:
    """Rotor thrust plus drag in the body frame (3,) N (gravity excluded)."""
    zero = jnp.zeros_like(thrust)
    if not model.drag:
        return jnp.stack([zero, zero, thrust], axis=-1)
    d = params.drag
    vx, vy, vz = vel_b[..., 0], vel_b[..., 1], vel_b[..., 2]
    fx = -(d[..., 0, 0] * vx + d[..., 0, 1] * vy + d[..., 0, 2] * vz)
    fy = -(d[..., 1, 0] * vx + d[..., 1, 1] * vy + d[..., 1, 2] * vz)
    fz = thrust - (d[..., 2, 0] * vx + d[..., 2, 1] * vy + d[..., 2, 2] * vz)
    return jnp.stack([fx, fy, fz], axis=-1)


def euler_equations(params: Params, omega: Array, torque: Array) -> Array:
    """``ω̇ = I⁻¹ (τ - ω × I ω)`` for a diagonal inertia (seed 001 eq. 3.26)."""
    ixx, iyy, izz = params.inertia[..., 0], params.inertia[..., 1], params.inertia[..., 2]
    p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
    return jnp.stack(
        [
            (torque[..., 0] - (izz - iyy) * q * r) / ixx,
            (torque[..., 1] - (ixx - izz) * p * r) / iyy,
            (torque[..., 2] - (iyy - ixx) * p * q) / izz,
        ],
        axis=-1,
    )


# --------------------------------------------------------------------------
# Vector fields, split into kinematics (position/attitude) and rates
# (velocities), per formulation.
# --------------------------------------------------------------------------


def kinematics(model: Model, y: Any) -> dict[str, Array]:
    """Derivatives of position and attitude given the velocities in ``y``."""
    if isinstance(y, State):
        return {"pos": y.vel, "quat": rot.quat_derivative(y.quat, y.omega)}
    if isinstance(y, BodyState):
        return {"pos": rot.quat_rotate(y.quat, y.vel_b), "quat": rot.quat_derivative(y.quat, y.omega)}
    if isinstance(y, EulerState):
        euler = _check_gimbal(model, y.euler)
        phi, theta = euler[..., 0], euler[..., 1]
        cf, sf, ct, tt = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.tan(theta)
        p, q, r = y.omega[..., 0], y.omega[..., 1], y.omega[..., 2]
        qs = q * sf + r * cf
        rates = jnp.stack([p + tt * qs, q * cf - r * sf, qs / ct], axis=-1)  # T(φ, θ) ω, seed 001 eq. 3.6
        return {"pos": y.vel, "euler": rates}
    raise TypeError(f"unsupported state type {type(y).__name__}")


def _check_gimbal(model: Model, euler: Array) -> Array:
    cos_theta = jnp.cos(euler[..., 1])
    return eqx.error_if(
        euler,
        jnp.abs(cos_theta) < model.gimbal_tol,
        "Euler formulation: pitch is within gimbal_tol of ±90 degrees (gimbal lock), where ZYX Euler "
        "angles are singular; use formulation='quaternion' or 'body' for this manoeuvre",
    )


def rates(
    model: Model,
    params: Params,
    y: Any,
    rotor: Array,
    rotor_rate: Array,
    ext_force: Optional[Array] = None,
    ext_torque: Optional[Array] = None,
) -> dict[str, Array]:
    """Derivatives of the velocities (linear and angular)."""
    thrust, torque = body_wrench(model, params, rotor, rotor_rate, y.omega)
    if ext_torque is not None:
        torque = torque + ext_torque
    omega_dot = euler_equations(params, y.omega, torque)
    g = params.gravity
    inv_m = 1.0 / params.mass
    if isinstance(y, (State, EulerState)):
        if isinstance(y, State):
            to_world = lambda v: rot.quat_rotate(y.quat, v)
            to_body = lambda v: rot.quat_rotate_inverse(y.quat, v)
        else:
            r_wb = rot.euler_to_rotmat(y.euler)
            to_world = lambda v: jnp.einsum("...ij,...j->...i", r_wb, v)
            to_body = lambda v: jnp.einsum("...ji,...j->...i", r_wb, v)
        f_b = body_force(model, params, thrust, to_body(y.vel) if model.drag else None)
        acc = to_world(f_b) * inv_m[..., None]
        if ext_force is not None:
            acc = acc + ext_force * inv_m[..., None]
        acc = acc - g[..., None] * _E_Z.astype(acc.dtype)
        return {"vel": acc, "omega": omega_dot}
    if isinstance(y, BodyState):
        f_b = body_force(model, params, thrust, y.vel_b)
        if ext_force is not None:
            f_b = f_b + rot.quat_rotate_inverse(y.quat, ext_force)
        w = y.quat
        # R(q)ᵀ (0, 0, -g): minus g times the third row of W_R_B.
        g_b = -g[..., None] * jnp.stack(
            [2 * (w[..., 1] * w[..., 3] - w[..., 0] * w[..., 2]),
             2 * (w[..., 2] * w[..., 3] + w[..., 0] * w[..., 1]),
             w[..., 0] ** 2 - w[..., 1] ** 2 - w[..., 2] ** 2 + w[..., 3] ** 2],
            axis=-1,
        )
        acc_b = f_b * inv_m[..., None] + g_b - rot.cross(y.omega, y.vel_b)
        return {"vel_b": acc_b, "omega": omega_dot}
    raise TypeError(f"unsupported state type {type(y).__name__}")


def vector_field(model: Model, params: Params, y: Any, rotor: Array, rotor_rate: Array, ext_force=None, ext_torque=None) -> Any:
    """Full time derivative of the rigid-body part of ``y`` (rotor excluded)."""
    return y.replace(**kinematics(model, y), **rates(model, params, y, rotor, rotor_rate, ext_force, ext_torque))
