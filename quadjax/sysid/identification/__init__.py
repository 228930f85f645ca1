"""System identification: fit physical parameters to flight logs by differentiating the simulator.

Method (multiple shooting, one least-squares problem):

1. Each log is resampled onto a uniform grid of step ``dt`` (the log's median
   sample interval by default): commands zero-order held, measurements
   linearly interpolated (quaternions by normalised interpolation).
2. The grid is cut into windows of ``window`` seconds. A window starts from
   the *measured* state at its first sample (position, velocity, attitude and
   body rates, each from a local quadratic fit over a few samples, so one
   noisy sample does not set the start), and its rotor speeds from running
   the motor model over the ``preroll`` seconds of logged commands before it
   (the rotor state is not measured in PWM logs; the pre-roll's own start
   error decays as ``exp(-preroll/tau)``, 1e-3 for the defaults). Measured
   rotor speeds, when the log has them and they are used as commands, start
   the rotors directly.
3. Each window is simulated with the logged commands through the motor model
   (RK4 by default) and compared, at every grid sample, with every signal the
   log has: gyro (rad/s), accelerometer (m/s², body-frame specific force),
   position (m), velocity (m/s), attitude (rad, rotation-vector error); in a
   log without quaternions, the logged Euler angles (rad, wrapped) and the
   estimator's world-frame acceleration (m/s²), the windows then starting
   from the angles (:func:`quadjax.sysid.logs.euler_estimate`). Each
   signal's residuals are divided by its noise level. Windows are batched with
   ``vmap``.
4. Parameters are optimised in scaled coordinates (positive ones as
   ``log(value / start)``, so C_F ≈ 1e-10 N/rpm² and I ≈ 1e-5 kg m² are both
   O(1)): first a few steps of any optax optimiser, then Levenberg–Marquardt
   with forward-mode Jacobians (``jax.jvp`` for each parameter, batched),
   which is what Gauss–Newton needs and cheaper than reverse mode for a
   handful of parameters. Noise levels are re-estimated from the residuals
   after the first fit (the maximum-likelihood estimate for unknown
   per-signal noise) and the fit is refined with them.
5. Standard errors from the Gauss–Newton approximation of the Fisher
   information ``s² (JᵀJ)⁻¹``, and a window-clustered sandwich estimate that
   allows for residuals correlated within a window (model error, sensor
   filtering); correlations; held-out windows for validation.

Identifiability: rigid-body motion sees the yaw torque only through
``C_M / Izz`` (``ṙ = (τz - (Iyy - Ixx) p q) / Izz`` with ``τz ∝ C_M``; the
coupling term is tiny for a near-symmetric vehicle). When both C_M and Izz are
asked for with neither fixed, the ratio ``C_M/Izz`` is fitted in their place
(Izz held at its starting value) and both are reported as not separately
identifiable; fix one (``fix={"Izz": ...}``) to get the other. Beyond that, a
parameter whose relative standard error exceeds ``poor_std`` or that is
correlated beyond ``poor_correlation`` with another is reported as poorly
identified by the data.

Fittable names (:data:`FITTABLE`): ``C_F`` (thrust_coef), ``C_M``
(moment_coef), ``Ixx``, ``Iyy``, ``Izz``, ``tau`` (tau_up = tau_down),
``tau_up``, ``tau_down``, ``drag_x``, ``drag_y``, ``drag_z`` (diagonal of the
body drag; need velocity or position in the log), ``thrust_lin``,
``thrust_const``; and nuisances of the identification that real vehicles
need (:data:`NUISANCE`, not part of :class:`~quadjax.params.Params`, reported
in the report only): ``torque_bias`` (x, y, z: a constant body torque from a
centre-of-mass offset or rotor imbalance), ``acc_bias`` (x, y, z) and
``delay`` (a transport delay of the commands, in seconds).

Example (real Crazyflie log, PWM commands, IMU only)::

    log = quadjax.sysid.logs.load_log("log15")
    start = quadjax.params.pwm_params(quadjax.preset("crazyflie21", dtype=jnp.float64))
    fitted, report = identify(log, start, ("C_F", "thrust_const", "Ixx", "Iyy", "tau", "delay", "torque_bias"),
                              time_ranges=[(55, 90)])
    print(report.summary())
"""

from quadjax.sysid.identification.bounds import binding_inertia, binding_sign, runaway_inertia
from quadjax.sysid.identification.fit import identify
from quadjax.sysid.identification.parameters import (
    AERO,
    ANGLES,
    COM,
    DEFAULT_FIT,
    DELAY,
    DELAY_START,
    FITTABLE,
    FIXABLE_ONLY,
    GROUPS,
    MOTOR_SCALE,
    NUISANCE,
    RATIO,
    RPM_MAP,
    RPM_MAP_START,
    SIGNAL_UNITS,
    SIGNALS,
    THRUST_LIN,
    expand_names,
    get_value,
    motor_index,
    nuisance_of,
    set_value,
    unit_of,
)
from quadjax.sysid.identification.problem import quat_error, residuals, simulate_windows
from quadjax.sysid.identification.report import IdentificationReport, example_traces, fit_quality, jsonable
from quadjax.sysid.identification.request import Plan, plan
from quadjax.sysid.identification.uncertainty import implausible_parameters, runaway_parameters, verdict, what_to_fly
from quadjax.sysid.identification.windows import (
    CONTACT_FACTOR,
    SUPPORT_FACTOR,
    Windows,
    contact_threshold,
    make_windows,
    supported,
    validation_mask,
)

__all__ = [
    "AERO",
    "ANGLES",
    "COM",
    "CONTACT_FACTOR",
    "DEFAULT_FIT",
    "DELAY",
    "DELAY_START",
    "FITTABLE",
    "FIXABLE_ONLY",
    "GROUPS",
    "IdentificationReport",
    "MOTOR_SCALE",
    "NUISANCE",
    "Plan",
    "RATIO",
    "RPM_MAP",
    "RPM_MAP_START",
    "SIGNALS",
    "SIGNAL_UNITS",
    "SUPPORT_FACTOR",
    "THRUST_LIN",
    "Windows",
    "binding_inertia",
    "binding_sign",
    "contact_threshold",
    "example_traces",
    "expand_names",
    "fit_quality",
    "get_value",
    "identify",
    "implausible_parameters",
    "jsonable",
    "make_windows",
    "motor_index",
    "nuisance_of",
    "plan",
    "quat_error",
    "residuals",
    "runaway_inertia",
    "runaway_parameters",
    "set_value",
    "simulate_windows",
    "supported",
    "unit_of",
    "validation_mask",
    "verdict",
    "what_to_fly",
]
