"""quadjax.sysid.closed_loop: the attitude controller in the loop, against a closed loop integrated by scipy."""

import bisect
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import DOP853, solve_ivp

import quadjax as qj
from quadjax.control.pid import mixer_matrix
from quadjax.model import Model
from quadjax.params import thrust_to_command
from quadjax.sysid import closed_loop as cl
from quadjax.sysid.equation_error import rotor_torque
from quadjax.sysid.logs import FlightLog, LogError

PARAMS = qj.preset("crazyflie21", dtype=jnp.float64)
INERTIA = 2.0e-5  # kg m^2, roll and pitch of the simulated vehicle
SCALE = 5.0e-8  # N m per firmware unit of the rate loop's output
DT = 0.01
PID = cl.CRAZYFLIE_PID


def _flight(
    seed: int,
    seconds: float = 60.0,
    disturbance: float = 0.0,
    tones: int = 5,
    loop: cl.AttitudePID = PID,
    delay: float = cl.ACTUATION_DELAY,
) -> FlightLog:
    """Roll and pitch under the firmware's cascade, written out here as a continuous system and integrated
    by scipy: attitude error (deg) -> rate set-point ``kp e + ki ∫e`` (deg/s) -> torque ``SCALE · kp_r · (rate
    set-point − ω)`` -> ``I ω̇ = torque(t − delay) + d(t)``: the body feels the controller's torque ``delay``
    seconds late (the motors' response; a delay differential equation, integrated by the method of steps, each
    step no longer than the delay so that the state it needs lies in the steps already taken; at rest before
    the start). The set-point is a sum of sines (0.2-2 Hz, a few degrees); ``d`` a torque the controller answers
    and the log does not show (``tones`` sines of 0.3-3 Hz, ``disturbance`` N m RMS; with many tones, a
    stationary random torque). Logged at 100 Hz: the gyro, the on-board attitude, the set-point and the motor
    commands that give the controller's (undelayed) torque through the preset's thrust law."""
    rng = np.random.default_rng(seed)
    f_sp, a_sp, p_sp = rng.uniform(0.2, 2.0, (2, 6)), rng.uniform(1.0, 3.0, (2, 6)), rng.uniform(0, 6.3, (2, 6))
    f_d, p_d = rng.uniform(0.3, 3.0, (2, tones)), rng.uniform(0, 6.3, (2, tones))

    w_sp, w_d = 2 * np.pi * f_sp, 2 * np.pi * f_d  # rad/s (the right-hand sides' arithmetic, in their order)
    d_scale = disturbance * np.sqrt(2 / tones)

    def setpoint(t):  # rad
        return np.radians((a_sp * np.sin(w_sp * t + p_sp)).sum(axis=-1))

    def dist(t):
        return d_scale * np.sin(w_d * t + p_d).sum(axis=-1)

    def torque(t, x):
        w, att, i_att = x[0:2], x[2:4], x[4:6]
        e = np.degrees(setpoint(t) - att)
        rate_sp = loop.attitude_kp * e + loop.attitude_ki * i_att
        return SCALE * loop.rate_kp * (rate_sp - np.degrees(w)), e

    t = DT * np.arange(int(seconds / DT))
    if delay == 0:

        def rhs(t, x):
            tau, e = torque(t, x)
            return np.concatenate([(tau + dist(t)) / INERTIA, x[0:2], e])

        sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(6), method="DOP853", t_eval=t, rtol=1e-10, atol=1e-13)
        x = sol.y.T
    else:
        starts, pieces = [], []  # the steps taken: their start times and dense outputs

        def state(s):
            return np.zeros(6) if s <= 0 else pieces[bisect.bisect_right(starts, s) - 1](s)

        def rhs(t, x):
            tau = torque(t - delay, state(t - delay))[0]
            return np.concatenate([(tau + dist(t)) / INERTIA, x[0:2], np.degrees(setpoint(t) - x[2:4])])

        solver = DOP853(rhs, 0.0, np.zeros(6), t[-1], max_step=delay, rtol=1e-10, atol=1e-13)
        while solver.status == "running":
            solver.step()
            starts.append(solver.t_old)
            pieces.append(solver.dense_output())
        assert solver.status == "finished"
        x = np.array([state(tk) for tk in t])
    tau = np.array([torque(tk, xk)[0] for tk, xk in zip(t, x)])
    model = Model(motor_lag=False)
    weight = np.full(len(t), float(PARAMS.mass * PARAMS.gravity))
    wrench = np.column_stack([weight, tau / float(PARAMS.arm_length), np.zeros(len(t))])  # T, τx/L, τy/L, τz/κ
    forces = wrench @ mixer_matrix(model).T
    commands = np.asarray(thrust_to_command(PARAMS, jnp.asarray(forces)))
    w3 = np.column_stack([x[:, 0:2], np.zeros(len(t))])
    # The commands give the controller's torque back through the thrust law and the layout.
    np.testing.assert_allclose(rotor_torque(model, PARAMS, commands, w3, DT)[:, :2], tau, rtol=1e-6, atol=1e-12)
    zero = np.zeros((len(t), 1))
    return FlightLog(
        time=t,
        commands=commands,
        command_unit="rpm",
        gyro=w3,
        att_onboard=np.column_stack([x[:, 2:4], zero]),
        att_setpoint=np.column_stack([setpoint(t[:, None, None]), zero]),
        source=f"closed loop, seed {seed}",
    )


@pytest.fixture(scope="module")
def flights():
    return {"a": _flight(1), "b": _flight(2), "a_disturbed": _flight(1, disturbance=2e-5)}


def test_controller_fit_recovers_the_rate_loop(flights):
    """The logged torque is the rate loop's proportional term exactly: its gain comes back as SCALE within
    1e-3 (the log's integrals are sums at 100 Hz), the derivative's as 0 within 1e-3 of the proportional
    one's contribution, R^2 above 0.9999."""
    fit = cl.fit_controller(flights["a"], PARAMS)
    for axis in ("roll", "pitch"):
        p, i, d = fit[axis]["gain"]
        assert p == pytest.approx(SCALE, rel=1e-3), axis
        assert i == 0.0 and abs(d * PID.rate_kd) < 1e-3 * SCALE * PID.rate_kp, axis
        assert fit[axis]["r2"] > 0.9999
    assert fit["terms"] == ["P", "D"] and fit["dt"] == pytest.approx(DT)
    # With the integral term too, its gain comes back as 0 (the simulated rate loop has none).
    with_i = cl.fit_controller(flights["a"], PARAMS, terms=("P", "I", "D"))
    assert abs(with_i["roll"]["gain"][1] * PID.rate_ki) < 1e-3 * SCALE * PID.rate_kp


