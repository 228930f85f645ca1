"""The in-memory flight log: :class:`FlightLog`, its checks, the errors, the canonical signal names and
the Crazyflie variables that give them, and :func:`from_channels`."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import numpy as np

from quadjax.params import COMMAND_UNITS, RAD_S_PER_UNIT

__all__ = [
    "CRAZYFLIE_NAMES",
    "CRAZYFLIE_SOURCES",
    "DEG_LEGACY",
    "EULER",
    "FIELD_OF",
    "FlightLog",
    "LogError",
    "LogWarning",
    "OPTIONAL_FIELDS",
    "PathLike",
    "SCALAR_SIGNALS",
    "STANDARD_GRAVITY",
    "VECTOR_SIGNALS",
    "check_log",
    "from_channels",
    "source_factor",
]

PathLike = Union[str, Path]

#: Standard gravity, used to turn accelerometer readings in g into m/s².
STANDARD_GRAVITY = 9.80665

#: Vector signals and their components: ``gyro.x``, ..., and for the attitude controller's set-point and the
#: on-board attitude it acts on, ``att_setpoint.roll``, ``.pitch``, ``.yaw`` (ZYX Euler angles, rad).
EULER = ("roll", "pitch", "yaw")
VECTOR_SIGNALS = {
    "pos": "xyz",
    "vel": "xyz",
    "quat": "wxyz",
    "gyro": "xyz",
    "acc": "xyz",
    "acc_world": "xyz",
    "att_setpoint": EULER,
    "att_onboard": EULER,
    "pos_setpoint": "xyz",
    "pos_onboard": "xyz",
    "vel_onboard": "xyz",
}
FIELD_OF = {
    "pos": "pos",
    "vel": "vel",
    "quat": "quat",
    "gyro": "gyro",
    "acc": "accel",
    "acc_world": "acc_world",
    "att_setpoint": "att_setpoint",
    "att_onboard": "att_onboard",
    "pos_setpoint": "pos_setpoint",
    "pos_onboard": "pos_onboard",
    "vel_onboard": "vel_onboard",
}
#: Scalar signals other than time, each its own canonical name and FlightLog field.
SCALAR_SIGNALS = ("vbat", "roll", "pitch", "yaw")

#: Degrees to radians for the firmware's roll, pitch and yaw, its pitch in the legacy sign (nose up positive).
DEG_LEGACY = {"roll": math.pi / 180.0, "pitch": -math.pi / 180.0, "yaw": math.pi / 180.0}

#: Crazyflie log variables that give each signal, in order of precedence (the first family whose
#: variables are all in the log wins), with the factor that turns their values into SI units. ``{}``
#: stands for the axis (or the motor number). Commands: the PWM each motor receives
#: (``pwm.m1_pwm``, after the firmware's battery compensation) before the controller's motor power
#: (``motor.m1``); pose: motion capture (``locSrv``) before the on-board estimate (``stateEstimate``);
#: battery: ``pm.vbat`` (V) before ``pm.vbatMV`` (mV). The attitude set-point is the PID controller's
#: ``controller.roll/pitch/yaw`` (deg; its pitch in the firmware's legacy sign, negated here like
#: ``stateEstimate.pitch``); the on-board attitude it acts on is ``stateEstimate.roll/pitch/yaw``, the angles'
#: variables read again.
CRAZYFLIE_SOURCES: dict[str, tuple[tuple[str, float], ...]] = {
    "motor.m{}": (("pwm.m{}_pwm", 1.0), ("motor.m{}", 1.0)),
    "rpm.m{}": (("rpm.m{}", RAD_S_PER_UNIT["rpm"]),),
    "pos.{}": (("locSrv.{}", 1.0), ("stateEstimate.{}", 1.0)),
    "vel.{}": (("stateEstimate.v{}", 1.0),),
    "quat.{}": (("locSrv.q{}", 1.0), ("stateEstimate.q{}", 1.0)),
    "gyro.{}": (("gyro.{}", math.pi / 180.0),),
    "acc.{}": (("acc.{}", STANDARD_GRAVITY),),
    "roll": (("stateEstimate.roll", math.pi / 180.0),),
    "pitch": (("stateEstimate.pitch", -math.pi / 180.0),),
    "yaw": (("stateEstimate.yaw", math.pi / 180.0),),
    "acc_world.{}": (("stateEstimate.a{}", STANDARD_GRAVITY),),
    "vbat": (("pm.vbat", 1.0), ("pm.vbatMV", 1e-3)),
    "att_setpoint.{}": (("controller.{}", DEG_LEGACY),),
    "att_onboard.{}": (("stateEstimate.{}", DEG_LEGACY),),
    "pos_setpoint.{}": (("ctrltarget.{}", 1.0),),
    "pos_onboard.{}": (("stateEstimate.{}", 1.0),),
    "vel_onboard.{}": (("stateEstimate.v{}", 1.0),),
}
SOURCE_KEYS = {
    "motor.m{}": [str(i) for i in range(1, 9)],
    "rpm.m{}": [str(i) for i in range(1, 9)],
    "pos.{}": list("xyz"),
    "vel.{}": list("xyz"),
    "quat.{}": list("wxyz"),
    "gyro.{}": list("xyz"),
    "acc.{}": list("xyz"),
    "roll": [""],
    "pitch": [""],
    "yaw": [""],
    "acc_world.{}": list("xyz"),
    "vbat": [""],
    "att_setpoint.{}": list(EULER),
    "att_onboard.{}": list(EULER),
    "pos_setpoint.{}": list("xyz"),
    "pos_onboard.{}": list("xyz"),
    "vel_onboard.{}": list("xyz"),
}


def source_factor(factor: Union[float, Mapping[str, float]], key: str) -> float:
    """A :data:`CRAZYFLIE_SOURCES` family's factor to SI for one component (a mapping where the components
    differ: the set-point's pitch is negated, its roll and yaw are not)."""
    return float(factor[key]) if isinstance(factor, Mapping) else float(factor)


