"""Physical parameters: a pytree of arrays, validated, with named presets.

Every physical number is an array leaf, so it can be batched with ``vmap``
(one value per vehicle) and differentiated. The only static field is the unit
of the rotor command, which fixes the units of ``thrust_coef`` and friends.

Rotor model, per rotor with rotor speed (or command) ``u`` in ``command_unit``::

    F_i = thrust_const + thrust_lin · u + thrust_coef · u²     [N]  (the Crazyflie modelling chapter, eq. 3.20: C_F)
    M_i = moment_coef · u²                                     [N m] (C_M)
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from quadjax._pytree import pytree_dataclass, static_field

__all__ = [
    "COMMAND_UNITS",
    "FIELD_SHAPES",
    "FIELD_UNITS",
    "FORSTER_INERTIA",
    "FORSTER_THRUST_PWM",
    "FORSTER_TORQUE_PER_THRUST",
    "PRESETS",
    "PWM_MAX",
    "Params",
    "RAD_S_PER_UNIT",
    "RPM_OFFSET",
    "RPM_OFFSET_2_0",
    "RPM_PER_PWM",
    "RPM_PER_PWM_2_0",
    "astype",
    "broadcast_params",
    "crazyflie20",
    "crazyflie21",
    "eschmann2024",
    "has_aero_moments",
    "has_com_offset",
    "with_terms_of",
    "hover_command",
    "in_command_unit",
    "linear_thrust",
    "LINEAR_LAW_RESIDUAL",
    "luis2016",
    "make_params",
    "params_from_dict",
    "params_to_dict",
    "preset",
    "pwm_params",
    "rotor_thrust_at",
    "thrust_to_command",
    "validate_params",
]

COMMAND_UNITS = ("pwm", "rpm", "rad_s")

#: Factor that turns a rotor speed in each unit into rad/s (PWM has none).
RAD_S_PER_UNIT = {"rpm": 2.0 * math.pi / 60.0, "rad_s": 1.0}


@pytree_dataclass
class Params:
    """Physical parameters of one vehicle (leading axes batch several).

    Attributes:
      mass: () kg.
      inertia: (3,) kg m², principal moments (Ixx, Iyy, Izz) in the body frame.
      arm_length: () m, centre of mass to rotor axis.
      thrust_coef: () N/unit², C_F.
      moment_coef: () N m/unit², C_M (rotor drag moment).
      thrust_lin: () N/unit, linear thrust term (0 for the pure quadratic law).
      thrust_const: () N, constant thrust term.
      drag: (3, 3) N s/m, linear drag matrix in the body frame: F_b = -drag · v_b.
      tau_up: () s, motor time constant while the rotor speeds up.
      tau_down: () s, motor time constant while it slows down.
      rotor_inertia: () kg m², moment of inertia of one rotor about its axis; with
        PWM commands its angular momentum per PWM count, N m s (``I_r dΩ/dPWM``,
        see :func:`pwm_params`). Used with ``Model(gyroscopic=True)``.
      rate_damping: (3,) N m s/rad, aerodynamic damping of the body rates,
        ``τ = -diag(rate_damping) ω`` (used with ``Model(aero_moments=True)``).
      velocity_moment: (3, 3) N s, moment linear in the body-frame velocity,
        ``τ = velocity_moment · v_b`` (rotor drag / blade flapping: a lateral
        velocity tilts the rotor discs; used with ``Model(aero_moments=True)``).
      com_offset: (2,) m, centre of mass in the body xy-plane, measured from
        the rotors' centre (the origin of the layout's rotor positions): the
        thrust then acts about it, ``τ_x += -c_y T``, ``τ_y += c_x T`` with
        ``T`` the collective thrust (used with ``Model(com_offset=True)``).
      gravity: () m/s², acting along world -z.
      u_min: () unit, lowest rotor command (used by controllers to saturate).
      u_max: () unit, highest rotor command.
      command_unit: static, one of ``"pwm"``, ``"rpm"``, ``"rad_s"``.
    """

    mass: jax.Array
    inertia: jax.Array
    arm_length: jax.Array
    thrust_coef: jax.Array
    moment_coef: jax.Array
    thrust_lin: jax.Array
    thrust_const: jax.Array
    drag: jax.Array
    tau_up: jax.Array
    tau_down: jax.Array
    rotor_inertia: jax.Array
    rate_damping: jax.Array
    velocity_moment: jax.Array
    com_offset: jax.Array
    gravity: jax.Array
    u_min: jax.Array
    u_max: jax.Array
    command_unit: str = static_field(default="rpm")


#: Trailing shape each field must have.
FIELD_SHAPES: dict[str, tuple[int, ...]] = {
    "mass": (),
    "inertia": (3,),
    "arm_length": (),
    "thrust_coef": (),
    "moment_coef": (),
    "thrust_lin": (),
    "thrust_const": (),
    "drag": (3, 3),
    "tau_up": (),
    "tau_down": (),
    "rotor_inertia": (),
    "rate_damping": (3,),
    "velocity_moment": (3, 3),
    "com_offset": (2,),
    "gravity": (),
    "u_min": (),
    "u_max": (),
}

FIELD_UNITS = {
    "mass": "kg",
    "inertia": "kg m^2",
    "arm_length": "m",
    "thrust_coef": "N/unit^2",
    "moment_coef": "N m/unit^2",
    "thrust_lin": "N/unit",
    "thrust_const": "N",
    "drag": "N s/m",
    "tau_up": "s",
    "tau_down": "s",
    "rotor_inertia": "kg m^2",
    "rate_damping": "N m s/rad",
    "velocity_moment": "N s",
    "com_offset": "m",
    "gravity": "m/s^2",
    "u_min": "unit",
    "u_max": "unit",
}


def thrust_to_command(params: Params, thrust: jax.Array) -> jax.Array:
    """Invert the per-rotor thrust law: the command ``u ≥ 0`` giving ``thrust`` N.

    Solves ``thrust_coef·u² + thrust_lin·u + thrust_const = thrust`` with the
    numerically stable root. Thrust below ``thrust_const`` has no non-negative
    solution: the result is then ``u = 0`` -- callers that need to know should
    compare against ``thrust_const`` themselves.
    """
    a, b, c = params.thrust_coef, params.thrust_lin, params.thrust_const - thrust
    disc = jnp.maximum(b * b - 4.0 * a * c, 0.0)
    # u = (-b + sqrt(disc)) / (2a) = -2c / (b + sqrt(disc)); the latter avoids cancellation.
    denom = b + jnp.sqrt(disc)
    safe = jnp.where(denom > 0, denom, 1.0)
    return jnp.where(denom > 0, jnp.maximum(-2.0 * c / safe, 0.0), 0.0)


def hover_command(params: Params, num_rotors: int = 4) -> jax.Array:
    """Rotor command at which ``num_rotors`` equal rotors carry the weight ``m g``."""
    return thrust_to_command(params, params.mass * params.gravity / num_rotors)


def make_params(
    *,
    mass: float,
    inertia: Any,
    arm_length: float,
    thrust_coef: float,
    moment_coef: float,
    thrust_lin: float = 0.0,
    thrust_const: float = 0.0,
    drag: Any = 0.0,
    tau_up: float = 0.05,
    tau_down: float | None = None,
    rotor_inertia: float = 0.0,
    rate_damping: Any = 0.0,
    velocity_moment: Any = 0.0,
    com_offset: Any = 0.0,
    gravity: float = 9.81,
    u_min: float = 0.0,
    u_max: float = math.inf,
    command_unit: str = "rpm",
    dtype: Any = None,
    validate: bool = True,
) -> Params:
    """Build (and by default validate) a :class:`Params`.

    ``drag`` may be a scalar (isotropic), a (3,) diagonal or a (3, 3) matrix;
    ``rate_damping`` a scalar or (3,); ``velocity_moment`` 0 or a (3, 3) matrix;
    ``com_offset`` 0 or (x, y) m.
    ``tau_down`` defaults to ``tau_up``. ``dtype`` defaults to JAX's default
    float (float32 unless ``jax_enable_x64``).
    """
    dtype = dtype or jnp.zeros(()).dtype
    drag_arr = np.asarray(drag, dtype=float)
    if drag_arr.shape == ():
        drag_arr = np.diag(np.full(3, float(drag_arr)))
    elif drag_arr.shape == (3,):
        drag_arr = np.diag(drag_arr)
    values = dict(
        mass=mass,
        inertia=inertia,
        arm_length=arm_length,
        thrust_coef=thrust_coef,
        moment_coef=moment_coef,
        thrust_lin=thrust_lin,
        thrust_const=thrust_const,
        drag=drag_arr,
        tau_up=tau_up,
        tau_down=tau_up if tau_down is None else tau_down,
        rotor_inertia=rotor_inertia,
        rate_damping=np.broadcast_to(np.asarray(rate_damping, dtype=float), (3,)),
        velocity_moment=np.broadcast_to(np.asarray(velocity_moment, dtype=float), (3, 3)),
        com_offset=np.broadcast_to(np.asarray(com_offset, dtype=float), (2,)),
        gravity=gravity,
        u_min=u_min,
        u_max=u_max,
    )
    if command_unit not in COMMAND_UNITS:
        raise ValueError(f"command_unit = {command_unit!r}, expected one of {COMMAND_UNITS}")
    if validate:
        validate_params(values)
    params = Params(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()}, command_unit=command_unit)
    return params


def validate_params(params: Params | dict) -> None:
    """Check shapes and physical validity eagerly; raise ``ValueError`` naming the field.

    Works on concrete values only (call it outside ``jit``). Leading batch axes
    are allowed; every element is checked.

    Raises:
      ValueError: wrong trailing shape, NaN/inf, non-positive mass, inertia,
        arm length, thrust coefficient or time constant, negative moment
        coefficient or rotor inertia, inertia violating the triangle
        inequality, or ``u_max <= u_min``.
    """
    vals = params if isinstance(params, dict) else {k: getattr(params, k) for k in FIELD_SHAPES}
    if not isinstance(params, dict) and params.command_unit not in COMMAND_UNITS:
        raise ValueError(f"command_unit = {params.command_unit!r}, expected one of {COMMAND_UNITS}")
    arrs: dict[str, np.ndarray] = {}
    batch: tuple[int, ...] | None = None
    for name, trailing in FIELD_SHAPES.items():
        if name not in vals:
            raise ValueError(f"params: missing field {name!r}")
        try:
            a = np.asarray(vals[name], dtype=float)
        except (TypeError, jax.errors.TracerArrayConversionError) as e:
            raise ValueError(f"params.{name}: cannot validate a traced value; validate outside jit") from e
        nd = len(trailing)
        if a.ndim < nd or (nd and a.shape[-nd:] != trailing):
            raise ValueError(f"params.{name}: shape {a.shape}, expected {trailing} (with optional leading batch axes)")
        lead = a.shape[: a.ndim - nd]
        if batch is None or len(lead) > len(batch):
            batch = lead
        arrs[name] = a
    for name, a in arrs.items():
        bad = ~np.isfinite(a) if name != "u_max" else np.isnan(a)
        if bad.any():
            raise ValueError(f"params.{name} = {_show(a)}: contains NaN or inf, expected finite values")

    def positive(name: str) -> None:
        a = arrs[name]
        if (a <= 0).any():
            raise ValueError(f"params.{name} = {_show(a)} {FIELD_UNITS[name]}: expected > 0{_where(a <= 0, name)}")

    def nonnegative(name: str) -> None:
        a = arrs[name]
        if (a < 0).any():
            raise ValueError(f"params.{name} = {_show(a)} {FIELD_UNITS[name]}: expected >= 0{_where(a < 0, name)}")

    for name in ("mass", "inertia", "arm_length", "thrust_coef", "tau_up", "tau_down"):
        positive(name)
    for name in ("moment_coef", "rotor_inertia", "gravity", "rate_damping"):
        nonnegative(name)
    i = arrs["inertia"]
    ixx, iyy, izz = i[..., 0], i[..., 1], i[..., 2]
    tol = 1e-9 * np.maximum(np.maximum(ixx, iyy), izz)
    bad = (ixx + iyy < izz - tol) | (iyy + izz < ixx - tol) | (izz + ixx < iyy - tol)
    if bad.any():
        raise ValueError(
            f"params.inertia = {_show(i)} kg m^2: violates the triangle inequality "
            f"(each principal moment must be <= the sum of the other two){_where(bad, 'inertia')}"
        )
    if (arrs["u_max"] <= arrs["u_min"]).any():
        raise ValueError(f"params.u_max = {_show(arrs['u_max'])}: expected > u_min = {_show(arrs['u_min'])}")


def _where(bad: np.ndarray, name: str) -> str:
    """' (first at vehicle index (i,))' for batched values, '' for a single vehicle."""
    lead = bad.ndim - len(FIELD_SHAPES[name])
    if lead <= 0:
        return ""
    flat = bad.reshape(bad.shape[:lead] + (-1,)).any(-1) if len(FIELD_SHAPES[name]) else bad
    idx = tuple(int(k) for k in np.argwhere(flat)[0])
    return f" (first at vehicle index {idx}, {int(flat.sum())} vehicle(s) in all)"


def _show(a: np.ndarray) -> str:
    return np.array2string(np.asarray(a), precision=6, threshold=12)


def has_aero_moments(params: Params) -> bool:
    """Whether concrete ``params`` have a non-zero ``rate_damping`` or ``velocity_moment`` (Model(aero_moments=True))."""
    return any(np.asarray(getattr(params, f)).any() for f in ("rate_damping", "velocity_moment"))


def has_com_offset(params: Params) -> bool:
    """Whether concrete ``params`` have a non-zero ``com_offset`` (Model(com_offset=True))."""
    return bool(np.asarray(params.com_offset).any())


def with_terms_of(model: Any, params: Params) -> Any:
    """``model`` with every flag switched on that concrete ``params`` need: aerodynamic moments, a centre of
    mass, rotor gyroscopics (a non-zero ``rotor_inertia``). Flags already on stay on."""
    return model.replace(
        aero_moments=model.aero_moments or has_aero_moments(params),
        com_offset=model.com_offset or has_com_offset(params),
        gyroscopic=model.gyroscopic or bool(np.asarray(params.rotor_inertia).any()),
    )


def params_to_dict(params: Params) -> dict:
    """Every field of one vehicle's :class:`Params` as JSON-ready values (lists of floats, the unit)."""
    out: dict[str, Any] = {f: np.asarray(getattr(params, f), float).tolist() for f in FIELD_SHAPES}
    out["command_unit"] = params.command_unit
    return out