def test_prediction_matches_scipy_on_another_flight(flights):
    """Fitted on one flight, with the true inertia, the closed loop predicts a second flight's roll and pitch
    rates 0.2 s ahead within 1 % of persistence's error (the controller updated at 2 kHz against scipy's
    continuous one; measured 0.4 %), within 2 % at the firmware's 500 Hz (1.6 %); without the body's 10 ms delay
    behind the controller, at least twice as far off (1.5 % and 1.2 % at 2 kHz); a wrong inertia (5x) predicts
    worse; holding the set-point, worse than following it."""
    ctrl = cl.fit_controller(flights["a"], PARAMS)
    assert ctrl["delay"] == cl.ACTUATION_DELAY == 0.01
    params = PARAMS.replace(inertia=jnp.array([INERTIA, INERTIA, float(PARAMS.inertia[2])]))
    fine = cl.closed_loop_prediction(flights["b"], params, ctrl, rate=2000.0)
    undelayed = cl.closed_loop_prediction(flights["b"], params, {**ctrl, "delay": 0.0}, rate=2000.0)
    for ax in range(2):
        assert fine["per_axis"]["closed_loop"][ax] < 0.01 * fine["per_axis"]["persistence"][ax], ax
        assert undelayed["per_axis"]["closed_loop"][ax] > 2 * fine["per_axis"]["closed_loop"][ax], ax
    r = cl.closed_loop_prediction(flights["b"], params, ctrl)
    roll, pitch, yaw = r["per_axis"]["closed_loop"]
    for ax, got in enumerate((roll, pitch)):
        assert got < 0.02 * r["per_axis"]["persistence"][ax], (ax, got)
    assert yaw == 0.0 and list(r["rmse"]) == list(cl.PREDICTIONS)
    assert r["horizon_s"] == pytest.approx(0.2) and r["windows"] > 1000
    wrong = cl.closed_loop_prediction(flights["b"], params.replace(inertia=params.inertia * 5), ctrl)
    assert wrong["rmse"]["closed_loop"] > 10 * r["rmse"]["closed_loop"]
    held = cl.closed_loop_prediction(flights["b"], params, ctrl, hold_setpoint=True)
    assert r["rmse"]["closed_loop"] < held["rmse"]["closed_loop"] < held["rmse"]["persistence"]


def test_inertia_from_the_closed_loop(flights):
    """The inertia whose closed loop predicts the flight best is the simulated one: within 2 % with nothing
    the log does not show and the controller updated at 2 kHz (the simulated one runs in continuous time; both
    with the body 10 ms behind the controller, :data:`ACTUATION_DELAY`), within 10 % with a disturbance torque of
    2e-5 N m RMS (the controller answers it, which biases a regression of the commands; the set-point does not see
    it), and its range brackets it (the l2 loss's; the default l1 loss's to within 1 %: measured 8 % and 7 % high,
    its ranges from 1.1 % below and 0.9 % above). At the firmware's 500 Hz the sampling's half-update delay reads
    it 3-10 % high (measured 6 %)."""
    search = dict(bounds=(2e-6, 2e-4), points=17)  # the default spacing (a factor 1.33), over the part that matters
    clean = cl.closed_loop_inertia(flights["a"], PARAMS, rate=2000.0, **search)
    disturbed = cl.closed_loop_inertia(flights["a_disturbed"], PARAMS, rate=2000.0, **search)
    disturbed_l2 = cl.closed_loop_inertia(flights["a_disturbed"], PARAMS, rate=2000.0, loss="l2", **search)
    sampled = cl.closed_loop_inertia(flights["a"], PARAMS, **search)
    assert clean["loss"] == "l1" and disturbed_l2["loss"] == "l2"
    for name in ("Ixx", "Iyy"):
        assert clean[name]["value"] == pytest.approx(INERTIA, rel=0.02), name
        for got, margin in ((disturbed, 1.01), (disturbed_l2, 1.0)):
            assert got[name]["value"] == pytest.approx(INERTIA, rel=0.10), name
            lo, hi = got[name]["range"]
            assert lo < margin * INERTIA and INERTIA < hi and hi / lo < 3, (name, lo, hi)
            assert got[name]["verdict"] == "identified"
        # The mean of the windows' RMS is at most the RMSE over all of them; the l2 loss is that RMSE.
        assert disturbed[name]["loss"] <= disturbed[name]["rmse"]
        assert disturbed_l2[name]["loss"] == pytest.approx(disturbed_l2[name]["rmse"], rel=1e-12)
        assert 1.03 < sampled[name]["value"] / INERTIA < 1.10, name
    assert clean["controller"]["roll"]["r2"] > 0.9999


def test_bootstrap_interval_matches_the_spread_over_independent_flights():
    """The block bootstrap's spread of the inertia (one flight) against the spread of the inertia identified
    from independent flights of the same vehicle, each 30 s with a stationary random disturbance torque (60
    tones, 2e-5 N m RMS): within a factor 2 of each other, pooled over roll and pitch of 6 flights (measured
    2.4 % against 3.4 %). A flight too short for 5 blocks of 2 s gets no interval, and says why."""
    values, stds = [], []
    for seed in range(10, 16):
        r = cl.closed_loop_inertia(  # (undelayed flights, a third of the delayed ones' integration time)
            _flight(seed, seconds=30.0, disturbance=2e-5, tones=60, delay=0.0),
            PARAMS,
            bounds=(2e-6, 2e-4),
            points=17,
            delay=0.0,
        )
        assert r["bootstrap"] == {"block_s": cl.BOOTSTRAP_BLOCK, "resamples": 400, "blocks": 15}
        for name in ("Ixx", "Iyy"):
            lo, hi = r[name]["interval"]
            assert lo < r[name]["value"] < hi and r[name]["verdict"] == "identified"
            assert "68 % interval" in r[name]["why"]
        values.append([r[name]["value"] for name in ("Ixx", "Iyy")])
        stds.append([r[name]["rel_std"] for name in ("Ixx", "Iyy")])
    between = float(np.sqrt(np.mean(np.var(np.log(values), axis=0, ddof=1))))
    bootstrap = float(np.sqrt(np.mean(np.square(stds))))
    assert 0.5 < bootstrap / between < 2.0, (bootstrap, between)
    short = cl.closed_loop_inertia(
        _flight(10, seconds=8.0, disturbance=2e-5, tones=60, delay=0.0), PARAMS, bounds=(2e-6, 2e-4), points=17
    )
    assert short["bootstrap"]["blocks"] == 4 and short["Ixx"]["interval"] is None
    assert "no bootstrap interval: 4 block(s)" in short["Ixx"]["why"]


