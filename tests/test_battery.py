"""--battery: PWM commands times the logged battery voltage, and the thrust law that then holds across a draining
battery (a synthetic flight whose thrust per command falls with the voltage squared, and the NanoBench hovers)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.sysid import logs as L
from quadjax.sysid.battery import BATTERY_REFERENCE, battery_scaled, hover_duty_and_voltage


def _log(**kw) -> L.FlightLog:
    t = np.arange(10) * 0.01
    fields = dict(time=t, commands=np.full((10, 4), 40000.0), command_unit="pwm", source="<bat>")
    fields.update(vbat=np.linspace(4.2, 3.36, 10))
    fields.update(kw)
    return L.FlightLog(**fields)


def test_battery_scaled_multiplies_by_the_voltage_over_the_reference_and_leaves_the_input():
    log = _log()
    out = battery_scaled(log)
    assert BATTERY_REFERENCE == 4.2
    np.testing.assert_allclose(out.commands[:, 0], 40000.0 * np.linspace(1.0, 0.8, 10), rtol=1e-12)
    assert out.meta["battery_reference"] == 4.2 and "battery_reference" not in log.meta
    np.testing.assert_array_equal(log.commands, 40000.0)  # the input log is not changed
    np.testing.assert_allclose(battery_scaled(log, 3.7).commands[0, 0], 40000.0 * 4.2 / 3.7, rtol=1e-12)


def test_battery_scaled_refuses_what_it_cannot_scale_and_says_why():
    with pytest.raises(L.LogError, match="needs the battery voltage in the log"):
        battery_scaled(_log(vbat=None))
    with pytest.raises(L.LogError, match="in rpm, a rotor speed"):
        battery_scaled(_log(command_unit="rpm"))
    v = np.linspace(4.2, 3.36, 10)
    v[3:5] = 0.0
    with pytest.raises(L.LogError, match=r"vbat = 0.0 V at t = 0.030 s \(2 of 10 samples\)"):
        battery_scaled(_log(vbat=v))
    with pytest.raises(L.LogError, match="scaled by the battery voltage already"):
        battery_scaled(battery_scaled(_log()))
    with pytest.raises(ValueError, match="battery reference = -1"):
        battery_scaled(_log(), -1.0)


def test_identify_battery_recovers_the_thrust_coefficient_of_a_draining_battery(tmp_path, capsys):
    """Thrust per command falls with (vbat / 4.15 V)² over the flight; with --battery the fitted C_F is the
    plant's at 4.2 V (within 1 %), and the JSON records the reference, which evaluate then asks for."""
    from quadjax.cli import main
    from quadjax.params import preset, pwm_params
    from quadjax.sysid.synthetic import Imperfections, SensorNoise, excitation_flight

    true = pwm_params(preset("crazyflie21", dtype=jnp.float64))
    v0, v1 = 4.15, 3.75
    imp = Imperfections(battery_sag=1.0 - (v1 / v0) ** 2, vbat=(v0, v1))
    log = excitation_flight(true, duration=5.0, seed=11, imperfections=imp, noise=SensorNoise(pos=None, quat=None))
    L.save_npz(tmp_path / "flight.npz", log)
    argv = ["identify", str(tmp_path / "flight.npz"), "--mass", "0.027", "--fit", "C_F,Ixx,Iyy,tau"]
    argv += ["--fix", "Izz=2.173e-5", "--battery", "--quiet", "--json", str(tmp_path / "bat.json")]
    assert main(argv) == 0
    assert "thrust law: quadratic in the command, F = C_F u^2 (--battery: " in capsys.readouterr().out
    rep = json.loads((tmp_path / "bat.json").read_text())
    assert rep["battery"]["reference_v"] == 4.2
    expected = float(true.thrust_coef) * (4.2 / v0) ** 2  # the command at 4.2 V gives (4.2 / 4.15)² the thrust
    assert rep["params"]["C_F"]["value"] == pytest.approx(expected, rel=0.01)
    # evaluate: the set needs --battery; a raw-command set refuses it (no silent mis-scaling).
    code = main(["evaluate", str(tmp_path / "flight.npz"), "--mass", "0.027", "--params", str(tmp_path / "bat.json")])
    assert code == 2 and "evaluate it with --battery" in capsys.readouterr().err


def test_identify_says_why_the_commands_are_read_with_the_quadratic_law():
    """The quadratic law doubles every inertia against the linear one: identify says which chose it and how to read
    the commands as linear instead (the first lines it prints)."""
    import argparse

    from quadjax.cli.identify import quadratic_law_reason

    def reason(**kw):
        return quadratic_law_reason(argparse.Namespace(**{"battery": False, "thrust_law": "auto", **kw}))

    assert "(--thrust-law auto, from the logs' format: NanoBench's CSVs alone are read as linear)" in reason()
    assert "(--thrust-law quadratic)" in reason(thrust_law="quadratic")
    assert "(--battery: the commands times the battery voltage)" in reason(battery=True)
    assert "twice the linear law's, and so is every inertia" in reason() and "--thrust-law linear reads" in reason()


def test_evaluate_asks_every_identified_set_for_the_scaling_it_was_fitted_with():
    from quadjax.cli.evaluate import check_battery
    from quadjax.params import preset
    from quadjax.sysid.evaluation import ParamSet

    p = preset("crazyflie21")
    scaled = ParamSet("scaled", p, source="scaled.json", battery_reference=4.2)
    raw = ParamSet("raw", p, source="raw.json")
    with pytest.raises(ValueError, match=r"scaled.json: identified with --battery \(C_F per command at 4.2 V\)"):
        check_battery([scaled], False)
    with pytest.raises(ValueError, match="raw.json: identified without --battery"):
        check_battery([raw], True)
    check_battery([scaled, ParamSet("preset", p, source="preset crazyflie21")], True)  # presets: either way
    check_battery([raw, ParamSet("preset", p, source="preset crazyflie21")], False)


def test_nanobench_hover_commands_are_duty_cycles_of_the_battery(nanobench):
    """Across the ten flights' hovers the duty rises as the battery drops, and duty × vbat stays far closer to
    constant: the logged commands are PWM duty cycles, which is what --battery assumes."""
    rows = np.array([hover_duty_and_voltage(L.load_log(p)) for p in sorted(nanobench.glob("*.csv"))])
    assert len(rows) == 10
    duty, vbat, product = rows.T
    rel = lambda a: a.std() / a.mean()  # noqa: E731
    assert vbat.max() / vbat.min() > 1.15  # 3.05 .. 3.68 V
    assert rel(duty) > 0.03 and rel(product) < 0.6 * rel(duty)  # 3.7 % against 2.1 %
    slope = np.polyfit(np.log(vbat), np.log(duty), 1)[0]
    assert -1.0 < slope < -0.6  # -0.79; -1 when the thrust follows duty × vbat alone
