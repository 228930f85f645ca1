"""Which parameter set predicts a flight best: open-loop multi-step prediction from the measured state.

Method (the error-over-a-fixed-horizon protocol of nano-drone system
identification benchmarks, e.g. Busetto et al. 2025):

1. Each log is put on a uniform grid and cut into back-to-back windows of
   ``horizon`` seconds (:func:`quadjax.sysid.identification.make_windows`: commands held,
   measurements interpolated, windows on the ground dropped).
2. Every window starts from the *measured* state at its first sample
   (position, velocity, attitude, body rates; rotor speeds from the motor model
   run over the ``preroll`` seconds of commands before it) and is simulated
   open loop with the logged commands, once per parameter set. Nothing is
   fitted to the evaluated flight: no per-flight bias, no re-estimated state.
   Windows with a contact force (a measured specific force no rotor thrust
   gives: an impact) are dropped. Optionally (``observer`` seconds), every set
   carries a disturbance state: the constant torque that closes its body-rate
   error over the ``observer`` seconds before the window, held over it.
3. The prediction is compared with what was measured over the horizon. Errors
   are vector norms: body rates ``|ω_pred - ω_meas|`` (rad/s), attitude the
   angle of ``q_measᵀ q_pred`` (deg), velocity and position the Euclidean
   error (m/s, m), accelerometer the specific-force error (m/s²). Where the log
   has no attitude, the reference attitude is the measured gyro integrated
   from the window's start (accurate over a fraction of a second); velocity and
   position are reported only where the log has them (``None`` otherwise).
4. The **persistence baseline** holds the measured body rates and velocity
   (and the specific force) over the horizon: attitude turns at the held rate,
   position moves at the held velocity. A model that does not beat it
   predicts nothing the last sample did not already say. The **zero-rates
   baseline** predicts the body rates at zero over the horizon (the attitude
   held), the rest as persistence: what a closed-loop flight's rate controller
   tends to. On a tracking flight whose rates change sign within the horizon it
   catches up with persistence by itself (on NanoBench's seven held-out flights
   0.466 against 0.473 rad/s over 0.2 s, 0.467 against 0.580 over 0.5 s), so a
   model's rotational prediction is worth something only where it beats both.

``RMSE`` is ``sqrt(mean |e|²)`` over every window and step of the horizon;
``curve`` gives the same at each step (error against horizon length).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import rotations as rot
from quadjax.model import Model
from quadjax.params import (
    Params,
    hover_command,
    with_terms_of,
)
from quadjax.sysid.identification import jsonable, make_windows, simulate_windows
from quadjax.sysid.logs import FlightLog, LogError
from quadjax.sysid.param_sets import ParamSet, load_param_set, params_from_json  # noqa: F401  (their old home)

__all__ = [
    "BASELINES",
    "HORIZONS",
    "EvaluationReport",
    "METRICS",
    "PERSISTENCE",
    "RANKING",
    "ZERO_RATES",
    "evaluate",
]

PERSISTENCE = "persistence"
ZERO_RATES = "zero_rates"
#: The baselines every evaluation reports beside the sets: label -> what it predicts.
BASELINES = {
    PERSISTENCE: "baseline: rates and velocity held",
    ZERO_RATES: "baseline: body rates zero (attitude held), velocity held",
}
#: Reported metrics: JSON key, unit, the log signal it needs.
METRICS = {
    "gyro_rmse": ("rad/s", "gyro"),
    "attitude_rmse_deg": ("deg", "gyro|quat"),
    "velocity_rmse": ("m/s", "vel"),
    "position_rmse": ("m", "pos"),
    "accel_rmse": ("m/s^2", "accel"),
}
#: The horizons (s) of the RMSE-against-horizon table (``EvaluationReport.over_horizons``): those up to the
#: evaluated horizon, which is always included.
HORIZONS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
#: The metric that ranks the sets, first available in this order.
RANKING = ("gyro_rmse", "attitude_rmse_deg", "velocity_rmse", "position_rmse", "accel_rmse")


@dataclasses.dataclass
class EvaluationReport:
    """Prediction errors per parameter set. ``to_dict()`` is the JSON of ``quadjax evaluate --json``.

    Attributes:
      sets: label -> {metric: RMSE or None, "windows", "horizon_s", "source"}.
      best: the label with the lowest ranking metric (``ranked_by``).
      ranked_by: the metric that ranks (gyro RMSE where the log has a gyro).
      curve: {"time": (L,) s, label: {metric: (L,)}}: RMSE at each step of the horizon.
      logs: per log: file, windows.
      notes: sentences on what was and was not compared.
    """

    sets: dict
    best: str
    ranked_by: str
    curve: dict
    logs: list
    notes: list

    def to_dict(self) -> dict:
        return jsonable(
            {
                "sets": self.sets,
                "best": self.best,
                "ranked_by": self.ranked_by,
                "logs": self.logs,
                "notes": self.notes,
                "curve": self.curve,
                "over_horizon": self.over_horizons(),
            }
        )

    def over_horizons(self) -> dict:
        """The RMSE over the first ``h`` seconds of every window, for ``h`` in :data:`HORIZONS` up to the
        evaluated horizon (and that horizon): ``{"horizon_s": [...], label: {metric: [...]}}``. The last
        column is the table's RMSE; the shorter ones say up to which horizon a set beats persistence."""
        t = np.asarray(self.curve["time"], float)
        if not len(t):
            return {"horizon_s": []}
        hs = [h for h in HORIZONS if h < t[-1] - 0.5 * (t[1] - t[0] if len(t) > 1 else t[0])] + [float(t[-1])]
        steps = [max(1, int(np.argmin(np.abs(t - h))) + 1) for h in hs]
        out: dict = {"horizon_s": [float(t[k - 1]) for k in steps]}
        for label in self.sets:
            curves = self.curve.get(label, {})
            out[label] = {
                m: [float(np.sqrt(np.mean(np.asarray(c, float)[:k] ** 2))) for k in steps] for m, c in curves.items()
            }
        return out

    def summary(self) -> str:
        keys = [k for k in METRICS if any(s.get(k) is not None for s in self.sets.values())]
        head = f"{'set':<22}" + "".join(
            f"{k.replace('_rmse', '').replace('_deg', '') + ' [' + METRICS[k][0] + ']':>18}" for k in keys
        )
        lines = [head]
        order = sorted(self.sets, key=lambda s: _rank_value(self.sets[s], self.ranked_by))
        for label in order:
            row = self.sets[label]
            mark = "  <- best" if label == self.best else ""
            lines.append(
                f"{label:<22}"
                + "".join(f"{row[k]:>18.4g}" if row[k] is not None else f"{'-':>18}" for k in keys)
                + mark
            )
        any_set = next(iter(self.sets.values()))
        lines.append(
            f"RMSE over {any_set['windows']} windows of {any_set['horizon_s']:.3g} s (vector norms); "
            f"ranked by {self.ranked_by}"
        )
        table = self.over_horizons()
        if len(table["horizon_s"]) > 1:  # where a set stops beating persistence
            name = self.ranked_by.replace("_rmse", "").replace("_deg", "")
            lines.append(
                f"{name + ' over the first h s':<22}" + "".join(f"{f'h = {h:g}':>11}" for h in table["horizon_s"])
            )
            for label in order:
                vals = table.get(label, {}).get(self.ranked_by)
                if vals is not None:
                    lines.append(f"{label:<22}" + "".join(f"{v:>11.4g}" for v in vals))
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def _rank_value(row: dict, key: str) -> float:
    v = row.get(key)
    return math.inf if v is None or not math.isfinite(v) else v


