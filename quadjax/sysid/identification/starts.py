"""Where each window starts: the measured state at a sample, from local fits over its neighbours."""

from __future__ import annotations

from typing import Optional

import numpy as np

from quadjax import rotations as rot
from quadjax.sysid.logs import FlightLog

__all__ = ["local_fit", "starts_from_angles", "state_at"]


def starts_from_angles(log: FlightLog) -> bool:
    """A log without quaternions whose windows can start from its angles (:func:`quadjax.sysid.logs.euler_estimate`)."""
    return log.quat is None and (log.acc_world is not None or (log.roll is not None and log.pitch is not None))


def local_fit(t: np.ndarray, y: np.ndarray, k: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Value and slope at sample k of a quadratic least-squares fit over samples k-h..k+h."""
    lo, hi = max(0, k - h), min(len(t), k + h + 1)
    tt = t[lo:hi] - t[k]
    if hi - lo < 3:
        return y[k], np.zeros_like(y[k])
    a = np.stack([np.ones_like(tt), tt, tt * tt], axis=-1)
    coef, *_ = np.linalg.lstsq(a, y[lo:hi].reshape(hi - lo, -1), rcond=None)
    shape = y.shape[1:]
    return coef[0].reshape(shape), coef[1].reshape(shape)


def state_at(
    meas: dict,
    grid: np.ndarray,
    k: int,
    h_angle: Optional[np.ndarray],
    h_fast: int,
    h_pos: int,
    rotor: Optional[np.ndarray],
) -> dict:
    """The measured state at grid sample k of resampled signals ``meas`` (local fits over neighbouring samples):
    ``omega``, ``pos``, ``vel``, ``quat``, and ``rotor`` where measured rotor speeds are the commands."""
    st = {}
    if "euler" in meas:  # attitude and body rates from the angles and their slopes
        fits = [local_fit(grid, meas["euler"][:, i], k, int(h_angle[i])) for i in range(3)]
        e0, de = np.array([f[0] for f in fits]), np.array([f[1] for f in fits])
        q0 = np.asarray(rot.euler_to_quat(e0), float)
        w_euler = np.asarray(rot.body_rates_matrix(e0), float) @ de
    if "gyro" in meas:
        st["omega"] = local_fit(grid, meas["gyro"], k, h_fast)[0]
    elif "euler" in meas:
        st["omega"] = w_euler
    else:
        st["omega"] = np.zeros(3)
    if "pos" in meas:
        st["pos"], v_fit = local_fit(grid, meas["pos"], k, h_pos)
    else:
        st["pos"], v_fit = np.zeros(3), np.zeros(3)
    if "vel" in meas:
        st["vel"] = local_fit(grid, meas["vel"], k, h_fast)[0]
    elif "pos" not in meas and "vel_estimate" in meas:  # an IMU-only log's dead-reckoned velocity
        st["vel"] = meas["vel_estimate"][k]
    else:
        st["vel"] = v_fit
    if "quat" in meas:
        st["quat"] = meas["quat"][k]
    elif "euler" in meas:
        st["quat"] = q0
    elif "quat_estimate" in meas:
        st["quat"] = meas["quat_estimate"][k]
    else:
        st["quat"] = np.array([1.0, 0.0, 0.0, 0.0])
    if rotor is not None:
        st["rotor"] = rotor[k]
    return st