def test_a_flight_that_does_not_determine_the_inertia_says_so(flights):
    """Searched only far below the vehicle's inertia, the error falls towards the upper bound: not identified,
    and the report says what to fly."""
    r = cl.closed_loop_inertia(flights["a"], PARAMS, bounds=(1e-7, 2e-6), points=7)
    assert r["Ixx"]["verdict"] == "not identified" and "excitation" in r["Ixx"]["why"]
    assert r["Ixx"]["range"][1] == pytest.approx(2e-6)


def test_bad_input_is_refused_by_name(flights):
    log = flights["a"]
    with pytest.raises(LogError, match="missing att_setpoint.*controller.roll"):
        cl.fit_controller(log.replace(att_setpoint=None), PARAMS)
    with pytest.raises(ValueError, match="terms = \\('D',\\)"):
        cl.fit_controller(log, PARAMS, terms=("D",))
    with pytest.raises(ValueError, match="AttitudePID.rate_kp = -1"):
        dataclasses.replace(cl.CRAZYFLIE_PID, rate_kp=-1)
    with pytest.raises(ValueError, match="bounds"):
        cl.closed_loop_inertia(log, PARAMS, bounds=(1e-5, 1e-6))
    with pytest.raises(ValueError, match="delay = -0.01 s: expected the actuation delay, >= 0"):
        cl.fit_controller(log, PARAMS, delay=-0.01)
    ctrl = cl.fit_controller(log, PARAMS)
    with pytest.raises(ValueError, match="delay = 0.003 s is not a whole number of the controller's 0.002-s updates"):
        cl.closed_loop_prediction(log, PARAMS, {**ctrl, "delay": 0.003})
    with pytest.raises(ValueError, match="delay = nan s"):
        cl.closed_loop_prediction(log, PARAMS, {**ctrl, "delay": float("nan")})
    with pytest.raises(ValueError, match="inertia = .*expected \\(Ixx, Iyy\\) > 0"):
        cl.closed_loop_prediction(log, PARAMS, ctrl, inertia=(2e-5, -1.0))
    with pytest.raises(ValueError, match="lacks \\['pid'"):
        cl.closed_loop_prediction(log, PARAMS, {k: v for k, v in ctrl.items() if k != "pid"})
    # A controller whose torque has the wrong sign makes the loop run away: said, not returned as numbers.
    flipped = {**ctrl, "roll": {**ctrl["roll"], "gain": [-g for g in ctrl["roll"]["gain"]]}}
    params = PARAMS.replace(inertia=jnp.array([INERTIA, INERTIA, float(PARAMS.inertia[2])]))
    with pytest.raises(ValueError, match="roll loop diverges"):
        cl.closed_loop_prediction(log, params, flipped)


def test_nanobench_closed_loop_predicts_held_out_flights(nanobench):
    """Fitted on the three figure-8s, the inertia is 2.3-3.4e-5 kg m^2 (the preset's quadratic law carrying
    the weight at the flights' hover command, arm 0.046 m; measured 2.97, 2.99e-5) and the closed loop predicts
    the six other flights with a set-point (the trefoil's was not recorded) 0.2 s ahead 40 % better than
    persistence at least (measured 0.268 against 0.504 rad/s) and better than zero rates; with the set-point
    held at each window's start, nothing after it used, 15 % better (measured 0.394)."""
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import preset, pwm_params

    logs = {p.stem: qj.sysid.load_log(p) for p in sorted(nanobench.glob("*.csv"))}
    train = [log for name, log in logs.items() if "figure8" in name]
    test = [log for log in logs.values() if "figure8" not in log.source and log.att_setpoint is not None]
    assert len(test) == 6
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
    params = start.replace(thrust_coef=np.float64(float(start.mass * start.gravity) / 4 / hover_command_of(train) ** 2))
    ident = cl.closed_loop_inertia(train, params)
    for name in ("Ixx", "Iyy"):
        assert 2.3e-5 < ident[name]["value"] < 3.4e-5 and ident[name]["verdict"] == "identified", ident[name]
    inertia = [ident["Ixx"]["value"], ident["Iyy"]["value"]]
    r = cl.closed_loop_prediction(test, params, ident["controller"], inertia=inertia)
    assert r["rmse"]["closed_loop"] < 0.6 * r["rmse"]["persistence"]
    assert r["rmse"]["closed_loop"] < r["rmse"]["zero_rates"]
    held = cl.closed_loop_prediction(test, params, ident["controller"], inertia=inertia, hold_setpoint=True)
    assert held["rmse"]["closed_loop"] < 0.85 * held["rmse"]["persistence"]


def test_nanobench_figure8s_each_alone_give_one_inertia(nanobench):
    """Each figure-8 alone (the default command's linear law at its own hover command, arm 0.046 m): Ixx and Iyy
    in 1.0-3.0e-5 kg m^2, each within 12 % of the three's mean and within 20 % of one another (at most 1.2 times
    apart; measured 11 % and 10 %, 1.19 and 1.17 with the default l1 loss and the 10 ms actuation delay; 1.25 and
    1.20 without the delay). The l2 loss spreads them further (1.40 and 1.27: 7 of the fast figure-8's 412
    windows, a motor at full command in each, carry its value), which the l1 loss does not."""
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import linear_thrust, preset, pwm_params

    values = {"l1": [], "l2": []}
    for speed in ("slow", "medium", "fast"):
        log = qj.sysid.load_log(nanobench / f"B3_figure8_{speed}_rep1.csv")
        start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046), mass=np.float64(0.027))
        params = linear_thrust(start, hover_command_of([log]))
        for loss in values:
            r = cl.closed_loop_inertia(log, params, loss=loss)
            values[loss].append([r["Ixx"]["value"], r["Iyy"]["value"]])
    l1, l2 = np.array(values["l1"]), np.array(values["l2"])
    assert np.all((1.0e-5 < l1) & (l1 < 3.0e-5)), l1
    assert np.all(np.abs(l1 / l1.mean(axis=0) - 1) < 0.12), l1
    spread = l1.max(axis=0) / l1.min(axis=0)
    assert np.all(spread < 1.2), spread
    assert np.all(spread < l2.max(axis=0) / l2.min(axis=0)), (l1, l2)