def evaluate(
    logs: FlightLog | Sequence[FlightLog],
    sets: Sequence[ParamSet],
    *,
    horizon: float = 0.2,
    dt: Optional[float] = None,
    preroll: float = 0.5,
    time_ranges: Optional[Sequence[tuple[float, float]]] = None,
    model: Optional[Model] = None,
    min_command: Optional[float] = None,
    observer: float = 0.0,
) -> EvaluationReport:
    """Predict every flight with every parameter set over ``horizon`` seconds from the measured state.

    ``observer`` (s, default 0: off) adds a disturbance state to every set's
    prediction: each set is first simulated over the ``observer`` seconds
    *before* the window from the state measured there, and the constant
    torque that would have closed the gap to the body rates measured at the
    window's start, ``d = I (ω_meas − ω_pred) / observer``, is held over the
    horizon (an external torque the model lacks: trim, ground effect, a
    moment the controller is cancelling). Only data before the window are
    used, as for persistence; every set gets the same treatment.

    Windows whose mean command is below ``min_command`` (default: a quarter of
    the *first* set's hover command) are dropped as on the ground; every set is
    judged on the same windows, but which windows those are depends on the
    first set (list the set you care about first, or pass ``min_command``).

    All sets must share one command unit. For logs whose commands are PWM,
    sets in rpm or rad/s measure their commands in rotor speed: with
    ``command_unit`` rpm the logs' measured rotor speeds are the inputs (and
    the motor lag is not modelled); convert a set with
    :func:`quadjax.params.pwm_params` to drive it with PWM instead.

    Raises:
      ValueError: no sets, mixed command units, labels used twice.
      LogError: a log without gyro, attitude, velocity or position (nothing
        to compare), or no window where the vehicle flies.
    """
    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    if not logs:
        raise ValueError("evaluate: no logs given")
    if not sets:
        raise ValueError("evaluate: no parameter sets given")
    unit = _one_unit(sets, horizon, observer)
    notes: list[str] = []
    model = Model() if model is None else model
    model, use_rotor_speed = _inputs(logs, model, unit, notes)
    model, signals = _signals(logs, model, notes)
    if dt is None:
        dt = logs[0].sample_interval
    ref = sets[0].params
    if min_command is None and use_rotor_speed:
        min_command = 0.25 * float(np.max(np.asarray(hover_command(ref, model.num_rotors))))
    windows, info = make_windows(
        logs,
        ref,
        dt=dt,
        window=horizon,
        preroll=preroll,
        signals=signals,
        use_rotor_speed=use_rotor_speed,
        time_ranges=time_ranges,
        min_command=min_command,
        lead=observer,
    )
    contact = sum(i["windows_dropped_contact"] for i in info)
    if contact:
        notes.append(
            f"{contact} window(s) dropped: the measured specific force exceeds what the rotors can give "
            f"(a contact: an impact, a landing, the ground under rotors spinning up); no free-flight model predicts those"
        )
    steps = windows.targets[signals[0]].shape[1]
    dtype = ref.mass.dtype
    cmds = jnp.asarray(windows.commands, dtype)
    start = {k: jnp.asarray(v, dtype) for k, v in windows.start.items()}
    pre = 0 if use_rotor_speed else int(round(preroll / dt))
    lead = int(round(observer / dt))
    if lead and "gyro" not in signals:
        raise LogError(f"{', '.join(l.source for l in logs)}: the disturbance observer needs a gyro in the logs")
    if lead:
        lead_start = {k: jnp.asarray(v, dtype) for k, v in windows.lead_start.items()}
        notes.append(
            f"disturbance observer: every set holds the torque that closes its body-rate error over the "
            f"{lead * dt:g} s before each window"
        )
    meas = {s: np.asarray(v, float) for s, v in windows.targets.items()}
    q_ref = (
        meas["quat"]
        if "quat" in meas
        else _integrate_gyro(windows.start["quat"], windows.start["omega"], meas["gyro"], dt)
    )
    predictions = _predictions(sets, model, cmds, start, lead_start if lead else None, dt, pre, lead)
    predictions[PERSISTENCE] = _persistence(windows, meas, signals, dt, steps)
    predictions[ZERO_RATES] = dict(predictions[PERSISTENCE], **_zero_rates(windows, steps))
    out_sets, curve = _scores(predictions, meas, q_ref, sets, windows.num, steps, dt)
    ranked_by = next(k for k in RANKING if out_sets[PERSISTENCE][k] is not None)
    best = min(out_sets, key=lambda l: _rank_value(out_sets[l], ranked_by))
    for label, row in out_sets.items():
        if label not in BASELINES and not math.isfinite(_rank_value(row, ranked_by)):
            notes.append(f"{label}: the prediction diverged (NaN or inf) in some window")
    if ranked_by in ("gyro_rmse", "attitude_rmse_deg"):
        notes.extend(_against_baselines(out_sets, ranked_by))
    log_info = [{"file": i["file"], "windows": i["windows"]} for i in info]
    return EvaluationReport(out_sets, best, ranked_by, curve, log_info, notes)


