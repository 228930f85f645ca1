"""What is computed from a log once read: lagged commands, misread rotor speeds, attitude from the
estimator's angles and acceleration, dead reckoning and the accelerometer's drag calibration."""

from __future__ import annotations

import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from quadjax import rotations as rot
from quadjax.sysid.logs.flight_log import STANDARD_GRAVITY, FlightLog, LogError
from quadjax.sysid.logs.sdlog import interp_quat

__all__ = [
    "dead_reckoning",
    "euler_estimate",
    "imu_drag",
    "lagged",
    "rotor_speed_outliers",
]


def lagged(u: np.ndarray, t: np.ndarray, tau: float) -> np.ndarray:
    """Commands ``u`` (N, ...) held between samples ``t`` through a first-order lag of ``tau`` s (exact): what a
    rotor with that time constant follows. ``tau <= 0`` returns ``u``."""
    u = np.asarray(u, float)
    if not tau > 0:
        return u
    out = np.empty_like(u)
    out[0] = u[0]
    a = np.exp(-np.diff(np.asarray(t, float), prepend=t[0]) / tau)
    for k in range(1, len(u)):
        out[k] = a[k] * out[k - 1] + (1.0 - a[k]) * u[k - 1]
    return out


def rotor_speed_outliers(
    log: FlightLog, *, tau: float = 0.05, threshold: float = 6.0, min_error: float = 0.1
) -> np.ndarray:
    """(N, n) mask of measured rotor speeds that disagree with their own channel's command.

    Per channel, the measured speed is fitted (robustly: least squares, then
    again without the samples beyond 3 median absolute deviations) as affine in
    the command passed through a first-order motor lag of ``tau`` s (the
    rotor speed of a Crazyflie motor is close to affine in its PWM), over the
    samples where the rotor turns. A sample is an outlier where its relative
    error exceeds both ``threshold`` robust standard deviations and
    ``min_error`` (10 %): an RPM deck that misreads a speed range by 20-40 %,
    a dropped or doubled pulse count. A fault over more than about a third of
    a channel's samples cannot be told from the channel's own law. Raises ``ValueError`` for a log without
    measured rotor speeds.
    """
    if log.rotor_speed is None:
        raise ValueError(f"{log.source}: no measured rotor speeds (rpm.m1..) to check")
    cmd = lagged(log.commands, log.time, tau)
    out = np.zeros(log.rotor_speed.shape, bool)
    for i in range(log.num_rotors):
        w, c = log.rotor_speed[:, i], cmd[:, i]
        spin = (w > 0.05 * np.max(w)) & np.isfinite(w)
        out[:, i] = ~np.isfinite(w)
        if spin.sum() < 10:
            continue
        x = c / max(float(np.max(np.abs(c[spin]))), 1e-12)
        basis = np.column_stack([np.ones_like(x), x])
        use = spin.copy()
        for _ in range(3):
            coef, *_ = np.linalg.lstsq(basis[use], w[use], rcond=None)
            fit = basis @ coef
            rel = (w - fit) / np.maximum(np.abs(fit), 1e-9)
            mad = float(np.median(np.abs(rel[use] - np.median(rel[use])))) * 1.4826
            use = spin & (np.abs(rel) <= max(3.0 * mad, 0.5 * min_error))
        out[:, i] |= spin & (np.abs(rel) > max(threshold * mad, min_error))
    return out