def test_nanobench_attitude_setpoint_rebuilt_from_the_position_setpoint(nanobench):
    """The firmware's position controller with its default gains (nothing fitted) gives the logged attitude
    set-point of the nine NanoBench flights that log it from their position set-point and on-board estimate: R^2
    above 0.93 on roll and pitch (measured 0.945-0.999). The trefoil logs no attitude set-point: it is rebuilt,
    but the flight's commands do not follow the PID rate loop (its own proportional gain about a quarter of the
    figure-8's), so the check that keeps it out of a closed-loop prediction says so; the others pass it."""
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import linear_thrust, preset, pwm_params

    logs = {p.stem: qj.sysid.load_log(p) for p in sorted(nanobench.glob("*.csv"))}
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046), mass=np.float64(0.027))
    medium = logs["B3_figure8_medium_rep1"]
    params = linear_thrust(start, hover_command_of([medium]))
    controller = cl.fit_controller(medium, params)
    for name, log in logs.items():
        assert log.pos_setpoint is not None and log.pos_onboard is not None and log.vel_onboard is not None, name
        assert cl.carries_closed_loop(log), name
        if name.startswith("B9_trefoil"):
            assert log.att_setpoint is None
            why = cl.controller_mismatch(log, params, controller)
            assert why is not None and "do not follow the fitted rate loop" in why, why
            continue
        rebuilt = cl.attitude_setpoint_from_position(log.replace(att_setpoint=None))
        assert "att_setpoint_rebuilt" in rebuilt.meta and log.att_setpoint is not None  # the input unchanged
        flying = log.commands.min(axis=1) > 20000
        for ax in (0, 1):
            got, logged = rebuilt.att_setpoint[flying, ax], log.att_setpoint[flying, ax]
            r2 = 1 - np.mean((got - logged) ** 2) / np.var(logged)
            assert r2 > 0.93, (name, ax, r2)
        assert cl.controller_mismatch(log, params, controller) is None, name
    with pytest.raises(qj.sysid.LogError, match="missing pos_setpoint"):
        cl.attitude_setpoint_from_position(medium.replace(pos_setpoint=None))
    with pytest.raises(ValueError, match="velocity_kp"):
        cl.PositionPID(velocity_kp=-1.0)


def _mellinger_log(pitch: float, e_x: float, seconds: float = 1.0, vz_burst: float = 0.0) -> FlightLog:
    """A log at 100 Hz of a vehicle pitched by ``pitch`` (rad) with a constant position error ``e_x`` (m) in x, at
    rest, commands constant; ``vz_burst`` (m/s) in the on-board vertical velocity over 0.4-0.6 s."""
    t = DT * np.arange(int(seconds / DT))
    n = len(t)
    vel = np.zeros((n, 3))
    vel[(t >= 0.4) & (t < 0.6), 2] = vz_burst
    return FlightLog(
        time=t,
        commands=np.full((n, 4), 40000.0),
        command_unit="pwm",
        gyro=np.zeros((n, 3)),
        att_onboard=np.column_stack([np.zeros(n), np.full(n, pitch), np.zeros(n)]),
        pos_setpoint=np.column_stack([np.full(n, e_x), np.zeros(n), np.ones(n)]),
        pos_onboard=np.column_stack([np.zeros(n), np.zeros(n), np.ones(n)]),
        vel_onboard=vel,
        source="mellinger",
    )


def test_mellinger_setpoint_is_the_firmware_attitude_error():
    """The set-point rebuilt for the Mellinger controller is the on-board attitude less half its attitude error
    ``vee(R_dᵀR − RᵀR_d)``. Two cases worked by hand: level desired, vehicle pitched by α: the error is ``2 sin α``
    and the set-point pitch ``α − sin α``; level vehicle, a position error e in x (its integral ``e t`` since the
    motors started): the desired pitch is ``atan2(k_p e + k_i e t, m g)`` and the set-point ``sin`` of it. Where
    the on-board velocity makes the law's thrust part from the commands' (a take-off with feed-forward), those
    samples are named as excluded. And the rate loop it is written as gives the firmware's torque exactly:
    ``rate_kp (attitude_kp e − ω) = 2 k_R e − k_ω ω`` (rad)."""
    g = cl.CRAZYFLIE_MELLINGER
    alpha = 0.3
    out = cl.attitude_setpoint_from_mellinger(_mellinger_log(alpha, 0.0))
    np.testing.assert_allclose(out.att_setpoint[:, 1], alpha - np.sin(alpha), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.att_setpoint[:, [0, 2]], 0.0, atol=1e-12)
    e = 0.05
    log = _mellinger_log(0.0, e)
    out = cl.attitude_setpoint_from_mellinger(log)
    elapsed = log.time - log.time[0]
    desired = np.arctan2(g.kp_xy * e + g.ki_xy * e * elapsed, g.mass * 9.80665)
    np.testing.assert_allclose(out.att_setpoint[:, 1], np.sin(desired), rtol=1e-9)
    assert out.meta["att_setpoint_rebuilt"]["controller"] == "mellinger" and log.att_setpoint is None
    assert out.meta["att_setpoint_rebuilt"]["excluded"] == []
    burst = cl.attitude_setpoint_from_mellinger(_mellinger_log(0.0, 0.0, vz_burst=0.5))
    assert burst.meta["att_setpoint_rebuilt"]["excluded"] == [[pytest.approx(0.4), pytest.approx(0.6)]]
    loop = cl.mellinger.attitude_loop(g)
    e_att, w = np.array([1.5, -0.7]), np.array([12.0, -30.0])  # deg, deg/s
    np.testing.assert_allclose(
        loop.rate_kp * (loop.attitude_kp * e_att - w), 2 * g.kR_xy * np.radians(e_att) - g.kw_xy * np.radians(w)
    )
    with pytest.raises(qj.sysid.LogError, match="missing vel_onboard"):
        cl.attitude_setpoint_from_mellinger(log.replace(vel_onboard=None))
    with pytest.raises(ValueError, match="kR_xy"):
        cl.MellingerGains(kR_xy=-1.0)
    with pytest.raises(ValueError, match="firmware = 'indi'"):
        cl.closed_loop_prediction(log, PARAMS, {}, firmware="indi")


