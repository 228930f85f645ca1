"""The ground plane (Model(ground=...)): rest, landing, friction, and gradients through contact."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.model import Ground, rest_height

P = qj.preset("crazyflie21", dtype=jnp.float64)
MODEL = qj.Model(ground=True)
DT = 0.002


def _run(state, commands, model=MODEL, params=P):
    return qj.rollout(model, params, state, commands, DT)


def test_a_vehicle_at_rest_on_the_ground_stays_at_rest():
    g = float(P.gravity)
    z0 = rest_height(MODEL.ground, g)  # motors off: the contact carries the whole weight
    assert abs(z0) < 1e-3  # within a millimetre of the plane (the contact's smoothing)
    s0 = qj.initial_state(MODEL, P, pos=(0.3, -0.2, z0), rotor=jnp.zeros(4))
    traj = _run(s0, jnp.zeros((1000, 4)))  # 2 s
    assert float(jnp.max(jnp.abs(traj.pos - s0.pos[None, :]))) < 1e-9
    assert float(jnp.max(jnp.abs(traj.vel))) < 1e-9
    assert float(jnp.max(jnp.abs(traj.omega))) < 1e-12


def test_landing_settles_without_bounce_and_friction_stops_a_slide():
    g = float(P.gravity)
    model = qj.Model(ground=True, drag=False)  # no drag: the impact speed is that of free fall
    s0 = qj.initial_state(model, P, pos=(0.0, 0.0, 0.5), rotor=jnp.zeros(4))
    traj = _run(s0, jnp.zeros((1500, 4)), model)  # free fall from 0.5 m, then 2.4 s on the ground
    z, vz = np.asarray(traj.pos[:, 2]), np.asarray(traj.vel[:, 2])
    impact = math.sqrt(2 * g * 0.5)  # 3.1 m/s at the plane
    assert vz.min() == pytest.approx(-impact, rel=0.02)
    first = int(np.argmax(z < 0.0))  # first step below the plane
    z_rest = rest_height(model.ground, g)
    assert z[first:].max() < z_rest + 1e-4  # no bounce: it never leaves the ground again (measured +0.02 mm)
    # Deepest point: a 30 Hz contact spring (damping ratio 2) hit at 3.1 m/s: measured 4.7 mm.
    assert -0.01 < z.min() < -0.002
    assert z[-1] == pytest.approx(z_rest, abs=1e-5) and abs(vz[-1]) < 1e-5
    # Sliding at 1 m/s, motors off: Coulomb friction stops it after v²/(2 μ g) (viscous below 1 cm/s).
    s1 = qj.initial_state(model, P, pos=(0.0, 0.0, z_rest), vel=(1.0, 0.0, 0.0), rotor=jnp.zeros(4))
    slide = _run(s1, jnp.zeros((500, 4)), model)
    stop = 1.0 / (2 * model.ground.friction * g)
    assert float(slide.pos[-1, 0]) == pytest.approx(stop, rel=1e-3)  # measured 0.10200 against 0.10194
    assert abs(float(slide.vel[-1, 0])) < 1e-9


def test_ground_off_is_the_model_without_it_and_far_above_it_changes_nothing():
    s0 = qj.initial_state(qj.Model(), P, pos=(0.0, 0.0, 1.0))
    u = jnp.full((200, 4), qj.hover_command(P) * 1.05)
    a, b = _run(s0, u, qj.Model()), _run(s0, u, MODEL)
    np.testing.assert_allclose(np.asarray(b.pos), np.asarray(a.pos), atol=1e-12)  # climbing from 1 m


def test_gradient_through_a_landing_matches_finite_differences():
    """d(final state)/d(initial vx, initial height, mass) through touch-down and a slide, float64."""
    u = jnp.full((400, 4), 0.6 * qj.hover_command(P))  # 0.8 s: descends, lands at about 0.4 s, slides

    def final(theta):
        vx, z0, mass = theta
        s0 = qj.initial_state(MODEL, P, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0))
        s0 = s0.replace(pos=jnp.stack([0.0 * vx, 0.0 * vx, z0]), vel=jnp.stack([vx, 0.0 * vx, 0.0 * vx]))
        s = qj.rollout(MODEL, P.replace(mass=mass), s0, u, DT, trajectory=False)
        return jnp.stack([s.pos[0], s.pos[2], s.vel[0], s.vel[2]])

    theta = jnp.array([0.8, 0.3, float(P.mass)])
    out = final(theta)
    assert float(out[1]) < 0.01  # it did land
    jac = np.asarray(jax.jacfwd(final)(theta))
    assert np.all(np.isfinite(jac))
    # Small steps: where the slide comes to rest (viscous below 1 cm/s) the final position curves sharply
    # (central differences with 1e-4 m of height are off by 100 %, with 1e-7 they agree with the derivative).
    h = np.array([1e-7, 1e-7, 1e-10])
    fd = np.stack(
        [
            (np.asarray(final(theta + h[i] * jnp.eye(3)[i])) - np.asarray(final(theta - h[i] * jnp.eye(3)[i])))
            / (2 * h[i])
            for i in range(3)
        ],
        axis=1,
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
    assert abs(jac[0, 0]) > 0.1  # the slide depends on the landing speed: a useful, not a vanishing, gradient


def test_bad_ground_is_a_clear_error():
    with pytest.raises(ValueError, match=r"Ground.frequency = -1.0: expected a positive finite number"):
        Ground(frequency=-1.0)
    with pytest.raises(ValueError, match=r"Ground.friction = nan"):
        Ground(friction=float("nan"))
    with pytest.raises(ValueError, match=r"Model.ground = 'floor', expected a quadjax.model.Ground"):
        qj.Model(ground="floor")


def test_cli_simulate_ground_refuses_what_it_cannot_integrate(capsys):
    from quadjax.cli import main

    with pytest.raises(SystemExit, match=r"--ground with --dt 0.01 s: the contact .* needs --dt <= 0.003 s"):
        main(["simulate", "--ground", "--dt", "0.01", "--no-cache"])
    with pytest.raises(SystemExit, match=r"starts \d+ vehicle\(s\) below the ground"):
        main(["simulate", "--ground", "--controller-setpoint", "0,0,0.1", "--no-cache"])


def test_the_stable_contact_step_is_one_rule():
    """``Ground.max_stable_dt`` is where ``2 ζ ω dt`` reaches 2.5 (RK4), the rule the CLI, the ground
    environments and the landing task apply: 3.3 ms for the default 30 Hz contact, about 25 ms for the
    landing task's 8 Hz one; no damping, no limit."""
    import math

    from quadjax.model import STABLE_CONTACT, Ground
    from quadjax.trajopt import LAND_GROUND

    for g in (Ground(), LAND_GROUND):
        assert g.contact_number(g.max_stable_dt) == pytest.approx(STABLE_CONTACT, rel=1e-12)
    assert Ground().max_stable_dt == pytest.approx(2.5 / (2 * 2.0 * 2 * math.pi * 30.0), rel=1e-12)
    assert Ground(damping_ratio=0.0).max_stable_dt == math.inf