def euler_estimate(log: FlightLog, *, gravity: float = STANDARD_GRAVITY) -> tuple[np.ndarray, dict[str, str]]:
    """ZYX Euler angles (N, 3) of a log without quaternions, from whatever it holds, and where each came from.

    Each of roll, pitch and yaw as logged where it is; a missing roll or pitch
    from the direction of the thrust, which the world-frame acceleration
    gives (body z is along ``acc_world + g ẑ`` when drag is small: with the
    logged yaw ψ and ``n = R_z(-ψ)(acc_world + g ẑ)``,
    ``φ = atan2(-n_y, √(n_x² + n_z²))``, ``θ = atan2(n_x, n_z)``); a missing
    yaw is taken as 0 (the usual position-hold set-point), which only rotates
    world-frame signals about z. Yaw is unwrapped (continuous).

    Returns:
      ``(euler, how)``: ``how`` maps ``"roll"``, ``"pitch"``, ``"yaw"`` to
      ``"logged"``, ``"from acc_world"`` or ``"taken as 0"``.

    Raises:
      LogError: the log has quaternions (use them), or roll or pitch is
        missing with no world-frame acceleration to take it from.
    """
    if log.quat is not None:
        raise LogError(f"{log.source}: the log has attitude quaternions; Euler angles are not estimated")
    n = log.num_samples
    how = {"yaw": "logged" if log.yaw is not None else "taken as 0"}
    yaw = np.unwrap(log.yaw) if log.yaw is not None else np.zeros(n)
    angles = {"roll": log.roll, "pitch": log.pitch}
    missing = [k for k, a in angles.items() if a is None]
    if missing and log.acc_world is None:
        raise LogError(
            f"{log.source}: no attitude: the log has no quaternion and no {' or '.join(missing)} angle, "
            f"and no world-frame acceleration (stateEstimate.ax/ay/az) to take "
            f"{'it' if len(missing) == 1 else 'them'} from"
        )
    if missing:
        f = log.acc_world + np.array([0.0, 0.0, gravity])
        c, s = np.cos(yaw), np.sin(yaw)
        nx, ny, nz = c * f[:, 0] + s * f[:, 1], -s * f[:, 0] + c * f[:, 1], f[:, 2]
        derived = {"roll": np.arctan2(-ny, np.hypot(nx, nz)), "pitch": np.arctan2(nx, nz)}
    for k in ("roll", "pitch"):
        how[k] = "logged" if angles[k] is not None else "from acc_world"
        if angles[k] is None:
            angles[k] = derived[k]
    return np.stack([angles["roll"], angles["pitch"], yaw], axis=-1), {k: how[k] for k in ("roll", "pitch", "yaw")}


def dead_reckoning(
    log: FlightLog,
    *,
    leak: float = 1.5,
    rest: float = 0.3,
    drag: Optional[Mapping[str, Any]] = None,
    drag_tau: float = 1.0,
) -> FlightLog:
    """``log`` with an attitude and a velocity estimated from its own gyro and accelerometer.

    For IMU-only logs (IMU and commands, no pose), whose windows would
    otherwise start level and at rest: the velocity makes a moment linear in
    the body velocity (``velocity_moment``: rotor drag, blade flapping)
    fittable and predictable, the attitude points gravity the right way.
    The log must start with the vehicle at rest, motors off, for ``rest``
    seconds: the gyro's bias and the initial roll and pitch (from the
    accelerometer's direction; yaw is taken as 0) come from there. Then the
    gyro is integrated into the attitude, and the world-frame acceleration
    ``R f − g ẑ`` (``g`` the at-rest reading's magnitude, so that the
    accelerometer's scale error cancels) into the velocity through a leaky integrator with time
    constant ``leak`` seconds: ``v̇ = a − v / leak``, a first-order
    high-pass of the integrated acceleration that keeps the drift of an IMU
    bounded and forgets the slow part of the motion (in hover, where the
    mean velocity is zero, little is lost). Both use only the past of each
    sample (causal), so an evaluation window's start state never sees its
    future. The results go into ``quat_estimate`` and ``vel_estimate``; no
    measured signal changes.

    ``drag`` (from :func:`imu_drag`: ``{"drag_per_mass": (kx, ky) 1/s,
    "accel_bias": (bx, by) m/s²}``) makes the horizontal velocity drag-aided
    instead of leaky: a rotor's drag is the only horizontal force on a
    quadrotor, so the accelerometer's body x/y reading is a measurement of
    the body velocity, ``v_b,xy = −(f_xy − b) / k``. The body-frame velocity
    is integrated from ``f − Rᵀ g ẑ − ω × v_b`` and pulled toward that
    reading with time constant ``drag_tau`` seconds (a complementary
    filter: the integration for fast motion, the drag reading for slow
    motion, which the leak forgets); the vertical velocity keeps the leak.

    Raises:
      LogError: no gyro or accelerometer, a log that already has velocity
        or pose, or no rest at the start.
    """
    if log.gyro is None or log.accel is None:
        raise LogError(f"{log.source}: dead reckoning needs a gyro and an accelerometer")
    if log.vel is not None or log.pos is not None:
        raise LogError(f"{log.source}: the log has measured {'velocity' if log.vel is not None else 'pose'}: use it")
    if not (math.isfinite(leak) and leak > 0):
        raise ValueError(f"leak = {leak!r} s: expected > 0")
    if not (math.isfinite(drag_tau) and drag_tau > 0):
        raise ValueError(f"drag_tau = {drag_tau!r} s: expected > 0")
    k_drag, b_drag = _drag_calibration(drag)
    t = np.asarray(log.time, float)
    n = _at_rest(log, t, rest)
    gyro = np.asarray(log.gyro, float)
    acc = np.asarray(log.accel, float)
    bias = gyro[:n].mean(axis=0)
    f0 = acc[:n].mean(axis=0)
    w = gyro - bias
    q = _attitude(t, n, w, f0)
    g = float(np.linalg.norm(f0))  # the at-rest reading is 1 g: its scale error cancels
    if k_drag is None:
        v = _leaky_velocity(t, n, q, acc, g, leak)
    else:
        v = _drag_aided_velocity(t, n, q, w, acc, g, k_drag, b_drag, drag_tau, leak)
    meta = {
        **log.meta,
        "dead_reckoning": {"leak_s": leak, "rest_s": float(t[n - 1] - t[0]), "gyro_bias": bias.tolist()},
    }
    if k_drag is not None:
        meta["dead_reckoning"].update(
            drag_per_mass=k_drag.tolist(), accel_bias=b_drag.tolist(), drag_tau_s=float(drag_tau)
        )
    return log.replace(quat_estimate=q, vel_estimate=v, meta=meta)


