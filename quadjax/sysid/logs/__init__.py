"""Flight logs: one in-memory structure, readers for Crazyflie micro-SD binary, CSV and NPZ.

The package's rooms: :mod:`~quadjax.sysid.logs.flight_log` (the structure, its checks, the names),
:mod:`~quadjax.sysid.logs.sdlog` (the micro-SD binary), :mod:`~quadjax.sysid.logs.readers` (CSV, NPZ,
:func:`load_log`) and :mod:`~quadjax.sysid.logs.estimates` (what is computed from a log once read).

A :class:`FlightLog` holds every signal in SI units and the project's frames
(world z up, body x forward / y left / z up, quaternions ``(w, x, y, z)``
body to world), sampled on one time base. Unit conversions happen once, in
the readers; nothing downstream ever sees degrees, g or xyzw quaternions.

Canonical signal names (used by the CSV reader and ``mapping=`` arguments):

=================  ==========================  =====================================
name               FlightLog field             unit once loaded
=================  ==========================  =====================================
``time``           ``time``                    s
``motor.m1..mN``   ``commands[:, i]``          ``command_unit`` (pwm, rpm or rad_s)
``rpm.m1..mN``     ``rotor_speed[:, i]``       rad/s (measured rotor speed)
``pos.x/y/z``      ``pos``                     m, world frame
``vel.x/y/z``      ``vel``                     m/s, world frame
``quat.w/x/y/z``   ``quat``                    unit quaternion, body to world
``gyro.x/y/z``     ``gyro``                    rad/s, body frame
``acc.x/y/z``      ``accel``                   m/s², body-frame specific force
``roll``           ``roll``                    rad, ZYX Euler angle φ (body to world)
``pitch``          ``pitch``                   rad, ZYX Euler angle θ
``yaw``            ``yaw``                     rad, ZYX Euler angle ψ
``acc_world.x/y/z`` ``acc_world``              m/s², world-frame acceleration (gravity not included)
``vbat``           ``vbat``                    V
``att_setpoint.roll/pitch/yaw`` ``att_setpoint`` rad, the attitude controller's set-point (ZYX)
``att_onboard.roll/pitch/yaw``  ``att_onboard``  rad, the on-board attitude that controller acts on
``pos_setpoint.x/y/z`` ``pos_setpoint``        m, the position controller's set-point (world frame)
``pos_onboard.x/y/z``  ``pos_onboard``         m, the on-board position estimate that controller acts on
``vel_onboard.x/y/z``  ``vel_onboard``         m/s, the on-board velocity estimate that controller acts on
=================  ==========================  =====================================

``roll``, ``pitch`` and ``yaw`` are for logs without a quaternion, which
often hold only some of the three (the on-board estimate's angles);
``acc_world`` is the estimator's world-frame acceleration, the vehicle's
kinematic acceleration ``dv/dt`` (zero in hover). Together they fix the
direction of the thrust, ``acc_world + g ẑ`` (see :func:`euler_estimate`).

Crazyflie micro-SD binary log (versions 1 and 2), as written by the
Crazyflie's SD-card deck::

    0xBC | uint16 version | uint16 number of event types
    per event type: uint16 id | name NUL | uint16 number of variables | per variable "name(t)" NUL
    records: uint16 event id | timestamp (v1: uint32 ms, v2: uint64 µs) | values, little-endian
    uint32 CRC32 of everything before it (absent when the file was cut mid-flight)

Crazyflie variable names (the firmware's own log names) are mapped to the
canonical ones by :data:`CRAZYFLIE_SOURCES`, in order of precedence:

=============  ==============================================  ==============
signal         Crazyflie variables, first found wins           unit in file
=============  ==============================================  ==============
commands       ``pwm.m1_pwm``..., then ``motor.m1``...         PWM counts
rotor speed    ``rpm.m1``...                                   rpm
position       ``locSrv.x/y/z``, then ``stateEstimate.x/y/z``  m
velocity       ``stateEstimate.vx/vy/vz``                      m/s
attitude       ``locSrv.qw..qz``, then ``stateEstimate.qw..``  quaternion
angles         ``stateEstimate.roll``, ``.pitch``, ``.yaw``    deg (pitch negated)
world accel.   ``stateEstimate.ax/ay/az``                      g, gravity removed
gyro           ``gyro.x/y/z``                                  deg/s
accelerometer  ``acc.x/y/z``                                   g
battery        ``pm.vbat``, then ``pm.vbatMV``                 V, mV
att. set-point ``controller.roll``, ``.pitch``, ``.yaw``       deg (pitch negated)
on-board att.  ``stateEstimate.roll``, ``.pitch``, ``.yaw``    deg (pitch negated)
=============  ==============================================  ==============

The firmware logs ``stateEstimate.pitch`` with the sign of the Crazyflie 1's
body axes (nose up is negative), so the reader negates it; roll and yaw are
right-handed about body x and world z, as here. A vector signal comes whole
from one family. ``mapping=`` (``--map``)
overrides any of them. Which variable became which signal is recorded in
``FlightLog.meta["variables"]`` (:func:`describe_variables` prints it). When
signals live in several event streams at different rates, the stream holding
the motor commands is the time base: commands are used as logged, the other
signals are interpolated linearly onto its timestamps (quaternions by
normalised linear interpolation, sign-aligned), and the log is trimmed to the
interval every stream covers.

Every problem with a file raises :class:`LogError` naming the file; a
truncated final record (power cut) is dropped with a :class:`LogWarning` and
recorded in ``FlightLog.meta["truncated_bytes"]``. Input files are only ever
opened for reading.
"""

