"""Data: flight logs resampled and cut into batched windows, each starting from the measured state, with
the samples the model supports (airborne, rotor speeds plausible).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import dynamics
from quadjax.params import (
    RAD_S_PER_UNIT,
    Params,
    hover_command,
)
from quadjax.sysid.identification.parameters import ANGLES
from quadjax.sysid.identification.starts import starts_from_angles, state_at
from quadjax.sysid.logs import FlightLog, LogError, euler_estimate, interp_quat, ranges_of

__all__ = [
    "CONTACT_FACTOR",
    "SUPPORT_FACTOR",
    "Windows",
    "check_distinct",
    "contact_threshold",
    "make_windows",
    "supported",
    "validation_mask",
    "windows_to_jax",
]

Array = jax.Array


@dataclasses.dataclass
class Windows:
    """Batched multiple-shooting windows (numpy, W windows of L steps after P pre-roll steps).

    Attributes:
      commands: (W, P + L, n) commands in the parameters' unit; step k holds ``commands[:, k]``.
      start: dict of initial values at the window start: ``pos``, ``vel`` (3,),
        ``quat`` (4,), ``omega`` (3,), optionally ``rotor`` (n,) -- each (W, ...).
      targets: dict signal -> (W, L, c) measurements at the L samples after the start.
      log_index: (W,) which log each window came from; t0: (W,) start time (s, log time).
      lead_start: with ``lead`` A > 0 steps (:func:`make_windows`), the measured
        state A steps before the start (same keys as ``start``); ``commands``
        is then (W, P + A + L, n), the A lead steps between pre-roll and window.
    """

    commands: np.ndarray
    start: dict
    targets: dict
    log_index: np.ndarray
    t0: np.ndarray
    lead_start: Optional[dict] = None

    def take(self, idx: np.ndarray) -> "Windows":
        return Windows(
            self.commands[idx],
            {k: v[idx] for k, v in self.start.items()},
            {k: v[idx] for k, v in self.targets.items()},
            self.log_index[idx],
            self.t0[idx],
            None if self.lead_start is None else {k: v[idx] for k, v in self.lead_start.items()},
        )

    @property
    def num(self) -> int:
        return int(self.commands.shape[0])


#: A measured specific force above this many times what all rotors give at the log's highest command is a contact.
CONTACT_FACTOR = 2.0

#: A measured specific force (about 1 g or more) above this many times the rotors' thrust over the mass, relative to
#: the same ratio's median in flight, shows a support carrying part of the weight: the ground before take-off.
SUPPORT_FACTOR = 1.3


def supported(
    params: Params, commands: np.ndarray, accel: np.ndarray, dt: float, flying: np.ndarray, lag: bool = True
) -> np.ndarray:
    """Samples where something carries part of the vehicle's weight (the ground while the rotors spin up).

    In free flight the accelerometer reads the rotors' thrust over the mass
    (plus drag); resting on the ground with the rotors below hover it reads
    1 g regardless. A sample is supported where the measured specific force
    (its norm, averaged over 0.05 s) is at least 0.8 g and more than
    :data:`SUPPORT_FACTOR` times the thrust of ``params`` at the rotor speeds
    its motor model gives (a first-order lag, ``tau_up`` / ``tau_down``; ``lag=False``
    for measured rotor speeds), relative to
    the median of that ratio over the ``flying`` samples (so that an error
    in the thrust coefficient cancels), for 0.1 s or longer (a rest lasts;
    shorter stretches are transients of the motor model, such as a cut).
    """
    u = np.asarray(commands, float)
    if lag and len(u):  # the motor model's first-order lag, tau_up spinning up and tau_down spinning down
        a_up, a_down = (math.exp(-dt / max(float(t), 1e-9)) for t in (params.tau_up, params.tau_down))
        lagged = []
        for column in u.T.tolist():  # plain floats: a scalar recursion per rotor
            r, out = column[0], []
            for c in column:
                a = a_up if c >= r else a_down
                r = a * r + (1.0 - a) * c
                out.append(r)
            lagged.append(out)
        u = np.asarray(lagged).T
    on_host = jax.tree.map(np.asarray, params)  # the thrust law in numpy: no eager JAX op per log length
    thrust = np.sum(np.maximum(dynamics.rotor_forces(on_host, u), 0.0), axis=1)
    weight = float(params.mass * params.gravity)
    h = max(1, int(round(0.05 / dt)))
    f = np.convolve(np.linalg.norm(accel, axis=-1), np.ones(h) / h, mode="same")
    ratio = f / np.maximum(thrust / float(params.mass), 1e-3 * float(params.gravity))
    ref = float(np.median(ratio[flying])) if np.any(flying) else 1.0
    on = (f * float(params.mass) >= 0.8 * weight) & (ratio > SUPPORT_FACTOR * ref)
    # a rest lasts: stretches shorter than 0.1 s are a transient of the motor model (a motor cut), not a support
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if (b - a) * dt < 0.1:
            on[a:b] = False
    return on


def contact_threshold(params: Params, commands: np.ndarray, num_rotors: int) -> float:
    """Specific force (m/s²) above which a measurement shows a contact force: :data:`CONTACT_FACTOR` times the
    thrust of all rotors at the highest of ``commands`` over the mass (margin for vibration and drag)."""
    top = float(np.max(commands)) if np.size(commands) else 0.0
    thrust = float(dynamics.rotor_forces(params, jnp.asarray(top, params.mass.dtype)))
    return CONTACT_FACTOR * max(num_rotors * thrust, float(params.mass * params.gravity)) / float(params.mass)


def make_windows(
    logs: Sequence[FlightLog],
    params: Params,
    *,
    dt: float,
    window: float,
    preroll: float,
    signals: Sequence[str],
    use_rotor_speed: bool,
    time_ranges: Optional[Sequence[tuple[float, float]]] = None,
    min_command: Optional[float] = None,
    smooth: float = 0.01,
    valid: Optional[Sequence[np.ndarray]] = None,
    lead: float = 0.0,
    max_specific_force: Optional[float] = None,
) -> tuple[Windows, list[dict]]:
    """Resample every log onto a ``dt`` grid and cut it into windows (see the module docstring).

    Windows whose mean command (over rotors and the window with its pre-roll)
    is below ``min_command`` are dropped: the vehicle is on the ground or
    landing there, where contact forces the model does not have act on it.
    The default is a quarter of the hover command of ``params``. Windows
    where the measured specific force exceeds ``max_specific_force`` (m/s²)
    are dropped too: no rotor thrust gives that, a contact force (an impact
    with the ground, a wall, a net) acted. The default is
    :data:`CONTACT_FACTOR` times the specific force of all rotors at the
    highest command in the log (``contact_threshold``), and so are windows
    touching a sample where a support carries part of the weight (the
    ground while the rotors spin up for take-off: :func:`supported`).
    ``valid``: per log,
    an (N,) or (N, n) mask of usable samples (e.g. rotor speeds that are not
    outliers); windows touching an unusable one are dropped. ``lead`` (s):
    every window also carries the measured state that long before its start
    (``Windows.lead_start``) and the commands in between; the first window of
    a range starts that much later.
    """
    num_steps = int(round(window / dt))
    pre = int(round(preroll / dt)) if not use_rotor_speed else 0
    lead_steps = int(round(lead / dt))
    if lead_steps < 0:
        raise ValueError(f"lead = {lead!r} s: expected >= 0")
    if num_steps < 2:
        raise ValueError(f"window = {window} s is shorter than two steps of dt = {dt} s")
    if min_command is None:
        min_command = 0.25 * float(np.max(np.asarray(hover_command(params, logs[0].num_rotors))))
    h_fast = max(1, int(round(smooth / dt)))
    h_pos = max(2, int(round(2.0 * smooth / dt)))
    rows: dict[str, list] = {"commands": [], "log_index": [], "t0": []}
    start: dict[str, list] = {k: [] for k in ("pos", "vel", "quat", "omega")}
    if use_rotor_speed:
        start["rotor"] = []
    lead_start: dict[str, list] = {k: [] for k in start}
    targets: dict[str, list] = {s: [] for s in signals}
    info = []
    outside: list[str] = []
    short: list[str] = []
    for li, log in enumerate(logs):
        ranges = ranges_of(time_ranges, li) or [(log.time[0], log.time[-1])]
        kept = dropped = dropped_invalid = dropped_contact = 0
        bad = None if valid is None else ~np.asarray(valid[li], bool).reshape(log.num_samples, -1).all(axis=1)
        euler, h_angle = None, None
        if starts_from_angles(log):
            euler, how = euler_estimate(log)
            # an angle taken from the (noisy) acceleration direction is smoothed over 0.05 s or more
            h_angle = np.array([h_fast if how[k] == "logged" else max(h_pos, int(round(0.05 / dt))) for k in ANGLES])
        for lo0, hi0 in ranges:
            span = _usable(log, lo0, hi0, (num_steps + pre + lead_steps + 1) * dt, window, (pre + lead_steps) * dt)
            if isinstance(span, str):
                (outside if "outside" in span else short).append(span)
                continue
            lo, hi = span
            grid = lo + dt * np.arange(int(math.floor((hi - lo) / dt)) + 1)
            held = np.clip(np.searchsorted(log.time, grid, side="right") - 1, 0, log.num_samples - 1)
            cmds, meas = _resampled(log, grid, held, params, signals, euler, use_rotor_speed)
            contact = _contact(meas, cmds, params, dt, min_command, max_specific_force, log.num_rotors, use_rotor_speed)

            n = _cut_range(
                (rows, start, lead_start, targets),
                li,
                grid,
                held,
                cmds,
                meas,
                contact,
                bad,
                (num_steps, pre, lead_steps),
                min_command,
                (h_angle, h_fast, h_pos),
                use_rotor_speed,
            )
            kept, dropped, dropped_invalid, dropped_contact = (
                a + b for a, b in zip((kept, dropped, dropped_invalid, dropped_contact), n)
            )
        info.append(_log_info(log, kept, dropped, dropped_contact, dropped_invalid if valid is not None else None))
    if not rows["commands"]:
        _no_window(logs, info, outside + short, window, preroll, min_command, params.command_unit)
    w = Windows(
        commands=np.asarray(rows["commands"]),
        start={k: np.asarray(v) for k, v in start.items()},
        targets={k: np.asarray(v) for k, v in targets.items()},
        log_index=np.asarray(rows["log_index"]),
        t0=np.asarray(rows["t0"]),
        lead_start={k: np.asarray(v) for k, v in lead_start.items()} if lead_steps else None,
    )
    return w, info


def _usable(log: FlightLog, lo0: float, hi0: float, need: float, window: float, preroll: float):
    """``(lo, hi)``: the part of ``[lo0, hi0]`` inside the log, or why none is usable (a sentence naming
    "outside" when the range misses the log, else one saying it is shorter than ``need`` seconds)."""
    lo, hi = max(lo0, log.time[0]), min(hi0, log.time[-1])
    if hi <= lo:
        return (
            f"{log.source}: time range [{lo0:g}, {hi0:g}] s is outside the log, which covers "
            f"[{log.time[0]:.3f}, {log.time[-1]:.3f}] s"
        )
    if hi - lo < need:
        return (
            f"{log.source}: [{lo:.3f}, {hi:.3f}] s is {hi - lo:.3g} s, shorter than one window "
            f"of {window:g} s plus the {preroll:g} s pre-roll"
        )
    return lo, hi


def _log_info(log: FlightLog, kept: int, dropped: int, contact: int, invalid: Optional[int]) -> dict:
    """A log's entry of ``make_windows``' info: its file, length, signals and window counts."""
    return {
        "file": log.source,
        "duration_s": round(log.duration, 6),
        "samples": log.num_samples,
        "signals": log.signals,
        "command_unit": log.command_unit,
        "windows": kept,
        "windows_dropped_on_ground": dropped,
        "windows_dropped_contact": contact,
        **({"windows_dropped_invalid": invalid} if invalid is not None else {}),
    }


def _cut_range(acc, li, grid, held, cmds, meas, contact, bad, steps, min_command, smoothing, use_rotor_speed) -> tuple:
    """Cut one resampled time range of log ``li`` into windows, appending each kept one's commands, start
    state (and lead state), and targets to the accumulators ``acc = (rows, start, lead_start, targets)``.

    Returns the counts ``(kept, dropped on the ground, dropped invalid, dropped for a contact)``.
    """
    rows, start, lead_start, targets = acc
    num_steps, pre, lead_steps = steps
    h_angle, h_fast, h_pos = smoothing
    rotor = cmds if use_rotor_speed else None
    kept = dropped = dropped_invalid = dropped_contact = 0
    for k0 in range(pre + lead_steps, len(grid) - num_steps, num_steps):
        first = k0 - pre - lead_steps
        c = cmds[first : k0 + num_steps]
        if c.mean() < min_command:
            dropped += 1
            continue
        if bad is not None and bad[held[first] : held[min(k0 + num_steps, len(grid) - 1)] + 1].any():
            dropped_invalid += 1
            continue
        if contact is not None and contact[k0 - lead_steps : k0 + num_steps + 1].any():
            dropped_contact += 1
            continue
        kept += 1
        rows["commands"].append(c)
        rows["log_index"].append(li)
        rows["t0"].append(grid[k0])
        for key, v in state_at(meas, grid, k0, h_angle, h_fast, h_pos, rotor).items():
            start[key].append(v)
        if lead_steps:
            for key, v in state_at(meas, grid, k0 - lead_steps, h_angle, h_fast, h_pos, rotor).items():
                lead_start[key].append(v)
        for s in targets:
            targets[s].append(meas[s][k0 + 1 : k0 + 1 + num_steps])
    return kept, dropped, dropped_invalid, dropped_contact


def _resampled(
    log: FlightLog,
    grid: np.ndarray,
    held: np.ndarray,
    params: Params,
    signals: Sequence[str],
    euler: Optional[np.ndarray],
    use_rotor_speed: bool,
) -> tuple[np.ndarray, dict]:
    """One time range of a log on the uniform ``grid``: the commands held (sample index ``held``), or the
    measured rotor speeds in the parameters' unit, and every measurement interpolated (quaternions by
    normalised interpolation, the estimated angles where the log has no quaternion)."""
    if use_rotor_speed:
        cmds = log.rotor_speed[held] / RAD_S_PER_UNIT[params.command_unit]
    else:
        cmds = log.commands[held]
    meas = {}
    for s in (
        "gyro",
        "accel",
        "pos",
        "vel",
        "acc_world",
        "vel_estimate",
        *(("rotor_speed",) if "rotor_speed" in signals else ()),
    ):
        if getattr(log, s) is not None:
            a = getattr(log, s)
            meas[s] = np.stack([np.interp(grid, log.time, a[:, i]) for i in range(a.shape[1])], axis=-1)
    if log.quat is not None:
        meas["quat"] = interp_quat(grid, log.time, log.quat)
    elif log.quat_estimate is not None and euler is None:
        meas["quat_estimate"] = interp_quat(grid, log.time, log.quat_estimate)
    elif euler is not None:
        meas["euler"] = np.stack([np.interp(grid, log.time, euler[:, i]) for i in range(3)], axis=-1)
        for i, s in enumerate(ANGLES):
            if getattr(log, s) is not None:
                meas[s] = np.interp(grid, log.time, euler[:, i])[:, None]
    return cmds, meas


def _contact(
    meas: dict,
    cmds: np.ndarray,
    params: Params,
    dt: float,
    min_command: float,
    max_specific_force: Optional[float],
    num_rotors: int,
    use_rotor_speed: bool,
) -> Optional[np.ndarray]:
    """The grid samples with a contact force (a specific force above what the rotors give, or a support
    carrying part of the weight), None without an accelerometer."""
    if "accel" not in meas:
        return None
    limit = max_specific_force
    flying = cmds.mean(axis=1) >= min_command
    if limit is None:
        limit = contact_threshold(params, cmds[flying], num_rotors)
    contact = np.linalg.norm(meas["accel"], axis=-1) > limit
    if max_specific_force is None:
        contact |= supported(params, cmds, meas["accel"], dt, flying, lag=not use_rotor_speed)
    return contact


def _no_window(
    logs: Sequence[FlightLog],
    info: list,
    problems: list,
    window: float,
    preroll: float,
    min_command: float,
    command_unit: str,
) -> None:
    """Raise the error that says why no window was kept: ranges outside the logs or too short, contacts
    everywhere, or the vehicle never flying."""
    if problems and not sum(i["windows_dropped_on_ground"] for i in info):
        raise LogError("no window to fit: " + "; ".join(problems))
    if sum(i["windows_dropped_contact"] for i in info):
        raise LogError(
            f"{', '.join(l.source for l in logs)}: every flying window of {window} s shows a contact force (a "
            f"measured specific force above {CONTACT_FACTOR:g}x what the rotors give: an impact or the vehicle "
            f"held); pass time ranges where it flies freely"
        )
    raise LogError(
        f"{', '.join(l.source for l in logs)}: no window of {window} s (+ {preroll} s pre-roll) with mean command "
        f">= {min_command:.6g} {command_unit} (the vehicle flying); check time ranges and --command-unit"
    )


def windows_to_jax(w: Windows, dtype: Any) -> dict:
    return {
        "commands": jnp.asarray(w.commands, dtype),
        "log_index": jnp.asarray(w.log_index),
        "start": {k: jnp.asarray(v, dtype) for k, v in w.start.items()},
        "targets": {k: jnp.asarray(v, dtype) for k, v in w.targets.items()},
    }


def validation_mask(num_windows: int, every: int, notes: list) -> np.ndarray:
    """(W,) mask of the windows held out for validation: every ``every``-th, from the middle of each group.

    With fewer than ``2 * every`` windows (or ``every`` ≤ 1), only the last one is held out (none of one),
    with a note.
    """
    idx = np.arange(num_windows)
    if num_windows >= 2 * every and every > 1:
        return (idx % every) == every // 2
    mask = np.zeros(num_windows, bool)
    if num_windows >= 2:
        mask[-1] = True
    notes.append(f"only {num_windows} window(s): {int(mask.sum())} held out for validation")
    return mask


def check_distinct(logs: Sequence[FlightLog]) -> None:
    """The same flight twice would count every sample twice (standard errors too small by √2)."""
    for j, b in enumerate(logs):
        for i, a in enumerate(logs[:j]):
            if (
                a.num_samples == b.num_samples
                and np.array_equal(a.time, b.time)
                and np.array_equal(a.commands, b.commands)
            ):
                raise ValueError(
                    f"identify: logs {i + 1} ({a.source}) and {j + 1} ({b.source}) are the same flight (the same "
                    f"samples): every sample would count twice and the standard errors come out √2 too small; "
                    f"give each flight once"
                )
