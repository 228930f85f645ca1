"""The roll and pitch inertia whose closed loop predicts a flight's own body rates best, and how well the flight
determines it (a block bootstrap)."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params
from quadjax.sysid.closed_loop.controller import fit_on_stretches, for_firmware
from quadjax.sysid.closed_loop.flights import (
    ACTUATION_DELAY,
    as_list,
    check_firmware,
    flying_stretches,
    flying_threshold,
    grid_step,
    loop_model,
    setup_windows,
    simulate,
    with_setpoint,
)
from quadjax.sysid.closed_loop.mellinger import attitude_loop
from quadjax.sysid.closed_loop.pid import CRAZYFLIE_PID, DEFAULT_TERMS, AttitudePID, check_terms
from quadjax.sysid.logs import FlightLog

__all__ = [
    "LOSSES",
    "BOOTSTRAP_BLOCK",
    "BOOTSTRAP_MIN_BLOCKS",
    "BOOTSTRAP_RESAMPLES",
    "BOOT_FACTORS",
    "INERTIA_TOLERANCE",
    "INTERVAL_FACTOR",
    "add_interval",
    "bootstrap",
    "closed_loop_inertia",
    "search_axes",
]

#: How :func:`closed_loop_inertia` weighs the windows. ``"l1"`` (the default): the mean over the windows of each
#: window's RMS error over the horizon, so a window's weight does not grow with its own error; ``"l2"``: the RMSE
#: over every window and step, where the few windows the model explains worst carry the value. On NanoBench's fast
#: figure-8, 7 of its 412 windows (a motor at full command in each, the flight's most aggressive seconds) move
#: the l2 inertia from 1.15e-5 to 1.68e-5 (measured without the actuation delay, where the l1 value is 1.36e-5; with
#: it, l2 1.83e-5 and l1 1.58e-5, ``docs/nanobench.md``).
LOSSES = ("l1", "l2")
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
BOOT_FACTORS = np.geomspace(0.5, 2.0, 41)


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
    gains: Optional[AttitudePID] = None,
    terms: Sequence[str] = DEFAULT_TERMS,
    rate: float = 500.0,
    settle: float = 0.5,
    loss: str = "l1",
    firmware: str = "pid",
    delay: float = ACTUATION_DELAY,
) -> dict:
    """The roll and pitch inertia whose closed loop predicts the logs' own body rates best.

    The indirect approach to closed-loop identification: the controller is fitted on ``logs``
    (:func:`fit_controller`), then each axis's inertia is the one that makes the rigid body closed with it
    predict the measured rates ``horizon`` seconds ahead best on the same flights (by ``loss``, one of
    :data:`LOSSES`: the mean of each window's RMS error by default, the RMSE over all windows with ``"l2"``),
    searched on ``points`` values spaced evenly in log between ``bounds`` (kg m²) and
    refined between the best one's neighbours. The set-point comes from outside the loop, so the
    controller's answer to the noise does not bias the value as it biases a regression on the commands.
    The torque per command is ``params``' thrust law's: the inertia scales with it. ``firmware`` is the attitude
    controller that flew the logs (:func:`~quadjax.sysid.closed_loop.controller.which_firmware` tells): with
    ``"mellinger"`` its set-point is rebuilt (:mod:`~quadjax.sysid.closed_loop.mellinger`) and its loop fitted
    and closed, the controller carrying ``"firmware"``. ``gains`` default to the firmware's own
    (:data:`CRAZYFLIE_PID`, or :func:`~quadjax.sysid.closed_loop.mellinger.attitude_loop`). The body feels the
    controller's torque ``delay`` seconds late (:data:`~quadjax.sysid.closed_loop.flights.ACTUATION_DELAY`, the
    motors' response; a whole number of the controller's updates), which the controller carries.

    How well the logs determine it: a block bootstrap (:data:`BOOTSTRAP_BLOCK` s of each flight resampled,
    :data:`BOOTSTRAP_RESAMPLES` times, a fixed seed), whose spread matches that of the inertia identified from
    independent flights (``tests/test_closed_loop.py``).

    Returns ``{"Ixx": {...}, "Iyy": {...}, "controller", "windows", "horizon_s", "bootstrap"}``, per axis
    ``"value"`` (kg m²), ``"rmse"`` (rad/s, that axis at the value, over every window and step), ``"loss"``
    (the minimised ``loss`` there, rad/s), ``"interval"`` (the bootstrap's 68 %
    interval, kg m², or None with fewer than :data:`BOOTSTRAP_MIN_BLOCKS` blocks), ``"rel_std"`` (its
    standard deviation, relative), ``"range"`` (the inertia whose error is within :data:`INERTIA_TOLERANCE`
    of the best: what the logs cannot tell apart), ``"curve"`` (the searched values and their errors) and
    ``"verdict"``: ``"identified"`` (the range inside the bounds and within a factor 3, the interval within
    :data:`INTERVAL_FACTOR`), ``"poorly determined"`` (wider: fly longer or with roll and pitch excitation)
    or ``"not identified"`` (the range reaches a bound: fly roll and pitch excitation), with ``"why"``;
    ``"bootstrap"`` its settings and the number of blocks; ``"loss"`` the name of the loss.

    Raises:
      LogError: a log with no gyro, attitude set-point or on-board attitude.
      ValueError: bounds that are not 0 < low < high, fewer than 5 points, a ``loss`` not in :data:`LOSSES`, or the
        conditions of
        :func:`fit_controller` and :func:`closed_loop_prediction`.
    """
    lo, hi = (float(b) for b in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"closed_loop_inertia: bounds = {bounds!r} kg m^2: expected 0 < low < high")
    if not (isinstance(points, int) and points >= 5):
        raise ValueError(f"closed_loop_inertia: points = {points!r}: expected an integer >= 5")
    if loss not in LOSSES:
        raise ValueError(f"closed_loop_inertia: loss = {loss!r}: expected one of {LOSSES}")
    terms = check_terms(terms)
    if check_firmware(firmware) == "mellinger":
        logs = [with_setpoint(log, firmware) for log in ([logs] if isinstance(logs, FlightLog) else list(logs))]
    if gains is None:
        gains = CRAZYFLIE_PID if firmware == "pid" else attitude_loop()
    logs = as_list(logs, "closed_loop_inertia")
    model = loop_model(model)
    step = grid_step(logs, dt)
    thr = flying_threshold(params, model, min_command)
    stretches = [
        flying_stretches(log, model, params, step, thr, gains) for log in logs
    ]  # once, for the fit and the windows
    fit = fit_on_stretches(logs, stretches, gains, terms, step, thr, settle, delay)
    if firmware == "mellinger":  # no constant: the flight's own balance is the plant's (flights.simulate)
        fit = {**for_firmware(fit, "mellinger"), "pid": fit["pid"]}
    win, gains, step, H, substeps = setup_windows(
        logs, params, fit, horizon, stride, model, min_command, rate, "closed_loop_inertia", stretches
    )

    def window_errors(inertia: np.ndarray) -> np.ndarray:
        """(B, windows, 2) for (B, 2) inertias: each window's squared error, summed over the horizon."""
        with np.errstate(over="ignore", invalid="ignore"):
            e = simulate(win, fit, gains, inertia, step, H, substeps, False) - win["target"][..., :2]
            return np.stack([np.sum(np.where(np.isfinite(x), x, np.inf) ** 2, axis=1) for x in e])

    def window_losses(inertia: np.ndarray) -> np.ndarray:  # (B, windows, 2): what the loss averages over windows
        sse = window_errors(inertia)
        return np.sqrt(sse / H) if loss == "l1" else sse

    def errors(inertia: np.ndarray) -> np.ndarray:  # (B, 2): the loss, rad/s
        mean = np.stack([np.mean(x, axis=0) for x in window_losses(inertia)])
        return mean if loss == "l1" else np.sqrt(mean / H)

    grid = np.geomspace(lo, hi, points)
    curve = errors(np.repeat(grid[:, None], 2, axis=1))  # (points, 2)
    out: dict = {"controller": fit, "windows": int(len(win["w"])), "horizon_s": H * step, "loss": loss}
    out["Ixx"], out["Iyy"] = search_axes(errors, grid, curve)
    best = np.array([out["Ixx"]["value"], out["Iyy"]["value"]])
    rmse = np.sqrt(np.mean(window_errors(best[None])[0], axis=0) / H)
    for ax, name in enumerate(("Ixx", "Iyy")):
        out[name]["rmse"] = float(rmse[ax])
    boot = bootstrap(win, window_losses, best)
    out["bootstrap"] = boot["settings"]
    for ax, name in enumerate(("Ixx", "Iyy")):
        add_interval(out[name], boot["interval"][ax], boot["rel_std"][ax], boot["settings"])
    return out