#: Crazyflie log variable -> (canonical name, factor to SI), every variable of :data:`CRAZYFLIE_SOURCES`.
CRAZYFLIE_NAMES: dict[str, tuple[str, float]] = {
    var.format(k): (canon.format(k), source_factor(factor, k))
    for canon, families in CRAZYFLIE_SOURCES.items()
    for var, factor in families
    for k in SOURCE_KEYS[canon]
}


class LogError(ValueError):
    """A flight log that cannot be read or used; the message names the file and the problem."""


class LogWarning(UserWarning):
    """A recoverable problem with a log (a truncated final record)."""


@dataclasses.dataclass(frozen=True)
class FlightLog:
    """One flight, every signal in SI units on one time base of ``N`` samples.

    Attributes:
      time: (N,) s, strictly increasing.
      commands: (N, n) rotor commands in ``command_unit``, held until the next sample.
      command_unit: ``"pwm"`` (0-65535), ``"rpm"`` or ``"rad_s"``.
      rotor_speed: (N, n) rad/s, measured rotor speeds, or None.
      pos: (N, 3) m, world frame, or None.
      vel: (N, 3) m/s, world frame, or None.
      quat: (N, 4) unit quaternions (w, x, y, z), body to world, or None.
      gyro: (N, 3) rad/s, body rates, or None.
      accel: (N, 3) m/s², specific force in the body frame (what an
        accelerometer at the centre of mass reads: +g along z in hover), or None.
      vbat: (N,) V, battery voltage, or None.
      roll, pitch, yaw: (N,) rad, ZYX Euler angles where a log has them
        but no quaternion (any subset), or None.
      acc_world: (N, 3) m/s², world-frame acceleration (``dv/dt``, zero in
        hover), as the on-board estimator reports it, or None.
      att_setpoint: (N, 3) rad, the attitude controller's set-point (roll, pitch, yaw; ZYX Euler angles,
        right-handed like ``quat``), or None.
      att_onboard: (N, 3) rad, the on-board estimator's attitude that controller acts on (roll, pitch, yaw),
        or None: what :mod:`quadjax.sysid.closed_loop` feeds back, never compared as a measurement.
      pos_setpoint: (N, 3) m, world frame, the position controller's set-point, or None.
      pos_onboard, vel_onboard: (N, 3) m and m/s, world frame, the on-board estimator's position and velocity
        that the position controller acts on, or None: with ``pos_setpoint`` and ``att_onboard`` they give the
        attitude set-point where the log lacks it (:mod:`quadjax.sysid.closed_loop.position`), never compared as
        a measurement.
      quat_estimate, vel_estimate: (N, 4) attitude and (N, 3) m/s world-frame
        velocity *estimated* from the log's own IMU (:func:`dead_reckoning`),
        or None: the start state of identification and evaluation windows
        where the log has no attitude or velocity, never compared as a
        measurement.
      source: where it came from (a path, or a description).
      meta: anything else the reader found (format version, truncation, ...).
    """

    time: np.ndarray
    commands: np.ndarray
    command_unit: str = "pwm"
    rotor_speed: Optional[np.ndarray] = None
    pos: Optional[np.ndarray] = None
    vel: Optional[np.ndarray] = None
    quat: Optional[np.ndarray] = None
    gyro: Optional[np.ndarray] = None
    accel: Optional[np.ndarray] = None
    vbat: Optional[np.ndarray] = None
    roll: Optional[np.ndarray] = None
    pitch: Optional[np.ndarray] = None
    yaw: Optional[np.ndarray] = None
    acc_world: Optional[np.ndarray] = None
    att_setpoint: Optional[np.ndarray] = None
    att_onboard: Optional[np.ndarray] = None
    pos_setpoint: Optional[np.ndarray] = None
    pos_onboard: Optional[np.ndarray] = None
    vel_onboard: Optional[np.ndarray] = None
    quat_estimate: Optional[np.ndarray] = None
    vel_estimate: Optional[np.ndarray] = None
    source: str = "<memory>"
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        check_log(self)

    @property
    def num_samples(self) -> int:
        return int(self.time.shape[0])

    @property
    def num_rotors(self) -> int:
        return int(self.commands.shape[1])

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    @property
    def sample_interval(self) -> float:
        """The median interval between samples, s, to the microsecond (the grid a log is simulated on)."""
        dt = float(np.median(np.diff(self.time)))
        return float(np.round(dt, 6)) or dt

    @property
    def signals(self) -> list[str]:
        """Names of the optional signals present."""
        return [f for f in OPTIONAL_FIELDS if getattr(self, f) is not None]

    def replace(self, **changes: Any) -> "FlightLog":
        return dataclasses.replace(self, **changes)

    def slice_time(self, start: float, stop: float) -> "FlightLog":
        """The samples with ``start <= time < stop``."""
        sel = (self.time >= start) & (self.time < stop)
        if sel.sum() < 2:
            raise LogError(
                f"{self.source}: time range [{start}, {stop}) s holds {int(sel.sum())} sample(s); "
                f"the log covers [{self.time[0]:.3f}, {self.time[-1]:.3f}] s"
            )
        return self.replace(
            **{
                f: (getattr(self, f)[sel] if getattr(self, f) is not None else None)
                for f in ("time", "commands") + OPTIONAL_FIELDS
            }
        )


