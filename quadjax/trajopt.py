"""Gradient-based trajectory optimisation through the simulator.

A :class:`Problem` is data: horizon and step, initial state, goal, waypoints
at given steps, weights of each cost term, command bounds and soft limits.
Costs are pure functions ``term(problem, x, u, t)`` (stage) and
``term(problem, x)`` (terminal) of the flat state ``x`` (:func:`state_to_vec`)
and the rotor command ``u``; a solver sums the tuples of terms it is given
(:data:`STAGE_TERMS`, :data:`TERMINAL_TERMS` by default), so new terms
compose with the built-in ones.

Commands stay inside ``[u_min, u_max]`` by reparameterisation,
``u = u_min + (u_max - u_min) · sigmoid(z)``: every solver optimises the
unconstrained ``z``, so no clip ever zeroes a gradient.

Solvers (each a pure function of arrays: ``jax.vmap`` one over a batch of
problems, e.g. 256 goals, and it solves them all at once):

* :func:`shooting` -- direct single shooting with any optax optimiser;
* :func:`multiple_shooting` -- the horizon cut into segments with their own
  start states, continuity enforced by an augmented Lagrangian;
* :func:`ilqr` -- iterative LQR (Gauss–Newton DDP) with JAX derivatives of
  the step and the costs, Levenberg regularisation of ``Q_uu`` and a
  parallel backtracking line search.

Each returns a :class:`Solution`: commands, states, cost history and
convergence status. :func:`min_snap` gives a minimum-snap polynomial reference
through waypoints, :func:`flat_states_and_commands` the states and commands
that fly it by differential flatness, and :func:`tracked_commands` the
commands of a feedback controller flying it (a warm start).

Flat state ``x`` (17,) = ``pos (3), vel (3), quat (4, w x y z), omega (3),
rotor (4)`` of the quaternion formulation.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadjax import control
from quadjax import rotations as rot
from quadjax._pytree import pytree_dataclass, static_field
from quadjax.linearize import flat_step, from_command, state_to_vec, to_command, vec_to_state
from quadjax.model import Model, State
from quadjax.params import Params, hover_command
from quadjax.simulate import rollout

Array = jax.Array


# --------------------------------------------------------------------------
# State <-> flat vector
# --------------------------------------------------------------------------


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
        max_rate=a(max_rate),
        max_tilt=a(max_tilt),
        horizon=int(horizon),
    )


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
    """``goal_rotor`` on the last command too: at hover, so that holding it keeps the final state."""
    last = (t == p.horizon - 1).astype(x.dtype)
    return last * p.weights.goal_rotor * jnp.sum(((u - p.u_hover) / p.u_hover) ** 2)


def goal_cost(p: Problem, x: Array) -> Array:
    q = x[6:10] / jnp.linalg.norm(x[6:10])
    w = p.weights
    return (
        w.goal_pos * jnp.sum((x[0:3] - p.goal_pos) ** 2)
        + w.goal_vel * jnp.sum((x[3:6] - p.goal_vel) ** 2)
        + w.goal_att * _att_err(q, p.goal_quat)
        + w.goal_omega * jnp.sum((x[10:13] - p.goal_omega) ** 2)
        + w.goal_rotor * jnp.sum(((x[13:] - p.u_hover) / p.u_hover) ** 2)
    )


STAGE_TERMS: tuple[Callable, ...] = (
    effort_cost,
    smooth_cost,
    rate_limit_cost,
    tilt_limit_cost,
    waypoint_cost,
    running_pos_cost,
    final_command_cost,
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


def _convergence(history: Array, tol: float) -> tuple[Array, Array]:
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


# --------------------------------------------------------------------------
# Direct shooting
# --------------------------------------------------------------------------


def shooting(
    model: Model,
    params: Params,
    p: Problem,
    us0: Array,
    *,
    iterations: int = 300,
    optimizer: Optional[optax.GradientTransformation] = None,
    tol: float = 1e-6,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
    progress: Optional[Callable] = None,
) -> Solution:
    """Single shooting: optimise the (reparameterised) command sequence by gradient descent on the rollout cost.

    Args:
      us0: (T, n) initial guess (hover, or :func:`tracked_commands`).
      optimizer: any optax transformation (default ``optax.lbfgs()``, with its line search, on z).
      progress: ``progress(iteration, cost)``, called from inside the loop (``jax.debug.callback``)
        after every iteration, e.g. to drive a progress bar; None for none.
    """
    opt = optax.with_extra_args_support(optimizer if optimizer is not None else optax.lbfgs())

    def loss(z):
        us = to_command(p, z)
        return trajectory_cost(p, simulate_commands(model, params, p, us), us, stage_terms, terminal_terms)

    z0 = from_command(p, us0)
    z, hist = _minimise(opt, loss, z0, iterations, progress)
    us = to_command(p, z)
    xs = simulate_commands(model, params, p, us)
    converged, its = _convergence(hist, tol)
    return Solution(us, xs, hist, loss(z), converged, its, jnp.zeros((), xs.dtype))


def straight_line_states(p: Problem) -> Array:
    """(T+1, 17): positions on the straight line from ``x0`` to the goal, level, at the mean velocity."""
    s = jnp.linspace(0.0, 1.0, p.horizon + 1)[:, None]
    pos = p.x0[None, 0:3] + s * (p.goal_pos - p.x0[0:3])[None, :]
    vel = jnp.broadcast_to(((p.goal_pos - p.x0[0:3]) / (p.horizon * p.dt))[None, :], pos.shape)
    rest = jnp.broadcast_to(p.x0[6:], (p.horizon + 1, p.x0.shape[0] - 6))
    return jnp.concatenate([pos, vel, rest], axis=-1)


def _minimise(
    opt: optax.GradientTransformationExtraArgs,
    loss: Callable,
    v0: Any,
    iterations: int,
    progress: Optional[Callable] = None,
    offset: Any = 0,
) -> tuple[Any, Array]:
    """``iterations`` steps of ``opt`` on ``loss`` (lax.scan); the best iterate and the cost history.

    Line-search optimisers (``optax.lbfgs``) get ``value``, ``grad`` and ``value_fn``; others ignore them.
    ``progress(offset + k, cost)`` is called after step k when given.
    """
    stores_value = optax.tree_utils.tree_get(opt.init(v0), "value", default=None) is not None
    vg = optax.value_and_grad_from_state(loss) if stores_value else (lambda v, state: jax.value_and_grad(loss)(v))

    def body(carry, k):
        v, s, best_v, best = carry
        val, g = vg(v, state=s)
        if progress is not None:
            jax.debug.callback(progress, offset + k, val)
        better = val < best
        best_v = jax.tree.map(lambda a, b: jnp.where(better, a, b), v, best_v)
        best = jnp.minimum(val, best)
        upd, s = opt.update(g, s, v, value=val, grad=g, value_fn=loss)
        return (optax.apply_updates(v, upd), s, best_v, best), val

    init = (v0, opt.init(v0), v0, jnp.asarray(jnp.inf, jax.tree.leaves(v0)[0].dtype))
    (v, _, best_v, best), hist = jax.lax.scan(body, init, jnp.arange(iterations))
    final = loss(v)
    return jax.tree.map(lambda a, b: jnp.where(final < best, a, b), v, best_v), hist


def multiple_shooting(
    model: Model,
    params: Params,
    p: Problem,
    us0: Array,
    *,
    segments: int = 5,
    iterations: int = 300,
    inner: int = 100,
    rho: float = 10.0,
    rho_growth: float = 3.0,
    optimizer: Optional[optax.GradientTransformation] = None,
    tol: float = 1e-6,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
    states0: Optional[Array] = None,
    progress: Optional[Callable] = None,
) -> Solution:
    """Multiple shooting: ``segments`` equal pieces, each from its own (optimised) start state.

    Continuity ``x_end(segment k) = x_start(segment k+1)`` is enforced by an
    augmented Lagrangian: multipliers updated every ``inner`` optimiser steps,
    the penalty starting at ``rho`` and growing by ``rho_growth`` each time. Segments are simulated in parallel with ``vmap``. The
    horizon must be a multiple of ``segments``. ``states0`` (T+1, 17) seeds the
    segment starts (default: the rollout of ``us0``); a guess that already
    reaches the goal (:func:`straight_line_states`) is what lets multiple
    shooting spread the goal's pull over all segments at once. The returned
    states are the optimised segments stitched together and ``Solution.defect``
    the largest continuity defect left, in units of 1 cm, 1 cm/s, 1e-3
    (quaternion), 0.01 rad/s and 0.1 % of the hover command: a quadrotor is
    open-loop unstable, so replaying the commands from ``x0`` amplifies even
    small defects; fly the result with feedback (:func:`tracking_gains`).
    ``progress(step, cost)`` is called after every inner step (``max(1, iterations // inner) * inner``
    in all), as in :func:`shooting`.
    """
    T = p.horizon
    if T % segments:
        raise ValueError(f"horizon {T} is not a multiple of segments = {segments}")
    L = T // segments
    opt = optax.with_extra_args_support(optimizer if optimizer is not None else optax.lbfgs())
    n = model.num_rotors

    def seg_roll(x0, us):
        traj = rollout(model, params, vec_to_state(x0, n), us, p.dt)
        return jnp.concatenate([x0[None], state_to_vec(traj)], axis=0)  # (L+1, 17)

    # Segment starts and defects in units of the precision that matters: 1 cm, 1 cm/s, 1e-3 (quaternion),
    # 0.01 rad/s, 0.1 % of the hover command.
    scale = jnp.concatenate(
        [jnp.full((6,), 1e-2), jnp.full((4,), 1e-3), jnp.full((3,), 1e-2), jnp.full((n,), 1e-3) * p.u_hover]
    ).astype(p.x0.dtype)

    def parts(v):
        z, s_scaled = v
        s = s_scaled * scale[None, :]
        us = to_command(p, z)
        starts = jnp.concatenate([p.x0[None], s], axis=0)
        xs = jax.vmap(seg_roll)(starts, us.reshape(segments, L, n))  # (S, L+1, 17)
        defects = (xs[:-1, -1] - s) / scale[None, :]
        full = jnp.concatenate([xs[:, :-1].reshape(T, -1), xs[-1, -1:]], axis=0)
        return us, full, defects

    def lagrangian(v, lam, r):
        us, full, d = parts(v)
        cost = trajectory_cost(p, full, us, stage_terms, terminal_terms)
        return cost + jnp.sum(lam * d) + 0.5 * r * jnp.sum(d * d)

    x_init = simulate_commands(model, params, p, us0) if states0 is None else states0
    v0 = (from_command(p, us0), x_init[L:T:L] / scale[None, :])
    lam0 = jnp.zeros_like(v0[1])

    def outer(carry, j):
        v, lam, r = carry
        v, costs = _minimise(opt, lambda w: lagrangian(w, lam, r), v, inner, progress, j * inner)
        _, _, d = parts(v)
        return (v, lam + r * d, jnp.minimum(r * rho_growth, 1e6)), costs

    (v, _, _), hist = jax.lax.scan(
        outer, (v0, lam0, jnp.asarray(rho, p.x0.dtype)), jnp.arange(max(1, iterations // inner))
    )
    hist = hist.reshape(-1)
    us, xs, d = parts(v)
    cost = trajectory_cost(p, xs, us, stage_terms, terminal_terms)
    converged, its = _convergence(hist, tol)
    # Largest defect in units of `scale` (1 = 1 cm, 1 cm/s, 1e-3 of quaternion, 0.01 rad/s, 0.1 % of hover).
    return Solution(us, xs, hist, cost, converged, its, jnp.max(jnp.abs(d), initial=0.0))


# --------------------------------------------------------------------------
# iLQR
# --------------------------------------------------------------------------


def ilqr(
    model: Model,
    params: Params,
    p: Problem,
    us0: Array,
    *,
    iterations: int = 100,
    tol: float = 1e-6,
    mu0: float = 1e-2,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
    progress: Optional[Callable] = None,
) -> tuple[Solution, Array, Array]:
    """Iterative LQR on the reparameterised commands.

    Linearises the discrete step (``jax.jacfwd``) and takes the exact
    gradient and Hessian of the costs along the current trajectory, solves the
    time-varying LQR backward pass with ``Q_zz + mu I`` (``mu`` raised when a
    step fails, lowered when it succeeds), and tries step sizes
    1, 1/2, ..., 1/64 in parallel, keeping the best one that lowers the cost.
    ``progress(iteration, cost)``, when given, is called from inside the loop
    (``jax.debug.callback``) after every iteration (a progress bar).

    Returns:
      ``(solution, K, k)``: the feedback gains ``K`` (T, n, 17) and
      feed-forwards ``k`` (T, n) of the last backward pass, on ``z``; with
      :func:`to_command` they give the time-varying LQR tracker of
      :func:`quadjax.control.tvlqr`.
    """
    start, iteration, finish = _ilqr_machinery(model, params, p, tol, stage_terms, terminal_terms)

    def step(carry, it):
        carry = iteration(carry)
        if progress is not None:
            jax.debug.callback(progress, it, carry.cost)
        return carry, carry.cost

    state, hist = jax.lax.scan(step, start(us0, mu0), jnp.arange(iterations))
    return finish(state, hist)


class ILQRState(NamedTuple):
    """The iLQR loop's state between iterations (:func:`ilqr_start`, :func:`ilqr_continue`).

    Attributes:
      states: (T+1, 17) current trajectory. zs: (T, n) its reparameterised commands.
      cost: () its cost. mu: () regularisation. gains: (T, n, 17) and feedforward (T, n) of the
      last accepted backward pass. done: () converged. iterations: () iterations until convergence.
    """

    states: Array
    zs: Array
    cost: Array
    mu: Array
    gains: Array
    feedforward: Array
    done: Array
    iterations: Array


def ilqr_start(
    model: Model,
    params: Params,
    p: Problem,
    us0: Array,
    *,
    mu0: float = 1e-2,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
) -> ILQRState:
    """The state :func:`ilqr` starts from: ``ilqr(..., iterations=a + b)`` equals :func:`ilqr_continue`
    for ``a`` then ``b`` iterations from it, then :func:`ilqr_result` (each piece jits on its own: a
    loop in chunks, e.g. for a progress bar, with no host callback inside the compiled program)."""
    return _ilqr_machinery(model, params, p, 0.0, stage_terms, terminal_terms)[0](us0, mu0)


def ilqr_continue(
    model: Model,
    params: Params,
    p: Problem,
    state: ILQRState,
    iterations: int,
    *,
    tol: float = 1e-6,
    stage_terms: Sequence[Callable] = STAGE_TERMS,
    terminal_terms: Sequence[Callable] = TERMINAL_TERMS,
) -> tuple[ILQRState, Array]:
    """``iterations`` more iLQR iterations from ``state``: ``(state, cost after each)``."""
    iteration = _ilqr_machinery(model, params, p, tol, stage_terms, terminal_terms)[1]
    return jax.lax.scan(lambda c, _: _with_cost(iteration(c)), state, None, length=iterations)


def _with_cost(state: ILQRState) -> tuple[ILQRState, Array]:
    return state, state.cost


def ilqr_result(p: Problem, state: ILQRState, cost_history: Array) -> tuple[Solution, Array, Array]:
    """``(solution, K, k)`` as :func:`ilqr` returns them, from a state and the costs of its iterations."""
    sol = Solution(
        to_command(p, state.zs),
        state.states,
        cost_history,
        state.cost,
        state.done,
        state.iterations,
        jnp.zeros((), state.states.dtype),
    )
    return sol, state.gains, state.feedforward


def _ilqr_machinery(
    model: Model, params: Params, p: Problem, tol: float, stage_terms: Sequence[Callable], terminal_terms
) -> tuple[Callable, Callable, Callable]:
    """``(start(us0, mu0) -> state, iteration(state) -> state, finish(state, history))`` of iLQR on ``p``."""
    n = model.num_rotors
    T = p.horizon
    alphas = 0.5 ** jnp.arange(7.0)

    def f(x, z):
        return flat_step(model, params, x, to_command(p, z), p.dt)

    def l_stage(x, z, t):
        return sum(term(p, x, to_command(p, z), t) for term in stage_terms)

    def l_term(x):
        return sum(term(p, x) for term in terminal_terms)

    def forward(xs_ref, zs_ref, K, k, alpha):
        def body(x, inp):
            xr, zr, Kt, kt = inp
            z = zr + alpha * kt + Kt @ (x - xr)
            return f(x, z), (x, z)

        xT, (xs, zs) = jax.lax.scan(body, p.x0, (xs_ref[:-1], zs_ref, K, k))
        xs = jnp.concatenate([xs, xT[None]], axis=0)
        return xs, zs, total(xs, zs)

    def total(xs, zs):
        t = jnp.arange(T)
        return jnp.sum(jax.vmap(l_stage)(xs[:-1], zs, t)) + l_term(xs[-1])

    def backward(xs, zs, mu):
        t = jnp.arange(T)
        fx, fz = step_jacobians(model, params, p, xs, zs)
        lx, lz = jax.vmap(jax.grad(l_stage, argnums=(0, 1)))(xs[:-1], zs, t)
        hess = jax.vmap(jax.hessian(l_stage, argnums=(0, 1)))(xs[:-1], zs, t)
        lxx, lxz, lzz = hess[0][0], hess[0][1], hess[1][1]
        vx = jax.grad(l_term)(xs[-1])
        vxx = jax.hessian(l_term)(xs[-1])
        eye = jnp.eye(n, dtype=xs.dtype)

        def body(carry, inp):
            vx, vxx, ok = carry
            fxt, fzt, lxt, lzt, lxxt, lxzt, lzzt = inp
            qx = lxt + fxt.T @ vx
            qz = lzt + fzt.T @ vx
            qxx = lxxt + fxt.T @ vxx @ fxt
            qzz = lzzt + fzt.T @ vxx @ fzt
            qzx = lxzt.T + fzt.T @ vxx @ fxt
            qzz_r = 0.5 * (qzz + qzz.T) + mu * eye
            chol = jnp.linalg.cholesky(qzz_r)
            good = jnp.all(jnp.isfinite(chol))
            solve = lambda b: jax.scipy.linalg.cho_solve((chol, True), b)
            kt = -solve(qz)
            Kt = -solve(qzx)
            vx = qx + Kt.T @ qzz @ kt + Kt.T @ qz + qzx.T @ kt
            vxx = qxx + Kt.T @ qzz @ Kt + Kt.T @ qzx + qzx.T @ Kt
            vxx = 0.5 * (vxx + vxx.T)
            return (vx, vxx, ok & good), (Kt, kt)

        (_, _, ok), (K, k) = jax.lax.scan(
            body, (vx, vxx, jnp.asarray(True)), (fx, fz, lx, lz, lxx, lxz, lzz), reverse=True
        )
        return K, k, ok

    def start(us0, mu0):
        zs0 = from_command(p, us0)
        xs0 = simulate_commands(model, params, p, to_command(p, zs0))
        return ILQRState(
            xs0,
            zs0,
            total(xs0, zs0),
            jnp.asarray(mu0, xs0.dtype),
            jnp.zeros((T, n, xs0.shape[-1]), xs0.dtype),
            jnp.zeros((T, n), xs0.dtype),
            jnp.asarray(False),
            jnp.asarray(0),
        )

    def iteration(state):
        xs, zs, cost, mu, K_last, k_last, done, count = state
        K, k, ok = backward(xs, zs, mu)
        K = jnp.where(ok, K, 0.0)
        k = jnp.where(ok, k, 0.0)
        cand = jax.vmap(lambda a: forward(xs, zs, K, k, a))(alphas)
        costs = jnp.where(jnp.isfinite(cand[2]), cand[2], jnp.inf)
        i = jnp.argmin(costs)
        better = ok & (costs[i] < cost)
        xs = jnp.where(better, cand[0][i], xs)
        zs = jnp.where(better, cand[1][i], zs)
        rel = (cost - jnp.where(better, costs[i], cost)) / jnp.maximum(jnp.abs(cost), 1e-12)
        mu = jnp.clip(jnp.where(better, mu * 0.3, mu * 10.0), 1e-6, 1e10)
        # Converged: an accepted step that gains less than tol, or no step found even at mu = 1e10.
        done = done | (better & (rel < tol)) | (mu >= 1e10)
        count = count + jnp.where(done, 0, 1)
        K_last = jnp.where(better, K, K_last)
        k_last = jnp.where(better, k, k_last)
        cost = jnp.where(better, costs[i], cost)
        return ILQRState(xs, zs, cost, mu, K_last, k_last, done, count)

    def finish(state, hist):
        return ilqr_result(p, state, hist)

    return start, iteration, finish


def step_jacobians(model: Model, params: Params, p: Problem, xs: Array, zs: Array) -> tuple[Array, Array]:
    """``∂x_{t+1}/∂x_t`` (T, 17, 17) and ``∂x_{t+1}/∂z_t`` (T, 17, n) along states ``xs`` (T+1, 17), inputs ``zs``."""
    f = lambda x, z: flat_step(model, params, x, to_command(p, z), p.dt)
    return jax.vmap(jax.jacfwd(f, argnums=(0, 1)))(xs[:-1], zs)


def tracking_gains(
    model: Model,
    params: Params,
    p: Problem,
    states: Array,
    commands: Array,
    q: Optional[Array] = None,
    r: float = 1.0,
    terminal: float = 10.0,
) -> Array:
    """Time-varying LQR gains (T, n, 17) on ``z`` for tracking a trajectory: ``z = z̄ + K (x - x̄)``.

    A Riccati backward pass along the trajectory with the Jacobians of the
    step (``jax.jacfwd``) and a positive-definite tracking cost ``Σ dxᵀQdx +
    r |dz|²`` (``Q`` defaults to 100 on position, 10 on velocity and
    attitude, 1 on rates, 0 on rotor speeds; ``terminal`` scales ``Q`` at the
    end). Unlike the gains of the optimisation's own cost, whose Hessian can be
    indefinite (attitude terms), these are stabilising around the nominal.
    """
    n = model.num_rotors
    dtype = states.dtype
    qd = (
        jnp.asarray([100.0] * 3 + [10.0] * 3 + [10.0] * 4 + [1.0] * 3 + [0.0] * n, dtype)
        if q is None
        else jnp.asarray(q, dtype)
    )
    qm = jnp.diag(qd)
    fx, fz = step_jacobians(model, params, p, states, from_command(p, commands))
    rm = r * jnp.eye(n, dtype=dtype)

    def body(pm, ab):
        a, b = ab
        k = jnp.linalg.solve(rm + b.T @ pm @ b, b.T @ pm @ a)
        pm = qm + a.T @ pm @ (a - b @ k)
        return 0.5 * (pm + pm.T), -k

    _, gains = jax.lax.scan(body, terminal * qm, (fx, fz), reverse=True)
    return gains


# --------------------------------------------------------------------------
# Minimum snap and differential flatness
# --------------------------------------------------------------------------


class PiecewisePolynomial(NamedTuple):
    """Piecewise 7th-order polynomial in 3-D: ``coefs`` (M, 8, 3) in local time, ``times`` (M+1,)."""

    coefs: np.ndarray
    times: np.ndarray

    def __call__(self, t: Any, derivative: int = 0) -> np.ndarray:
        t = np.clip(np.asarray(t, float), self.times[0], self.times[-1])
        seg = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        tau = t - self.times[seg]
        out = np.zeros(t.shape + (3,))
        for i in range(derivative, 8):
            fac = math.factorial(i) / math.factorial(i - derivative)
            out += fac * (tau ** (i - derivative))[..., None] * self.coefs[seg, i]
        return out


def min_snap(waypoints: Any, times: Any) -> PiecewisePolynomial:
    """The minimum-snap path through ``waypoints`` (K, 3) at ``times`` (K,), at rest at both ends.

    Piecewise 7th-order polynomials, one per segment, minimising ``∫ |d⁴p/dt⁴|²``
    subject to passing through every waypoint, continuity of velocity,
    acceleration, jerk and snap at interior waypoints, and zero velocity,
    acceleration and jerk at the ends (Mellinger & Kumar 2011), solved as
    one equality-constrained QP (KKT system) per axis.
    """
    wp = np.asarray(waypoints, float)
    ts = np.asarray(times, float)
    if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2 or ts.shape != (wp.shape[0],):
        raise ValueError(f"min_snap: waypoints {wp.shape} and times {ts.shape}: expected (K, 3) and (K,), K >= 2")
    if np.any(np.diff(ts) <= 0):
        raise ValueError(f"min_snap: times {ts.tolist()} must increase")
    m = wp.shape[0] - 1
    nc = 8 * m

    def basis(tau, d):
        row = np.zeros(8)
        for i in range(d, 8):
            row[i] = math.factorial(i) / math.factorial(i - d) * tau ** (i - d)
        return row

    q = np.zeros((nc, nc))
    for s in range(m):
        h = ts[s + 1] - ts[s]
        for i in range(4, 8):
            for j in range(4, 8):
                ci = math.factorial(i) / math.factorial(i - 4)
                cj = math.factorial(j) / math.factorial(j - 4)
                q[8 * s + i, 8 * s + j] = ci * cj * h ** (i + j - 7) / (i + j - 7)
    rows, rhs = [], []

    def add(row, val):
        rows.append(row)
        rhs.append(val)

    for s in range(m):
        h = ts[s + 1] - ts[s]
        r = np.zeros(nc)
        r[8 * s : 8 * s + 8] = basis(0.0, 0)
        add(r, wp[s])
        r = np.zeros(nc)
        r[8 * s : 8 * s + 8] = basis(h, 0)
        add(r, wp[s + 1])
    for d in (1, 2, 3):
        r = np.zeros(nc)
        r[0:8] = basis(0.0, d)
        add(r, np.zeros(3))
        r = np.zeros(nc)
        r[8 * (m - 1) : 8 * m] = basis(ts[-1] - ts[-2], d)
        add(r, np.zeros(3))
    for s in range(m - 1):
        h = ts[s + 1] - ts[s]
        for d in (1, 2, 3, 4):
            r = np.zeros(nc)
            r[8 * s : 8 * s + 8] = basis(h, d)
            r[8 * (s + 1) : 8 * (s + 1) + 8] = -basis(0.0, d)
            add(r, np.zeros(3))
    a = np.asarray(rows)
    b = np.asarray(rhs)
    kkt = np.block([[2 * q, a.T], [a, np.zeros((a.shape[0], a.shape[0]))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros((nc, 3)), b]), rcond=None)[0]
    return PiecewisePolynomial(sol[:nc].reshape(m, 8, 3), ts)


def flat_states_and_commands(
    model: Model, params: Params, ref: Callable[[np.ndarray, int], np.ndarray], times: np.ndarray, yaw: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Differential flatness: states (N, 17) and rotor commands (N, n) that fly ``ref`` (yaw held).

    ``ref(t, d)`` gives the d-th derivative of the position (N, 3). Thrust and
    attitude from the acceleration, body rates from the jerk, angular
    acceleration by differentiating the rates numerically, torques from
    Euler's equations, rotor forces from the mixer, and the motor lag
    inverted (``u_cmd = u + tau u̇``).
    """
    g = float(params.gravity)
    m = float(params.mass)
    acc = ref(times, 2) + np.array([0.0, 0.0, g])
    jerk = ref(times, 3)
    thrust = m * np.linalg.norm(acc, axis=-1)
    zb = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=-1, keepdims=True)
    xb = np.cross(yb, zb)
    rmat = np.stack([xb, yb, zb], axis=-1)
    h = (m / thrust)[:, None] * (jerk - np.sum(zb * jerk, axis=-1, keepdims=True) * zb)
    omega = np.stack([-np.sum(h * yb, -1), np.sum(h * xb, -1), np.zeros_like(thrust)], axis=-1)
    omega_dot = np.gradient(omega, times, axis=0)
    inertia = np.asarray(params.inertia, float)
    torque = inertia * omega_dot + np.cross(omega, inertia * omega)
    mix = jax.vmap(lambda f, tq: control.mix(model, params, f, tq))
    u = np.asarray(mix(jnp.asarray(thrust, params.mass.dtype), jnp.asarray(torque, params.mass.dtype)))
    if model.motor_lag:
        u_cmd = u + float(params.tau_up) * np.gradient(u, times, axis=0)
    else:
        u_cmd = u
    u_cmd = np.clip(u_cmd, float(params.u_min), float(params.u_max))
    quat = np.asarray(rot.rotmat_to_quat(jnp.asarray(rmat)))
    states = np.concatenate([ref(times, 0), ref(times, 1), quat, omega, u], axis=-1)
    return states, u_cmd