def _drag_calibration(drag: Optional[Mapping[str, Any]]) -> tuple:
    """``imu_drag``'s ``(drag_per_mass, accel_bias)`` as arrays, checked; (None, None) without one."""
    k_drag = b_drag = None
    if drag is not None:
        k_drag = np.asarray(drag.get("drag_per_mass", ()), float).reshape(-1)
        b_drag = np.asarray(drag.get("accel_bias", (0.0, 0.0)), float).reshape(-1)
        if k_drag.shape != (2,) or not (np.all(np.isfinite(k_drag)) and np.all(k_drag > 0)):
            raise ValueError(f"drag['drag_per_mass'] = {drag.get('drag_per_mass')!r}: expected two positive 1/s values")
        if b_drag.shape != (2,) or not np.all(np.isfinite(b_drag)):
            raise ValueError(f"drag['accel_bias'] = {drag.get('accel_bias')!r}: expected two finite m/s² values")
    return k_drag, b_drag


def _at_rest(log: FlightLog, t: np.ndarray, rest: float) -> int:
    """The number of samples at the log's start with the motors off, at least ``rest`` seconds of them."""
    cmd = np.asarray(log.commands, float)
    off = cmd.max(axis=1) <= 1e-3 * max(float(cmd.max()), 1e-12)
    n = int(np.argmin(off)) if not off.all() else off.size
    if n < 2 or t[n - 1] - t[0] < rest:
        raise LogError(
            f"{log.source}: dead reckoning needs the log to start with the vehicle at rest, motors off, for "
            f"{rest:g} s (the gyro bias and the initial attitude come from there); the commands are off for "
            f"{max(0.0, t[max(n, 1) - 1] - t[0]):.3g} s"
        )
    return n


def _attitude(t: np.ndarray, n: int, w: np.ndarray, f0: np.ndarray) -> np.ndarray:
    """(N, 4): level from the at-rest accelerometer reading ``f0`` (yaw 0) for the first ``n`` samples, then the
    bias-free gyro ``w`` integrated, an exact rotation per step at the trapezoidal rate."""
    roll, pitch = math.atan2(f0[1], f0[2]), math.atan2(-f0[0], math.hypot(f0[1], f0[2]))
    q = np.empty((t.size, 4))
    q[:n] = np.asarray(rot.euler_to_quat(np.array([roll, pitch, 0.0])), float)
    # Python floats step by step (numpy's per-call overhead on 3-vectors is most of the time otherwise).
    ts, ws = t.tolist(), w.tolist()
    qw, qx, qy, qz = q[n - 1].tolist()
    out = []
    for k in range(n, t.size):  # exact rotation per step at the trapezoidal rate
        quarter = 0.25 * (ts[k] - ts[k - 1])
        (w0, w1, w2), (v0, v1, v2) = ws[k - 1], ws[k]
        h0, h1, h2 = quarter * (w0 + v0), quarter * (w1 + v1), quarter * (w2 + v2)
        a = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
        s = math.sin(a) / a if a > 1e-12 else 1.0
        dw, dx, dy, dz = math.cos(a), s * h0, s * h1, s * h2
        qk = (
            qw * dw - qx * dx - qy * dy - qz * dz,
            qw * dx + qx * dw + qy * dz - qz * dy,
            qw * dy - qx * dz + qy * dw + qz * dx,
            qw * dz + qx * dy - qy * dx + qz * dw,
        )
        norm = math.sqrt(sum(c * c for c in qk))
        qw, qx, qy, qz = qk[0] / norm, qk[1] / norm, qk[2] / norm, qk[3] / norm
        out.append((qw, qx, qy, qz))
    if out:
        q[n:] = out
    return q


