"""The fitted controller: the torque of the logged commands as the rate loop's terms."""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np

from quadjax.model import Model
from quadjax.params import Params
from quadjax.sysid.closed_loop.flights import as_list, flying_stretches, flying_threshold, grid_step, loop_model
from quadjax.sysid.closed_loop.pid import (
    AXES,
    CRAZYFLIE_PID,
    DEFAULT_TERMS,
    TERMS,
    AttitudePID,
    check_terms,
    rate_terms,
)
from quadjax.sysid.logs import FlightLog

__all__ = ["fit_controller", "fit_on_stretches"]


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
    terms = check_terms(terms)
    logs = as_list(logs, "fit_controller")
    model = loop_model(model)
    step = grid_step(logs, dt)
    thr = flying_threshold(params, model, min_command)
    return fit_on_stretches(
        logs, [flying_stretches(log, model, params, step, thr, gains) for log in logs], gains, terms, step, thr, settle
    )


def fit_on_stretches(
    logs: list, stretches: list, gains: AttitudePID, terms: tuple, step: float, thr: float, settle: float
) -> dict:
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
    for ax, name in enumerate(AXES):
        x = np.concatenate([rate_terms(p, ax, gains)[keep:, used] for p in rows])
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
