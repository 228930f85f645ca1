"""System identification: recovery of known parameters, identifiability verdicts, errors, real data."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

import quadjax as qj
from quadjax.params import pwm_params
from quadjax.sysid import identification as I
from quadjax.sysid import logs as L
from quadjax.sysid.synthetic import SensorNoise, excitation_flight


def rel_err(fitted, name):
    return float(I.get_value(fitted, name)) / float(I.get_value(TRUE, name)) - 1.0


@pytest.fixture(scope="module")
def flight():
    """30 s at 500 Hz, cascaded PID believing the preset + multisine excitation, IMU and mocap noise."""
    return excitation_flight(TRUE, duration=30.0, controller_params=NOMINAL, seed=1)


@pytest.fixture(scope="module")
def recovery(flight):
    return I.identify(flight, NOMINAL, progress=False)


def test_recovers_parameters_from_noisy_30s_log(recovery):
    fitted, report = recovery
    for name in ("C_F", "Ixx", "Iyy"):
        assert abs(rel_err(fitted, name)) < 0.02, name
    assert abs(rel_err(fitted, "C_M/Izz")) < 0.02
    assert abs(rel_err(fitted, "tau")) < 0.02
    # The reported uncertainty covers the error (robust standard error, 4 sigma).
    for name in ("C_F", "Ixx", "Iyy", "C_M/Izz", "tau"):
        p = report.params[name]
        assert abs(p["value"] - float(I.get_value(TRUE, name))) < 4 * p["std_robust"] + 1e-3 * abs(p["value"]), name
    # The torque bias the vehicle does not have comes out negligible: < 1e-3 of hover torque scale.
    for a in "xyz":
        assert abs(report.params[f"torque_bias_{a}"]["value"]) < 2e-6
    # Held-out windows: the fitted model explains the gyro to its noise (0.02 rad/s) and beats the preset.
    val = report.fit["validation"]
    assert val["gyro"]["rmse"] < 0.03 and val["gyro"]["r2"] > 0.999
    assert val["gyro"]["rmse"] < 0.1 * val["gyro"]["rmse_start"]
    assert val["accel"]["rmse"] < 0.25 and val["accel"]["r2"] > val["accel"]["r2_start"]
    assert report.optimizer["converged"]


def test_cm_and_izz_are_reported_as_not_separately_identifiable(recovery):
    fitted, report = recovery
    assert "C_M" not in report.params and "C_M/Izz" in report.params
    assert report.identifiability["C_M"].startswith("not identifiable separately from Izz")
    assert "seen only through the gyroscopic coupling" in report.identifiability["Izz"]
    assert any("C_M/Izz" in n for n in report.identifiability["notes"])
    # The ratio is what the fitted parameters carry.
    assert float(fitted.moment_coef / fitted.inertia[2]) == pytest.approx(report.params["C_M/Izz"]["value"])


def test_report_json_layout(recovery):
    _, report = recovery
    d = json.loads(report.to_json())
    assert set(d) >= {"params", "fixed", "fit", "identifiability", "logs", "correlation", "noise"}
    assert set(d["params"]["C_F"]) >= {"value", "std", "unit"} and d["params"]["C_F"]["unit"] == "N/rpm^2"
    assert d["fixed"]["mass"]["value"] == pytest.approx(0.027)
    assert set(d["fit"]) == {"train", "validation"} and {"rmse", "r2"} <= set(d["fit"]["validation"]["gyro"])
    assert d["logs"][0]["duration_s"] == pytest.approx(30.0, abs=0.01)
    assert sorted(d["logs"][0]["signals"]) == ["accel", "gyro", "pos", "quat"]
    corr = np.array(d["correlation"]["matrix"])
    np.testing.assert_allclose(np.diag(corr), 1.0)
    assert "traces" not in d


def test_imu_only_with_izz_fixed_identifies_cf_cm_and_inertia(flight):
    imu = flight.replace(pos=None, quat=None)
    fitted, report = I.identify(
        imu,
        NOMINAL,
        ("C_F", "C_M", "Ixx", "Iyy", "tau"),
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
        optax_steps=0,
    )
    assert report.settings["signals"] == ["gyro", "accel"]
    for name in ("C_F", "C_M", "Ixx", "Iyy", "tau"):
        assert abs(rel_err(fitted, name)) < 0.02, (name, rel_err(fitted, name))
        assert report.identifiability[name] == "identified"
    assert any("drag not modelled" in n for n in report.identifiability["notes"])
    assert report.fixed["Izz"]["why"] == "fixed by the user"


def test_unexcited_thrust_polynomial_is_reported_unidentifiable():
    """Hovering with a constant command cannot separate C_F from the linear and constant thrust terms."""
    hover = excitation_flight(
        TRUE,
        duration=4.0,
        controller_params=TRUE,
        excitation=0.0,
        box=0.0,
        max_yaw=0.0,
        seed=2,
        noise=SensorNoise(pos=None, quat=None),
    )
    _, report = I.identify(
        hover, NOMINAL, ("C_F", "thrust_lin", "thrust_const"), progress=False, optax_steps=0, max_iterations=10
    )
    verdicts = [report.identifiability[n] for n in ("C_F", "thrust_lin", "thrust_const")]
    assert all(v.startswith("poorly identified by these data") for v in verdicts), verdicts


def test_delay_commands_interpolates_between_samples():
    c = jnp.asarray(np.arange(20.0)[None, :, None] * np.ones((2, 1, 4)))
    out = qj.dynamics.delay_commands(c, jnp.asarray(0.0035), dt=0.001, max_delay=0.01)
    np.testing.assert_allclose(np.asarray(out)[0, 10:, 0], np.arange(10.0, 20.0) - 3.5)
    np.testing.assert_allclose(np.asarray(out)[0, :3, 0], 0.0)  # before the start: the first sample


def test_specific_force_reads_plus_g_in_hover():
    model = qj.Model()
    s = qj.initial_state(model, NOMINAL, vel=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(qj.dynamics.specific_force(model, NOMINAL, s), [0, 0, 9.81], rtol=1e-12)


def test_bad_requests_raise_clear_errors(flight):
    imu = flight.replace(pos=None, quat=None)
    with pytest.raises(ValueError, match=r"parameter 'Ixy' is not fittable; expected one of \[.*'C_F'"):
        I.identify(flight, NOMINAL, ("C_F", "Ixy"), progress=False)
    with pytest.raises(ValueError, match=r"params.command_unit = 'pwm' but the logs' commands are in \['rpm'\]"):
        I.identify(flight, pwm_params(NOMINAL), progress=False)
    with pytest.raises(ValueError, match=r"fit: 'drag_x' needs velocity or pose in the logs"):
        I.identify(imu, NOMINAL, ("C_F", "drag_x"), progress=False)
    grounded = flight.replace(commands=np.zeros_like(flight.commands))
    with pytest.raises(L.LogError, match=r"no window of 0.1 s .* with mean command >= .* rpm \(the vehicle flying\)"):
        I.identify(grounded, NOMINAL, progress=False)
    with pytest.raises(ValueError, match=r"fix: unknown parameter 'mas'"):
        I.identify(flight, NOMINAL, fix={"mas": 0.03}, progress=False)
    with pytest.raises(ValueError, match=r"width = -4: expected a non-negative integer"):
        I.identify(flight, NOMINAL, width=-4, progress=False)
    with pytest.raises(ValueError, match=r"batch = 2.5: expected a non-negative integer \(windows\)"):
        I.identify(flight, NOMINAL, batch=2.5, progress=False)


# --------------------------------------------------------------------------
# Real Crazyflie 2.1 flight (IMU + PWM only)
# --------------------------------------------------------------------------

# Eschmann, Albani & Loianno (2024), as listed in ../shared/data/README.md.


def test_measured_rotor_speeds_are_used_as_commands():
    """A PWM log with an rpm sensor, identified in rpm: the rotor speeds drive the model, no motor lag."""
    log = excitation_flight(
        TRUE, duration=8.0, controller_params=NOMINAL, seed=4, noise=SensorNoise(pos=None, quat=None, rotor_speed=2.0)
    )
    pwm_log = log.replace(commands=log.commands / 0.29, command_unit="pwm")  # what the motors were told
    fitted, report = I.identify(
        pwm_log,
        NOMINAL,
        ("C_F", "Ixx", "Iyy", "tau"),
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
        optax_steps=0,
    )
    assert report.settings["uses_measured_rotor_speed"] and not report.settings["model"]["motor_lag"]
    assert "tau" not in report.params and any("tau not fitted" in n for n in report.identifiability["notes"])
    for name in ("C_F", "Ixx", "Iyy"):
        assert abs(rel_err(fitted, name)) < 0.02, (name, rel_err(fitted, name))


def test_closed_form_preroll_equals_scanned_motor_model():
    model = qj.Model()
    rng = np.random.default_rng(0)
    cmds = jnp.asarray(rng.uniform(10000, 20000, (3, 60, 4)))
    start = {
        "pos": jnp.zeros((3, 3)),
        "vel": jnp.zeros((3, 3)),
        "quat": jnp.tile(jnp.array([1.0, 0, 0, 0]), (3, 1)),
        "omega": jnp.zeros((3, 3)),
    }
    a = I.simulate_windows(model, NOMINAL, cmds, start, 0.002, 50, symmetric_lag=True)
    b = I.simulate_windows(model, NOMINAL, cmds, start, 0.002, 50, symmetric_lag=False)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-12)


def test_drag_identified_from_pose_and_accelerometer():
    true = TRUE.replace(drag=TRUE.drag * jnp.array([1.5, 0.7, 1.3])[:, None])
    log = excitation_flight(true, duration=15.0, controller_params=NOMINAL, seed=5)
    fitted, report = I.identify(
        log,
        NOMINAL,
        ("C_F", "drag_x", "drag_y", "drag_z"),
        fix={
            "Ixx": float(true.inertia[0]),
            "Iyy": float(true.inertia[1]),
            "Izz": float(true.inertia[2]),
            "C_M": float(true.moment_coef),
            "tau": 0.05,
        },
        progress=False,
        optax_steps=0,
    )
    for i, a in enumerate("xyz"):
        est, std = report.params[f"drag_{a}"]["value"], report.params[f"drag_{a}"]["std_robust"]
        assert est == pytest.approx(float(true.drag[i, i]), rel=0.1), a
        assert abs(est - float(true.drag[i, i])) < 4 * std + 0.02 * est


def test_two_logs_are_identified_together():
    a = excitation_flight(TRUE, duration=6.0, controller_params=NOMINAL, seed=8, source="a")
    b = excitation_flight(TRUE, duration=6.0, controller_params=NOMINAL, seed=9, source="b")
    fitted, report = I.identify(
        [a, b],
        NOMINAL,
        ("C_F", "Ixx", "Iyy", "tau"),
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
        optax_steps=0,
    )
    assert [l["file"] for l in report.logs] == ["a", "b"]
    assert all(l["windows_train"] > 0 and l["windows_validation"] > 0 for l in report.logs)
    for name in ("C_F", "Ixx", "Iyy", "tau"):
        assert abs(rel_err(fitted, name)) < 0.02, name


def test_numerical_failures_are_explained_not_raised(flight, monkeypatch):
    """An SVD that does not converge falls back and says so; a non-finite start is a clear error."""

    def no_svd(*a, **k):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(np.linalg, "pinv", no_svd)
    fitted, report = I.identify(
        flight, NOMINAL, ("C_F", "Ixx", "Iyy"), progress=False, optax_steps=0, max_iterations=10
    )
    assert any(
        "did not converge; standard errors from its eigendecomposition" in n for n in report.identifiability["notes"]
    )
    assert abs(rel_err(fitted, "C_F")) < 0.02 and 0 < report.params["Ixx"]["std"] < 1e-6
    monkeypatch.undo()  # a non-finite information matrix: tests/test_least_squares.py
    # Starting parameters that simulate to NaN: the error says where and what to change.
    windows, _ = I.make_windows(
        [flight], NOMINAL, dt=0.002, window=0.1, preroll=0.5, signals=["gyro"], use_rotor_speed=False
    )
    res = {"gyro": np.where(np.arange(windows.num)[:, None, None] == 3, np.nan, np.zeros((windows.num, 50, 3)))}
    with pytest.raises(
        ValueError,
        match=r"not finite \(gyro\) in 1 of .* windows, first at t = 0.800 s of <synthetic>; start from values closer to the vehicle \(--preset, --fix\)",
    ):
        I.checks.check_finite_start(res, windows, [flight])
