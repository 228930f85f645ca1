"""The pieces identify() is a driver over, each alone: the plan, the validation split, the verdicts, the fit
quality (the fit stages and the covariance: tests/test_least_squares.py)."""

import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model import Model
from quadjax.params import preset, pwm_params
from quadjax.sysid import identification as I
from quadjax.sysid import logs as L

START = pwm_params(preset("crazyflie21", dtype=jnp.float64))


def _log(**signals) -> L.FlightLog:
    t = np.arange(500) * 0.002
    return L.FlightLog(time=t, commands=np.full((500, 4), 40000.0), command_unit="pwm", source="<imu>", **signals)


IMU = dict(gyro=np.zeros((500, 3)), accel=np.tile([0.0, 0.0, 9.81], (500, 1)))


def test_plan_decides_structure_and_notes_from_the_request_and_the_logs():
    a, b = _log(**IMU), _log(**IMU).replace(time=np.arange(500) * 0.002 + 5.0, source="<imu 2>")
    pl = I.plan([a, b], START, ("C_F", "C_M", "Izz", "Ixx", "torque_bias"), model=Model(drag=True))
    # C_M and Izz both: their ratio in C_M's place, right after Izz; biases per flight.
    assert pl.names == ["C_F", "Izz", "C_M/Izz", "Ixx"] + [f"torque_bias_{a}[{k}]" for a in "xyz" for k in (1, 2)]
    assert pl.cm_and_izz and "not identifiable separately from Izz" in pl.verdicts["C_M"]
    assert pl.signals == ["gyro", "accel"]
    assert not pl.model.drag and any("drag not modelled" in n for n in pl.notes)  # an IMU log cannot see it
    assert any("per flight" in n for n in pl.notes) and any("time constant is held fixed" in n for n in pl.notes)
    assert pl.fixed["Iyy"]["why"] == "not fitted (starting value)" and pl.fixed["mass"]["why"] == "input (not fitted)"
    # One shared bias when asked; a fixed value set on the start and listed as fixed.
    pl = I.plan([a, b], START, ("C_F", "Ixx", "torque_bias"), fix={"Iyy": 2e-5}, per_log_nuisance=False)
    assert pl.names == ["C_F", "Ixx", "torque_bias_x", "torque_bias_y", "torque_bias_z"]
    assert float(pl.start.inertia[1]) == 2e-5 and pl.fixed["Iyy"] == {
        "value": 2e-5,
        "unit": "kg m^2",
        "why": "fixed by the user",
    }
    assert not pl.cm_and_izz and pl.verdicts == {}


@pytest.mark.parametrize(
    "fit, fix, match",
    [
        (("C_F", "Ixx"), {"Ixx": 2e-5}, "fit and fix both name Ixx"),
        (("C_F", "drag_x"), None, "drag_x.*needs velocity or pose"),
        (("C_F", "velocity_moment"), None, "velocity_moment_.*needs velocity or pose"),
        (("C_F", "tau", "tau_up"), None, "give 'tau' .* not both"),
        (("motor_scale", "thrust_const"), None, "motor_scale needs the pure quadratic thrust law"),
        (
            ("C_F", "rpm_gain"),
            None,
            r"rpm_gain / rpm_offset need measured rotor speeds \(rpm.m1..\), not in \['<imu>'\]",
        ),
        (("C_F",), {"delay": 1.0}, r"fix: delay = 1.0 s, expected a value in \[0, "),
        (("C_F",), {"nonsense": 1.0}, "fix: unknown parameter 'nonsense'"),
    ],
)
def test_plan_refuses_contradictions_with_the_way_out(fit, fix, match):
    with pytest.raises(ValueError, match=match):
        I.plan([_log(**IMU)], START, fit, fix=fix)


def test_validation_mask_every_kth_window_from_the_middle_of_each_group():
    notes: list = []
    m = I.validation_mask(23, 5, notes)
    assert np.flatnonzero(m).tolist() == [2, 7, 12, 17, 22] and notes == []
    m = I.validation_mask(6, 5, notes)  # fewer than two groups: the last one only, said
    assert np.flatnonzero(m).tolist() == [5] and notes == ["only 6 window(s): 1 held out for validation"]
    assert not I.validation_mask(1, 5, []).any()


