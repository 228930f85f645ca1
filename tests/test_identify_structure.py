"""Identification with more structure: per-flight biases, aerodynamic moments, each log alone."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

import quadjax as qj
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import excitation_flight

# These tests check what identification recovers, not the integrator: flights and fits use the midpoint rule,
# whose programs compile faster than RK4's (this file 36 s against 60 s from a cold cache; tests/test_identify.py
# keeps the default).
MID = qj.Model(integrator="midpoint")


def test_each_log_alone_and_together_reports_the_spread():
    """Two excited flights agree; a hover with no excitation is said not to determine the inertia."""
    from quadjax.sysid.consistency import identify_each

    excited = [
        excitation_flight(
            TRUE, model=MID, duration=5.0, controller_params=NOMINAL, seed=30 + k, source=f"excited{k + 1}"
        )
        for k in range(2)
    ]
    hover = excitation_flight(
        TRUE,
        model=MID,
        duration=5.0,
        controller_params=NOMINAL,
        seed=40,
        excitation=0.0,
        box=0.0,
        max_yaw=0.0,
        setpoint_every=100.0,
        source="hover",
    )
    fit = ("C_F", "Ixx", "Iyy", "tau")
    fitted, rep = identify_each(
        excited + [hover], NOMINAL, fit, model=MID, fix={"Izz": float(TRUE.inertia[2])}, progress=False
    )
    ixx = rep.spread["Ixx"]
    assert ixx["identified_by"] == ["excited1", "excited2"] and "hover" in ixx["not_identified_by"]
    assert "roll and pitch excitation" in ixx["not_identified_by"]["hover"]
    assert ixx["relative_spread"] < 0.02 and abs(ixx["mean"] / float(TRUE.inertia[0]) - 1) < 0.02
    assert ixx["values"][2] is None and rep.per_log[2]["params"]["Ixx"]["verdict"] != "identified"
    assert abs(ixx["joint"] / float(TRUE.inertia[0]) - 1) < 0.02 and rep.joint is not None
    assert abs(rel_err(fitted, "Ixx")) < 0.02
    text = rep.summary()
    assert "consistency across logs" in text and "hover does not determine it" in text
    assert json.loads(json.dumps(rep.to_dict()))["spread"]["Ixx"]["identified_by"] == ["excited1", "excited2"]


def rel_err(fitted, name):
    return float(I.get_value(fitted, name)) / float(I.get_value(TRUE, name)) - 1.0


def test_torque_bias_is_fitted_per_flight():
    """Two flights of one vehicle with different trims: each flight's bias is its own, the vehicle is shared."""
    biases = (np.array([3e-5, -2e-5, 0.0]), np.array([-2e-5, 4e-5, 1e-5]))
    flights = [
        excitation_flight(
            TRUE,
            model=MID,
            duration=6.0,
            controller_params=NOMINAL,
            seed=10 + k,
            torque_bias=b,
            source=f"flight{k + 1}",
        )
        for k, b in enumerate(biases)
    ]
    fit = ("C_F", "Ixx", "Iyy", "tau", "torque_bias")
    fitted, report = I.identify(flights, NOMINAL, fit, model=MID, fix={"Izz": float(TRUE.inertia[2])}, progress=False)
    for k, b in enumerate(biases):
        for i, a in enumerate("xyz"):
            est = report.params[f"torque_bias_{a}[{k + 1}]"]
            assert abs(est["value"] - b[i]) < 3e-6, (k, a)  # 3e-6 N m: 1 % of the weight at the lever arm is 2.6e-5
    for name in ("C_F", "Ixx", "Iyy", "tau"):
        assert abs(rel_err(fitted, name)) < 0.02, name
    assert any("per flight" in n for n in report.identifiability["notes"])
    # One bias for both flights (the old behaviour) cannot fit either: the shared value lies between them. (Fitted
    # with the per-flight fit's width of the parameter vector, 12: its compiled program, not one of its own.)
    _, shared = I.identify(
        flights,
        NOMINAL,
        fit,
        model=MID,
        fix={"Izz": float(TRUE.inertia[2])},
        per_log_nuisance=False,
        progress=False,
        width=12,
    )
    assert "torque_bias_x[1]" not in shared.params
    assert min(biases[0][1], biases[1][1]) < shared.params["torque_bias_y"]["value"] < max(biases[0][1], biases[1][1])
    assert shared.fit["validation"]["gyro"]["rmse"] > 1.5 * report.fit["validation"]["gyro"]["rmse"]


