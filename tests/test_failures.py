"""Never a silent wrong result: bad input is refused before any work, a failed run exits non-zero with a sentence
saying what went wrong, and the command line gives the library's numbers.

Each case is one that used to finish with exit 0 (or a traceback) and a wrong or missing result.
"""

import warnings

import jax
import jax.numpy as jnp
import pytest

import quadjax as qj
from quadjax.cli import main


def _exit_code(argv):
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


# ----------------------------------------------------------------------------------------------------------------
# Output paths: checked before any work starts


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for argv, message in [
        (["simulate", "--out", str(tmp_path)], "is a folder; expected a file name"),
        (["simulate", "--plot", str(blocker / "fleet.png")], "a_file is a file, not a folder"),
        (["optimize", "--json", str(blocker / "deeper" / "sol.json")], "a_file is a file, not a folder"),
        (["identify", "missing.bin", "--mass", "0.03", "--json", str(blocker / "r.json")], "is a file, not a folder"),
    ]:
        assert _exit_code(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    # A missing parent folder is created (as the writers would), nothing else is written.
    assert _exit_code(["identify", "missing.bin", "--mass", "0.03", "--json", str(tmp_path / "new" / "r.json")]) == 2
    assert (tmp_path / "new").is_dir() and not (tmp_path / "new" / "r.json").exists()
    assert "missing.bin: cannot read" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# quadjax simulate


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--param-spread", "5"], "expected a number in [0, 1)"),
        (["--controller-setpoint", "nan,0,1"], "expected 3 finite numbers"),
        (["--dt", "inf"], "expected a positive finite number"),
        (["--tilt", "120"], "expected a number in [0, 90)"),
    ],
)
def test_simulate_refuses_bad_flags(argv, message, capsys):
    assert _exit_code(["simulate", *argv]) == 2
    assert message in capsys.readouterr().err


def test_simulate_says_what_is_wrong_before_running(capsys):
    code = _exit_code(["simulate", "--dt", "1.0", "--duration", "4"])
    assert "--duration 4 s at --dt 1 s is 4 step(s), fewer than --record-every 10" in str(code)
    code = _exit_code(["simulate", "--num", "4", "--devices", "3"])
    assert "--num 4 vehicles cannot be split evenly over --devices 3" in str(code)
    code = _exit_code(["simulate", "--num", "1000000", "--duration", "1000", "--record-every", "1"])
    assert "GiB is available: about" in str(code) and "vehicles fit" in str(code)


