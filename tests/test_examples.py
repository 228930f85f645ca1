"""Every example's main() runs (small sizes) and does what it says."""

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quickstart():
    out = load("quickstart").main(num_vehicles=8, num_steps=100)
    assert out["climb"] > 0  # 1 % above hover climbs
    assert np.all(np.diff(out["heights"]) < 0)  # heavier vehicles (later in the batch) climb less
    assert out["dz_dcf"] > 0


def test_fleet_setpoints(tmp_path):
    out = load("fleet_setpoints").main(num=8, duration=6.0, plot=str(tmp_path / "fleet.png"))
    assert np.all(out["final_error"] < 0.05)
    assert (tmp_path / "fleet.png").exists()


def test_sysid_demo_end_to_end(tmp_path, capsys):
    """Fly, write a micro-SD log, run `quadjax identify` on it, compare with the truth (10 s flight here)."""
    mod = load("sysid_demo")
    report = mod.main(["--out", str(tmp_path), "--duration", "10", "--quiet"])
    truth = mod.true_vehicle()
    for name in ("C_F", "Ixx", "Iyy", "C_M/Izz", "tau"):
        true = float(mod.ident.get_value(truth, name))
        assert abs(report["params"][name]["value"] / true - 1.0) < 0.02, name
    assert (tmp_path / "identify.png").stat().st_size > 10_000
    assert (tmp_path / "demo_flight.sdlog").read_bytes()[0] == 0xBC
    out = capsys.readouterr().out
    assert "true   identified" in out and "C_M itself: not identifiable separately" in out
    ev = report["evaluation"]  # the identified set predicts an unseen flight best, far better than persistence
    assert ev["best"] == "identify"
    assert ev["sets"]["identify"]["gyro_rmse"] < 0.3 * ev["sets"]["persistence"]["gyro_rmse"]
    assert ev["sets"]["identify"]["gyro_rmse"] < ev["sets"]["crazyflie21"]["gyro_rmse"]
    resp = ev["torque_response"]["identify"]  # 1, 2, 5 Hz: the identified torque is the body's
    for axis in ("roll", "pitch", "yaw"):
        assert all(abs(g - 1.0) < 0.1 for g in resp[axis]["gain"][1:4]), (axis, resp[axis]["gain"])


def test_trajectories_example(tmp_path):
    # At the example's default 100 iterations its flip is the program tests/test_trajopt.py's flip compiles (the
    # same function of the same problem): whichever runs second loads it from the tests' compilation cache.
    out = load("trajectories").main(["--out", str(tmp_path)])
    assert out["flip"]["error_m"] < 0.05 and out["flip"]["attitude_deg"] < 5.0
    assert abs(out["flip"]["turned_deg"] - 360.0) < 15.0
    assert out["waypoints"]["error_m"] < 0.05
    assert out["mismatch"]["tvlqr_m"] < out["mismatch"]["open_loop_m"]
    assert (tmp_path / "flip.png").exists() and (tmp_path / "waypoints.png").exists()


def test_diagnose_propeller_synthetic(tmp_path):
    out = load("diagnose_propeller").main(["--out", str(tmp_path), "--synthetic"])
    weak = out["M3 10 % weaker"]
    assert min(weak.motors, key=lambda m: m["change"])["motor"] == 3 and weak.motors[2]["significant"]
    assert out["CoM 3 mm towards M3"].com_shift["towards"] == "towards M3 (back-left)"
    assert len(list(tmp_path.glob("diagnose_*.png"))) == 2


def test_uncertainty_flight_example(tmp_path):
    """The drawn sets land around the identified vehicle: millimetres after a 1 s open-loop doublet, most in z
    (C_F), none in x (the doublet rolls about x)."""
    out = load("uncertainty_flight").main(["--samples", "64", "--plot", str(tmp_path / "u.png")])
    s = out["summary"]
    assert out["names"] == ("C_F", "Ixx", "Iyy", "tau") and out["accepted"] == 1.0
    assert 0.5e-3 < s["distance_m"]["p50"] < s["distance_m"]["p95"] < 0.05  # measured 3.9 / 12 mm with 512
    assert s["std_m"][2] > 5 * s["std_m"][1] > 0 and s["std_m"][0] < 1e-9
    assert (tmp_path / "u.png").stat().st_size > 10_000


