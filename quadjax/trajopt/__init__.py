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

from quadjax.linearize import flat_step, state_to_vec, vec_to_state
from quadjax.trajopt import costs, flatness, problems, solvers, tasks
from quadjax.trajopt.costs import (
    STAGE_TERMS,
    TERMINAL_TERMS,
    TOUCHDOWN_BAND,
    effort_cost,
    final_command_cost,
    goal_cost,
    rate_limit_cost,
    running_pos_cost,
    simulate_commands,
    smooth_cost,
    tilt_limit_cost,
    touchdown_cost,
    trajectory_cost,
    waypoint_cost,
)
from quadjax.trajopt.flatness import (
    PiecewisePolynomial,
    flat_states_and_commands,
    min_snap,
    tracked_commands,
)
from quadjax.trajopt.problems import (
    Problem,
    Solution,
    Weights,
    convergence,
    hold_after,
    problem,
    touchdown,
    violations,
    weights,
)
from quadjax.trajopt.solvers import (
    SOLVERS,
    ILQRState,
    ilqr,
    ilqr_continue,
    ilqr_result,
    ilqr_start,
    multiple_shooting,
    shooting,
    solve,
    step_jacobians,
    straight_line_states,
    tracking_gains,
)
from quadjax.trajopt.tasks import (
    GOAL_ROTOR,
    LAND_GROUND,
    flip_warm_start,
    task,
)

__all__ = [
    "GOAL_ROTOR",
    "LAND_GROUND",
    "ILQRState",
    "PiecewisePolynomial",
    "Problem",
    "SOLVERS",
    "STAGE_TERMS",
    "Solution",
    "TERMINAL_TERMS",
    "Weights",
    "convergence",
    "costs",
    "effort_cost",
    "final_command_cost",
    "flat_states_and_commands",
    "flat_step",
    "flatness",
    "flip_warm_start",
    "goal_cost",
    "hold_after",
    "ilqr",
    "ilqr_continue",
    "ilqr_result",
    "ilqr_start",
    "min_snap",
    "multiple_shooting",
    "problem",
    "problems",
    "rate_limit_cost",
    "running_pos_cost",
    "shooting",
    "simulate_commands",
    "smooth_cost",
    "solve",
    "solvers",
    "state_to_vec",
    "step_jacobians",
    "straight_line_states",
    "task",
    "tasks",
    "tilt_limit_cost",
    "touchdown_cost",
    "TOUCHDOWN_BAND",
    "tracked_commands",
    "tracking_gains",
    "trajectory_cost",
    "vec_to_state",
    "touchdown",
    "violations",
    "waypoint_cost",
    "weights",
]
