"""Feedback control as pure ``(init, update)`` pairs.

``update(ctrl_state, state, reference, params, dt) -> (command, ctrl_state)``;
every controller ``vmap``s and ``jit``s with the plant, and the ``params`` it
is handed are its belief about the vehicle (which may differ from the plant's).

* :mod:`~quadjax.control.pid` -- the cascaded PID of the Crazyflie firmware
  (:func:`cascaded_pid`), the mixer, set-points;
* :mod:`~quadjax.control.lqr` -- LQR about hover (:func:`lqr_hover`) and
  time-varying LQR along an optimised trajectory (:func:`tvlqr`);
* :mod:`~quadjax.control.se3` -- the geometric SE(3) tracking controller
  (:func:`geometric`);
* :mod:`~quadjax.control.reference` -- references to track
  (:class:`Reference`, :func:`figure_eight`);
* :mod:`~quadjax.control.tracking` -- closed-loop rollouts against a
  time-varying reference (:func:`track`).
"""

from quadjax.control import lqr, pid, reference, se3, tracking
from quadjax.control.lqr import LQRInfo, dare, hover_linearisation, lqr_hover, tvlqr
from quadjax.control.pid import (
    Controller,
    PIDGains,
    PIDState,
    Setpoint,
    body_rate_command,
    cascaded_pid,
    default_gains,
    mix,
    mixer_matrix,
    setpoint,
)
from quadjax.control.reference import Reference, figure_eight
from quadjax.control.se3 import GeometricGains, GeometricState, geometric, geometric_gains
from quadjax.control.tracking import track

__all__ = [
    "Controller",
    "GeometricGains",
    "GeometricState",
    "LQRInfo",
    "PIDGains",
    "PIDState",
    "Reference",
    "Setpoint",
    "body_rate_command",
    "cascaded_pid",
    "dare",
    "default_gains",
    "figure_eight",
    "geometric",
    "geometric_gains",
    "hover_linearisation",
    "lqr",
    "lqr_hover",
    "mix",
    "mixer_matrix",
    "pid",
    "reference",
    "se3",
    "setpoint",
    "track",
    "tracking",
    "tvlqr",
]
