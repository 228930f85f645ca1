"""A trajectory-optimisation problem as data (:class:`Problem`, :class:`Weights`), and its solutions
(:class:`Solution`, :func:`violations`, :func:`hold_after`)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp

from quadjax._pytree import pytree_dataclass, static_field
from quadjax.linearize import state_to_vec, vec_to_state
from quadjax.model import Model, State
from quadjax.params import Params, hover_command
from quadjax.simulation import rollout

__all__ = [
    "Problem",
    "Solution",
    "Weights",
    "convergence",
    "hold_after",
    "problem",
    "touchdown",
    "violations",
    "weights",
]

Array = jax.Array


# --------------------------------------------------------------------------
# Problems
# --------------------------------------------------------------------------


@pytree_dataclass
class Weights:
    """Weights of the built-in cost terms (0 switches a term off).

    Attributes:
      goal_pos, goal_vel, goal_att, goal_omega: terminal errors (m, m/s,
        ``1 - (q·q_goal)²``, rad/s).
      goal_rotor: terminal ``Σ ((rotor - u_hover)/u_hover)²``, and the same on
        the last command: the rotors and their commands at hover at the end, so
        that holding the last commands keeps the final state (0: the task does
        not ask for it).
      effort: ``Σ ((u - u_hover)/u_hover)²`` per step.
      smooth: ``Σ ((u - rotor)/u_hover)²`` per step: commands that jump away
        from the rotor speed (a first-order proxy of command rate).
      rate_limit: ``Σ relu(|ω_i| - max_rate_i)²`` per step.
      tilt_limit: ``relu(cos(max_tilt) - z_body·z_world)²`` per step.
      waypoint_pos, waypoint_att: scale of the per-waypoint weights.
      running_pos: ``|pos - goal_pos|²`` at every step (keeps paths short).
    """

    goal_pos: Array
    goal_vel: Array
    goal_att: Array
    goal_omega: Array
    goal_rotor: Array
    effort: Array
    smooth: Array
    rate_limit: Array
    tilt_limit: Array
    waypoint_pos: Array
    waypoint_att: Array
    running_pos: Array
    touchdown: Array


def weights(**kw: float) -> Weights:
    base = dict(
        goal_pos=100.0,
        goal_vel=10.0,
        goal_att=10.0,
        goal_omega=1.0,
        goal_rotor=0.0,
        effort=1e-3,
        smooth=1e-2,
        rate_limit=10.0,
        tilt_limit=0.0,
        waypoint_pos=100.0,
        waypoint_att=10.0,
        running_pos=0.0,
        touchdown=0.0,
    )
    unknown = set(kw) - set(base)
    if unknown:
        raise ValueError(f"weights: unknown terms {sorted(unknown)}; expected {sorted(base)}")
    base.update(kw)
    return Weights(**{k: jnp.asarray(v) for k, v in base.items()})


@pytree_dataclass
class Problem:
    """One trajectory optimisation problem (a pytree: batch problems along a leading axis).

    Attributes:
      x0: (17,) initial flat state.
      dt: () step in seconds.
      goal_pos, goal_vel (3,), goal_quat (4,), goal_omega (3,): terminal target.
      waypoint_steps: (K,) int, the step index k (1..horizon-1) whose state x_k each waypoint constrains.
      waypoint_pos: (K, 3) m; waypoint_quat: (K, 4).
      waypoint_pos_w, waypoint_att_w: (K,) per-waypoint weights (0 to leave a waypoint's part free).
      weights: :class:`Weights`.
      u_min, u_max: () command bounds (hard, by reparameterisation).
      u_hover: () reference command of the effort terms.
      u_goal: () the rotors' terminal target of ``goal_rotor`` (default ``u_hover``: end in a hover; a
        landing ends with the motors at idle).
      touchdown_speed: () m/s, the sink rate the ``touchdown`` cost allows near ``goal_pos``'s height.
      max_rate: (3,) rad/s; max_tilt: () rad (soft limits).
      horizon: static number of steps.
    """

    x0: Array
    dt: Array
    goal_pos: Array
    goal_vel: Array
    goal_quat: Array
    goal_omega: Array
    waypoint_steps: Array
    waypoint_pos: Array
    waypoint_quat: Array
    waypoint_pos_w: Array
    waypoint_att_w: Array
    weights: Weights
    u_min: Array
    u_max: Array
    u_hover: Array
    u_goal: Array
    touchdown_speed: Array
    max_rate: Array
    max_tilt: Array
    horizon: int = static_field(default=100)


def problem(
    params: Params,
    x0: State,
    *,
    horizon: int,
    dt: float,
    goal_pos: Any,
    goal_vel: Any = (0.0, 0.0, 0.0),
    goal_quat: Any = (1.0, 0.0, 0.0, 0.0),
    goal_omega: Any = (0.0, 0.0, 0.0),
    waypoints: Optional[Sequence[dict]] = None,
    cost_weights: Optional[Weights] = None,
    max_rate: Any = (20.0, 20.0, 10.0),
    max_tilt: float = math.radians(60.0),
    u_goal: Optional[float] = None,
    touchdown_speed: float = 0.5,
) -> Problem:
    """Build a :class:`Problem`. ``waypoints`` are dicts ``{"t": s, "pos": (3,), "quat": (4,), "pos_w", "att_w"}``
    (``pos`` or ``quat`` may be omitted; their weight is then 0)."""
    dtype = params.mass.dtype
    wps = list(waypoints or [])
    steps, pos, quat, pw, aw = [], [], [], [], []
    for w in wps:
        k = int(round(float(w["t"]) / dt))
        if not 1 <= k <= horizon - 1:
            raise ValueError(f"waypoint at t = {w['t']} s is step {k}, expected 1..{horizon - 1} (inside the horizon)")
        steps.append(k)
        pos.append(w.get("pos", (0.0, 0.0, 0.0)))
        quat.append(w.get("quat", (1.0, 0.0, 0.0, 0.0)))
        pw.append(w.get("pos_w", 1.0) if "pos" in w else 0.0)
        aw.append(w.get("att_w", 1.0) if "quat" in w else 0.0)
    if not wps:  # one inert waypoint keeps shapes static
        steps, pos, quat, pw, aw = [1], [(0.0, 0.0, 0.0)], [(1.0, 0.0, 0.0, 0.0)], [0.0], [0.0]
    a = lambda v: jnp.asarray(v, dtype)
    return Problem(
        x0=state_to_vec(x0).astype(dtype),
        dt=a(dt),
        goal_pos=a(goal_pos),
        goal_vel=a(goal_vel),
        goal_quat=a(goal_quat),
        goal_omega=a(goal_omega),
        waypoint_steps=jnp.asarray(steps, jnp.int32),
        waypoint_pos=a(pos),
        waypoint_quat=a(quat),
        waypoint_pos_w=a(pw),
        waypoint_att_w=a(aw),
        weights=jax.tree.map(a, cost_weights if cost_weights is not None else weights()),
        u_min=a(params.u_min),
        u_max=a(params.u_max),
        u_hover=a(hover_command(params)),
        u_goal=a(hover_command(params) if u_goal is None else u_goal),
        touchdown_speed=a(touchdown_speed),
        max_rate=a(max_rate),
        max_tilt=a(max_tilt),
        horizon=int(horizon),
    )


# --------------------------------------------------------------------------
# Solutions
# --------------------------------------------------------------------------


class Solution(NamedTuple):
    """What a solver returns.

    Attributes:
      commands: (T, n) rotor commands (inside the bounds).
      states: (T+1, 17) flat states (:func:`vec_to_state` gives a :class:`State`).
      cost_history: (iterations,) total cost after each iteration.
      cost: () final cost.
      converged: () bool, the relative cost change fell below ``tol``.
      iterations: () int, iterations until convergence (or the limit).
      defect: () largest continuity defect (multiple shooting; 0 otherwise).
    """

    commands: Array
    states: Array
    cost_history: Array
    cost: Array
    converged: Array
    iterations: Array
    defect: Array


def convergence(history: Array, tol: float) -> tuple[Array, Array]:
    """Whether a cost ``history`` converged (a relative change below ``tol``), and after how many iterations."""
    rel = jnp.abs(jnp.diff(history)) / jnp.maximum(jnp.abs(history[1:]), 1e-12)
    small = rel < tol
    converged = jnp.any(small)
    first = jnp.where(converged, jnp.argmax(small) + 2, history.shape[0])
    return converged, first


def violations(model: Model, p: Problem, sol: Solution) -> dict:
    """Largest violation of each limit (0 when respected): command bounds, body rates, tilt."""
    xs, us = sol.states, sol.commands
    q = xs[:, 6:10]
    cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    return {
        "command_below_min": float(jnp.max(jnp.maximum(p.u_min - us, 0.0))),
        "command_above_max": float(jnp.max(jnp.maximum(us - p.u_max, 0.0))),
        "rate_over_limit_rad_s": float(jnp.max(jnp.maximum(jnp.abs(xs[:, 10:13]) - p.max_rate[None, :], 0.0))),
        "tilt_over_limit_rad": float(jnp.max(jnp.maximum(jnp.arccos(jnp.clip(cos_tilt, -1, 1)) - p.max_tilt, 0.0))),
    }


def touchdown(p: Problem, sol: Solution, within: float = 0.01) -> Optional[dict]:
    """When the solution first comes within ``within`` m of the goal's height from above, and its sink rate
    there (m/s, positive down): ``{"time_s", "sink_rate_m_s", "over_limit_m_s"}`` (the excess over
    ``p.touchdown_speed``), or None if it never does."""
    xs = jnp.asarray(sol.states)
    below = xs[:, 2] <= p.goal_pos[2] + within
    if not bool(jnp.any(below)):
        return None
    k = int(jnp.argmax(below))
    sink = float(-xs[k, 5])
    return {
        "time_s": k * float(p.dt),
        "sink_rate_m_s": sink,
        "over_limit_m_s": max(sink - float(p.touchdown_speed), 0.0),
    }


def hold_after(model: Model, params: Params, p: Problem, sol: Solution, duration: float = 0.5) -> dict:
    """What the end of a solution holds: the final rotor speeds and the last commands as fractions of the
    hover command, and where the vehicle goes when it keeps the last commands for ``duration`` s from the
    final state (position drift in m, attitude change in degrees). A solution whose goal is a hover (with
    ``goal_rotor`` > 0) stays put; one without that terminal condition may meet the goal at the last instant
    only."""
    xs, us = sol.states, sol.commands
    final = vec_to_state(xs[-1], model.num_rotors)
    steps = max(int(round(duration / float(p.dt))), 1)
    held = rollout(model, params, final, us[-1], p.dt, num_steps=steps, trajectory=False)
    dq = jnp.abs(jnp.dot(held.quat, final.quat))
    return {
        "rotor_over_hover": [float(v) for v in xs[-1, 13:] / p.u_hover],
        "last_command_over_hover": [float(v) for v in us[-1] / p.u_hover],
        "hold_seconds": steps * float(p.dt),
        "hold_drift_m": float(jnp.linalg.norm(held.pos - final.pos)),
        "hold_attitude_change_deg": float(2.0 * jnp.degrees(jnp.arccos(jnp.clip(dq, 0.0, 1.0)))),
    }
