"""The body rates predicted with the vehicle's own attitude controller in the loop, and the inertia it gives.

On a closed-loop flight the logged motor commands are the controller's answer to the body rates, so a model
driven by them (``quadjax evaluate``) has to get the torque right to a few 1e-5 N m before it predicts 0.2 s
ahead better than holding the rates (``docs/nanobench.md``). The vehicle itself is not driven that way: its rate
controller answers every torque error within a few tens of milliseconds. This package predicts the way it flies,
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
``I ω̇(t) = τ_controller(t − delay) − τ_trim`` for roll and pitch, the on-board attitude ``φ̇, θ̇ = ω`` (small angles). The
controller runs at ``rate`` Hz (the firmware's 500 Hz by default: a log at 100 Hz is simulated in five steps per
sample), its output held between its updates, over which the rigid body is integrated exactly; the set-point is
interpolated linearly between the log's samples. Against a controller in continuous time the 500 Hz sampling
reads the inertia 7 % high (``tests/test_closed_loop.py``): it delays the loop by half an update, which a
larger inertia mimics. Yaw is not modelled: it is held (persistence) in every prediction that reports it, so
the three-axis errors compare with ``quadjax evaluate``'s.

The attitude set-point over the horizon is the logged one (the firmware's position controller computes it from
the state, as the logged commands are computed from it in an open-loop prediction); with ``hold_setpoint=True``
it is held at its value at the window's start, so nothing after the start is used.

The body feels the controller's torque :data:`ACTUATION_DELAY` (10 ms) after the controller computes it, the
motors' response; before each window's start, the fitted controller's torque on the logged states.

Measured on NanoBench (``docs/nanobench.md``): each figure-8 alone gives 1.34-1.64e-5 kg m² (linear law; 1.19 and
1.16 times apart in Ixx and Iyy, 1.25 and 1.20 without the delay), between the band estimate's two regression
directions, and predicts the seven other flights 0.2 s ahead 47 % better than persistence (22 % with the
set-point held; the trefoil in the Mellinger controller's loop). The block bootstrap of
:func:`closed_loop_inertia` gives the slow and medium figure-8s ±3-6 % and the fast one ±11-13 %. The inertia minimises the mean of each window's RMS
error (``loss="l1"``), not the RMSE, which a few windows the model explains worst would carry
(:data:`~quadjax.sysid.closed_loop.inertia.LOSSES`).

Where a log lacks the attitude set-point but has the position set-point and the on-board position and velocity
estimate, the set-point is rebuilt by the firmware's position controller (:mod:`~quadjax.sysid.closed_loop.position`).
Such a log may have been flown by the firmware's other attitude controller, Mellinger's
(:mod:`~quadjax.sysid.closed_loop.mellinger`): :func:`flown_by` tells from the log's own commands, and
:func:`closed_loop_prediction` (``firmware=``) closes each log with its own controller, the torque per firmware unit
carried over from the fitted one (:func:`for_firmware`). NanoBench's trefoil is such a flight: predicted 0.2 s
ahead 55-56 % better than persistence with the figure-8s' inertia and controller.

Rooms: :mod:`~quadjax.sysid.closed_loop.pid` (the firmware's gains and the rate loop's terms),
:mod:`~quadjax.sysid.closed_loop.position` (the position loop that gives the attitude set-point),
:mod:`~quadjax.sysid.closed_loop.mellinger` (the firmware's other attitude controller),
:mod:`~quadjax.sysid.closed_loop.flights` (each flight's controller signals, its windows and the closed loop
over them), :mod:`~quadjax.sysid.closed_loop.controller` (:func:`fit_controller`),
:mod:`~quadjax.sysid.closed_loop.prediction` (:func:`closed_loop_prediction`) and
:mod:`~quadjax.sysid.closed_loop.inertia` (:func:`closed_loop_inertia` and its bootstrap).
"""

from __future__ import annotations

from quadjax.sysid.closed_loop.controller import (
    CONTROLLER_FACTOR,
    controller_mismatch,
    fit_controller,
    flown_by,
    for_firmware,
    which_firmware,
)
from quadjax.sysid.closed_loop.flights import (
    ACTUATION_DELAY,
    CLOSED_LOOP_SIGNALS,
    FIRMWARE,
    TRIM_WINDOW,
    carries_closed_loop,
    in_time_ranges,
    missing_for_closed_loop,
)
from quadjax.sysid.closed_loop.inertia import BOOTSTRAP_BLOCK, INERTIA_TOLERANCE, INTERVAL_FACTOR, closed_loop_inertia
from quadjax.sysid.closed_loop.mellinger import (
    CRAZYFLIE_MELLINGER,
    MellingerGains,
    attitude_setpoint_from_mellinger,
)
from quadjax.sysid.closed_loop.pid import CRAZYFLIE_PID, DEFAULT_TERMS, TERMS, AttitudePID
from quadjax.sysid.closed_loop.position import CRAZYFLIE_POSITION_PID, PositionPID, attitude_setpoint_from_position
from quadjax.sysid.closed_loop.prediction import PREDICTIONS, closed_loop_prediction

__all__ = [
    "ACTUATION_DELAY",
    "AttitudePID",
    "BOOTSTRAP_BLOCK",
    "CLOSED_LOOP_SIGNALS",
    "CONTROLLER_FACTOR",
    "CRAZYFLIE_MELLINGER",
    "CRAZYFLIE_PID",
    "CRAZYFLIE_POSITION_PID",
    "DEFAULT_TERMS",
    "FIRMWARE",
    "INERTIA_TOLERANCE",
    "INTERVAL_FACTOR",
    "MellingerGains",
    "PREDICTIONS",
    "PositionPID",
    "TERMS",
    "TRIM_WINDOW",
    "attitude_setpoint_from_mellinger",
    "attitude_setpoint_from_position",
    "carries_closed_loop",
    "closed_loop_inertia",
    "closed_loop_prediction",
    "controller_mismatch",
    "fit_controller",
    "flown_by",
    "for_firmware",
    "in_time_ranges",
    "missing_for_closed_loop",
    "which_firmware",
]
