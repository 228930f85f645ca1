"""The body rates predicted with the vehicle's own attitude controller in the loop, and the inertia it gives.

On a closed-loop flight the logged motor commands are the controller's answer to the body rates, so a model
driven by them (``quadjax evaluate``) has to get the torque right to a few 1e-5 N m before it predicts 0.2 s
ahead better than holding the rates (``docs/nanobench.md``). The vehicle itself is not driven that way: its rate
controller answers every torque error within a few tens of milliseconds. This module predicts the way it flies,
and finds the inertia from it (:func:`closed_loop_inertia`). The rigid body (roll and pitch inertia from
``params``) is closed with a model of the firmware's cascaded attitude and rate PID (Crazyflie
``controller_pid``, its structure and default gains in :data:`CRAZYFLIE_PID`), driven by the *attitude
set-point* the log carries, from the state at the start of each window: the body rates, the on-board attitude
the controller acts on and the controller's two integrators (rebuilt from the log since the start of the flying
stretch, as the firmware's own start from zero at take-off).

What the controller's output is in newtons-metres is measured, not assumed: :func:`fit_controller` regresses the
roll and pitch torque of the logged commands (through ``params``' thrust law and layout) on the firmware's
rate-loop terms, each with its own gain, and a constant. The firmware's gains fix the shape of each term (the
rate error from the attitude loop, its clipped integral, its derivative); the fit gives each one's scale in N m
per firmware unit. By default (:data:`DEFAULT_TERMS`) the proportional and the derivative terms: the rate
integrator cannot be rebuilt from a log (its state goes back to the last reset, and every bias of the logged
rates and attitude accumulates in the rebuilt one), so the constant stands for its hold. On NanoBench, fitted
on one figure-8 and judged on the other two, the closed loop predicts 0.2 s ahead 48-49 % better than
persistence with these terms (the proportional alone within 0.2 % of that) and 31-47 % better with all three.
The derivative term's gain comes out negative there: the logged commands lag the controller's inputs by a few
milliseconds, which a negative derivative describes. The torque that balances the vehicle in flight (centre of
mass, rotor-drag moments) is the training flights' mean torque of the commands, taken out of the plant.

:func:`closed_loop_prediction` then predicts other flights with that controller: per window,
``I ω̇ = τ_controller − τ_trim`` for roll and pitch, the on-board attitude ``φ̇, θ̇ = ω`` (small angles). The
controller runs at ``rate`` Hz (the firmware's 500 Hz by default: a log at 100 Hz is simulated in five steps per
sample), its output held between its updates, over which the rigid body is integrated exactly; the set-point is
interpolated linearly between the log's samples. Against a controller in continuous time the 500 Hz sampling
reads the inertia 7 % high (``tests/test_closed_loop.py``): it delays the loop by half an update, which a
larger inertia mimics. Yaw is not modelled: it is held (persistence) in every prediction that reports it, so
the three-axis errors compare with ``quadjax evaluate``'s.

The attitude set-point over the horizon is the logged one (the firmware's position controller computes it from
the state, as the logged commands are computed from it in an open-loop prediction); with ``hold_setpoint=True``
it is held at its value at the window's start, so nothing after the start is used.

Measured on NanoBench (``docs/nanobench.md``): each figure-8 alone gives 1.2-1.7e-5 kg m² (linear law), within
0-17 % of the band estimate, and predicts the six other flights with a set-point 0.2 s ahead 46-47 % better
than persistence (22 % with the set-point held). The block bootstrap of :func:`closed_loop_inertia` gives the
slow and medium figure-8s ±4-9 % and the fast one ±17-26 %.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params, hover_command
from quadjax.sysid.equation_error import rotor_torque, runs_of, segments
from quadjax.sysid.logs import FlightLog, LogError, ranges_of
from quadjax.sysid.predictability import rate_errors

__all__ = [
    "AttitudePID",
    "BOOTSTRAP_BLOCK",
    "CLOSED_LOOP_SIGNALS",
    "CRAZYFLIE_PID",
    "DEFAULT_TERMS",
    "INERTIA_TOLERANCE",
    "INTERVAL_FACTOR",
    "PREDICTIONS",
    "TERMS",
    "carries_closed_loop",
    "closed_loop_inertia",
    "closed_loop_prediction",
    "fit_controller",
    "in_time_ranges",
]

#: :func:`closed_loop_inertia` reports the inertia range whose own-flight error is within this fraction of the
#: best one's: the values the logs cannot tell apart.
INERTIA_TOLERANCE = 0.01
#: :func:`closed_loop_inertia`'s uncertainty: a block bootstrap, the windows resampled in blocks of this many seconds
#: of each flight (the torque the model lacks stays correlated over a second and more, so single windows are not
#: independent), :data:`BOOTSTRAP_RESAMPLES` times, with a fixed seed (the same numbers on every run).
BOOTSTRAP_BLOCK = 2.0
BOOTSTRAP_RESAMPLES = 400
#: A bootstrap needs at least this many blocks; with fewer the inertia's interval is not reported.
BOOTSTRAP_MIN_BLOCKS = 5
#: The inertia is "identified" only where its 68 % bootstrap interval spans at most this factor (about ±20 %).
INTERVAL_FACTOR = 1.5
#: The bootstrap's inertia values, as factors of the best one (a resample's best outside them is at an edge).
_BOOT_FACTORS = np.geomspace(0.5, 2.0, 41)
#: The rate loop's terms: proportional, integral, derivative.
TERMS = ("P", "I", "D")
#: The terms :func:`fit_controller` fits unless told otherwise (the module's docstring says why not ``I``).
DEFAULT_TERMS = ("P", "D")
#: The log signals a closed-loop prediction needs.
CLOSED_LOOP_SIGNALS = ("gyro", "att_setpoint", "att_onboard")
#: The reported predictions, baselines first.
PREDICTIONS = ("persistence", "zero_rates", "closed_loop")
_AXES = ("roll", "pitch")


@dataclasses.dataclass(frozen=True)
class AttitudePID:
    """Roll and pitch gains of a cascaded attitude and rate PID, in the firmware's units.

    The attitude loop turns the error between set-point and on-board attitude (deg) into a rate set-point
    (deg/s): ``attitude_kp·e + attitude_ki·∫e`` with ``∫e`` clipped to ``±attitude_ilimit`` (deg s). The
    rate loop's three terms act on the rate error ``r`` (deg/s): ``rate_kp·r``, ``rate_ki·∫r`` (``∫r``
    clipped to ``±rate_ilimit``, deg) and ``rate_kd·ṙ`` (a backward difference).
    """

    attitude_kp: float = 6.0
    attitude_ki: float = 3.0
    attitude_ilimit: float = 20.0
    rate_kp: float = 250.0
    rate_ki: float = 500.0
    rate_kd: float = 2.5
    rate_ilimit: float = 33.3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"AttitudePID.{f.name} = {v!r}: expected a finite number >= 0")


#: The Crazyflie firmware's defaults for roll and pitch (``platform_defaults_cf2.h``: ``PID_ROLL_KP`` 6,
#: ``_KI`` 3, integration limit 20; ``PID_ROLL_RATE_KP`` 250, ``_KI`` 500, ``_KD`` 2.5, limit 33.3). The rate
#: loop's gains only scale the terms whose torque :func:`fit_controller` fits, so a vehicle with other rate gains
#: (the Crazyflie 2.1 Brushless: 200, 400, 2.5) needs none of its own; the attitude loop's are assumed, and the
#: Brushless has the same (6, 3, 20).
CRAZYFLIE_PID = AttitudePID()


def fit_controller(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    model: Optional[Model] = None,
    gains: AttitudePID = CRAZYFLIE_PID,
    terms: Sequence[str] = DEFAULT_TERMS,
    dt: Optional[float] = None,
    min_command: Optional[float] = None,
    settle: float = 0.5,
) -> dict:
    """The roll and pitch torque of the logged commands as the rate loop's ``terms`` and a constant.

    Every sample of each flying stretch (every command at least ``min_command``, default a quarter of
    ``params``' hover command) from ``settle`` seconds after its start, on one grid of ``dt`` (default the
    first log's median sample interval).

    Returns the controller :func:`closed_loop_prediction` simulates: ``{"roll": {...}, "pitch": {...},
    "trim": [roll, pitch] (N m), "terms", "pid" (the gains, as a dict), "dt", "settle", "samples"}``, per
    axis ``"gain"`` (N m per firmware unit of the proportional, integral and derivative terms, 0 for a term
    not fitted), ``"constant"`` (N m) and ``"r2"`` (the torque's variance explained). ``"trim"`` is the mean
    torque, the plant's balance. Plain numbers: it goes into an identification JSON as it is.

    Raises:
      LogError: a log with no gyro, attitude set-point or on-board attitude (named, with what to log).
      ValueError: ``terms`` not a subset of :data:`TERMS` with ``"P"`` in it, no flying sample after
        ``settle``, or terms the data cannot tell apart.
    """
    terms = _check_terms(terms)
    logs = _as_list(logs, "fit_controller")
    model = _model(model)
    step = _step(logs, dt)
    thr = _threshold(params, model, min_command)
    return _fit(
        logs, [_stretches(log, model, params, step, thr, gains) for log in logs], gains, terms, step, thr, settle
    )


def _fit(logs: list, stretches: list, gains: AttitudePID, terms: tuple, step: float, thr: float, settle: float) -> dict:
    """:func:`fit_controller` on the logs' flying stretches (a list per log)."""
    parts = [p for per_log in stretches for p in per_log]
    keep = int(round(settle / step))
    rows = [p for p in parts if len(p["tau"]) > keep + 1]
    if not rows:
        raise ValueError(
            f"fit_controller: no flying sample {settle:g} s after the start of a flying stretch (commands above "
            f"{thr:.4g}) in {', '.join(log.source for log in logs)}"
        )
    used = [TERMS.index(t) for t in terms]
    out: dict = {}
    trim = []
    for ax, name in enumerate(_AXES):
        x = np.concatenate([_terms(p, ax, gains)[keep:, used] for p in rows])
        y = np.concatenate([p["tau"][keep:, ax] for p in rows])
        x1 = np.column_stack([x, np.ones(len(y))])
        scale = np.sqrt(np.mean(x1 * x1, axis=0))
        if not np.all(scale > 0) or np.linalg.matrix_rank(x1 / scale) < x1.shape[1]:
            raise ValueError(
                f"fit_controller: the {name} rate loop's terms {list(terms)} do not vary independently in these "
                "logs (a set-point or attitude that never changes?): their gains cannot be told apart"
            )
        beta = np.linalg.lstsq(x1 / scale, y, rcond=None)[0] / scale
        gain = np.zeros(len(TERMS))
        gain[used] = beta[:-1]
        out[name] = {
            "gain": [float(b) for b in gain],
            "constant": float(beta[-1]),
            "r2": float(1.0 - np.var(y - x1 @ beta) / np.var(y)),
        }
        trim.append(float(np.mean(y)))
    out.update(
        trim=trim,
        terms=list(terms),
        pid=dataclasses.asdict(gains),
        dt=step,
        settle=float(settle),
        samples=int(sum(len(p["tau"]) - keep for p in rows)),
    )
    return out


def closed_loop_prediction(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    controller: dict,
    *,
    horizon: float = 0.2,
    stride: Optional[int] = None,
    model: Optional[Model] = None,
    min_command: Optional[float] = None,
    inertia: Optional[Sequence[float]] = None,
    hold_setpoint: bool = False,
    rate: float = 500.0,
    trajectories: bool = False,
) -> dict:
    """Predict the body rates of ``logs`` in closed loop with ``controller`` (:func:`fit_controller`'s).

    Windows start every ``stride`` samples (default a quarter of the horizon) inside each flying stretch,
    from the controller's ``settle`` seconds after its start, on its grid; the inertia is ``inertia`` (roll,
    pitch; kg m²), or ``params``' ``Ixx`` and ``Iyy``. Judge a controller on flights it was not fitted to.

    Returns ``{"rmse": {name: rad/s}, "per_axis": {name: [roll, pitch, yaw]}, "curve": {name: (H,)},
    "inertia": [Ixx, Iyy], "horizon_s", "step_s", "windows", "hold_setpoint"}`` for ``name`` in
    :data:`PREDICTIONS`, the RMSE as ``quadjax evaluate``'s ``gyro_rmse`` (the vector norm over roll, pitch
    and yaw, over every step of the horizon; yaw held in ``closed_loop``, see the module). With
    ``trajectories``, also ``"windows_at": {"log": (n,) index into logs, "t0": (n,) s}`` and the closed loop's
    ``"predicted"`` and the ``"measured"`` rates, (n, H, 3) rad/s, at the steps after each start.

    Raises:
      LogError: a log with no gyro, attitude set-point or on-board attitude.
      ValueError: a controller without its fields, a horizon shorter than one sample, a ``rate`` that is not positive, no
        window, or a closed loop that diverges (the gains and the inertia make an unstable loop: the
        message says which axis and what to check).
    """
    inertia = np.asarray(params.inertia[:2] if inertia is None else inertia, float)
    if inertia.shape != (2,) or not np.all(np.isfinite(inertia) & (inertia > 0)):
        raise ValueError(f"closed_loop_prediction: inertia = {inertia!r}: expected (Ixx, Iyy) > 0 in kg m^2")
    win, gains, step, H, substeps = _setup(
        logs, params, controller, horizon, stride, model, min_command, rate, "closed_loop_prediction"
    )
    loop = np.empty_like(win["target"])
    loop[..., :2] = _simulate(win, controller, gains, inertia, step, H, substeps, hold_setpoint)
    loop[..., 2] = win["w"][:, None, 2]  # yaw: held
    scale = float(np.sqrt(np.mean(win["target"][..., :2] ** 2)))
    for ax, name in enumerate(_AXES):
        got = loop[..., ax]
        worst = float(np.max(np.abs(got))) if np.all(np.isfinite(got)) else math.inf
        if worst > 100 * max(scale, 1e-6):
            raise ValueError(
                f"closed_loop_prediction: the {name} loop diverges (predicted rates up to {worst:.3g} rad/s against "
                f"a measured RMS of {scale:.3g}): the controller's gains {controller[name]['gain']} N m per unit "
                f"with I = {inertia[ax]:.3g} kg m^2 make an unstable loop; check the attitude set-point's sign "
                "convention and the inertia"
            )
    pred = {
        "persistence": np.broadcast_to(win["w"][:, None, :], win["target"].shape),
        "zero_rates": np.zeros_like(win["target"]),
        "closed_loop": loop,
    }
    out = rate_errors(pred, win["target"])
    out.update(
        inertia=[float(v) for v in inertia],
        horizon_s=H * step,
        step_s=step,
        windows=int(len(win["w"])),
        hold_setpoint=bool(hold_setpoint),
    )
    if trajectories:
        out.update(windows_at={"log": win["log"], "t0": win["t0"]}, predicted=loop, measured=win["target"])
    return out


def closed_loop_inertia(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    horizon: float = 0.2,
    bounds: tuple[float, float] = (1e-6, 1e-3),
    points: int = 25,
    stride: Optional[int] = None,
    dt: Optional[float] = None,
    model: Optional[Model] = None,
    min_command: Optional[float] = None,
    gains: AttitudePID = CRAZYFLIE_PID,
    terms: Sequence[str] = DEFAULT_TERMS,
    rate: float = 500.0,
    settle: float = 0.5,
) -> dict:
    """The roll and pitch inertia whose closed loop predicts the logs' own body rates best.

    The indirect approach to closed-loop identification: the controller is fitted on ``logs``
    (:func:`fit_controller`), then each axis's inertia is the one that makes the rigid body closed with it
    predict the measured rates ``horizon`` seconds ahead best (:func:`closed_loop_prediction`'s RMSE on
    the same flights), searched on ``points`` values spaced evenly in log between ``bounds`` (kg m²) and
    refined between the best one's neighbours. The set-point comes from outside the loop, so the
    controller's answer to the noise does not bias the value as it biases a regression on the commands.
    The torque per command is ``params``' thrust law's: the inertia scales with it.

    How well the logs determine it: a block bootstrap (:data:`BOOTSTRAP_BLOCK` s of each flight resampled,
    :data:`BOOTSTRAP_RESAMPLES` times, a fixed seed), whose spread matches that of the inertia identified from
    independent flights (``tests/test_closed_loop.py``).

    Returns ``{"Ixx": {...}, "Iyy": {...}, "controller", "windows", "horizon_s", "bootstrap"}``, per axis
    ``"value"`` (kg m²), ``"rmse"`` (rad/s, that axis at the value), ``"interval"`` (the bootstrap's 68 %
    interval, kg m², or None with fewer than :data:`BOOTSTRAP_MIN_BLOCKS` blocks), ``"rel_std"`` (its
    standard deviation, relative), ``"range"`` (the inertia whose error is within :data:`INERTIA_TOLERANCE`
    of the best: what the logs cannot tell apart), ``"curve"`` (the searched values and their errors) and
    ``"verdict"``: ``"identified"`` (the range inside the bounds and within a factor 3, the interval within
    :data:`INTERVAL_FACTOR`), ``"poorly determined"`` (wider: fly longer or with roll and pitch excitation)
    or ``"not identified"`` (the range reaches a bound: fly roll and pitch excitation), with ``"why"``;
    ``"bootstrap"`` its settings and the number of blocks.

    Raises:
      LogError: a log with no gyro, attitude set-point or on-board attitude.
      ValueError: bounds that are not 0 < low < high, fewer than 5 points, or the conditions of
        :func:`fit_controller` and :func:`closed_loop_prediction`.
    """
    lo, hi = (float(b) for b in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"closed_loop_inertia: bounds = {bounds!r} kg m^2: expected 0 < low < high")
    if not (isinstance(points, int) and points >= 5):
        raise ValueError(f"closed_loop_inertia: points = {points!r}: expected an integer >= 5")
    terms = _check_terms(terms)
    logs = _as_list(logs, "closed_loop_inertia")
    model = _model(model)
    step = _step(logs, dt)
    thr = _threshold(params, model, min_command)
    stretches = [_stretches(log, model, params, step, thr, gains) for log in logs]  # once, for the fit and the windows
    fit = _fit(logs, stretches, gains, terms, step, thr, settle)
    win, gains, step, H, substeps = _setup(
        logs, params, fit, horizon, stride, model, min_command, rate, "closed_loop_inertia", stretches
    )

    def window_errors(inertia: np.ndarray) -> np.ndarray:  # (windows, 2): each window's squared error, summed
        with np.errstate(over="ignore", invalid="ignore"):
            e = _simulate(win, fit, gains, inertia, step, H, substeps, False) - win["target"][..., :2]
            return np.sum(np.where(np.isfinite(e), e, np.inf) ** 2, axis=1)

    def errors(inertia: np.ndarray) -> np.ndarray:  # (2,): the RMSE over every window and step
        return np.sqrt(np.sum(window_errors(inertia), axis=0) / (len(win["w"]) * H))

    grid = np.geomspace(lo, hi, points)
    curve = np.array([errors(np.full(2, g)) for g in grid])  # (points, 2)
    out: dict = {"controller": fit, "windows": int(len(win["w"])), "horizon_s": H * step}
    for ax, name in enumerate(("Ixx", "Iyy")):
        out[name] = _search_axis(lambda i, ax=ax: errors(np.full(2, i))[ax], grid, curve[:, ax])
    best = np.array([out["Ixx"]["value"], out["Iyy"]["value"]])
    boot = _bootstrap(win, window_errors, best)
    out["bootstrap"] = boot["settings"]
    for ax, name in enumerate(("Ixx", "Iyy")):
        _add_interval(out[name], boot["interval"][ax], boot["rel_std"][ax], boot["settings"])
    return out


def _bootstrap(win: dict, window_errors, best: np.ndarray) -> dict:
    """A block bootstrap of each axis's inertia: every window's squared error at :data:`_BOOT_FACTORS` times
    ``best`` (one closed loop per factor, both axes at once), summed per block of :data:`BOOTSTRAP_BLOCK` s of
    each flight; each resample draws as many blocks with replacement, and its inertia is the minimum of its
    error curve (a parabola through the best factor and its neighbours, in log). The 68 % interval is the
    resamples' 16th and 84th percentiles, ``rel_std`` their standard deviation in log; the controller fit is
    not resampled (its gain is the best determined number of the fit)."""
    t0 = np.asarray(win["t0"], float)
    which = np.asarray(win["log"], int)
    starts = np.full(int(which.max()) + 1, np.inf)
    np.minimum.at(starts, which, t0)  # each log's first window
    first = starts[which]
    _, block = np.unique(
        np.column_stack([which, np.floor((t0 - first) / BOOTSTRAP_BLOCK)]), axis=0, return_inverse=True
    )
    block = block.ravel()
    nb = int(block.max()) + 1
    settings = {"block_s": BOOTSTRAP_BLOCK, "resamples": BOOTSTRAP_RESAMPLES, "blocks": nb}
    if nb < BOOTSTRAP_MIN_BLOCKS:
        return {"settings": settings, "interval": [None, None], "rel_std": [None, None]}
    sse = np.stack([window_errors(best * f) for f in _BOOT_FACTORS])  # (factors, windows, 2)
    per_block = np.stack(
        [np.bincount(block, weights=sse[g, :, a], minlength=nb) for g in range(len(sse)) for a in (0, 1)]
    )
    per_block = per_block.reshape(len(sse), 2, nb)
    count = np.bincount(block, minlength=nb).astype(float)
    draws = np.random.default_rng(0).integers(0, nb, (BOOTSTRAP_RESAMPLES, nb))
    weights = np.zeros((BOOTSTRAP_RESAMPLES, nb))
    np.add.at(weights, (np.repeat(np.arange(BOOTSTRAP_RESAMPLES), nb), draws.ravel()), 1.0)
    curves = np.einsum("gab,rb->rag", per_block, weights) / (weights @ count)[:, None, None]  # (resamples, 2, factors)
    k = np.clip(np.argmin(curves, axis=-1), 1, len(_BOOT_FACTORS) - 2)
    y0, y1, y2 = (np.take_along_axis(curves, (k + d)[..., None], axis=-1)[..., 0] for d in (-1, 0, 1))
    curvature = y0 - 2 * y1 + y2
    shift = np.where(curvature > 0, 0.5 * (y0 - y2) / np.where(curvature > 0, curvature, 1.0), 0.0)
    log_f = np.log(_BOOT_FACTORS)
    est = log_f[k] + np.clip(shift, -1, 1) * (log_f[1] - log_f[0])
    est = np.clip(est, log_f[0], log_f[-1])
    interval = [tuple(float(best[a] * math.exp(q)) for q in np.percentile(est[:, a], [16, 84])) for a in (0, 1)]
    return {"settings": settings, "interval": interval, "rel_std": [float(np.std(est[:, a])) for a in (0, 1)]}


def _add_interval(axis: dict, interval, rel_std, settings: dict) -> None:
    """One axis's bootstrap interval into its result, and the verdict it gives: "identified" needs the 68 %
    interval within :data:`INTERVAL_FACTOR` (and inside the bootstrap's factors of the best)."""
    axis["interval"], axis["rel_std"] = interval, rel_std
    if interval is None or interval[0] is None:
        axis["interval"] = None
        axis["why"] += (
            f"; no bootstrap interval: {settings['blocks']} block(s) of {settings['block_s']:g} s, "
            f"fewer than {BOOTSTRAP_MIN_BLOCKS}"
        )
        return
    lo, hi = interval
    at_edge = lo <= axis["value"] * _BOOT_FACTORS[0] * 1.0001 or hi >= axis["value"] * _BOOT_FACTORS[-1] * 0.9999
    text = (
        f"68 % interval {lo:.3g} .. {hi:.3g} kg m^2 (±{100 * rel_std:.0f} %, block bootstrap over "
        f"{settings['blocks']} blocks of {settings['block_s']:g} s)"
    )
    if axis["verdict"] == "identified" and (at_edge or hi / lo > INTERVAL_FACTOR):
        axis["verdict"] = "poorly determined"
        axis["why"] += (
            f"; {text}: wider than a factor {INTERVAL_FACTOR:g}; fly longer, or roll and pitch excitation "
            "(rate set-point steps or chirps, quadjax design)"
        )
    else:
        axis["why"] += f"; {text}"


def _search_axis(error, grid: np.ndarray, curve: np.ndarray) -> dict:
    """One axis's inertia: the best of ``grid`` refined by golden section between its neighbours, the range
    whose ``error`` stays within :data:`INERTIA_TOLERANCE` of the best (bisection in log), and the verdict."""
    lo, hi = float(grid[0]), float(grid[-1])
    k = int(np.argmin(curve))
    xs, ys = list(grid), list(curve)
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    for _ in range(12):  # golden-section search in log between the neighbours
        m1, m2 = a * (b / a) ** 0.382, a * (b / a) ** 0.618
        e1, e2 = error(m1), error(m2)
        xs += [m1, m2]
        ys += [e1, e2]
        a, b = (a, m2) if e1 < e2 else (m1, b)
    best = int(np.argmin(ys))
    x_best, e_best = float(xs[best]), float(ys[best])
    limit = e_best * (1 + INERTIA_TOLERANCE)
    rng, on_bound = [], False
    for side in (-1, 1):  # where the error crosses the limit on either side
        over = np.flatnonzero(((grid < x_best) if side < 0 else (grid > x_best)) & (curve > limit))
        if not over.size:
            rng.append(lo if side < 0 else hi)
            on_bound = True
            continue
        inside, outside = x_best, float(grid[over[-1] if side < 0 else over[0]])
        for _ in range(10):  # to a part in 1e3 of the grid's spacing
            mid = math.sqrt(inside * outside)
            inside, outside = (mid, outside) if error(mid) <= limit else (inside, mid)
        rng.append(math.sqrt(inside * outside))
    spread = f"errors within {100 * INERTIA_TOLERANCE:g} % of the best from {rng[0]:.3g} to {rng[1]:.3g} kg m^2"
    if on_bound:
        verdict = "not identified"
        why = (
            f"{spread}, a bound of the search: the closed loop does not determine it; fly roll and pitch "
            "excitation (rate set-point chirps, quadjax design)"
        )
    else:
        verdict, why = ("identified" if rng[1] / rng[0] <= 3 else "poorly determined"), spread
    return {
        "value": x_best,
        "rmse": e_best,
        "range": (float(rng[0]), float(rng[1])),
        "verdict": verdict,
        "why": why,
        "curve": {"inertia": [float(x) for x in grid], "rmse": [float(y) for y in curve]},
    }


def carries_closed_loop(log: FlightLog) -> bool:
    """Whether ``log`` has every signal of :data:`CLOSED_LOOP_SIGNALS`."""
    return all(getattr(log, f) is not None for f in CLOSED_LOOP_SIGNALS)


def in_time_ranges(logs: Sequence[FlightLog], time_ranges: Optional[Sequence[tuple]], *, per_log: bool = False) -> list:
    """The parts of ``logs`` inside ``time_ranges`` (``(lo, hi)`` or ``(log index, lo, hi)``, as identify's
    and evaluate's ``--time``), one log per range; every log whole where a log has no range. With ``per_log``,
    a list of parts for each log."""
    out = []
    for i, log in enumerate(logs):
        spans = ranges_of(time_ranges, i) if time_ranges else None
        out.append([log.slice_time(lo, hi) for lo, hi in spans] if spans else [log])
    return out if per_log else [part for parts in out for part in parts]


# --------------------------------------------------------------------------
# The log's controller signals
# --------------------------------------------------------------------------


def _as_list(logs, who: str) -> list:
    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    if not logs:
        raise ValueError(f"{who}: no log given")
    for log in logs:
        missing = [f for f in CLOSED_LOOP_SIGNALS if getattr(log, f) is None]
        if missing:
            raise LogError(
                f"{log.source}: missing {', '.join(missing)} for a closed-loop prediction: it needs the gyro, the "
                "attitude controller's set-point (controller.roll/pitch/yaw) and the on-board attitude it acts on "
                "(stateEstimate.roll/pitch/yaw)"
                + (f"; {log.meta['not_recorded']}" if log.meta.get("not_recorded") else "")
            )
    return logs


def _setup(logs, params, controller, horizon, stride, model, min_command, rate, who, stretches=None) -> tuple:
    """The windows of ``logs`` on the controller's grid: ``(windows, gains, step, horizon in samples, controller
    updates per sample)``; ``stretches`` (a list per log), where the caller has them on that grid already."""
    missing = [k for k in ("roll", "pitch", "trim", "pid", "dt", "settle") if k not in controller]
    if missing:
        raise ValueError(f"{who}: the controller lacks {missing}: pass what fit_controller returns")
    logs = _as_list(logs, who)
    model = _model(model)
    gains = AttitudePID(**controller["pid"])
    step = float(controller["dt"])
    H = int(round(horizon / step))
    if H < 1:
        raise ValueError(f"{who}: horizon = {horizon!r} s is shorter than one sample of {step:g} s")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"{who}: rate = {rate!r} Hz: expected the controller's update rate, > 0")
    substeps = max(1, int(round(rate * step)))
    thr = _threshold(params, model, min_command)
    keep = int(round(float(controller["settle"]) / step))
    if stretches is None:
        stretches = [_stretches(log, model, params, step, thr, gains) for log in logs]
    win = _windows(logs, stretches, thr, step, H, keep, stride or max(1, H // 4), who)
    return win, gains, step, H, substeps


def _check_terms(terms: Sequence[str]) -> tuple:
    terms = tuple(terms)
    if not terms or "P" not in terms or set(terms) - set(TERMS) or len(set(terms)) != len(terms):
        raise ValueError(
            f"terms = {terms!r}: expected distinct names from {TERMS} with 'P' among them (the proportional term "
            "carries the loop)"
        )
    return tuple(t for t in TERMS if t in terms)


def _model(model: Optional[Model]) -> Model:
    return (Model() if model is None else model).replace(motor_lag=False)


def _step(logs: list, dt: Optional[float]) -> float:
    if dt is None:
        dt = logs[0].sample_interval
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} s: expected a positive sample interval")
    return dt


def _threshold(params: Params, model: Model, min_command: Optional[float]) -> float:
    hover = float(np.max(np.asarray(hover_command(params, model.layout.num_rotors))))
    return 0.25 * hover if min_command is None else float(min_command)


def _clipped_integral(x: np.ndarray, step: float, limit: float) -> np.ndarray:
    """``∫x`` from zero at the first sample (trapezoids between the log's samples), clipped to ``±limit`` at
    every step as the firmware's integrator is."""
    out = np.empty_like(x)
    acc = np.zeros(x.shape[1:])
    out[0] = acc
    for k in range(1, len(x)):
        acc = np.clip(acc + 0.5 * (x[k] + x[k - 1]) * step, -limit, limit)
        out[k] = acc
    return out


def _stretches(log: FlightLog, model: Model, params: Params, step: float, thr: float, gains: AttitudePID) -> list:
    """Each flying stretch of ``log`` on the grid: the commands' roll/pitch torque, body rates, set-point and
    on-board attitude (rad), and the controller's states rebuilt from the stretch's start (deg, deg/s)."""
    out = []
    for _, lg, st, grid, cmds, w, rotor in segments([log], model, params, step, 0.0, None, False):
        tau = rotor_torque(model, params, rotor, w, st)[:, :2]
        sp = np.stack([np.interp(grid, lg.time, lg.att_setpoint[:, i]) for i in range(2)], axis=-1)
        att = np.stack([np.interp(grid, lg.time, lg.att_onboard[:, i]) for i in range(2)], axis=-1)
        for a, b in runs_of(cmds.min(axis=1) >= thr):
            if b - a < 3:
                continue
            e_att = np.degrees(sp[a:b] - att[a:b])
            i_att = _clipped_integral(e_att, st, gains.attitude_ilimit)
            e_rate = gains.attitude_kp * e_att + gains.attitude_ki * i_att - np.degrees(w[a:b, :2])
            i_rate = _clipped_integral(e_rate, st, gains.rate_ilimit)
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


def _terms(part: dict, ax: int, gains: AttitudePID) -> np.ndarray:
    """The rate loop's proportional, integral and derivative terms on one axis (firmware units)."""
    return np.column_stack(
        [
            gains.rate_kp * part["e_rate"][:, ax],
            gains.rate_ki * part["i_rate"][:, ax],
            gains.rate_kd * part["d_rate"][:, ax],
        ]
    )


def _windows(logs, stretches, thr, step, H, keep, stride, who) -> dict:
    """Every window of the logs' flying stretches (a list per log): the state at its start, the set-point from its
    start to its end, the rates over it."""
    names = ("w", "att", "i_att", "i_rate", "e_rate", "sp", "target", "t0", "log")
    win: dict = {k: [] for k in names}
    for li, per_log in enumerate(stretches):
        for p in per_log:
            for t in range(keep, len(p["w"]) - H, stride):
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


def _simulate(win, fit, gains: AttitudePID, inertia, step, H, substeps, hold) -> np.ndarray:
    """Roll and pitch rates over each window: the rigid body closed with the fitted controller (n, H, 2)."""
    h = step / substeps
    gain = np.array([fit[a]["gain"] for a in _AXES])  # (2, 3)
    const = np.array([fit[a]["constant"] for a in _AXES])
    trim = np.asarray(fit["trim"])
    w = win["w"][:, :2].copy()
    att = win["att"].copy()
    i_att, i_rate, e_prev = win["i_att"].copy(), win["i_rate"].copy(), win["e_rate"].copy()
    sp_all = win["sp"]
    out = np.empty((len(w), H, 2))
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
                acc = (tau - trim) / inertia  # held over the step, as the firmware's output is
                att = att + w * h + 0.5 * acc * h * h
                w = w + acc * h
            out[:, k] = w
    return out