def test_a_diverging_fleet_fails_and_names_the_step(capsys):
    """dt = 1 s: NaN after the first steps; the probe on the nominal vehicle finds the largest stable step."""
    rc = main(["simulate", "--num", "4", "--dt", "1.0", "--record-every", "1", "--duration", "3"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "the simulation diverged: 4 of 4 vehicles have a state that is not finite" in err
    assert "--dt 1 s is above the stable step of the rk4 integrator" in err and "try --dt 0.0" in err


def test_a_fleet_that_misses_the_setpoint_fails(capsys):
    """dt = 0.05 s does not produce NaN within 4 s: the fleet ends far from the set-point, and says so."""
    rc = main(["simulate", "--num", "4", "--dt", "0.05", "--record-every", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and "the fleet did not reach the set-point: median final distance" in err
    assert "above the stable step" in err


# ----------------------------------------------------------------------------------------------------------------
# The library's simulate: inputs checked before compiling, a non-finite result named


@pytest.fixture(scope="module")
def fleet():
    model = qj.Model(integrator="euler")
    params = qj.broadcast_params(qj.preset("crazyflie21"), 3)
    s0 = qj.initial_state(model, qj.preset("crazyflie21"), pos=(0, 0, 1))
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (3,) + x.shape), s0)
    u = jnp.full((3, 4), qj.hover_command(qj.preset("crazyflie21")))
    return model, params, states, u


def test_simulate_refuses_bad_inputs(fleet):
    model, params, states, u = fleet
    run = lambda **kw: qj.simulate(
        kw.get("model", model),
        kw.get("params", params),
        kw.get("states", states),
        kw.get("u", u),
        kw.get("dt", 0.002),
        num_steps=kw.get("num_steps", 5),
    )
    with pytest.raises(ValueError, match=r"mass"):
        run(params=params.replace(mass=params.mass.at[1].set(0.0)))
    with pytest.raises(ValueError, match=r"thrust_coef.*NaN|NaN.*thrust_coef"):
        run(params=params.replace(thrust_coef=params.thrust_coef.at[2].set(jnp.nan)))
    for dt in (-0.002, float("nan"), 0.0):
        with pytest.raises(ValueError, match=r"dt = .*expected one positive, finite step"):
            run(dt=dt)
    with pytest.raises(ValueError, match=r"num_steps = -1: expected a positive whole number"):
        run(num_steps=-1)
    with pytest.raises(ValueError, match=r"no time steps \(T = 0\)"):
        qj.simulate(model, params, states, jnp.zeros((3, 0, 4)), 0.002)
    with pytest.raises(ValueError, match=r"the held commands of 1 vehicle\(s\) are not finite \(first: vehicle 1\)"):
        run(u=u.at[1, 0].set(jnp.nan))
    with pytest.raises(ValueError, match=r"states.pos of 1 vehicle\(s\) is not finite"):
        run(states=states.replace(pos=states.pos.at[0, 2].set(jnp.inf)))
    with pytest.raises(ValueError, match=r"rollout: num_steps = 0"):
        qj.rollout(model, qj.preset("crazyflie21"), jax.tree.map(lambda x: x[0], states), u[0], 0.002, num_steps=0)


def test_simulate_warns_about_a_non_finite_result(fleet):
    model, params, states, u = fleet
    seq = jnp.broadcast_to(u[:, None, :], (3, 5, 4)).at[2, 3, 1].set(jnp.nan)
    with pytest.warns(
        qj.SimulationWarning,
        match=r"1 of 3 vehicles end with states that are not finite; vehicle 2: "
        r"its commands contain NaN",
    ):
        qj.simulate(model, params, states, seq, 0.002)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        qj.simulate(model, params, states, seq, 0.002, check=False)  # asked not to check


def test_gimbal_lock_is_a_sentence_not_a_runtime_dump():
    model, p = qj.Model(formulation="euler"), qj.preset("crazyflie21")
    s0 = jax.tree.map(lambda x: x[None], qj.initial_state(model, p, pos=(0, 0, 1), euler=(0.0, 1.5707, 0.0)))
    with pytest.raises(qj.GimbalLockError, match=r"^Euler formulation: pitch is within gimbal_tol of ±90 degrees"):
        qj.simulate(model, p, s0, jnp.full((1, 4), qj.hover_command(p)), 0.002, num_steps=3)


# ----------------------------------------------------------------------------------------------------------------
# quadjax optimize: the library's numbers, and a miss is a failure


def test_optimize_refuses_a_horizon_too_short_for_its_task(capsys):
    # The library's numbers and a goal the solver cannot reach: tests/test_cli.py, beside the optimize run
    # whose compilation they share.
    assert _exit_code(["optimize", "--task", "goto", "--duration", "0.01"]) == 2
    assert "duration = 0.01 s is too short for this task" in capsys.readouterr().err
    assert _exit_code(["optimize", "--task", "flip", "--duration", "0.5"]) == 2
    assert "expected at least 1.09 s" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# quadjax identify: contradictions and duplicates are errors


def test_identify_refuses_contradictions_and_duplicates(tmp_path, capsys):
    from _vehicles import NOMINAL

    from quadjax.sysid import identification as I
    from quadjax.sysid.synthetic import excitation_flight

    log = excitation_flight(NOMINAL, duration=2.0, seed=3)
    with pytest.raises(ValueError, match=r"fit and fix both name Ixx: a parameter is either fitted or held fixed"):
        I.identify(log, NOMINAL, ("C_F", "Ixx"), fix={"Ixx": 2e-5}, progress=False)
    with pytest.raises(ValueError, match=r"logs 1 .* and 2 .* are the same flight .*√2 too small"):
        I.identify([log, log.replace(source="copy")], NOMINAL, ("C_F",), progress=False)
    with pytest.raises(Exception, match=r"time range \[50, 60\] s is outside the log, which covers"):
        I.identify(log, NOMINAL, ("C_F",), time_ranges=[(50.0, 60.0)], progress=False)
    with pytest.raises(Exception, match=r"shorter than one window of 0.1 s plus the 0.5 s pre-roll"):
        I.identify(log, NOMINAL, ("C_F",), time_ranges=[(0.0, 0.3)], progress=False)
    assert _exit_code(["identify", "x.bin", "--mass", "0.03", "--preroll", "-1"]) == 2
    assert "expected a number in [0, 10]" in capsys.readouterr().err


def test_the_environments_without_the_rl_extra_say_what_to_install():
    import importlib.util

    if importlib.util.find_spec("brax") is not None:
        pytest.skip("brax is installed here: the rl venv runs the environments themselves")
    with pytest.raises(
        ImportError, match=r"quadjax.envs needs brax, which is in the rl extra: pip install 'quadjax\[rl\]'"
    ):
        import quadjax.envs  # noqa: F401
