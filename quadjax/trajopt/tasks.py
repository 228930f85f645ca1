"""Named tasks (``goto``, ``flip``, ...): a :class:`~quadjax.trajopt.Problem` and a warm start each."""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import rotations as rot
from quadjax.model import STABLE_CONTACT, Ground, Model, State, rest_height
from quadjax.params import Params, hover_command
from quadjax.trajopt.costs import simulate_commands
from quadjax.trajopt.flatness import min_snap, tracked_commands
from quadjax.trajopt.problems import Problem, problem, weights

__all__ = [
    "GOAL_ROTOR",
    "LAND_GROUND",
    "flip_warm_start",
    "task",
]

Array = jax.Array


# Tasks
# --------------------------------------------------------------------------


#: The flip's terminal weight on the rotors at hover (:class:`Weights`' ``goal_rotor``): without it iLQR ends the
#: flip with the rotors at 85-90 % of hover and the last commands at 73-82 % of hover thrust, unequal left and
#: right, a state that the commands do not hold.
GOAL_ROTOR = 30.0

#: A ground for the ``land`` task (``Model(ground=LAND_GROUND)``; the task refuses a model without one): softer
#: than :class:`~quadjax.model.Ground`'s 30 Hz so that RK4 integrates its contact stably at the task's 10 ms
#: step (``2 ζ ω dt`` = 1.0 < 2.5).
LAND_GROUND = Ground(frequency=8.0, damping_ratio=1.0)


