"""quadjax design: a manoeuvre designed by autodiff identifies what a closed-loop figure-8 cannot.

The demand: on the synthetic replica of a real vehicle's imperfections (motors ±5 %, centre of mass
1-2 mm off, 6 % battery sag, coloured gyro vibration, a trim per flight), 20 s of the designed
manoeuvre -- flown from its CSV by the cascaded PID, with no excitation added to the rotors --
identifies Ixx, Iyy, Izz within 5 %, where 20 s of a figure-8 does not.
"""

import importlib.util
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

from quadjax.cli import main
from quadjax.dynamics import specific_force
from quadjax.model import Model
from quadjax.simulation import rollout
from quadjax.sysid import experiment_design as D
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import SensorNoise, excitation_flight, replica

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TRIMS = (np.array([2e-5, -1e-5, 5e-6]), np.array([-2e-5, 1e-5, -5e-6]))


def err(fitted, name):
    return float(I.get_value(fitted, name)) / float(I.get_value(TRUE, name)) - 1.0


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """The command line, as a user runs it: the design of the default interest for the nominal crazyflie21."""
    out = tmp_path_factory.mktemp("design")
    rc = main(
        [
            "design",
            "--duration",
            "20",
            "--steps",
            "150",
            "--out",
            str(out / "design.csv"),
            "--json",
            str(out / "design.json"),
            "--plot",
            str(out / "design.png"),
        ]
    )
    assert rc == 0
    return out


def test_designed_manoeuvre_identifies_the_inertia_where_a_figure8_does_not(designed):
    info = json.loads((designed / "design.json").read_text())
    fit = info["fit"]
    assert {"motor_scale_1", "com_x", "com_y", "torque_bias_x"} <= set(fit)
    ref = D.read_csv(designed / "design.csv")
    for k in range(2):
        common = dict(
            duration=20.0,
            controller_params=NOMINAL,
            seed=60 + k,
            imperfections=replica(k),
            excitation=0.0,
            torque_bias=TRIMS[k],
        )
        log = excitation_flight(TRUE, path=ref, **common)
        fitted, rep = I.identify(log, NOMINAL, fit, progress=False)
        for name in ("Ixx", "Iyy", "Izz"):
            assert abs(err(fitted, name)) < 0.05, (k, name, err(fitted, name))
        assert abs(err(fitted, "C_M/Izz")) < 0.10
        assert rep.identifiability["Ixx"] == "identified" and rep.identifiability["Iyy"] == "identified"
        # The centre of mass the replica flies with, recovered within 0.2 mm.
        com = np.array([rep.params["com_x"]["value"], rep.params["com_y"]["value"]])
        np.testing.assert_allclose(com, replica(k).com_offset, atol=2e-4)
        if k == 0:  # (the example's test compares a figure-8 on a third replica too)
            # The same vehicle, the same 20 s, a closed-loop figure-8 with slow yaw: the roll/pitch inertia is not
            # determined to 5 % (and the report says it is not identified).
            log8 = excitation_flight(TRUE, path="figure8", **common)
            fitted8, rep8 = I.identify(log8, NOMINAL, fit, progress=False)
            worst = max(abs(err(fitted8, n)) for n in ("Ixx", "Iyy"))
            assert worst > 0.05, worst
            assert any(rep8.identifiability[n] != "identified" for n in ("Ixx", "Iyy"))


def test_design_experiment_example_on_a_third_replica(designed, tmp_path, capsys):
    """examples/design_experiment.py as a user runs it, flying the design the command line wrote (``--design``;
    designing is the fixture's part) on a third replica vehicle: the designed flight within 5 % on Ixx, Iyy,
    Izz, the figure-8 not. Without the JSON beside the CSV it says what it needs."""
    spec = importlib.util.spec_from_file_location("design_experiment", EXAMPLES / "design_experiment.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(
        ["--out", str(tmp_path), "--duration", "20", "--seed", "2", "--design", str(designed / "design.csv")]
    )
    assert out["csv"].exists() and out["design"] is None
    assert out["worst_designed"] < 0.05 < out["worst_figure8"]
    lone = tmp_path / "lone.csv"
    lone.write_text((designed / "design.csv").read_text())
    with pytest.raises(SystemExit):
        mod.main(["--out", str(tmp_path), "--design", str(lone)])
    assert "no lone.json beside it" in capsys.readouterr().err