def params_from_dict(data: Mapping[str, Any], *, source: str = "params", dtype: Any = None) -> Params:
    """The inverse of :func:`params_to_dict`, validated; errors name ``source`` and the field."""
    optional = {
        "rate_damping": np.zeros(3),
        "velocity_moment": np.zeros((3, 3)),  # absent in older files
        "com_offset": np.zeros(2),
    }
    data = {**optional, **data}
    missing = [f for f in (*FIELD_SHAPES, "command_unit") if f not in data]
    if missing:
        raise ValueError(f"{source}: missing fields {missing}")
    fields = {}
    for f, shape in FIELD_SHAPES.items():
        try:
            a = np.asarray(data[f], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{source}.{f} = {data[f]!r}: expected a number or an array of numbers") from None
        if a.shape != shape:
            raise ValueError(f"{source}.{f} has shape {a.shape}, expected {shape}")
        fields[f] = a
    unit = data["command_unit"]
    if unit not in COMMAND_UNITS:
        raise ValueError(f"{source}.command_unit = {unit!r}, expected one of {COMMAND_UNITS}")
    validate_params(fields)
    dtype = dtype or jnp.zeros(()).dtype
    return Params(**{k: jnp.asarray(v, dtype) for k, v in fields.items()}, command_unit=unit)


def broadcast_params(params: Params, n: int) -> Params:
    """Tile one vehicle's parameters to a batch of ``n`` (leading axis)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), params)


def astype(params: Params, dtype: Any) -> Params:
    """Cast every leaf to ``dtype`` (e.g. ``jnp.float64`` with x64 enabled)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), params)


