"""quadjax's code generation for XLA's CPU backend (quadjax._xla_cpu) against the plain step: the fenced
step of multi-stage integrators, the per-compilation options, the paired loop of held commands, and the
explicit choice Model(impl=...). Each trick must give the plain step's results and derivatives."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _vehicles import NOMINAL, random_fleet
from jax.test_util import check_grads

import quadjax as qj
from quadjax import _xla_cpu

F64 = jnp.float64

# XLA's defaults, not the classic emitters tests/conftest.py asks for elsewhere: the choice is what this file tests.
pytestmark = pytest.mark.skipif(
    "xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", ""),
    reason="XLA_FLAGS asks for the classic emitters (tests/conftest.py); this file checks quadjax's emitter choice "
    "under XLA's defaults: run it with QUADJAX_TEST_XLA_DEFAULTS=1 (make test-core does)",
)


def _has_cond(fn, *args):
    """Whether ``fn`` traced on ``args`` contains a ``lax.cond`` (the conditionals of the batched fast paths)."""
    return " cond[" in str(jax.make_jaxpr(fn)(*args))


def test_batched_step_equals_the_single_vehicle_step():
    """step vmapped over 130 vehicles with a multi-stage method (on CPU: the arithmetic behind a
    conditional) against each vehicle stepped alone, float64 1e-12: one step with a disturbance, a closed
    loop, and the gradient of the closed loop w.r.t. the parameters (1e-10); the step's derivatives
    against finite differences."""
    model = qj.Model(integrator="midpoint", drag="diagonal")
    n, steps = 130, 30
    params, states, commands = random_fleet(model, n)
    ctrl = qj.cascaded_pid(model)
    sp = qj.setpoint(pos=(0.0, 0.0, 1.0), dtype=F64)
    vehicle = lambda k: jax.tree.map(lambda x: x[k], (params, states, commands[:, 0]))
    force = jnp.asarray([0.01, -0.02, 0.005])

    one = lambda p, s, u: qj.step(model, p, s, u, 0.002, ext_force=force)
    assert _has_cond(jax.vmap(one), params, states, commands[:, 0]) == (jax.default_backend() == "cpu")
    assert not _has_cond(jax.vmap(one), *jax.tree.map(lambda x: x[:128], (params, states, commands[:, 0])))
    assert not _has_cond(one, *vehicle(0))
    p0, s0, u0 = vehicle(0)
    scaled = lambda a, b: one(p0.replace(mass=p0.mass * (1 + a)), s0, u0 * (1 + b)).vel  # relative perturbations
    check_grads(scaled, (0.0, jnp.zeros(4)), order=1, modes=("fwd", "rev"), eps=1e-6)
    batched, single = jax.jit(jax.vmap(one))(params, states, commands[:, 0]), jax.jit(one)
    for k in (0, 77, n - 1):
        for a, b in zip(jax.tree.leaves(single(*vehicle(k))), jax.tree.leaves(batched)):
            np.testing.assert_allclose(b[k], a, rtol=1e-12, atol=1e-12)

    loop = lambda p, s: qj.rollout_controlled(model, p, s, ctrl, sp, 0.002, steps, trajectory=False)[0]
    loss = lambda p, s: jnp.sum(loop(p, s).pos[2] ** 2)
    out = jax.jit(jax.vmap(loop))(params, states)
    g = jax.jit(jax.grad(lambda p: jnp.sum(jax.vmap(loss)(p, states))))(params)
    loop_1, grad_1 = jax.jit(loop), jax.jit(jax.grad(loss))
    assert np.abs(np.asarray(out.pos - states.pos)).max() > 1e-3  # the controller moved them
    for k in (0, 77, n - 1):
        p, s, _ = vehicle(k)
        for a, b in zip(jax.tree.leaves(loop_1(p, s)), jax.tree.leaves(out)):
            np.testing.assert_allclose(b[k], a, rtol=1e-12, atol=1e-12)
        for a, b in zip(jax.tree.leaves(grad_1(p, s)), jax.tree.leaves(g)):
            np.testing.assert_allclose(b[k], a, rtol=1e-10, atol=1e-14)


# ---------------------------------------------------------------------------
# Per-compilation XLA options (quadjax.compiler_options) in simulate
# ---------------------------------------------------------------------------


def test_compiler_options_policy(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    euler = qj.compiler_options(qj.Model(integrator="euler"), "cpu")
    semi = qj.compiler_options(qj.Model(integrator="semi_implicit"), "cpu")
    rk4 = qj.compiler_options(qj.Model(integrator="rk4"), "cpu")
    if _xla_cpu.supported("xla_cpu_use_fusion_emitters", False):
        assert euler["xla_cpu_use_fusion_emitters"] is False and semi["xla_cpu_use_fusion_emitters"] is False
    assert "xla_cpu_use_fusion_emitters" not in rk4  # the classic emitters are slower for multi-stage methods
    assert ("xla_cpu_prefer_vector_width" in rk4) == _xla_cpu.has_avx512()
    assert qj.compiler_options(qj.Model(integrator="euler"), "gpu") == {}
    # XLA capped below AVX-512 (the code an AVX2 CPU gets): no 512-bit vectors asked for
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=avx2")
    assert _xla_cpu.max_isa() == "AVX2" and not _xla_cpu.has_avx512()
    assert "xla_cpu_prefer_vector_width" not in qj.compiler_options(qj.Model(integrator="rk4"), "cpu")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX512")
    assert _xla_cpu.has_avx512() == _xla_cpu.cpu_has_avx512()
    # an option the user set in XLA_FLAGS is the user's
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert "xla_cpu_use_fusion_emitters" not in qj.compiler_options(qj.Model(integrator="euler"), "cpu")
    assert not _xla_cpu.supported("xla_cpu_no_such_option", 1)


@pytest.mark.parametrize("dtype", [jnp.float32, F64])
@pytest.mark.parametrize("shared", [False, True])
def test_simulate_compiler_options_do_not_change_results(dtype, shared):
    """quadjax's options (classic emitters, shared parameters broadcast) against XLA's defaults, same inputs."""
    model = qj.Model(integrator="euler", drag="diagonal", gyroscopic=True)
    params, states, commands = random_fleet(model, 6)
    if shared:
        params = NOMINAL
    params = params.replace(rotor_inertia=jnp.full_like(params.mass, 3.9e-8))
    cast = lambda t: jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, t)
    params, states, commands = cast(params), cast(states), cast(commands)
    auto = qj.simulate(model, params, states, commands, 0.002)
    default = qj.simulate(model, params, states, commands, 0.002, compiler_options={})
    tol = 1e-12 if dtype == F64 else 2e-6
    for a, b in zip(jax.tree.leaves(auto), jax.tree.leaves(default)):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
    # the same inside a user's jit (options decided by the outer compilation) and under grad
    nested = jax.jit(lambda s: qj.simulate(model, params, s, commands, 0.002))(states)
    for a, b in zip(jax.tree.leaves(auto), jax.tree.leaves(nested)):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
    loss = lambda u: jnp.sum(qj.simulate(model, params, states, u, 0.002, trajectory=False).pos[:, 2])
    g_auto = jax.grad(loss)(commands)
    g_jit = jax.jit(jax.grad(loss))(commands)
    np.testing.assert_allclose(g_auto, g_jit, rtol=1e-5 if dtype == jnp.float32 else 1e-10)


# ---------------------------------------------------------------------------
# Two steps per loop iteration (simulate, held commands, one-stage methods)
# ---------------------------------------------------------------------------


def _uses_paired_loop(model, params, states, held, num_steps):
    return _has_cond(
        lambda s: qj.simulate(model, params, s, held, 0.002, num_steps=num_steps, trajectory=False), states
    )


@pytest.mark.parametrize("integrator,num_steps", [("euler", 7), ("semi_implicit", 8)])
def test_two_steps_per_loop_iteration_equal_one(integrator, num_steps):
    """simulate's paired loop against the one-step rollout (float64, 1e-12), odd and even step counts; its
    derivatives (grad and jvp) are the one-step loop's."""
    from quadjax.simulation import _vehicles_per_device

    model = qj.Model(integrator=integrator, drag="diagonal")
    n = 130  # more than the 128 vehicles per device below which the one-step loop is kept
    params, states, commands = random_fleet(model, n)
    held = commands[:, 0]
    assert _vehicles_per_device(states, None) == n
    classic = qj.compiler_options(model).get("xla_cpu_use_fusion_emitters") is False
    assert _uses_paired_loop(model, params, states, held, num_steps) == classic
    assert not _uses_paired_loop(model, *jax.tree.map(lambda x: x[:128], (params, states, held)), num_steps)
    plain_fn = jax.jit(
        jax.vmap(lambda p, s, u: qj.rollout(model, p, s, u, 0.002, num_steps=num_steps, trajectory=False))
    )
    plain = plain_fn(params, states, held)
    paired = qj.simulate(model, params, states, held, 0.002, num_steps=num_steps, trajectory=False)
    moved = np.abs(np.asarray(paired.pos) - np.asarray(states.pos)).max()
    assert moved > 1e-4  # the vehicles did move
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(paired)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    loss_plain = lambda p, u: jnp.sum(plain_fn(p, states, u).pos ** 2)
    loss = lambda p, u: jnp.sum(qj.simulate(model, p, states, u, 0.002, num_steps=num_steps, trajectory=False).pos ** 2)
    for a, b in zip(
        jax.tree.leaves(jax.grad(loss_plain, (0, 1))(params, held)),
        jax.tree.leaves(jax.grad(loss, (0, 1))(params, held)),
    ):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14)
    tangent = jnp.ones_like(held)
    _, t_plain = jax.jvp(lambda u: loss_plain(params, u), (held,), (tangent,))
    _, t_paired = jax.jvp(lambda u: loss(params, u), (held,), (tangent,))
    np.testing.assert_allclose(t_paired, t_plain, rtol=1e-12)


def test_the_choice_is_the_model_s():
    """Model.impl: "plain" never takes a trick, "xla_cpu" always does (whatever the backend), with the same
    results (float64, 1e-12); an unknown value is an error naming the field."""
    n = 130
    rk4, euler = qj.Model(integrator="rk4"), qj.Model(integrator="euler")
    params, states, commands = random_fleet(rk4, n)
    u = commands[:, 0]
    step = lambda model: jax.vmap(lambda p, s, c: qj.step(model, p, s, c, 0.002))
    assert not _has_cond(step(rk4.replace(impl="plain")), params, states, u)
    assert _has_cond(step(rk4.replace(impl="xla_cpu")), params, states, u)
    assert qj.compiler_options(euler.replace(impl="plain"), "cpu") == {}
    assert not _xla_cpu.active(euler.replace(impl="plain")) and _xla_cpu.active(euler.replace(impl="xla_cpu"))
    plain = jax.jit(step(rk4.replace(impl="plain")))(params, states, u)
    fenced = jax.jit(step(rk4.replace(impl="xla_cpu")))(params, states, u)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(fenced)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"Model.impl = 'fast', expected one of \('auto', 'plain', 'xla_cpu'\)"):
        qj.Model(impl="fast")
