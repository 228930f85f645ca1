"""CSV (named columns, the NanoBench and cflib profiles) and NPZ logs, and :func:`load_log`, which reads
any supported file by its suffix."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from quadjax.params import RAD_S_PER_UNIT
from quadjax.sysid.logs.flight_log import (
    CRAZYFLIE_SOURCES,
    DEG_LEGACY,
    EULER,
    OPTIONAL_FIELDS,
    SCALAR_SIGNALS,
    SOURCE_KEYS,
    STANDARD_GRAVITY,
    VECTOR_SIGNALS,
    FlightLog,
    LogError,
    PathLike,
    from_channels,
    source_factor,
)
from quadjax.sysid.logs.sdlog import MAGIC, read_sdlog

__all__ = [
    "ACC_UNITS",
    "EPOCH_CLOCK_S",
    "GYRO_UNITS",
    "NANOBENCH_COLUMNS",
    "NANOBENCH_COMMAND_LAW",
    "PROFILE_TIME",
    "ROTOR_UNITS",
    "TIME_UNITS",
    "csv_profile",
    "load_log",
    "ranges_of",
    "read_csv",
    "read_npz",
    "save_npz",
]

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
GYRO_UNITS = {"rad_s": 1.0, "deg_s": math.pi / 180.0}
ACC_UNITS = {"m_s2": 1.0, "g": STANDARD_GRAVITY}
ROTOR_UNITS = RAD_S_PER_UNIT

#: NanoBench CSV columns (Ullah & Baca 2026, one row per Vicon sample): ``canonical: (column, factor to SI)``.
#: Its recorder converts the gyro to rad/s but keeps the accelerometer and the estimator's acceleration in g
#: (checked: ``est_stateEstimate_a*`` times g matches the derivative of the Vicon velocity, slope 1.03 / 1.09);
#: the quaternion's columns are named, so its scalar-last order needs no flag. Vicon's angular velocity
#: (``wx_vicon``, world frame) is not read: the gyro gives body rates. The attitude controller's set-point
#: (``pid_controller_*``, the firmware's ``controller.roll/pitch/yaw``) and the on-board attitude it acts on
#: (``att_stateEstimate_*``) are in degrees, pitch in the firmware's legacy sign (checked: the negated
#: on-board pitch's derivative follows the gyro's y with slope 0.92 on ``B3_figure8_medium``).
NANOBENCH_COLUMNS: dict[str, tuple[str, float]] = {
    "time": ("t", 1.0),
    **{f"motor.m{i}": (f"motor_motor_m{i}", 1.0) for i in range(1, 5)},
    **{f"pos.{a}": (f"p{a}", 1.0) for a in "xyz"},
    **{f"vel.{a}": (f"v{a}", 1.0) for a in "xyz"},
    **{f"quat.{a}": (f"q{a}", 1.0) for a in "wxyz"},
    **{f"gyro.{a}": (f"imu_gyro_{a}", 1.0) for a in "xyz"},
    **{f"acc.{a}": (f"imu_acc_{a}", STANDARD_GRAVITY) for a in "xyz"},
    **{f"acc_world.{a}": (f"est_stateEstimate_a{a}", STANDARD_GRAVITY) for a in "xyz"},
    "vbat": ("pwr_pm_vbat", 1.0),
    **{f"att_setpoint.{a}": (f"pid_controller_{a}", DEG_LEGACY[a]) for a in EULER},
    **{f"att_onboard.{a}": (f"att_stateEstimate_{a}", DEG_LEGACY[a]) for a in EULER},
    **{f"pos_setpoint.{a}": (f"sp_ctrltarget_{a}", 1.0) for a in "xyz"},
    **{f"pos_onboard.{a}": (f"est_stateEstimate_{a}", 1.0) for a in "xyz"},
    **{f"vel_onboard.{a}": (f"est_stateEstimate_v{a}", 1.0) for a in "xyz"},
}
#: How thrust follows NanoBench's commands: linear (:func:`quadjax.params.linear_thrust`), because the
#: equation-error fit of the roll and pitch torque is better with it on every one of the ten flights. The commands
#: themselves (``motor_motor_m*``, the firmware's ``motor.m*``) are the PWM after its battery compensation: inverting
#: it gives back the logged ``pid_controller_cmd_thrust`` within 4 % on the nine flights that log it (docs/nanobench.md).
NANOBENCH_COMMAND_LAW = "linear"
#: Time columns of a CSV written with the Crazyflie's variable names, with the factor to seconds: ``time``
#: (s) and cflib's ``timestamp`` (ms).
PROFILE_TIME = (("time", 1.0), ("timestamp", 1e-3))
#: A profile's time column above this many seconds is a Unix clock (NanoBench's ``t`` is the Vicon host's):
#: the log's time then counts from its first sample, the clock reading kept in ``meta["time_origin_s"]``.
EPOCH_CLOCK_S = 1e8


def csv_profile(header: Sequence[str]) -> Optional[tuple[str, dict[str, tuple[str, float]]]]:
    """The column-name profile a CSV header matches, for reading it with no ``mapping``.

    * ``"nanobench"``: every column of :data:`NANOBENCH_COLUMNS` is there (``vbat`` and ``acc_world``
      optional), read with the units that table gives.
    * ``"crazyflie"``: the Crazyflie's own log variables as cflib writes them (``gyro.x``, ``motor.m1``,
      ``stateEstimate.qw``; or with ``_`` for ``.``), chosen with the precedence and read in the firmware's
      units of :data:`CRAZYFLIE_SOURCES` (gyro in deg/s, accelerometer in g, ``stateEstimate.pitch``
      negated), time from :data:`PROFILE_TIME`.

    A header of canonical names (``time``, ``motor.m1``, ...) matches neither: it is read as it is.

    Returns:
      ``(name, {canonical: (column, factor to SI)})``, or None when the header matches no profile.
    """
    cols = [h.strip() for h in header]
    if "time" in cols and "motor.m1" in cols:
        return None  # canonical names
    optional = {"vbat", *(f"{s}.{a}" for s in ("att_setpoint", "att_onboard") for a in EULER)}
    optional |= {f"{s}.{a}" for s in ("acc_world", "pos_setpoint", "pos_onboard", "vel_onboard") for a in "xyz"}
    if all(name in cols for canon, (name, _) in NANOBENCH_COLUMNS.items() if canon not in optional):
        return "nanobench", {c: (n, f) for c, (n, f) in NANOBENCH_COLUMNS.items() if n in cols}
    time_col = next(((c, f) for c, f in PROFILE_TIME if c in cols), None)
    if time_col is None:
        return None

    def column(var: str) -> Optional[str]:
        return next((c for c in (var, var.replace(".", "_")) if c in cols), None)

    found: dict[str, tuple[str, float]] = {"time": time_col}
    for canon, families in CRAZYFLIE_SOURCES.items():
        keys = SOURCE_KEYS[canon]
        for var, factor in families:
            hits = {k: column(var.format(k)) for k in keys}
            if canon.endswith("m{}"):
                present = keys[: next((i for i, k in enumerate(keys) if hits[k] is None), len(keys))]
            else:
                present = keys if all(hits[k] is not None for k in keys) else []
            if present:
                found.update({canon.format(k): (hits[k], source_factor(factor, k)) for k in present})
                break
    return ("crazyflie", found) if "motor.m1" in found else None


def read_csv(
    path: PathLike,
    *,
    mapping: Optional[Mapping[str, str]] = None,
    command_unit: str = "pwm",
    time_unit: Optional[str] = None,
    gyro_unit: Optional[str] = None,
    acc_unit: Optional[str] = None,
    rotor_unit: Optional[str] = None,
    quat_order: Optional[str] = None,
) -> FlightLog:
    """Read a CSV flight log with a header row.

    Columns are the canonical names of the module docstring (``time``,
    ``motor.m1``, ``gyro.x``, ``quat.w``, ...) unless ``mapping`` renames
    them: ``{"gyro.x": "gyro_x", "time": "timestamp"}``. Units of the file are
    declared by ``time_unit`` (s, ms, us), ``gyro_unit`` (rad_s, deg_s),
    ``acc_unit`` (m_s2, g; for ``acc`` and ``acc_world``), ``rotor_unit`` (rpm, rad_s) and ``quat_order``
    (``"wxyz"``, or ``"xyzw"`` when the columns named ``quat.w/x/y/z`` hold a
    scalar-last quaternion in that column order: ``quat.w`` is then read as x);
    left out, SI units (s, rad/s, m/s²), rpm and ``"wxyz"``.
    Euler angles (``roll``, ``pitch``, ``yaw``) are in radians. Columns not
    mentioned are ignored.

    Without ``mapping``, a header of neither canonical names nor a mapping is
    matched against :func:`csv_profile` (NanoBench, cflib and crazyswarm2-style
    names): the profile names the columns and their units, recorded in
    ``meta["profile"]`` and ``meta["variables"]``.

    Raises:
      LogError: no header, a mapped column missing, a value that is not a
        number, missing commands, NaN, time not increasing.
      ValueError: a unit or order not in its table; a unit given for a file
        whose profile sets its own.
    """
    src = str(path)
    for name, value, table in (
        ("time_unit", time_unit, TIME_UNITS),
        ("gyro_unit", gyro_unit, GYRO_UNITS),
        ("acc_unit", acc_unit, ACC_UNITS),
        ("rotor_unit", rotor_unit, ROTOR_UNITS),
        ("quat_order", quat_order, {"wxyz": 0, "xyzw": 0}),
    ):
        if value is not None and value not in table:
            raise ValueError(f"{name} = {value!r}, expected one of {sorted(table)}")
    header, body = _rows(path, src)
    col = {h: i for i, h in enumerate(header)}
    profile = None if mapping else csv_profile(header)
    units = dict(
        time_unit=time_unit, gyro_unit=gyro_unit, acc_unit=acc_unit, rotor_unit=rotor_unit, quat_order=quat_order
    )
    if profile is not None:
        return _read_profile(profile, body, col, src, command_unit, {k: v for k, v in units.items() if v is not None})
    return _read_mapped(mapping, header, body, col, src, command_unit, units)


def _rows(path: PathLike, src: str) -> tuple[list, list]:
    """The header (names stripped) and the non-empty data rows of a CSV file."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise LogError(f"{src}: cannot read: {e.strerror or e}") from None
    except (csv.Error, UnicodeDecodeError) as e:
        raise LogError(f"{src}: not a readable CSV file: {e}") from None
    if not rows:
        raise LogError(f"{src}: empty file")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not body:
        raise LogError(f"{src}: no data rows after the header")
    return header, body