def _one_unit(sets: Sequence[ParamSet], horizon: float, observer: float) -> str:
    """The sets' one command unit, after checking their labels, ``horizon`` and ``observer``."""
    labels = [s.label for s in sets]
    dup = sorted({l for l in labels if labels.count(l) > 1} | (set(BASELINES) & set(labels)))
    if dup:
        raise ValueError(
            f"evaluate: labels {dup} used twice (or reserved: {', '.join(map(repr, BASELINES))}); rename the JSON files"
        )
    units = {s.params.command_unit for s in sets}
    if len(units) > 1:
        raise ValueError(f"evaluate: parameter sets in different command units {sorted(units)}; convert them to one")
    unit = units.pop()
    if not horizon > 0:
        raise ValueError(f"horizon = {horizon!r} s: expected > 0")
    if not (math.isfinite(observer) and observer >= 0):
        raise ValueError(f"observer = {observer!r} s: expected >= 0 (0: no disturbance observer)")
    return unit


def _inputs(logs: list, model: Model, unit: str, notes: list) -> tuple[Model, bool]:
    """The model, and whether the logs' measured rotor speeds are its inputs: where the sets are in rotor speed
    and a log's commands are not. Every log needs the sets' command unit or measured rotor speeds."""
    use_rotor_speed = False
    for log in logs:
        if log.num_rotors != model.num_rotors:
            raise ValueError(f"{log.source}: {log.num_rotors} rotor commands, but the model has {model.num_rotors}")
        if log.command_unit != unit:
            if unit in ("rpm", "rad_s") and log.rotor_speed is not None:
                use_rotor_speed = True
            else:
                raise ValueError(
                    f"{log.source}: commands in {log.command_unit} and no measured rotor speed, but the parameter "
                    f"sets are in {unit}; use --command-unit {log.command_unit}"
                )
    if use_rotor_speed:
        model = model.replace(motor_lag=False)
        notes.append(f"inputs are the measured rotor speeds (in {unit}); motor lag not modelled")
    return model, use_rotor_speed


