"""The flights a closed loop is fitted to and predicts: the controller signals of each flying stretch, its
windows, and the rigid body closed with the fitted controller over them."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params, hover_command
from quadjax.sysid.closed_loop.mellinger import attitude_setpoint_from_mellinger
from quadjax.sysid.closed_loop.pid import AXES, AttitudePID, clipped_integral, rate_terms
from quadjax.sysid.closed_loop.position import attitude_setpoint_from_position, can_rebuild_setpoint
from quadjax.sysid.equation_error import rotor_torque, runs_of, segments
from quadjax.sysid.logs import FlightLog, LogError, ranges_of

__all__ = [
    "ACTUATION_DELAY",
    "CLOSED_LOOP_SIGNALS",
    "FIRMWARE",
    "TRIM_WINDOW",
    "as_list",
    "carries_closed_loop",
    "check_delay",
    "check_firmware",
    "flying_stretches",
    "flying_threshold",
    "grid_step",
    "in_time_ranges",
    "loop_model",
    "missing_for_closed_loop",
    "moving_setpoint",
    "setup_windows",
    "simulate",
    "windows_of",
    "with_setpoint",
]

#: The log signals a closed-loop prediction needs.
CLOSED_LOOP_SIGNALS = ("gyro", "att_setpoint", "att_onboard")
#: The firmware's attitude controllers the closed loop models: its cascaded PID (``controller_pid``, the default)
#: and Mellinger's (``controller_mellinger``, :mod:`~quadjax.sysid.closed_loop.mellinger`).
FIRMWARE = ("pid", "mellinger")
#: Seconds of a flight's own commands before each window whose mean torque is the plant's balance where the
#: controller has no integral to hold it (the Mellinger controller's).
TRIM_WINDOW = 0.5
#: Seconds between the controller's torque and the body's (the motors' response): the plant feels the torque the
#: controller computed this long before. Measured on NanoBench's nine PID flights (``docs/nanobench.md``): the
#: body's angular acceleration over 20 ms follows the fitted controller's torque one 10-ms sample earlier better
#: than the torque at the start on 17 of the 18 roll and pitch axes (13 best at 10 ms, 4 at 20 ms), and with it in
#: the loop the nine flights' closed-loop inertia scatters ±11 % (Ixx) and ±9 % (Iyy) instead of ±14 % and ±13 %,
#: while the held-out flights are predicted within 0.2 % of the error without it. Before each window's start the
#: plant's torque is the fitted controller's on the logged states, linear between the log's samples.
ACTUATION_DELAY = 0.01


def carries_closed_loop(log: FlightLog) -> bool:
    """Whether ``log`` has every signal of :data:`CLOSED_LOOP_SIGNALS`, the attitude set-point logged or
    rebuilt from the position set-point (:mod:`quadjax.sysid.closed_loop.position`)."""
    return all(
        getattr(log, f) is not None or (f == "att_setpoint" and can_rebuild_setpoint(log)) for f in CLOSED_LOOP_SIGNALS
    )


#: What each signal the closed loop needs is called in the Crazyflie firmware's log (the variables to add to a
#: logging configuration).
FIRMWARE_NAMES = {
    "gyro": "gyro.x, .y, .z",
    "att_onboard": "stateEstimate.roll, .pitch, .yaw",
    "att_setpoint": "controller.roll, .pitch, .yaw",
    "pos_setpoint": "ctrltarget.x, .y, .z",
    "pos_onboard": "stateEstimate.x, .y, .z",
    "vel_onboard": "stateEstimate.vx, .vy, .vz",
}


def missing_for_closed_loop(log: FlightLog) -> list[str]:
    """What ``log`` lacks for :func:`carries_closed_loop`, each as the firmware variables to log (empty where it
    has everything): the body rates, the on-board attitude, and the attitude set-point or what rebuilds it."""
    missing = [
        f"{FIRMWARE_NAMES[f]} ({what})"
        for f, what in (("gyro", "the body rates"), ("att_onboard", "the on-board attitude"))
        if getattr(log, f) is None
    ]
    if log.att_setpoint is None and not can_rebuild_setpoint(log):
        rebuild = [FIRMWARE_NAMES[f] for f in ("pos_setpoint", "pos_onboard", "vel_onboard") if getattr(log, f) is None]
        missing.append(
            f"{FIRMWARE_NAMES['att_setpoint']} (the PID's attitude set-point) or, to rebuild it, {' and '.join(rebuild)}"
        )
    return missing


def moving_setpoint(log: FlightLog) -> bool:
    """Whether ``log`` carries a logged attitude set-point that moves (one constant over the whole log is the PID's
    stream left at zero while another controller flew)."""
    return log.att_setpoint is not None and bool(np.any(np.ptp(np.asarray(log.att_setpoint)[:, :2], axis=0) > 0))


def check_firmware(firmware: str) -> str:
    if firmware not in FIRMWARE:
        raise ValueError(f"firmware = {firmware!r}: expected one of {FIRMWARE}")
    return firmware


def with_setpoint(log: FlightLog, firmware: str = "pid") -> FlightLog:
    """``log`` with the attitude set-point ``firmware``'s controller followed: for ``"pid"``, ``log`` itself where
    it has the set-point or cannot rebuild it, otherwise rebuilt from the position set-point
    (:func:`~quadjax.sysid.closed_loop.position.attitude_setpoint_from_position`); for ``"mellinger"``, rebuilt by
    :func:`~quadjax.sysid.closed_loop.mellinger.attitude_setpoint_from_mellinger` (a logged ``controller.*`` stream
    is the PID's; a log already rebuilt so is returned as it is)."""
    if check_firmware(firmware) == "mellinger":
        done = log.meta.get("att_setpoint_rebuilt", {}).get("controller") == "mellinger"
        return log if done else attitude_setpoint_from_mellinger(log)
    if log.att_setpoint is not None or not can_rebuild_setpoint(log):
        return log
    return attitude_setpoint_from_position(log)


def in_time_ranges(
    logs: Sequence[FlightLog],
    time_ranges: Optional[Sequence[tuple]],
    *,
    per_log: bool = False,
    firmware: Optional[Sequence[str]] = None,
) -> list:
    """The parts of ``logs`` inside ``time_ranges`` (``(lo, hi)`` or ``(log index, lo, hi)``, as identify's
    and evaluate's ``--time``), one log per range; every log whole where a log has no range. With ``per_log``,
    a list of parts for each log. Each log carries the set-point of its ``firmware`` (one name per log; ``"pid"``
    where not given, :func:`with_setpoint`)."""
    out = []
    for i, log in enumerate(logs):
        # On the whole flight: the position loop's integrators start at take-off.
        log = with_setpoint(log, firmware[i] if firmware is not None else "pid")
        spans = ranges_of(time_ranges, i) if time_ranges else None
        out.append([log.slice_time(lo, hi) for lo, hi in spans] if spans else [log])
    return out if per_log else [part for parts in out for part in parts]


def as_list(logs, who: str) -> list:
    logs = [with_setpoint(log) for log in ([logs] if isinstance(logs, FlightLog) else list(logs))]  # "pid"
    if not logs:
        raise ValueError(f"{who}: no log given")
    for log in logs:
        missing = [f for f in CLOSED_LOOP_SIGNALS if getattr(log, f) is None]
        if missing:
            raise LogError(
                f"{log.source}: missing {', '.join(missing)} for a closed-loop prediction: it needs the gyro, the "
                "attitude controller's set-point (controller.roll/pitch/yaw, or the position set-point ctrltarget.x/y/z "
                "with the on-board stateEstimate.x/y/z and .vx/vy/vz to rebuild it) and the on-board attitude it acts "
                "on (stateEstimate.roll/pitch/yaw)"
                + (f"; {log.meta['not_recorded']}" if log.meta.get("not_recorded") else "")
            )
    return logs


def setup_windows(logs, params, controller, horizon, stride, model, min_command, rate, who, stretches=None) -> tuple:
    """The windows of ``logs`` on the controller's grid: ``(windows, gains, step, horizon in samples, controller
    updates per sample)``; ``stretches`` (a list per log), where the caller has them on that grid already."""
    missing = [k for k in ("roll", "pitch", "trim", "pid", "dt", "settle") if k not in controller]
    if missing:
        raise ValueError(f"{who}: the controller lacks {missing}: pass what fit_controller returns")
    logs = as_list(logs, who)
    model = loop_model(model)
    gains = AttitudePID(**controller["pid"])
    step = float(controller["dt"])
    H = int(round(horizon / step))
    if H < 1:
        raise ValueError(f"{who}: horizon = {horizon!r} s is shorter than one sample of {step:g} s")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"{who}: rate = {rate!r} Hz: expected the controller's update rate, > 0")
    substeps = max(1, int(round(rate * step)))
    thr = flying_threshold(params, model, min_command)
    keep = int(round(float(controller["settle"]) / step))
    if stretches is None:
        stretches = [flying_stretches(log, model, params, step, thr, gains) for log in logs]
    delay = check_delay(controller.get("delay", 0.0), step, substeps, who)
    torques = [[controller_torque(p, controller, gains) for p in per_log] for per_log in stretches] if delay else None
    depth = int(math.ceil(delay / step - 1e-9))
    win = windows_of(logs, stretches, thr, step, H, keep, stride or max(1, H // 4), who, torques, depth)
    return win, gains, step, H, substeps


def check_delay(delay, step: Optional[float], substeps: int, who: str) -> float:
    """``delay`` (s): finite and not negative, and with ``step`` a whole number of the controller's updates
    (``step / substeps``) to 1 % of one, or a clear error."""
    if not (isinstance(delay, (int, float)) and math.isfinite(delay) and delay >= 0):
        raise ValueError(f"{who}: delay = {delay!r} s: expected the actuation delay, >= 0")
    if step is None:
        return float(delay)
    h = step / substeps
    if abs(delay / h - round(delay / h)) > 0.01:  # (a log's median sample interval is not exactly 10 ms)
        raise ValueError(
            f"{who}: delay = {delay!r} s is not a whole number of the controller's {h:g}-s updates (rate {1 / h:g} Hz)"
        )
    return float(delay)


def controller_torque(part: dict, controller: dict, gains: AttitudePID) -> np.ndarray:
    """The fitted controller's roll and pitch torque (N m, (n, 2)) on a stretch's logged states."""
    return np.stack(
        [rate_terms(part, ax, gains) @ np.asarray(controller[a]["gain"]) + controller[a]["constant"] for ax, a in
         enumerate(AXES)],
        axis=-1,
    )  # fmt: skip


def loop_model(model: Optional[Model]) -> Model:
    return (Model() if model is None else model).replace(motor_lag=False)


def grid_step(logs: list, dt: Optional[float]) -> float:
    if dt is None:
        dt = logs[0].sample_interval
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} s: expected a positive sample interval")
    return dt


def flying_threshold(params: Params, model: Model, min_command: Optional[float]) -> float:
    hover = float(np.max(np.asarray(hover_command(params, model.layout.num_rotors))))
    return 0.25 * hover if min_command is None else float(min_command)


def flying_stretches(log: FlightLog, model: Model, params: Params, step: float, thr: float, gains: AttitudePID) -> list:
    """Each flying stretch of ``log`` on the grid: the commands' roll/pitch torque, body rates, set-point and
    on-board attitude (rad), and the controller's states rebuilt from the stretch's start (deg, deg/s)."""
    out = []
    excluded = log.meta.get("att_setpoint_rebuilt", {}).get("excluded", [])
    for _, lg, st, grid, cmds, w, rotor in segments([log], model, params, step, 0.0, None, False):
        tau = rotor_torque(model, params, rotor, w, st)[:, :2]
        sp = np.stack([np.interp(grid, lg.time, lg.att_setpoint[:, i]) for i in range(2)], axis=-1)
        att = np.stack([np.interp(grid, lg.time, lg.att_onboard[:, i]) for i in range(2)], axis=-1)
        flying = cmds.min(axis=1) >= thr
        for lo, hi in excluded:  # where a rebuilt set-point is not the one the controller followed
            flying &= (grid < lo) | (grid >= hi)
        for a, b in runs_of(flying):
            if b - a < 3:
                continue
            e_att = np.degrees(sp[a:b] - att[a:b])
            i_att = clipped_integral(e_att, st, gains.attitude_ilimit)
            e_rate = gains.attitude_kp * e_att + gains.attitude_ki * i_att - np.degrees(w[a:b, :2])
            i_rate = clipped_integral(e_rate, st, gains.rate_ilimit)
            d_rate = np.diff(e_rate, axis=0, prepend=e_rate[:1]) / st
            out.append(
                dict(
                    tau=tau[a:b],
                    w=w[a:b],
                    sp=sp[a:b],
                    att=att[a:b],
                    i_att=i_att,
                    e_rate=e_rate,
                    i_rate=i_rate,
                    d_rate=d_rate,
                    time=grid[a:b],
                )  # fmt: skip
            )
    return out


def windows_of(logs, stretches, thr, step, H, keep, stride, who, torques=None, depth=0) -> dict:
    """Every window of the logs' flying stretches (a list per log): the state at its start, the set-point from its
    start to its end, the rates over it, and the commands' mean torque over the :data:`TRIM_WINDOW` before it;
    with ``torques`` (the controller's torque on each stretch, as ``stretches``), ``"history"``: the torque at the
    start and the ``depth`` samples before it, newest first (the stretch's first sample before its start)."""
    names = ("w", "att", "i_att", "i_rate", "e_rate", "sp", "target", "t0", "log", "recent_torque", "history")
    win: dict = {k: [] for k in names}
    recent = max(1, int(round(TRIM_WINDOW / step)))
    for li, per_log in enumerate(stretches):
        for si, p in enumerate(per_log):
            for t in range(keep, len(p["w"]) - H, stride):
                if torques is not None:
                    win["history"].append(torques[li][si][np.maximum(t - np.arange(depth + 1), 0)])
                win["recent_torque"].append(p["tau"][max(0, t + 1 - recent) : t + 1].mean(axis=0))
                win["t0"].append(p["time"][t])
                win["log"].append(li)
                win["w"].append(p["w"][t])
                win["att"].append(p["att"][t])
                win["i_att"].append(p["i_att"][t])
                win["i_rate"].append(p["i_rate"][t])
                win["e_rate"].append(p["e_rate"][t])
                win["sp"].append(p["sp"][t : t + H + 1])
                win["target"].append(p["w"][t + 1 : t + H + 1])
    if not win["w"]:
        raise ValueError(
            f"{who}: no window in {', '.join(log.source for log in logs)} (flying stretches with "
            f"commands above {thr:.4g} of at least settle + horizon = {(keep + H) * step:g} s)"
        )
    return {k: np.asarray(v) for k, v in win.items()}


def simulate(win, fit, gains: AttitudePID, inertia, step, H, substeps, hold) -> np.ndarray:
    """Roll and pitch rates over each window: the rigid body closed with the fitted controller (n, H, 2).

    ``inertia`` (2,) (Ixx, Iyy), or (B, 2) for B loops at once, (B, n, H, 2): each loop is the same arithmetic
    on its own rows, so every one equals its own call (a search over the inertia pays numpy's per-operation cost
    once per step rather than once per value). The body feels the controller's torque of ``fit["delay"]``
    seconds before (:data:`ACTUATION_DELAY`); before the window's start, ``win["history"]``'s, linear between the
    log's samples.
    """
    inertia = np.asarray(inertia, float)
    lead = inertia.shape[:-1]
    inertia = inertia[..., None, :]  # against the windows' axis
    h = step / substeps
    gain = np.array([fit[a]["gain"] for a in AXES])  # (2, 3)
    const = np.array([fit[a]["constant"] for a in AXES])
    # The PID's integrators hold whatever balance the plant needs, so the training flights' balance stands for it
    # (their constant, the integrators' hold, is that balance). The Mellinger controller holds it with an attitude
    # error instead, which the flight's own set-point carries: the plant's balance is then the flight's, the mean
    # torque of its commands just before the window.
    trim = win["recent_torque"] if fit.get("firmware", "pid") == "mellinger" else np.asarray(fit["trim"])
    w, att, i_att, i_rate, e_prev = (
        np.broadcast_to(win[k][:, :2], lead + (len(win["w"]), 2)).copy()
        for k in ("w", "att", "i_att", "i_rate", "e_rate")
    )
    sp_all = win["sp"]
    late = int(round(float(fit.get("delay", 0.0)) / h))  # controller updates between its torque and the body's
    sent = []  # the controller's torque at each update, oldest first
    out = np.empty(lead + (len(win["w"]), H, 2))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(H):
            for j in range(substeps):
                if hold:
                    sp = sp_all[:, 0]
                else:
                    f = (j + 1) / substeps
                    sp = sp_all[:, k] + f * (sp_all[:, k + 1] - sp_all[:, k])
                e_att = np.degrees(sp - att)
                i_att = np.clip(i_att + e_att * h, -gains.attitude_ilimit, gains.attitude_ilimit)
                e_rate = gains.attitude_kp * e_att + gains.attitude_ki * i_att - np.degrees(w)
                i_rate = np.clip(i_rate + e_rate * h, -gains.rate_ilimit, gains.rate_ilimit)
                d_rate = (e_rate - e_prev) / h
                e_prev = e_rate
                tau = (
                    gain[:, 0] * gains.rate_kp * e_rate
                    + gain[:, 1] * gains.rate_ki * i_rate
                    + gain[:, 2] * gains.rate_kd * d_rate
                    + const
                )
                if late:
                    sent.append(tau)
                    i = k * substeps + j - late  # the update whose torque the body feels now
                    if i < 0:  # before the start: the logged states' torque, linear between the log's samples
                        back, frac = divmod(-i, substeps)
                        tau = win["history"][:, back]
                        if frac:
                            tau = tau + frac / substeps * (win["history"][:, back + 1] - tau)
                    else:
                        tau = sent[i]
                acc = (tau - trim) / inertia  # held over the step, as the firmware's output is
                att = att + w * h + 0.5 * acc * h * h
                w = w + acc * h
            out[..., k, :] = w
    return out
