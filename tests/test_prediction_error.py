"""The prediction-error estimate of the inertia: consistent in closed loop where least squares is not."""

import numpy as np
import pytest

from quadjax.sysid import prediction_error as PE


def closed_loop_axis(seed: int, excitation: float, n: int = 6000, inertia: float = 1.5e-5, dt: float = 0.01):
    """One body axis under proportional rate control at 100 Hz: ω(t) = ω(t−1) + dt/I (τ(t−1) + w(t)), the
    command τ(t) = −k ω(t) + r(t) with a white excitation r, and a disturbance torque w that is autoregressive
    (w(t) = 0.95 w(t−1) + white, 2e-5 N m). Returns the backward-difference angular acceleration and the
    regressors [τ(t−1), 1]."""
    rng = np.random.default_rng(seed)
    k = 0.5 * inertia / dt
    w, om, tau = np.zeros(n), np.zeros(n), np.zeros(n)
    for t in range(1, n):
        w[t] = 0.95 * w[t - 1] + 2e-5 * rng.standard_normal()
        om[t] = om[t - 1] + dt / inertia * (tau[t - 1] + w[t])
        tau[t] = -k * om[t] + excitation * rng.standard_normal()
    acc = np.diff(om) / dt
    return acc, np.column_stack([tau[:-1], np.ones(n - 1)])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_whitened_fit_recovers_the_inertia_where_least_squares_is_far_off(seed):
    """Feedback correlates the torque with the coloured disturbance: least squares puts the inertia 13-18 times
    too high (measured); the whitened fit recovers it within 2 % and the disturbance's autoregression within
    0.03. With an excitation ten times smaller than the disturbance's innovations (2e-6 N m) the same fit stops
    at a wrong fixed point (measured 8-11 times off): the method needs excitation the disturbance does not
    explain, which the docs say."""
    y, x = closed_loop_axis(seed, excitation=1e-5)
    fit = PE.ar_least_squares([y], [x], order=2, iterations=20)
    assert 1.0 / fit["ols"][0] > 10 * 1.5e-5
    assert 1.0 / fit["beta"][0] == pytest.approx(1.5e-5, rel=0.02)
    assert fit["ar"][0] == pytest.approx(0.95, abs=0.03) and abs(fit["ar"][1]) < 0.03
    # Its standard error covers the truth and is honest in size (relative 1.2 %, measured).
    assert abs(1.0 / fit["beta"][0] - 1.5e-5) < 3 * fit["std"][0] / fit["beta"][0] ** 2
    # No noise model (order 0) is least squares itself.
    plain = PE.ar_least_squares([y], [x], order=0)
    np.testing.assert_allclose(plain["beta"], fit["ols"], rtol=1e-12)


def test_bad_input_is_a_clear_error():
    y, x = closed_loop_axis(0, excitation=1e-5, n=50)
    with pytest.raises(ValueError, match="no stretch longer than order"):
        PE.ar_least_squares([y[:10]], [x[:10]], order=20)
    with pytest.raises(ValueError, match="rank 1 < 2"):
        PE.ar_least_squares([y], [np.column_stack([x[:, 1], x[:, 1]])], order=2)
    with pytest.raises(ValueError, match="as many"):
        PE.ar_least_squares([y], [x[:-1]], order=2)
    with pytest.raises(ValueError, match="order = -1"):
        PE.ar_least_squares([y], [x], order=-1)


def test_nanobench_figure8s_each_alone(nanobench):
    """Each NanoBench figure-8 alone (``--battery``, the quadratic law carrying the weight at the flight's hover
    command, as the band estimate's test): the whitened fit takes away most of what least squares puts on top
    (measured: least squares 4.1-8.1e-5, spread a factor 2.0; prediction error 2.8-3.8e-5, spread 36 %), the
    three flights choose a delay of one sample (10 ms) and a 20-30 ms lag. (Grid narrowed around the default's
    choice, which it contains, to keep the test short.)"""
    import quadjax as qj
    from quadjax.cli.identify import hover_command_of
    from quadjax.params import preset, pwm_params
    from quadjax.sysid.battery import battery_scaled

    folder = nanobench
    pem, ls = [], []
    for speed in ("slow", "medium", "fast"):
        log = battery_scaled(qj.sysid.load_log(folder / f"B3_figure8_{speed}_rep1.csv"))
        start = pwm_params(preset("crazyflie21")).replace(arm_length=np.float64(0.046))
        f_h = float(start.mass * start.gravity) / 4
        params = start.replace(thrust_coef=np.float64(f_h / hover_command_of([log]) ** 2))
        est = PE.prediction_error_estimate(log, params, lags=(0.02, 0.03, 0.04), delays=(1, 2))
        for name in ("Ixx", "Iyy"):
            e = est[name]
            assert 2.0e-5 < e["value"] < 4.0e-5 and e["value"] < e["least_squares"], (speed, name, e)
            assert e["delay"] == pytest.approx(0.01) and 0.02 <= e["lag"] <= 0.03, (speed, name, e)
            assert e["std"] < 0.1 * e["value"]
            assert e["verdict"] == "identified"
            pem.append(e["value"])
            ls.append(e["least_squares"])
    assert max(pem) / min(pem) < 1.45 and max(ls) / min(ls) > 1.9, (pem, ls)
    # The straight ramp barely excites roll and pitch: the whitened fit climbs above least squares (measured
    # Ixx 37.8e-5 against 7.3e-5, Iyy 8.3e-5 against 5.9e-5, 15 and 3 times the band estimate) and says so.
    ramp = battery_scaled(qj.sysid.load_log(folder / "B6_linear_ramp_rep1.csv"))
    f_h = float(start.mass * start.gravity) / 4
    est = PE.prediction_error_estimate(
        ramp,
        start.replace(thrust_coef=np.float64(f_h / hover_command_of([ramp]) ** 2)),
        lags=(0.0, 0.03),
        delays=(1, 2),
    )
    for name in ("Ixx", "Iyy"):
        assert est[name]["value"] > est[name]["least_squares"], est[name]
        assert est[name]["verdict"].startswith("not identified") and "quadjax design" in est[name]["verdict"]
    with pytest.raises(ValueError, match="whole numbers >= 1"):
        PE.prediction_error_estimate(log, params, delays=(0,))
