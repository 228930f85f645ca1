"""A designed manoeuvre and its limits: :class:`Design` (the reference, its CSV, its summary), :class:`Limits`,
and :func:`read_csv` for a design CSV."""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.control import Reference
from quadjax.sysid import identification as I
from quadjax.sysid.experiment_design.fisher import additive_unit
from quadjax.sysid.experiment_design.multisine import reference_at

__all__ = [
    "CSV_COLUMNS",
    "Design",
    "Limits",
    "read_csv",
]

CSV_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate")


@dataclasses.dataclass(frozen=True)
class Limits:
    """What the designed flight may do (checked on the simulated closed-loop flight).

    Attributes:
      box: (x, y, z) m, half-extent of the flight volume around ``centre``.
      speed: m/s, reference speed.
      tilt_deg: deg, tilt of the vehicle (the reference's thrust direction and the simulated attitude).
      rate: rad/s, roll and pitch body rates of the simulated flight.
      yaw_rate: rad/s, yaw body rate of the simulated flight.
      command: (low, high) fractions of the command range the rotors may use
        (room for the controller below saturation).
    """

    box: tuple = (0.6, 0.6, 0.3)
    speed: float = 1.5
    tilt_deg: float = 30.0
    rate: float = 5.0
    yaw_rate: float = 2.5
    command: tuple = (0.1, 0.9)

    def __post_init__(self):
        for name in ("speed", "tilt_deg", "rate", "yaw_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"Limits.{name} = {v!r}: expected a positive number")
        if self.tilt_deg >= 80:
            raise ValueError(f"Limits.tilt_deg = {self.tilt_deg!r}: expected below 80 deg")
        if len(self.box) != 3 or not all(b > 0 for b in self.box):
            raise ValueError(f"Limits.box = {self.box!r}: expected three positive half-extents (m)")
        lo, hi = self.command
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"Limits.command = {self.command!r}: expected 0 <= low < high <= 1")


@dataclasses.dataclass
class Design:
    """A designed manoeuvre: the reference to fly, and what it is predicted to give.

    Attributes:
      t, pos, vel, acc, yaw, yaw_rate: the reference sampled at ``rate`` (see
        the CSV columns in the module docstring).
      std: parameter -> predicted relative standard error (Cramér–Rao bound,
        white sensor noise, the other fitted parameters free), for every
        fitted parameter and ``C_M/Izz``; ``std_figure8`` the same for a
        closed-loop figure-8 of the same duration, as the yardstick.
      peaks: what the simulated flight reaches: ``tilt_deg``, ``rate``,
        ``yaw_rate``, ``speed``, ``command`` (fraction of the range, min and
        max), ``box`` (largest excursion per axis).
      info_log_det: the criterion (log det of the interest parameters' information).
      coefficients: (4, K, 2) multisine amplitudes (x, y, z in m, yaw in rad).
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    std: dict
    std_figure8: dict
    peaks: dict
    info_log_det: float
    coefficients: np.ndarray
    period: float
    ramp: float
    rate: float
    centre: tuple
    fit: tuple
    interest: tuple
    limits: Limits
    notes: list
    elapsed_s: float = 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def reference(self, t: Any = None) -> Reference:
        """The reference at times ``t`` (default: the design's samples), as :class:`quadjax.control.Reference`."""
        t = self.t if t is None else np.asarray(t, float)
        r = reference_at(
            jnp.asarray(self.coefficients),
            jnp.asarray(t),
            self.period,
            self.ramp,
            self.duration,
            jnp.asarray(self.centre),
        )
        return jax.tree.map(np.asarray, r)

    def to_csv(self, path: str | Path) -> Path:
        """Write the reference as CSV (columns :data:`CSV_COLUMNS`); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        table = np.column_stack([self.t, self.pos, self.vel, self.acc, self.yaw, self.yaw_rate])
        np.savetxt(path, table, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")
        return path

    def summary(self) -> str:
        lines = [
            f"designed manoeuvre: {self.duration:.1f} s (period {self.period:g} s, fade {self.ramp:g} s), "
            f"{self.coefficients.shape[1]} harmonics up to {self.coefficients.shape[1] / self.period:.2f} Hz",
            "predicted standard errors (Cramér–Rao bounds, white sensor noise; real flights do worse):",
            f"  {'parameter':<14} {'designed':>12} {'figure-8':>12}   (* the design's interest)",
        ]
        for name, s in self.std.items():
            mark = " *" if name in self.interest or name == I.RATIO else ""
            show = functools.partial(_show, unit=(additive_unit(name) or (None, None))[1])
            lines.append(f"  {name:<14} {show(s):>12} {show(self.std_figure8.get(name)):>12}{mark}")
        p = self.peaks
        lines.append(
            f"peaks: tilt {p['tilt_deg']:.1f} deg, roll/pitch rate {p['rate']:.2f} rad/s, yaw rate "
            f"{p['yaw_rate']:.2f} rad/s, speed {p['speed']:.2f} m/s, commands {p['command'][0]:.0%}-"
            f"{p['command'][1]:.0%} of range, excursion ±({', '.join(f'{b:.2f}' for b in p['box'])}) m"
        )
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return I.jsonable(
            {
                "duration_s": self.duration,
                "period_s": self.period,
                "ramp_s": self.ramp,
                "rate_hz": self.rate,
                "centre": self.centre,
                "fit": self.fit,
                "interest": self.interest,
                "std": self.std,
                "std_figure8": self.std_figure8,
                "peaks": self.peaks,
                "info_log_det": self.info_log_det,
                "limits": dataclasses.asdict(self.limits),
                "csv_columns": CSV_COLUMNS,
                "notes": self.notes,
            }
        )


def read_csv(path: str | Path) -> "Any":
    """A designed CSV as a function of time returning :class:`quadjax.control.Reference` (linear interpolation).

    What a user flies: e.g. ``quadjax.sysid.synthetic.excitation_flight(params, path=read_csv("design.csv"))``
    simulates flying it. Raises ``ValueError`` naming the file where columns are missing or not numbers.
    """
    path = Path(path)
    try:
        with path.open() as f:
            header = f.readline().strip().split(",")
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable design CSV: {e}") from None
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: columns {missing} missing (expected {', '.join(CSV_COLUMNS)})")
    if table.shape[1] != len(header) or len(table) < 2 or not np.isfinite(table).all():
        raise ValueError(f"{path}: expected {len(header)} finite numbers per row and at least two rows")
    col = {c: table[:, header.index(c)] for c in CSV_COLUMNS}
    t = col["t"]
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{path}: the t column is not increasing")

    def at(tt: Any) -> Reference:
        tt = np.asarray(tt, float)
        f = lambda *cs: np.stack([np.interp(tt, t, col[c]) for c in cs], -1)
        return Reference(
            pos=f("x", "y", "z"),
            vel=f("vx", "vy", "vz"),
            acc=f("ax", "ay", "az"),
            jerk=np.zeros(tt.shape + (3,)),
            yaw=np.interp(tt, t, col["yaw"]),
        )

    return at


def _show(s: Optional[float], unit: Optional[str] = None) -> str:
    """A relative standard error in per cent, or an absolute one with its unit."""
    if s is None:
        return "-"
    if not math.isfinite(s):
        return "undetermined"
    if unit is not None:
        return f"{s:.2g} {unit}"
    return f"{100 * s:.2g} %" if s < 10 else "> 1000 %"
