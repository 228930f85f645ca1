"""The Crazyflie micro-SD binary log (versions 1 and 2): reading its event streams into a
:class:`~quadjax.sysid.logs.FlightLog`, and writing one."""

from __future__ import annotations

import dataclasses
import struct
import warnings
import zlib
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from quadjax.params import RAD_S_PER_UNIT
from quadjax.sysid.logs.flight_log import (
    CRAZYFLIE_SOURCES,
    FIELD_OF,
    SOURCE_KEYS,
    STANDARD_GRAVITY,
    FlightLog,
    LogError,
    LogWarning,
    PathLike,
    from_channels,
    source_factor,
)

__all__ = [
    "EventStream",
    "MAGIC",
    "SDLOG_VERSIONS",
    "describe_variables",
    "interp_quat",
    "read_sdlog",
    "read_sdlog_streams",
    "select_variables",
    "write_crazyflie_log",
    "write_sdlog",
]

MAGIC = 0xBC
SDLOG_VERSIONS = (1, 2)


@dataclasses.dataclass
class EventStream:
    """One event type of a micro-SD log: its timestamps (s) and raw values per variable."""

    name: str
    time: np.ndarray
    values: dict[str, np.ndarray]


def read_sdlog_streams(path: PathLike) -> tuple[dict[str, EventStream], dict]:
    """Parse a Crazyflie micro-SD binary log into its raw event streams (no unit conversion).

    Returns ``(streams by event name, meta)``. Raises :class:`LogError` for a
    wrong magic byte, an unknown version, a malformed header, an unknown event
    id, a bad CRC or an empty file; warns (:class:`LogWarning`) and drops a
    truncated final record.
    """
    src = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise LogError(f"{src}: cannot read: {e.strerror or e}") from None
    if not data:
        raise LogError(f"{src}: empty file")
    if data[0] != MAGIC:
        raise LogError(
            f"{src}: wrong magic byte 0x{data[0]:02X}, expected 0x{MAGIC:02X} (not a Crazyflie micro-SD log)"
        )
    pos = 1

    def need(n: int, what: str) -> None:
        if pos + n > len(data):
            raise LogError(f"{src}: header truncated while reading {what} (byte {pos} of {len(data)})")

    def cstring(what: str) -> str:
        nonlocal pos
        end = data.find(b"\x00", pos)
        if end < 0:
            raise LogError(f"{src}: header truncated while reading {what} (no NUL terminator after byte {pos})")
        raw = data[pos:end]
        pos = end + 1
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            raise LogError(f"{src}: {what} {raw!r} is not ASCII (corrupt header)") from None

    need(4, "the version")
    version, num_events = struct.unpack_from("<HH", data, pos)
    pos += 4
    if version not in SDLOG_VERSIONS:
        raise LogError(f"{src}: unknown format version {version}, expected one of {SDLOG_VERSIONS}")
    if num_events == 0:
        raise LogError(f"{src}: the header declares no event types")
    ts_fmt = "<I" if version == 1 else "<Q"
    ts_size = struct.calcsize(ts_fmt)
    ts_scale = 1e-3 if version == 1 else 1e-6
    events: dict[int, tuple[str, list[str], np.dtype]] = {}
    for _ in range(num_events):
        need(2, "an event id")
        (eid,) = struct.unpack_from("<H", data, pos)
        pos += 2
        ename = cstring("an event name")
        need(2, f"the variable count of event {ename!r}")
        (nvars,) = struct.unpack_from("<H", data, pos)
        pos += 2
        names, fmts = [], []
        for _ in range(nvars):
            spec = cstring(f"a variable of event {ename!r}")
            if not (spec.endswith(")") and "(" in spec):
                raise LogError(
                    f"{src}: variable {spec!r} of event {ename!r}: expected 'name(t)' with a struct type code"
                )
            vname, code = spec[:-1].rsplit("(", 1)
            if len(code) != 1 or code not in "bBhHiIqQfd?":
                raise LogError(f"{src}: variable {spec!r} of event {ename!r}: unsupported type code {code!r}")
            names.append(vname)
            fmts.append(code)
        if eid in events:
            raise LogError(f"{src}: event id {eid} declared twice")
        dtype = np.dtype([(f"v{i}", "<" + c) for i, c in enumerate(fmts)]) if fmts else np.dtype([])
        events[eid] = (ename, names, dtype)
    header_end = pos

    meta: dict[str, Any] = {"format": "crazyflie-sdlog", "version": version, "truncated_bytes": 0, "crc": "ok"}
    sizes = {eid: 2 + ts_size + ev[2].itemsize for eid, ev in events.items()}
    crc_ok = len(data) - header_end >= 4 and zlib.crc32(data[:-4]) == struct.unpack_from("<I", data, len(data) - 4)[0]
    end = len(data) - 4 if crc_ok else len(data)
    # Walk the records: read each id, jump by that event's size.
    offsets: dict[int, list[int]] = {eid: [] for eid in events}
    pos = header_end
    while pos + 2 <= end:
        eid = data[pos] | (data[pos + 1] << 8)
        size = sizes.get(eid)
        if size is None:
            if not crc_ok and end - pos == 4:
                break  # probably the CRC: decided below
            raise LogError(
                f"{src}: unknown event id {eid} at byte {pos} (declared: {sorted(events)}); the file is corrupt"
            )
        if pos + size > end:
            break
        offsets[eid].append(pos)
        pos += size
    leftover = end - pos
    if crc_ok and leftover:
        raise LogError(f"{src}: CRC matches but {leftover} byte(s) after the last record do not form a record")
    if not crc_ok:
        if leftover == 4:
            stored = struct.unpack_from("<I", data, len(data) - 4)[0]
            raise LogError(
                f"{src}: bad CRC32: stored 0x{stored:08X}, computed 0x{zlib.crc32(data[:-4]):08X} (the file is corrupt)"
            )
        meta["crc"] = "missing"
        if leftover:
            meta["truncated_bytes"] = leftover
            warnings.warn(
                f"{src}: truncated final record ({leftover} byte(s)) dropped; no CRC to check", LogWarning, stacklevel=3
            )
        else:
            warnings.warn(
                f"{src}: no CRC at the end of the file (cut at a record boundary?); not checked",
                LogWarning,
                stacklevel=3,
            )
    buf = np.frombuffer(data, dtype=np.uint8)
    streams: dict[str, EventStream] = {}
    for eid, (ename, names, dtype) in events.items():
        offs = np.asarray(offsets[eid], dtype=np.int64)
        if offs.size == 0:
            continue
        ts_bytes = buf[(offs[:, None] + 2 + np.arange(ts_size))].copy().view(ts_fmt)
        t = ts_bytes.reshape(-1).astype(np.float64) * ts_scale
        vals_bytes = buf[(offs[:, None] + 2 + ts_size + np.arange(dtype.itemsize))].copy()
        rec = vals_bytes.view(dtype).reshape(-1) if dtype.itemsize else None
        values = {n: rec[f"v{i}"].astype(np.float64) for i, n in enumerate(names)}
        streams[ename] = EventStream(ename, t, values)
    if not streams:
        raise LogError(f"{src}: no records (empty event streams)")
    meta["streams"] = {s.name: len(s.time) for s in streams.values()}
    return streams, meta


