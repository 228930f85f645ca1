"""Identification on the real Crazyflie logs in ../shared/data (each test skips where they are absent)."""

import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.params import pwm_params
from quadjax.sysid import identification as I
from quadjax.sysid import logs as L

NOMINAL = qj.preset("crazyflie21", dtype=jnp.float64)

AUTHORS_THRUST_X2 = 0.150  # N per motor at x = PWM/65535 = 1 (pure quadratic fit)
AUTHORS_IXX, AUTHORS_IYY = 1.029e-5, 1.105e-5  # kg m^2 with rotors at +-0.028 m


def thrust_stand_cf_pwm(folder):
    """C_F in N/PWM² fitted to Bitcraze's 2021 thrust stand: total thrust = 4 C_F pwm² (grams-force -> N)."""
    import csv

    thrust, pwm = [], []
    with open(folder / "cf21_stock2.csv") as f:
        for row in csv.DictReader(f):
            thrust.append(float(row["weight[g]"]) * 1e-3 * 9.80665)
            pwm.append(float(row["pwm"]))
    thrust, pwm = np.array(thrust), np.array(pwm)
    sel = pwm > 15000  # the part of the curve a flying vehicle uses
    x = 4.0 * pwm[sel] ** 2
    return float(x @ thrust[sel] / (x @ x))


def test_real_roll_pitch_flight_thrust_and_inertia(shared_data):
    log = L.load_log(shared_data / "arpl-cf21-imu-pwm" / "log15")
    start = pwm_params(NOMINAL).replace(arm_length=jnp.asarray(0.028 * np.sqrt(2.0)))
    fitted, report = I.identify(
        log,
        start,
        ("C_F", "Ixx", "Iyy", "tau", "delay", "torque_bias"),
        time_ranges=[(55.0, 90.0)],
        window=0.1,
        progress=False,
    )
    c_f = float(fitted.thrust_coef)
    assert c_f * 65535.0**2 == pytest.approx(AUTHORS_THRUST_X2, rel=0.10)
    assert c_f == pytest.approx(thrust_stand_cf_pwm(shared_data / "bitcraze-thrust-stand-2021"), rel=0.15)
    ixx, iyy = (float(x) for x in fitted.inertia[:2])
    # Physically plausible for a 27 g Crazyflie (Förster's pendulum measurement: 1.4e-5); see docs/sysid.md for
    # how these compare with the authors' values (about twice theirs).
    assert 1.0e-5 < ixx < 3.0e-5 and 1.0e-5 < iyy < 3.0e-5
    assert 0.7 < iyy / ixx < 1.5
    val = report.fit["validation"]
    assert val["gyro"]["r2"] > 0.8 and val["gyro"]["r2"] > val["gyro"]["r2_start"] + 0.05
    assert 0.0 < report.params["delay"]["value"] < 0.05 and 0.01 < report.params["tau"]["value"] < 0.15
    # The equation-error cross-check (no simulation) brackets the same inertia: on this roll/pitch flight the
    # two regression directions agree within 25 % and the output-error value lies between them (5 % slack).
    for name in ("Ixx", "Iyy"):
        e = report.equation_error[name]
        lo, hi = e["bracket"]
        assert hi < 1.25 * lo and e["correlation"] > 0.9, name
        assert 0.95 * lo < report.params[name]["value"] < 1.05 * hi, name


