"""The command line, run as a user would (small sizes)."""

import numpy as np
import pytest

from quadjax import cli


def test_simulate_writes_npz_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "fleet.npz", tmp_path / "fleet.png"
    rc = cli.main(
        ["simulate", "--num", "8", "--duration", "1.0", "--record-every", "5", "--out", str(out), "--plot", str(plot)]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "M vehicle-steps/s" in text and "within 5 cm" in text
    data = np.load(out)
    assert data["pos"].shape == (8, 100, 3) and data["quat"].shape == (8, 100, 4)
    assert data["params_mass"].shape == (8,)
    assert not np.isnan(data["pos"]).any()
    assert plot.stat().st_size > 10_000


def test_simulate_open_loop_hover_stays_put(tmp_path):
    out = tmp_path / "hover.npz"
    rc = cli.main(
        [
            "simulate",
            "--num",
            "4",
            "--duration",
            "0.5",
            "--open-loop",
            "--tilt",
            "0",
            "--spread",
            "0",
            "--param-spread",
            "0",
            "--integrator",
            "euler",
            "--formulation",
            "body",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    pos = np.load(out)["pos"]
    np.testing.assert_allclose(pos, np.broadcast_to([0, 0, 1.0], pos.shape), atol=1e-4)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["simulate", "--num", "0"], "expected a positive finite number"),
        (["simulate", "--preset", "nope"], "invalid choice: 'nope'"),
        (["simulate", "--controller-setpoint", "1,2"], "expected 3 comma-separated numbers, got 2"),
        (["simulate", "--integrator", "rk45"], "invalid choice: 'rk45'"),
        (["identify", "x.csv", "--closed-loop-delay", "0.003"], "a whole number of the firmware's 2-ms updates"),
        (["identify", "x.csv", "--closed-loop-delay", "-0.01"], "expected a number in [0, 0.1)"),
    ],
)
def test_bad_arguments_are_reported(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_identify_reports_bad_input(tmp_path, capsys):
    from quadjax.cli import main

    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\xbc\x05\x00\x01\x00")
    assert main(["identify", str(bad), "--mass", "0.027", "--quiet"]) == 2
    assert "bad.bin: unknown format version 5, expected one of (1, 2)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["identify", str(bad), "--mass", "0.027", "--fix", "Izz"])
    assert "--fix 'Izz': expected NAME=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["identify", str(bad)])  # --mass is required


def test_optimize_writes_json_and_plot(tmp_path, capsys):
    import json

    from quadjax.cli import main

    rc = main(
        [
            "optimize",
            "--task",
            "goto",
            "--goal",
            "0.2,0,1",
            "--duration",
            "0.6",
            "--iterations",
            "50",
            "--json",
            str(tmp_path / "sol.json"),
            "--plot",
            str(tmp_path / "sol.png"),
            "--quiet",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "constraint violations:" in out and "cost" in out
    sol = json.loads((tmp_path / "sol.json").read_text())
    assert sol["cost"] < 0.05 * sol["cost_start"] and sol["final"]["position_error_m"] < 0.02
    assert len(sol["commands"]) == 30 and len(sol["states"]) == 31
    assert sol["violations"]["command_above_max"] == 0.0
    assert (tmp_path / "sol.png").stat().st_size > 10_000
    # The same numbers as the library's iLQR for the same problem and iterations (no restarts), in the command
    # line's chunks (tests/test_trajopt.py checks that they equal one ilqr call): its programs, loaded from the tests'
    # compilation cache.
    import jax.numpy as jnp
    from _trajopt import ilqr_in_chunks

    import quadjax as qj
    from quadjax import trajopt as T

    model, params = qj.Model(), qj.preset("crazyflie21", dtype=jnp.float64)
    prob, us = T.task("goto", model, params, goal=(0.2, 0.0, 1.0), duration=0.6)
    lib = ilqr_in_chunks(model, params, prob, us, 50, 10)
    assert sol["cost"] == pytest.approx(float(lib.cost), rel=1e-9)
    assert sol["iterations"] == 50 and len(sol["cost_history"]) == 51  # the start, then every iteration
    # A goal 100 m away in 0.6 s (the same compiled solver): the best it finds misses; exit 1 and a sentence.
    rc = main(["optimize", "--task", "goto", "--goal", "100,0,1", "--duration", "0.6", "--iterations", "50", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "the solution does not reach the goal: the final position misses the goal by" in err


def test_identify_csv_with_column_mapping_and_units(tmp_path, capsys):
    """A CSV with its own column names and units (deg/s, g), read through --map, identified in rpm."""
    import json

    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.cli import main
    from quadjax.sysid.synthetic import SensorNoise, excitation_flight

    nominal = qj.preset("crazyflie21", dtype=jnp.float64)
    true = nominal.replace(thrust_coef=nominal.thrust_coef * 1.05)
    log = excitation_flight(
        true, duration=6.0, controller_params=nominal, seed=7, noise=SensorNoise(pos=None, quat=None)
    )
    cols = np.c_[log.time * 1e3, log.commands, np.degrees(log.gyro), log.accel / 9.80665]
    header = "t_ms,m1,m2,m3,m4,gx,gy,gz,ax,ay,az"
    np.savetxt(tmp_path / "flight.csv", cols, delimiter=",", header=header, comments="")
    maps = (
        ["time=t_ms"]
        + [f"motor.m{i}=m{i}" for i in range(1, 5)]
        + [f"gyro.{a}=g{a}" for a in "xyz"]
        + [f"acc.{a}=a{a}" for a in "xyz"]
    )
    argv = [
        "identify",
        str(tmp_path / "flight.csv"),
        "--mass",
        "0.027",
        "--motor-unit",
        "rpm",
        "--time-unit",
        "ms",
        "--gyro-unit",
        "deg_s",
        "--acc-unit",
        "g",
        "--fit",
        "C_F,Ixx,Iyy,tau",
        "--fix",
        "Izz=2.173e-5",
        "--json",
        str(tmp_path / "r.json"),
        "--quiet",
    ]
    for m in maps:
        argv += ["--map", m]
    assert main(argv) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["params"]["C_F"]["value"] == pytest.approx(float(true.thrust_coef), rel=0.01)
    assert rep["logs"][0]["signals"] == ["gyro", "accel"]


def test_identify_each_with_per_log_time_ranges(tmp_path, capsys):
    """--each fits every log alone too; K@START:STOP restricts log K; the JSON gains a consistency block."""
    import json

    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.cli import main
    from quadjax.sysid.logs import save_npz
    from quadjax.sysid.synthetic import SensorNoise, excitation_flight

    nominal = qj.preset("crazyflie21", dtype=jnp.float64)
    true = nominal.replace(thrust_coef=nominal.thrust_coef * 1.05)
    paths = []
    for k in range(2):
        log = excitation_flight(
            true, duration=4.0, controller_params=nominal, seed=50 + k, noise=SensorNoise(pos=None, quat=None)
        )
        paths.append(tmp_path / f"f{k + 1}.npz")
        save_npz(paths[-1], log)
    argv = [
        "identify",
        *map(str, paths),
        "--mass",
        "0.027",
        "--motor-unit",
        "rpm",
        "--fit",
        "C_F",
        "--each",
        "--time",
        "2@1:4",
        "--json",
        str(tmp_path / "r.json"),
        "--quiet",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "consistency across logs" in out and "f1.npz" in out
    rep = json.loads((tmp_path / "r.json").read_text())
    row = rep["consistency"]["spread"]["C_F"]
    assert row["relative_spread"] < 0.01 and abs(row["mean"] / float(true.thrust_coef) - 1) < 0.01
    assert rep["logs"][1]["windows"] < rep["logs"][0]["windows"]  # log 2 cut to 1-4 s
    with pytest.raises(SystemExit):
        main(["identify", *map(str, paths), "--mass", "0.027", "--time", "3@1:4"])
    assert "--time '3@1:4': log 3 does not exist (2 log(s) given)" in capsys.readouterr().err


def test_the_persistent_compilation_cache_is_used_and_can_be_turned_off(tmp_path, monkeypatch):
    """A run writes compiled programs to QUADJAX_CACHE_DIR; --no-cache and QUADJAX_NO_CACHE=1 write nothing."""
    import argparse
    import os
    import subprocess
    import sys

    argv = [sys.executable, "-m", "quadjax.cli", "simulate", "--num", "4", "--duration", "0.2", "--open-loop"]
    env = {k: v for k, v in os.environ.items() if k != "QUADJAX_NO_CACHE"}
    for name, extra, writes in [("on", [], True), ("flag", ["--no-cache"], False)]:
        folder = tmp_path / name
        run = subprocess.run(
            argv + extra, env={**env, "QUADJAX_CACHE_DIR": str(folder)}, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr[-2000:]
        assert (folder.is_dir() and any(folder.iterdir())) == writes, name
    monkeypatch.setenv("QUADJAX_NO_CACHE", "1")
    assert cli.enable_compilation_cache(argparse.Namespace(no_cache=False)) is None
    monkeypatch.setenv("QUADJAX_CACHE_DIR", str(tmp_path / "x"))
    monkeypatch.delenv("QUADJAX_NO_CACHE")
    assert cli.cache_dir() == tmp_path / "x"


def test_thrust_law_auto_follows_the_log_format_and_the_hover_command():
    import jax.numpy as jnp

    from quadjax.cli.identify import hover_command_of, thrust_law
    from quadjax.params import preset, pwm_params
    from quadjax.sysid.logs import FlightLog

    t = np.arange(400) * 0.01
    mean = np.where(t < 1.0, 0.0, 50000.0 + 1000.0 * np.sin(t))  # on the ground, then flying
    cmd = np.repeat(mean[:, None], 4, axis=1)
    plain = FlightLog(time=t, commands=cmd, command_unit="pwm", source="<a>")
    thrust = plain.replace(meta={"command_law": "linear"})
    pwm = pwm_params(preset("crazyflie21", dtype=jnp.float64))
    assert thrust_law("auto", [thrust], pwm) == "linear"
    assert thrust_law("auto", [thrust, plain], pwm) == "quadratic"  # not every log's commands are thrusts
    assert thrust_law("linear", [plain], pwm) == "linear"
    assert thrust_law("auto", [thrust], preset("crazyflie21")) == "quadratic"  # rotor speeds
    with pytest.raises(ValueError, match=r"--thrust-law linear: the commands are in rpm"):
        thrust_law("linear", [plain], preset("crazyflie21"))
    assert hover_command_of([plain]) == pytest.approx(np.median(mean[t >= 1.0]))  # the ground left out
