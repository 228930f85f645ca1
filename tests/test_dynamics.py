"""Physics against analytic solutions, conservation laws and second formulations (float64)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import dynamics, layouts
from quadjax import rotations as rot

F64 = jnp.float64


def cf21():
    return qj.preset("crazyflie21", dtype=F64)


@functools.lru_cache(maxsize=None)
def jitted_rollout(model, num_steps=None, trajectory=True):
    return jax.jit(functools.partial(qj.rollout, model, num_steps=num_steps, trajectory=trajectory))


@pytest.mark.parametrize("formulation", ["quaternion", "euler", "body"])
def test_hover_is_an_equilibrium(formulation):
    model = qj.Model(formulation=formulation)
    params = cf21()
    s0 = qj.initial_state(model, params, pos=(0.5, -1.0, 2.0), euler=(0.0, 0.0, 0.7))
    final = jitted_rollout(model, num_steps=1000, trajectory=False)(params, s0, s0.rotor, 0.002)
    # 2 s of hover: the residual is round-off only.
    np.testing.assert_allclose(final.pos, s0.pos, atol=1e-10)
    np.testing.assert_allclose(qj.world_velocity(final), 0.0, atol=1e-10)
    np.testing.assert_allclose(final.omega, 0.0, atol=1e-10)
    np.testing.assert_allclose(final.rotor, s0.rotor, rtol=1e-12)


def test_hover_command_balances_weight_with_affine_thrust():
    params = qj.make_params(
        mass=0.03,
        inertia=(1e-5, 1e-5, 2e-5),
        arm_length=0.04,
        thrust_coef=1.2e-10,
        moment_coef=1e-12,
        thrust_lin=2e-7,
        thrust_const=1e-3,
        dtype=F64,
    )
    u = qj.hover_command(params)
    f = params.thrust_const + params.thrust_lin * u + params.thrust_coef * u**2
    np.testing.assert_allclose(4 * f, params.mass * params.gravity, rtol=1e-12)


@pytest.mark.parametrize("integrator", ["rk4", "rk3", "midpoint"])
def test_free_fall_matches_analytic(integrator):
    # Rotors off, no drag: z(t) = z0 + v0 t - g t²/2 exactly for any method of order >= 2.
    model = qj.Model(integrator=integrator, drag=False, motor_lag=False)
    params = cf21()
    s0 = qj.initial_state(model, params, pos=(0, 0, 10.0), vel=(1.0, -0.5, 2.0), rotor=np.zeros(4))
    traj = jitted_rollout(model, num_steps=500)(params, s0, jnp.zeros(4), 0.002)
    t = 0.002 * np.arange(1, 501)
    np.testing.assert_allclose(traj.pos[:, 2], 10.0 + 2.0 * t - 0.5 * 9.81 * t**2, atol=1e-11)
    np.testing.assert_allclose(traj.pos[:, 0], t * 1.0, atol=1e-11)
    np.testing.assert_allclose(traj.vel[:, 2], 2.0 - 9.81 * t, atol=1e-11)


def test_free_fall_first_order_methods_match_their_recurrences():
    params = cf21()
    dt, n, g = 0.01, 100, 9.81
    k = np.arange(1, n + 1)
    for integrator, z_ref in [
        ("euler", -0.5 * g * dt**2 * k * (k - 1)),  # position uses the old velocity
        ("semi_implicit", -0.5 * g * dt**2 * k * (k + 1)),  # position uses the new velocity
    ]:
        model = qj.Model(integrator=integrator, drag=False, motor_lag=False)
        s0 = qj.initial_state(model, params, rotor=np.zeros(4))
        traj = jitted_rollout(model, num_steps=n)(params, s0, jnp.zeros(4), dt)
        np.testing.assert_allclose(traj.pos[:, 2], z_ref, atol=1e-12)


def test_linear_drag_terminal_velocity():
    # Falling with isotropic drag k: v(t) = -(m g / k)(1 - exp(-k t / m)).
    params = cf21().replace(drag=0.01 * jnp.eye(3, dtype=F64))
    model = qj.Model(motor_lag=False)
    s0 = qj.initial_state(model, params, rotor=np.zeros(4), euler=(0.4, -0.3, 1.0))
    traj = jitted_rollout(model, num_steps=1000)(params, s0, jnp.zeros(4), 0.002)
    t = 0.002 * np.arange(1, 1001)
    m, g, k = 0.027, 9.81, 0.01
    np.testing.assert_allclose(traj.vel[:, 2], -(m * g / k) * (1 - np.exp(-k * t / m)), atol=1e-10)


def _torque_free(formulation="quaternion", gyroscopic=False, rotor=(0.0, 0.0, 0.0, 0.0), rotor_inertia=0.0):
    params = qj.make_params(
        mass=0.03,
        inertia=(1.0e-5, 2.0e-5, 2.8e-5),
        arm_length=0.04,
        thrust_coef=1e-30,
        moment_coef=0.0,
        gravity=0.0,
        rotor_inertia=rotor_inertia,
        dtype=F64,
    )
    model = qj.Model(formulation=formulation, motor_lag=False, drag=False, gyroscopic=gyroscopic)
    s0 = qj.initial_state(model, params, omega=(0.02, 8.0, 0.03), rotor=rotor)
    return model, params, s0


def test_torque_free_rotation_conserves_energy_and_momentum_and_flips():
    model, params, s0 = _torque_free()
    traj = jitted_rollout(model, num_steps=10_000)(params, s0, s0.rotor, 1e-3)  # 10 s
    inertia = np.asarray(params.inertia)
    w = np.asarray(traj.omega)
    energy = 0.5 * (inertia * w**2).sum(-1)
    e0 = 0.5 * (inertia * np.asarray(s0.omega) ** 2).sum()
    l_body = inertia * w
    l0 = np.linalg.norm(inertia * np.asarray(s0.omega))
    assert np.max(np.abs(energy / e0 - 1)) < 1e-6
    assert np.max(np.abs(np.linalg.norm(l_body, axis=-1) / l0 - 1)) < 1e-6
    # The world-frame angular momentum vector is constant too (checks the attitude).
    l_world = np.asarray(rot.quat_rotate(traj.quat, l_body))
    assert np.max(np.linalg.norm(l_world - l_world[0], axis=-1)) / l0 < 1e-6
    # Intermediate-axis theorem: spin about the middle axis flips sign.
    assert w[:, 1].min() < -0.9 * 8.0 and w[:, 1].max() > 0.9 * 8.0


def test_gyroscopic_rotor_momentum_is_conserved_with_the_body():
    # Two counter-clockwise rotors spinning, two stopped: net rotor momentum h along body z.
    # Total angular momentum I ω + h ẑ_b is conserved in the world frame.
    rotor = np.array([20000.0, 0.0, 20000.0, 0.0])  # rpm, M1 and M3 are CCW
    model, params, s0 = _torque_free(gyroscopic=True, rotor=rotor, rotor_inertia=1e-8)
    traj = jitted_rollout(model, num_steps=4000)(params, s0, s0.rotor, 5e-4)
    h = 1e-8 * 2 * 20000.0 * 2 * np.pi / 60
    l_body = np.asarray(params.inertia) * np.asarray(traj.omega) + np.array([0, 0, h])
    l_world = np.asarray(rot.quat_rotate(traj.quat, l_body))
    l0 = np.asarray(params.inertia) * np.asarray(s0.omega) + np.array([0, 0, h])
    np.testing.assert_allclose(l_world, np.broadcast_to(l0, l_world.shape), atol=1e-6 * np.linalg.norm(l0))
    # And the effect is real: without the gyroscopic term the motion differs.
    model0 = model.replace(gyroscopic=False)
    traj0 = jitted_rollout(model0, num_steps=4000)(params, s0, s0.rotor, 5e-4)
    assert np.abs(np.asarray(traj0.omega) - np.asarray(traj.omega)).max() > 1.0


def test_gyroscopic_torques_in_pwm_equal_those_in_rpm_under_the_affine_motor_map():
    # rpm = a·pwm + b: in PWM, rotor_inertia is the angular momentum per count (I_r·a, N m s); b cancels over
    # the balanced spins. Checked on the gyroscopic part of the torque (with minus without), rotors accelerating.
    from quadjax.params import RPM_OFFSET, RPM_PER_PWM, pwm_params

    rpm_params = qj.preset("crazyflie21", dtype=F64).replace(rotor_inertia=jnp.asarray(4e-8))
    pwm = pwm_params(rpm_params)
    np.testing.assert_allclose(float(pwm.rotor_inertia), 4e-8 * RPM_PER_PWM * 2 * np.pi / 60, rtol=1e-12)
    rng = np.random.default_rng(0)
    p_cmd = rng.uniform(20000.0, 60000.0, (16, 4))
    p_rate = rng.normal(0.0, 2e5, (16, 4))  # PWM counts per s
    omega = rng.normal(0.0, 3.0, (16, 3))

    def gyro_part(params, rotor, rate):
        on, off = qj.Model(gyroscopic=True), qj.Model(gyroscopic=False)
        return np.asarray(
            dynamics.body_wrench(on, params, jnp.asarray(rotor), jnp.asarray(rate), jnp.asarray(omega))[1]
            - dynamics.body_wrench(off, params, jnp.asarray(rotor), jnp.asarray(rate), jnp.asarray(omega))[1]
        )

    in_rpm = gyro_part(rpm_params, RPM_PER_PWM * p_cmd + RPM_OFFSET, RPM_PER_PWM * p_rate)
    in_pwm = gyro_part(pwm, p_cmd, p_rate)
    assert np.abs(in_rpm).max() > 1e-6  # N m: the terms are not negligible here
    np.testing.assert_allclose(in_pwm, in_rpm, rtol=1e-10, atol=1e-18)
    # A layout whose spins do not cancel would leave the offset's momentum out: refused, with the reason.
    odd = qj.Model(gyroscopic=True, layout=layouts.custom([(1, 0), (0, 1), (-1, 0), (0, -1)], spin=(1, 1, 1, -1)))
    with pytest.raises(ValueError, match="needs a layout whose spins cancel"):
        dynamics.body_wrench(odd, pwm, jnp.asarray(p_cmd[0]), jnp.asarray(p_rate[0]), jnp.asarray(omega[0]))


def _maneuver_commands(params, n_steps, dt):
    t = dt * np.arange(n_steps)[:, None]
    hover = float(qj.hover_command(params))
    phase = np.array([0.0, 1.3, 2.1, 3.7])
    return jnp.asarray(
        hover * (1.0 + 0.01 * np.sin(2 * np.pi * 1.5 * t + phase) + 0.01 * np.array([1, -1, 1, -1]) * np.cos(3.0 * t))
    )


def test_formulations_agree():
    params = cf21()
    dt, n = 1e-3, 2000  # 2 s
    u = _maneuver_commands(params, n, dt)
    out = {}
    for formulation in ("quaternion", "euler", "body"):
        model = qj.Model(formulation=formulation)
        s0 = qj.initial_state(
            model, params, pos=(0, 0, 1.0), vel=(0.3, -0.2, 0.1), euler=(0.2, -0.3, 0.5), omega=(0.5, -0.4, 0.3)
        )
        traj = jitted_rollout(model)(params, s0, u, dt)
        out[formulation] = jax.tree.map(np.asarray, qj.to_quaternion_state(traj))
    ref = out["quaternion"]
    tilt = np.degrees(np.abs(rot.quat_to_euler(ref.quat)[:, 1])).max()
    assert tilt < 60.0, "the manoeuvre must stay away from gimbal lock"
    assert np.abs(ref.pos - ref.pos[0]).max() > 0.2, "the manoeuvre must move"
    for name in ("euler", "body"):
        other = out[name]
        np.testing.assert_allclose(other.pos, ref.pos, atol=1e-8, err_msg=name)
        np.testing.assert_allclose(other.vel, ref.vel, atol=1e-8, err_msg=name)
        np.testing.assert_allclose(other.omega, ref.omega, atol=1e-8, err_msg=name)
        # Quaternions agree up to sign.
        dots = np.abs(np.sum(np.asarray(other.quat) * np.asarray(ref.quat), -1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("integrator,order", [("rk4", 4), ("rk3", 3), ("midpoint", 2), ("euler", 1)])
def test_measured_order_of_convergence(integrator, order):
    # Constant (asymmetric) commands through motor lag and drag: a smooth ODE,
    # so the global error at T scales as dt**order.
    params = cf21()
    hover = float(qj.hover_command(params))
    cmd = jnp.asarray(hover * np.array([1.03, 0.98, 1.02, 0.99]))
    T = 0.4

    def final(integ, dt):
        model = qj.Model(integrator=integ)
        s0 = qj.initial_state(model, params, vel=(0.5, 0.2, 0.0), omega=(1.0, -2.0, 0.5), rotor=np.full(4, 0.9 * hover))
        s = jitted_rollout(model, num_steps=int(round(T / dt)), trajectory=False)(params, s0, cmd, dt)
        return np.concatenate([s.pos, s.vel, s.quat, s.omega])

    ref = final("rk4", T / 3200)
    dts = [T / 25, T / 50, T / 100] if order >= 3 else [T / 100, T / 200, T / 400]
    errs = [np.linalg.norm(final(integrator, dt) - ref) for dt in dts]
    rates = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
    np.testing.assert_allclose(rates, order, atol=0.2)


def test_motor_lag_is_exact_and_stable_for_stiff_time_constants():
    # tau = 5 ms stepped at 100 Hz: exact exponential, no overshoot, no oscillation.
    params = cf21().replace(tau_up=jnp.asarray(0.005, F64), tau_down=jnp.asarray(0.02, F64))
    model = qj.Model()
    s0 = qj.initial_state(model, params, rotor=np.full(4, 10000.0))
    up = jitted_rollout(model, num_steps=5)(params, s0, jnp.full(4, 20000.0), 0.01)
    t = 0.01 * np.arange(1, 6)
    np.testing.assert_allclose(up.rotor[:, 0], 20000.0 - 10000.0 * np.exp(-t / 0.005), rtol=1e-12)
    down = jitted_rollout(model, num_steps=5)(params, s0, jnp.full(4, 5000.0), 0.01)
    np.testing.assert_allclose(down.rotor[:, 0], 5000.0 + 5000.0 * np.exp(-t / 0.02), rtol=1e-12)
    assert np.all(np.diff(up.rotor[:, 0]) > 0) and np.all(up.rotor[:, 0] <= 20000.0)


def test_without_motor_lag_rotors_follow_the_command():
    model = qj.Model(motor_lag=False)
    params = cf21()
    s0 = qj.initial_state(model, params)
    s1 = qj.step(model, params, s0, jnp.full(4, 12345.0), 0.01)
    np.testing.assert_allclose(s1.rotor, 12345.0)


# Expected sign of (roll, pitch, yaw) angular acceleration when one rotor speeds up,
# from the documented layouts (quadjax/layouts.py).
SIGNS = {
    "x": [(-1, -1, -1), (-1, +1, +1), (+1, +1, -1), (+1, -1, +1)],
    "plus": [(+1, 0, +1), (0, +1, -1), (-1, 0, +1), (0, -1, -1)],
}


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_each_rotor_has_the_documented_effect(layout):
    model = qj.Model(layout=layout, motor_lag=False)
    params = cf21()
    s0 = qj.initial_state(model, params)
    for i, expected in enumerate(SIGNS[layout]):
        u = np.array(s0.rotor)
        u[i] *= 1.05
        # Angular acceleration at rest (no gyroscopic coupling yet) ...
        alpha = qj.dynamics.rates(model, params, s0, jnp.asarray(u), jnp.zeros(4))["omega"]
        got = tuple(int(np.sign(w)) if abs(w) > 1e-9 else 0 for w in np.asarray(alpha))
        assert got == expected, f"{layout} M{i + 1}: got {got}, documented {expected}"
        # ... and the body rates after a step through the full simulator agree in sign.
        s1 = qj.step(model, params, s0, jnp.asarray(u), 1e-3)
        for axis, sign in enumerate(expected):
            if sign:
                assert np.sign(s1.omega[axis]) == sign
        assert s1.vel[2] > 0  # more thrust: climbs


def test_x_wrench_equals_seed_matrix_form():
    # Seed 001 eq. 3.21, matrix form, with L cos(pi/4) lever arms.
    params = cf21()
    model = qj.Model()
    u = jnp.asarray([15000.0, 16000.0, 17000.0, 18000.0], F64)
    thrust, torque = qj.dynamics.body_wrench(model, params, u, jnp.zeros(4), jnp.zeros(3))
    cf, cm, lc = float(params.thrust_coef), float(params.moment_coef), 0.046 * np.cos(np.pi / 4)
    mat = np.array(
        [
            [cf, cf, cf, cf],
            [-cf * lc, -cf * lc, cf * lc, cf * lc],
            [-cf * lc, cf * lc, cf * lc, -cf * lc],
            [-cm, cm, -cm, cm],
        ]
    )
    np.testing.assert_allclose(np.concatenate([[thrust], torque]), mat @ np.asarray(u) ** 2, rtol=1e-12)


def test_plus_wrench_equals_seed_000():
    params = cf21()
    model = qj.Model(layout="plus")
    w2 = np.array([1.5e8, 2.0e8, 2.5e8, 3.0e8])
    thrust, torque = qj.dynamics.body_wrench(model, params, jnp.sqrt(w2), jnp.zeros(4), jnp.zeros(3))
    k, b, L = float(params.thrust_coef), float(params.moment_coef), 0.046
    np.testing.assert_allclose(thrust, k * w2.sum(), rtol=1e-12)
    np.testing.assert_allclose(
        torque, [L * k * (w2[0] - w2[2]), L * k * (w2[1] - w2[3]), b * (w2[0] - w2[1] + w2[2] - w2[3])], rtol=1e-12
    )


def test_hexacopter_hovers_and_rolls_the_right_way():
    model = qj.Model(layout="hexa")
    params = cf21()
    s0 = qj.initial_state(model, params)
    assert s0.rotor.shape == (6,)
    final = jitted_rollout(model, num_steps=500, trajectory=False)(params, s0, s0.rotor, 0.002)
    np.testing.assert_allclose(final.pos, 0.0, atol=1e-10)
    u = np.array(s0.rotor)
    left = np.asarray(model.layout.xy)[:, 1] > 0
    u[left] *= 1.02  # more thrust on the left: positive roll
    s1 = qj.step(model, params, s0, jnp.asarray(u), 1e-3)
    assert s1.omega[0] > 0 and abs(s1.omega[1]) < 1e-9 * abs(s1.omega[0]) + 1e-12


def test_float32_by_default():
    model = qj.Model()
    params = qj.preset("crazyflie21", dtype=jnp.float32)
    s0 = qj.initial_state(model, params)
    final = jax.jit(functools.partial(qj.rollout, model, num_steps=500, trajectory=False))(params, s0, s0.rotor, 0.002)
    assert final.pos.dtype == jnp.float32 and final.rotor.dtype == jnp.float32
    np.testing.assert_allclose(final.pos, 0.0, atol=1e-5)


def test_external_force_and_torque():
    model = qj.Model(motor_lag=False, drag=False)
    params = cf21()
    s0 = qj.initial_state(model, params, euler=(0.0, 0.0, np.pi / 2))
    s1 = qj.step(
        model,
        params,
        s0,
        s0.rotor,
        0.01,
        ext_force=jnp.asarray([0.027, 0.0, 0.0]),
        ext_torque=jnp.asarray([0.0, 0.0, 2.173e-5 * 0 + 1e-6]),
    )
    np.testing.assert_allclose(s1.vel, [0.01, 0.0, 0.0], atol=1e-12)  # a = F/m = 1 m/s² along world x
    np.testing.assert_allclose(s1.omega[2], 1e-6 / float(params.inertia[2]) * 0.01, rtol=1e-9)


@pytest.mark.parametrize("formulation", ["quaternion", "euler", "body"])
def test_hot_path_rates_equal_newton_euler_from_the_public_wrench(formulation):
    # The integrator uses pre-scaled coefficients; recompute the same derivatives from
    # body_wrench (N, N m) and textbook Newton-Euler to check the scaling.
    model = qj.Model(formulation=formulation, gyroscopic=True)
    params = cf21().replace(
        thrust_lin=jnp.asarray(1e-7, F64),
        thrust_const=jnp.asarray(2e-3, F64),
        rotor_inertia=jnp.asarray(4e-8, F64),
        drag=jnp.asarray(np.diag([0.01, 0.02, 0.03]) + 0.002, F64),
    )
    s = qj.initial_state(model, params, vel=(0.5, -0.3, 0.2), euler=(0.3, -0.2, 1.0), omega=(1.0, -2.0, 0.7))
    rotor = jnp.asarray([15000.0, 16000.0, 17000.0, 18000.0], F64)
    rate = jnp.asarray([1e4, -2e4, 3e4, -1e4], F64)
    got = qj.dynamics.rates(model, params, s, rotor, rate)
    thrust, torque = qj.dynamics.body_wrench(model, params, rotor, rate, s.omega)
    omega_dot = qj.dynamics.euler_equations(params, s.omega, torque)
    np.testing.assert_allclose(got["omega"], omega_dot, rtol=1e-12)
    q = np.asarray(qj.attitude_quat(s))
    r = np.asarray(rot.quat_to_rotmat(q))
    v_w = np.asarray(qj.world_velocity(s))
    f_b = np.array([0, 0, float(thrust)]) - np.asarray(params.drag) @ (r.T @ v_w)
    a_w = r @ f_b / float(params.mass) - np.array([0, 0, 9.81])
    if formulation == "body":
        a_b = r.T @ a_w - np.cross(np.asarray(s.omega), np.asarray(s.vel_b))  # v̇_b = Rᵀ a_w − ω × v_b
        np.testing.assert_allclose(got["vel_b"], a_b, rtol=1e-10, atol=1e-12)
    else:
        np.testing.assert_allclose(got["vel"], a_w, rtol=1e-10, atol=1e-12)


def test_diagonal_drag_option_equals_full_matrix_for_diagonal_drag():
    params = cf21()  # diagonal drag matrix
    u = _maneuver_commands(params, 300, 1e-3)
    out = []
    for drag in (True, "diagonal"):
        model = qj.Model(drag=drag)
        s0 = qj.initial_state(model, params, vel=(1.0, -0.5, 0.3), euler=(0.2, -0.3, 0.5))
        out.append(jitted_rollout(model)(params, s0, u, 1e-3))
    for a, b in zip(jax.tree.leaves(out[0]), jax.tree.leaves(out[1])):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="Model.drag = 'quadratic'"):
        qj.Model(drag="quadratic")


@pytest.mark.parametrize("formulation", ["quaternion", "euler", "body"])
def test_aerodynamic_moments_against_newton_euler(formulation):
    """Model(aero_moments=True): ω̇ = I⁻¹(τ_rotors + M v_b − D ω − ω × Iω), recomputed with numpy."""
    model = qj.Model(formulation=formulation, aero_moments=True)
    vm = np.array([[0.0, 4.6e-4, 0.0], [-6.3e-4, 0.0, 0.0], [1e-5, 2e-5, 0.0]])
    damp = np.array([2e-5, 3e-5, 1e-5])
    params = cf21().replace(velocity_moment=jnp.asarray(vm, F64), rate_damping=jnp.asarray(damp, F64))
    s = qj.initial_state(model, params, vel=(0.5, -0.3, 0.2), euler=(0.3, -0.2, 1.0), omega=(1.0, -2.0, 0.7))
    rotor = jnp.asarray([15000.0, 16000.0, 17000.0, 18000.0], F64)
    got = qj.dynamics.rates(model, params, s, rotor, jnp.zeros(4, F64))
    _, torque = qj.dynamics.body_wrench(model, params, rotor, jnp.zeros(4, F64), s.omega)
    r = np.asarray(rot.quat_to_rotmat(np.asarray(qj.attitude_quat(s))))
    v_b = r.T @ np.asarray(qj.world_velocity(s))
    aero = vm @ v_b - damp * np.asarray(s.omega)
    want = qj.dynamics.euler_equations(params, s.omega, torque + aero)
    np.testing.assert_allclose(got["omega"], want, rtol=1e-12)
    # Off (the default), the same parameters are a contradiction, not silently ignored.
    with pytest.raises(ValueError, match=r"params.rate_damping is non-zero .* use Model\(aero_moments=True\)"):
        qj.step(qj.Model(formulation=formulation), params, s, rotor, 0.001)


def test_rate_damping_decays_a_single_axis_spin_exponentially():
    """Hover thrust, spin about x only (no gyroscopic coupling): p(t) = p0 exp(−d t / Ixx), RK4 float64."""
    model = qj.Model(aero_moments=True, drag=False)
    d = 3e-5
    params = cf21().replace(rate_damping=jnp.asarray([d, 0.0, 0.0], F64))
    s0 = qj.initial_state(model, params, omega=(2.0, 0.0, 0.0))
    traj = jitted_rollout(model, num_steps=500)(params, s0, s0.rotor, 0.001)
    t = 0.001 * np.arange(1, 501)
    np.testing.assert_allclose(traj.omega[:, 0], 2.0 * np.exp(-d * t / float(params.inertia[0])), rtol=1e-9)
    np.testing.assert_allclose(traj.omega[:, 1:], 0.0, atol=1e-12)


def test_centre_of_mass_offset_moves_the_thrust_torque():
    """Model(com_offset=True): τ = Σ (r_i − c) × T_i ẑ + yaw moments, from the rotor positions with numpy."""
    model = qj.Model(com_offset=True)
    c = np.array([1.5e-3, -2.5e-3])
    params = cf21().replace(com_offset=jnp.asarray(c, F64))
    rotor = jnp.asarray([15000.0, 16000.0, 17000.0, 18000.0], F64)
    thrust, torque = qj.dynamics.body_wrench(model, params, rotor, jnp.zeros(4, F64), jnp.zeros(3, F64))
    _, plain = qj.dynamics.body_wrench(qj.Model(), params, rotor, jnp.zeros(4, F64), jnp.zeros(3, F64))
    t_i = float(params.thrust_coef) * np.asarray(rotor) ** 2
    pos = float(params.arm_length) * np.asarray(model.layout.xy)  # (n, 2) rotor positions from the rotors' centre
    want_xy = np.array([np.sum((pos[:, 1] - c[1]) * t_i), -np.sum((pos[:, 0] - c[0]) * t_i)])
    np.testing.assert_allclose(np.asarray(torque)[:2], want_xy, rtol=1e-12)
    assert float(torque[2]) == pytest.approx(float(plain[2]), rel=1e-12)  # yaw unchanged
    assert float(thrust) == pytest.approx(t_i.sum(), rel=1e-12)
    # A heavy side goes down: CoM towards -y (right of a forward-facing vehicle) makes a positive roll torque.
    assert float(torque[0] - plain[0]) == pytest.approx(2.5e-3 * t_i.sum(), rel=1e-12)
    with pytest.raises(ValueError, match=r"params.com_offset = .* m is non-zero but Model\(com_offset=False\)"):
        qj.step(qj.Model(), params, qj.initial_state(model, params), rotor, 0.001)


def test_every_integrator_has_one_interface():
    """Semi-implicit Euler and the tableaus behind the same ``step(VectorField, y, dt)``, on a harmonic
    oscillator x'' = -x (float64): semi-implicit Euler against its closed form (the map
    v1 = v0 - dt x0, x1 = x0 + dt v1, 1e-15), RK4 against the exact solution (1e-9 over 1 s at dt = 0.01)."""
    from quadjax._pytree import pytree_dataclass
    from quadjax.integrators import SEMI_IMPLICIT_EULER, VectorField, get_integrator

    @pytree_dataclass
    class Osc:
        x: jax.Array
        v: jax.Array

    system = VectorField(
        field=lambda c, y: Osc(x=y.v, v=-y.x),
        rates=lambda c, y: {"v": -y.x},
        kinematics=lambda y: {"x": y.v},
    )
    dt, y0 = 0.01, Osc(x=jnp.asarray(1.0, jnp.float64), v=jnp.asarray(0.0, jnp.float64))
    assert get_integrator("semi_implicit") is SEMI_IMPLICIT_EULER
    assert {get_integrator(n).num_stages for n in ("euler", "semi_implicit")} == {1}
    assert get_integrator("rk4").num_stages == 4
    y, x, v = y0, 1.0, 0.0
    for _ in range(100):
        y = SEMI_IMPLICIT_EULER.step(system, y, dt)
        v = v - dt * x
        x = x + dt * v
    np.testing.assert_allclose([float(y.x), float(y.v)], [x, v], rtol=0, atol=1e-15)
    y = y0
    for _ in range(100):
        y = get_integrator("rk4").step(system, y, dt)
    np.testing.assert_allclose([float(y.x), float(y.v)], [np.cos(1.0), -np.sin(1.0)], atol=1e-9)
