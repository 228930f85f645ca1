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


def test_drag_calibration_and_drag_aided_velocity(flight):
    plant, truth, imu = flight
    leaky = L.dead_reckoning(imu)
    cal = L.imu_drag(leaky, band=(0.5, 3.0))
    k_true = float(plant.drag[0, 0] / plant.mass)  # 0.247 1/s: the accelerometer's x/y reading is -k v_b
    # Measured: 0.248 / 0.244 1/s, R² 0.94 / 0.97.
    np.testing.assert_allclose(cal["drag_per_mass"], [k_true, k_true], rtol=0.05)
    assert min(cal["r2"]) > 0.8 and cal["source"] == "imu-only"
    with pytest.raises(L.LogError, match=r"dead-reckoned without drag"):
        L.imu_drag(L.dead_reckoning(imu, drag=cal), band=(0.5, 3.0))
    with pytest.raises(L.LogError, match=r"too short to calibrate drag in 0.2-2 Hz \(needs 20 s\)"):
        L.imu_drag(leaky)
    with pytest.raises(ValueError, match=r"drag\['drag_per_mass'\] = \[0.2, -1.0\]: expected two positive"):
        L.dead_reckoning(imu, drag={"drag_per_mass": [0.2, -1.0]})
    aided = L.dead_reckoning(imu, drag=cal)
    assert aided.meta["dead_reckoning"]["drag_per_mass"] == cal["drag_per_mass"]
    k = imu.num_samples - truth.num_samples
    dt = float(truth.time[1] - truth.time[0])
    v_true = savgol_filter(truth.pos, 21, 2, deriv=1, delta=dt, axis=0)
    q = jnp.asarray(truth.quat)
    body = lambda v: np.asarray(qj.rotations.quat_rotate(qj.rotations.quat_conj(q), jnp.asarray(v)))[200:, :2]
    err = {
        n: np.sqrt(np.mean((body(e.vel_estimate[k:]) - body(v_true)) ** 2))
        for n, e in (("leaky", leaky), ("aided", aided))
    }
    # The leak forgets the slow motion the drag reading keeps: against the whole true body velocity (0.67 m/s
    # RMS), measured 0.21 m/s leaky, 0.11 m/s drag-aided.
    assert err["aided"] < 0.6 * err["leaky"] and err["aided"] < 0.15, err


def test_windows_resting_on_the_ground_are_dropped(flight):
    """Rotors spinning up on the ground (the accelerometer reads 1 g, more than their thrust gives): no window."""
    _, truth, imu = flight
    n = imu.num_samples - truth.num_samples
    ramp = imu.commands.copy()
    hover = float(qj.hover_command(NOMINAL))
    ramp[n // 2 : n] = np.linspace(0.3, 0.8, n - n // 2)[:, None] * hover  # on the ground, below the weight
    spun = imu.replace(commands=ramp)
    kw = dict(dt=float(truth.time[1] - truth.time[0]), window=0.1, preroll=0.2, signals=["gyro"], use_rotor_speed=False)
    w0, info0 = I.make_windows([imu], NOMINAL, **kw)
    w1, info1 = I.make_windows([spun], NOMINAL, **kw)
    # The log jumps from rest to hover in the air: the motor model's spin-up there reads as a support too (measured
    # 2 windows); the ramp on the ground adds its own, and the windows in flight stay (the first 0.5 s aside, where
    # the spliced ramp has already spun the modelled rotors up).
    assert info0[0]["windows_dropped_contact"] <= 2
    assert np.array_equal(w1.t0[w1.t0 > 0.5], w0.t0[w0.t0 > 0.5]), (w0.t0[:5], w1.t0[:5])
    assert np.all(w1.t0 > 0.0)  # nothing on the ground
    gained = info1[0]["windows_dropped_contact"] - info0[0]["windows_dropped_contact"]
    assert gained >= 10 and info1[0]["windows_dropped_on_ground"] <= info0[0]["windows_dropped_on_ground"] - 10


def test_cli_carries_the_drag_calibration_from_identify_to_evaluate(tmp_path, flight, capsys):
    """identify --dead-reckoning writes the calibration it used into its JSON; evaluate --dead-reckoning reads it."""
    import json

    from quadjax.cli import main

    plant, _, imu = flight
    cal = L.imu_drag(L.dead_reckoning(imu), band=(0.5, 3.0))
    start = tmp_path / "start.json"
    start.write_text(json.dumps({"vehicle": qj.params.params_to_dict(plant), "dead_reckoning": {"drag": cal}}))
    log = tmp_path / "imu.npz"
    L.save_npz(log, imu)
    common = [str(log), "--mass", str(float(plant.mass)), "--motor-unit", "rpm", "--dead-reckoning"]
    out = tmp_path / "fit.json"
    argv = ["identify", *common, "--preset", str(start), "--fit", "Ixx", "--max-iterations", "2", "--quiet"]
    assert main(argv + ["--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "dead reckoning: rotor drag from imu-only: 0.248 / 0.244 1/s per unit mass" in text
    assert "drag-aided horizontal velocity (time constant 1 s)" in text
    assert json.loads(out.read_text())["dead_reckoning"]["drag"] == cal
    assert main(["evaluate", *common, "--params", str(out)]) == 0
    assert "rotor drag from imu-only" in capsys.readouterr().out
    # Without a calibration the log calibrates itself; this one is too short for the default band: leaky, said.
    assert main(["evaluate", *common, "--params", "crazyflie21"]) == 0
    text = capsys.readouterr().out
    assert "no drag calibration, the horizontal velocity is leaky: " in text
    assert "imu.npz: 10 s of flight, too short to calibrate drag in 0.2-2 Hz (needs 20 s)" in text