# --------------------------------------------------------------------------
# Presets
# --------------------------------------------------------------------------


#: J. Förster's identification of the Crazyflie 2.0 (BSc thesis, ETH Zürich, 2015): thrust per motor
#: against PWM, ``F = a·pwm² + b·pwm + c`` (N), rotor speed ``rpm = RPM_PER_PWM_2_0·pwm + RPM_OFFSET_2_0``
#: and yaw moment ``M = FORSTER_TORQUE_PER_THRUST · F`` (plus a small constant not modelled).
FORSTER_THRUST_PWM = (2.130295e-11, 1.032633e-6, 5.484560e-4)
RPM_PER_PWM_2_0 = 0.2685
RPM_OFFSET_2_0 = 4070.3
FORSTER_TORQUE_PER_THRUST = 0.005964552
FORSTER_INERTIA = (16.571710e-6, 16.655602e-6, 29.261652e-6)


def crazyflie20(dtype: Any = None) -> Params:
    """Crazyflie 2.0 after J. Förster, "System Identification of the Crazyflie
    2.0 Nano Quadrocopter", BSc thesis, ETH Zürich, 2015. Commands in rpm.

    * mass 0.027 kg -- measured (without decks);
    * inertia (16.57, 16.66, 29.26)e-6 kg m² -- measured (pendulum), the
      diagonal of Förster's tensor (the off-diagonal terms, below 2e-6, are
      left out), the values the Crazyflie firmware's controllers use;
    * thrust -- measured on a load cell against PWM (:data:`FORSTER_THRUST_PWM`),
      written in rpm through his rpm = 0.2685·PWM + 4070.3: a polynomial
      ``F = 2.955e-10 u² + 1.440e-6 u - 0.0102`` N (u in rpm, exact over the
      measured range, not meant below it);
    * C_M -- from Förster's measured torque per thrust, 0.005964552 m (the
      firmware's thrust-to-torque ratio): the yaw moment C_M u² equals that
      ratio times the thrust at hover;
    * arm length 0.046 m -- Bitcraze's geometry (92 mm motor-to-motor diagonal);
    * drag diag(5.6, 5.6, 6.3)e-3 N s/m -- Förster's rotor-speed-proportional
      drag (about 9.2e-7 and 10.3e-7 kg/rad times the sum of rotor speeds)
      evaluated at hover, an approximation;
    * motor time constants 0.05 s -- assumed (not part of Förster's work);
    * command range 0 to 21666 rpm -- full PWM through the rpm map.
    """
    a, b, c = FORSTER_THRUST_PWM
    k, r0 = RPM_PER_PWM_2_0, RPM_OFFSET_2_0  # pwm = (u - r0) / k
    quad, lin, const = a / k**2, b / k - 2.0 * a * r0 / k**2, a * r0**2 / k**2 - b * r0 / k + c
    mass = 0.027
    return make_params(
        mass=mass,
        inertia=FORSTER_INERTIA,
        arm_length=0.046,
        thrust_coef=quad,
        thrust_lin=lin,
        thrust_const=const,
        moment_coef=_moment_at_hover(mass, 9.81, quad, lin, const),
        drag=(5.6e-3, 5.6e-3, 6.3e-3),
        tau_up=0.05,
        tau_down=0.05,
        gravity=9.81,
        u_min=0.0,
        u_max=21666.0,
        command_unit="rpm",
        dtype=dtype,
    )


