"""Explicit Runge–Kutta integrators (Dorsey's notes §F) on pytrees.

An explicit method is a Butcher tableau ``(a, b, c)``; stage ``i`` evaluates
the vector field at ``t + c_i·dt`` and ``y + dt·Σ_j a_ij k_j``. Zero
coefficients are skipped at trace time, so a tableau costs exactly what a
hand-written scheme would.

The vector field is split in two, as a rigid body's is: ``kinematics(y)``
gives the derivatives of position and attitude from the velocities in ``y``;
``rates(c, y)`` gives the derivatives of the velocities at the fraction ``c``
of the step. Explicit RK uses both together; semi-implicit (symplectic)
Euler first advances the velocities, then the positions with the new
velocities.

Every integrator has one interface: ``integrator.step(system, y, dt)`` with
``system`` a :class:`VectorField` (the whole field and its two halves),
``name``, ``order`` and ``num_stages``. :func:`get_integrator` resolves a
name to a :class:`Tableau` or to :data:`SEMI_IMPLICIT_EULER`.

:func:`explicit_rk_scan` takes the same step with its stages in a ``lax.scan``, for the tableaus whose
stages each use only the previous stage's derivative (midpoint, Heun, RK4): the compiled program then holds
the vector field once instead of once per stage, and compiles faster for the same arithmetic.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Union

import jax
import jax.numpy as jnp

__all__ = [
    "EULER",
    "HEUN",
    "INTEGRATORS",
    "Integrator",
    "MIDPOINT",
    "RK3",
    "RK4",
    "SEMI_IMPLICIT_EULER",
    "SemiImplicitEuler",
    "TABLEAUS",
    "Tableau",
    "VectorField",
    "explicit_rk",
    "explicit_rk_scan",
    "get_integrator",
]

Pytree = Any


class VectorField(NamedTuple):
    """A vector field in the three forms integrators use.

    Attributes:
      field: ``field(c, y)`` -- the derivative of ``y`` (same structure) at the fraction ``c`` of the step.
      rates: ``rates(c, y)`` -- ``{name: derivative}`` of the velocity-like fields of ``y``.
      kinematics: ``kinematics(y)`` -- ``{name: derivative}`` of the position-like fields, from the
        velocities in ``y``.
    """

    field: Callable[[float, Pytree], Pytree]
    rates: Callable[[float, Pytree], dict]
    kinematics: Callable[[Pytree], dict]


def _advance(y: Pytree, derivatives: dict, dt: Any) -> Pytree:
    """``y`` with each named field ``f`` replaced by ``f + dt · derivatives[f]``."""
    return y.replace(**{k: jax.tree.map(lambda a, b: a + dt * b, getattr(y, k), v) for k, v in derivatives.items()})


@dataclasses.dataclass(frozen=True)
class SemiImplicitEuler:
    """Semi-implicit (symplectic) Euler: the velocities first, then the positions with the new velocities."""

    name: str = "semi_implicit"
    order: int = 1
    num_stages: int = 1

    def step(self, system: VectorField, y: Pytree, dt: Any) -> Pytree:
        y = _advance(y, system.rates(0.0, y), dt)
        return _advance(y, system.kinematics(y), dt)


@dataclasses.dataclass(frozen=True)
class Tableau:
    """An explicit Butcher tableau. ``a[i]`` holds the ``i`` coefficients of stage ``i``."""

    name: str
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int

    def __post_init__(self) -> None:
        s = len(self.b)
        if len(self.a) != s or len(self.c) != s:
            raise ValueError(f"Tableau {self.name!r}: a, b, c must have {s} stages")
        for i, row in enumerate(self.a):
            if len(row) != i:
                raise ValueError(f"Tableau {self.name!r}: a[{i}] has {len(row)} entries, expected {i} (explicit)")
            if abs(sum(row) - self.c[i]) > 1e-12:
                raise ValueError(f"Tableau {self.name!r}: sum(a[{i}]) = {sum(row)} != c[{i}] = {self.c[i]}")
        if abs(sum(self.b) - 1.0) > 1e-12:
            raise ValueError(f"Tableau {self.name!r}: sum(b) = {sum(self.b)}, expected 1")

    @property
    def num_stages(self) -> int:
        """Evaluations of the vector field per step."""
        return len(self.b)

    @property
    def chained(self) -> bool:
        """Whether each stage uses only the previous stage's derivative (``a[i][j] = 0`` for ``j < i - 1``),
        as midpoint, Heun and RK4 do: what :func:`explicit_rk_scan` needs."""
        return all(c == 0.0 for row in self.a for c in row[:-1])

    def step(self, system: VectorField, y: Pytree, dt: Any) -> Pytree:
        """One step of the explicit method on ``system.field`` (:func:`explicit_rk`)."""
        return explicit_rk(self, system.field, y, dt)


EULER = Tableau("euler", a=((),), b=(1.0,), c=(0.0,), order=1)
MIDPOINT = Tableau("midpoint", a=((), (0.5,)), b=(0.0, 1.0), c=(0.0, 0.5), order=2)
HEUN = Tableau("heun", a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0), order=2)
RK3 = Tableau("rk3", a=((), (0.5,), (-1.0, 2.0)), b=(1 / 6, 2 / 3, 1 / 6), c=(0.0, 0.5, 1.0), order=3)
RK4 = Tableau(
    "rk4",
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
    order=4,
)

SEMI_IMPLICIT_EULER = SemiImplicitEuler()

TABLEAUS = {t.name: t for t in (EULER, MIDPOINT, HEUN, RK3, RK4)}
INTEGRATORS = tuple(TABLEAUS) + (SEMI_IMPLICIT_EULER.name,)

Integrator = Union[Tableau, SemiImplicitEuler]


def get_integrator(integrator: Union[str, Integrator]) -> Integrator:
    """Resolve a name (one of :data:`INTEGRATORS`) to its integrator; an integrator is returned as it is."""
    if isinstance(integrator, (Tableau, SemiImplicitEuler)):
        return integrator
    if integrator == SEMI_IMPLICIT_EULER.name:
        return SEMI_IMPLICIT_EULER
    try:
        return TABLEAUS[integrator]
    except (KeyError, TypeError):
        raise ValueError(f"integrator = {integrator!r}, expected one of {INTEGRATORS} or a Tableau") from None


def _axpy(y: Pytree, terms: list[tuple[float, Pytree]], dt: Any) -> Pytree:
    """``y + dt · Σ coef·k`` over the non-zero terms."""
    terms = [(c, k) for c, k in terms if c != 0.0]
    if not terms:
        return y

    def leaf(y0, *ks):
        acc = terms[0][0] * ks[0]
        for (c, _), k in zip(terms[1:], ks[1:]):
            acc = acc + c * k
        return y0 + dt * acc

    return jax.tree.map(leaf, y, *[k for _, k in terms])


def explicit_rk(tableau: Tableau, vector_field: Callable[[float, Pytree], Pytree], y: Pytree, dt: Any) -> Pytree:
    """One step of an explicit RK method.

    ``vector_field(c, y)`` is evaluated at the fraction ``c`` (a Python float)
    of the step, i.e. at elapsed time ``c·dt``.
    """
    ks: list[Pytree] = []
    for i in range(len(tableau.b)):
        yi = _axpy(y, list(zip(tableau.a[i], ks)), dt)
        ks.append(vector_field(float(tableau.c[i]), yi))
    return _axpy(y, list(zip(tableau.b, ks)), dt)


def explicit_rk_scan(
    tableau: Tableau,
    stage_input: Callable[[float], Pytree],
    vector_field: Callable[[Pytree, Pytree], Pytree],
    y: Pytree,
    dt: Any,
) -> Pytree:
    """One step of an explicit RK method with its stages in a ``lax.scan`` (a :attr:`Tableau.chained` tableau).

    The vector field is ``vector_field(stage_input(c), y)``: ``stage_input(c)`` is evaluated in Python at each
    stage's fraction ``c`` of the step (what depends on time within the step, such as the rotor speeds of a
    motor lag), the results are stacked, and the loop evaluates ``vector_field`` once per stage. The compiled
    program then holds the vector field once instead of ``num_stages`` times. The arithmetic is
    :func:`explicit_rk`'s: stage ``i`` evaluates at ``y + dt·(a[i][i-1]·k[i-1])`` and the step is
    ``y + dt·(b[0]·k[0] + b[1]·k[1] + ...)`` summed in that order, the zero coefficients adding exact zeros;
    XLA may still fuse the two forms differently, so results agree to rounding (tests: 1e-13 relative).
    """
    if not tableau.chained:
        raise ValueError(
            f"explicit_rk_scan: tableau {tableau.name!r} has a stage using derivatives before the previous "
            "stage's; use explicit_rk"
        )
    inputs = [stage_input(float(c)) for c in tableau.c]
    xs = jax.tree.map(lambda *leaves: jnp.stack(leaves), *inputs)
    coef = (tuple(row[-1] if row else 0.0 for row in tableau.a), tuple(tableau.b))

    def body(carry, step):
        k_prev, acc = carry
        i, x = step
        a_i, b_i = (jnp.asarray(c)[i] for c in coef)
        yi = jax.tree.map(lambda y0, k: y0 + dt * (a_i.astype(k.dtype) * k), y, k_prev)
        k = vector_field(x, yi)
        acc = jax.tree.map(lambda s, kk: s + b_i.astype(kk.dtype) * kk, acc, k)
        return (k, acc), None

    zero = jax.tree.map(jnp.zeros_like, y)
    (_, acc), _ = jax.lax.scan(body, (zero, zero), (jnp.arange(tableau.num_stages), xs))
    return jax.tree.map(lambda y0, s: y0 + dt * s, y, acc)
