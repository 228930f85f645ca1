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
