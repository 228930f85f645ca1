"""The wrench model, the motor model and the vector fields of each formulation.

One wrench model feeds all three kinematic formulations:

* rotor ``i`` with speed ``u_i`` (command unit) at body position
  ``(x_i, y_i) = arm_length · layout.xy[i]`` pushes ``F_i`` along body +z and
  applies ``-spin_i · M_i`` about body +z (see :mod:`quadjax.params`);
* thrust ``T = Σ F_i``; torque ``τ = Σ r_i × F_i ẑ`` gives
  ``τx = Σ y_i F_i``, ``τy = -Σ x_i F_i``; ``τz = -Σ spin_i M_i``;
* with ``Model.gyroscopic``: the rotors' angular momentum
  ``h = I_r Σ spin_i Ω_i`` (Ω in rad/s) adds ``-ω × (0, 0, h)`` and their
  acceleration adds ``-I_r Σ spin_i Ω̇_i`` about z (Dorsey's notes §VII.B.2: Γ and
  ``I_M ω̇``);
* drag ``F_b = -D v_b`` in the body frame (Dorsey's notes §VII.A.3 is the isotropic
  case ``D = k_d·I``, for which body and world forms coincide);
* gravity ``(0, 0, -m g)`` in the world frame.

Rigid body (Newton–Euler, Dorsey's notes §V, diagonal inertia ``I``)::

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

import math
from typing import Any, Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp

from quadjax import _components as C
from quadjax._pytree import pytree_dataclass
from quadjax.model import BodyState, EulerState, Model, State
from quadjax.params import RAD_S_PER_UNIT, Params

__all__ = [
    "ComponentParams",
    "MAX_DELAY",
    "body_wrench",
    "component_params",
    "delay_commands",
    "euler_equations",
    "ground_accel",
    "kinematics",
    "kinematics_components",
    "motor_profile",
    "motor_profile_components",
    "motor_step",
    "rates",
    "rates_components",
    "rotor_forces",
    "specific_force",
    "vector_field",
    "vector_field_components",
]

Array = jax.Array


# --------------------------------------------------------------------------
# Parameters in component form (computed once per rollout, outside the loop)
# --------------------------------------------------------------------------


@pytree_dataclass
class ComponentParams:
    """One vehicle's parameters as the hot loop reads them: scalars (tuples of scalars), pre-scaled.

    Built by :func:`component_params` once per rollout, outside the loop. A field
    that is ``None`` is a term the model leaves out, dropped at trace time.

    Attributes:
      ixx, iyy, izz: kg m², principal inertia; ``inv_i``: their inverses.
      inv_m: 1/kg.
      thrust_poly: (const N, lin N/unit, C_F N/unit²) per rotor; const and lin
        ``None`` for ``Model(thrust="quadratic")``.
      thrust_m: the same per unit mass (m/s² per rotor).
      drag_m: (3, 3) tuple of drag per unit mass (1/s), body frame; the
        off-diagonal entries ``None`` for ``Model(drag="diagonal")``.
      drag_axes: ``Model(drag="diagonal")`` only: ``(dx, dy - dx, dz - dx)``
        of the diagonal (the world-frame form of the diagonal drag).
      lever_x, lever_y: arm length over Ixx, Iyy (1/(kg m)); ``moment_z``:
        C_M over Izz.
      coupling: Euler's-equations ratios ``((Izz - Iyy)/Ixx, (Ixx - Izz)/Iyy,
        (Iyy - Ixx)/Izz)``.
      inv_tau_up, inv_tau_down: 1/s, the motor lag's rates.
      g: m/s².
      gyro: rotor inertia times rad/s per command unit (``Model(gyroscopic=True)``).
      aero: (rate damping per unit inertia (3,), velocity moment per unit
        inertia (3, 3)) (``Model(aero_moments=True)``).
      com: torque per unit inertia per specific thrust, ``(-c_y m/Ixx, c_x m/Iyy)``
        (``Model(com_offset=True)``).
    """

    ixx: Any
    iyy: Any
    izz: Any
    inv_i: tuple
    inv_m: Any
    thrust_poly: tuple
    thrust_m: tuple
    drag_m: tuple
    lever_x: Any
    lever_y: Any
    moment_z: Any
    coupling: tuple
    inv_tau_up: Any
    inv_tau_down: Any
    g: Any
    drag_axes: Optional[tuple] = None
    gyro: Any = None
    aero: Optional[tuple] = None
    com: Optional[tuple] = None


def component_params(model: Model, params: Params) -> ComponentParams:
    """Scalars the hot loop needs, unpacked from ``params`` and pre-scaled (:class:`ComponentParams`).

    Everything that is constant over a rollout is combined here, once, so
    each step reads as few per-vehicle arrays as possible: thrust
    coefficients per unit mass, lever arms and moment coefficient per unit
    inertia, the gyroscopic coupling ratios of Euler's equations, drag per
    unit mass.

    ``Model(thrust="quadratic")`` leaves out ``thrust_const`` and
    ``thrust_lin``; ``Model(drag="diagonal")`` reads only the diagonal of
    the drag matrix.
    """
    ixx, iyy, izz = C.unpack(params.inertia)
    inv_m = 1.0 / params.mass
    inv_i = (1.0 / ixx, 1.0 / iyy, 1.0 / izz)
    if model.thrust == "quadratic":
        thrust_poly = (None, None, params.thrust_coef)
        thrust_m = (None, None, params.thrust_coef * inv_m)
    else:
        thrust_poly = (params.thrust_const, params.thrust_lin, params.thrust_coef)  # N per rotor
        thrust_m = (params.thrust_const * inv_m, params.thrust_lin * inv_m, params.thrust_coef * inv_m)
    drag_m = _drag_per_mass(model, params.drag, inv_m)
    drag_axes = aero = com = gyro = None
    if model.drag == "diagonal":
        dx, dy, dz = (drag_m[i][i] for i in range(3))
        drag_axes = (dx, dy - dx, dz - dx)
    if model.aero_moments:  # per unit inertia, row by row
        damp = C.unpack(params.rate_damping)
        rows = [C.unpack(params.velocity_moment[..., i, :]) for i in range(3)]
        aero = (
            tuple(d * k for d, k in zip(damp, inv_i)),
            tuple(tuple(m * k for m in row) for row, k in zip(rows, inv_i)),
        )
    if model.com_offset:  # torque per unit inertia per specific thrust: (-c_y m / Ixx, c_x m / Iyy)
        cx, cy = C.unpack(params.com_offset)
        com = (-cy * params.mass * inv_i[0], cx * params.mass * inv_i[1])
    if model.gyroscopic:
        # In rpm or rad/s, rotor_inertia is the rotor's moment of inertia (kg m²). In PWM it is its angular
        # momentum per PWM count (N m s: I_r dΩ/dPWM), exact for an affine PWM-to-speed map whose constant part
        # cancels over balanced spins; an unbalanced layout would leave that constant momentum out.
        k = RAD_S_PER_UNIT.get(params.command_unit, 1.0)
        if params.command_unit not in RAD_S_PER_UNIT and sum(model.layout.spin) != 0:
            raise ValueError(
                f"Model.gyroscopic with params.command_unit = {params.command_unit!r} needs a layout whose spins "
                f"cancel (layout {model.layout.name!r} has spins {model.layout.spin}); use rpm or rad/s commands"
            )
        gyro = params.rotor_inertia * k
    return ComponentParams(
        ixx=ixx,
        iyy=iyy,
        izz=izz,
        inv_i=inv_i,
        inv_m=inv_m,
        thrust_poly=thrust_poly,
        thrust_m=thrust_m,
        drag_m=drag_m,
        lever_x=params.arm_length * inv_i[0],
        lever_y=params.arm_length * inv_i[1],
        moment_z=params.moment_coef * inv_i[2],
        coupling=((izz - iyy) * inv_i[0], (ixx - izz) * inv_i[1], (iyy - ixx) * inv_i[2]),
        inv_tau_up=1.0 / params.tau_up,
        inv_tau_down=1.0 / params.tau_down,
        g=params.gravity,
        drag_axes=drag_axes,
        gyro=gyro,
        aero=aero,
        com=com,
    )


# --------------------------------------------------------------------------
# Motor model
# --------------------------------------------------------------------------


def _drag_per_mass(model: Model, drag: Array, inv_m: Array) -> tuple:
    rows = [C.unpack(drag[..., i, :]) for i in range(3)]
    if model.drag == "diagonal":  # only the diagonal is read (and scaled): fewer arrays per step
        return tuple(tuple(rows[i][j] * inv_m if i == j else None for j in range(3)) for i in range(3))
    return tuple(tuple(d * inv_m for d in row) for row in rows)


def motor_profile_components(
    model: Model, p: ComponentParams, rotor0: tuple, command: tuple
) -> Callable[[float, Any], tuple[tuple, tuple]]:
    """:func:`motor_profile` on the scalar components (``p`` from :func:`component_params`): the
    function ``profile(c, dt)`` giving the rotor speeds and their rates at the fraction ``c`` of a step."""
    if not model.motor_lag:
        zero = tuple(jnp.zeros_like(c) for c in command)
        return lambda c, dt: (command, zero)
    inv_tau = tuple(jnp.where(u >= r, p.inv_tau_up, p.inv_tau_down) for u, r in zip(command, rotor0))
    delta = tuple(r - u for r, u in zip(rotor0, command))
    cache: dict[float, tuple[tuple, tuple]] = {}

    def profile(c: float, dt: Any) -> tuple[tuple, tuple]:
        if c not in cache:
            if c == 0.0:
                cache[c] = (rotor0, tuple(-d * k for d, k in zip(delta, inv_tau)))
            else:
                d = tuple(dl * jnp.exp(-(c * dt) * k) for dl, k in zip(delta, inv_tau))
                cache[c] = (tuple(u + di for u, di in zip(command, d)), tuple(-di * k for di, k in zip(d, inv_tau)))
        return cache[c]

    return profile


def motor_profile(
    model: Model, params: Params, rotor0: Array, command: Array
) -> Callable[[float, Any], tuple[Array, Array]]:
    """Rotor speed and its rate at fraction ``c`` of a step of length ``dt``.

    Returns ``profile(c, dt) -> (u(c·dt), u̇(c·dt))`` as (n,) arrays.
    """
    prof = motor_profile_components(model, component_params(model, params), C.unpack(rotor0), C.unpack(command))
    return lambda c, dt: tuple(C.pack(x) for x in prof(c, dt))


def motor_step(model: Model, params: Params, rotor: Array, command: Array, dt: Any) -> Array:
    """Rotor speeds after holding ``command`` for ``dt`` (exact)."""
    return motor_profile(model, params, rotor, command)(1.0, dt)[0]


#: Longest transport delay of the commands that :func:`delay_commands` represents (s).
MAX_DELAY = 0.1


def delay_commands(commands: Array, delay: Array, dt: float, max_delay: float = MAX_DELAY) -> Array:
    """``commands`` (..., T, n) delayed by ``delay`` seconds, by linear interpolation between samples.

    Differentiable in ``delay`` (piecewise linear); samples before the start
    repeat the first one. ``delay`` must lie in ``[0, max_delay]``.
    """
    steps = int(math.ceil(max_delay / dt))
    shift = delay / dt
    j = jnp.arange(steps + 1, dtype=commands.dtype)
    w = jnp.maximum(0.0, 1.0 - jnp.abs(j - shift))
    t = commands.shape[-2]
    first = jnp.repeat(commands[..., :1, :], steps, axis=-2)
    padded = jnp.concatenate([first, commands], axis=-2)
    return sum(w[i] * padded[..., steps - i : steps - i + t, :] for i in range(steps + 1))


# --------------------------------------------------------------------------
# Wrench
# --------------------------------------------------------------------------


def rotor_forces(params: Params, rotor: Array) -> Array:
    """Thrust of each rotor in N (any shape)."""
    return params.thrust_const + rotor * (params.thrust_lin + params.thrust_coef * rotor)


def _poly_sum(coef: tuple, u: tuple, ws) -> Any:
    """``Σ w_i (c0 + c1 u_i + c2 u_i²)`` with static weights; the c0 term vanishes when ``Σ w = 0``.

    ``None`` coefficients (``Model(thrust="quadratic")``) are left out.
    """
    c0, c1, c2 = coef
    total = c2 * C.weighted_sum([ui * ui for ui in u], ws)
    if c1 is not None:
        total = total + c1 * C.weighted_sum(list(u), ws)
    wsum = float(sum(ws))
    return total + wsum * c0 if c0 is not None and abs(wsum) > 1e-12 else total


def _specific_wrench(model: Model, p: ComponentParams, u: tuple, rate: tuple, omega: tuple) -> tuple[Any, tuple]:
    """Thrust per unit mass (m/s²) and torque per unit inertia (rad/s², per axis) from the rotors."""
    layout = model.layout
    xs = [xy[0] for xy in layout.xy]
    ys = [xy[1] for xy in layout.xy]
    thrust_m = _poly_sum(p.thrust_m, u, [1.0] * len(u))
    ax = p.lever_x * _poly_sum(p.thrust_poly, u, ys)
    ay = -p.lever_y * _poly_sum(p.thrust_poly, u, xs)
    az = -p.moment_z * C.weighted_sum([ui * ui for ui in u], layout.spin)
    if p.com is not None:  # the thrust acts about a centre of mass off the rotors' centre
        ax = ax + p.com[0] * thrust_m
        ay = ay + p.com[1] * thrust_m
    if p.gyro is not None:
        h = p.gyro * C.weighted_sum(list(u), layout.spin)
        hdot = p.gyro * C.weighted_sum(list(rate), layout.spin)
        ax = ax - omega[1] * h * p.inv_i[0]
        ay = ay + omega[0] * h * p.inv_i[1]
        az = az - hdot * p.inv_i[2]
    return thrust_m, (ax, ay, az)


def body_wrench(model: Model, params: Params, rotor: Array, rotor_rate: Array, omega: Array) -> tuple[Array, Array]:
    """Collective thrust (N, along body +z) and body torque (3,) N m from the rotors."""
    n = model.layout.num_rotors
    if jnp.shape(rotor)[-1:] != (n,):
        raise ValueError(
            f"rotor speeds have shape {jnp.shape(rotor)}, expected ({n},) for layout {model.layout.name!r}"
        )
    # The integrator's own (mass- and inertia-scaled) wrench, scaled back to N and N m.
    p = component_params(model, params)
    thrust_m, alpha = _specific_wrench(model, p, C.unpack(rotor), C.unpack(rotor_rate), C.unpack(omega))
    return thrust_m * params.mass, C.pack(tuple(a * i for a, i in zip(alpha, (p.ixx, p.iyy, p.izz))))


def _euler_equations(p: ComponentParams, omega: tuple, alpha: tuple) -> tuple:
    """``ω̇ = α - I⁻¹(ω × I ω)`` with ``α = I⁻¹ τ`` (diagonal inertia)."""
    wx, wy, wz = omega
    return (
        alpha[0] - p.coupling[0] * wy * wz,
        alpha[1] - p.coupling[1] * wx * wz,
        alpha[2] - p.coupling[2] * wx * wy,
    )


def euler_equations(params: Params, omega: Array, torque: Array) -> Array:
    """``ω̇ = I⁻¹ (τ - ω × I ω)`` for a diagonal inertia (the Crazyflie modelling chapter, eq. 3.26)."""
    p = component_params(Model(gyroscopic=False), params)
    alpha = tuple(t * k for t, k in zip(C.unpack(torque), p.inv_i))
    return C.pack(_euler_equations(p, C.unpack(omega), alpha))


# --------------------------------------------------------------------------
# Vector fields, split into kinematics (position/attitude) and rates
# (velocities), per formulation. ``y`` holds tuples of scalars.
# --------------------------------------------------------------------------


def kinematics_components(model: Model, y: Any) -> dict[str, tuple]:
    """:func:`kinematics` on a state whose fields are tuples of scalars (see :mod:`quadjax._components`)."""
    if isinstance(y, State):
        return {"pos": y.vel, "quat": C.quat_derivative(y.quat, y.omega)}
    if isinstance(y, BodyState):
        return {"pos": C.rotate(y.quat, y.vel_b), "quat": C.quat_derivative(y.quat, y.omega)}
    if isinstance(y, EulerState):
        phi, theta, _ = _check_gimbal(model, y.euler)
        cf, sf, ct, tt = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.tan(theta)
        p, q, r = y.omega
        qs = q * sf + r * cf
        return {
            "pos": y.vel,
            "euler": (p + tt * qs, q * cf - r * sf, qs / ct),
        }  # T(φ, θ) ω, the Crazyflie modelling chapter, eq. 3.6
    raise TypeError(f"unsupported state type {type(y).__name__}")


def _check_gimbal(model: Model, euler: tuple) -> tuple:
    return eqx.error_if(
        euler,
        jnp.abs(jnp.cos(euler[1])) < model.gimbal_tol,
        "Euler formulation: pitch is within gimbal_tol of ±90 degrees (gimbal lock), where ZYX Euler "
        "angles are singular; use formulation='quaternion' or 'body' for this manoeuvre",
    )


def rates_components(
    model: Model, p: ComponentParams, y: Any, rotor: tuple, rotor_rate: tuple, ext_force=None, ext_torque=None
) -> dict[str, tuple]:
    """:func:`rates` on the scalar components: the derivatives of the velocities and body rates."""
    thrust_m, alpha = _specific_wrench(model, p, rotor, rotor_rate, y.omega)
    if ext_torque is not None:
        alpha = tuple(a + t * k for a, t, k in zip(alpha, ext_torque, p.inv_i))
    if p.aero is not None:
        alpha = _aero_moments(p, alpha, y)
    omega_dot = _euler_equations(p, y.omega, alpha)
    if isinstance(y, State) and model.drag == "diagonal":
        # Diagonal body drag seen from the world: R diag(d) Rᵀ v = dx v +
        # (dy - dx)(b_y·v) b_y + (dz - dx)(b_z·v) b_z, with b_y, b_z the
        # body axes in the world frame (Σ b_k b_kᵀ = I). Two columns of R
        # instead of all of R plus two transforms: RK4 is ~8 % faster. The
        # integrator's stages see quaternions slightly off the unit sphere,
        # where the quadratic form of R is |q|² times a rotation; the dx
        # term carries the same |q|⁴ as R diag(d) Rᵀ, so both forms are one
        # function (equal to rounding), not merely equal on unit quaternions.
        rows = C.quat_to_rotmat_rows(y.quat)  # only the two columns used are computed (XLA drops the rest)
        b_y, b_z = (tuple(r[k] for r in rows) for k in (1, 2))
        v = y.vel
        dx, dyx, dzx = p.drag_axes
        n2 = sum(c * c for c in y.quat)
        dx = dx * (n2 * n2)
        s_y = dyx * (b_y[0] * v[0] + b_y[1] * v[1] + b_y[2] * v[2])
        s_z = thrust_m - dzx * (b_z[0] * v[0] + b_z[1] * v[1] + b_z[2] * v[2])
        a_w = tuple(s_z * b_z[i] - s_y * b_y[i] - dx * v[i] for i in range(3))
        if ext_force is not None:
            a_w = tuple(a + f * p.inv_m for a, f in zip(a_w, ext_force))
        if model.ground is not None:
            a_w = tuple(a + c for a, c in zip(a_w, ground_accel(model.ground, p.g, y.pos, y.vel)))
        return {"vel": (a_w[0], a_w[1], a_w[2] - p.g), "omega": omega_dot}
    if isinstance(y, (State, EulerState)):
        if isinstance(y, State):
            r_wb = C.quat_to_rotmat_rows(y.quat)
            to_world = lambda v: C.matvec(r_wb, v)
            to_body = lambda v: C.matvec_t(r_wb, v)
        else:
            r_wb = C.euler_rotmat(y.euler)
            to_world = lambda v: C.matvec(r_wb, v)
            to_body = lambda v: C.matvec_t(r_wb, v)
        a_b = _specific_force(model, p, thrust_m, to_body(y.vel) if model.drag else None)
        a_w = to_world(a_b)
        if ext_force is not None:
            a_w = tuple(a + f * p.inv_m for a, f in zip(a_w, ext_force))
        if model.ground is not None:
            a_w = tuple(a + c for a, c in zip(a_w, ground_accel(model.ground, p.g, y.pos, y.vel)))
        return {"vel": (a_w[0], a_w[1], a_w[2] - p.g), "omega": omega_dot}
    if isinstance(y, BodyState):
        a_b = _specific_force(model, p, thrust_m, y.vel_b)
        if ext_force is not None:
            a_b = tuple(a + f * p.inv_m for a, f in zip(a_b, C.rotate_inverse(y.quat, ext_force)))
        if model.ground is not None:
            contact = ground_accel(model.ground, p.g, y.pos, C.rotate(y.quat, y.vel_b))
            a_b = tuple(a + c for a, c in zip(a_b, C.rotate_inverse(y.quat, contact)))
        zb = C.quat_to_rotmat_rows(y.quat)[2]  # world z-axis in the body frame
        wxv = C.cross(y.omega, y.vel_b)
        return {"vel_b": tuple(a_b[i] - p.g * zb[i] - wxv[i] for i in range(3)), "omega": omega_dot}
    raise TypeError(f"unsupported state type {type(y).__name__}")


def ground_accel(ground: Any, g: Any, pos: tuple, vel: tuple) -> tuple:
    """World-frame acceleration (m/s²) the ground plane gives a vehicle at ``pos`` moving at ``vel`` (components).

    See :class:`quadjax.model.Ground`: a smooth spring-damper normal force and smooth Coulomb friction.
    """
    x = (ground.height - pos[2]) / ground.width
    depth = ground.width * jax.nn.softplus(x)
    weight = jax.nn.sigmoid(x)
    w = 2.0 * math.pi * ground.frequency
    f = w * w * depth - 2.0 * ground.damping_ratio * w * vel[2] * weight
    eps = 1e-3 * g
    normal = weight * 0.5 * (f + jnp.sqrt(f * f + eps * eps))  # smooth max(f, 0): no pull as it leaves
    speed = jnp.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + ground.slip * ground.slip)
    k = -ground.friction * normal / speed
    return (k * vel[0], k * vel[1], normal)


def _aero_moments(p: ComponentParams, alpha: tuple, y: Any) -> tuple:
    """``alpha`` plus ``I⁻¹ (velocity_moment · v_b - diag(rate_damping) ω)``."""
    damp, vm = p.aero
    if isinstance(y, State):
        v_b = C.rotate_inverse(y.quat, y.vel)
    elif isinstance(y, EulerState):
        v_b = C.matvec_t(C.euler_rotmat(y.euler), y.vel)
    else:
        v_b = y.vel_b
    return tuple(
        a - d * w + row[0] * v_b[0] + row[1] * v_b[1] + row[2] * v_b[2]
        for a, d, w, row in zip(alpha, damp, y.omega, vm)
    )


def _specific_force(model: Model, p: ComponentParams, thrust_m: Any, vel_b: Optional[tuple]) -> tuple:
    """Thrust plus drag per unit mass in the body frame (m/s²)."""
    if not model.drag:
        z = jnp.zeros_like(thrust_m)
        return (z, z, thrust_m)
    if model.drag == "diagonal":
        d = tuple(p.drag_m[i][i] * vel_b[i] for i in range(3))
    else:
        d = C.matvec(p.drag_m, vel_b)
    return (-d[0], -d[1], thrust_m - d[2])


def specific_force(model: Model, params: Params, state: State) -> Array:
    """What an accelerometer at the centre of mass reads, in the body frame (m/s²), for (..., ) states.

    The integrator's own thrust-plus-drag per unit mass (``(thrust ẑ - D v_b)/m``):
    gravity is not felt, so a hovering vehicle reads ``+g`` along body z.
    Quaternion formulation; any leading axes (e.g. a trajectory).
    """
    p = component_params(model, params)
    u = C.unpack(state.rotor)
    thrust_m = _poly_sum(p.thrust_m, u, [1.0] * len(u))
    vel_b = C.matvec_t(C.quat_to_rotmat_rows(C.unpack(state.quat)), C.unpack(state.vel)) if model.drag else None
    return jnp.stack(_specific_force(model, p, thrust_m, vel_b), axis=-1)


def vector_field_components(
    model: Model, p: ComponentParams, y: Any, rotor: tuple, rotor_rate: tuple, ext_force=None, ext_torque=None
) -> Any:
    """:func:`vector_field` on the scalar components: what the integrators of :mod:`quadjax.simulate` step."""
    return y.replace(
        **kinematics_components(model, y), **rates_components(model, p, y, rotor, rotor_rate, ext_force, ext_torque)
    )


# Array-level versions of the vector field (one vehicle, or any leading axes).


def _unpack_y(y: Any) -> Any:
    return C.unpack_tree(y.replace(rotor=None)) if getattr(y, "rotor", None) is not None else C.unpack_tree(y)


def kinematics(model: Model, y: Any) -> dict[str, Array]:
    """Derivatives of position and attitude given the velocities in state ``y``."""
    return {k: C.pack(v) for k, v in kinematics_components(model, _unpack_y(y)).items()}


def rates(
    model: Model,
    params: Params,
    y: Any,
    rotor: Array,
    rotor_rate: Array,
    ext_force: Optional[Array] = None,
    ext_torque: Optional[Array] = None,
) -> dict[str, Array]:
    """Derivatives of the velocities (linear and angular) of state ``y``."""
    p = component_params(model, params)
    ef = None if ext_force is None else C.unpack(ext_force)
    et = None if ext_torque is None else C.unpack(ext_torque)
    out = rates_components(model, p, _unpack_y(y), C.unpack(rotor), C.unpack(rotor_rate), ef, et)
    return {k: C.pack(v) for k, v in out.items()}


def vector_field(
    model: Model, params: Params, y: Any, rotor: Array, rotor_rate: Array, ext_force=None, ext_torque=None
) -> Any:
    """Full time derivative of the rigid-body part of state ``y`` (its ``rotor`` field becomes None)."""
    d = {**kinematics(model, y), **rates(model, params, y, rotor, rotor_rate, ext_force, ext_torque)}
    return y.replace(rotor=None, **d)