def _leaky_velocity(t: np.ndarray, n: int, q: np.ndarray, acc: np.ndarray, g: float, leak: float) -> np.ndarray:
    """(N, 3): the world-frame acceleration ``R f - g z`` through the leaky integrator ``v' = a - v / leak``."""
    a_world = np.array(rot.quat_rotate(q, acc), float)
    a_world[:, 2] -= g
    v = np.zeros((t.size, 3))
    ts, aw = t.tolist(), a_world.tolist()
    v0 = v1 = v2 = 0.0
    out = []
    for k in range(n, t.size):  # Python floats step by step, as in _attitude
        e = math.exp(-(ts[k] - ts[k - 1]) / leak)
        gain = leak * (1.0 - e) * 0.5
        (p0, p1, p2), (a0, a1, a2) = aw[k - 1], aw[k]
        v0, v1, v2 = e * v0 + gain * (p0 + a0), e * v1 + gain * (p1 + a1), e * v2 + gain * (p2 + a2)
        out.append((v0, v1, v2))
    if out:
        v[n:] = out
    return v


def _drag_aided_velocity(t, n, q, w, acc, g, k, b, tau, leak) -> np.ndarray:
    """World-frame velocity of :func:`dead_reckoning` with ``drag``: the body velocity integrated, its x/y pulled
    toward the accelerometer's drag reading ``-(f_xy - b) / k`` with time constant ``tau``, its z leaky."""
    up_b = np.array(rot.quat_rotate(rot.quat_conj(q), np.broadcast_to([0.0, 0.0, 1.0], (t.size, 3))), float)
    reading = (-(acc[:, :2] - b) / k).tolist()
    base = (acc - g * up_b).tolist()  # the body-frame acceleration but the ω × v_b term
    ts, ws = t.tolist(), w.tolist()
    vb = np.zeros((t.size, 3))
    u0 = u1 = u2 = 0.0
    out = []
    for i in range(n, t.size):  # Python floats step by step (numpy's per-call overhead is most of the time)
        d = ts[i] - ts[i - 1]
        (w0, w1, w2), (f0, f1, f2), (r0, r1) = ws[i], base[i], reading[i]
        # u + d (f - g Rᵀz - ω × u), then x/y pulled toward the drag reading and z leaky
        n0 = u0 + d * (f0 - (w1 * u2 - w2 * u1))
        n1 = u1 + d * (f1 - (w2 * u0 - w0 * u2))
        n2 = u2 + d * (f2 - (w0 * u1 - w1 * u0))
        pull = 1.0 - math.exp(-d / tau)
        u0, u1, u2 = n0 + pull * (r0 - n0), n1 + pull * (r1 - n1), n2 * math.exp(-d / leak)
        out.append((u0, u1, u2))
    if out:
        vb[n:] = out
    return np.array(rot.quat_rotate(q, vb), float)