def test_mellinger_loop_in_closed_loop_against_scipy():
    """The Mellinger controller's roll and pitch law (``2 k_R e − k_ω ω``, its derivative term off) written as the
    cascade ``attitude_loop`` gives, closed around a rigid body and integrated by scipy: the controller fit gives
    its torque per unit back within 1 % and the closed loop at 2 kHz the inertia within 3 %; at the firmware's 500
    Hz, whose half-update delay a larger inertia mimics, up to 15 % high (measured 9 %: this loop is stiffer than
    the PID's, 7 against 6 1/s on attitude and 349 against 250 per deg/s on the rate). ``for_firmware`` carries a controller between the firmware's loops and
    back: the same gains per unit, the PID's constant its balance torque, none for the Mellinger."""
    loop = cl.mellinger.attitude_loop(cl.MellingerGains(kd_omega_rp=0.0))
    log = _flight(3, seconds=40.0, loop=loop)
    ctrl = cl.fit_controller(log, PARAMS, gains=loop, terms=("P",))
    for axis in ("roll", "pitch"):
        assert ctrl[axis]["gain"][0] == pytest.approx(SCALE, rel=0.01)
    fine = cl.closed_loop_inertia(log, PARAMS, gains=loop, terms=("P",), rate=2000.0)
    r = cl.closed_loop_inertia(log, PARAMS, gains=loop, terms=("P",))
    for name in ("Ixx", "Iyy"):
        assert fine[name]["value"] == pytest.approx(INERTIA, rel=0.03), fine[name]
        assert INERTIA < r[name]["value"] < 1.15 * INERTIA, r[name]
    mel = cl.for_firmware(ctrl, "mellinger")
    assert mel["firmware"] == "mellinger" and mel["roll"]["gain"] == ctrl["roll"]["gain"]
    assert mel["roll"]["constant"] == 0.0 and mel["pid"] == dataclasses.asdict(cl.mellinger.attitude_loop())
    back = cl.for_firmware(mel, "pid")
    assert back["pid"] == dataclasses.asdict(cl.CRAZYFLIE_PID) and back["pitch"]["constant"] == ctrl["trim"][1]
    assert cl.for_firmware(ctrl, "pid") is ctrl


def test_nanobench_trefoil_flown_by_the_mellinger_controller(nanobench):
    """NanoBench's trefoil was flown by the firmware's Mellinger controller (its README: 15 of the 28 trefoils).
    Judged by its own commands, ``flown_by`` says so, with the Mellinger law's default gains (R² above 0.75 on
    roll and pitch, measured 0.85, 0.85; the proportional gains within 20 % of the figure-8's PID, measured 2.6,
    3.0e-8 against 2.7e-8), and says "pid" for a PID flight; its take-off, where the high-level commander's
    feed-forward parts the law's thrust from the commands', is excluded. With the figure-8's controller and
    inertia the closed loop then predicts it 0.2 s ahead 40 % better than persistence at least and better than
    zero rates (measured 0.156 against 0.361 and 0.310)."""
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import linear_thrust, preset, pwm_params

    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046), mass=np.float64(0.027))
    medium = qj.sysid.load_log(nanobench / "B3_figure8_medium_rep1.csv")
    trefoil = qj.sysid.load_log(nanobench / "B9_trefoil_medium_rep1.csv")
    params = linear_thrust(start, hover_command_of([medium]))
    controller = cl.fit_controller(medium, params)
    name, note = cl.flown_by(trefoil, params, controller)
    assert name == "mellinger", note
    assert cl.flown_by(medium, params, controller)[0] == "pid"
    # A micro-SD log keeps the PID's stream, all zeros while the Mellinger flies: not taken for a set-point.
    zeros = trefoil.replace(att_setpoint=np.zeros((trefoil.num_samples, 3)))
    assert cl.flown_by(zeros, params, controller)[0] == "mellinger"
    rebuilt = cl.attitude_setpoint_from_mellinger(trefoil)
    own = cl.fit_controller(rebuilt, params, gains=cl.mellinger.attitude_loop())
    for axis in ("roll", "pitch"):
        assert own[axis]["r2"] > 0.75, own[axis]
        assert own[axis]["gain"][0] == pytest.approx(controller[axis]["gain"][0], rel=0.2), (
            own[axis],
            controller[axis],
        )
    take_off = rebuilt.meta["att_setpoint_rebuilt"]["excluded"][0]
    assert 2.0 < take_off[0] < 2.6 and 3.3 < take_off[1] < 4.0, take_off
    assert cl.which_firmware([trefoil], params) == "mellinger" and cl.which_firmware([medium], params) == "pid"
    # Fitted on the trefoil alone, in its own controller's loop, the inertia agrees with the figure-8s' (measured
    # 1.66, 1.79e-5 against 1.33-1.64e-5).
    alone = cl.closed_loop_inertia(trefoil, params, firmware="mellinger")
    assert alone["controller"]["firmware"] == "mellinger"
    for name in ("Ixx", "Iyy"):
        assert 1.2e-5 < alone[name]["value"] < 2.0e-5 and alone[name]["verdict"] == "identified", alone[name]
    # ... and, carried over to the PID's loop, predicts the figure-8 (measured 0.225 against persistence's 0.437).
    inertia = [alone["Ixx"]["value"], alone["Iyy"]["value"]]
    back = cl.closed_loop_prediction(medium, params, alone["controller"], inertia=inertia)
    assert back["rmse"]["closed_loop"] < 0.6 * back["rmse"]["persistence"], back["rmse"]
    r = cl.closed_loop_prediction(trefoil, params, controller, inertia=[1.3e-5, 1.45e-5], firmware="mellinger")
    assert r["rmse"]["closed_loop"] < 0.6 * r["rmse"]["persistence"], r["rmse"]
    assert r["rmse"]["closed_loop"] < r["rmse"]["zero_rates"], r["rmse"]
    # With a PID flight beside it, each closed with its own controller: the trefoil's share is the same numbers.
    both = cl.closed_loop_prediction(
        [medium, trefoil], params, controller, inertia=[1.3e-5, 1.45e-5], firmware=["pid", "mellinger"]
    )
    assert [p["firmware"] for p in both["per_log"]] == ["pid", "mellinger"]
    assert both["per_log"][1]["windows"] == r["windows"]
    for k, v in r["rmse"].items():
        assert both["per_log"][1]["rmse"][k] == pytest.approx(v, rel=1e-12)
    # Closed as the PID instead, the same flight is not predicted at all.
    pid = cl.closed_loop_prediction(trefoil, params, controller, inertia=[1.3e-5, 1.45e-5])
    assert pid["rmse"]["closed_loop"] > r["rmse"]["persistence"], pid["rmse"]
    # identify's closed-loop check on flights of both controllers: the inertia is the majority's (here, with a
    # tie, the PID's), and a note names the flight left to be identified apart.
    from quadjax.sysid.identification.checks import closed_loop_check

    mixed = _report()
    closed_loop_check([medium, trefoil], params, mixed, model=None, dt=None, time_ranges=None)
    notes = mixed.identifiability["notes"]
    assert any(trefoil.source in n and "identify the others apart" in n for n in notes), notes
    assert mixed.closed_loop["controller"].get("firmware", "pid") == "pid"
    assert mixed.closed_loop["Ixx"]["value"] == pytest.approx(cl.closed_loop_inertia(medium, params)["Ixx"]["value"])