def bootstrap(win: dict, window_losses, best: np.ndarray) -> dict:
    """A block bootstrap of each axis's inertia: every window's loss (``window_losses(inertia)``, (B, windows, 2)
    for (B, 2) inertias, whose mean the fit minimises) at :data:`BOOT_FACTORS` times ``best`` (every factor and
    both axes in one pass), summed per block of :data:`BOOTSTRAP_BLOCK` s of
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
    sse = window_losses(best[None, :] * BOOT_FACTORS[:, None])  # (factors, windows, 2)
    per_block = np.stack(
        [np.bincount(block, weights=sse[g, :, a], minlength=nb) for g in range(len(sse)) for a in (0, 1)]
    )
    per_block = per_block.reshape(len(sse), 2, nb)
    count = np.bincount(block, minlength=nb).astype(float)
    draws = np.random.default_rng(0).integers(0, nb, (BOOTSTRAP_RESAMPLES, nb))
    weights = np.zeros((BOOTSTRAP_RESAMPLES, nb))
    np.add.at(weights, (np.repeat(np.arange(BOOTSTRAP_RESAMPLES), nb), draws.ravel()), 1.0)
    curves = np.einsum("gab,rb->rag", per_block, weights) / (weights @ count)[:, None, None]  # (resamples, 2, factors)
    k = np.clip(np.argmin(curves, axis=-1), 1, len(BOOT_FACTORS) - 2)
    y0, y1, y2 = (np.take_along_axis(curves, (k + d)[..., None], axis=-1)[..., 0] for d in (-1, 0, 1))
    curvature = y0 - 2 * y1 + y2
    shift = np.where(curvature > 0, 0.5 * (y0 - y2) / np.where(curvature > 0, curvature, 1.0), 0.0)
    log_f = np.log(BOOT_FACTORS)
    est = log_f[k] + np.clip(shift, -1, 1) * (log_f[1] - log_f[0])
    est = np.clip(est, log_f[0], log_f[-1])
    interval = [tuple(float(best[a] * math.exp(q)) for q in np.percentile(est[:, a], [16, 84])) for a in (0, 1)]
    return {"settings": settings, "interval": interval, "rel_std": [float(np.std(est[:, a])) for a in (0, 1)]}


def add_interval(axis: dict, interval, rel_std, settings: dict) -> None:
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
    at_edge = lo <= axis["value"] * BOOT_FACTORS[0] * 1.0001 or hi >= axis["value"] * BOOT_FACTORS[-1] * 0.9999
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


def search_axes(errors, grid: np.ndarray, curves: np.ndarray) -> list[dict]:
    """Each axis's inertia: the best of ``grid`` refined by golden section between its neighbours, the range whose
    error stays within :data:`INERTIA_TOLERANCE` of the best (bisection in log), and the verdict (:func:`_search`).
    The two axes are searched side by side: every step's values of both go to one call of ``errors`` ((B, 2)
    inertias to their (B, 2) losses; each axis's loss depends on its own inertia alone, so the result is each
    axis's search run by itself). ``curves`` (points, 2): ``grid``'s losses."""
    searches = [_search(grid, curves[:, ax]) for ax in range(2)]
    asks: list = [next(s) for s in searches]
    results: list = [None, None]
    idle = float(grid[len(grid) // 2])  # what an axis whose search has ended is simulated at, unread
    while any(r is None for r in results):
        batch = np.full((max(len(a) for a in asks if a is not None), 2), idle)
        for ax, a in enumerate(asks):
            if a is not None:
                batch[: len(a), ax] = a
        got = errors(batch)
        for ax, a in enumerate(asks):
            if a is None:
                continue
            try:
                asks[ax] = searches[ax].send([got[i, ax] for i in range(len(a))])
            except StopIteration as stop:
                asks[ax], results[ax] = None, stop.value
    return results


def _search(grid: np.ndarray, curve: np.ndarray):
    """One axis's search (:func:`search_axes`) as a generator: it yields the inertias whose errors it needs next
    (a list), is sent their errors, and returns the result."""
    lo, hi = float(grid[0]), float(grid[-1])
    k = int(np.argmin(curve))
    xs, ys = list(grid), list(curve)
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    for _ in range(12):  # golden-section search in log between the neighbours
        m1, m2 = a * (b / a) ** 0.382, a * (b / a) ** 0.618
        e1, e2 = yield [m1, m2]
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
            (e_mid,) = yield [mid]
            inside, outside = (mid, outside) if e_mid <= limit else (inside, mid)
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
        "loss": e_best,
        "range": (float(rng[0]), float(rng[1])),
        "verdict": verdict,
        "why": why,
        "curve": {"inertia": [float(x) for x in grid], "loss": [float(y) for y in curve]},
    }