def _signals(logs: list, model: Model, notes: list) -> tuple[Model, list]:
    """The signals every log has to compare with (position and velocity only beside an attitude), and the model
    without drag where nothing measures the velocity."""
    have = [set(log.signals) for log in logs]
    signals = [s for s in ("gyro", "accel", "pos", "vel", "quat") if all(s in h for h in have)]
    if "quat" not in signals:
        for s in ("pos", "vel"):
            if s in signals:
                signals.remove(s)
                notes.append(f"{s} not compared: the logs have no attitude to start the prediction from")
    if not {"gyro", "quat", "pos", "vel"} & set(signals):
        raise LogError(
            f"{', '.join(l.source for l in logs)}: missing required signals for evaluate: need gyro, "
            f"attitude, velocity or position to compare with (found {sorted(set().union(*have))})"
        )
    if "quat" not in signals:
        notes.append("attitude reference: the measured gyro integrated from each window's start (no attitude logged)")
    if model.drag and not {"pos", "vel"} & set(signals):
        model = model.replace(drag=False)
        notes.append("drag not modelled: no velocity in the logs")
    return model, signals


def _predictions(sets, model: Model, cmds, start: dict, lead_start: Optional[dict], dt: float, pre: int, lead: int):
    """Every set's prediction of the windows (numpy arrays by signal), the disturbance observer's torque held
    where ``lead`` > 0."""
    # Every set simulated with every term any set carries (zero in those that lack it) and, where one has a
    # delay, a delay of its own (0 for none: the commands as they are): one compiled program for all the sets.
    m = model
    for s in sets:
        m = with_terms_of(m, s.params)
    any_delay = any(s.delay for s in sets)
    dtype = cmds.dtype
    predictions: dict[str, dict] = {}
    for s in sets:
        delay = jnp.asarray(s.delay or 0.0, dtype) if any_delay else None
        bias = None
        if lead:  # the constant torque that would have closed the body-rate gap over the lead
            before = _simulate(m, s.params, cmds[:, : pre + lead], lead_start, dt, pre, delay, None)
            gap = start["omega"] - before["gyro"][:, -1]
            bias = s.params.inertia[None, :] * gap / (lead * dt)
        out = _simulate(m, s.params, cmds[:, lead:], start, dt, pre, delay, bias)
        predictions[s.label] = {k: np.asarray(v, float) for k, v in out.items()}
    return predictions


