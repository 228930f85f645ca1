"""Identifiability: run-away and implausible parameters, the verdict of each, and what to fly to determine
one the data does not.
"""

from __future__ import annotations

import math
from typing import Mapping, Optional, Sequence

import jax
import numpy as np

from quadjax.sysid.identification.parameters import COM, DELAY, FITTABLE, MOTOR_SCALE, RATIO, motor_index, nuisance_of

__all__ = [
    "group_names",
    "implausible_parameters",
    "motor_scale_report",
    "runaway_parameters",
    "verdict",
    "what_to_fly",
]

Array = jax.Array


def runaway_parameters(names: Sequence[str], theta: np.ndarray) -> set:
    """Positive parameters whose scaled coordinate ``log(value / start)`` moved by more than a factor 1000.

    Such a parameter ran off towards 0 or infinity: the data do not pin it down, whatever its
    formal standard error.
    """
    return {
        name
        for name, th in zip(names, np.asarray(theta, float))
        if (name in (RATIO, DELAY) or (name in FITTABLE and FITTABLE[name].positive)) and abs(th) > math.log(1e3)
    }


def implausible_parameters(
    names: Sequence[str],
    corr: np.ndarray,
    *,
    motor_scales: Optional[np.ndarray] = None,
    com_offset: Optional[np.ndarray] = None,
    arm_length: float = 1.0,
) -> dict:
    """Fitted parameters beyond what a vehicle holding a trimmed flight could have, and those that moved with them.

    A rotor with less than half or more than twice the mean thrust per command² (``motor_scales``), a
    centre of mass further out than a quarter of the arm (``com_offset``, (2,) m): the fit has traded
    them against each other or against model error, and every vehicle parameter correlated with one
    of them beyond 0.5 is not determined either. Returns name -> verdict.
    """
    out: dict[str, str] = {}
    if motor_scales is not None:
        s = np.asarray(motor_scales, float)
        if not np.all((s > 0.5) & (s < 2.0)):
            for name in names:
                if motor_index(name) is not None:
                    out[name] = (
                        f"not identified by these data: the motor scales ran off to "
                        f"{np.array2string(s, precision=3)}, a rotor with less than half or more than twice "
                        f"the mean thrust per command²"
                    )
    if com_offset is not None and any(c in names for c in COM):
        c_xy = np.asarray(com_offset, float)
        if np.hypot(*c_xy) > 0.25 * arm_length:
            for c in COM:
                if c in names:
                    out[c] = (
                        f"not identified by these data: the centre of mass ran off to "
                        f"({1e3 * c_xy[0]:.3g}, {1e3 * c_xy[1]:.3g}) mm, further out than a "
                        f"quarter of the arm ({1e3 * arm_length:.3g} mm)"
                    )
    ran_off = [j for j, n in enumerate(names) if n in out]
    for i, name in enumerate(names):
        if name in out or nuisance_of(name):
            continue
        with_ = group_names(names, [j for j in ran_off if abs(corr[i, j]) > 0.5])
        if with_:
            out[name] = f"not identified by these data: it moved with {', '.join(with_)}, which ran off"
    return out


def verdict(
    name: str,
    value: float,
    rel_std: float,
    *,
    coordinate: float = 0.0,
    runaway: bool = False,
    partners: Sequence[str] = (),
    collinear_with: Sequence[str] = (),
    implausible: Optional[str] = None,
    dt: Optional[float] = None,
    cm_and_izz: bool = False,
    poor_std: float = 0.1,
    poor_correlation: float = 0.99,
) -> str:
    """The identifiability verdict of one fitted vehicle parameter (or the delay), with what to fly if it fails.

    First that applies: ran off (``implausible``, ``runaway``: moved by more than 1000× from its start,
    ``coordinate`` = log of that factor), a relative standard error above ``poor_std``, a correlation
    above ``poor_correlation`` with ``partners``, part of a near-collinear group (``collinear_with``);
    else "identified". A delay below 5 % of the step ``dt`` is at its lower bound. A verdict other than
    "identified" ends with the manoeuvre that determines the parameter (:func:`what_to_fly`).
    """
    if name == DELAY:
        if dt is not None and value < 0.05 * dt:
            return (
                f"at its lower bound: no delay seen (fitted {value:.2g} s, below 5 % of a step); drop it from the fit"
            )
        if runaway or not rel_std <= poor_std:
            return f"poorly identified by these data: relative standard error {rel_std:.2g} > {poor_std}"
        return "identified"
    if implausible:
        out = implausible
    elif runaway:
        # A coordinate past ~709 (e^709 is the largest float) reads as "more than 1e300", not an overflow.
        factor = f"{math.exp(abs(coordinate)):.3g}" if abs(coordinate) < 690 else "more than 1e300"
        out = (
            f"not identified by these data: moved by a factor {factor} "
            f"from its start towards {'infinity' if coordinate > 0 else 'zero'}"
        )
    elif not np.isfinite(rel_std) or rel_std > poor_std:
        out = f"poorly identified by these data: relative standard error {rel_std:.2g} > {poor_std}"
    elif partners:
        out = f"poorly identified by these data: correlation > {poor_correlation} with {', '.join(partners)}"
    elif collinear_with:
        out = (
            f"poorly identified by these data: the data see only a combination of it "
            f"with {', '.join(collinear_with)} (a direction of the "
            f"correlation matrix with eigenvalue < {1.0 - poor_correlation:.3g})"
        )
    else:
        out = "identified"
    if out != "identified" and what_to_fly(name):
        out += f"; to determine it, {what_to_fly(name)}"
    if cm_and_izz and name == "Izz":
        out = (
            "seen only through the gyroscopic coupling of roll and pitch, not through yaw "
            "(C_M/Izz is the identified combination); " + out
        )
    return out