def test_runaway_and_implausible_parameters():
    names = ["C_F", "Ixx", "thrust_const", "motor_scale_1", "motor_scale_2", "motor_scale_3", "com_x", "torque_bias_x"]
    theta = np.array([0.1, np.log(2e3), 50.0, 0.0, 0.0, 0.0, 0.0, 9.0])
    # Only positive parameters run away in log space (thrust_const is signed, a bias a nuisance).
    assert I.runaway_parameters(names, theta) == {"Ixx"}
    assert I.runaway_parameters(["C_M/Izz", "delay"], np.array([-7.0, 7.0])) == {"C_M/Izz", "delay"}
    corr = np.eye(len(names))
    corr[0, 3] = corr[3, 0] = 0.6  # C_F moved with a scale
    corr[1, 6] = corr[6, 1] = 0.4  # Ixx barely with the CoM
    out = I.implausible_parameters(
        names, corr, motor_scales=np.array([0.3, 1.2, 1.2, 1.3]), com_offset=np.array([0.0, 0.005]), arm_length=0.04
    )
    assert set(out) == {"motor_scale_1", "motor_scale_2", "motor_scale_3", "C_F"}
    assert "[0.3 1.2 1.2 1.3]" in out["motor_scale_1"] and out["C_F"].endswith(
        "it moved with motor_scale, which ran off"
    )
    out = I.implausible_parameters(
        names, corr, motor_scales=np.ones(4), com_offset=np.array([0.0, 0.011]), arm_length=0.04
    )
    assert set(out) == {"com_x"} and "(0, 11) mm, further out than a quarter of the arm (40 mm)" in out["com_x"]


def test_verdict_order_and_what_to_fly():
    kw = dict(poor_std=0.1, poor_correlation=0.99)
    assert I.verdict("Ixx", 1.6e-5, 0.02, **kw) == "identified"
    v = I.verdict("Ixx", 1.6e-5, 0.3, **kw)
    assert v.startswith("poorly identified by these data: relative standard error 0.3 > 0.1; to determine it, fly roll")
    assert "quadjax design --for Ixx" in v
    v = I.verdict("Ixx", 1.6e-5, 0.02, coordinate=np.log(5e3), runaway=True, partners=["Iyy"], **kw)
    assert v.startswith("not identified by these data: moved by a factor 5e+03 from its start towards infinity")
    # A coordinate past the float range (a rate damping that ran off in a real fit) is said, not an overflow.
    v = I.verdict("rate_damping_x", 1e300, 0.02, coordinate=800.0, runaway=True, **kw)
    assert v.startswith("not identified by these data: moved by a factor more than 1e300 from its start towards")
    assert I.verdict("Ixx", 1.6e-5, 0.02, partners=["Iyy", "tau"], **kw).startswith(
        "poorly identified by these data: correlation > 0.99 with Iyy, tau"
    )
    assert "only a combination of it with com_x" in I.verdict("C_F", 2e-10, 0.01, collinear_with=["com_x"], **kw)
    assert I.verdict("C_F", 2e-10, 0.01, implausible="not identified: X", **kw).startswith(
        "not identified: X; to determine"
    )
    assert I.verdict("Izz", 3e-5, 0.05, cm_and_izz=True, **kw).startswith("seen only through the gyroscopic coupling")
    assert I.verdict("C_F", 2e-10, float("nan"), **kw).startswith("poorly identified")
    # The delay: at its bound below 5 % of a step, else by its relative error (no manoeuvre appended when fine).
    assert I.verdict("delay", 1e-6, 0.01, dt=0.002, **kw).startswith("at its lower bound: no delay seen")
    assert I.verdict("delay", 0.01, 0.01, dt=0.002, **kw) == "identified"
    assert I.verdict("delay", 0.01, float("nan"), dt=0.002, **kw).startswith("poorly identified")


def test_fit_quality_rmse_and_r2_per_signal_and_split():
    rng = np.random.default_rng(2)
    w, steps = 10, 5
    gyro = rng.standard_normal((w, steps, 3))
    roll = rng.standard_normal((w, steps, 1))
    val = np.zeros(w, bool)
    val[[3, 7]] = True
    targets = {"gyro": gyro, "roll": roll}
    fit = {"gyro": np.zeros_like(gyro), "roll": np.full_like(roll, 0.2)}  # exact gyro; roll off by 0.2 rad
    start = {  # the prediction "each channel's mean over the split": R² = 0 by definition
        "gyro": np.where(val[:, None, None], gyro[val].reshape(-1, 3).mean(0), gyro[~val].reshape(-1, 3).mean(0))
        - gyro,
        "roll": np.zeros_like(roll),
    }
    q = I.fit_quality(targets, fit, start, val)
    for split in ("train", "validation"):
        assert q[split]["gyro"]["rmse"] == 0.0 and q[split]["gyro"]["r2"] == 1.0
        assert q[split]["gyro"]["r2_start"] == pytest.approx(0.0, abs=1e-12)
        assert q[split]["roll"]["rmse"] == pytest.approx(0.2)  # over its one channel, not three
        assert q[split]["gyro"]["unit"] == "rad/s" and q[split]["roll"]["unit"] == "rad"
    assert I.fit_quality(targets, fit, start, np.zeros(w, bool))["validation"] == {}


