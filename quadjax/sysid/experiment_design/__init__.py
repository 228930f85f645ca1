"""Experiment design by autodiff: a flyable manoeuvre that maximises what a flight says about chosen parameters.

A closed-loop figure-8 tells little about the inertia: the controller keeps
the body rates small and smooth, so the torques that would reveal ``Ixx``
hide inside the trim. :func:`design` instead searches for a position
trajectory (what the Crazyflie's high-level commander or crazyswarm2 fly) that
makes the identification as precise as possible, by differentiating the whole
chain -- reference, cascaded PID, vehicle, the identification's open-loop
windows and their sensitivities -- with respect to the trajectory.

Method:

1. The reference is a periodic multisine in x, y, z and yaw: harmonics
   ``k / period`` up to ``max_frequency`` with free sine and cosine
   amplitudes, faded in and out over ``ramp`` seconds (it starts and ends in
   hover at ``centre``). Velocity, acceleration and yaw rate are its exact
   derivatives.
2. One period (after the fade-in) is flown in simulation by
   :func:`quadjax.control.cascaded_pid` with the nominal ``params``, at the
   log rate ``rate``.
3. That flight is cut into the identification's windows (``window`` s, the
   measured state at the start, logged commands open loop: the output-error
   problem of :func:`quadjax.sysid.identification.identify`); the sensitivities ``J`` of
   the gyro and accelerometer over each window to the fitted parameters
   (relative for positive ones, e.g. ``d gyro / d log Ixx``) give the Fisher
   information ``F = Σ Jᵀ J / σ²`` with the sensor noise ``σ`` of
   :class:`quadjax.sysid.synthetic.SensorNoise`, scaled to the whole flight.
4. The criterion is D_s-optimality: ``log det`` of the information about the
   parameters of ``interest`` with the other fitted ones (thrust coefficient,
   motor lag, the per-flight torque bias) marginalised out (the Schur
   complement), so a design is not credited for what a nuisance could absorb.
   Adam ascends it; limits on space, speed, tilt, body rates and the rotor
   commands enter as quadratic penalties.
5. The result is checked against the limits on the whole flight and, where
   it still exceeds one, scaled down in amplitude until it does not (said in
   ``notes``). The predicted standard errors are Cramér–Rao bounds: what white
   sensor noise alone would leave. A real vehicle's model errors (motor
   spread, centre-of-mass offset, vibration that is not white) make the
   actual errors larger -- fly it and let ``quadjax identify`` judge.

The CSV (:meth:`Design.to_csv`) has one row per sample:
``t,x,y,z,vx,vy,vz,ax,ay,az,yaw,yaw_rate`` (s, m, m/s, m/s², rad, rad/s; world
frame, z up, relative to where the flight starts in hover at ``centre``).
Stream it as full-state set-points (crazyswarm2 ``cmd_full_state``, or the
firmware's ``setpoint`` with position, velocity and acceleration), or fly the
positions alone (``cmd_position``) if the controller has no feed-forward.

The package's rooms: :mod:`~quadjax.sysid.experiment_design.multisine` (the reference),
:mod:`~quadjax.sysid.experiment_design.fisher` (the flight and its information),
:mod:`~quadjax.sysid.experiment_design.result` (:class:`Design`, :class:`Limits`) and
:mod:`~quadjax.sysid.experiment_design.ascent` (:func:`design`).
"""

from quadjax.sysid.experiment_design.ascent import design
from quadjax.sysid.experiment_design.fisher import (
    DEFAULT_FIT,
    DEFAULT_INTEREST,
    figure8_standard_errors,
    fly,
    information,
    marginal_information,
    standard_errors,
)
from quadjax.sysid.experiment_design.result import CSV_COLUMNS, Design, Limits, read_csv

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_FIT",
    "DEFAULT_INTEREST",
    "Design",
    "Limits",
    "design",
    "figure8_standard_errors",
    "fly",
    "information",
    "marginal_information",
    "read_csv",
    "standard_errors",
]