def test_design_csv_json_and_limits(designed):
    header = (designed / "design.csv").read_text().splitlines()[0]
    assert header == ",".join(D.CSV_COLUMNS)
    table = np.loadtxt(designed / "design.csv", delimiter=",", skiprows=1)
    t, pos, vel, acc, yaw, yaw_rate = (
        table[:, 0],
        table[:, 1:4],
        table[:, 4:7],
        table[:, 7:10],
        table[:, 10],
        table[:, 11],
    )
    assert t[0] == 0.0 and t[-1] == pytest.approx(20.0) and np.allclose(np.diff(t), 1 / 500.0, atol=1e-6)
    for k in (0, -1):  # starts and ends in hover at the centre
        np.testing.assert_allclose(pos[k], [0.0, 0.0, 1.0], atol=1e-6)
        np.testing.assert_allclose(np.r_[vel[k], acc[k], yaw[k], yaw_rate[k]], 0.0, atol=1e-6)
    # The velocity, acceleration and yaw rate are the derivatives of what the CSV says (central differences).
    d = lambda x: np.gradient(x, t, axis=0)
    np.testing.assert_allclose(d(pos)[1:-1], vel[1:-1], atol=2e-4)
    np.testing.assert_allclose(d(vel)[1:-1], acc[1:-1], atol=5e-3)
    np.testing.assert_allclose(d(yaw)[1:-1], yaw_rate[1:-1], atol=2e-4)
    info = json.loads((designed / "design.json").read_text())
    lim, peaks = info["limits"], info["peaks"]
    assert peaks["tilt_deg"] <= lim["tilt_deg"] and peaks["rate"] <= lim["rate"]
    assert peaks["yaw_rate"] <= lim["yaw_rate"] and peaks["speed"] <= lim["speed"]
    assert lim["command"][0] <= peaks["command"][0] and peaks["command"][1] <= lim["command"][1]
    assert all(b <= m for b, m in zip(peaks["box"], lim["box"]))
    # Predicted: better than the figure-8 on every parameter of interest, and for C_M/Izz.
    for name in ("Ixx", "Iyy", "Izz", "C_M", "C_M/Izz"):
        assert info["std"][name] < info["std_figure8"][name], name
    assert (designed / "design.png").stat().st_size > 0


def test_information_against_finite_differences(monkeypatch):
    """The Fisher information's sensitivities (forward-mode autodiff) against central differences (float64;
    explicit Euler: the check is of the derivatives, not of the integrator)."""
    model = Model(integrator="euler")
    dt = 1.0 / 250.0
    t = jnp.arange(100) * dt
    coef = jnp.zeros((4, 2, 2)).at[0, 0, 0].set(0.05).at[1, 1, 1].set(0.04).at[3, 0, 0].set(0.3)
    r = D.multisine.reference_at(coef, t, 0.4, 0.05, float(t[-1]), jnp.asarray([0.0, 0.0, 1.0]))
    states, cmds = D.fly(model, NOMINAL, r, dt)
    names = ["Ixx", "C_M", "tau", "torque_bias_x", "motor_scale_1"]
    noise = SensorNoise(gyro=0.02, accel=0.2)
    info = np.asarray(D.information(model, NOMINAL, states, cmds, dt, names, 0.08, noise))

    @jax.jit
    def outputs(theta):  # a second formulation of the windows: a plain loop, params set by hand
        out = []
        ixx, cm, tau, bx, s1 = theta
        p = NOMINAL.replace(
            inertia=NOMINAL.inertia.at[0].multiply(jnp.exp(ixx)),
            moment_coef=NOMINAL.moment_coef * jnp.exp(cm),
            tau_up=NOMINAL.tau_up * jnp.exp(tau),
            tau_down=NOMINAL.tau_down * jnp.exp(tau),
        )
        e = jnp.exp(jnp.stack([s1, 0.0 * s1, 0.0 * s1, 0.0 * s1]))
        root = jnp.sqrt(e / e.mean())
        for w in range(4):
            k0 = 20 * w
            s0 = jax.tree.map(lambda x: x[k0], states)
            s0 = s0.replace(rotor=s0.rotor * root)
            traj = rollout(
                model,
                p,
                s0,
                cmds[k0 : k0 + 20] * root[None, :],
                dt,
                ext_torque=jnp.stack([1e-5 * bx, 0.0 * bx, 0.0 * bx]),
            )
            acc = specific_force(model, p, traj)
            out.append(jnp.concatenate([traj.omega.ravel() / 0.02, acc.ravel() / 0.2]))
        return jnp.concatenate(out)

    h = 1e-5
    jac = np.stack(
        [
            (np.asarray(outputs(jnp.asarray(np.eye(5)[i] * h))) - np.asarray(outputs(jnp.asarray(-np.eye(5)[i] * h))))
            / (2 * h)
            for i in range(5)
        ],
        axis=1,
    )
    np.testing.assert_allclose(info, jac.T @ jac, rtol=1e-5, atol=1e-6 * np.abs(info).max())
    # In pieces of 3 windows, the last with 2 of zero weight (what design and its yardstick share), the same.
    from quadjax.sysid.experiment_design import fisher

    monkeypatch.setattr(fisher, "PIECE", 3)
    pieces = np.asarray(fisher.information_jit(model, tuple(names), 20, noise, NOMINAL, states, cmds, dt, 2))
    np.testing.assert_allclose(pieces, 2.0 * info, rtol=1e-12, atol=1e-14 * np.abs(info).max())