def _read_profile(profile: tuple, body: list, col: dict, src: str, command_unit: str, given: dict) -> FlightLog:
    """A CSV whose columns a profile recognised, in the units it sets (``given``: units asked for besides,
    which are refused)."""
    if given:
        raise ValueError(
            f"{src}: the columns are recognised as the {profile[0]!r} profile, which sets their units; "
            f"{', '.join(f'{k} = {v!r}' for k, v in given.items())} would change them (pass a mapping to "
            "read the columns by hand)"
        )
    channels = {canon: _column(body, col[name], name, src) * factor for canon, (name, factor) in profile[1].items()}
    meta = {"format": "csv", "profile": profile[0]}
    if profile[0] == "nanobench":
        meta["command_law"] = NANOBENCH_COMMAND_LAW
    sp = [f"att_setpoint.{a}" for a in EULER]
    if all(c in channels for c in sp) and all(np.ptp(channels[c]) == 0 for c in sp):
        # A set-point that never moves over a whole flight is a stream that was not recorded (NanoBench's
        # B9_trefoil_medium holds zeros in every pid_controller column): left out, and said so.
        for c in sp:
            channels.pop(c)
        meta["not_recorded"] = {"att_setpoint": "constant over the whole file: the stream was not recorded"}
    meta["variables"] = {c: n for c, (n, _) in profile[1].items() if c in channels}
    if channels["time"][0] > EPOCH_CLOCK_S:  # a host's Unix clock: time from the first sample instead
        meta["time_origin_s"] = float(channels["time"][0])
        channels["time"] = channels["time"] - channels["time"][0]
    return from_channels(channels, command_unit=command_unit, source=src, meta=meta)


