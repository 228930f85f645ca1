"""quadjax.sysid.least_squares alone: the objective's weighting, the fit stages, the covariance.

Each against something computed here independently: weighted linear least squares in closed form,
scipy's trust-region least squares, the textbook covariance formulas.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize

from quadjax.sysid import least_squares as LS


def _linear(xs: dict, ys: dict):
    """Residual functions of the linear model y_s = X_s θ, as identify() hands them over (dicts, trailing p)."""
    res = lambda th: {s: xs[s] @ np.asarray(th) - ys[s] for s in xs}
    lin = lambda th: (res(th), {s: xs[s] for s in xs})
    return res, lin


def _wls(xs: dict, ys: dict, sigma: dict) -> np.ndarray:
    a = np.vstack([xs[s] / sigma[s] for s in xs])
    b = np.concatenate([ys[s] / sigma[s] for s in xs])
    return np.linalg.lstsq(a, b, rcond=None)[0]


def test_fit_is_weighted_least_squares_with_the_noise_reestimated_once():
    """Two signals with noise 0.01 and 1: the first LM stage weights them by their residual RMS at the start,
    the second by their RMS after the first stage, each a weighted linear least-squares problem solved here in
    closed form."""
    rng = np.random.default_rng(0)
    beta = np.array([0.7, -1.2, 0.3])
    xs = {"a": rng.standard_normal((200, 3)), "b": rng.standard_normal((50, 3))}
    ys = {"a": xs["a"] @ beta + 0.01 * rng.standard_normal(200), "b": xs["b"] @ beta + rng.standard_normal(50)}
    res, lin = _linear(xs, ys)
    obj = LS.WeightedResiduals(res, lin, ["a", "b"])
    theta0 = jnp.zeros(3)
    rms = lambda r: float(np.sqrt(np.mean(r**2)))
    sigma0 = obj.reweight(res(theta0))
    assert sigma0 == pytest.approx({s: rms(ys[s]) for s in xs}, rel=1e-12)
    out = LS.fit(obj, theta0, optax_steps=0, max_iterations=20, tol=1e-14)
    theta1 = _wls(xs, ys, sigma0)
    sigma1 = {s: rms(xs[s] @ theta1 - ys[s]) for s in xs}
    theta2 = _wls(xs, ys, sigma1)
    np.testing.assert_allclose(np.asarray(out.theta), theta2, rtol=1e-9, atol=1e-12)
    assert out.sigma == pytest.approx(sigma1, rel=1e-9)
    # The re-weighting is what lets the precise signal lead: after it, signal a fits to its own noise.
    assert sigma1["a"] > 3 * 0.01 and rms(xs["a"] @ theta2 - ys["a"]) == pytest.approx(0.01, rel=0.2)
    assert out.converged and out.iterations <= 12  # two stages, a few damped steps each
    # A fixed noise level stays what the user gave.
    fixed = LS.WeightedResiduals(res, lin, ["a", "b"], noise={"b": 0.5})
    fixed.reweight(res(theta0))
    out = LS.fit(fixed, theta0, optax_steps=0, tol=1e-14)
    assert out.sigma["b"] == 0.5


def test_fit_of_a_nonlinear_model_matches_scipy_least_squares():
    """y = a exp(-b t) + c: optax warm-up then LM against scipy's trust-region reflective solver (1e-8)."""
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 4.0, 120)
    y = 2.0 * np.exp(-1.3 * t) + 0.4 + 0.02 * rng.standard_normal(t.size)
    model = lambda th: np.asarray(th[0]) * np.exp(-np.asarray(th[1]) * t) + np.asarray(th[2])
    res = lambda th: {"y": model(th) - y}

    def lin(th):
        a, b = float(th[0]), float(th[1])
        e = np.exp(-b * t)
        return res(th), {"y": np.stack([e, -a * t * e, np.ones_like(t)], axis=-1)}

    obj = LS.WeightedResiduals(res, lin, ["y"], noise={"y": 0.02})
    start = jnp.array([1.0, 0.5, 0.0])
    out = LS.fit(obj, start, optax_steps=10, max_iterations=100, tol=1e-15, reweight=False)
    ref = optimize.least_squares(lambda th: model(th) - y, np.asarray(start), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(np.asarray(out.theta), ref.x, rtol=1e-8)
    assert out.converged
    # The history is the cost after each accepted step: never increasing within the LM stage.
    lm = out.history[-(out.iterations + 1) :]
    assert all(b <= a for a, b in zip(lm, lm[1:]))
    # One LM iteration does not converge and says so.
    short = LS.fit(obj, start, optax_steps=0, max_iterations=1, reweight=False)
    assert not short.converged and short.iterations == 1


def test_an_overflowing_sensitivity_is_zeroed_and_recorded():
    res = lambda th: {"y": np.array([float(th[0]) - 1.0, float(th[1]) - 2.0])}
    lin = lambda th: (res(th), {"y": np.array([[1.0, np.inf], [0.0, np.nan]])})
    obj = LS.WeightedResiduals(res, lin, ["y"])
    r, j = obj.linearise(jnp.zeros(2))
    assert obj.nonfinite == {1}
    np.testing.assert_array_equal(j, [[1.0, 0.0], [0.0, 0.0]])
    out = LS.fit(obj, jnp.zeros(2), optax_steps=0, reweight=False)
    assert float(out.theta[0]) == pytest.approx(1.0) and float(out.theta[1]) == 0.0  # no step along it
    assert obj.cost(jnp.array([np.nan, 0.0])) == np.inf  # a diverging trial step: infinite cost, rejected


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
    unc = LS.covariance(e, x, num_windows, sizes, ["a", "b", "c"], notes)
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
        LS.covariance(e, x, num_windows, (6, 2), ["a", "b", "c"], notes)


def test_covariance_names_a_near_collinear_group_and_an_unseen_combination():
    rng = np.random.default_rng(1)
    n = 200
    a = rng.standard_normal(n)
    x = np.column_stack([a, a + 1e-3 * rng.standard_normal(n), rng.standard_normal(n)])
    e = 0.1 * rng.standard_normal(n)
    notes: list = []
    unc = LS.covariance(e, x, 20, (10,), ["a", "b", "c"], notes)
    assert unc.collinear == {0: [1], 1: [0]}
    assert unc.corr[0, 1] < -0.99  # two columns that move together: their estimates trade off
    assert notes == []  # nearly collinear, not singular
    x[:, 1] = x[:, 0]  # now the data see only a + b
    unc = LS.covariance(e, x, 20, (10,), ["a", "b", "c"], notes)
    assert len(notes) == 1 and "do not see a combination of a, b" in notes[0], notes
    assert "singular to rounding" in notes[0], notes  # its value is rounding noise, not printed
    assert np.isfinite(unc.std).all()  # pseudo-inverse, no LinAlgError
    x[:, 1] = x[:, 0] + 1e-6 * rng.standard_normal(n)  # nearly singular, above rounding: the ratio is given
    notes.clear()
    LS.covariance(e, x, 20, (10,), ["a", "b", "c"], notes)
    eig = np.linalg.eigvalsh(x.T @ x)
    assert len(notes) == 1 and f"nearly singular (its smallest eigenvalue {eig[0] / eig[-1]:.2g} times" in notes[0], (
        notes
    )


def test_pseudo_inverse_of_a_non_finite_information_matrix():
    notes: list = []
    inv = LS.pseudo_inverse(np.array([[4.0, np.nan], [np.nan, 1.0]]), ["C_F", "Ixx"], notes)
    assert np.isinf(inv).all() and "not finite for ['C_F', 'Ixx']" in notes[0]
    inv = LS.pseudo_inverse(np.array([[4.0, 0.0, np.inf], [0.0, 2.0, 0.0], [np.inf, 0.0, 1.0]]), ["a", "b", "c"], notes)
    assert inv[1, 1] == pytest.approx(0.5) and np.isinf(inv[0, 0]) and np.isinf(inv[2, 2]) and "['a', 'c']" in notes[1]