def _moment_at_hover(mass: float, gravity: float, quad: float, lin: float, const: float) -> float:
    """C_M such that C_M u_h² = FORSTER_TORQUE_PER_THRUST × the hover thrust per rotor, for a thrust polynomial."""
    f_h = mass * gravity / 4.0
    u_h = (-lin + math.sqrt(lin * lin - 4.0 * quad * (const - f_h))) / (2.0 * quad)
    return FORSTER_TORQUE_PER_THRUST * f_h / u_h**2


def luis2016(dtype: Any = None) -> Params:
    """Crazyflie 2.0 as modelled by C. Luis and J. Le Ny, "Design of a Trajectory
    Tracking Controller for a Nanoquadcopter", Polytechnique Montréal, 2016
    (arXiv 1608.05786). Commands in rpm.

    * C_T = 3.1582e-10 N/rpm², C_D = 7.9379e-12 N m/rpm² -- as published (from
      static thrust and torque tests);
    * inertia diag(1.395, 1.436, 2.173)e-5 kg m² -- as published;
    * mass 0.027 kg, arm 0.03973 m (centre to rotor) -- as published;
    * motor time constants 0.05 s, no drag, 0 to 21702 rpm -- assumed.

    Until 2026 quadjax's ``crazyflie20`` preset carried these values under
    Förster's name; Förster's own measurement is :func:`crazyflie20`.
    """
    return make_params(
        mass=0.027,
        inertia=(1.395e-5, 1.436e-5, 2.173e-5),
        arm_length=0.03973,
        thrust_coef=3.1582e-10,
        moment_coef=7.9379e-12,
        tau_up=0.05,
        tau_down=0.05,
        gravity=9.81,
        u_min=0.0,
        u_max=21702.0,
        command_unit="rpm",
        dtype=dtype,
    )