def _read_mapped(mapping, header: list, body: list, col: dict, src: str, command_unit: str, units: dict) -> FlightLog:
    """A CSV of canonical column names, or renamed to them by ``mapping``, in the ``units`` given (read_csv's
    arguments; SI, rpm and ``"wxyz"`` where None)."""
    time_unit, gyro_unit, acc_unit = (
        units["time_unit"] or "s",
        units["gyro_unit"] or "rad_s",
        units["acc_unit"] or "m_s2",
    )
    rotor_unit, quat_order = units["rotor_unit"] or "rpm", units["quat_order"] or "wxyz"
    mapping = dict(mapping or {})
    for canon, name in mapping.items():
        if name not in col:
            raise LogError(f"{src}: mapping {canon}={name}: no column {name!r} (columns: {header})")
    wanted = {h: h for h in header}
    for canon, name in mapping.items():
        wanted.pop(name, None)
        wanted[canon] = name
    canonical = {c: n for c, n in wanted.items() if _is_canonical(c)}
    channels = {canon: _column(body, col[name], name, src) for canon, name in canonical.items()}
    if "time" in channels:
        channels["time"] = channels["time"] * TIME_UNITS[time_unit]
    for a in "xyz":
        if f"gyro.{a}" in channels:
            channels[f"gyro.{a}"] = channels[f"gyro.{a}"] * GYRO_UNITS[gyro_unit]
        for sig in ("acc", "acc_world"):
            if f"{sig}.{a}" in channels:
                channels[f"{sig}.{a}"] = channels[f"{sig}.{a}"] * ACC_UNITS[acc_unit]
    for k in [k for k in channels if k.startswith("rpm.m")]:
        channels[k] = channels[k] * ROTOR_UNITS[rotor_unit]
    if quat_order == "xyzw" and "quat.w" in channels:
        w, x, y, z = (channels[f"quat.{a}"] for a in "wxyz")
        channels.update({"quat.w": z, "quat.x": w, "quat.y": x, "quat.z": y})
    return from_channels(channels, command_unit=command_unit, source=src, meta={"format": "csv"})