def test_evaluate_closed_loop_names_the_mellinger_flight(nanobench, tmp_path, capsys):
    """evaluate --closed-loop with a set identified on a PID figure-8 (its closed-loop block as identify writes it):
    the trefoil is named as the Mellinger controller's, with the take-off it leaves out, and predicted in that
    controller's loop, in the table and per log."""
    import json

    from quadjax.cli.evaluate import _closed_loop
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import linear_thrust, params_to_dict, preset, pwm_params
    from quadjax.sysid.identification.report import jsonable
    from quadjax.sysid.param_sets import load_param_set

    medium = qj.sysid.load_log(nanobench / "B3_figure8_medium_rep1.csv")
    trefoil = qj.sysid.load_log(nanobench / "B9_trefoil_medium_rep1.csv")
    start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046), mass=np.float64(0.027))
    params = linear_thrust(start, hover_command_of([medium]))
    path = tmp_path / "medium.json"
    block = cl.closed_loop_inertia(medium, params)
    path.write_text(json.dumps(jsonable({"vehicle": params_to_dict(params), "closed_loop": block})))
    s = load_param_set(str(path), mass=0.027, command_unit="pwm")
    out = _closed_loop([trefoil], [s], [], 0.2)
    printed = capsys.readouterr().out
    assert "flown by the firmware's Mellinger controller" in printed and "left out where that law's thrust" in printed
    r = out["medium"]
    assert r["per_log"][0]["firmware"] == "mellinger"
    assert r["rmse"]["closed_loop"] < 0.6 * r["rmse"]["persistence"], r["rmse"]


def _report():
    from quadjax.sysid.identification.report import IdentificationReport

    return IdentificationReport(
        params={"Ixx": {"value": 9e-5, "std": 1e-6, "std_robust": 1e-6, "unit": "kg m^2", "start": 1e-5}},
        fixed={},
        fit={"train": {}, "validation": {}},
        identifiability={},
        correlation={"names": [], "matrix": []},
        logs=[],
        noise={},
        optimizer={},
        settings={},
    )


def test_identify_reports_the_closed_loop_inertia(flights):
    """identify's cross-check: the closed-loop inertia in the report, its summary lines, a note where the fit
    is off it by more than 1.5x, and nothing where a log lacks the set-point."""
    from quadjax.sysid.identification.checks import ONE_FLIGHT, closed_loop_check

    report = _report()
    closed_loop_check([flights["a"]], PARAMS, report, model=None, dt=None, time_ranges=None)
    assert report.closed_loop["Ixx"]["value"] == pytest.approx(INERTIA, rel=0.10)
    text = report.summary()
    assert "closed loop Ixx: 2.1" in text and "(output error: 9e-05)" in text
    assert any("quadjax evaluate --closed-loop" in n for n in report.identifiability["notes"])
    assert ONE_FLIGHT in report.identifiability["notes"]  # one flight: its interval is not the flights' spread
    # A time range: the check runs on that part of the log only (fewer windows).
    part = _report()
    closed_loop_check([flights["a"]], PARAMS, part, model=None, dt=None, time_ranges=[(0.0, 30.0)])
    assert part.closed_loop["windows"] < 0.6 * report.closed_loop["windows"]
    none = _report()
    closed_loop_check([flights["a"].replace(att_setpoint=None)], PARAMS, none, model=None, dt=None, time_ranges=None)
    assert none.closed_loop == {} and "closed loop" not in none.summary()
    # Two logs: each alone beside the pooled value; the same vehicle, so no disagreement note. Log 1's own time
    # range applies to it alone.
    two = _report()
    closed_loop_check([flights["a"], flights["b"]], PARAMS, two, model=None, dt=None, time_ranges=[(1, 0.0, 30.0)])
    each = two.closed_loop["per_log"]
    assert [e["source"] for e in each] == ["closed loop, seed 1", "closed loop, seed 2"]
    for e in each:
        assert e["Ixx"]["value"] == pytest.approx(INERTIA, rel=0.10) and e["Ixx"]["verdict"] == "identified"
    assert "closed loop Iyy, each log alone: 2.1" in two.summary()
    assert not any("disagree beyond" in n for n in two.identifiability["notes"])
    assert ONE_FLIGHT not in two.identifiability["notes"]  # two: each alone is printed instead
    # The actuation delay it assumed is said, and another one (identify's closed_loop_delay, the CLI's
    # --closed-loop-delay) is what its loop and the controller it writes use.
    assert "closed loop: the body 10 ms behind the controller" in text
    assert report.closed_loop["controller"]["delay"] == cl.ACTUATION_DELAY
    none_late = _report()
    closed_loop_check([flights["a"]], PARAMS, none_late, model=None, dt=None, time_ranges=[(0.0, 30.0)], delay=0.0)
    assert none_late.closed_loop["controller"]["delay"] == 0.0
    assert "closed loop: the body 0 ms behind the controller, as given (the default" in none_late.summary()
    assert none_late.closed_loop["Ixx"]["value"] != part.closed_loop["Ixx"]["value"]


def test_the_fit_off_the_closed_loop_is_named_unless_inside_its_interval():
    """identify's note: a fit more than 1.5x off the closed loop's value and outside its interval is named, with
    the interval where the closed loop only poorly determines it; none inside the interval, within 1.5x, or
    where the closed loop does not identify the inertia."""
    from quadjax.sysid.identification.checks import _closed_loop_note

    e = {"value": 1.7e-5, "interval": (1.1e-5, 2.0e-5), "verdict": "poorly determined"}
    note = _closed_loop_note("Ixx", 4.66e-3, e)
    assert note.startswith("Ixx: the fit gives 0.00466 kg m^2, 2.7e+02 times the 1.7e-05 (poorly determined: its 68 %")
    assert "--fix Ixx=1.7e-05" in note
    assert _closed_loop_note("Ixx", 2.0e-5, e) is None  # within 1.5x
    assert _closed_loop_note("Ixx", 4.66e-3, {**e, "interval": (1e-6, 1e-2)}) is None  # inside the interval
    assert _closed_loop_note("Ixx", 4.66e-3, {**e, "verdict": "not identified"}) is None
    assert "(" not in _closed_loop_note("Ixx", 9e-5, {**e, "verdict": "identified"}).split("closed loop")[0]