def test_closed_loop_inertia_example(nanobench):
    """One NanoBench figure-8 as the example prints it: the prediction error below least squares (the grid
    narrowed to the lag the default picks on it, 30 ms), the closed loop within the band estimate's bracket."""
    folder = nanobench
    out = load("closed_loop_inertia").main(
        ["--data", str(folder), "--flights", "B3_figure8_medium_rep1", "--lags", "0.03"]
    )
    pem = out["B3_figure8_medium_rep1"]["prediction_error"]
    for name in ("Ixx", "Iyy"):
        assert pem[name]["value"] < 0.6 * pem[name]["least_squares"]  # measured 2.79 vs 6.10, 3.03 vs 8.06
        band = out["B3_figure8_medium_rep1"]["band"][name]["value"]
        assert 1.0e-5 < band < pem[name]["value"]
        # The controller in the loop lands between the band's two regression directions (measured 2.64 / 2.65 in
        # 2.26-3.00 / 2.28-2.93).
        lo, hi = out["B3_figure8_medium_rep1"]["band"][name]["bracket"]
        assert lo < out["B3_figure8_medium_rep1"]["closed_loop"][name]["value"] < hi


def test_controller_in_the_loop_example(nanobench, tmp_path):
    """NanoBench, each figure-8 alone and the three together, the linear law: the inertia 1.0-2.0e-5 kg m^2
    (measured 1.33-1.64e-5), and the seven held-out flights (the trefoil in the Mellinger controller's loop, which
    its commands follow) predicted 0.2 s ahead 40 % better than persistence at least (measured 0.253-0.254
    against 0.484 rad/s), better than zero rates (0.464), and 15 % better with the set-point held (0.376-0.378)."""
    out = load("controller_in_the_loop").main(["--data", str(nanobench), "--plot", str(tmp_path / "loop.png")])
    assert (tmp_path / "loop.png").stat().st_size > 10_000
    assert list(out) == ["B3_figure8_fast_rep1", "B3_figure8_medium_rep1", "B3_figure8_slow_rep1", "all three"]
    for name, row in out.items():
        for axis in ("Ixx", "Iyy"):
            assert 1.0e-5 < row["inertia"][axis]["value"] < 2.0e-5, (name, axis)
            lo, hi = row["inertia"][axis]["interval"]  # the block bootstrap's 68 % (measured ±3-13 %)
            assert lo < row["inertia"][axis]["value"] < hi and 0.02 < row["inertia"][axis]["rel_std"] < 0.35
        r, held = row["prediction"]["rmse"], row["held_setpoint"]["rmse"]
        assert r["closed_loop"] < 0.6 * r["persistence"] and r["closed_loop"] < r["zero_rates"], name
        assert held["closed_loop"] < 0.85 * held["persistence"], name


def test_rate_predictability_example(nanobench):
    """NanoBench, fitted on the figure-8s, judged on the seven other flights over 0.2 s (measured: persistence
    0.482, zero rates 0.460, the rates alone 0.395, the rates and the commands' torque 0.331 rad/s)."""
    folder = nanobench
    r = load("rate_predictability").main(["--data", str(folder), "--horizons", "0.2"])[0.2]["rmse"]
    assert r["rates_and_torque"] < 0.75 * r["persistence"]
    assert r["rates_and_torque"] < 0.9 * r["rates"]  # the commands add a tenth and more to the rates' own memory
    assert r["rates"] < r["zero_rates"] < r["persistence"]


def test_torque_budget_example(nanobench):
    """NanoBench with the band's inertia: the rotor-drag moment fitted on the figure-8s explains the commands'
    low-frequency torque there but not on the other flights (measured R² 0.83-0.85 against 0.47-0.48); a trim per
    flying stretch explains most of the rest (0.87-0.90) and leaves 6-8e-5 N m, above the 2.5e-5 a 0.2 s prediction
    needs; and no trim from before the window makes that rigid body beat persistence (4-13 % worse)."""
    folder = nanobench
    out = load("torque_budget").main(["--data", str(folder)])
    fitted, held_out = out["r2"]["one_constant"]
    assert min(fitted) > 0.75 and max(held_out) < 0.6
    assert min(out["r2"]["per_stretch_trim"][1]) > 0.8
    assert min(out["rms"]["per_stretch_trim"]) > 2 * 2.5e-5
    for row in out["prediction"].values():
        assert row["model"] > row["persistence"]
