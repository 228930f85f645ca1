"""Roll and pitch inertia from a closed-loop flight by prediction error: Euler's equation with a noise model.

In closed loop the controller answers every torque the model lacks (gusts, the rotors' unmodelled moments,
vibration), so the commanded torque is correlated with the error of Euler's equation and ordinary least
squares is biased: on the NanoBench figure-8s it puts the roll and pitch inertia at 4–8e-5 kg m², two to
five times the pendulum's value. The standard remedy with logged set-points, instrumental variables, fails
there: the set-points carry no power where the torque drives the body (2–10 Hz).

The prediction-error method (Ljung, *System Identification*, 2nd ed., §7 and §16.4) needs no instrument.
Per axis, with the torque of the commands ``d`` samples before the angular acceleration it explains,

    ω̇(t) = τ(t − d) / I + V · v_body(t) + c + e(t),     e(t) = a₁ e(t − 1) + … + a_p e(t − p) + ε(t),

the error ``e`` is coloured (it is the lacking torques, and the controller's answer to them), and the
innovation ``ε`` is white. Everything in the regressors happened before ``t``, so ``ε(t)`` is uncorrelated
with them even in closed loop, and least squares on both sides filtered by ``A(q) = 1 − Σ a_k q⁻ᵏ`` is
consistent once ``A`` whitens the error (iterative generalised least squares: fit, model the residuals as
autoregressive, filter, fit again). The motor lag and the delay are chosen the same way, as the pair whose
innovations are smallest (:func:`prediction_error_estimate`). ``ω̇`` is the backward difference of the gyro,
so it too holds nothing after ``t``.

Measured on the NanoBench figure-8s (``docs/nanobench.md``): the three flights pick the same lag, and the
inertia comes out within 20 % across them where least squares spreads over a factor 2.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import jax.numpy as jnp
import numpy as np

from quadjax.model import Model
from quadjax.params import Params, hover_command
from quadjax.sysid.equation_error import body_velocity, rotor_torque, runs_of, segments
from quadjax.sysid.logs import FlightLog

__all__ = [
    "PEM_DELAYS",
    "PEM_LAGS",
    "PEM_ORDER",
    "ar_least_squares",
    "prediction_error_estimate",
]

#: Motor time constants tried (s).
PEM_LAGS = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06)
#: Command delays tried, in samples of the log (at least one: the torque must precede what it explains).
PEM_DELAYS = (1, 2, 3, 4)
#: Order of the autoregressive noise model: at 100 Hz, 0.2 s of memory (orders 10 and 20 agree within 10 %
#: on NanoBench; 5 is too few and leaves part of the bias).
PEM_ORDER = 20


def ar_least_squares(
    ys: Sequence[np.ndarray], xs: Sequence[np.ndarray], order: int = PEM_ORDER, iterations: int = 8
) -> dict:
    """``y = X β + e`` with ``e`` autoregressive of ``order``, by iterated generalised least squares.

    Args:
      ys: per stretch of data, (n,) outputs.
      xs: per stretch, (n, k) regressors (the same k in every stretch).
      order: the autoregression's order p (each stretch needs more than p + k samples).
      iterations: fit, residuals' autoregression, filter both sides, fit again; this many times.

    Returns ``{"beta", "std", "ar", "innovation_rms", "ols", "samples"}``: the coefficients with their standard
    errors from the whitened fit, the autoregression ``a_1 … a_p``, the innovations' RMS, ordinary least squares'
    coefficients for comparison, and how many whitened samples the fit used.

    Raises:
      ValueError: stretches of mismatched shapes, too short for ``order``, or regressors without rank.
    """
    ys = [np.asarray(y, float) for y in ys]
    xs = [np.asarray(x, float) for x in xs]
    if not ys or len(ys) != len(xs) or any(x.ndim != 2 or len(x) != len(y) for x, y in zip(xs, ys)):
        raise ValueError("ar_least_squares: expected as many (n,) outputs as (n, k) regressors, with equal n")
    if order < 0 or int(order) != order:
        raise ValueError(f"ar_least_squares: order = {order!r}, expected a whole number >= 0")
    k = xs[0].shape[1]
    keep = [(y, x) for y, x in zip(ys, xs) if len(y) > order + k]
    if not keep:
        raise ValueError(f"ar_least_squares: no stretch longer than order + regressors = {order + k} samples")
    ys, xs = [y for y, _ in keep], [x for _, x in keep]

    def solve(y: np.ndarray, x: np.ndarray) -> np.ndarray:
        beta, _, rank, _ = np.linalg.lstsq(x, y, rcond=None)
        if rank < k:
            raise ValueError(f"ar_least_squares: the regressors have rank {rank} < {k} (a column without data)")
        return beta

    ols = beta = solve(np.concatenate(ys), np.concatenate(xs))
    a = np.zeros(order)
    for _ in range(iterations if order else 0):
        a = _autoregression([y - x @ beta for y, x in zip(ys, xs)], order)
        beta = solve(np.concatenate([_whiten(y, a) for y in ys]), np.concatenate([_whiten(x, a) for x in xs]))
    yf = np.concatenate([_whiten(y, a) for y in ys])
    xf = np.concatenate([_whiten(x, a) for x in xs])
    eps = yf - xf @ beta
    s2 = float(eps @ eps) / max(1, len(yf) - k)
    cov = s2 * np.linalg.pinv(xf.T @ xf)
    return {
        "beta": beta,
        "std": np.sqrt(np.maximum(np.diag(cov), 0.0)),
        "ar": a,
        "innovation_rms": math.sqrt(s2),
        "ols": ols,
        "samples": int(len(yf)),
    }


def _lagged(e: np.ndarray, order: int) -> np.ndarray:
    """(n - p, p) rows ``e(t-1) … e(t-p)`` for ``t = p … n-1``."""
    win = np.lib.stride_tricks.sliding_window_view(e, order + 1, axis=0)  # (n - p, ..., p + 1)
    return np.moveaxis(win[..., :-1][..., ::-1], -1, 1)


def _autoregression(residuals: Sequence[np.ndarray], order: int) -> np.ndarray:
    """``a_1 … a_p`` of ``e(t) = Σ a_k e(t - k) + ε(t)``, least squares over every stretch."""
    rows = np.concatenate([_lagged(e, order) for e in residuals])
    target = np.concatenate([e[order:] for e in residuals])
    return np.linalg.lstsq(rows, target, rcond=None)[0]


def _whiten(x: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``A(q) x``: ``x(t) − Σ a_k x(t − k)`` for ``t = p … n-1`` (along the first axis)."""
    p = len(a)
    if p == 0:
        return x
    past = _lagged(x, p)  # (n - p, p) or (n - p, p, k)
    return x[p:] - np.tensordot(past, a, axes=([1], [0]))