def _column(body: Sequence[Sequence[str]], j: int, name: str, src: str) -> np.ndarray:
    vals = np.empty(len(body))
    for k, r in enumerate(body):
        try:
            vals[k] = float(r[j])
        except (IndexError, ValueError):
            cell = r[j] if j < len(r) else "<missing>"
            raise LogError(f"{src}: row {k + 2}, column {name!r}: {cell!r} is not a number") from None
    return vals


def _is_canonical(name: str) -> bool:
    if name == "time" or name in SCALAR_SIGNALS:
        return True
    for prefix in ("motor.m", "rpm.m"):
        if name.startswith(prefix) and name[len(prefix) :].isdigit():
            return True
    sig, _, axis = name.partition(".")
    return sig in VECTOR_SIGNALS and axis in tuple(VECTOR_SIGNALS[sig])


def save_npz(path: PathLike, log: FlightLog) -> None:
    """Write a :class:`FlightLog` to an NPZ file (SI units, the fields by name)."""
    arrays = {f: getattr(log, f) for f in ("time", "commands") + OPTIONAL_FIELDS if getattr(log, f) is not None}
    np.savez(path, command_unit=np.asarray(log.command_unit), **arrays)


def read_npz(path: PathLike) -> FlightLog:
    """Read an NPZ written by :func:`save_npz` (or by hand with the same field names, in SI units)."""
    src = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise LogError(f"{src}: not a readable NPZ file: {e}") from None
    for req in ("time", "commands"):
        if req not in data:
            raise LogError(f"{src}: missing required array {req!r} (arrays: {sorted(data)})")
    unit = str(data.pop("command_unit", "pwm"))
    unknown = sorted(set(data) - {"time", "commands", *OPTIONAL_FIELDS})
    if unknown:
        raise LogError(f"{src}: unknown arrays {unknown}; expected some of {['time', 'commands', *OPTIONAL_FIELDS]}")
    try:
        fields = {k: np.asarray(v, dtype=float) for k, v in data.items()}
    except (TypeError, ValueError) as e:
        raise LogError(f"{src}: non-numeric array: {e}") from None
    return FlightLog(command_unit=unit, source=src, meta={"format": "npz"}, **fields)


def ranges_of(time_ranges: Optional[Sequence[tuple]], index: int) -> list[tuple[float, float]]:
    """The (start, stop) ranges that apply to log ``index`` of several.

    ``time_ranges`` holds (start, stop) pairs for every log and/or (k, start, stop) triples for log k alone
    (0-based); a log with triples uses only those. Empty: the whole log.
    """
    if not time_ranges:
        return []
    own = [(float(r[1]), float(r[2])) for r in time_ranges if len(r) == 3 and int(r[0]) == index]
    for r in time_ranges:
        if len(r) not in (2, 3):
            raise ValueError(f"time_ranges entry {r!r}: expected (start, stop) or (log_index, start, stop)")
    return own or [(float(r[0]), float(r[1])) for r in time_ranges if len(r) == 2]


def load_log(path: PathLike, *, format: Optional[str] = None, **kwargs: Any) -> FlightLog:
    """Read a log, choosing the reader from ``format`` (``"sdlog"``, ``"csv"``, ``"npz"``) or the file.

    Without ``format``: ``.csv`` → CSV, ``.npz`` → NPZ, a file starting with
    the byte 0xBC → micro-SD binary. ``kwargs`` go to the reader.
    """
    p = Path(path)
    if format is None:
        suffix = p.suffix.lower()
        if suffix == ".csv":
            format = "csv"
        elif suffix == ".npz":
            format = "npz"
        else:
            try:
                with open(p, "rb") as f:
                    first = f.read(1)
            except OSError as e:
                raise LogError(f"{p}: cannot read: {e.strerror or e}") from None
            if first == bytes([MAGIC]):
                format = "sdlog"
            else:
                shown = f"0x{first[0]:02X}" if first else "nothing (empty file)"
                raise LogError(
                    f"{p}: unknown log format: starts with {shown}; expected a Crazyflie micro-SD log "
                    f"(magic byte 0x{MAGIC:02X}), a .csv or a .npz file"
                )
    readers = {"sdlog": read_sdlog, "csv": read_csv, "npz": read_npz}
    if format not in readers:
        raise ValueError(f"format = {format!r}, expected one of {sorted(readers)}")
    if format == "npz":
        kwargs.pop("command_unit", None)
        kwargs.pop("mapping", None)
    if format == "sdlog":
        kwargs = {k: v for k, v in kwargs.items() if k in ("command_unit", "mapping")}
    return readers[format](p, **kwargs)