def eschmann2024(dtype: Any = None) -> Params:
    """Crazyflie 2.1 after J. Eschmann, D. Albani and G. Loianno, "Data-Driven
    System Identification of Quadrotors Subject to Motor Delays", 2024 (arXiv
    2404.07837), identified from the flights of ``arpl-cf21-imu-pwm``.
    Commands in PWM counts (0-65535).

    * thrust per motor ``0.02127 - 0.01118 x + 0.1201 x²`` N with x = PWM/65535
      -- identified (from flight);
    * Ixx 1.029e-5, Iyy 1.105e-5 kg m² -- identified with the rotors at
      ±0.028 m from both body axes (arm 0.0396 m, kept here: inertia estimates
      scale with the lever arm);
    * Izz = 1.83 × the mean of Ixx and Iyy = 1.953e-5 kg m² -- assumed by the
      authors (not identified from motion);
    * motor time constant 0.07 s -- identified (order of magnitude);
    * mass 0.027 kg -- as used by the authors;
    * C_M -- assumed: 0.005964552 m (the firmware's thrust-to-torque ratio)
      times the hover thrust, over the hover PWM squared; no drag -- assumed.
    """
    x = PWM_MAX
    quad, lin, const = 0.1201 / x**2, -0.01118 / x, 0.02127
    mass, g = 0.027, 9.81
    ixy = (1.029e-5, 1.105e-5)
    return make_params(
        mass=mass,
        inertia=(*ixy, 1.83 * 0.5 * sum(ixy)),
        arm_length=0.0396,
        thrust_coef=quad,
        thrust_lin=lin,
        thrust_const=const,
        moment_coef=_moment_at_hover(mass, g, quad, lin, const),
        tau_up=0.07,
        tau_down=0.07,
        gravity=g,
        u_min=0.0,
        u_max=x,
        command_unit="pwm",
        dtype=dtype,
    )