OPTIONAL_FIELDS = (
    "rotor_speed",
    "pos",
    "vel",
    "quat",
    "gyro",
    "accel",
    "vbat",
    "roll",
    "pitch",
    "yaw",
    "acc_world",
    "att_setpoint",
    "att_onboard",
    "pos_setpoint",
    "pos_onboard",
    "vel_onboard",
    "quat_estimate",
    "vel_estimate",
)
_TRAILING = {
    "quat_estimate": 4,
    "vel_estimate": 3,
    "pos": 3,
    "vel": 3,
    "quat": 4,
    "gyro": 3,
    "accel": 3,
    "vbat": None,
    "roll": None,
    "pitch": None,
    "yaw": None,
    "acc_world": 3,
    "att_setpoint": 3,
    "att_onboard": 3,
    "pos_setpoint": 3,
    "pos_onboard": 3,
    "vel_onboard": 3,
}


def check_log(log: FlightLog) -> None:
    """Validate shapes, finiteness and time order; raise :class:`LogError` naming the source."""
    src = log.source
    t = np.asarray(log.time)
    if t.ndim != 1 or t.shape[0] < 2:
        raise LogError(f"{src}: time has shape {t.shape}, expected (N,) with N >= 2 samples")
    _check_finite(src, "time", t)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise LogError(
            f"{src}: time not increasing at sample {k}: t = {t[k]!r} s after {t[k - 1]!r} s ({bad.size} such sample(s))"
        )
    if log.command_unit not in COMMAND_UNITS:
        raise LogError(f"{src}: command_unit = {log.command_unit!r}, expected one of {COMMAND_UNITS}")
    c = np.asarray(log.commands)
    if c.ndim != 2 or c.shape[0] != t.shape[0] or c.shape[1] < 1:
        raise LogError(f"{src}: commands has shape {c.shape}, expected ({t.shape[0]}, num_rotors)")
    _check_finite(src, "commands", c)
    for name in OPTIONAL_FIELDS:
        a = getattr(log, name)
        if a is None:
            continue
        a = np.asarray(a)
        trailing = c.shape[1] if name == "rotor_speed" else _TRAILING[name]
        expected = (t.shape[0],) if trailing is None else (t.shape[0], trailing)
        if a.shape != expected:
            raise LogError(f"{src}: {name} has shape {a.shape}, expected {expected}")
        _check_finite(src, name, a)
    for name in ("quat", "quat_estimate"):
        q = getattr(log, name)
        if q is None:
            continue
        norm = np.linalg.norm(q, axis=-1)
        worst = int(np.argmax(np.abs(norm - 1.0)))
        if abs(norm[worst] - 1.0) > 1e-2:
            raise LogError(f"{src}: {name} at sample {worst} has norm {norm[worst]:.4f}, expected unit quaternions")


