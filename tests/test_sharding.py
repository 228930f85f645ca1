"""Sharding the vehicle axis over several (CPU) devices gives the unsharded result.

XLA's host device count is fixed when JAX starts, so the check runs in a fresh
interpreter with XLA_FLAGS=--xla_force_host_platform_device_count=4.
"""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    import quadjax as qj
    assert len(jax.devices()) == 4, jax.devices()
    model = qj.Model()
    base = qj.preset("crazyflie21")
    n = 8
    params = qj.broadcast_params(base, n).replace(mass=base.mass * jnp.linspace(0.9, 1.1, n))
    states = jax.vmap(lambda p, z: qj.initial_state(model, p, pos=jnp.stack([0.0, 0.0, z])))(params, jnp.linspace(0, 1, n))
    u = jnp.broadcast_to(qj.hover_command(base) * 1.01, (n, 4))
    ref = qj.simulate(model, params, states, u, 0.002, num_steps=200, trajectory=False)
    mesh = qj.vehicle_mesh()
    sp, ss, su = (qj.shard_vehicles(x, mesh) for x in (params, states, u))
    out = qj.simulate(model, sp, ss, su, 0.002, num_steps=200, trajectory=False)
    assert len(out.pos.sharding.device_set) == 4, out.pos.sharding
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(out)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The same through simulate(mesh=...), unsharded inputs, whole trajectories.
    ref_t = qj.simulate(model, params, states, u, 0.002, num_steps=50)
    out_t = qj.simulate(model, params, states, u, 0.002, num_steps=50, mesh=mesh)
    assert len(out_t.pos.sharding.device_set) == 4 and out_t.pos.shape == (n, 50, 3), out_t.pos.sharding
    for a, b in zip(jax.tree.leaves(ref_t), jax.tree.leaves(out_t)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    try:
        qj.simulate(model, base, jax.tree.map(lambda x: x[:6], states), u[:6], 0.002, num_steps=5, mesh=mesh)
    except ValueError as e:
        assert "not divisible" in str(e), e
    else:
        raise AssertionError("expected a ValueError")
    try:
        qj.shard_vehicles(jnp.zeros((6, 3)), mesh)
    except ValueError as e:
        assert "not divisible" in str(e)
    else:
        raise AssertionError("expected a ValueError")
    # Euler with more than 128 vehicles per device: simulate's two-steps-per-iteration loop, sharded.
    from quadjax.simulation import _vehicles_per_device
    euler = qj.Model(integrator="euler")
    n2 = 4 * 130
    p2 = qj.broadcast_params(base, n2).replace(mass=base.mass * jnp.linspace(0.9, 1.1, n2))
    s2 = jax.vmap(lambda p: qj.initial_state(euler, p))(p2)
    u2 = jnp.broadcast_to(qj.hover_command(base) * 1.01, (n2, 4))
    sharded = [qj.shard_vehicles(x, mesh) for x in (p2, s2, u2)]
    assert _vehicles_per_device(s2, None) == n2 and _vehicles_per_device(s2, mesh) == 130
    assert _vehicles_per_device(sharded[1], None) == 130
    assert jax.jit(lambda s: jnp.asarray(_vehicles_per_device(s, None)))(s2) == 130  # traced: N / devices
    ref2 = qj.simulate(euler, p2, s2, u2, 0.002, num_steps=101, trajectory=False)
    out2 = qj.simulate(euler, *sharded, 0.002, num_steps=101, trajectory=False)
    assert len(out2.pos.sharding.device_set) == 4
    for a, b in zip(jax.tree.leaves(ref2), jax.tree.leaves(out2)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-7)
    print("SHARDED-OK")
    """
)


def test_sharded_simulate_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "SHARDED-OK" in proc.stdout