def test_standard_errors_analytic_and_singular():
    names = ["Ixx", "C_M", "Izz", "torque_bias_x", "com_x"]
    info = np.diag([1e6, 4e4, 2.5e3, 1e2, 4.0])
    info[1, 2] = info[2, 1] = 0.5 * np.sqrt(4e4 * 2.5e3)  # C_M and Izz correlated (rho = -0.5 in covariance)
    std = D.standard_errors(info, names)
    cov = np.linalg.inv(info)
    assert std["Ixx"] == pytest.approx(1e-3, rel=1e-9)
    assert std["C_M"] == pytest.approx(np.sqrt(cov[1, 1]), rel=1e-9)
    assert std["torque_bias_x"] == pytest.approx(0.1 * 1e-5, rel=1e-9)  # absolute, N m
    assert std["com_x"] == pytest.approx(0.5 * 1e-3, rel=1e-9)  # absolute, m
    assert std["C_M/Izz"] == pytest.approx(np.sqrt(cov[1, 1] + cov[2, 2] - 2 * cov[1, 2]), rel=1e-9)
    # C_M and Izz seen only as their ratio: each undetermined, the ratio still known.
    sing = np.zeros((3, 3))
    sing[0, 0] = 1e6
    sing[1:, 1:] = 1e4 * np.array([[1.0, -1.0], [-1.0, 1.0]])
    std = D.standard_errors(sing, ["Ixx", "C_M", "Izz"])
    assert std["Ixx"] == pytest.approx(1e-3, rel=1e-9)
    assert std["C_M"] == np.inf and std["Izz"] == np.inf


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"Limits.tilt_deg = -5: expected a positive number"):
        D.Limits(tilt_deg=-5)
    with pytest.raises(ValueError, match=r"Limits.box = \(0.5, 0.5\): expected three positive half-extents"):
        D.Limits(box=(0.5, 0.5))
    with pytest.raises(ValueError, match=r"interest 'Izz' is not among the fitted parameters"):
        D.design(NOMINAL, fit=["C_F", "Ixx"], interest=["Izz"])
    with pytest.raises(ValueError, match=r"duration = 5.0 s: expected at least one period \(6.0 s\) plus two fades"):
        D.design(NOMINAL, duration=5.0)
    with pytest.raises(ValueError, match=r"fit name 'delay' is not supported"):
        D.design(NOMINAL, fit=["Ixx", "delay"], interest=["Ixx"])
    with pytest.raises(ValueError, match=r"motor_scale needs the pure quadratic thrust law"):
        D.design(NOMINAL.replace(thrust_const=NOMINAL.thrust_coef * 1e6))
    assert main(["design", "--duration", "5", "--out", str(tmp_path / "d.csv")]) == 2
    assert "duration = 5.0 s" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["design", "--box", "1,2"])
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n1,0,0\n")
    with pytest.raises(ValueError, match=r"bad.csv: columns \['z', 'vx'"):
        D.read_csv(bad)
    assert not (tmp_path / "d.csv").exists()
