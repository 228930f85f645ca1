"""Equation-error estimates: exact on an ideal flight, honest (wide bracket) where the data say little."""

import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE
from scipy.signal import savgol_filter

import quadjax as qj
from quadjax.sysid import equation_error as EE
from quadjax.sysid import frequency_response as FR
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import excitation_flight, replica


def test_exact_on_an_ideal_excited_flight():
    log = excitation_flight(TRUE, duration=10.0, controller_params=NOMINAL, seed=1)
    est = EE.estimate(log, TRUE)
    truth = {
        "Ixx": float(TRUE.inertia[0]),
        "Iyy": float(TRUE.inertia[1]),
        "C_M/Izz": float(TRUE.moment_coef / TRUE.inertia[2]),
    }
    for name, want in truth.items():
        lo, hi = est[name]["bracket"]
        assert abs(est[name]["value"] / want - 1) < 0.01, name  # gyro noise 0.02 rad/s, 10 s
        assert lo / want > 0.97 and hi / want < 1.03 and est[name]["correlation"] > 0.99, name


def test_pure_figure8_replica_gives_a_wide_bracket_and_identify_says_so():
    log = excitation_flight(
        TRUE,
        duration=20.0,
        controller_params=NOMINAL,
        seed=61,
        imperfections=replica(1),
        path="figure8",
        excitation=0.0,
    )
    est = EE.estimate(log, TRUE)
    lo, hi = est["Iyy"]["bracket"]
    assert hi > 3 * lo and est["Iyy"]["correlation"] < 0.6
    _, rep = I.identify(
        log,
        NOMINAL,
        ("C_F", "Ixx", "Iyy", "tau"),
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
        max_iterations=10,
    )
    assert set(rep.equation_error) == {"Ixx", "Iyy", "C_M/Izz", "Ixx (band)", "Iyy (band)"}
    assert rep.equation_error["Iyy (band)"]["band"] == EE.BAND
    assert any("Iyy: the equation-error regressions disagree" in n for n in rep.identifiability["notes"])
    assert "equation error Iyy:" in rep.summary() and "(output error:" in rep.summary()