def _scores(predictions: dict, meas: dict, q_ref, sets, num: int, steps: int, dt: float) -> tuple[dict, dict]:
    """Each prediction's RMSE per metric over the windows, and its error against the horizon."""
    out_sets: dict[str, dict] = {}
    curve: dict[str, Any] = {"time": dt * np.arange(1, steps + 1)}
    for label, pred in predictions.items():
        errs = {}
        if "gyro" in meas:
            errs["gyro_rmse"] = np.linalg.norm(pred["gyro"] - meas["gyro"], axis=-1)
        errs["attitude_rmse_deg"] = np.degrees(_angle(q_ref, pred["quat"]))
        if "vel" in meas:
            errs["velocity_rmse"] = np.linalg.norm(pred["vel"] - meas["vel"], axis=-1)
        if "pos" in meas:
            errs["position_rmse"] = np.linalg.norm(pred["pos"] - meas["pos"], axis=-1)
        if "accel" in meas:
            errs["accel_rmse"] = np.linalg.norm(pred["accel"] - meas["accel"], axis=-1)
        row: dict[str, Any] = {k: (float(np.sqrt(np.mean(errs[k] ** 2))) if k in errs else None) for k in METRICS}
        row.update(
            windows=num,
            horizon_s=steps * dt,
            source=next((s.source for s in sets if s.label == label), BASELINES.get(label, "")),
        )
        out_sets[label] = row
        curve[label] = {k: np.sqrt(np.mean(e**2, axis=0)) for k, e in errs.items()}
    return out_sets, curve


@functools.partial(jax.jit, static_argnums=(0, 4, 5))
def _simulate(model: Model, params: Params, commands, start, dt: float, preroll_steps: int, delay, torque_bias):
    return simulate_windows(
        model, params, commands, start, dt, preroll_steps, torque_bias=torque_bias, delay=delay, symmetric_lag=False
    )


def _persistence(windows, meas: dict, signals: Sequence[str], dt: float, steps: int) -> dict:
    """Body rates, velocity and specific force held at their start values; attitude and position follow them."""
    k = dt * np.arange(1, steps + 1)[None, :, None]
    w0 = windows.start["omega"][:, None, :]
    v0 = windows.start["vel"][:, None, :]
    out = {
        "gyro": np.broadcast_to(w0, (windows.num, steps, 3)),
        "vel": np.broadcast_to(v0, (windows.num, steps, 3)),
        "pos": windows.start["pos"][:, None, :] + v0 * k,
    }
    half = 0.5 * w0 * k
    ang = np.linalg.norm(half, axis=-1, keepdims=True)
    dq = np.concatenate([np.cos(ang), np.sinc(ang / np.pi) * half], axis=-1)  # exp of the held rate
    out["quat"] = np.asarray(rot.quat_mul(windows.start["quat"][:, None, :], dq))
    if "accel" in meas:
        out["accel"] = np.broadcast_to(meas["accel"][:, :1, :], meas["accel"].shape)  # first sample after the start
    return out


def _zero_rates(windows, steps: int) -> dict:
    """Body rates zero over the horizon and the attitude held at its start."""
    return {
        "gyro": np.zeros((windows.num, steps, 3)),
        "quat": np.broadcast_to(windows.start["quat"][:, None, :], (windows.num, steps, 4)),
    }


def _against_baselines(rows: dict, key: str) -> list[str]:
    """Notes for the sets that beat persistence but not the zero-rates baseline (their rotational prediction is
    no better than predicting no rotation)."""
    zero = _rank_value(rows[ZERO_RATES], key)
    held = _rank_value(rows[PERSISTENCE], key)
    if not zero < held:
        return []
    worse = [l for l, r in rows.items() if l not in BASELINES and zero <= _rank_value(r, key) < held]
    if not worse:
        return []
    return [
        f"{', '.join(worse)}: better than persistence but not than zero body rates ({key} {zero:.4g}): on this "
        f"flight the rates change within the horizon and holding none of them beats holding them; a model's "
        f"rotational prediction is worth something where it beats both"
    ]


def _integrate_gyro(q0: np.ndarray, w0: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """Attitude from the measured body rates (trapezoidal rate per step, exact rotation per step)."""
    q = np.asarray(q0, float)
    prev = np.asarray(w0, float)
    out = []
    for k in range(gyro.shape[1]):
        w = 0.5 * (prev + gyro[:, k])
        half = 0.5 * dt * w
        ang = np.linalg.norm(half, axis=-1, keepdims=True)
        dq = np.concatenate([np.cos(ang), np.sinc(ang / np.pi) * half], axis=-1)
        q = np.asarray(rot.quat_mul(q, dq))
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        out.append(q)
        prev = gyro[:, k]
    return np.stack(out, axis=1)


def _angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between two attitudes."""
    qb = q_b / np.linalg.norm(q_b, axis=-1, keepdims=True)
    c = np.abs(np.sum(q_a * qb, axis=-1))
    return 2.0 * np.arccos(np.clip(c, 0.0, 1.0))