def test_logs_that_disagree_beyond_their_intervals_are_named():
    """The rule behind identify's note: per axis, the logs' 68 % intervals without a common point."""
    from quadjax.sysid.identification.checks import _disagreement

    def row(value, lo, hi):
        return {"value": value, "interval": (lo, hi), "verdict": "identified"}

    apart = [{"source": "a", "Ixx": row(1.0, 0.9, 1.1), "Iyy": row(1.0, 0.9, 1.1)},
             {"source": "b", "Ixx": row(1.5, 1.3, 1.7), "Iyy": row(1.05, 0.95, 1.15)}]  # fmt: skip
    notes = _disagreement(apart + [{"source": "c", "error": "no window"}])
    assert len(notes) == 1 and notes[0].startswith("Ixx: ") and "1 .. 1.5 kg m^2, a factor 1.50" in notes[0]


def test_evaluate_closed_loop_from_an_identification_json(flights, tmp_path, capsys):
    """A JSON with a closed_loop block (as identify writes it) loads into the set, and evaluate --closed-loop's
    table predicts a second flight with it: within 5 % of persistence's error (the block's inertia is the
    500 Hz one, 7 % high); a set without the block, and a log without the set-point, are named and left out; a
    malformed block is refused by name."""
    import json

    from quadjax.cli.evaluate import _closed_loop
    from quadjax.params import params_to_dict
    from quadjax.sysid.identification.report import jsonable
    from quadjax.sysid.param_sets import load_param_set

    block = cl.closed_loop_inertia(flights["a"], PARAMS)
    path = tmp_path / "set.json"
    path.write_text(json.dumps(jsonable({"vehicle": params_to_dict(PARAMS), "closed_loop": block})))
    s = load_param_set(str(path), mass=float(PARAMS.mass), command_unit="rpm")
    preset = load_param_set("crazyflie21", mass=float(PARAMS.mass), command_unit="rpm")
    assert s.closed_loop["Ixx"]["value"] == pytest.approx(block["Ixx"]["value"]) and preset.closed_loop is None
    no_sp = flights["b"].replace(att_setpoint=None, source="no set-point")
    out = _closed_loop([flights["b"], no_sp], [s, preset], [], 0.2)
    printed = capsys.readouterr().out
    assert "no set-point left out" in printed and "no closed-loop block" in printed
    r = out["set"]
    assert r["rmse"]["closed_loop"] < 0.05 * r["rmse"]["persistence"] and list(out) == ["set"]
    (one,) = r["per_log"]  # the usable log, pooled over its windows: the table's numbers
    assert one["source"] == flights["b"].source and one["firmware"] == "pid" and one["windows"] == r["windows"]
    assert one["rmse"]["closed_loop"] == pytest.approx(r["rmse"]["closed_loop"], rel=1e-12)
    with pytest.raises(ValueError, match="no log carries"):
        _closed_loop([no_sp], [s], [], 0.2)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"vehicle": jsonable(params_to_dict(PARAMS)), "closed_loop": {"Ixx": {"value": -1}}}))
    with pytest.raises(ValueError, match="closed_loop block without a positive Ixx"):
        load_param_set(str(bad), mass=0.027, command_unit="rpm")