from quadjax.sysid.logs.estimates import dead_reckoning, euler_estimate, imu_drag, lagged, rotor_speed_outliers
from quadjax.sysid.logs.flight_log import (
    CRAZYFLIE_NAMES,
    CRAZYFLIE_SOURCES,
    DEG_LEGACY,
    EULER,
    FIELD_OF,
    OPTIONAL_FIELDS,
    SCALAR_SIGNALS,
    STANDARD_GRAVITY,
    VECTOR_SIGNALS,
    FlightLog,
    LogError,
    LogWarning,
    PathLike,
    check_log,
    from_channels,
    source_factor,
)
from quadjax.sysid.logs.readers import (
    ACC_UNITS,
    EPOCH_CLOCK_S,
    GYRO_UNITS,
    NANOBENCH_COLUMNS,
    NANOBENCH_COMMAND_LAW,
    PROFILE_TIME,
    ROTOR_UNITS,
    TIME_UNITS,
    csv_profile,
    load_log,
    ranges_of,
    read_csv,
    read_npz,
    save_npz,
)
from quadjax.sysid.logs.sdlog import (
    MAGIC,
    SDLOG_VERSIONS,
    EventStream,
    describe_variables,
    interp_quat,
    read_sdlog,
    read_sdlog_streams,
    select_variables,
    write_crazyflie_log,
    write_sdlog,
)

__all__ = [
    "ACC_UNITS",
    "CRAZYFLIE_NAMES",
    "CRAZYFLIE_SOURCES",
    "DEG_LEGACY",
    "EULER",
    "EventStream",
    "FIELD_OF",
    "FlightLog",
    "GYRO_UNITS",
    "LogError",
    "LogWarning",
    "MAGIC",
    "OPTIONAL_FIELDS",
    "PathLike",
    "ROTOR_UNITS",
    "SCALAR_SIGNALS",
    "SDLOG_VERSIONS",
    "STANDARD_GRAVITY",
    "TIME_UNITS",
    "VECTOR_SIGNALS",
    "EPOCH_CLOCK_S",
    "NANOBENCH_COLUMNS",
    "NANOBENCH_COMMAND_LAW",
    "PROFILE_TIME",
    "check_log",
    "csv_profile",
    "dead_reckoning",
    "imu_drag",
    "describe_variables",
    "euler_estimate",
    "from_channels",
    "source_factor",
    "interp_quat",
    "lagged",
    "load_log",
    "ranges_of",
    "read_csv",
    "read_npz",
    "read_sdlog",
    "read_sdlog_streams",
    "rotor_speed_outliers",
    "save_npz",
    "select_variables",
    "write_crazyflie_log",
    "write_sdlog",
]