def crazyflie21(dtype: Any = None) -> Params:
    """Crazyflie 2.1 with stock propellers. Commands are rotor speeds in rpm.

    * C_F = 2.2185e-10 N/rpm² -- measured: least-squares fit of total thrust
      against Σ rpm² on Bitcraze's 2021 thrust-stand data for the Crazyflie
      2.1 stock propeller (about 7 % relative RMS residual);
    * command range 0 to 23750 rpm -- measured, the highest rpm on that stand
      at full battery;
    * mass 0.027 kg -- as used by Eschmann, Albani & Loianno (2024) for their
      Crazyflie 2.1 flights;
    * motor time constants 0.07 s -- the order of magnitude identified by
      Eschmann et al. (2024) from flight data;
    * inertia (1.395, 1.436, 2.173)e-5 kg m² -- assumed: Luis & Le Ny's
      Crazyflie 2.0 values (:func:`luis2016`; same frame). Förster's pendulum
      measurement of the 2.0 is larger, (1.66, 1.67, 2.93)e-5;
    * C_M = 0.005964552 m × C_F -- assumed: the thrust-to-torque ratio of the
      Crazyflie firmware;
    * arm length 0.046 m -- Bitcraze's geometry;
    * drag as in :func:`crazyflie20`, rescaled to this vehicle's hover rotor
      speed -- assumed.
    """
    c_f = 2.2185e-10
    hover_ratio = math.sqrt(3.1582e-10 / c_f)  # hover rpm of the 2.1 over the 2.0
    return make_params(
        mass=0.027,
        inertia=(1.395e-5, 1.436e-5, 2.173e-5),
        arm_length=0.046,
        thrust_coef=c_f,
        moment_coef=0.005964552 * c_f,
        drag=tuple(hover_ratio * d for d in (5.6e-3, 5.6e-3, 6.3e-3)),
        tau_up=0.07,
        tau_down=0.07,
        gravity=9.81,
        u_min=0.0,
        u_max=23750.0,
        command_unit="rpm",
        dtype=dtype,
    )