def test_aerodynamic_moments_are_identified_with_the_inertia():
    """A vehicle with rate damping and a rotor-drag moment linear in velocity: both recovered, inertia unbiased."""
    vm = np.zeros((3, 3))
    vm[0, 1], vm[1, 0] = 4.6e-4, -6.3e-4  # roll from lateral, pitch from forward velocity (N m per m/s)
    true = TRUE.replace(rate_damping=jnp.asarray([3e-5, 4e-5, 0.0]), velocity_moment=jnp.asarray(vm))
    model = MID.replace(aero_moments=True)
    log = excitation_flight(true, model=model, duration=12.0, controller_params=NOMINAL, seed=21, box=1.0)
    fit = ("C_F", "Ixx", "Iyy", "tau", "rate_damping_x", "rate_damping_y", "velocity_moment")
    fitted, report = I.identify(log, NOMINAL, fit, model=model, fix={"Izz": float(true.inertia[2])}, progress=False)
    for name in ("C_F", "Ixx", "Iyy", "tau"):
        assert abs(float(I.get_value(fitted, name)) / float(I.get_value(true, name)) - 1) < 0.02, name
    for name, want in (
        ("rate_damping_x", 3e-5),
        ("rate_damping_y", 4e-5),
        ("velocity_moment_xy", 4.6e-4),
        ("velocity_moment_yx", -6.3e-4),
    ):
        assert abs(report.params[name]["value"] / want - 1) < 0.1, name
    assert report.settings["model"]["aero_moments"] is True
    with pytest.raises(ValueError, match=r"velocity_moment_\* needs velocity or pose"):
        I.identify(log.replace(pos=None, quat=None), NOMINAL, ("Ixx", "velocity_moment"), model=model, progress=False)


def test_per_motor_thrust_scales_are_recovered_beside_the_trim():
    """A rotor 10 % weaker than the others (mean-1 scales 1.026, 1.026, 0.923, 1.026), with a trim torque fitted too."""
    from quadjax.sysid.synthetic import Imperfections

    scales = np.array([1.0, 1.0, 0.9, 1.0]) / 0.975
    log = excitation_flight(
        TRUE,
        model=MID,
        duration=10.0,
        controller_params=NOMINAL,
        seed=5,
        imperfections=Imperfections(motor_scale=tuple(scales)),
    )
    fit = ("C_F", "Ixx", "Iyy", "tau", "motor_scale", "torque_bias")
    fitted, rep = I.identify(log, NOMINAL, fit, model=MID, fix={"Izz": float(TRUE.inertia[2])}, progress=False)
    got = np.array([rep.params[f"motor_scale_{k}"]["value"] for k in range(1, 5)])
    np.testing.assert_allclose(got, scales, rtol=2e-3)
    assert got.mean() == pytest.approx(1.0, abs=1e-12)
    for k in range(1, 5):
        p = rep.params[f"motor_scale_{k}"]
        assert (
            abs(p["value"] - scales[k - 1]) < 4 * p["std_robust"] + 5e-4
            and rep.identifiability[f"motor_scale_{k}"] == "identified"
        )
    assert abs(rel_err(fitted, "C_F")) < 0.01 and abs(rel_err(fitted, "Ixx")) < 0.01
    with pytest.raises(ValueError, match=r"motor_scale needs the pure quadratic thrust law .* \['thrust_const'\]"):
        I.identify(log, NOMINAL, ("C_F", "thrust_const", "motor_scale"), model=MID, progress=False)
    with pytest.raises(ValueError, match=r"fit the group 'motor_scale'"):
        I.expand_names(["motor_scale_4"])


def test_rotor_inertia_is_identified_with_the_yaw_moment():
    """The yaw reaction to rotor acceleration (I_r Σ ±Ω̇) beside C_M: both recovered; in PWM its unit is N m s/pwm."""
    true = TRUE.replace(rotor_inertia=jnp.asarray(4e-8))  # kg m², a Crazyflie rotor with its propeller
    model = MID.replace(gyroscopic=True)
    log = excitation_flight(true, model=model, duration=8.0, controller_params=NOMINAL, seed=23, max_yaw=2.0)
    fit = ("C_F", "C_M", "Ixx", "Iyy", "tau", "rotor_inertia")
    fitted, report = I.identify(log, NOMINAL, fit, model=model, fix={"Izz": float(true.inertia[2])}, progress=False)
    for name in ("C_F", "C_M", "Ixx", "Iyy", "tau"):
        assert abs(float(I.get_value(fitted, name)) / float(I.get_value(true, name)) - 1) < 0.02, name
    assert abs(report.params["rotor_inertia"]["value"] / 4e-8 - 1) < 0.1
    assert report.params["rotor_inertia"]["unit"] == "kg m^2"
    assert report.settings["model"]["gyroscopic"] is True
    assert I.unit_of("rotor_inertia", "pwm") == "N m s/pwm"
