"""The pieces identify() is a driver over, each alone: covariance of the fit, fit quality."""

import numpy as np
import pytest

from quadjax import identify as I


def test_covariance_is_the_least_squares_covariance_and_the_clustered_sandwich():
    """Against the textbook formulas computed here independently: s² (XᵀX)⁻¹ and the window-clustered
    sandwich (XᵀX)⁻¹ (Σ_w X_wᵀ e_w e_wᵀ X_w) (XᵀX)⁻¹ · W/(W−1), with two signal blocks per window."""
    rng = np.random.default_rng(0)
    num_windows, sizes, p = 40, (6, 3), 3
    n = num_windows * sum(sizes)
    x = rng.standard_normal((n, p))
    beta = np.array([1.0, -2.0, 0.5])
    y = x @ beta + 0.1 * rng.standard_normal(n)
    b_hat = np.linalg.lstsq(x, y, rcond=None)[0]
    e = x @ b_hat - y  # residual: simulated - measured
    notes: list = []
    unc = I.covariance(e, x, num_windows, sizes, ["a", "b", "c"], notes)
    xtx_inv = np.linalg.inv(x.T @ x)
    s2 = e @ e / (n - p)
    np.testing.assert_allclose(unc.cov, s2 * xtx_inv, rtol=1e-10)
    np.testing.assert_allclose(unc.std, np.sqrt(np.diag(s2 * xtx_inv)), rtol=1e-10)
    # Window of each residual: block 1 holds windows' 6 residuals back to back, then block 2 their 3.
    window = np.concatenate([np.repeat(np.arange(num_windows), m) for m in sizes])
    meat = sum(
        np.outer(x[window == w].T @ e[window == w], x[window == w].T @ e[window == w]) for w in range(num_windows)
    )
    robust = xtx_inv @ meat @ xtx_inv * num_windows / (num_windows - 1)
    np.testing.assert_allclose(unc.cov_robust, robust, rtol=1e-10)
    d = np.sqrt(np.diag(unc.cov))
    np.testing.assert_allclose(unc.corr, unc.cov / np.outer(d, d), atol=1e-12)
    assert unc.collinear == {} and notes == []
    with pytest.raises(ValueError, match=r"covariance: 360 residuals, but 40 windows of \[6, 2\]"):
        I.covariance(e, x, num_windows, (6, 2), ["a", "b", "c"], notes)


def test_covariance_names_a_near_collinear_group():
    rng = np.random.default_rng(1)
    n = 200
    a = rng.standard_normal(n)
    x = np.column_stack([a, a + 1e-3 * rng.standard_normal(n), rng.standard_normal(n)])
    e = 0.1 * rng.standard_normal(n)
    unc = I.covariance(e, x, 20, (10,), ["a", "b", "c"], [])
    assert unc.collinear == {0: [1], 1: [0]}
    assert unc.corr[0, 1] < -0.99  # two columns that move together: their estimates trade off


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