def test_real_flight_with_the_authors_thrust_structure(shared_data):
    """With a constant thrust term (the authors' model has one), the constant matches theirs; with the trim as
    a vehicle property (a centre of mass) and the yaw terms, the set predicts the two other flights."""
    log = L.load_log(shared_data / "arpl-cf21-imu-pwm" / "log15")
    start = pwm_params(NOMINAL).replace(arm_length=jnp.asarray(0.028 * np.sqrt(2.0)))
    fit = ("C_F", "thrust_const", "Ixx", "Iyy", "tau_up", "tau_down", "delay", "com", "C_M", "rate_damping_z")
    fitted, report = I.identify(
        log, start, fit + ("torque_bias_z",), time_ranges=[(55.0, 90.0)], window=0.1, progress=False
    )
    assert float(fitted.thrust_const) == pytest.approx(0.02127, rel=0.15)  # authors: 0.02127 N per motor
    # Thrust per motor at a typical flight command (x = 0.6) against the authors' polynomial.
    x = 0.6
    ours = float(fitted.thrust_const + fitted.thrust_coef * (x * 65535.0) ** 2)
    assert ours == pytest.approx(0.02127 - 0.01118 * x + 0.1201 * x**2, rel=0.05)
    assert report.fit["validation"]["accel"]["r2"] > 0.7  # the constant term explains the accelerometer
    ixx, iyy = (float(v) for v in fitted.inertia[:2])
    assert 1.2e-5 < ixx < 1.8e-5 and 1.2e-5 < iyy < 1.8e-5
    # The roll/pitch trim as a centre of mass (carried to other flights, unlike a per-flight torque bias):
    # measured -0.43 mm, -0.11 mm.
    assert -0.6e-3 < float(fitted.com_offset[0]) < -0.3e-3 and abs(float(fitted.com_offset[1])) < 0.3e-3
    # quadjax evaluate (whole flights, impacts dropped): this set predicts the two other flights 0.2 s ahead
    # better than every literature set; with the 0.05 s disturbance observer it beats persistence on both, open
    # loop only on the yaw flight log16 (measured: log10 1.60 vs 1.10, log16 2.56 vs 2.66 open loop; 0.80 vs 0.95
    # and 1.94 vs 2.73 with the observer; see docs/evaluate.md).
    from quadjax.sysid import evaluation as E

    sets = [E.ParamSet("id15", fitted, delay=report.params["delay"]["value"])]
    presets = [E.load_param_set(p, mass=0.027, command_unit="pwm") for p in sorted(qj.PRESETS)]
    for name in ("log10", "log16"):
        flight = L.load_log(shared_data / "arpl-cf21-imu-pwm" / name)
        compiled = E._simulate._cache_size()
        rep = E.evaluate(flight, sets + presets, horizon=0.2)
        # The identified set (a delay, a centre of mass, a yaw damping) and the presets: one compiled program.
        assert E._simulate._cache_size() - compiled <= 1
        assert rep.sets["id15"]["gyro_rmse"] < min(rep.sets[p]["gyro_rmse"] for p in qj.PRESETS), name
        assert any("contact" in n for n in rep.notes), name  # each ends in a crash
        if name == "log16":
            assert rep.best == "id15"
        obs = E.evaluate(flight, sets, horizon=0.2, observer=0.05)
        assert obs.best == "id15" and obs.sets["id15"]["gyro_rmse"] < 0.9 * obs.sets["persistence"]["gyro_rmse"]
    # Second stage on the same flight, dead-reckoned with the horizontal velocity drag-aided (the accelerometer's
    # x/y reading calibrated against the dead-reckoned velocity: measured 0.42 / 0.48 1/s, R² 0.79): the
    # rotor-drag moment, linear in the body velocity, with everything else held (measured +2.5e-4 / -2.5e-4 N m
    # per m/s).
    delay = report.params["delay"]["value"]
    cal = L.imu_drag(L.dead_reckoning(log), time_ranges=[(55.0, 90.0)])
    assert 0.35 < cal["drag_per_mass"][0] < 0.5 and 0.4 < cal["drag_per_mass"][1] < 0.55 and min(cal["r2"]) > 0.7
    drag_set, drag_report = I.identify(
        L.dead_reckoning(log, drag=cal),
        fitted,
        ("velocity_moment",),
        fix={"delay": delay},
        time_ranges=[(55.0, 90.0)],
        progress=False,
    )
    vm = np.asarray(drag_set.velocity_moment)
    assert 1.5e-4 < vm[0, 1] < 3.5e-4 and -3.5e-4 < vm[1, 0] < -1.5e-4  # roll from lateral, pitch from forward
    assert drag_report.fit["validation"]["gyro"]["rmse"] < 0.8 * report.fit["validation"]["gyro"]["rmse"]
    # It carries to the other flights, dead-reckoned with the log15 calibration, and beats persistence open loop
    # on both (measured 0.2 s ahead: log10 1.04 against persistence 1.11, log16 2.04 against 2.50).
    both = sets + [E.ParamSet("id15_drag", drag_set, delay=delay)]
    for name in ("log10", "log16"):
        flight = L.dead_reckoning(L.load_log(shared_data / "arpl-cf21-imu-pwm" / name), drag=cal)
        rep = E.evaluate(flight, both, horizon=0.2)
        assert rep.best == "id15_drag", (name, rep.sets)
        assert rep.sets["id15_drag"]["gyro_rmse"] < 0.97 * rep.sets["persistence"]["gyro_rmse"], name


def test_real_flights_each_alone_hover_log_does_not_determine_inertia(shared_data):
    """ARPL: log15 (roll/pitch) determines Ixx/Iyy, log10 (thrust) does not and says what to fly (log16 too, docs/sysid.md)."""
    from quadjax.sysid.consistency import identify_each

    folder = shared_data / "arpl-cf21-imu-pwm"
    logs = [L.load_log(folder / n) for n in ("log10", "log15")]
    start = pwm_params(NOMINAL).replace(arm_length=jnp.asarray(0.0396))
    ranges = [(0, 35, 65), (1, 55, 90)]  # the authors' windows, per log
    fit = ("C_F", "thrust_const", "Ixx", "Iyy", "tau", "delay", "torque_bias")
    from quadjax.sysid.identification import problem as P

    compiled = P._linearise_jit._cache_size()
    _, rep = identify_each(logs, start, fit, time_ranges=ranges, joint=False, progress=False)
    # The shorter flight's windows batched as the longer one's (35 s, fitted first): one compiled Jacobian.
    assert P._linearise_jit._cache_size() - compiled <= 1
    for name in ("Ixx", "Iyy"):
        row = rep.spread[name]
        assert row["identified_by"] == [str(folder / "log15")], name
        assert str(folder / "log10") in row["not_identified_by"]
        assert "roll and pitch excitation" in row["not_identified_by"][str(folder / "log10")]
        assert 1.2e-5 < row["mean"] < 1.8e-5, name  # log15 alone: 1.46e-5 / 1.58e-5 at the 0.028 m lever
    c_f = rep.spread["C_F"]  # thrust: both logs agree within 15 %
    assert len(c_f["identified_by"]) == 2 and c_f["relative_spread"] < 0.15
    assert any("only log15 determines it" in n for n in rep.notes)