def read_sdlog(path: PathLike, *, command_unit: str = "pwm", mapping: Optional[Mapping[str, str]] = None) -> FlightLog:
    """Read a Crazyflie micro-SD binary log (format version 1 or 2) into a :class:`FlightLog`.

    Args:
      path: the file (only read).
      command_unit: unit of the ``motor.m*`` variables (``"pwm"`` for the
        Crazyflie firmware's motor outputs).
      mapping: extra or overriding ``{canonical name: log variable}`` pairs,
        for variables :data:`CRAZYFLIE_NAMES` does not know; their values are
        taken as already in SI units.

    Raises:
      LogError: see :func:`read_sdlog_streams`, plus missing commands, NaN,
        time not increasing, streams that do not overlap in time.
    """
    src = str(path)
    streams, meta = read_sdlog_streams(path)
    where = select_variables(streams)
    for canon, var in (mapping or {}).items():
        found = [s.name for s in streams.values() if var in s.values]
        if not found:
            raise LogError(
                f"{src}: mapping {canon}={var}: no variable {var!r} in the log "
                f"(variables: {sorted(v for s in streams.values() for v in s.values)})"
            )
        where[canon] = (found[0], var, 1.0)
    if "motor.m1" not in where:
        raise LogError(
            f"{src}: missing required signals: rotor commands (pwm.m1_pwm, pwm.m2_pwm, ... or "
            f"motor.m1, motor.m2, ...; --map motor.m1=VARIABLE for other names); "
            f"variables found: {sorted(v for s in streams.values() for v in s.values)}"
        )
    base = streams[where["motor.m1"][0]]
    src_t = {n: s.time for n, s in streams.items()}
    for name, t in src_t.items():
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise LogError(
                f"{src}: time not increasing in event stream {name!r} at record {k}: "
                f"t = {t[k]:.6f} s after {t[k - 1]:.6f} s"
            )
    used = {w[0] for w in where.values()}
    lo = max(src_t[n][0] for n in used)
    hi = min(src_t[n][-1] for n in used)
    keep = (base.time >= lo) & (base.time <= hi)
    if keep.sum() < 2:
        raise LogError(f"{src}: event streams {sorted(used)} do not overlap in time")
    t = base.time[keep]
    channels: dict[str, np.ndarray] = {"time": t}
    quat_src = None
    for canon, (sname, var, factor) in where.items():
        s = streams[sname]
        v = s.values[var] * factor
        if sname == base.name:
            channels[canon] = v[keep]
        elif canon.startswith("quat."):
            quat_src = sname
        elif canon.startswith("motor.m"):
            raise LogError(f"{src}: motor commands are split across event streams ({sname!r} and {base.name!r})")
        else:
            channels[canon] = np.interp(t, s.time, v)
    if quat_src is not None:
        s = streams[quat_src]
        q = np.stack([s.values[where[f"quat.{a}"][1]] for a in "wxyz"], axis=-1)
        channels.update({f"quat.{a}": c for a, c in zip("wxyz", interp_quat(t, s.time, q).T)})
    meta["time_base"] = base.name
    meta["variables"] = {
        canon: f"{sname}/{var}" if len(streams) > 1 else var
        for canon, (sname, var, _) in sorted(where.items(), key=lambda kv: _canon_order(kv[0]))
    }
    return from_channels(channels, command_unit=command_unit, source=src, meta=meta)


