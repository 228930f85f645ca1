"""How far ahead the logged commands can predict the body rates at all: the best linear predictor, held out.

``quadjax evaluate`` says whether a parameter set beats persistence and zero rates. When none does, two
explanations remain: the model lacks something, or the logs do not carry what a prediction needs (streams
logged apart, a torque the commands do not show). :func:`rate_predictability` tells them apart. Per axis and
per step ``h`` of the horizon it fits, on the training flights, the best *linear* predictor of the body rate
``ω(t + h)`` from what a simulation driven by the logged commands would have at hand:

* ``rates``: the rates measured over ``history`` seconds before the window, the body velocity and a
  constant (an autoregressive predictor: the controller's hold on the rates, the rotor-drag moment, the trim);
* ``rates_and_torque``: the same plus the torque of the logged commands (through ``params``' thrust law and
  layout, no motor lag: the predictor's taps are the lag and any delay) from ``history`` seconds before the
  window up to ``t + h - 1``: causal, nothing after the step it predicts;

and judges them on the test flights with the RMSE of :func:`quadjax.sysid.evaluate` (the vector norm over
roll, pitch and yaw, over every step of the horizon), beside the two baselines. ``rates_and_torque`` contains
every model linear in the logged torque and the rates (a rigid body behind any motor lag, delay, rate damping
and rotor-drag moment, linearised), so it is a reference for what a model can reach on those flights, not a
model of the vehicle: its taps are free, and on closed-loop flights they also carry the controller's answer
to the rates (a torque that turns with the rate it answers), which no physical model uses.

Measured on NanoBench (``docs/nanobench.md``): fitted on the three figure-8s, it predicts the seven other
flights 0.2 s ahead 32 % better than persistence, where the physical sets reach 12–14 %; the logs carry more
than the physical models take from them.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params, hover_command
from quadjax.sysid.equation_error import body_velocity, rotor_torque, runs_of, segments
from quadjax.sysid.logs import FlightLog

__all__ = ["PREDICTORS", "rate_errors", "rate_predictability"]

#: The reported predictions, baselines first.
PREDICTORS = ("persistence", "zero_rates", "rates", "rates_and_torque")


def rate_predictability(
    train: FlightLog | Sequence[FlightLog],
    test: FlightLog | Sequence[FlightLog],
    params: Params,
    *,
    horizon: float = 0.2,
    history: float = 0.1,
    stride: Optional[int] = None,
    dt: Optional[float] = None,
    model: Optional[Model] = None,
    min_command: Optional[float] = None,
    ridge: float = 1e-8,
) -> dict:
    """Fit the linear rate predictors of the module's docstring on ``train``, judge them on ``test``.

    Windows start every ``stride`` samples (default a quarter of the horizon) inside each flying stretch
    (every command at least ``min_command``, default a quarter of ``params``' hover command), with ``history``
    seconds of log before them, every log on one grid of ``dt`` (default: the first training log's median
    sample interval). ``ridge`` (relative to each column's variance) keeps the normal equations
    regular; it moves no digit that matters.

    Returns ``{"rmse": {name: rad/s}, "per_axis": {name: [roll, pitch, yaw]}, "curve": {name: (H,)},
    "horizon_s", "step_s", "windows": {"train", "test"}}`` for ``name`` in :data:`PREDICTORS`: ``rmse`` is
    ``sqrt(mean |ω_pred − ω_meas|²)`` over every test window and step, as ``quadjax evaluate``'s
    ``gyro_rmse``; ``curve`` the same at each step.

    Raises:
      ValueError: a horizon or history shorter than one sample, a ridge that is not positive, no training or
        test log, or no window
        (flying stretches shorter than ``history + horizon``) in the training or test flights.
    """
    train = [train] if isinstance(train, FlightLog) else list(train)
    test = [test] if isinstance(test, FlightLog) else list(test)
    model = (Model() if model is None else model).replace(motor_lag=False)
    hover = float(np.max(np.asarray(hover_command(params, model.layout.num_rotors))))
    thr = 0.25 * hover if min_command is None else min_command
    if not train or not test:
        raise ValueError("rate_predictability: needs at least one training and one test log")
    if not (math.isfinite(ridge) and ridge > 0):
        raise ValueError(
            f"rate_predictability: ridge = {ridge!r}: expected > 0 (it keeps the normal equations regular)"
        )
    if dt is None:  # the first training log's sample interval, on one grid for every log
        dt = train[0].sample_interval
    H, P = int(round(horizon / dt)), int(round(history / dt))
    if H < 1 or P < 1:
        raise ValueError(
            f"rate_predictability: horizon = {horizon!r} s and history = {history!r} s need at least one "
            f"sample each of {dt:g} s"
        )
    tr, te = (
        _windows(logs, model, params, dt, H, P, stride, thr, name)
        for name, logs in (("training", train), ("test", test))
    )
    pred = {
        "persistence": np.broadcast_to(te["rates"][:, :1], te["target"].shape),
        "zero_rates": np.zeros_like(te["target"]),
        "rates": np.zeros_like(te["target"]),
        "rates_and_torque": np.zeros_like(te["target"]),
    }
    for ax in range(3):
        base_tr = np.column_stack([tr["rates"][..., ax], tr["vel"], np.ones(len(tr["vel"]))])
        base_te = np.column_stack([te["rates"][..., ax], te["vel"], np.ones(len(te["vel"]))])
        for h in range(1, H + 1):
            y = tr["target"][:, h - 1, ax]
            pred["rates"][:, h - 1, ax] = base_te @ _ridge(base_tr, y, ridge)
            xtr = np.column_stack([base_tr, tr["torque"][:, : P + h, ax]])
            xte = np.column_stack([base_te, te["torque"][:, : P + h, ax]])
            pred["rates_and_torque"][:, h - 1, ax] = xte @ _ridge(xtr, y, ridge)
    out = rate_errors(pred, te["target"])
    out.update(horizon_s=H * dt, step_s=dt, windows={"train": len(tr["vel"]), "test": len(te["vel"])})
    return out


def rate_errors(predictions: dict, target: np.ndarray) -> dict:
    """Each prediction's error against ``target`` (windows, steps, 3 axes), as ``quadjax evaluate`` measures its
    ``gyro_rmse``: ``{"rmse": {name: the vector norm over the axes, RMS over every window and step},
    "per_axis": {name: [roll, pitch, yaw]}, "curve": {name: (steps,) the same per step}}``."""
    out: dict = {"rmse": {}, "per_axis": {}, "curve": {}}
    for name, pred in predictions.items():
        e2 = (pred - target) ** 2
        out["rmse"][name] = float(np.sqrt(np.mean(e2.sum(axis=-1))))
        out["per_axis"][name] = [float(v) for v in np.sqrt(np.mean(e2, axis=(0, 1)))]
        out["curve"][name] = np.sqrt(np.mean(e2.sum(axis=-1), axis=0))
    return out


def _ridge(x: np.ndarray, y: np.ndarray, ridge: float) -> np.ndarray:
    """Least squares with a ridge relative to each column's second moment (the constant's too)."""
    scale = np.sqrt(np.mean(x * x, axis=0)) + 1e-300
    xs = x / scale
    beta = np.linalg.solve(xs.T @ xs + ridge * len(xs) * np.eye(x.shape[1]), xs.T @ y)
    return beta / scale


def _windows(logs, model, params, dt, H, P, stride, thr, name) -> dict:
    """Every window of the logs' flying stretches: rates over the history (most recent first), the torque from
    the history's start to the horizon's end, the body velocity at the start and the rates over the horizon."""
    rates, torque, vel, target = [], [], [], []
    for _, log, step, grid, cmds, w, rotor in segments(logs, model, params, dt, 0.0, None, False):
        tau = rotor_torque(model, params, rotor, w, step)
        v = body_velocity(log, grid)
        v = np.zeros((len(grid), 2)) if v is None else v[:, :2]
        for a, b in runs_of(cmds.min(axis=1) >= thr):
            for t in range(a + P, b - H, stride or max(1, H // 4)):
                rates.append(w[t - P + 1 : t + 1][::-1])
                torque.append(tau[t - P : t + H])
                vel.append(v[t])
                target.append(w[t + 1 : t + H + 1])
    if not target:
        raise ValueError(
            f"rate_predictability: no window in the {name} flights (flying stretches with commands above {thr:.4g} "
            f"of at least history + horizon = {(P + H) * dt:g} s, in logs with a gyro)"
        )
    return {
        "rates": np.array(rates),
        "torque": np.array(torque),
        "vel": np.array(vel),
        "target": np.array(target),
    }
