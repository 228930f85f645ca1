"""Cost terms ``term(problem, x, u, t)`` (stage) and ``term(problem, x)`` (terminal), summed by
:func:`trajectory_cost`; commands by reparameterisation."""

from __future__ import annotations

import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp

from quadjax.linearize import state_to_vec, vec_to_state
from quadjax.model import Model
from quadjax.params import Params
from quadjax.simulation import rollout
from quadjax.trajopt.problems import Problem

__all__ = [
    "STAGE_TERMS",
    "TERMINAL_TERMS",
    "effort_cost",
    "final_command_cost",
    "goal_cost",
    "rate_limit_cost",
    "running_pos_cost",
    "simulate_commands",
    "smooth_cost",
    "tilt_limit_cost",
    "touchdown_cost",
    "TOUCHDOWN_BAND",
    "trajectory_cost",
    "waypoint_cost",
]

Array = jax.Array


# --------------------------------------------------------------------------
# Cost terms
# --------------------------------------------------------------------------


def _att_err(q: Array, qg: Array) -> Array:
    """``1 - (q·q_g)²``: 0 at the goal attitude, sign-invariant, ``sin²(angle/2)``."""
    return 1.0 - jnp.sum(q * qg) ** 2


def effort_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    return p.weights.effort * jnp.sum(((u - p.u_hover) / p.u_hover) ** 2)


def smooth_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    return p.weights.smooth * jnp.sum(((u - x[13:]) / p.u_hover) ** 2)


def rate_limit_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    return p.weights.rate_limit * jnp.sum(jnp.maximum(jnp.abs(x[10:13]) - p.max_rate, 0.0) ** 2)


def tilt_limit_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    q = x[6:10]
    cos_tilt = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)  # body z · world z for a unit quaternion
    return p.weights.tilt_limit * jnp.maximum(jnp.cos(p.max_tilt) - cos_tilt, 0.0) ** 2


def waypoint_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    hit = (p.waypoint_steps == t).astype(x.dtype)
    q = x[6:10] / jnp.linalg.norm(x[6:10])
    dpos = jnp.sum((x[None, 0:3] - p.waypoint_pos) ** 2, axis=-1)
    datt = jax.vmap(lambda qw: _att_err(q, qw))(p.waypoint_quat)
    return jnp.sum(
        hit * (p.weights.waypoint_pos * p.waypoint_pos_w * dpos + p.weights.waypoint_att * p.waypoint_att_w * datt)
    )


def running_pos_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    return p.weights.running_pos * jnp.sum((x[0:3] - p.goal_pos) ** 2) * p.dt


def final_command_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    """``goal_rotor`` on the last command too: at ``u_goal`` (hover), so that holding it keeps the final state."""
    last = (t == p.horizon - 1).astype(x.dtype)
    return last * p.weights.goal_rotor * jnp.sum(((u - p.u_goal) / p.u_hover) ** 2)


#: Heights (m) over which :func:`touchdown_cost` sets in above the goal: within a few centimetres of the ground.
TOUCHDOWN_BAND = 0.05


def touchdown_cost(p: Problem, x: Array, u: Array, t: Array) -> Array:
    """``touchdown`` on a sink rate above ``touchdown_speed`` within :data:`TOUCHDOWN_BAND` of the goal height
    (smoothly: a sigmoid of the height, 1 cm wide): a landing that meets the ground slowly."""
    near = jax.nn.sigmoid((p.goal_pos[2] + TOUCHDOWN_BAND - x[2]) / 0.01)
    return p.weights.touchdown * near * jnp.maximum(-x[5] - p.touchdown_speed, 0.0) ** 2


def goal_cost(p: Problem, x: Array) -> Array:
    q = x[6:10] / jnp.linalg.norm(x[6:10])
    w = p.weights
    return (
        w.goal_pos * jnp.sum((x[0:3] - p.goal_pos) ** 2)
        + w.goal_vel * jnp.sum((x[3:6] - p.goal_vel) ** 2)
        + w.goal_att * _att_err(q, p.goal_quat)
        + w.goal_omega * jnp.sum((x[10:13] - p.goal_omega) ** 2)
        + w.goal_rotor * jnp.sum(((x[13:] - p.u_goal) / p.u_hover) ** 2)
    )


STAGE_TERMS: tuple[Callable, ...] = (
    effort_cost,
    smooth_cost,
    rate_limit_cost,
    tilt_limit_cost,
    waypoint_cost,
    running_pos_cost,
    final_command_cost,
    touchdown_cost,
)
TERMINAL_TERMS: tuple[Callable, ...] = (goal_cost,)


def trajectory_cost(
    p: Problem,
    xs: Array,
    us: Array,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
) -> Array:
    """Total cost of states ``xs`` (T+1, 17) and commands ``us`` (T, n)."""
    t = jnp.arange(us.shape[0])
    stage = jax.vmap(lambda x, u, k: sum(term(p, x, u, k) for term in stage_terms))(xs[:-1], us, t)
    return jnp.sum(stage) + sum(term(p, xs[-1]) for term in terminal_terms)


# --------------------------------------------------------------------------
# Commands by reparameterisation
# --------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnums=0)
def simulate_commands(model: Model, params: Params, p: Problem, us: Array) -> Array:
    """States (T+1, 17) from ``p.x0`` under commands ``us`` (T, n); jitted (``model`` static), so that
    repeated calls outside a transformation are not traced again."""
    traj = rollout(model, params, vec_to_state(p.x0, model.num_rotors), us, p.dt)
    return jnp.concatenate([p.x0[None], state_to_vec(traj)], axis=0)
