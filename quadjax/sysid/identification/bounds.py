"""The physical bounds :func:`~quadjax.sysid.identification.fit.identify` refits on: an inertia that breaks the
triangle inequality, a damping or rotor inertia below zero, a moment that ran off (held at its start)."""

from __future__ import annotations

import math
from typing import Mapping, Optional, Sequence

import numpy as np

from quadjax.params import Params
from quadjax.sysid.identification.parameters import FITTABLE, INERTIA_NAMES, get_value
from quadjax.sysid.identification.problem import additive_scale
from quadjax.sysid.identification.report import IdentificationReport

__all__ = ["NONNEGATIVE", "binding_inertia", "binding_sign", "runaway_inertia"]


def binding_inertia(
    params: Params, fit: Sequence[str], fix: Mapping[str, float], report: "IdentificationReport"
) -> Optional[tuple[str, float, str]]:
    """The triangle inequality the fitted inertia breaks, as ``(name to fix, value on the boundary, why)``.

    None when the principal moments satisfy it (to :func:`quadjax.params.validate_params`'s tolerance),
    when no fitted moment could move to satisfy it, or when a moment is not identified at all (it ran off:
    a value on the boundary would look like a measurement; its verdict says what to fly instead). The moment that exceeds the sum of the other two is
    fixed at that sum when it was fitted; else the other two can only grow, and the one of them with the
    larger relative (robust) standard error is fixed at what closes the gap.
    """
    i = np.asarray(params.inertia, dtype=float)
    excess = [i[k] - (i.sum() - i[k]) for k in range(3)]
    k = int(np.argmax(excess))
    if not excess[k] > 1e-9 * i.max():
        return None
    undetermined = [n for n in INERTIA_NAMES if "not identified" in str(report.identifiability.get(n, ""))]
    if undetermined:  # a moment running off has no boundary value worth reporting: its verdict says what to fly
        return None
    fitted = [n for n in INERTIA_NAMES if n in fit and n not in fix and n in report.params]
    over = INERTIA_NAMES[k]
    others = [n for n in INERTIA_NAMES if n != over]
    if over in fitted:
        name, value = over, float(i.sum() - i[k])
    else:
        movable = [n for n in others if n in fitted]
        if not movable:
            return None

        def rel(n: str) -> float:
            e = report.params[n]
            return max(e.get("std") or 0.0, e.get("std_robust") or 0.0) / abs(e["value"])

        name = max(movable, key=rel)
        other = next(n for n in others if n != name)
        value = float(i[k] - i[INERTIA_NAMES.index(other)])
    a, b = others
    return (
        name,
        value,
        f"{name} fixed at {value:.4g} kg m^2 on the triangle inequality {over} <= {a} + {b}: the fit ended "
        f"at {over} = {i[k]:.4g} > {a} + {b} = {i.sum() - i[k]:.4g} kg m^2, which no rigid body has; the "
        "constraint binds, so the data ask for more than the physics allows (often a torque the model lacks)",
    )


#: Fitted parameters that are signed in the fit (they start at 0) but that a physical set holds >= 0
#: (:func:`quadjax.params.validate_params`): a passive damping, a rotor's inertia.
NONNEGATIVE = ("rate_damping_x", "rate_damping_y", "rate_damping_z", "rotor_inertia")


def binding_sign(params: Params, fit: Sequence[str], fix: Mapping[str, float]) -> Optional[tuple[str, float, str]]:
    """The fitted parameter of :data:`NONNEGATIVE` that ended below zero, as ``(name, 0.0, why)``: it is fixed on
    its bound and the fit repeated, as an inertia on the triangle inequality (the most negative first, relative
    to its scale). None when every one of them is >= 0 or was not fitted.
    """
    below = []
    for name in NONNEGATIVE:
        if name in fit and name not in fix:
            value = float(get_value(params, name))
            if value < 0:
                below.append((value / float(additive_scale(params, name)), name, value))
    if not below:
        return None
    _, name, value = min(below)
    unit = FITTABLE[name].unit
    return (
        name,
        0.0,
        f"{name} fixed at 0 {unit} on its bound ({name} >= 0): the fit ended at {value:.4g} {unit}, which would "
        "feed energy into the motion and which no passive vehicle has; the constraint binds, so the data ask for "
        "more than the physics allows (often a torque the model lacks)",
    )


def runaway_inertia(
    params: Params, start: Params, fit: Sequence[str], fix: Mapping[str, float], report: "IdentificationReport"
) -> Optional[tuple[str, float, str]]:
    """The fitted moment to hold at its starting value when the inertia breaks the triangle inequality and
    :func:`binding_inertia` has no boundary to offer, as ``(name, starting value, why)``.

    That happens when a moment is not identified at all (its verdict says "not identified": it ran off
    towards infinity, or the fit's sensitivities overflowed): a value on the boundary would look like a
    measurement, and the set as fitted is one that ``quadjax evaluate`` refuses. The not-identified moment
    that is furthest from its start (in ratio) is held there, so the set stays physical and its verdict
    still says what to fly instead. None when the inertia is physical or no fitted moment ran off.
    """
    i = np.asarray(params.inertia, dtype=float)
    if np.all(i > 0) and max(i[k] - (i.sum() - i[k]) for k in range(3)) <= 1e-9 * i.max():
        return None
    i0 = np.asarray(start.inertia, dtype=float)
    runaway = [
        n
        for n in INERTIA_NAMES
        if n in fit and n not in fix and "not identified" in str(report.identifiability.get(n, ""))
    ]
    if not runaway:
        return None

    def off(n: str) -> float:
        k = INERTIA_NAMES.index(n)
        return abs(math.log(max(i[k], 1e-300) / i0[k]))

    name = max(runaway, key=off)
    k = INERTIA_NAMES.index(name)
    return (
        name,
        float(i0[k]),
        f"{name} held at its starting value {i0[k]:.4g} kg m^2: the fit ended at {name} = {i[k]:.4g} kg m^2, "
        f"not identified, with principal moments {', '.join(f'{v:.4g}' for v in i)} kg m^2 that no rigid body "
        "has (triangle inequality); it was refitted with the rest from the start",
    )