def test_savgol_kernel_and_rotor_model():
    k = EE.savgol_kernel(5)
    x = np.arange(11.0)
    np.testing.assert_allclose(k.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(k @ (x - 5.0) ** 2, 0.0, atol=1e-12)  # reproduces a parabola at its centre
    with pytest.raises(ValueError, match="at least 3 samples"):
        EE.savgol_kernel(0)
    model = qj.Model()
    u = np.r_[np.zeros(5), np.ones(200)][:, None] * np.ones(4)
    r = EE.rotor_speeds(model, TRUE, u, 0.002)
    t = 0.002 * np.arange(1, 201)  # sample 5 + k: k steps after the step in the command
    np.testing.assert_allclose(r[5 + 1 :, 0], 1 - np.exp(-t[:-1] / 0.05), rtol=1e-12)


def _band(resp, axis, key, lo, hi):
    f = resp["frequency"]
    return resp[axis][key][(f >= lo) & (f <= hi)]


def test_torque_response_is_one_for_the_true_set_and_shows_a_moment_the_set_lacks():
    # The plant has a rotor-drag moment linear in the body velocity (N m per m/s), as the real logs suggest.
    k = 4e-4
    plant = TRUE.replace(velocity_moment=np.array([[0.0, k, 0.0], [-k, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    log = excitation_flight(plant, duration=12.0, controller_params=NOMINAL, model=qj.Model(aero_moments=True), seed=3)
    with pytest.raises(ValueError, match="has a velocity_moment, which needs the body velocity"):
        FR.torque_response(log, plant)  # the log has positions only
    dt = float(log.time[1] - log.time[0])
    log = log.replace(vel=savgol_filter(log.pos, 51, 2, deriv=1, delta=dt, axis=0))
    true = FR.torque_response(log, plant, segment=2.0)
    f = true["frequency"]
    assert f[1] == pytest.approx(0.5) and true["seconds"] > 6.0
    for axis in ("roll", "pitch"):
        # The true set's torque is the body's at every frequency the flight excites
        # (0.5-10 Hz; above, differentiated gyro noise dominates): gain 1, phase 0.
        np.testing.assert_allclose(_band(true, axis, "gain", 0.5, 10.0), 1.0, atol=0.02, err_msg=axis)
        assert np.all(np.abs(_band(true, axis, "phase_deg", 0.5, 10.0)) < 2.0), axis
        assert np.all(_band(true, axis, "coherence", 0.5, 10.0) > 0.99), axis
    # A set without the moment: at low frequency its commands carry torque the body does not feel (the
    # controller cancels the moment), the signature the real ARPL logs show (docs/evaluate.md).
    lacking = FR.torque_response(log, TRUE, segment=2.0)
    for axis in ("roll", "pitch"):
        at = lacking[axis]
        assert at["gain"][1] < 0.6 and at["phase_deg"][1] < -10.0, axis
        assert at["model_psd"][1] > 2.0 * at["body_psd"][1], axis
        np.testing.assert_allclose(_band(lacking, axis, "gain", 4.0, 10.0), 1.0, atol=0.05, err_msg=axis)
    # 30 % more inertia: 30 % more body torque from the same rates, at every frequency.
    heavy = FR.torque_response(log, plant.replace(inertia=plant.inertia * 1.3), segment=2.0)
    np.testing.assert_allclose(_band(heavy, "roll", "gain", 0.5, 10.0), 1.3, rtol=0.02)
    with pytest.raises(ValueError, match="no flying stretch of at least 20 s"):
        FR.torque_response(log, plant, segment=20.0)
    with pytest.raises(ValueError, match="segment = -1"):
        FR.torque_response(log, plant, segment=-1.0)


def test_band_estimate_recovers_the_inertia_and_the_delay_of_a_synthetic_flight():
    """The band-limited regression with the plant's lag and the log's commands 30 ms ahead of what the rotors
    got: the 30 ms delay is the one picked, and Ixx, Iyy come within 3 % (gyro noise, 10 s at 500 Hz)."""
    log = excitation_flight(TRUE, duration=10.0, controller_params=NOMINAL, seed=1)
    shift = 15  # samples at 500 Hz: the logged commands lead the applied ones by 30 ms
    ahead = log.replace(commands=np.concatenate([log.commands[shift:], np.repeat(log.commands[-1:], shift, 0)]))
    lag = float(TRUE.tau_up)
    est = EE.band_estimate(ahead, TRUE, delays=(0.0, 0.02, 0.03, 0.04), lags=(lag,))
    for name, want in (("Ixx", float(TRUE.inertia[0])), ("Iyy", float(TRUE.inertia[1]))):
        e = est[name]
        assert e["delay"] == 0.03 and e["lag"] == lag, name
        assert abs(e["value"] / want - 1) < 0.03 and e["correlation"] > 0.95, (name, e)
        assert e["bracket"][0] <= e["value"] <= e["bracket"][1] and 0 < e["std"] < 0.03 * want
        assert e["band"] == EE.BAND and e["unit"] == "kg m^2"
    # The default lags: the one that leaves the gain flat is the plant's (0.05 s), interpolated within 5 ms.
    est = EE.band_estimate(log, TRUE)
    for name, want in (("Ixx", float(TRUE.inertia[0])), ("Iyy", float(TRUE.inertia[1]))):
        e = est[name]
        assert abs(e["lag"] - lag) < 0.005 and e["delay"] == 0.0, (name, e)
        assert abs(e["value"] / want - 1) < 0.03, (name, e)  # measured: 1.58e-5 / 1.27e-5 against 1.60 / 1.26
        assert abs(e["halves"][1] / e["halves"][0] - 1) < 0.05
    with pytest.raises(ValueError, match="expected 0 < low < high"):
        EE.band_estimate(log, TRUE, band=(8.0, 1.5))
    with pytest.raises(ValueError, match="below the Nyquist"):
        EE.band_estimate(log, TRUE, band=(1.5, 300.0))
    with pytest.raises(ValueError, match="at least one value each"):
        EE.band_estimate(log, TRUE, delays=())


def test_band_estimate_gives_one_inertia_on_the_three_nanobench_figure8s(nanobench):
    """Each NanoBench figure-8 alone (``--battery``, the quadratic law carrying the weight at the flight's hover
    command): Ixx and Iyy in 1–3e-5 kg m² and within 35 % of each other across slow, medium and fast, the
    commands' torque explaining at least 70 % of the band's angular acceleration, and the lag that leaves the
    gain flat under 30 ms (measured: 2.26–2.92e-5, a spread of 29 %; correlations 0.87–0.90; lags 0–22 ms)."""
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import preset, pwm_params
    from quadjax.sysid.battery import battery_scaled

    folder = nanobench
    values = []
    for speed in ("slow", "medium", "fast"):
        log = battery_scaled(qj.sysid.load_log(folder / f"B3_figure8_{speed}_rep1.csv"))
        start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
        f_h = float(start.mass * start.gravity) / 4
        params = start.replace(thrust_coef=np.float64(f_h / hover_command_of([log]) ** 2))
        est = EE.band_estimate(log, params)
        for name in ("Ixx", "Iyy"):
            assert 1.0e-5 < est[name]["value"] < 3.0e-5, (speed, name, est[name])
            assert est[name]["correlation"] ** 2 > 0.7 and est[name]["lag"] < 0.03, (speed, name, est[name])
            values.append(est[name]["value"])
    assert max(values) / min(values) < 1.35, values
