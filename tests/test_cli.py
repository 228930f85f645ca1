"""The command line, run as a user would (small sizes)."""

import numpy as np
import pytest

from quadjax import cli


def test_simulate_writes_npz_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "fleet.npz", tmp_path / "fleet.png"
    rc = cli.main(["simulate", "--num", "8", "--duration", "1.0", "--record-every", "5", "--out", str(out), "--plot", str(plot)])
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
    rc = cli.main(["simulate", "--num", "4", "--duration", "0.5", "--open-loop", "--tilt", "0", "--spread", "0",
                   "--param-spread", "0", "--integrator", "euler", "--formulation", "body", "--out", str(out)])
    assert rc == 0
    pos = np.load(out)["pos"]
    np.testing.assert_allclose(pos, np.broadcast_to([0, 0, 1.0], pos.shape), atol=1e-4)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["simulate", "--num", "0"], "expected a positive number"),
        (["simulate", "--preset", "nope"], "invalid choice: 'nope'"),
        (["simulate", "--controller-setpoint", "1,2"], "expected 3 comma-separated numbers, got 2"),
        (["simulate", "--integrator", "rk45"], "invalid choice: 'rk45'"),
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