def test_binding_inertia_names_the_moment_to_fix_on_the_triangle_inequality():
    class Report:  # only .params (fitted names with their standard errors) is read
        params = {"Ixx": {"value": 1.0, "std": 0.1}, "Iyy": {"value": 1.0, "std": 0.5, "std_robust": 0.9}}
        identifiability = {"Ixx": "identified", "Iyy": "poorly identified by these data"}

    def at(i):
        return START.replace(inertia=jnp.asarray(i, jnp.float64))

    assert I.binding_inertia(at([1.4e-5, 1.4e-5, 2.2e-5]), ("Ixx", "Iyy"), {}, Report()) is None
    # Iyy fitted beyond Ixx + Izz: Iyy itself goes onto the boundary.
    name, value, why = I.binding_inertia(at([3e-5, 9e-5, 2e-5]), ("Ixx", "Iyy", "tau"), {}, Report())
    assert name == "Iyy" and value == pytest.approx(5e-5)
    assert why.startswith("Iyy fixed at 5e-05 kg m^2 on the triangle inequality Iyy <= Ixx + Izz")
    # Izz (not fitted) beyond Ixx + Iyy: the less determined of the two grows to close the gap (Iyy: 0.9).
    name, value, why = I.binding_inertia(at([1e-5, 1e-5, 3e-5]), ("Ixx", "Iyy"), {}, Report())
    assert (name, value) == ("Iyy", pytest.approx(2e-5)) and "Izz <= Ixx + Iyy" in why
    # Nothing fitted that could move: no refit can help, so none is asked for.
    assert I.binding_inertia(at([1e-5, 1e-5, 3e-5]), ("tau",), {}, Report()) is None
    # A moment that ran off is left with its verdict: a boundary value would pass for a measurement.
    ran_off = Report()
    ran_off.identifiability = {"Iyy": "not identified by these data: moved by a factor 80 towards infinity"}
    assert I.binding_inertia(at([3e-5, 9e-5, 2e-5]), ("Ixx", "Iyy"), {}, ran_off) is None
    # ... and held at its starting value instead, so the written set is one evaluate accepts.
    name, value, why = I.runaway_inertia(at([3e-5, 9e-5, 2e-5]), START, ("Ixx", "Iyy"), {}, ran_off)
    assert name == "Iyy" and value == pytest.approx(float(START.inertia[1]), rel=1e-12)
    assert why.startswith("Iyy held at its starting value") and "not identified" in why
    # Of several moments that ran off, the one furthest from its start (in ratio) goes first.
    both = Report()
    both.identifiability = {
        n: "not identified: the simulation's sensitivity to it overflowed" for n in ("Ixx", "Iyy", "Izz")
    }
    name, _, _ = I.runaway_inertia(at([3.7e-4, 1.4e-5, 2.2e-5]), START, ("Ixx", "Iyy", "Izz"), {}, both)
    assert name == "Ixx"
    # A physical inertia, a moment held by the user, or a run-off that is not fitted: nothing to hold.
    assert I.runaway_inertia(at([1.4e-5, 1.4e-5, 2.2e-5]), START, ("Ixx", "Iyy"), {}, ran_off) is None
    assert I.runaway_inertia(at([3e-5, 9e-5, 2e-5]), START, ("Ixx", "Iyy"), {"Iyy": 9e-5}, ran_off) is None
    assert I.runaway_inertia(at([3e-5, 9e-5, 2e-5]), START, ("Ixx",), {}, ran_off) is None


def test_binding_sign_fixes_a_negative_damping_on_its_bound():
    from quadjax.params import validate_params

    damped = START.replace(rate_damping=jnp.asarray([1.8e-4, -4e-6, -3e-5], jnp.float64))
    with pytest.raises(ValueError, match="rate_damping"):
        validate_params(damped)  # what evaluate would refuse
    fit = ("Ixx", "rate_damping_x", "rate_damping_y", "rate_damping_z")
    name, value, why = I.binding_sign(damped, fit, {})
    # The most negative relative to its scale (I / 0.1 s: Izz's is larger, but -3e-5 is still the most).
    assert (name, value) == ("rate_damping_z", 0.0)
    assert why.startswith("rate_damping_z fixed at 0 N m s/rad on its bound") and "-3e-05" in why
    assert I.binding_sign(damped, fit, {"rate_damping_z": 0.0})[0] == "rate_damping_y"
    assert I.binding_sign(damped, ("Ixx", "rate_damping_x"), {}) is None  # the negative ones were not fitted
    assert I.binding_sign(START, fit, {}) is None


