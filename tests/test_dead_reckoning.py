"""Dead reckoning from the IMU (quadjax.sysid.logs.dead_reckoning): attitude and velocity for IMU-only logs."""

import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE
from scipy.signal import lfilter, savgol_filter

import quadjax as qj
from quadjax.sysid import identification as I
from quadjax.sysid import logs as L
from quadjax.sysid.synthetic import SensorNoise, excitation_flight

VM = np.array([[0.0, 4e-4, 0.0], [-4e-4, 0.0, 0.0], [0.0, 0.0, 0.0]])  # N m per m/s: rotor drag, blade flapping


def _with_rest(log, seconds=0.5, seed=0):
    """``log`` preceded by ``seconds`` on the ground, motors off (gyro noise and bias, accelerometer 1 g)."""
    rng = np.random.default_rng(seed)
    dt = float(log.time[1] - log.time[0])
    n = int(round(seconds / dt))
    bias = np.array([0.004, -0.003, 0.002])  # rad/s, the gyro's own bias throughout the log
    gyro = np.r_[bias + 0.02 * rng.normal(size=(n, 3)), log.gyro + bias]
    accel = np.r_[np.array([0.0, 0.0, 9.81]) + 0.2 * rng.normal(size=(n, 3)), log.accel]
    return L.FlightLog(
        time=np.r_[log.time[0] - dt * np.arange(n, 0, -1), log.time],
        commands=np.r_[np.zeros((n, log.num_rotors)), log.commands],
        command_unit=log.command_unit,
        gyro=gyro,
        accel=accel,
        source="imu-only",
    )


@pytest.fixture(scope="module")
def flight():
    plant = TRUE.replace(velocity_moment=jnp.asarray(VM))
    noise = SensorNoise(gyro=0.02, accel=0.2, pos=0.0, quat=0.0)
    log = excitation_flight(
        plant, model=qj.Model(aero_moments=True), duration=12.0, controller_params=NOMINAL, seed=5, noise=noise, box=1.0
    )
    return plant, log, _with_rest(log, seconds=3.0)


def test_dead_reckoned_attitude_and_velocity_follow_the_truth(flight):
    _, truth, imu = flight
    est = L.dead_reckoning(imu, leak=1.5)
    assert est.gyro is imu.gyro and est.vel is None and est.quat is None  # nothing measured changes
    k = imu.num_samples - truth.num_samples  # the flight's first sample
    dt = float(truth.time[1] - truth.time[0])
    ang = 2 * np.arccos(np.clip(np.abs(np.sum(est.quat_estimate[k:] * truth.quat, axis=-1)), 0, 1))
    # The bias taken over 3 s at rest (0.02 rad/s noise: 5e-4 rad/s uncertain) drifts it by about 0.3 deg in 12 s.
    assert np.degrees(ang).max() < 2.5
    v_true = savgol_filter(truth.pos, 21, 2, deriv=1, delta=dt, axis=0)
    # The estimate is the true velocity through the leaky integrator's high-pass (time constant 1.5 s).
    e = np.exp(-dt / 1.5)
    v_hp = lfilter([1.0, -1.0], [1.0, -e], v_true, axis=0)
    v_est = est.vel_estimate[k:]
    err = np.sqrt(np.mean((v_est - v_hp)[200:] ** 2, axis=0))
    moves = v_hp[200:].std(axis=0)
    assert moves[:2].min() > 0.15  # m/s: the flight moves
    # A tilt error θ leaks g·θ into the acceleration, g·θ·leak into the velocity (0.7 deg: 0.18 m/s at most).
    assert err.max() < 0.1 and np.all(err < 0.35 * moves), (err, moves)


def test_velocity_moment_from_an_imu_only_log(flight):
    plant, _, imu = flight
    with pytest.raises(ValueError, match=r"velocity_moment_\* needs velocity or pose .*logs.dead_reckoning"):
        I.identify(imu, NOMINAL, ("Ixx", "velocity_moment"), progress=False)
    fit = ("Ixx", "Iyy", "tau", "velocity_moment")
    fix = {"C_F": float(plant.thrust_coef), "Izz": float(plant.inertia[2]), "C_M": float(plant.moment_coef)}
    _, report = I.identify(L.dead_reckoning(imu), NOMINAL, fit, fix=fix, progress=False, max_iterations=12)
    # With the true velocity (pose) the same fit is exact to 0.3 %; the dead-reckoned one, high-passed and with
    # the tilt drift's error, gives the inertia within 3.1 % and the moments within 5.1 % (measured).
    for name in ("Ixx", "Iyy"):
        assert abs(report.params[name]["value"] / float(I.get_value(plant, name)) - 1) < 0.05, name
    assert abs(report.params["velocity_moment_xy"]["value"] / 4e-4 - 1) < 0.1
    assert abs(report.params["velocity_moment_yx"]["value"] / -4e-4 - 1) < 0.1


def test_dead_reckoning_needs_a_rest_and_no_measured_velocity(flight):
    _, truth, imu = flight
    with pytest.raises(L.LogError, match=r"start with the vehicle at rest, motors off, for 0.3 s"):
        L.dead_reckoning(imu.slice_time(float(truth.time[0]), float(truth.time[-1]) + 1.0))
    with pytest.raises(L.LogError, match=r"the log has measured pose: use it"):
        L.dead_reckoning(truth)
    with pytest.raises(L.LogError, match=r"needs a gyro and an accelerometer"):
        L.dead_reckoning(imu.replace(gyro=None))
    bad = np.zeros((imu.num_samples, 4))
    with pytest.raises(L.LogError, match=r"quat_estimate at sample 0 has norm 0.0000"):
        imu.replace(quat_estimate=bad)
