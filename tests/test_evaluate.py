"""quadjax evaluate: open-loop prediction over a horizon, the persistence baseline, ranking, errors."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.sysid import evaluation as E
from quadjax.sysid import identification as I
from quadjax.sysid import logs as L
from quadjax.sysid.synthetic import SensorNoise, excitation_flight

NOMINAL = qj.preset("crazyflie21", dtype=jnp.float64)
TRUE = NOMINAL.replace(
    thrust_coef=NOMINAL.thrust_coef * 1.08,
    moment_coef=NOMINAL.moment_coef * 0.9,
    inertia=NOMINAL.inertia * jnp.array([1.15, 0.9, 1.2]),
)


@pytest.fixture(scope="module")
def flight():
    return excitation_flight(
        TRUE,
        duration=6.0,
        rate=250.0,
        controller_params=NOMINAL,
        seed=4,
        noise=SensorNoise(gyro=0.02, accel=0.2, pos=5e-4, quat=5e-3),
    )


def test_true_parameters_rank_first_and_beat_persistence(flight):
    sets = [
        E.ParamSet("nominal", NOMINAL),
        E.ParamSet("truth", TRUE),
        E.ParamSet("heavy_inertia", TRUE.replace(inertia=TRUE.inertia * 3.0)),
    ]
    rep = E.evaluate(flight, sets, horizon=0.2)
    assert rep.best == "truth" and rep.ranked_by == "gyro_rmse"
    rows = rep.sets
    assert set(rows) == {"nominal", "truth", "heavy_inertia", "persistence", "zero_rates"}
    # The true model predicts 0.2 s ahead to about the gyro noise (0.02 rad/s per axis, 0.035 as a norm);
    # every other set is worse, and persistence (rates held) much worse on this excited flight.
    assert rows["truth"]["gyro_rmse"] < 0.06
    assert rows["truth"]["gyro_rmse"] < 0.5 * rows["nominal"]["gyro_rmse"] < rows["heavy_inertia"]["gyro_rmse"]
    assert rows["truth"]["gyro_rmse"] < 0.2 * rows["persistence"]["gyro_rmse"]
    for k in ("attitude_rmse_deg", "position_rmse"):
        assert rows["truth"][k] < 0.5 * rows["persistence"][k], k
    assert rows["truth"]["velocity_rmse"] is None  # the log has position, not velocity
    assert (
        rows["truth"]["windows"] == 27
    )  # starts every 0.2 s after the 0.5 s pre-roll, each with 0.2 s of log after it
    assert rows["truth"]["horizon_s"] == pytest.approx(0.2)
    # Error grows with the horizon for persistence, and the curve ends at the RMSE of the last step.
    c = np.asarray(rep.curve["persistence"]["gyro_rmse"])
    assert c.shape == (50,) and c[-1] > 3 * c[0]
    d = rep.to_dict()
    assert json.loads(json.dumps(d))["best"] == "truth"
    # The RMSE over the first h seconds, h = 0.01 ... 0.2 s: the RMSE of the first k steps of the curve, the last
    # column the table's number; in the JSON and the summary.
    over = d["over_horizon"]
    assert len(over["horizon_s"]) == 5  # the steps of 4 ms nearest 0.01, 0.02, 0.05, 0.1 and 0.2 s
    np.testing.assert_allclose(over["horizon_s"], [0.01, 0.02, 0.05, 0.1, 0.2], atol=0.002 + 1e-12)
    for label in rows:
        for k in ("gyro_rmse", "position_rmse"):
            first = [int(round(h / 0.004)) for h in over["horizon_s"]]
            want = [np.sqrt(np.mean(np.asarray(rep.curve[label][k])[:n] ** 2)) for n in first]
            np.testing.assert_allclose(over[label][k], want, rtol=1e-12)
            assert over[label][k][-1] == pytest.approx(rows[label][k], rel=1e-9)
    text = rep.summary()
    assert "gyro over the first h s" in text and "h = 0.1 " in text, text


def test_persistence_is_exact_for_constant_rates():
    """Constant body rates, no attitude logged: the gyro-integrated reference equals the held rates exactly."""
    n = 400
    t = np.arange(n) / 200.0
    w = np.array([0.3, -0.2, 0.5])
    u_h = float(qj.hover_command(NOMINAL))
    log = L.FlightLog(
        time=t,
        commands=np.full((n, 4), u_h),
        command_unit="rpm",
        gyro=np.tile(w, (n, 1)),
        accel=np.tile([0.0, 0.0, 9.81], (n, 1)),
    )
    rep = E.evaluate(log, [E.ParamSet("nominal", NOMINAL)], horizon=0.1, preroll=0.1)
    assert rep.sets["persistence"]["gyro_rmse"] < 1e-12
    assert rep.sets["persistence"]["attitude_rmse_deg"] < 1e-9
    assert rep.sets["persistence"]["velocity_rmse"] is None and rep.sets["persistence"]["position_rmse"] is None
    assert any("gyro integrated" in n for n in rep.notes)
    # Zero rates: the gyro error is |w| at every step, the attitude error the angle turned, |w| k dt after k steps.
    zero = rep.sets["zero_rates"]
    steps = np.arange(1, 21)
    assert zero["gyro_rmse"] == pytest.approx(np.linalg.norm(w), rel=1e-12)
    want = np.degrees(np.linalg.norm(w) / 200.0 * np.sqrt(np.mean(steps**2)))
    assert zero["attitude_rmse_deg"] == pytest.approx(want, rel=1e-9)
    assert zero["source"].startswith("baseline: body rates zero")


def test_zero_rates_baseline_on_oscillating_rates_and_the_note_for_a_set_between_the_baselines():
    """Body rates ω_x = A sin(2π f t) with the horizon 0.8 of a period: over the windows (starts 0.8 periods apart,
    so five phases evenly spread), a prediction ω̂(s) = ω(t) g(s) from the window's start t has the mean square
    error (A²/2) (1 + g² − 2 g cos 2πfs) at s: persistence (g = 1), zero rates (g = 0) and a set whose only
    torque is a rate damping, g = exp(−s D / Ixx). That set beats persistence but not zero rates, and a note says
    so."""
    rate, amp, f, horizon = 200.0, 0.5, 4.0, 0.2
    t = np.arange(int(5.3 * rate)) / rate
    phi = -amp / (2 * np.pi * f) * np.cos(2 * np.pi * f * t)
    u_h = float(qj.hover_command(NOMINAL))
    log = L.FlightLog(
        time=t,
        commands=np.full((len(t), 4), u_h),
        command_unit="rpm",
        gyro=np.stack([amp * np.sin(2 * np.pi * f * t), 0 * t, 0 * t], axis=-1),
        quat=np.stack([np.cos(phi / 2), np.sin(phi / 2), 0 * t, 0 * t], axis=-1),
    )
    decay = 10.0  # 1/s: 0.38 rad/s, between zero rates (0.35) and persistence (0.55)
    damped = NOMINAL.replace(rate_damping=jnp.array([decay, decay, decay]) * NOMINAL.inertia)
    rep = E.evaluate(log, [E.ParamSet("damped", damped)], horizon=horizon, preroll=0.1)
    assert rep.sets["damped"]["windows"] % 5 == 0
    s = np.arange(1, int(horizon * rate) + 1) / rate
    for label, g in (("persistence", 1.0), ("zero_rates", 0.0), ("damped", np.exp(-decay * s))):
        want = np.sqrt(np.mean(0.5 * amp**2 * (1 + g**2 - 2 * g * np.cos(2 * np.pi * f * s))))
        assert rep.sets[label]["gyro_rmse"] == pytest.approx(want, rel=1e-3), label
    assert rep.best == "zero_rates"
    assert any(n.startswith("damped: better than persistence but not than zero body rates") for n in rep.notes)


def test_disturbance_observer_recovers_a_torque_the_model_lacks(flight):
    """A set that lacks the vehicle's trim (here: a centre-of-mass offset the flight did not have, so a torque
    about x the model applies and the vehicle never felt) drifts open loop; the observer estimates that torque
    from the 0.05 s before each window and holds it, which brings the set back near the true parameters."""
    wrong = TRUE.replace(com_offset=jnp.array([0.0, 4e-4]))  # 4e-4 m x hover thrust: about 1.3e-4 N m about x
    sets = [E.ParamSet("truth", TRUE), E.ParamSet("wrong_trim", wrong)]
    open_loop = E.evaluate(flight, sets, horizon=0.2).sets
    obs = E.evaluate(flight, sets, horizon=0.2, observer=0.05)
    assert open_loop["wrong_trim"]["gyro_rmse"] > 10 * open_loop["truth"]["gyro_rmse"]
    rows = obs.sets
    # Measured: open loop 0.044 (truth) and 0.93 (wrong trim) rad/s; with the observer 0.10 and 0.17; persistence
    # 11. What is left for the wrong trim is its torque's change with thrust over the horizon (the observer holds
    # it constant); the truth pays the gyro noise differentiated over 0.05 s and held.
    assert rows["wrong_trim"]["gyro_rmse"] < 0.25 * open_loop["wrong_trim"]["gyro_rmse"]
    assert rows["truth"]["gyro_rmse"] < 0.15
    assert rows["wrong_trim"]["gyro_rmse"] < 0.03 * rows["persistence"]["gyro_rmse"]
    assert any("disturbance observer" in n for n in obs.notes)
    # Windows start 0.05 s later in the range (the 6 s flight still holds 27), persistence judged on the same ones.
    assert rows["truth"]["windows"] == rows["persistence"]["windows"] == 27
    with pytest.raises(ValueError, match=r"observer = -0.1 s: expected >= 0"):
        E.evaluate(flight, sets, observer=-0.1)


def test_windows_with_a_contact_force_are_dropped(flight):
    """An impact (an accelerometer spike no rotor thrust gives) is out of every free-flight model: its windows
    are dropped in evaluate and identify alike, and said so."""
    acc = flight.accel.copy()
    hit = (flight.time > 3.02) & (flight.time < 3.05)
    acc[hit] = [40.0, -80.0, 120.0]  # about 15 g
    crashed = flight.replace(accel=acc)
    rep = E.evaluate(crashed, [E.ParamSet("truth", TRUE)], horizon=0.2)
    assert rep.sets["truth"]["windows"] == 26  # 27 without the spike: it falls inside one window
    assert any("1 window(s) dropped" in n and "contact" in n for n in rep.notes)
    thr = I.contact_threshold(TRUE, flight.commands, 4)
    assert 2.0 * 9.81 < thr < 100.0  # twice what the rotors give at the flight's highest command
    w, info = I.make_windows(
        [crashed], TRUE, dt=0.004, window=0.1, preroll=0.2, signals=["gyro"], use_rotor_speed=False
    )
    assert info[0]["windows_dropped_contact"] == 1 and w.num == info[0]["windows"]
    with pytest.raises(L.LogError, match=r"every flying window of 0.1 s shows a contact force"):
        I.make_windows(
            [crashed],
            TRUE,
            dt=0.004,
            window=0.1,
            preroll=0.2,
            signals=["gyro"],
            use_rotor_speed=False,
            max_specific_force=1.0,
        )


def test_identified_json_round_trips_into_evaluate(tmp_path, flight):
    fitted, report = I.identify(flight, NOMINAL, ("C_F", "Ixx", "Iyy"), progress=False, max_iterations=5, optax_steps=0)
    path = tmp_path / "my_fit.json"
    path.write_text(report.to_json())
    ps = E.load_param_set(str(path), mass=float(TRUE.mass), command_unit="rpm")
    assert ps.label == "my_fit"
    for f in qj.params.FIELD_SHAPES:
        np.testing.assert_allclose(getattr(ps.params, f), getattr(fitted, f), rtol=1e-12, err_msg=f)
    p = E.load_param_set("crazyflie21", mass=0.0347, command_unit="pwm")
    assert p.params.command_unit == "pwm" and float(p.params.mass) == 0.0347


def test_identify_starts_from_a_json_and_holds_the_rest(tmp_path, flight, capsys):
    """Staged identification: yaw terms on one flight with every other parameter (and the delay) from a JSON."""
    from quadjax.cli import main

    first = TRUE.replace(moment_coef=NOMINAL.moment_coef)  # a vehicle known except for its yaw moment
    start = tmp_path / "first.json"  # what identify --json writes: the vehicle block and the delay
    start.write_text(
        json.dumps({"vehicle": qj.params.params_to_dict(first), "fixed": {"delay": {"value": 0.004, "unit": "s"}}})
    )
    log = tmp_path / "flight.npz"
    L.save_npz(log, flight)
    out = tmp_path / "yaw.json"
    argv = ["identify", str(log), "--mass", str(float(TRUE.mass)), "--motor-unit", "rpm", "--preset", str(start)]
    assert main(argv + ["--fit", "C_M", "--quiet", "--max-iterations", "8", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"start: every parameter from {start}; its delay 0.004 s held" in text
    data = json.loads(out.read_text())
    assert data["fixed"]["delay"]["value"] == pytest.approx(0.004)
    assert data["fixed"]["Ixx"]["value"] == pytest.approx(float(first.inertia[0]), rel=1e-12)
    assert data["params"]["C_M"]["value"] == pytest.approx(float(TRUE.moment_coef), rel=0.03)
    assert main(argv[:-1] + [str(tmp_path / "missing.json"), "--fit", "C_M"]) == 2
    assert "--preset '" in capsys.readouterr().err


def test_bad_input_is_a_clear_error(tmp_path, flight):
    with pytest.raises(ValueError, match=r"--params 'crazyflie99': not a preset \(expected one of \['crazyflie20'"):
        E.load_param_set("crazyflie99", mass=0.03, command_unit="rpm")
    with pytest.raises(ValueError, match=r"no such file, and not a preset"):
        E.load_param_set(str(tmp_path / "missing.json"), mass=0.03, command_unit="rpm")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"bad.json: not a readable JSON file"):
        E.load_param_set(str(bad), mass=0.03, command_unit="rpm")
    bad.write_text(json.dumps({"params": {}}))
    with pytest.raises(ValueError, match=r"bad.json: no 'vehicle' block"):
        E.load_param_set(str(bad), mass=0.03, command_unit="rpm")
    bad.write_text(json.dumps({"vehicle": {**qj.params.params_to_dict(NOMINAL), "inertia": [1e-5, 1e-5]}}))
    with pytest.raises(ValueError, match=r"vehicle.inertia has shape \(2,\), expected \(3,\)"):
        E.load_param_set(str(bad), mass=0.03, command_unit="rpm")
    with pytest.raises(ValueError, match=r"mass = 0.0 kg: expected > 0"):
        E.load_param_set("crazyflie21", mass=0.0, command_unit="rpm")
    with pytest.raises(ValueError, match=r"eschmann2024: cannot be evaluated with commands in rpm"):
        E.load_param_set("eschmann2024", mass=0.03, command_unit="rpm")
    accel_only = flight.replace(gyro=None, quat=None, pos=None, vel=None)
    with pytest.raises(L.LogError, match=r"missing required signals for evaluate: need gyro, attitude"):
        E.evaluate(accel_only, [E.ParamSet("n", NOMINAL)])
    with pytest.raises(ValueError, match=r"labels \['persistence'\] used twice \(or reserved"):
        E.evaluate(flight, [E.ParamSet("persistence", NOMINAL)])
    with pytest.raises(ValueError, match=r"labels \['zero_rates'\] used twice \(or reserved"):
        E.evaluate(flight, [E.ParamSet("zero_rates", NOMINAL)])


def test_cli_evaluate_on_a_firmware_named_log(tmp_path, flight, capsys):
    from quadjax.cli import main

    path = tmp_path / "flight.bin"
    L.write_crazyflie_log(path, flight)
    out = tmp_path / "eval.json"
    argv = [
        "evaluate",
        str(path),
        "--mass",
        str(float(TRUE.mass)),
        "--motor-unit",
        "rpm",
        "--params",
        "crazyflie21",
        "--params",
        "luis2016",
        "--horizon",
        "0.1",
        "--json",
        str(out),
        "--plot",
        str(tmp_path / "eval.png"),
        "--response",
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "torque response:" in text
    resp = json.loads(out.read_text())["torque_response"]
    assert resp["crazyflie21"]["frequency_hz"] == [0.5, 1.0, 2.0, 5.0, 10.0] and resp["crazyflie21"]["segment_s"] == 2.0
    for axis in ("roll", "pitch", "yaw"):
        assert all(g is not None and g > 0 for g in resp["luis2016"][axis]["gain"]), axis
    assert (
        "commands <- fixedFrequency/motor.m1..m4" in text
        and "pos <- pose/locSrv.x..z" in text
        and "persistence" in text
    )
    data = json.loads(out.read_text())
    assert set(data["sets"]) == {"crazyflie21", "luis2016", "persistence", "zero_rates"}
    for row in data["sets"].values():
        assert {"gyro_rmse", "attitude_rmse_deg", "velocity_rmse", "position_rmse", "windows", "horizon_s"} <= set(row)
    assert data["best"] in data["sets"] and (tmp_path / "eval.png").stat().st_size > 1000
    assert main(["evaluate", str(path), "--mass", "0.03", "--params", "nope"]) == 2
    assert "'nope': not a preset" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", str(path), "--mass", "-1", "--params", "crazyflie21"])
    assert "expected a positive finite number" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", str(path), "--mass", "0.03", "--params", "crazyflie21", "--observer", "-0.05"])
    assert "--observer" in capsys.readouterr().err