#: Rotor speed against PWM command of the Crazyflie 2.1 stock motor at full battery,
#: ``rpm ≈ RPM_PER_PWM · pwm + RPM_OFFSET`` (Bitcraze's 2021 thrust-stand data).
RPM_PER_PWM = 0.29
RPM_OFFSET = 4600.0
PWM_MAX = 65535.0


def pwm_params(params: Params, rpm_per_pwm: float = RPM_PER_PWM, rpm_offset: float = RPM_OFFSET) -> Params:
    """The same vehicle with rotor commands in PWM counts (0-65535): a starting point for PWM logs.

    Motor drivers set PWM, not rpm; with ``rpm = rpm_per_pwm · pwm + rpm_offset``
    the thrust law becomes a quadratic in PWM with linear and constant terms.
    This returns the *pure quadratic* law in PWM (``thrust_lin = thrust_const
    = 0``) that gives the same thrust and moment as ``params`` at hover, which
    is what identification from PWM logs starts from and fits. Mass,
    inertia, arm, drag and time constants are kept (a first-order lag on the
    PWM equals the lag on the rotor speed when the map is affine);
    ``u_min, u_max = 0, 65535``. ``rotor_inertia`` becomes the rotor's angular
    momentum per PWM count, ``I_r · rpm_per_pwm · 2π/60`` N m s: the map's offset
    adds a constant speed that cancels over the balanced spins of every
    shipped layout, so the gyroscopic and reaction torques are the same.

    Raises:
      ValueError: ``params`` not in rpm, or the hover PWM outside (0, 65535].
    """
    if params.command_unit != "rpm":
        raise ValueError(f"pwm_params: params.command_unit = {params.command_unit!r}, expected 'rpm'")
    rpm_h = np.asarray(hover_command(params))
    pwm_h = (rpm_h - rpm_offset) / rpm_per_pwm
    if not (np.all(pwm_h > 0) and np.all(pwm_h <= PWM_MAX)):
        raise ValueError(f"pwm_params: hover at {rpm_h} rpm maps to PWM {pwm_h}, outside (0, {PWM_MAX:.0f}]")
    k = (rpm_h / pwm_h) ** 2
    dtype = params.mass.dtype
    return params.replace(
        thrust_coef=jnp.asarray(rotor_thrust_at(params, rpm_h) / pwm_h**2, dtype),
        moment_coef=jnp.asarray(params.moment_coef * k, dtype),
        thrust_lin=jnp.zeros_like(params.thrust_lin),
        thrust_const=jnp.zeros_like(params.thrust_const),
        rotor_inertia=jnp.asarray(params.rotor_inertia * rpm_per_pwm * RAD_S_PER_UNIT["rpm"], dtype),
        u_min=jnp.zeros_like(params.u_min),
        u_max=jnp.full_like(params.u_max, PWM_MAX),
        command_unit="pwm",
    )


#: The thrust-law coefficient a linear law keeps, relative to the quadratic law with the same hover thrust: small
#: enough to leave the law linear (1e-6 of the hover thrust), positive as :func:`validate_params` asks.
LINEAR_LAW_RESIDUAL = 1e-6