def tracked_commands(model: Model, params: Params, p: Problem, poly: "PiecewisePolynomial", t0: float = 0.0) -> Array:
    """Commands (T, n) of the geometric controller tracking ``poly`` from ``p.x0`` at the problem's step.

    Flatness gives the reference's thrust, attitude and rates; closing the
    loop keeps the open-loop-unstable vehicle on it, so the commands are a
    warm start that stays near the reference for the whole horizon.
    """

    dt = float(p.dt)
    ts = t0 + dt * np.arange(p.horizon + 1)
    dtype = p.x0.dtype
    ref = control.Reference(
        pos=jnp.asarray(poly(ts), dtype),
        vel=jnp.asarray(poly(ts, 1), dtype),
        acc=jnp.asarray(poly(ts, 2), dtype),
        jerk=jnp.asarray(poly(ts, 3), dtype),
        yaw=jnp.zeros(len(ts), dtype),
    )
    at = lambda t: jax.tree.map(lambda a: a[jnp.clip(jnp.round(t / dt).astype(jnp.int32), 0, len(ts) - 1)], ref)
    gains = control.geometric_gains(dtype, kr=200.0, kw=25.0)  # tame enough for a 20 ms control period
    _, us = control.track(
        model, params, control.geometric(model, gains), at, vec_to_state(p.x0), dt, p.horizon, substeps=4
    )
    return us


