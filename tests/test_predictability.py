"""quadjax.sysid.predictability: the best linear predictors of the body rates, against their analytic errors."""

import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.model import Model
from quadjax.sysid.equation_error import rotor_torque
from quadjax.sysid.logs import FlightLog
from quadjax.sysid.predictability import PREDICTORS, rate_predictability

PARAMS = qj.preset("crazyflie21", dtype=jnp.float64)
DT, A, SIGMA, H = 0.01, 0.95, 0.02, 20


def _flight(seed: int, seconds: float = 600.0) -> FlightLog:
    """Open loop, each axis ``ω(k+1) = a ω(k) + b τ(k) + σ ξ(k)``: the torque of white motor commands around
    hover (through the preset's thrust law), ``b`` per axis so that the torque's share equals the noise's."""
    rng = np.random.default_rng(seed)
    n = int(seconds / DT)
    u_h = float(qj.hover_command(PARAMS))
    commands = u_h * (1.0 + 0.05 * rng.standard_normal((n, 4)))
    tau = rotor_torque(Model(motor_lag=False), PARAMS, commands, np.zeros((n, 3)), DT)
    b = SIGMA / tau.std(axis=0)
    w = np.zeros((n, 3))
    noise = SIGMA * rng.standard_normal((n, 3))
    for k in range(n - 1):
        w[k + 1] = A * w[k] + b * tau[k] + noise[k]
    return FlightLog(time=DT * np.arange(n), commands=commands, command_unit="rpm", gyro=w, source=f"seed{seed}")


@pytest.fixture(scope="module")
def result():
    return rate_predictability(_flight(1), _flight(2), PARAMS, horizon=H * DT, history=0.05)


def test_each_predictor_meets_its_analytic_error(result):
    """Per axis and step h, the errors' variances: the optimal predictor (the rates and the torque) leaves the
    noise, ``σ² Σ_{j<h} a^{2j}``; the rates alone also the torque's share, ``2 σ² Σ a^{2j}``; zero rates the
    rates' variance ``2 σ² / (1 − a²)``; persistence ``(1 − a^h)²`` of that plus the rates-alone error. The RMSE
    over the horizon is the root of their mean over h; measured on a second flight of 600 s, within 5 % (the
    rates' correlation time, 20 samples, leaves about 1 500 independent samples: 1.8 % standard error on an
    RMSE)."""
    h = np.arange(1, H + 1)
    s = np.cumsum(A ** (2 * (h - 1)))  # Σ_{j<h} a^{2j}
    var_w = 2 * SIGMA**2 / (1 - A**2)
    want = {
        "rates_and_torque": SIGMA**2 * s,
        "rates": 2 * SIGMA**2 * s,
        "zero_rates": np.full(H, var_w),
        "persistence": (1 - A**h) ** 2 * var_w + 2 * SIGMA**2 * s,
    }
    for name, v in want.items():
        np.testing.assert_allclose(result["per_axis"][name], np.sqrt(np.mean(v)), rtol=0.05, err_msg=name)
        # The three-axis norm, as quadjax evaluate's gyro_rmse; the curve step by step.
        assert result["rmse"][name] == pytest.approx(np.sqrt(3 * np.mean(v)), rel=0.05), name
        np.testing.assert_allclose(result["curve"][name], np.sqrt(3 * v), rtol=0.04, err_msg=name)
    assert list(result["rmse"]) == list(PREDICTORS)
    assert result["horizon_s"] == pytest.approx(0.2) and result["windows"]["test"] > 10000


def test_bad_input_is_named():
    flight = _flight(3, seconds=2.0)
    with pytest.raises(ValueError, match=r"horizon = 0.001 s and history = 0.1 s need at least one sample"):
        rate_predictability(flight, flight, PARAMS, horizon=0.001)
    with pytest.raises(ValueError, match=r"no window in the training flights .* at least history \+ horizon = 3 s"):
        rate_predictability(flight, flight, PARAMS, horizon=2.9)
    with pytest.raises(ValueError, match=r"ridge = 0.0: expected > 0"):
        rate_predictability(flight, flight, PARAMS, ridge=0.0)
    with pytest.raises(ValueError, match=r"needs at least one training and one test log"):
        rate_predictability([], flight, PARAMS)