def prediction_error_estimate(
    logs: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    model: Optional[Model] = None,
    dt: Optional[float] = None,
    lags: Sequence[float] = PEM_LAGS,
    delays: Sequence[int] = PEM_DELAYS,
    order: int = PEM_ORDER,
    iterations: int = 8,
    time_ranges: Optional[Sequence[tuple]] = None,
    min_command: Optional[float] = None,
    min_stretch: float = 3.0,
) -> dict:
    """Roll and pitch inertia of closed-loop flights by prediction error (see the module's docstring).

    The rotor torque comes from the logged commands through ``params``' thrust law and ``model``'s layout
    behind a first-order motor lag (each of ``lags``, s), taken ``delays`` samples before the backward
    difference of the gyro; the gyroscopic coupling uses ``params``' inertia; the body velocity (where the log
    has velocity and attitude) enters as a rotor-drag moment and a constant per axis as the trim, both fitted
    alongside. Only flying stretches (every command at least ``min_command``, default a quarter of the hover
    command) of at least ``min_stretch`` seconds are used.

    Returns ``{"Ixx": e, "Iyy": e}`` with ``e = {"value", "verdict", "std", "least_squares", "lag", "delay",
    "innovation_rms", "order", "samples", "unit"}``: ``value`` from the whitened fit at the (lag, delay) with the
    smallest innovations (one pair for both axes: the product of their innovations' RMS), ``std`` its standard error, ``least_squares`` the unwhitened fit's value at the same
    lag and delay (the closed-loop bias is their difference), ``delay`` in seconds. ``verdict`` is
    ``"identified"``, or says why not and what to fly: a whitened value above least squares' (feedback biases
    least squares upwards, so the noise model then explains the torque's share away; measured on NanoBench's
    straight ramp, the one flight of ten where this happens and the estimate is 15 times the band estimate's).
    A flight with too little excitation can also fail without that sign (``tests/test_prediction_error.py``):
    compare with :func:`quadjax.sysid.equation_error.band_estimate`.

    Raises:
      ValueError: empty grids, a delay below one sample, or no flying stretch long enough in a log with a gyro.
    """
    logs = [logs] if isinstance(logs, FlightLog) else list(logs)
    model = Model() if model is None else model
    if not len(lags) or not len(delays):
        raise ValueError("prediction_error_estimate: lags and delays need at least one value each")
    if min(lags) < 0:
        raise ValueError(f"prediction_error_estimate: lags = {tuple(lags)!r} s, expected >= 0")
    if any(int(d) != d or d < 1 for d in delays):
        raise ValueError(
            f"prediction_error_estimate: delays = {tuple(delays)!r} samples, expected whole numbers >= 1 (the "
            "torque must come before the acceleration it explains, or the controller's answer leaks in)"
        )
    hover = float(np.max(np.asarray(hover_command(params, model.layout.num_rotors))))
    thr = 0.25 * hover if min_command is None else min_command
    ixx, iyy, izz = (float(v) for v in np.asarray(params.inertia))
    best: dict = {}  # the (lag, delay) with the smallest innovations: its fits
    for lag in sorted(float(x) for x in lags):
        lagged = params.replace(tau_up=jnp.full_like(params.tau_up, lag), tau_down=jnp.full_like(params.tau_down, lag))
        m = model.replace(motor_lag=lag > 0)
        stretches = []  # per flying stretch: (step, rates, rotor torque, body velocity (n, 0 or 2)), once per lag
        for _, log, step, grid, cmds, w, rotor in segments(logs, m, lagged, dt, 0.0, time_ranges, False):
            tau = rotor_torque(m, lagged, rotor, w, step)
            v = body_velocity(log, grid)
            v = np.zeros((len(grid), 0)) if v is None else v[:, :2]
            for a, b in runs_of(cmds.min(axis=1) >= thr):
                if (b - a) * step >= min_stretch:
                    stretches.append((step, w[a:b], tau[a:b], v[a:b]))
        for d in (int(x) for x in delays):
            rows = {"Ixx": ([], []), "Iyy": ([], [])}
            for step, wa, ta, va in stretches:
                acc = np.diff(wa, axis=0)[d - 1 :] / step  # ω̇ at t = d ... n - 1 of the stretch, backward differences
                p_, q_, r_ = wa[d - 1 : -1].T  # rates one sample before
                ones = np.ones((len(acc), 1))
                for ax, (name, coupling) in enumerate((("Ixx", (iyy - izz) * q_ * r_), ("Iyy", (izz - ixx) * p_ * r_))):
                    torque = ta[: len(ta) - d, ax] + coupling
                    rows[name][0].append(acc[:, ax])
                    rows[name][1].append(np.column_stack([torque, va[d:], ones]))
            try:
                fits = {name: ar_least_squares(ys, xs, order, iterations) for name, (ys, xs) in rows.items() if ys}
            except ValueError:
                continue
            if set(fits) != {"Ixx", "Iyy"}:
                continue
            # One lag and delay for both axes (the same motors and streams): the smallest innovations of the two.
            score = sum(math.log(f["innovation_rms"]) for f in fits.values())
            if not best or score < best["score"]:
                best = {"score": score, "fits": fits, "lag": lag, "delay": d * stretches[0][0]}
    if not best:
        raise ValueError(
            f"prediction_error_estimate: no flying stretch of at least {min_stretch:g} s (commands above "
            f"{thr:.4g} {params.command_unit}) in a log with a gyro"
        )
    out = {}
    lag, delay = best["lag"], best["delay"]
    for name, fit in best["fits"].items():
        g, sg = float(fit["beta"][0]), float(fit["std"][0])
        value = 1.0 / g if g > 0 else float("inf")
        ls = 1.0 / float(fit["ols"][0]) if fit["ols"][0] > 0 else float("inf")
        verdict = "identified"
        if not (0 < value <= ls):
            verdict = (
                f"not identified: the whitened fit puts {name} at {value:.3g} kg m^2, above least squares' {ls:.3g}; "
                "feedback biases least squares upwards, so the noise model has taken the torque's share (as on a "
                "flight that barely excites roll and pitch): fly a manoeuvre that does (quadjax design)"
            )
        out[name] = {
            "value": value,
            "verdict": verdict,
            "std": value * sg / abs(g) if g > 0 else float("inf"),
            "least_squares": ls,
            "lag": lag,
            "delay": delay,
            "innovation_rms": fit["innovation_rms"],
            "order": order,
            "samples": fit["samples"],
            "unit": "kg m^2",
        }
    return out