# --------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------


#: The flip's terminal weight on the rotors at hover (:class:`Weights`' ``goal_rotor``): without it iLQR ends the
#: flip with the rotors at 85-90 % of hover and the last commands at 73-82 % of hover thrust, unequal left and
#: right, a state that the commands do not hold.
GOAL_ROTOR = 30.0


def task(name: str, model: Model, params: Params, **kw: Any) -> tuple[Problem, Array]:
    """A shipped task and its warm start: ``"goto"``, ``"waypoints"`` or ``"flip"``.

    * goto: rest to rest, from hover at (0, 0, 1) to ``goal`` (default (1, 0.5, 1.5)) in ``duration`` s.
    * waypoints: a course through ``points`` at ``times`` (default a 1 m square, 4 s), ending at rest;
      warm start: the commands of the geometric controller flying the minimum-snap path
      (:func:`tracked_commands`; open-loop flatness commands diverge over seconds).
    * flip: a 360° roll from hover at (0, 0, 1), ending in hover at the same place (1.5 s, dt 0.01).
      Attitude waypoints at 0°, 90°, 180°, 270° and 360° of roll, ``flip_time`` apart around
      ``t_flip``, fix the direction and make it exactly one turn.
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
    raise ValueError(f"task = {name!r}, expected 'goto', 'waypoints' or 'flip'")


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


SOLVERS = ("ilqr", "shooting", "multiple_shooting")


def solve(
    model: Model, params: Params, p: Problem, us0: Array, solver: str = "ilqr", iterations: int = 100, **options: Any
) -> Solution:
    """One of :data:`SOLVERS` by name, with its keyword ``options``; jit it (static ``solver``) or ``vmap`` it."""
    if solver == "ilqr":
        return ilqr(model, params, p, us0, iterations=iterations, **options)[0]
    if solver == "shooting":
        return shooting(model, params, p, us0, iterations=iterations, **options)
    if solver == "multiple_shooting":
        return multiple_shooting(model, params, p, us0, iterations=iterations, **options)
    raise ValueError(f"solver = {solver!r}, expected one of {SOLVERS}")