def imu_drag(
    log: FlightLog,
    *,
    time_ranges: Optional[Sequence[tuple[float, float]]] = None,
    band: tuple[float, float] = (0.2, 2.0),
    margin: float = 1.0,
    min_r2: float = 0.3,
) -> dict:
    """Rotor drag per unit mass along body x and y, and the accelerometer's x/y offset, from an IMU-only log.

    The log must come from :func:`dead_reckoning` (without ``drag``). On a
    quadrotor the accelerometer's body x/y reading is the rotor drag over the
    mass, ``f_xy = −k v_b,xy + b`` (``b``: the accelerometer's tilt against
    the thrust axis, a property of the vehicle). ``k`` is the regression
    slope of that reading on the dead-reckoned body velocity, both
    band-passed to ``band`` Hz (where dead reckoning is accurate; a
    zero-phase Butterworth filter, on a uniform grid), over the flying
    samples (a command on) but the first ``margin`` seconds after take-off
    and the last before landing, inside ``time_ranges`` (log time, s) if given; ``b`` is the mean
    reading there (a flight's mean horizontal velocity is about zero).

    Returns ``{"drag_per_mass": [kx, ky] (1/s), "accel_bias": [bx, by]
    (m/s²), "r2": [.., ..] (of the band-passed fit), "samples": N,
    "source": file}``: the input of ``dead_reckoning(log, drag=...)``.

    Raises:
      LogError: a log that is not dead-reckoned, too little flight, or a
        reading the velocity does not explain (``r2`` below ``min_r2`` or a
        slope ≤ 0 on an axis: no drag to calibrate on; fly horizontal moves).
    """
    from scipy.signal import butter, filtfilt

    if log.quat_estimate is None or log.vel_estimate is None or log.accel is None:
        raise LogError(f"{log.source}: imu_drag needs a dead-reckoned log with an accelerometer (dead_reckoning)")
    if log.meta.get("dead_reckoning", {}).get("drag_per_mass") is not None:
        raise LogError(f"{log.source}: imu_drag needs a log dead-reckoned without drag (its velocity is drag-aided)")
    t = np.asarray(log.time, float)
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int((t[-1] - t[0]) / dt))
    cmd = np.asarray(log.commands, float)
    on = cmd.max(axis=1) > 1e-3 * max(float(cmd.max()), 1e-12)
    on_grid = np.interp(grid, t, on.astype(float)) > 0.999
    # margin seconds after the first take-off and before the last landing (the ground is near)
    keep = on_grid.copy()
    m = int(round(margin / dt))
    if keep.any():
        first, last = np.flatnonzero(keep)[[0, -1]]
        keep[first : first + m] = keep[max(0, last - m + 1) : last + 1] = False
    if time_ranges:
        keep &= np.any([(grid >= a) & (grid <= b) for a, b in time_ranges], axis=0)
    lo, hi = band
    if not (0 < lo < hi < 0.5 / dt):
        raise ValueError(f"band = {band!r} Hz: expected 0 < low < high < {0.5 / dt:.3g} (half the sample rate)")
    if keep.sum() * dt < 4.0 / lo:
        raise LogError(
            f"{log.source}: {keep.sum() * dt:.3g} s of flight, too short to calibrate drag in {lo:g}-{hi:g} Hz "
            f"(needs {4.0 / lo:g} s)"
        )
    f = np.stack([np.interp(grid, t, log.accel[:, i]) for i in range(2)], axis=-1)
    qg = interp_quat(grid, t, log.quat_estimate)
    vw = np.stack([np.interp(grid, t, log.vel_estimate[:, i]) for i in range(3)], axis=-1)
    vb = np.array(rot.quat_rotate(rot.quat_conj(qg), vw), float)[:, :2]
    bb, ab = butter(2, [2 * lo * dt, 2 * hi * dt], btype="band")
    fb, vbb = filtfilt(bb, ab, f, axis=0)[keep], filtfilt(bb, ab, vb, axis=0)[keep]
    k = -np.sum(fb * vbb, axis=0) / np.sum(vbb * vbb, axis=0)
    r2 = 1.0 - np.var(fb + k * vbb, axis=0) / np.var(fb, axis=0)
    for i, axis in enumerate("xy"):
        if not (np.isfinite(k[i]) and k[i] > 0 and r2[i] >= min_r2):
            raise LogError(
                f"{log.source}: the accelerometer's body-{axis} reading does not follow the dead-reckoned velocity "
                f"as rotor drag would (slope {-k[i]:.3g} 1/s, R² {r2[i]:.2f} in {lo:g}-{hi:g} Hz; expected a "
                f"negative slope and R² >= {min_r2:g}): nothing to calibrate on; fly horizontal moves (translations "
                f"of a metre or more, a few seconds each)"
            )
    b = np.mean(f[keep], axis=0)  # a flight's mean horizontal velocity is about zero
    return {
        "drag_per_mass": k.tolist(),
        "accel_bias": b.tolist(),
        "r2": r2.tolist(),
        "samples": int(keep.sum()),
        "source": str(log.source),
    }