def test_problems_differing_in_names_share_one_program_and_meet_their_definition():
    """Which names are fitted, fixed nuisances and a fixed delay are data, not part of the compiled program: a
    refit with one name held (or a term selection's next try) reuses it. The residuals equal the windows
    simulated with the parameters θ stands for, set one by one (the definition), and the Jacobian equals
    central differences (float64, relative 1e-6)."""
    from quadjax.sysid.identification import problem as P

    model = Model(integrator="euler", drag=False)
    rng = np.random.default_rng(0)
    w, steps, pre = 3, 12, 5
    win = {
        "commands": jnp.asarray(40000.0 + 3000.0 * rng.standard_normal((w, pre + steps, 4))),
        "log_index": jnp.asarray([0, 1, 1]),
        "start": {
            "pos": jnp.zeros((w, 3)),
            "vel": jnp.asarray(0.1 * rng.standard_normal((w, 3))),
            "quat": jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (w, 1)),
            "omega": jnp.asarray(0.5 * rng.standard_normal((w, 3))),
        },
        "targets": {"gyro": jnp.zeros((w, steps, 3)), "accel": jnp.zeros((w, steps, 3))},
    }
    common = dict(model=model, dt=0.002, preroll_steps=pre, signals=("gyro", "accel"), num_logs=2, width=8)
    a = P.Problem(
        names=("C_F", "Izz", "C_M/Izz", "tau", "delay", "torque_bias_x[1]", "torque_bias_y[2]", "motor_scale_1"),
        fixed_nuisance=(("acc_bias_z", 0.3),),
        **common,
    )
    b = P.Problem(
        names=("C_F", "Ixx", "torque_bias_z", "motor_scale_2"),
        fixed_delay=0.004,
        fixed_nuisance=(("acc_bias_x", -0.2),),
        **common,
    )
    assert a.structure == b.structure
    before = P._linearise_jit._cache_size()
    theta = {a: np.array([0.1, -0.2, 0.3, 0.2, 0.1, 0.5, -0.4, 0.05]), b: np.array([-0.1, 0.2, 0.3, -0.05])}
    for prob in (a, b):
        res, jac = P.linearise_jit(prob, jnp.asarray(theta[prob]), START, win)
        # The definition: each name's value set on the start in turn, the nuisances as arrays, one simulation.
        th = dict(zip(prob.names, theta[prob]))
        p = START
        for name in ("C_F", "Ixx", "Izz", "tau"):
            if name in th:
                p = I.set_value(p, name, I.get_value(START, name) * np.exp(th[name]))
        if "C_M/Izz" in th:
            p = I.set_value(p, "C_M/Izz", I.get_value(START, "C_M/Izz") * np.exp(th["C_M/Izz"]))
        bias = np.zeros((2, 3))
        for name, value in th.items():
            if name.startswith("torque_bias"):
                rows = slice(None) if "[" not in name else int(name[-2]) - 1
                bias[rows, "xyz".index(name[12])] += float(P.nuisance_scale(START, name)) * value
        acc = np.zeros(3)
        for name, value in prob.fixed_nuisance:
            acc["xyz".index(name[-1])] = value
        delay = 0.01 * np.exp(th["delay"]) if "delay" in th else prob.fixed_delay
        e = np.exp([th.get(f"motor_scale_{k}", 0.0) for k in (1, 2, 3)] + [0.0])
        root = np.sqrt(e / e.mean())
        pred = P.simulate_windows(
            model,
            p,
            win["commands"] * jnp.asarray(root)[None, None, :],
            win["start"],
            0.002,
            pre,
            torque_bias=jnp.asarray(bias)[win["log_index"]],
            acc_bias=jnp.asarray(np.tile(acc, (w, 1))),
            delay=jnp.asarray(delay),
        )
        for s in ("gyro", "accel"):
            np.testing.assert_allclose(res[s], pred[s], rtol=1e-12, atol=1e-12)
        assert jac["gyro"].shape == (w, steps, 3, len(prob.names))
        h = 1e-6
        for j in range(len(prob.names)):
            step = np.zeros(len(prob.names))
            step[j] = h
            up = P.residuals_jit(prob, jnp.asarray(theta[prob] + step), START, win)
            down = P.residuals_jit(prob, jnp.asarray(theta[prob] - step), START, win)
            for s in ("gyro", "accel"):
                fd = (np.asarray(up[s]) - np.asarray(down[s])) / (2 * h)
                scale = np.abs(fd).max() + 1e-12
                np.testing.assert_allclose(jac[s][..., j] / scale, fd / scale, atol=1e-6, err_msg=prob.names[j])
    assert P._linearise_jit._cache_size() == before + 1  # one program for both problems