def test_the_default_identify_writes_the_closed_loop_inertia(nanobench, tmp_path, capsys):
    """`quadjax identify FLIGHT --mass 0.027` on a figure-8: the output-error fit runs the roll and pitch inertia
    off (measured 1.2e-4 and 3.9e-4 on the triangle inequality); the written set holds them at the closed loop's
    (measured 1.34e-5, 1.42e-5), the yaw pair at its start, and evaluate accepts it. The same command on each of
    the three figure-8s writes Ixx and Iyy in 1.0-3.0e-5 kg m^2 and within 20 % of one another across the three
    (measured 1.56 / 1.34 / 1.60 and 1.64 / 1.42 / 1.64e-5, 1.19 and 1.16 times apart). (Without the set-point
    nothing is held: the rule's test below; `--inertia fitted` is the code path before the hold.)"""
    import json

    from quadjax.cli import main
    from quadjax.params import validate_params

    out = tmp_path / "medium.json"
    argv = ["identify", str(nanobench / "B3_figure8_medium_rep1.csv"), "--mass", "0.027", "--json", str(out), "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    d = json.loads(out.read_text())
    loop = d["closed_loop"]
    for name in ("Ixx", "Iyy"):
        held = d["fixed"][name]
        assert held["value"] == pytest.approx(loop[name]["value"], rel=1e-12) and 1.0e-5 < held["value"] < 3.0e-5
        assert held["why"].startswith(f"{name} held at") and "the closed loop's (identified" in held["why"]
        ended = float(held["why"].split("the output-error fit ended at ")[1].split(" ")[0])
        assert ended > 5 * held["value"]  # what the free fit gave, said
        assert held["fit_verdict"] is not None  # and its verdict, kept
        assert held["output_error"] == pytest.approx(ended, rel=1e-3)  # and its value
        # The summary's cross-check lines set the closed loop beside the free fit's value, not the held one.
        assert f"closed loop {name}: {loop[name]['value']:.4g} kg m^2" in text
        assert f"(output error: {held['output_error']:.4g})" in text.split(f"closed loop {name}: ")[1].split("\n")[0]
    assert d["fixed"]["Izz"]["why"].startswith("Izz held at its starting value")
    assert "C_M held at its starting value" in d["fixed"]["C_M"]["why"]
    assert "predict other flights with quadjax evaluate --closed-loop" in text
    assert "note: closed loop, one flight: its 68 % interval is how far resampling this flight moves" in text
    assert "note: closed loop: the body 10 ms behind the controller (the motors' response" in text
    vehicle = qj.sysid.evaluation.load_param_set(str(out), mass=0.027, command_unit="pwm").params
    validate_params(vehicle)
    np.testing.assert_allclose(np.asarray(vehicle.inertia)[:2], [loop["Ixx"]["value"], loop["Iyy"]["value"]])
    with pytest.raises(ValueError, match="inertia = 'band'"):
        qj.sysid.identify([], PARAMS, inertia="band")
    written = [np.asarray(vehicle.inertia)[:2]]
    for speed in ("slow", "fast"):
        other = tmp_path / f"{speed}.json"
        log = nanobench / f"B3_figure8_{speed}_rep1.csv"
        assert main(["identify", str(log), "--mass", "0.027", "--json", str(other), "--quiet"]) == 0
        params = qj.sysid.evaluation.load_param_set(str(other), mass=0.027, command_unit="pwm").params
        validate_params(params)
        written.append(np.asarray(params.inertia)[:2])
    written = np.array(written)
    assert np.all((1.0e-5 < written) & (written < 3.0e-5)), written
    assert np.all(written.max(axis=0) / written.min(axis=0) < 1.2), written


def test_checked_inertia_holds_only_what_the_fit_does_not_identify():
    """The rule behind the hold: a fitted moment that the fit does not identify and that is more than 1.5x off
    an identifying closed loop, outside its interval; never one fixed by the user, one the fit identifies, one
    the closed loop does not identify, or one beside a band estimate alone."""
    from quadjax.sysid.identification.checks import checked_inertia, held_yaw

    params = PARAMS.replace(inertia=jnp.asarray([1.2e-4, 3.9e-4, 5.1e-4]))
    fit = ("C_F", "C_M", "Ixx", "Iyy", "Izz", "tau")
    loop = {"value": 1.15e-5, "interval": (1.05e-5, 1.25e-5), "verdict": "identified"}
    report = _report()
    report.identifiability.update(Ixx="poorly identified by these data: relative standard error 0.5 > 0.1")
    report.identifiability.update(C_M="poorly identified by these data: relative standard error 0.7 > 0.1")
    report.fixed["Iyy"] = {"value": 3.9e-4, "unit": "kg m^2", "why": "on the triangle inequality", "by_fit": True}
    report.fixed["Izz"] = {"value": 5.1e-4, "unit": "kg m^2", "why": "on the triangle inequality", "by_fit": True}
    report.closed_loop = {"Ixx": loop, "Iyy": {**loop, "value": 1.29e-5, "interval": (1.21e-5, 1.38e-5)}}
    held = checked_inertia(params, report, fit, {})
    assert {n: v for n, (v, _) in held.items()} == {"Ixx": 1.15e-5, "Iyy": 1.29e-5}
    yaw = held_yaw(report, PARAMS, fit, {}, held)
    assert yaw["Izz"][0] == pytest.approx(float(PARAMS.inertia[2])) and yaw["C_M"][0] == float(PARAMS.moment_coef)
    small = held_yaw(report, PARAMS.replace(inertia=jnp.asarray([1e-5, 1e-5, 9e-5])), fit, {}, held)
    assert small["Izz"][0] == pytest.approx(1.15e-5 + 1.29e-5)  # the start broke the triangle with the held pair
    assert set(checked_inertia(params, report, fit, {"Ixx": 2e-5})) == {"Iyy"}  # the user's fix stands
    report.identifiability["Ixx"] = "identified"
    assert set(checked_inertia(params, report, fit, {})) == {"Iyy"}  # the fit's own verdict stands
    report.identifiability["Ixx"] = "poorly identified by these data"
    inside = {**loop, "interval": (1e-6, 1e-3)}
    report.closed_loop = {"Ixx": inside, "Iyy": {**inside, "verdict": "poorly determined"}}
    assert checked_inertia(params, report, fit, {}) == {}  # inside the interval; not identified by the loop
    report.closed_loop = {}
    band = {"value": 1.16e-5, "bracket": (1.16e-5, 1.56e-5), "correlation": 0.86, "band": (1.5, 8.0)}
    report.equation_error = {"Ixx (band)": band, "Iyy (band)": band}
    assert checked_inertia(params, report, fit, {}) == {}  # a band estimate alone holds nothing
    assert held_yaw(report, PARAMS, fit, {}, {}) == {}  # nothing held, the yaw pair left alone


def test_a_log_without_the_set_point_is_told_what_to_log(flights):
    """Where the fit does not identify the roll or pitch moment and a log lacks what the closed loop needs, the
    report names the firmware variables to log: the attitude set-point or what rebuilds it, the on-board attitude,
    the gyro; a fit that identifies both, or a log that has everything, gets no such note."""
    from quadjax.sysid.closed_loop import missing_for_closed_loop
    from quadjax.sysid.identification.checks import closed_loop_check

    log = flights["a"]
    assert missing_for_closed_loop(log) == []
    bare = log.replace(att_setpoint=None)
    assert missing_for_closed_loop(bare) == [
        "controller.roll, .pitch, .yaw (the PID's attitude set-point) or, to rebuild it, ctrltarget.x, .y, .z and "
        "stateEstimate.x, .y, .z and stateEstimate.vx, .vy, .vz"
    ]
    # With the position set-point and on-board position (not velocity) only the velocity is left to rebuild it.
    xyz = np.zeros((log.num_samples, 3))
    assert missing_for_closed_loop(bare.replace(pos_setpoint=xyz, pos_onboard=xyz))[0].endswith(
        "to rebuild it, stateEstimate.vx, .vy, .vz"
    )
    assert missing_for_closed_loop(bare.replace(gyro=None, att_onboard=None))[:2] == [
        "gyro.x, .y, .z (the body rates)",
        "stateEstimate.roll, .pitch, .yaw (the on-board attitude)",
    ]

    def notes(identifiability, fixed=None):
        report = _report()
        report.identifiability.update(identifiability)
        report.fixed.update(fixed or {})
        closed_loop_check([bare], PARAMS, report, model=None, dt=None, time_ranges=None)
        return [n for n in report.identifiability.get("notes", []) if n.startswith("closed loop not run")]

    poorly = "poorly identified by these data: relative standard error 0.5 > 0.1"
    (note,) = notes({"Ixx": poorly, "Iyy": "identified"})
    assert note.startswith("closed loop not run: the fit does not identify Ixx, which") and "controller.roll" in note
    bound = {"Iyy": {"value": 3.9e-4, "unit": "kg m^2", "why": "on the triangle inequality", "by_fit": True}}
    assert "does not identify Ixx and Iyy" in notes({"Ixx": poorly, "Iyy": "identified"}, bound)[0]
    assert notes({"Ixx": "identified", "Iyy": "identified"}) == []
    assert notes({}) == []  # neither fitted