def select_variables(streams: Mapping[str, "EventStream"]) -> dict[str, tuple[str, str, float]]:
    """Which log variable gives each canonical signal: ``{canonical: (stream, variable, factor to SI)}``.

    For each signal of :data:`CRAZYFLIE_SOURCES` the first family, in order of
    precedence, is taken; a vector signal comes whole from one family (all of
    ``locSrv.x/y/z`` or all of ``stateEstimate.x/y/z``), motors from one
    family for every motor the log has (``pwm.m1_pwm`` ... or ``motor.m1`` ...).
    """
    have = {var: s.name for s in streams.values() for var in s.values}
    where: dict[str, tuple[str, str, float]] = {}
    for canon, families in CRAZYFLIE_SOURCES.items():
        keys = SOURCE_KEYS[canon]
        numbered = canon.endswith("m{}")
        for var, factor in families:
            present = [k for k in keys if var.format(k) in have]
            if numbered:
                present = keys[: next((i for i, k in enumerate(keys) if k not in present), len(keys))]
                complete = bool(present)
            else:
                complete = len(present) == len(keys)
            if complete:
                for k in present:
                    where[canon.format(k)] = (have[var.format(k)], var.format(k), source_factor(factor, k))
                break
    return where


def describe_variables(log: "FlightLog") -> str:
    """One line per signal: which log variables became which signal of ``log`` (from ``meta["variables"]``)."""
    used = log.meta.get("variables")
    if not used:
        return f"{log.source}: signals {['commands', *log.signals]} (named as in the file)"
    groups: dict[str, list[str]] = {}
    for canon, var in used.items():
        sig = (
            "commands"
            if canon.startswith("motor.m")
            else "rotor_speed"
            if canon.startswith("rpm.m")
            else FIELD_OF.get(canon.partition(".")[0], canon)
        )
        groups.setdefault(sig, []).append(var)
    parts = [f"{sig} <- {vs[0] if len(vs) == 1 else vs[0] + '..' + _last_part(vs)}" for sig, vs in groups.items()]
    profile = log.meta.get("profile")
    return f"{log.source}{f' ({profile} columns)' if profile else ''}: " + "; ".join(parts)


def _last_part(names: Sequence[str]) -> str:
    """``gyro.x, ..., gyro.z`` -> ``z``; ``imu_gyro_x, ..., imu_gyro_z`` -> ``z``."""
    last = names[-1]
    for sep in (".", "_"):
        head, _, tail = last.rpartition(sep)
        if head and all(n.startswith(head + sep) for n in names):
            return tail
    return last


def _canon_order(canon: str) -> tuple[int, str]:
    order = (
        "motor.m",
        "rpm.m",
        "pos.",
        "vel.",
        "quat.",
        "roll",
        "pitch",
        "yaw",
        "gyro.",
        "acc.",
        "acc_world.",
        "vbat",
        "att_setpoint.",
        "att_onboard.",
        "pos_setpoint.",
        "pos_onboard.",
        "vel_onboard.",
    )
    return next((i for i, p in enumerate(order) if canon.startswith(p)), len(order)), canon