def task(name: str, model: Model, params: Params, **kw: Any) -> tuple[Problem, Array]:
    """A shipped task and its warm start: ``"goto"``, ``"waypoints"``, ``"flip"`` or ``"land"``.

    * goto: rest to rest, from hover at (0, 0, 1) to ``goal`` (default (1, 0.5, 1.5)) in ``duration`` s.
    * waypoints: a course through ``points`` at ``times`` (default a 1 m square, 4 s), ending at rest;
      warm start: the commands of the geometric controller flying the minimum-snap path
      (:func:`tracked_commands`; open-loop flatness commands diverge over seconds).
    * flip: a 360° roll from hover at (0, 0, 1), ending in hover at the same place (1.5 s, dt 0.01).
      Attitude waypoints at 0°, 90°, 180°, 270° and 360° of roll, ``flip_time`` apart around
      ``t_flip``, fix the direction and make it exactly one turn.
    * land: from hover at ``start`` (default (0, 0, 1)) down onto the ground below, in ``duration`` s
      (default 2.5, dt 0.01): at rest where the contact carries the whole weight
      (:func:`quadjax.model.rest_height`), level, motors at idle (``u_goal = u_min``), touching down
      no faster than ``touchdown_speed`` (default 0.5 m/s, the ``touchdown`` cost), level throughout
      (tilt limit 2°: the contact carries no torque, so on the ground nothing else holds the attitude)
      with smooth commands (``smooth`` 1.0) and a running pull to the goal. Needs a model with a
      ground (``Model(ground=LAND_GROUND)``: a contact RK4 integrates stably at 10 ms; a stiffer one
      needs a smaller ``dt`` and is refused where it would not be stable).
    """
    dtype = params.mass.dtype
    x0 = State(
        pos=jnp.asarray(kw.pop("start", (0.0, 0.0, 1.0)), dtype),
        vel=jnp.zeros(3, dtype),
        quat=jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype),
        omega=jnp.zeros(3, dtype),
        rotor=jnp.full((model.num_rotors,), hover_command(params), dtype),
    )
    hover = jnp.full((model.num_rotors,), hover_command(params), dtype)
    if name == "goto":
        dt = kw.pop("dt", 0.02)
        duration = kw.pop("duration", 1.5)
        goal = kw.pop("goal", (1.0, 0.5, 1.5))
        if not np.all(np.isfinite(np.asarray(goal, float))) or np.shape(goal) != (3,):
            raise ValueError(f"goto: goal = {goal!r}: expected three finite coordinates in m")
        horizon = _horizon("goto", duration, dt, 0.1)
        prob = problem(
            params,
            x0,
            horizon=horizon,
            dt=dt,
            goal_pos=goal,
            cost_weights=weights(running_pos=kw.pop("running_pos", 0.0)),
            **kw,
        )
        return prob, jnp.tile(hover, (horizon, 1))
    if name == "waypoints":
        dt = kw.pop("dt", 0.02)
        pts = np.asarray(kw.pop("points", [(0, 0, 1), (1, 0, 1), (1, 1, 1.3), (0, 1, 1), (0, 0, 1)]), float)
        times = np.asarray(kw.pop("times", np.linspace(0.0, 4.0, len(pts))), float)
        horizon = int(round(times[-1] / dt))
        x0 = x0.replace(pos=jnp.asarray(pts[0], dtype))
        wps = [{"t": float(t), "pos": tuple(pt)} for t, pt in zip(times[1:-1], pts[1:-1])]
        prob = problem(params, x0, horizon=horizon, dt=dt, goal_pos=pts[-1], waypoints=wps, **kw)
        return prob, tracked_commands(model, params, prob, min_snap(pts, times))
    if name == "flip":
        dt = kw.pop("dt", 0.01)
        duration = kw.pop("duration", 1.5)
        t_mid = kw.pop("t_flip", 0.55)
        spread = kw.pop("flip_time", 0.12)
        # the last attitude waypoint (a full turn) plus time to come back to hover
        horizon = _horizon("flip", duration, dt, t_mid + 2 * spread + 0.3)
        # Level, 90°, 180°, 270°, level again, a quarter turn every `spread` seconds: exactly one turn.
        wps = [
            {
                "t": t_mid + (i - 2) * spread,
                "quat": rot.quat_from_axis_angle(jnp.array([1.0, 0.0, 0.0]), math.pi / 2 * i),
                "att_w": 1.0,
            }
            for i in range(5)
        ]
        prob = problem(
            params,
            x0,
            horizon=horizon,
            dt=dt,
            goal_pos=np.asarray(x0.pos),
            waypoints=wps,
            cost_weights=weights(
                goal_pos=300.0, goal_vel=30.0, goal_att=100.0, goal_omega=3.0, goal_rotor=GOAL_ROTOR, waypoint_att=30.0
            ),
            max_rate=(30.0, 10.0, 10.0),
            max_tilt=math.pi,  # the manoeuvre asks to be upside down: no tilt limit inside it
            **kw,
        )
        return prob, flip_warm_start(model, params, prob, t_mid, spread)
    if name == "land":
        ground = model.ground
        if ground is None:
            raise ValueError("land: the model has no ground; use Model(ground=quadjax.trajopt.LAND_GROUND)")
        dt = kw.pop("dt", 0.01)
        duration = kw.pop("duration", 2.5)
        horizon = _horizon("land", duration, dt, 0.5)
        stiffness = ground.contact_number(dt)
        if stiffness > STABLE_CONTACT:
            raise ValueError(
                f"land: dt = {dt:g} s is too long for this ground's contact ({ground.frequency:g} Hz, damping "
                f"ratio {ground.damping_ratio:g}: 2 zeta omega dt = {stiffness:.3g} > {STABLE_CONTACT:g}); use "
                f"dt <= {ground.max_stable_dt:.3g} s or a softer ground such as LAND_GROUND"
            )
        z_rest = rest_height(ground, float(params.gravity))
        if not float(x0.pos[2]) > ground.height + 0.05:
            raise ValueError(
                f"land: start z = {float(x0.pos[2]):g} m: expected above the ground (z = {ground.height:g} m)"
            )
        prob = problem(
            params,
            x0,
            horizon=horizon,
            dt=dt,
            goal_pos=(float(x0.pos[0]), float(x0.pos[1]), z_rest),
            # The contact carries no torque, so on the ground only the tilt limit keeps the vehicle level, and
            # the smoothness weight keeps the commands from flipping between the bounds there.
            cost_weights=weights(
                goal_pos=300.0,
                goal_vel=30.0,
                goal_att=30.0,
                goal_omega=3.0,
                goal_rotor=3.0,
                touchdown=300.0,
                running_pos=1.0,
                tilt_limit=1e4,
                smooth=1.0,
            ),
            max_tilt=math.radians(2.0),
            u_goal=float(params.u_min),
            touchdown_speed=kw.pop("touchdown_speed", 0.5),
            **kw,
        )
        return prob, jnp.tile(0.97 * hover, (horizon, 1))
    raise ValueError(f"task = {name!r}, expected 'goto', 'waypoints', 'flip' or 'land'")