def motor_scale_report(
    names: Sequence[str],
    theta: np.ndarray,
    cov: np.ndarray,
    cov_robust: np.ndarray,
    n: int,
    poor_std: float,
    identifiability: dict,
    *,
    implausible: Optional[Mapping[str, str]] = None,
) -> dict:
    """All n per-rotor scales (mean 1) with delta-method standard errors from the n - 1 fitted log-scales.

    ``implausible``: fitted name -> verdict, for scales that ran off.
    """
    ran_off = next((v for k, v in (implausible or {}).items() if motor_index(k) is not None), None)
    free = [i for i, name in enumerate(names) if motor_index(name) is not None]
    if not free:
        return {}
    logs = np.zeros(n)
    for i in free:
        logs[motor_index(names[i])] = theta[i]
    e = np.exp(logs)
    s = e / e.mean()
    jac = np.zeros((n, len(free)))  # d s_k / d theta_j = s_k (delta_kj - e_j / sum(e))
    for c, i in enumerate(free):
        j = motor_index(names[i])
        jac[:, c] = s * ((np.arange(n) == j) - e[j] / e.sum())
    sub = np.ix_(free, free)
    var = np.diag(jac @ cov[sub] @ jac.T)
    var_r = np.diag(jac @ cov_robust[sub] @ jac.T)
    out = {}
    for k in range(n):
        name = f"{MOTOR_SCALE}_{k + 1}"
        sd, sdr = float(np.sqrt(max(var[k], 0.0))), float(np.sqrt(max(var_r[k], 0.0)))
        out[name] = {"value": float(s[k]), "std": sd, "std_robust": sdr, "unit": "1", "start": 1.0}
        how = (
            "; to determine it, fly roll, pitch and yaw manoeuvres (each rotor's scale multiplies its own command "
            "changes; climbs and descents change every command alike)"
        )
        if ran_off:
            identifiability[name] = ran_off + how
        elif max(sd, sdr) > 0.2 * poor_std:
            identifiability[name] = (
                f"poorly identified by these data: standard error {max(sd, sdr):.2g} of a scale of 1" + how
            )
        else:
            identifiability[name] = "identified"
    return out


def group_names(names: Sequence[str], idx: Sequence[int]) -> list[str]:
    """Names of fitted indices, the motor-scale coordinates as one "motor_scale" entry."""
    out = []
    for i in idx:
        label = MOTOR_SCALE if motor_index(names[i]) is not None else names[i]
        if label not in out:
            out.append(label)
    return out


def what_to_fly(name: str) -> str:
    """The manoeuvre that excites a parameter (for the verdict of one that the data do not determine)."""
    design = f"; or let `quadjax design --for {name}` compute a position trajectory that does"
    if name in ("Ixx", "Iyy") or name.startswith("rate_damping_x") or name.startswith("rate_damping_y"):
        return (
            "fly roll and pitch excitation: attitude or rate set-point doublets / chirps of 10-30 deg at "
            "1-8 Hz, away from hover trim" + (design if name in ("Ixx", "Iyy") else "")
        )
    if name in ("Izz", "C_M", RATIO, "rotor_inertia") or name == "rate_damping_z":
        return "fly yaw excitation: yaw-rate set-point steps or chirps of 1-3 rad/s with the vehicle level" + (
            design if name in ("Izz", "C_M") else ""
        )
    if name in ("C_F", "thrust_const", "thrust_lin"):
        return "fly vertical excitation over a wide thrust range (climbs, descents, thrust steps) with an accelerometer"
    if name in ("tau", "tau_up", "tau_down", DELAY):
        return "fly fast command changes (rate or thrust steps) logged at 500 Hz or more"
    if name in COM:
        return (
            "fly roll and pitch manoeuvres (attitude doublets): in hover, and in climbs and descents, which change "
            "every rotor's command alike, a centre-of-mass offset and per-motor thrust differences look alike; a "
            "rotor's scale multiplies its own command changes, an offset does not" + design
        )
    if name.startswith(("drag_", "velocity_moment")):
        return "fly fast translations (1-2 m/s) in each direction with motion capture"
    return ""
