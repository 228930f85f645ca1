"""Equation-error estimates: exact on an ideal flight, honest (wide bracket) where the data say little."""

import numpy as np
import pytest
from _vehicles import NOMINAL, TRUE

import quadjax as qj
from quadjax.sysid import equation_error as EE
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import excitation_flight, replica


def test_exact_on_an_ideal_excited_flight():
    log = excitation_flight(TRUE, duration=10.0, controller_params=NOMINAL, seed=1)
    est = EE.estimate(log, TRUE)
    truth = {
        "Ixx": float(TRUE.inertia[0]),
        "Iyy": float(TRUE.inertia[1]),
        "C_M/Izz": float(TRUE.moment_coef / TRUE.inertia[2]),
    }
    for name, want in truth.items():
        lo, hi = est[name]["bracket"]
        assert abs(est[name]["value"] / want - 1) < 0.01, name  # gyro noise 0.02 rad/s, 10 s
        assert lo / want > 0.97 and hi / want < 1.03 and est[name]["correlation"] > 0.99, name


def test_pure_figure8_replica_gives_a_wide_bracket_and_identify_says_so():
    log = excitation_flight(
        TRUE,
        duration=20.0,
        controller_params=NOMINAL,
        seed=61,
        imperfections=replica(1),
        path="figure8",
        excitation=0.0,
    )
    est = EE.estimate(log, TRUE)
    lo, hi = est["Iyy"]["bracket"]
    assert hi > 3 * lo and est["Iyy"]["correlation"] < 0.6
    _, rep = I.identify(
        log,
        NOMINAL,
        ("C_F", "Ixx", "Iyy", "tau"),
        fix={"Izz": float(TRUE.inertia[2])},
        progress=False,
        max_iterations=10,
    )
    assert set(rep.equation_error) == {"Ixx", "Iyy", "C_M/Izz"}
    assert any("Iyy: the equation-error regressions disagree" in n for n in rep.identifiability["notes"])
    assert "equation error Iyy:" in rep.summary() and "(output error:" in rep.summary()


def test_savgol_kernel_and_rotor_model():
    k = EE.savgol_kernel(5)
    x = np.arange(11.0)
    np.testing.assert_allclose(k.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(k @ (x - 5.0) ** 2, 0.0, atol=1e-12)  # reproduces a parabola at its centre
    with pytest.raises(ValueError, match="at least 3 samples"):
        EE.savgol_kernel(0)
    model = qj.Model()
    u = np.r_[np.zeros(5), np.ones(200)][:, None] * np.ones(4)
    r = EE.rotor_speeds(model, TRUE, u, 0.002)
    t = 0.002 * np.arange(1, 201)  # sample 5 + k: k steps after the step in the command
    np.testing.assert_allclose(r[5 + 1 :, 0], 1 - np.exp(-t[:-1] / 0.05), rtol=1e-12)