def _horizon(task: str, duration: Any, dt: Any, shortest: float) -> int:
    """Steps of ``dt`` in ``duration`` seconds, refusing durations the task cannot be flown in."""
    if not (np.isfinite(duration) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"{task}: duration = {duration!r} s, dt = {dt!r} s: expected positive finite values")
    if duration < shortest:
        raise ValueError(
            f"{task}: duration = {duration:g} s is too short for this task; expected at least {shortest:g} s"
        )
    return int(round(duration / dt))


def flip_warm_start(model: Model, params: Params, p: Problem, t_mid: float, spread: float) -> Array:
    """A bang-bang roll schedule that breaks the symmetry of the flip (the 90° and 270° waypoints pull opposite
    ways from hover): climb, spin up the roll with the left rotors, brake it with the right ones, hover."""
    dt = float(p.dt)
    t = dt * np.arange(p.horizon)
    u_h = float(p.u_hover)
    lo, hi = float(p.u_min), float(p.u_max)
    left = np.asarray([xy[1] > 0 for xy in model.layout.xy])
    tau = float(params.tau_up) if model.motor_lag else 0.0
    f = lambda u: float(params.thrust_const + u * (params.thrust_lin + params.thrust_coef * u))
    u_lo = max(0.3 * u_h, lo)
    lever = float(params.arm_length) * float(np.mean(np.abs([xy[1] for xy in model.layout.xy])))
    alpha = lever * left.sum() * (f(hi) - f(u_lo)) / float(params.inertia[0])
    t_a0 = math.sqrt(2 * math.pi / alpha)  # accelerate then brake: alpha t_a² = 2π without motor lag

    def schedule(t_a: float, shift: float = 0.0) -> np.ndarray:
        tm = t_mid + shift
        us = np.full((p.horizon, model.num_rotors), u_h)
        us[(t >= tm - t_a - tau - 0.3) & (t < tm - t_a - tau - 0.1)] = min(1.4 * u_h, hi)  # climb
        spin = (t >= tm - t_a - tau) & (t < tm - tau)
        brake = (t >= tm - tau) & (t < tm + t_a - tau)
        us[np.ix_(spin, left)] = hi
        us[np.ix_(spin, ~left)] = u_lo
        us[np.ix_(brake, left)] = u_lo
        us[np.ix_(brake, ~left)] = hi
        return us

    def roll_angle(us: np.ndarray) -> np.ndarray:  # accumulated roll of a schedule, by simulation
        xs = simulate_commands(model, params, p, jnp.asarray(us, p.x0.dtype))
        return np.cumsum(np.asarray(xs[:-1, 10])) * dt

    a, b = 0.2 * t_a0, 1.5 * t_a0  # bisection on the spin time so that the schedule turns once
    for _ in range(12):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if roll_angle(schedule(mid))[-1] < 2 * math.pi else (a, mid)
    t_a = 0.5 * (a + b)
    # Then shift it in time so that it is upside down at t_mid, as the waypoints ask.
    ang = roll_angle(schedule(t_a))
    shift = t_mid - t[int(np.argmax(ang >= math.pi))]
    us = schedule(t_a, shift)
    return jnp.asarray(us, p.x0.dtype)
