"""Trajectory optimisation: the flip, solvers agreeing, batching, minimum snap, flatness, LQR/TVLQR/geometric."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _trajopt import ilqr_in_chunks

import quadjax as qj
from quadjax import control
from quadjax import control as K
from quadjax import trajopt as T

MODEL = qj.Model()
# The solvers' own tests (iLQR against shooting, multiple shooting, batching) fly Euler's method: what they check
# does not depend on the integrator, and their programs compile faster than with RK4 or the midpoint rule
# (shooting's loop 2.3, 4.2 and 11.5 s on 2 cores; the three tests alone from a cold cache 40 s, 48 s with the
# midpoint rule). The flip, the landing, the tracking and the examples fly the default, RK4.
SOLVER_MODEL = qj.Model(integrator="euler")
PARAMS = qj.preset("crazyflie21", dtype=jnp.float64)


def angle_deg(q):
    return 2.0 * math.degrees(math.acos(min(1.0, abs(float(q[0])))))


@pytest.fixture(scope="module")
def flip():
    p, us0 = T.task("flip", MODEL, PARAMS)
    sol, gains, _ = jax.jit(lambda p, u: T.ilqr(MODEL, PARAMS, p, u, iterations=100))(p, us0)
    return p, us0, sol


def test_flip_ends_in_hover_after_one_full_turn_within_bounds(flip):
    p, us0, sol = flip
    xs = np.asarray(sol.states)
    assert float(sol.cost) < 1e-2 * float(T.trajectory_cost(p, T.simulate_commands(MODEL, PARAMS, p, us0), us0))
    assert np.linalg.norm(xs[-1, :3] - np.asarray(p.x0[:3])) < 0.05  # back where it started, 5 cm
    assert angle_deg(xs[-1, 6:10]) < 5.0  # level, 5 degrees
    assert np.linalg.norm(xs[-1, 3:6]) < 0.1 and np.linalg.norm(xs[-1, 10:13]) < 0.5  # hovering
    turned = float(np.sum(xs[:-1, 10]) * float(p.dt))
    assert turned == pytest.approx(2 * math.pi, abs=math.radians(15))  # one full roll
    assert np.abs(xs[:, 6]).min() < 0.1  # it was upside down (|w| = cos(angle/2) < 0.1: within 11 degrees)
    u = np.asarray(sol.commands)
    assert u.min() >= float(PARAMS.u_min) and u.max() <= float(PARAMS.u_max)
    viol = T.violations(MODEL, p, sol)
    assert viol["command_above_max"] == 0.0
    assert viol["tilt_over_limit_rad"] == 0.0  # the flip asks to be upside down: no tilt limit inside it
    # The end holds: rotors and the last commands at hover, and holding them keeps the vehicle where it is
    # (without the terminal rotor condition: rotors at 85-90 %, last commands 73-82 % of hover thrust).
    held = T.hold_after(MODEL, PARAMS, p, sol)
    np.testing.assert_allclose(held["rotor_over_hover"], 1.0, atol=0.02)
    np.testing.assert_allclose(held["last_command_over_hover"], 1.0, atol=0.02)
    assert held["hold_drift_m"] < 0.01 and held["hold_attitude_change_deg"] < 2.0


def test_ilqr_and_shooting_reduce_the_cost_and_agree():
    p, us0 = T.task("goto", SOLVER_MODEL, PARAMS, goal=(0.3, 0.0, 1.1), duration=0.6)
    a = jax.jit(lambda p, u: T.ilqr(SOLVER_MODEL, PARAMS, p, u, iterations=50)[0])(p, us0)
    b = jax.jit(lambda p, u: T.shooting(SOLVER_MODEL, PARAMS, p, u, iterations=150))(p, us0)
    c0 = float(a.cost_history[0]) if float(a.cost_history[0]) > 0 else 1.0
    start = float(T.trajectory_cost(p, T.simulate_commands(SOLVER_MODEL, PARAMS, p, us0), us0))
    assert float(a.cost) < 0.01 * start and float(b.cost) < 0.01 * start and c0 > 0
    assert float(a.cost) == pytest.approx(float(b.cost), rel=0.1)
    np.testing.assert_allclose(a.states[-1, :3], b.states[-1, :3], atol=1e-3)
    np.testing.assert_allclose(a.states[:, :3], b.states[:, :3], atol=1e-2)  # same path to 1 cm
    assert bool(a.converged)


def test_multiple_shooting_reduces_cost_with_bounded_defects():
    p, us0 = T.task("goto", SOLVER_MODEL, PARAMS, goal=(0.3, 0.0, 1.1), duration=0.6)
    sol = jax.jit(
        lambda p, u: T.multiple_shooting(
            SOLVER_MODEL, PARAMS, p, u, segments=3, iterations=300, states0=T.straight_line_states(p)
        )
    )(p, us0)
    start = float(T.trajectory_cost(p, T.simulate_commands(SOLVER_MODEL, PARAMS, p, us0), us0))
    assert float(sol.cost) < 0.5 * start
    assert float(sol.defect) < 50.0  # largest defect below 50 units (0.5 m, 0.5 rad/s, 5 % of hover...)
    assert sol.states.shape == (p.horizon + 1, 17)


def test_batched_solutions_equal_individual_ones():
    goals = np.array([[0.3, 0.0, 1.1], [-0.2, 0.2, 0.9], [0.0, -0.3, 1.0]])
    probs = [T.task("goto", SOLVER_MODEL, PARAMS, goal=tuple(g), duration=0.4) for g in goals]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[p for p, _ in probs])
    us = jnp.stack([u for _, u in probs])
    solve = lambda p, u: T.ilqr(SOLVER_MODEL, PARAMS, p, u, iterations=15)[0]
    together = jax.jit(jax.vmap(solve))(batch, us)
    # trajopt.solve compiles once for the three goals (same shapes) and gives ilqr's solution.
    compiled = T.solvers._solve_compiled._cache_size()
    for i, (p, u) in enumerate(probs):
        alone = T.solve(SOLVER_MODEL, PARAMS, p, u, "ilqr", 15, stage_terms=list(T.STAGE_TERMS))
        np.testing.assert_allclose(together.commands[i], alone.commands, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(together.cost[i], alone.cost, rtol=1e-9)
    assert T.solvers._solve_compiled._cache_size() - compiled == 1
    # ilqr_start, ilqr_continue in chunks and ilqr_result (as quadjax optimize runs them) give the same solution.
    chunked = ilqr_in_chunks(SOLVER_MODEL, PARAMS, *probs[2], 15, 5)
    np.testing.assert_allclose(chunked.commands, alone.commands, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(chunked.states, alone.states, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(chunked.cost_history, alone.cost_history, rtol=1e-9)
    assert float(chunked.cost) == pytest.approx(float(alone.cost), rel=1e-12) and bool(chunked.converged) == bool(
        alone.converged
    )
    with pytest.raises(
        ValueError, match=r"shooting: option optimizer = \{'lr': 0.1\} is neither an array nor hashable"
    ):
        T.solve(SOLVER_MODEL, PARAMS, *probs[0], "shooting", 5, optimizer={"lr": 0.1})
    with pytest.raises(ValueError, match=r"solver = 'newton', expected one of"):
        T.solve(SOLVER_MODEL, PARAMS, *probs[0], "newton")


def test_min_snap_rest_to_rest_is_the_known_polynomial_and_waypoint_path_is_smooth():
    # Two waypoints: the minimum-snap rest-to-rest profile is 35s^4 - 84s^5 + 70s^6 - 20s^7.
    poly = T.min_snap([(0, 0, 0), (1, 2, 3)], [0.0, 2.0])
    t = np.linspace(0, 2, 11)
    s = t / 2
    prof = 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7
    np.testing.assert_allclose(poly(t), prof[:, None] * np.array([1, 2, 3]), atol=1e-9)
    pts = np.array([(0, 0, 1), (1, 0, 1), (1, 1, 1.3), (0, 1, 1)])
    times = np.array([0.0, 1.0, 2.5, 3.5])
    poly = T.min_snap(pts, times)
    np.testing.assert_allclose(poly(times), pts, atol=1e-9)
    for d in (1, 2, 3, 4):  # continuous through the interior waypoints
        np.testing.assert_allclose(poly(times[1:-1] - 1e-9, d), poly(times[1:-1] + 1e-9, d), atol=1e-5)
    for d in (1, 2, 3):  # at rest at both ends
        np.testing.assert_allclose(poly(times[[0, -1]], d), 0.0, atol=1e-9)


def test_flatness_commands_fly_the_reference_open_loop():
    ref = lambda t, d: np.asarray(getattr(K.figure_eight(jnp.asarray(t), period=6.0), ("pos", "vel", "acc", "jerk")[d]))
    dt = 0.002
    times = dt * np.arange(500)
    model = MODEL.replace(drag=False)  # flatness neglects drag
    states, u = T.flat_states_and_commands(model, PARAMS, ref, times)
    x0 = T.vec_to_state(jnp.asarray(states[0]))
    traj = qj.rollout(model, PARAMS, x0, jnp.asarray(u), dt)
    err = np.linalg.norm(np.asarray(traj.pos)[:-1] - states[1:, :3], axis=-1)
    assert err.max() < 0.02  # 1 s open loop on feed-forward alone


def test_lqr_hover_is_stabilising():
    ctrl, info = K.lqr_hover(MODEL, PARAMS, 0.01)
    assert float(jnp.abs(info.closed_loop_eigenvalues).max()) < 1.0
    import scipy.linalg as scipy_linalg  # a declared test dependency: missing it is an install error, not a skip

    n = MODEL.num_rotors
    qm = np.diag([100.0] * 3 + [10.0] * 3 + [10.0, 10.0, 1.0] + [0.1] * 3 + [0.0] * n)
    rm = np.eye(n) / float(qj.hover_command(PARAMS)) ** 2
    ref = scipy_linalg.solve_discrete_are(np.asarray(info.a), np.asarray(info.b), qm, rm)
    np.testing.assert_allclose(info.p, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())
    s0 = qj.initial_state(MODEL, PARAMS, pos=(0.3, -0.2, 1.2), euler=(0.3, -0.2, 0.5))
    sp = control.setpoint(pos=(0.0, 0.0, 1.0), dtype=jnp.float64)
    states, _ = K.track(MODEL, PARAMS, ctrl, lambda t: sp, s0, 0.01, 400, substeps=5)
    assert float(jnp.linalg.norm(states.pos[-1] - sp.pos)) < 1e-3
    assert angle_deg(states.quat[-1]) < 0.1


def test_geometric_controller_tracks_a_figure_eight():
    r0 = K.figure_eight(0.0)
    s0 = qj.initial_state(MODEL, PARAMS, pos=r0.pos, vel=r0.vel)
    states, u = K.track(MODEL, PARAMS, K.geometric(MODEL), K.figure_eight, s0, 0.002, 4000, substeps=2)
    ref = K.figure_eight(0.002 * jnp.arange(1, 4001)).pos
    rmse = float(jnp.sqrt(jnp.mean(jnp.sum((states.pos - ref) ** 2, axis=-1))))
    assert rmse < 0.02
    assert float(u.min()) >= float(PARAMS.u_min) and float(u.max()) <= float(PARAMS.u_max)


def test_tvlqr_tracks_the_flip_under_parameter_mismatch(flip):
    p, _, sol = flip
    true = PARAMS.replace(mass=PARAMS.mass * 1.03)
    x0 = T.vec_to_state(p.x0)
    open_loop = T.simulate_commands(MODEL, true, p, sol.commands)
    gains = T.tracking_gains(MODEL, PARAMS, p, sol.states, sol.commands)
    states, _ = K.track(
        MODEL,
        true,
        K.tvlqr(p, sol.states, sol.commands, gains),
        lambda t: None,
        x0,
        float(p.dt),
        p.horizon,
        controller_params=PARAMS,
    )
    err_ol = float(jnp.linalg.norm(open_loop[-1, :3] - p.goal_pos))
    err_cl = float(jnp.linalg.norm(states.pos[-1] - p.goal_pos))
    assert err_cl < 0.5 * err_ol and angle_deg(states.quat[-1]) < 5.0


def test_closed_loop_batch_with_per_vehicle_params():
    """track() vmaps over vehicles with their own parameters; each equals its own single rollout."""
    ctrl, _ = K.lqr_hover(MODEL, PARAMS, 0.01)
    sp = control.setpoint(pos=(0.0, 0.0, 1.0), dtype=jnp.float64)
    fleet = qj.broadcast_params(PARAMS, 3).replace(mass=PARAMS.mass * jnp.array([0.95, 1.0, 1.05]))
    s0 = jax.vmap(lambda p: qj.initial_state(MODEL, p, pos=(0.2, 0.0, 1.0)))(fleet)
    run = lambda p, s: K.track(MODEL, p, ctrl, lambda t: sp, s, 0.01, 200, controller_params=PARAMS)[0]
    together = jax.jit(jax.vmap(run))(fleet, s0)
    for i in range(3):
        alone = run(jax.tree.map(lambda x: x[i], fleet), jax.tree.map(lambda x: x[i], s0))
        np.testing.assert_allclose(together.pos[i], alone.pos, rtol=1e-10, atol=1e-12)
    # LQR has no integral action: a heavier vehicle settles lower, a lighter one higher.
    z = np.asarray(together.pos[:, -1, 2])
    assert z[0] > z[1] > z[2] and abs(z[1] - 1.0) < 1e-3


def test_landing_touches_down_softly_and_ends_at_rest_with_the_motors_idle(tmp_path, capsys):
    """The land task (iLQR through the ground contact, float64): touchdown no faster than 0.5 m/s, then at
    rest on the ground (within 5 mm of the contact's rest height and 1 mm of its start sideways, below 2 cm/s),
    level throughout (< 2.5 deg), the last commands below 15 % of hover, and holding them keeps it there (< 1 cm).
    quadjax optimize --task land gives the library's cost (1e-9) and prints the touchdown. A model without a ground, or a ground too
    stiff for the step, is refused with a sentence."""
    import json

    from quadjax.cli import main
    from quadjax.model import Ground, rest_height

    model, params = qj.Model(ground=T.LAND_GROUND), qj.preset("crazyflie21", dtype=jnp.float64)
    prob, us = T.task("land", model, params)
    # iLQR's 100 iterations in the command line's chunks of 10 (test_batched_solutions_equal_individual_ones: the
    # same solution as one call): the command line below loads these programs from the tests' compilation cache.
    sol = ilqr_in_chunks(model, params, prob, us, 100, 10)
    xs = np.asarray(sol.states)
    td = T.touchdown(prob, sol)
    assert td is not None and td["sink_rate_m_s"] <= 0.5 + 1e-3 and td["over_limit_m_s"] <= 1e-3
    assert abs(xs[-1, 2] - rest_height(T.LAND_GROUND, float(params.gravity))) < 5e-3
    # Sideways on the way down: up to about 1 cm, so 1.5 cm; at rest within 1 mm of where it started. Through the
    # contact iLQR ends in one of several nearby local optima, and which one moves with the rounding of the
    # compiled program (jax 0.10.2, classic emitters: 0.7 mm on the way and 0.03 mm at rest, cost 3.021, on an
    # AVX2 CPU; 3.3 and 0.37 mm, cost 2.929, with AVX-512; 1.0 cm and 0.02 mm, cost 5.776, with the fusion emitters).
    assert np.linalg.norm(xs[-1, 3:6]) < 0.02 and np.abs(xs[:, :2]).max() < 0.015 and np.abs(xs[-1, :2]).max() < 1e-3
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (xs[:, 7] ** 2 + xs[:, 8] ** 2), -1, 1)))
    assert tilt.max() < 2.5
    held = T.hold_after(model, params, prob, sol)
    assert max(held["last_command_over_hover"]) < 0.15 and held["hold_drift_m"] < 0.01
    out = tmp_path / "land.json"
    assert main(["optimize", "--task", "land", "--iterations", "100", "--json", str(out), "--quiet"]) == 0
    assert "touchdown at" in capsys.readouterr().out
    assert json.loads(out.read_text())["cost"] == pytest.approx(float(sol.cost), rel=1e-9)
    with pytest.raises(ValueError, match="land: the model has no ground"):
        T.task("land", qj.Model(), params)
    with pytest.raises(ValueError, match=r"land: dt = 0.01 s is too long for this ground's contact \(30 Hz"):
        T.task("land", qj.Model(ground=Ground()), params)
