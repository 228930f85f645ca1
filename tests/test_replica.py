"""Identification on synthetic replicas of real vehicles' imperfections, which the fitted model does not have.

Per-motor thrust ±5 %, a 1-2 mm centre-of-mass offset, 6 % battery sag, coloured gyro vibration,
a different trim torque per flight, closed-loop figure-8s with slow yaw. The demands are those a
user needs from a real log: Ixx, Iyy within 5 %, C_M/Izz within 10 %, each flight alone within
10 %, and the honest verdict where a flight cannot determine a parameter.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

import quadjax as qj
from quadjax.sysid import evaluation as E
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import Imperfections, SensorNoise, excitation_flight, replica

TRIMS = (np.array([2e-5, -1e-5, 5e-6]), np.array([-2e-5, 1e-5, -5e-6]))


def err(fitted, name):
    return float(I.get_value(fitted, name)) / float(I.get_value(TRUE, name)) - 1.0


def flights(excitation):
    return [
        excitation_flight(
            TRUE,
            duration=20.0,
            controller_params=NOMINAL,
            seed=60 + k,
            imperfections=replica(k),
            path="figure8",
            excitation=excitation,
            torque_bias=TRIMS[k],
            source=f"replica{k + 1}",
        )
        for k in range(2)
    ]


@pytest.fixture(scope="module")
def excited():
    return flights(0.05)


def test_replica_figure8_with_yaw_meets_the_accuracy_demands(excited):
    joint, rep = I.identify(excited, NOMINAL, progress=False)
    assert abs(err(joint, "Ixx")) < 0.05 and abs(err(joint, "Iyy")) < 0.05
    assert abs(err(joint, "C_M/Izz")) < 0.10
    for k, log in enumerate(excited):  # each flight alone
        alone, _ = I.identify(log, NOMINAL, progress=False)
        for name in ("Ixx", "Iyy", "C_M/Izz"):
            assert abs(err(alone, name)) < 0.10, (k, name)
    # Each flight's fitted torque bias is what the model lacks there in hover: that flight's trim, plus the
    # torque of its centre-of-mass offset and of its rotors' thrust differences (within 15 % + 5e-6 N m).
    model = qj.Model()
    u_h = qj.hover_command(TRUE)
    for k in range(2):
        imp = replica(k)
        weight = float(TRUE.mass * TRUE.gravity)
        _, tau_scaled = qj.dynamics.body_wrench(
            model, TRUE, u_h * jnp.sqrt(jnp.asarray(imp.motor_scale)), jnp.zeros(4), jnp.zeros(3)
        )
        _, tau_plain = qj.dynamics.body_wrench(model, TRUE, jnp.full(4, u_h), jnp.zeros(4), jnp.zeros(3))
        com = np.array([-imp.com_offset[1] * weight, imp.com_offset[0] * weight, 0.0])  # the thrust about the CoM
        expect = TRIMS[k] + com + np.asarray(tau_scaled - tau_plain)
        got = np.array([rep.params[f"torque_bias_{a}[{k + 1}]"]["value"] for a in "xyz"])
        np.testing.assert_allclose(got[:2], expect[:2], rtol=0.15, atol=5e-6, err_msg=f"flight {k + 1}")


def test_evaluate_ranks_the_true_parameters_first_on_the_replica(excited):
    # The true vehicle with the replica's centre of mass (the model has one): what it lacks is the flight's
    # trim and its motors' spread.
    truth = TRUE.replace(com_offset=jnp.asarray(replica(1).com_offset, TRUE.mass.dtype))
    sets = [E.ParamSet("truth", truth)] + [
        E.load_param_set(p, mass=float(TRUE.mass), command_unit="rpm")
        for p in ("crazyflie21", "crazyflie20", "luis2016")
    ]
    rep = E.evaluate(excited[1], sets, horizon=0.2)
    assert rep.best == "truth"
    # Only ahead of persistence by a margin: the replica's trim (its own bias and the motor spread) is not in
    # any parameter set, and over 0.2 s it dominates, as on real flights.
    assert rep.sets["truth"]["gyro_rmse"] < 0.9 * rep.sets["persistence"]["gyro_rmse"]


def test_replica_pure_figure8_cannot_determine_the_inertia_and_says_what_to_fly():
    """The real-flight failure mode, reproduced: closed-loop figure-8s without excitation leave Ixx/Iyy open."""
    logs = flights(0.0)
    _, rep = I.identify(logs, NOMINAL, progress=False)
    for name in ("Ixx", "Iyy"):
        verdict = rep.identifiability[name]
        assert verdict != "identified" and "roll and pitch excitation" in verdict, name


def test_replica_sensors_and_plant():
    """The imperfections act as stated: rpm sensor quantised, lagged, one channel misreading; vbat logged."""
    imp = Imperfections(
        motor_scale=(1.1, 1.0, 0.9, 1.0),
        rpm_quantum=2.0,
        rpm_lag=2,
        rpm_fault=(2, 1400.0, 2000.0, 1.3),
        gyro_vibration=0.05,
    )
    noise = SensorNoise(gyro=0.0, accel=0.0, pos=None, quat=None, rotor_speed=0.0)
    log = excitation_flight(TRUE, duration=2.0, controller_params=NOMINAL, seed=3, imperfections=imp, noise=noise)
    ideal = excitation_flight(
        TRUE,
        duration=2.0,
        controller_params=NOMINAL,
        seed=3,
        noise=noise,
        imperfections=Imperfections(motor_scale=(1.1, 1.0, 0.9, 1.0)),
    )
    meas, true_speed = log.rotor_speed, ideal.rotor_speed  # same flight (same seed and plant), ideal sensor
    assert np.all(np.abs(meas / 2.0 - np.round(meas / 2.0)) < 1e-9)  # quantised to 2 rad/s
    ok = np.ones(len(meas), bool)
    ok[2:] = ~((true_speed[:-2, 2] >= 1400.0) & (true_speed[:-2, 2] <= 2000.0))
    np.testing.assert_allclose(meas[2:, 0], true_speed[:-2, 0], atol=1.0 + 1e-9)  # lagged 2 samples
    faulty = ~ok[2:]
    assert faulty.any()
    np.testing.assert_allclose(meas[2:, 2][faulty] / true_speed[:-2, 2][faulty], 1.3, rtol=2e-3)
    # Coloured gyro noise has (about) its stated standard deviation and is correlated sample to sample.
    vib = log.gyro - ideal.gyro
    assert 0.03 < vib.std() < 0.07 and np.corrcoef(vib[1:, 0], vib[:-1, 0])[0, 1] > 0.8
    assert log.vbat[0] == pytest.approx(4.15) and log.vbat[-1] == pytest.approx(3.75)
    with pytest.raises(ValueError, match=r"motor_scale = \(1.0, 1.0\): expected 4 positive factors"):
        excitation_flight(TRUE, duration=1.0, imperfections=Imperfections(motor_scale=(1.0, 1.0)))


def test_a_misreading_rpm_channel_is_found_and_its_windows_dropped():
    """An RPM deck reading one channel 30 % high over the top of its range (as some do): the per-channel check
    finds those samples (and hardly any healthy one), and identify from measured rotor speeds says so."""
    import dataclasses

    from quadjax.sysid.logs import rotor_speed_outliers

    imp = dataclasses.replace(replica(0), rpm_fault=(2, 2150.0, 2400.0, 1.3))
    noise = SensorNoise(rotor_speed=5.0)
    kw = dict(duration=20.0, controller_params=NOMINAL, seed=5, noise=noise, excitation=0.1)
    log = excitation_flight(TRUE, imperfections=imp, **kw)
    ideal = excitation_flight(TRUE, imperfections=dataclasses.replace(imp, rpm_fault=None), **kw)
    faulty = np.abs(log.rotor_speed - ideal.rotor_speed) > 1e-9
    assert faulty[:, 2].sum() > 300 and not faulty[:, [0, 1, 3]].any()
    bad = rotor_speed_outliers(log)
    assert (bad & faulty).sum() >= 0.95 * faulty.sum()
    assert (bad & ~faulty).sum() < 0.01 * (~faulty).sum()
    # The same flight with PWM-named commands: identify takes the measured rotor speeds as its input.
    fitted, rep = I.identify(
        dataclasses.replace(log, command_unit="pwm"), NOMINAL, ["C_F", "Ixx", "Iyy", "torque_bias"], progress=False
    )
    note = " ".join(rep.identifiability["notes"])
    assert "rpm.m3 disagrees with its command" in note and "windows touching them are dropped" in note
    assert rep.logs[0]["windows_dropped_invalid"] > 0
    assert abs(err(fitted, "Ixx")) < 0.05 and abs(err(fitted, "Iyy")) < 0.05


def _pwm_law(p, gain, offset):
    """``p`` (rpm) with PWM commands through rpm = gain * pwm + offset: the full quadratic thrust law in PWM."""
    c = p.thrust_coef
    return p.replace(
        thrust_coef=c * gain**2,
        thrust_lin=2.0 * c * gain * offset,
        thrust_const=c * offset**2,
        moment_coef=p.moment_coef * gain**2,
        u_min=jnp.asarray(0.0),
        u_max=jnp.asarray(65535.0),
        command_unit="pwm",
    )


def test_pwm_input_with_the_measured_rotor_speeds_in_the_residual():
    """A PWM-commanded replica with a noisy, quantised, lagged RPM deck (its own rpm-PWM law, 0.30 rpm/PWM + 4300
    rpm). Driving the simulation with the measured speeds lets their noise into the torque; PWM through the motor
    model, with the speeds as one more measured signal (rpm_gain, rpm_offset fitted), keeps it out."""
    from quadjax.params import RPM_OFFSET, RPM_PER_PWM

    imp = Imperfections(com_offset=(1e-3, -0.5e-3), gyro_vibration=0.05, rpm_quantum=10.0 * 2 * np.pi / 60, rpm_lag=2)
    log = excitation_flight(
        TRUE,
        duration=20.0,
        controller_params=NOMINAL,
        seed=70,
        imperfections=imp,
        path="figure8",
        excitation=0.05,
        noise=SensorNoise(rotor_speed=120.0),  # rad/s, about 7 % of hover
        pwm_map=(0.30, 4300.0),
        torque_bias=TRIMS[0],
    )
    assert log.command_unit == "pwm" and log.rotor_speed is not None
    as_input, _ = I.identify(log, NOMINAL, ("C_F", "C_M", "Ixx", "Iyy", "Izz", "torque_bias", "com"), progress=False)
    # Measured: Ixx +3.7 %, Iyy +6.0 %, C_M/Izz -11.5 %: the rotor-speed noise drives the simulated torque.
    assert max(abs(err(as_input, "Ixx")), abs(err(as_input, "Iyy"))) > 0.03
    start = _pwm_law(NOMINAL, RPM_PER_PWM, RPM_OFFSET)  # the thrust stand's law, not this vehicle's
    fit = ("C_F", "thrust_lin", "thrust_const", "C_M", "Ixx", "Iyy", "Izz", "tau", "torque_bias", "com", "rpm_map")
    fitted, rep = I.identify(log, start, fit, progress=False)
    # Measured: Ixx +1.2 %, Iyy +1.0 %, tau 0.0501 s (truth 0.05), the law 0.3003 rpm/PWM + 4281 rpm.
    assert abs(err(fitted, "Ixx")) < 0.02 and abs(err(fitted, "Iyy")) < 0.02
    assert float(fitted.tau_up) == pytest.approx(0.05, rel=0.02)
    assert rep.params["rpm_gain"]["value"] == pytest.approx(0.30, rel=0.01)
    assert rep.params["rpm_offset"]["value"] == pytest.approx(4300.0, abs=100.0)
    assert rep.identifiability["rpm_gain"] == "rotor-speed sensor law (not a vehicle parameter)"
    # The speeds are predicted to their noise (120 rad/s; their variation in this flight is not much larger).
    assert rep.fit["validation"]["rotor_speed"]["rmse"] < 1.1 * 120.0, rep.fit["validation"]["rotor_speed"]
    assert any("rotor-speed noise does not" in n for n in rep.identifiability["notes"])
    # Thrust at hover: the PWM law against the vehicle's rpm law at the same command.
    pwm_h = 42000.0
    truth = float(TRUE.thrust_coef) * (0.30 * pwm_h + 4300.0) ** 2
    ours = float(fitted.thrust_const + pwm_h * (fitted.thrust_lin + fitted.thrust_coef * pwm_h))
    assert ours == pytest.approx(truth, rel=0.02)
    with pytest.raises(ValueError, match=r"rpm_gain / rpm_offset compare measured rotor speeds with the motor model"):
        I.identify(log, NOMINAL, ("C_F", "rpm_gain"), progress=False)