def _check_finite(src: str, name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.argwhere(bad)[0][0])
        raise LogError(f"{src}: {name} contains NaN or inf ({int(bad.sum())} value(s), first at sample {k})")


# --------------------------------------------------------------------------
# From named channels to a FlightLog
# --------------------------------------------------------------------------


def from_channels(
    channels: Mapping[str, np.ndarray],
    *,
    command_unit: str = "pwm",
    source: str = "<memory>",
    meta: Optional[dict] = None,
) -> FlightLog:
    """Build a :class:`FlightLog` from canonical channels already in SI units on one time base.

    ``channels`` maps canonical names (``"time"``, ``"motor.m1"``, ``"gyro.x"``,
    ...; see the module docstring) to (N,) arrays. A vector signal must be
    complete (all of ``gyro.x/y/z``) or absent.

    Raises:
      LogError: no time, no motor commands, a partial vector signal, or any
        check of :func:`check_log`.
    """
    if "time" not in channels:
        raise LogError(f"{source}: missing required signal 'time'")
    motors = _numbered(channels, "motor.m", source)
    if not motors:
        raise LogError(
            f"{source}: missing required signals: rotor commands 'motor.m1', 'motor.m2', ... (found {sorted(channels)})"
        )
    fields: dict[str, Any] = {"time": np.asarray(channels["time"], dtype=float)}
    fields["commands"] = np.stack([np.asarray(channels[m], dtype=float) for m in motors], axis=-1)
    rpm = _numbered(channels, "rpm.m", source)
    if rpm:
        if len(rpm) != len(motors):
            raise LogError(f"{source}: {len(rpm)} rotor-speed signals for {len(motors)} motors")
        fields["rotor_speed"] = np.stack([np.asarray(channels[m], dtype=float) for m in rpm], axis=-1)
    for sig, axes in VECTOR_SIGNALS.items():
        names = [f"{sig}.{a}" for a in axes]
        have = [n for n in names if n in channels]
        if not have:
            continue
        if len(have) != len(names):
            missing = sorted(set(names) - set(have))
            raise LogError(f"{source}: signal {sig!r} is incomplete: missing {missing}")
        fields[FIELD_OF[sig]] = np.stack([np.asarray(channels[n], dtype=float) for n in names], axis=-1)
    for name in SCALAR_SIGNALS:
        if name in channels:
            fields[name] = np.asarray(channels[name], dtype=float)
    if "quat" in fields:
        q = fields["quat"]
        _check_finite(source, "quat", q)
        norm = np.linalg.norm(q, axis=-1, keepdims=True)
        if (np.abs(norm - 1.0) < 1e-2).all():
            fields["quat"] = q / norm
    return FlightLog(command_unit=command_unit, source=source, meta=dict(meta or {}), **fields)


def _numbered(channels: Mapping[str, Any], prefix: str, source: str = "<memory>") -> list[str]:
    names = []
    i = 1
    while f"{prefix}{i}" in channels:
        names.append(f"{prefix}{i}")
        i += 1
    extra = [k for k in channels if k.startswith(prefix) and k not in names and k[len(prefix) :].isdigit()]
    if extra:
        raise LogError(
            f"{source}: {prefix}1, {prefix}2, ... are numbered with a gap: found {sorted(extra)} but not "
            f"{prefix}{len(names) + 1}"
        )
    return names