def linear_thrust(params: Params, hover: Any) -> Params:
    """The same vehicle with rotor thrust linear in the command, carrying the weight at command ``hover``.

    ``F = thrust_lin · u`` with ``thrust_lin = m g / (4 hover)`` (``thrust_const = 0``; ``thrust_coef``
    kept at :data:`LINEAR_LAW_RESIDUAL` of the quadratic law's, so it stays positive). This is the law of a
    command that *is* a thrust: the Crazyflie firmware's mixer output before its battery compensation (on by
    default on the Crazyflie 2.X in current firmware), which turns that thrust into the PWM that gives it at the
    present battery voltage; it also serves a PWM log whose torque it fits better (NanoBench's). The yaw moment keeps its quadratic law, rescaled
    so that its ratio to thrust at hover is the one ``params`` has.

    Raises:
      ValueError: ``hover`` not positive.
    """
    hover = float(np.asarray(hover))
    if not hover > 0:
        raise ValueError(f"linear_thrust: hover = {hover!r}: expected a positive command")
    n = 4
    f_h = params.mass * params.gravity / n
    ratio = params.moment_coef / params.thrust_coef  # m: yaw moment per thrust of the quadratic laws
    return params.replace(
        thrust_lin=f_h / hover,
        thrust_coef=LINEAR_LAW_RESIDUAL * f_h / hover**2,
        thrust_const=jnp.zeros_like(params.thrust_const),
        moment_coef=ratio * f_h / hover**2,
    )


def in_command_unit(params: Params, unit: str, **pwm_map: float) -> Params:
    """``params`` with rotor commands in ``unit``: rpm <-> rad/s exactly, rpm -> PWM by :func:`pwm_params`."""
    if unit not in COMMAND_UNITS:
        raise ValueError(f"unit = {unit!r}, expected one of {COMMAND_UNITS}")
    if unit == params.command_unit:
        return params
    if unit == "pwm":
        return pwm_params(params, **pwm_map)
    if params.command_unit == "pwm":
        raise ValueError("in_command_unit: PWM parameters cannot be converted to rotor speeds without a motor map")
    k = RAD_S_PER_UNIT[unit] / RAD_S_PER_UNIT[params.command_unit]  # new units per old unit
    return params.replace(
        thrust_coef=params.thrust_coef / k**2,
        moment_coef=params.moment_coef / k**2,
        thrust_lin=params.thrust_lin / k,
        u_min=params.u_min * k,
        u_max=params.u_max * k,
        command_unit=unit,
    )


def rotor_thrust_at(params: Params, u: Any) -> jax.Array:
    """Thrust of one rotor (N) at command ``u``."""
    return params.thrust_const + u * (params.thrust_lin + params.thrust_coef * u)


#: Named parameter sets. Provenance (each function's docstring has the details):
#:
#: ==============  ===============  =======  ====  ==========================================  ================================
#: preset          vehicle          mass kg  unit  source                                      measured / identified vs assumed
#: ==============  ===============  =======  ====  ==========================================  ================================
#: crazyflie20     Crazyflie 2.0    0.027    rpm   Förster 2015 (ETH BSc thesis)               thrust, torque ratio, inertia measured; lag assumed
#: luis2016        Crazyflie 2.0    0.027    rpm   Luis & Le Ny 2016 (arXiv 1608.05786)        C_T, C_D, inertia as published; lag assumed
#: crazyflie21     Crazyflie 2.1    0.027    rpm   Bitcraze 2021 thrust stand; Eschmann 2024   C_F measured; inertia, C_M assumed
#: eschmann2024    Crazyflie 2.1    0.027    pwm   Eschmann, Albani & Loianno 2024             thrust polynomial, Ixx, Iyy, lag identified; Izz, C_M assumed
#: ==============  ===============  =======  ====  ==========================================  ================================
PRESETS: dict[str, Callable[..., Params]] = {
    "crazyflie20": crazyflie20,
    "crazyflie21": crazyflie21,
    "luis2016": luis2016,
    "eschmann2024": eschmann2024,
}


def preset(name: str, dtype: Any = None) -> Params:
    """Parameters of a named vehicle (see :data:`PRESETS` for their sources)."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ValueError(f"preset = {name!r}, expected one of {sorted(PRESETS)}") from None
    return factory(dtype=dtype)