def interp_quat(t: np.ndarray, ts: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of quaternions with consecutive signs aligned."""
    q = q.copy()
    flip = np.cumsum(np.r_[False, np.sum(q[1:] * q[:-1], axis=-1) < 0]) % 2 == 1
    q[flip] *= -1.0
    out = np.stack([np.interp(t, ts, q[:, i]) for i in range(4)], axis=-1)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    return out / np.where(norm > 0, norm, 1.0)


def write_sdlog(
    path: PathLike,
    streams: Sequence[tuple[str, np.ndarray, Mapping[str, np.ndarray], Mapping[str, str]]],
    *,
    version: int = 2,
    crc: bool = True,
) -> None:
    """Write a Crazyflie micro-SD binary log.

    Args:
      streams: ``(event name, time in s, {variable: values}, {variable: struct code})``
        per event type; records are interleaved in time order.
      version: 1 (uint32 ms timestamps) or 2 (uint64 µs).
      crc: append the CRC32 (False writes a file as if power was cut).
    """
    if version not in SDLOG_VERSIONS:
        raise ValueError(f"version = {version!r}, expected one of {SDLOG_VERSIONS}")
    scale, ts_code = (1e3, "I") if version == 1 else (1e6, "Q")
    head = bytearray([MAGIC]) + struct.pack("<HH", version, len(streams))
    records = []
    for eid, (name, t, values, codes) in enumerate(streams):
        head += struct.pack("<H", eid) + name.encode() + b"\x00" + struct.pack("<H", len(values))
        for var in values:
            head += f"{var}({codes[var]})".encode() + b"\x00"
        dtype = np.dtype([("id", "<u2"), ("t", "<" + ts_code)] + [(v, "<" + codes[v]) for v in values])
        rec = np.zeros(len(t), dtype)
        rec["id"] = eid
        rec["t"] = np.round(np.asarray(t) * scale).astype(rec["t"].dtype)
        for var, v in values.items():
            v = np.asarray(v)
            rec[var] = np.round(v) if np.dtype(codes[var]).kind in "iu" else v
        records.extend((float(ti), eid, r.tobytes()) for ti, r in zip(t, rec))
    records.sort(key=lambda r: (r[0], r[1]))
    body = bytes(head) + b"".join(r[2] for r in records)
    if crc:
        body += struct.pack("<I", zlib.crc32(body))
    Path(path).write_bytes(body)


def write_crazyflie_log(path: PathLike, log: FlightLog, *, version: int = 2, pose_every: int = 1) -> None:
    """Write a :class:`FlightLog` as a Crazyflie micro-SD log in the firmware's units.

    The fast stream ``fixedFrequency`` holds ``acc`` (g), ``gyro`` (deg/s),
    ``motor.m*`` (uint16 for PWM, float otherwise) and ``rpm.m*``; pose and
    velocity go to a second stream ``pose`` (``locSrv.*``, ``stateEstimate.v*``,
    and the estimator's ``stateEstimate.roll/pitch/yaw`` and ``.ax/ay/az``
    where the log has Euler angles or a world-frame acceleration) holding every ``pose_every``-th sample, as a motion-capture system at a
    lower rate would.
    """
    fast: dict[str, np.ndarray] = {}
    codes: dict[str, str] = {}
    if log.accel is not None:
        for i, a in enumerate("xyz"):
            fast[f"acc.{a}"], codes[f"acc.{a}"] = log.accel[:, i] / STANDARD_GRAVITY, "f"
    if log.gyro is not None:
        for i, a in enumerate("xyz"):
            fast[f"gyro.{a}"], codes[f"gyro.{a}"] = np.degrees(log.gyro[:, i]), "f"
    pwm = log.command_unit == "pwm"
    for i in range(log.num_rotors):
        fast[f"motor.m{i + 1}"], codes[f"motor.m{i + 1}"] = log.commands[:, i], ("H" if pwm else "f")
    if log.rotor_speed is not None:
        for i in range(log.num_rotors):
            fast[f"rpm.m{i + 1}"], codes[f"rpm.m{i + 1}"] = log.rotor_speed[:, i] / RAD_S_PER_UNIT["rpm"], "f"
    if log.vbat is not None:
        fast["pm.vbat"], codes["pm.vbat"] = log.vbat, "f"
    streams = [("fixedFrequency", log.time, fast, codes)]
    slow: dict[str, np.ndarray] = {}
    sl = slice(None, None, pose_every)
    if log.pos is not None:
        slow.update({f"locSrv.{a}": log.pos[sl, i] for i, a in enumerate("xyz")})
    if log.quat is not None:
        slow.update({f"locSrv.q{a}": log.quat[sl, i] for i, a in enumerate("wxyz")})
    if log.vel is not None:
        slow.update({f"stateEstimate.v{a}": log.vel[sl, i] for i, a in enumerate("xyz")})
    for name, sign in (("roll", 1.0), ("pitch", -1.0), ("yaw", 1.0)):
        if getattr(log, name) is not None:
            slow[f"stateEstimate.{name}"] = sign * np.degrees(getattr(log, name)[sl])
    if log.acc_world is not None:
        slow.update({f"stateEstimate.a{a}": log.acc_world[sl, i] / STANDARD_GRAVITY for i, a in enumerate("xyz")})
    if slow:
        streams.append(("pose", log.time[sl], slow, {k: "f" for k in slow}))
    write_sdlog(path, streams, version=version)
