"""Batching, gradients, the controller, and structural input checks."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import random_fleet
from jax.test_util import check_grads

import quadjax as qj

F64 = jnp.float64


def cf21():
    return qj.preset("crazyflie21", dtype=F64)


@pytest.mark.parametrize("formulation", ["quaternion", "body"])
def test_vmap_equals_python_loop(formulation):
    model = qj.Model(formulation=formulation)
    params, states, commands = random_fleet(model, 5)
    batched = qj.simulate(model, params, states, commands, 0.005)
    one = jax.jit(functools.partial(qj.rollout, model))
    for i in range(5):
        p_i = jax.tree.map(lambda x: x[i], params)
        s_i = jax.tree.map(lambda x: x[i], states)
        ref = one(p_i, s_i, commands[i], 0.005)
        for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(jax.tree.map(lambda x: x[i], batched))):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


def test_shared_params_and_held_commands():
    model = qj.Model()
    params, states, commands = random_fleet(model, 3)
    shared = cf21()
    final = qj.simulate(model, shared, states, commands[:, 0], 0.005, num_steps=30, trajectory=False)
    held = jnp.broadcast_to(commands[:, :1], commands.shape)
    traj = qj.simulate(model, shared, states, held, 0.005)
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(jax.tree.map(lambda x: x[:, -1], traj))):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


# --- gradients against finite differences (float64) -------------------------

MODEL = qj.Model()
DT, T = 0.01, 25


@jax.jit
def _loss(params, s0, commands):
    traj = qj.rollout(MODEL, params, s0, commands, DT)
    target = jnp.asarray([0.1, -0.05, 0.02])
    return (
        jnp.sum((traj.pos - target[None]) ** 2) + 0.1 * jnp.sum(traj.omega**2) + 1e-2 * jnp.sum(traj.quat[:, 1:] ** 2)
    )


def _setup():
    params = cf21()
    s0 = qj.initial_state(MODEL, params, vel=(0.2, 0.0, -0.1), euler=(0.1, -0.05, 0.3), omega=(0.3, 0.2, -0.1))
    hover = float(qj.hover_command(params))
    rng = np.random.default_rng(3)
    commands = jnp.asarray(hover * (1 + 0.03 * rng.normal(size=(T, 4))))
    return params, s0, commands


def test_gradients_wrt_physical_parameters_match_finite_differences():
    params, s0, commands = _setup()
    # Differentiate in relative terms so each parameter is O(1).
    names = ("mass", "thrust_coef", "moment_coef", "inertia", "tau_up", "tau_down", "drag", "arm_length")
    base = {k: getattr(params, k) for k in names}

    @jax.jit
    def f(scales):
        p = params.replace(**{k: base[k] * scales[k] for k in names})
        return _loss(p, s0, commands)

    ones = {k: jnp.ones_like(v) for k, v in base.items()}
    check_grads(f, (ones,), order=1, modes=("rev", "fwd"), eps=1e-6, atol=1e-6, rtol=1e-5)
    # Not trivially zero: every parameter matters here.
    g = jax.grad(f)(ones)
    for k in ("mass", "thrust_coef", "moment_coef", "inertia", "tau_up", "drag", "arm_length"):
        assert float(jnp.abs(g[k]).max()) > 1e-8, k


def test_gradients_wrt_commands_and_initial_state_match_finite_differences():
    params, s0, commands = _setup()
    scale = float(qj.hover_command(params))
    check_grads(
        lambda c: _loss(params, s0, c * scale),
        (commands / scale,),
        order=1,
        modes=("rev", "fwd"),
        eps=1e-6,
        atol=1e-6,
        rtol=1e-5,
    )
    check_grads(lambda s: _loss(params, s, commands), (s0,), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_checkpointed_rollout_has_the_same_gradient():
    params, s0, commands = _setup()

    def loss(c, checkpoint):
        traj = qj.rollout(MODEL, params, s0, c, DT, checkpoint=checkpoint)
        return jnp.sum(traj.pos**2)

    g1 = jax.grad(loss)(commands, False)
    g2 = jax.grad(loss)(commands, True)
    np.testing.assert_allclose(g2, g1, rtol=1e-10, atol=1e-30)


# --- controller ---------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _closed_loop(model, steps):
    ctrl = qj.cascaded_pid(model)
    return jax.jit(lambda p, s, sp: qj.rollout_controlled(model, p, s, ctrl, sp, 0.002, steps))


@pytest.mark.parametrize(
    "formulation,layout", [("quaternion", "x"), ("euler", "x"), ("quaternion", "plus"), ("body", "hexa")]
)
def test_controller_returns_perturbed_vehicle_to_setpoint(formulation, layout):
    model = qj.Model(formulation=formulation, layout=layout)
    params = cf21()
    s0 = qj.initial_state(
        model,
        params,
        pos=(0.4, -0.3, 0.8),
        vel=(0.5, 0.2, -0.3),
        euler=(np.radians(25), np.radians(-20), 1.0),
        omega=(1.0, -1.0, 0.5),
    )
    sp = qj.setpoint(pos=(0.0, 0.0, 1.0), yaw=0.3, dtype=F64)
    states, commands, _ = _closed_loop(model, 2500)(params, s0, sp)  # 5 s
    pos = np.asarray(states.pos)
    assert np.linalg.norm(pos[-1] - [0, 0, 1.0]) < 0.02
    assert np.abs(np.asarray(qj.world_velocity(jax.tree.map(lambda x: x[-1], states)))).max() < 0.02
    yaw = np.asarray(qj.rotations.quat_to_euler(qj.attitude_quat(jax.tree.map(lambda x: x[-1], states))))[2]
    assert abs(yaw - 0.3) < np.radians(2)
    c = np.asarray(commands)
    assert c.min() >= float(params.u_min) and c.max() <= float(params.u_max)


def test_controller_handles_parameter_mismatch():
    # The controller believes the preset; the plant is 15 % heavier with weaker rotors.
    model = qj.Model()
    nominal = cf21()
    plant = nominal.replace(mass=nominal.mass * 1.15, thrust_coef=nominal.thrust_coef * 0.92)
    s0 = qj.initial_state(model, nominal, pos=(0.3, 0.3, 0.5))
    ctrl = qj.cascaded_pid(model)
    sp = qj.setpoint(pos=(0.0, 0.0, 1.0), dtype=F64)
    states, _, _ = jax.jit(
        lambda: qj.rollout_controlled(model, plant, s0, ctrl, sp, 0.002, 4000, controller_params=nominal)
    )()
    assert np.linalg.norm(np.asarray(states.pos[-1]) - [0, 0, 1.0]) < 0.02  # the integrators absorb the mismatch


def test_mixer_inverts_the_wrench():
    model = qj.Model()
    params = cf21()
    thrust, torque = jnp.asarray(0.3, F64), jnp.asarray([1e-4, -2e-4, 5e-5], F64)
    u = qj.control.mix(model, params, thrust, torque)
    t2, tau2 = qj.dynamics.body_wrench(model, params, u, jnp.zeros(4), jnp.zeros(3))
    np.testing.assert_allclose(t2, thrust, rtol=1e-10)
    np.testing.assert_allclose(tau2, torque, rtol=1e-8)


# --- structural input checks ------------------------------------------------------


def test_wrong_state_type_is_reported():
    params = cf21()
    s = qj.initial_state(qj.Model(), params)
    with pytest.raises(TypeError, match=r"Model.formulation = 'euler' expects EulerState"):
        qj.step(qj.Model(formulation="euler"), params, s, s.rotor, 0.01)


def test_wrong_command_shape_is_reported():
    model, params = qj.Model(), cf21()
    s = qj.initial_state(model, params)
    with pytest.raises(ValueError, match=r"command has shape \(3,\), expected \(4,\)"):
        qj.step(model, params, s, jnp.ones(3), 0.01)
    with pytest.raises(ValueError, match=r"commands has shape \(10, 3\), expected \(T, 4\)"):
        qj.rollout(model, params, s, jnp.ones((10, 3)), 0.01)


def test_wrong_state_shapes_are_reported():
    model, params = qj.Model(), cf21()
    s = qj.initial_state(model, params)
    with pytest.raises(ValueError, match=r"state.pos has shape \(2, 3\), expected \(3,\)"):
        qj.step(model, params, s.replace(pos=jnp.zeros((2, 3))), s.rotor, 0.01)
    with pytest.raises(ValueError, match=r"state.quat has shape \(3,\), expected \(4,\)"):
        qj.rollout(model, params, s.replace(quat=jnp.zeros(3)), s.rotor, 0.01, num_steps=3)


def test_batched_params_into_single_vehicle_step_is_reported():
    model, params = qj.Model(), cf21()
    s = qj.initial_state(model, params)
    with pytest.raises(ValueError, match=r"params.mass has shape \(2,\), expected \(\)"):
        qj.step(model, qj.broadcast_params(params, 2), s, s.rotor, 0.01)


def test_gimbal_lock_is_reported_not_silent():
    model = qj.Model(formulation="euler")
    params = cf21()
    s0 = qj.initial_state(model, params, euler=(0.0, np.radians(89.8), 0.0))
    with pytest.raises(Exception, match="gimbal lock"):
        jax.block_until_ready(jax.jit(functools.partial(qj.step, model))(params, s0, s0.rotor, 0.001))
    # Far from it, the same jitted step is fine.
    s_ok = qj.initial_state(model, params, euler=(0.0, np.radians(60.0), 0.0))
    out = jax.jit(functools.partial(qj.step, model))(params, s_ok, s_ok.rotor, 0.001)
    assert np.all(np.isfinite(np.asarray(out.euler)))


def test_bad_model_options_are_reported():
    with pytest.raises(ValueError, match="Model.formulation = 'matrix'"):
        qj.Model(formulation="matrix")
    with pytest.raises(ValueError, match="integrator = 'rk45'"):
        qj.Model(integrator="rk45")
    with pytest.raises(ValueError, match="layout = 'tri'"):
        qj.Model(layout="tri")
    with pytest.raises(ValueError, match="spin\\[1\\] = 0"):
        qj.layouts.custom([(1, 0), (-1, 0)], [1, 0])


def test_gyroscopic_in_pwm_needs_balanced_spins():
    # In PWM, rotor_inertia is the angular momentum per count (tests/test_dynamics.py checks it against rpm);
    # the affine law's offset cancels only over balanced spins, so an unbalanced layout is refused.
    params = qj.make_params(
        mass=0.03,
        inertia=(1e-5, 1e-5, 2e-5),
        arm_length=0.04,
        thrust_coef=3e-11,
        moment_coef=2e-13,
        rotor_inertia=1e-9,
        command_unit="pwm",
        dtype=F64,
    )
    model = qj.Model(gyroscopic=True)
    s = qj.initial_state(model, params, omega=(1.0, 0.0, 0.0))
    s1 = qj.step(model, params, s, s.rotor + 1000.0, 0.01)
    assert np.all(np.isfinite(np.asarray(s1.omega)))
    odd = model.replace(layout=qj.layouts.custom([(1, 0), (0, 1), (-1, 0), (0, -1)], spin=(1, 1, 1, -1)))
    with pytest.raises(ValueError, match="command_unit = 'pwm' needs a layout whose spins cancel"):
        qj.step(odd, params, qj.initial_state(odd, params), s.rotor, 0.01)


def test_initial_state_checks():
    model, params = qj.Model(), cf21()
    with pytest.raises(ValueError, match=r"pos has shape \(2,\), expected \(3,\)"):
        qj.initial_state(model, params, pos=(0, 0))
    with pytest.raises(ValueError, match="norm"):
        qj.initial_state(model, params, quat=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="NaN"):
        qj.initial_state(model, params, vel=(0.0, float("nan"), 0.0))


# ---------------------------------------------------------------------------
# Exact zeros in the parameters: Model.thrust = "quadratic", drag = "diagonal"
# ---------------------------------------------------------------------------


def _off_diagonal_drag(params):
    return params.replace(drag=params.drag.at[..., 0, 1].set(1e-4))


def test_specialize_picks_the_paths_the_parameters_allow():
    params = cf21()
    special = qj.specialize(qj.Model(), params)
    assert (special.thrust, special.drag) == ("quadratic", "diagonal")
    assert qj.specialize(qj.Model(drag=False), params).drag is False
    assert qj.specialize(qj.Model(), params.replace(thrust_lin=jnp.asarray(1e-6, F64))).thrust == "polynomial"
    assert qj.specialize(qj.Model(), _off_diagonal_drag(params)).drag is True
    # one vehicle of a batch with a thrust offset keeps the whole batch on the general path
    batch = qj.broadcast_params(params, 3)
    batch = batch.replace(thrust_const=batch.thrust_const.at[1].set(0.01))
    assert qj.specialize(qj.Model(), batch) == qj.Model(drag="diagonal")


def test_specialized_models_that_contradict_the_parameters_are_reported():
    params = cf21()
    offset = params.replace(thrust_const=jnp.asarray(0.02, F64))
    with pytest.raises(ValueError, match=r"Model.thrust = 'cubic'"):
        qj.Model(thrust="cubic")
    with pytest.raises(ValueError, match=r"params.thrust_const is non-zero \(up to 0.02\)"):
        qj.specialize(qj.Model(thrust="quadratic"), offset)
    with pytest.raises(ValueError, match=r"off-diagonal entries up to 0.0001"):
        qj.specialize(qj.Model(drag="diagonal"), _off_diagonal_drag(params))
    # simulate (at the top level) and eager step / rollout check the same
    model = qj.Model(thrust="quadratic")
    s = qj.initial_state(model, params)
    with pytest.raises(ValueError, match="params.thrust_const is non-zero"):
        qj.simulate(model, offset, jax.tree.map(lambda x: x[None], s), s.rotor[None], 0.01, num_steps=2)
    with pytest.raises(ValueError, match="params.thrust_const is non-zero"):
        qj.step(model, offset, s, s.rotor, 0.01)
    with pytest.raises(ValueError, match="off-diagonal"):
        qj.rollout(qj.Model(drag="diagonal"), _off_diagonal_drag(params), s, s.rotor, 0.01, num_steps=2)
    with pytest.raises(TypeError, match="concrete parameters"):
        jax.jit(lambda p: p.mass if qj.specialize(qj.Model(), p) else None)(params)


@pytest.mark.parametrize("formulation", ["quaternion", "euler", "body"])
@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_specialized_paths_equal_the_general_path(formulation, integrator):
    """Quadratic thrust and diagonal drag (for quaternions in its two-axis world form) are the same function
    as the general path, off the unit sphere too (RK4's stages): float64, 1e-12."""
    model = qj.Model(formulation=formulation, integrator=integrator)
    params, states, commands = random_fleet(model, 4)
    params = params.replace(drag=params.drag * jnp.diag(jnp.asarray([1.0, 1.7, 2.5]))[None])  # anisotropic
    rng = np.random.default_rng(1)
    vel = "vel_b" if formulation == "body" else "vel"
    states = states.replace(**{vel: jnp.asarray(2.0 * rng.normal(size=(4, 3)))})
    special = qj.specialize(model, params)
    assert (special.thrust, special.drag) == ("quadratic", "diagonal")
    run = lambda m: jax.jit(jax.vmap(functools.partial(qj.rollout, m), in_axes=(0, 0, 0, None)))(
        params, states, commands, 0.005
    )
    general, fast = run(model), run(special)
    drag_effect = np.abs(
        np.asarray(getattr(general, vel)) - np.asarray(getattr(run(model.replace(drag=False)), vel))
    ).max()
    assert drag_effect > 0.05  # the drag term matters in this comparison
    for a, b in zip(jax.tree.leaves(general), jax.tree.leaves(fast)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    # and simulate, which picks the special paths by itself, returns the same
    for a, b in zip(jax.tree.leaves(general), jax.tree.leaves(qj.simulate(model, params, states, commands, 0.005))):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "formulation, integrator", [("quaternion", "rk4"), ("euler", "rk4"), ("body", "midpoint"), ("quaternion", "heun")]
)
def test_stages_in_a_loop_equal_the_unrolled_step(formulation, integrator):
    """``rollout(loop_stages=True)`` (the stages in a ``lax.scan``, as system identification compiles them) is
    the unrolled step's arithmetic: a fleet with unequal motor lags (the rotors move within each step), drag and
    a body torque, its states and their forward-mode derivative with respect to the inertia, float64, 1e-13
    relative to each signal's largest value; a tableau whose stages reach further back is refused by the scan and
    stepped unrolled by ``rollout``."""
    model = qj.Model(formulation=formulation, integrator=integrator, motor_lag=True, drag=True)
    params, states, commands = random_fleet(model, 3)
    params = params.replace(tau_down=params.tau_up * 1.5)
    torque = jnp.asarray([2e-6, -1e-6, 5e-7])

    def run(scale, looped):
        p = params.replace(inertia=params.inertia * scale)
        fly = lambda p, s, u: qj.rollout(model, p, s, u, 0.005, ext_torque=torque, loop_stages=looped)
        return jax.vmap(fly)(p, states, commands)

    plain, plain_d = jax.jit(lambda x: jax.jvp(lambda y: run(y, False), (x,), (1.0,)))(1.0)
    loop, loop_d = jax.jit(lambda x: jax.jvp(lambda y: run(y, True), (x,), (1.0,)))(1.0)
    for a, b in zip(jax.tree.leaves((plain, plain_d)), jax.tree.leaves((loop, loop_d))):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-13 * float(np.abs(a).max()))
    assert float(np.abs(plain_d.omega).max()) > 1e-3  # the derivative compared is not zero
    with pytest.raises(ValueError, match="rk3.*explicit_rk"):
        qj.integrators.explicit_rk_scan(qj.integrators.RK3, lambda c: (), lambda x, y: y, states, 0.01)
    rk3 = model.replace(integrator="rk3")
    s0, u = jax.tree.map(lambda x: x[0], states), commands[0]
    a, b = (qj.rollout(rk3, jax.tree.map(lambda x: x[0], params), s0, u, 0.005, loop_stages=f) for f in (False, True))
    np.testing.assert_array_equal(b.omega, a.omega)


def test_closed_loop_gradient_is_finite_from_rest_at_the_setpoint():
    """Started exactly at its set-point (zero position and velocity errors), the cascaded PID's loop still has
    finite reverse-mode gradients (its norms are floored inside the square root), equal to central differences."""
    model = qj.Model(integrator="euler")
    params = cf21()
    ctrl = qj.cascaded_pid(model)
    s0 = qj.initial_state(model, params, pos=(0.0, 0.0, 1.0))

    def final_x(a):
        sp = qj.setpoint(pos=(a, 0.0, 1.0), dtype=F64)
        return qj.rollout_controlled(model, params, s0, ctrl, sp, 0.002, 50, trajectory=False)[0].pos[0]

    value_and_grad = jax.jit(jax.value_and_grad(final_x))
    g = float(value_and_grad(0.0)[1])
    assert np.isfinite(g) and g > 0
    h = 1e-6
    fd = (float(value_and_grad(h)[0]) - float(value_and_grad(-h)[0])) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)
