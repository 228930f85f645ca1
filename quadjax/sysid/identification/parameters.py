"""The names identify fits and fixes: fittable parameters and their units, nuisances, groups, and reading
or setting one named value of a :class:`~quadjax.params.Params`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp

from quadjax.params import (
    RAD_S_PER_UNIT,
    RPM_OFFSET,
    RPM_PER_PWM,
    Params,
)

__all__ = [
    "AERO",
    "ANGLES",
    "COM",
    "DEFAULT_FIT",
    "DELAY",
    "DELAY_START",
    "FITTABLE",
    "FIXABLE_ONLY",
    "GROUPS",
    "INERTIA_NAMES",
    "MOTOR_SCALE",
    "NUISANCE",
    "RATIO",
    "RPM_MAP",
    "RPM_MAP_START",
    "SIGNALS",
    "SIGNAL_UNITS",
    "THRUST_LIN",
    "expand_names",
    "get_value",
    "motor_index",
    "nuisance_of",
    "set_value",
    "unit_of",
]

Array = jax.Array


#: The fit name of the linear thrust coefficient, which takes C_F's place under a linear thrust law.
THRUST_LIN = "thrust_lin"

#: Fitted by default. The motor time constant is fitted with the inertia
#: because the two are strongly coupled in real data (see the module docstring).
DEFAULT_FIT = ("C_F", "C_M", "Ixx", "Iyy", "Izz", "tau", "torque_bias")

SIGNALS = ("gyro", "accel", "pos", "vel", "quat", "roll", "pitch", "yaw", "acc_world")

SIGNAL_UNITS = {
    "gyro": "rad/s",
    "accel": "m/s^2",
    "pos": "m",
    "vel": "m/s",
    "quat": "rad",
    "roll": "rad",
    "pitch": "rad",
    "yaw": "rad",
    "acc_world": "m/s^2",
    "rotor_speed": "rad/s",
}

#: Euler angles, compared (wrapped to (-π, π]) only in logs without quaternions.
ANGLES = ("roll", "pitch", "yaw")

RATIO = "C_M/Izz"


@dataclasses.dataclass(frozen=True)
class _Spec:
    field: str
    index: Optional[tuple]
    positive: bool
    unit: str  # "{u}" stands for the command unit


FITTABLE: dict[str, _Spec] = {
    "C_F": _Spec("thrust_coef", None, True, "N/{u}^2"),
    "C_M": _Spec("moment_coef", None, True, "N m/{u}^2"),
    "Ixx": _Spec("inertia", (0,), True, "kg m^2"),
    "Iyy": _Spec("inertia", (1,), True, "kg m^2"),
    "Izz": _Spec("inertia", (2,), True, "kg m^2"),
    "tau": _Spec("tau_up+tau_down", None, True, "s"),
    "tau_up": _Spec("tau_up", None, True, "s"),
    "tau_down": _Spec("tau_down", None, True, "s"),
    "drag_x": _Spec("drag", (0, 0), True, "N s/m"),
    "drag_y": _Spec("drag", (1, 1), True, "N s/m"),
    "drag_z": _Spec("drag", (2, 2), True, "N s/m"),
    "thrust_lin": _Spec("thrust_lin", None, False, "N/{u}"),
    "thrust_const": _Spec("thrust_const", None, False, "N"),
    # Aerodynamic moments (Model(aero_moments=True), switched on when one is fitted): start from 0, additive.
    **{f"rate_damping_{a}": _Spec("rate_damping", (i,), False, "N m s/rad") for i, a in enumerate("xyz")},
    "velocity_moment_xy": _Spec("velocity_moment", (0, 1), False, "N s"),
    "velocity_moment_yx": _Spec("velocity_moment", (1, 0), False, "N s"),
    # Centre-of-mass offset from the rotors' centre (Model(com_offset=True), switched on when fitted): additive.
    "com_x": _Spec("com_offset", (0,), False, "m"),
    "com_y": _Spec("com_offset", (1,), False, "m"),
    # Rotor inertia (Model(gyroscopic=True), switched on when fitted): the yaw reaction to rotor acceleration
    # and the gyroscopic coupling; additive from its start (0 in the presets). In PWM: N m s per count.
    "rotor_inertia": _Spec("rotor_inertia", None, False, "kg m^2"),
}

#: Fittable names that need Model(aero_moments=True).
AERO = tuple(n for n in FITTABLE if n.startswith(("rate_damping", "velocity_moment")))

#: Nuisance parameters of the identification (not part of :class:`Params`): a
#: constant body torque (centre-of-mass offset, rotor imbalance: the trim a real
#: vehicle's integral control absorbs) and an accelerometer bias.
NUISANCE: dict[str, tuple[str, int, str]] = {
    **{f"torque_bias_{a}": ("torque_bias", i, "N m") for i, a in enumerate("xyz")},
    **{f"acc_bias_{a}": ("acc_bias", i, "m/s^2") for i, a in enumerate("xyz")},
    # The rotor-speed sensor's law against PWM, rpm = rpm_gain * rotor + rpm_offset (rotor: the motor model's
    # state in PWM counts): fitting either compares the measured rotor speeds with the motor model
    # (PWM commands drive the simulation; the measured speeds are one more signal in the residual).
    "rpm_gain": ("rpm_map", 0, "rpm/pwm"),
    "rpm_offset": ("rpm_map", 1, "rpm"),
}

#: Start values of ``rpm_gain`` and ``rpm_offset`` (a Crazyflie 2.1 motor on Bitcraze's thrust stand).
RPM_MAP_START = (RPM_PER_PWM, RPM_OFFSET)

RPM_MAP = ("rpm_gain", "rpm_offset")

#: A pure transport delay of the commands (s), fitted with a positive start value.
DELAY = "delay"

DELAY_START = 0.01

#: Names that stand for several.
GROUPS = {
    "torque_bias": ("torque_bias_x", "torque_bias_y", "torque_bias_z"),
    "acc_bias": ("acc_bias_x", "acc_bias_y", "acc_bias_z"),
    "rate_damping": ("rate_damping_x", "rate_damping_y", "rate_damping_z"),
    "velocity_moment": ("velocity_moment_xy", "velocity_moment_yx"),
    "com": ("com_x", "com_y"),
    "rpm_map": RPM_MAP,
}

#: Fittable names that need Model(com_offset=True).
COM = ("com_x", "com_y")

#: Scalar parameters that can be fixed but not fitted.
FIXABLE_ONLY = {
    "mass": ("mass", "kg"),
    "arm_length": ("arm_length", "m"),
    "gravity": ("gravity", "m/s^2"),
}


def nuisance_of(name: str) -> Optional[tuple[str, int, Optional[int]]]:
    """``(group, axis, log)`` of a nuisance name (``torque_bias_x``, or ``torque_bias_x[2]`` for the second log's
    own bias; ``log`` is 0-based, None for one shared by every log), or None for other names."""
    base, sep, rest = name.partition("[")
    if base not in NUISANCE:
        return None
    if not sep:
        return NUISANCE[base][0], NUISANCE[base][1], None
    if not (rest.endswith("]") and rest[:-1].isdigit() and int(rest[:-1]) >= 1):
        raise ValueError(f"parameter {name!r}: expected {base}[K] with K = 1, 2, ... the log's number")
    return NUISANCE[base][0], NUISANCE[base][1], int(rest[:-1]) - 1


def get_value(params: Params, name: str) -> Array:
    """A named scalar parameter (see :data:`FITTABLE`, plus ``mass``, ``arm_length``, ``C_M/Izz``...)."""
    if name == RATIO:
        return params.moment_coef / params.inertia[2]
    if name in FIXABLE_ONLY:
        return getattr(params, FIXABLE_ONLY[name][0])
    spec = _spec(name)
    if spec.field == "tau_up+tau_down":
        return params.tau_up
    a = getattr(params, spec.field)
    return a if spec.index is None else a[spec.index]


def set_value(params: Params, name: str, value: Any) -> Params:
    """``params`` with one named scalar replaced (differentiable in ``value``)."""
    if name == RATIO:
        return params.replace(moment_coef=value * params.inertia[2])
    if name in FIXABLE_ONLY:
        return params.replace(**{FIXABLE_ONLY[name][0]: jnp.asarray(value, params.mass.dtype)})
    spec = _spec(name)
    value = jnp.asarray(value, params.mass.dtype)
    if spec.field == "tau_up+tau_down":
        return params.replace(tau_up=value, tau_down=value)
    if spec.index is None:
        return params.replace(**{spec.field: value})
    return params.replace(**{spec.field: getattr(params, spec.field).at[spec.index].set(value)})


def unit_of(name: str, command_unit: str) -> str:
    if name == DELAY:
        return "s"
    if nuisance_of(name):
        return NUISANCE[name.partition("[")[0]][2]
    if name == RATIO:
        return f"N m/{command_unit}^2/(kg m^2)"
    if name in FIXABLE_ONLY:
        return FIXABLE_ONLY[name][1]
    if name == "rotor_inertia" and command_unit not in RAD_S_PER_UNIT:
        return f"N m s/{command_unit}"  # angular momentum per command count (quadjax.params.pwm_params)
    return _spec(name).unit.format(u=command_unit)


def _spec(name: str) -> _Spec:
    try:
        return FITTABLE[name]
    except KeyError:
        raise ValueError(
            f"parameter {name!r} is not fittable; expected one of "
            f"{sorted(FITTABLE) + sorted(NUISANCE) + sorted(GROUPS)}"
        ) from None


#: Per-rotor thrust scale factors (thrust and yaw moment of rotor k relative to the others at the same
#: command), normalised to mean 1 so that C_F carries the common factor: ``motor_scale`` fits all of them.
MOTOR_SCALE = "motor_scale"


def motor_index(name: str) -> Optional[int]:
    """0-based rotor of ``motor_scale_K`` (K from 1), None for other names."""
    base, _, k = name.rpartition("_")
    return int(k) - 1 if base == MOTOR_SCALE and k.isdigit() and int(k) >= 1 else None


def expand_names(names: Sequence[str], num_rotors: int = 4) -> list[str]:
    """Expand group names (``torque_bias``, ``acc_bias``, ``motor_scale``...) and check every name.

    ``motor_scale`` becomes ``motor_scale_1`` ... ``motor_scale_{n-1}``: with their
    mean fixed at 1 the last one follows from the others (it is reported too).
    """
    out: list[str] = []
    for name in names:
        group = (
            [f"{MOTOR_SCALE}_{k + 1}" for k in range(num_rotors - 1)]
            if name == MOTOR_SCALE
            else GROUPS.get(name, (name,))
        )
        for n in group:
            if motor_index(n) is not None:
                if motor_index(n) >= num_rotors - 1:
                    raise ValueError(
                        f"parameter {n!r}: fit the group 'motor_scale' (the last scale follows from the "
                        f"others, their mean being 1)"
                    )
            elif n not in NUISANCE and n != DELAY:
                _spec(n)
            if n not in out:
                out.append(n)
    return out


INERTIA_NAMES = ("Ixx", "Iyy", "Izz")
