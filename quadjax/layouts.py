"""Rotor layouts: where the rotors sit and which way they spin.

Body frame (FLU): x forward, y left, z up (thrust direction). Positive roll is
right-handed about +x (left side up), positive pitch about +y (nose down),
positive yaw about +z (nose turns left, counter-clockwise seen from above).

A layout is static (hashable): rotor directions in the body xy-plane, in
units of the arm length (rotor ``i`` sits at ``arm_length · xy[i]``), and spin
directions ``spin[i] = +1`` for a rotor turning counter-clockwise seen from
above (angular momentum along +z), ``-1`` for clockwise. A rotor's drag moment
``M_i`` acts on the body as ``-spin[i] · M_i`` about +z.

Crazyflie X layout (firmware numbering, the Crazyflie modelling chapter, eq. 3.21 matrix form)::

              x (front)
              ^
       M4 (CW) \\   / M1 (CCW)
                \\ /
        y <------+          seen from above, z out of the page
                / \\
       M3 (CCW) /   \\ M2 (CW)

    M1 front-right (+,-), M2 back-right (-,-), M3 back-left (-,+),
    M4 front-left (+,+), each at 45° from the x-axis.

    roll  τx ∝ -F1 - F2 + F3 + F4
    pitch τy ∝ -F1 + F2 + F3 - F4
    yaw   τz = C_M(-u1² + u2² - u3² + u4²)

Seed 001 states u2 in prose as ``(F2 + F4 - F1 - F3)`` (a typo; the matrix
form above is the one consistent with the geometry) and u4 as
``M1 - M2 + M3 - M4`` (opposite sign to its matrix). The Crazyflie firmware's
force mixer agrees with the matrix form.

Plus layout (Dorsey's notes §VII.B): M1 left (0,+1), M2 back (-1,0), M3 right
(0,-1), M4 front (+1,0); M1 and M3 turn clockwise, M2 and M4
counter-clockwise, giving ``τx = L(F1 - F3)``, ``τy = L(F2 - F4)``,
``τz = C_M(u1² - u2² + u3² - u4²)`` exactly as in the seed::

              x (front)
              M4 (CCW)
              |
    M1 (CW) --+-- M3 (CW)      y to the left
              |
              M2 (CCW)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

__all__ = [
    "LAYOUTS",
    "Layout",
    "QUAD_PLUS",
    "QUAD_X",
    "custom",
    "get_layout",
    "ring",
]


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static rotor geometry.

    Attributes:
      name: a label.
      xy: per-rotor (x, y) position in units of the arm length, tuple of pairs.
      spin: per-rotor spin direction, +1 counter-clockwise seen from above.
    """

    name: str
    xy: tuple[tuple[float, float], ...]
    spin: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.xy) != len(self.spin):
            raise ValueError(f"layout {self.name!r}: xy has {len(self.xy)} rotors but spin has {len(self.spin)}")
        if len(self.xy) < 1:
            raise ValueError(f"layout {self.name!r}: needs at least one rotor")
        for i, s in enumerate(self.spin):
            if s not in (1, -1):
                raise ValueError(f"layout {self.name!r}: spin[{i}] = {s!r}, expected +1 or -1")
        for i, p in enumerate(self.xy):
            if len(p) != 2 or not all(math.isfinite(c) for c in p):
                raise ValueError(f"layout {self.name!r}: xy[{i}] = {p!r}, expected a finite (x, y) pair")

    @property
    def num_rotors(self) -> int:
        return len(self.spin)

    def positions(self, arm_length: float = 1.0) -> np.ndarray:
        """(n, 2) rotor positions in metres for a given arm length."""
        return arm_length * np.asarray(self.xy, dtype=float)


_S = math.sqrt(0.5)

QUAD_X = Layout("x", xy=((_S, -_S), (-_S, -_S), (-_S, _S), (_S, _S)), spin=(1, -1, 1, -1))
QUAD_PLUS = Layout("plus", xy=((0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (1.0, 0.0)), spin=(-1, 1, -1, 1))


def ring(num_rotors: int, *, first_angle_deg: float = 0.0, first_spin: int = 1, name: str | None = None) -> Layout:
    """Rotors evenly spaced on a circle, numbered counter-clockwise from above,
    alternating spin (hexacopter: 6, octocopter: 8). Needs an even count."""
    if num_rotors < 2 or num_rotors % 2:
        raise ValueError(f"ring: num_rotors = {num_rotors}, expected an even number ≥ 2 (alternating spins)")
    xy = []
    for i in range(num_rotors):
        a = math.radians(first_angle_deg) + 2 * math.pi * i / num_rotors
        xy.append((math.cos(a), math.sin(a)))
    spin = tuple(first_spin if i % 2 == 0 else -first_spin for i in range(num_rotors))
    return Layout(name or f"ring{num_rotors}", xy=tuple(xy), spin=spin)


def custom(positions: Sequence[Sequence[float]], spin: Sequence[int], name: str = "custom") -> Layout:
    """A layout from rotor positions (units of the arm length) and spins."""
    return Layout(name, xy=tuple((float(p[0]), float(p[1])) for p in positions), spin=tuple(int(s) for s in spin))


LAYOUTS = {
    "x": QUAD_X,
    "plus": QUAD_PLUS,
    "hexa": ring(6, first_angle_deg=30.0, name="hexa"),
    "octo": ring(8, first_angle_deg=22.5, name="octo"),
}


def get_layout(name: str | Layout) -> Layout:
    if isinstance(name, Layout):
        return name
    try:
        return LAYOUTS[name]
    except KeyError:
        raise ValueError(f"layout = {name!r}, expected one of {sorted(LAYOUTS)} or a Layout") from None
