"""Solvers: direct single shooting, multiple shooting (augmented Lagrangian) and iLQR; :func:`solve` picks one
by name."""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadjax.linearize import flat_step, from_command, state_to_vec, to_command, vec_to_state
from quadjax.model import Model
from quadjax.params import Params
from quadjax.simulation import rollout
from quadjax.trajopt.costs import STAGE_TERMS, TERMINAL_TERMS, simulate_commands, trajectory_cost
from quadjax.trajopt.problems import Problem, Solution, convergence

__all__ = [
    "ILQRState",
    "SOLVERS",
    "ilqr",
    "ilqr_continue",
    "ilqr_result",
    "ilqr_start",
    "multiple_shooting",
    "shooting",
    "solve",
    "step_jacobians",
    "straight_line_states",
    "tracking_gains",
]

Array = jax.Array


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
    converged, its = convergence(hist, tol)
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
    converged, its = convergence(hist, tol)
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


SOLVERS = ("ilqr", "shooting", "multiple_shooting")


def solve(
    model: Model, params: Params, p: Problem, us0: Array, solver: str = "ilqr", iterations: int = 100, **options: Any
) -> Solution:
    """One of :data:`SOLVERS` by name, with its keyword ``options``, compiled once per model, solver, iterations,
    option values and problem shapes: a second call with new problem data (a goal, a warm start, parameters) of
    the same shapes reuses the program. Array options (``states0``) are traced, the others (``tol``, ``segments``,
    an optax ``optimizer``, ``stage_terms``, a ``progress`` callback) are part of the compiled program. ``vmap``
    it over a batch of problems, or call it inside your own ``jit``."""
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r}, expected one of {SOLVERS}")
    fixed, traced = [], {}
    for k, v in sorted(options.items()):
        if _has_arrays(v):
            traced[k] = v
            continue
        v = tuple(v) if isinstance(v, list) else v
        try:
            hash(v)
        except TypeError:
            raise ValueError(
                f"{solver}: option {k} = {v!r} is neither an array nor hashable; expected an array, a number, a "
                f"tuple or a function"
            ) from None
        fixed.append((k, v))
    return _solve_compiled(model, params, p, us0, solver, iterations, tuple(fixed), traced)


def _has_arrays(value: Any) -> bool:
    """Whether an option holds arrays (traced into the compiled solve) rather than settings (compiled in)."""
    return any(isinstance(leaf, (jax.Array, np.ndarray)) for leaf in jax.tree.leaves(value))


@functools.partial(jax.jit, static_argnames=("model", "solver", "iterations", "fixed"))
def _solve_compiled(
    model: Model, params: Params, p: Problem, us0: Array, solver: str, iterations: int, fixed: tuple, traced: dict
) -> Solution:
    options = {**dict(fixed), **traced}
    if solver == "ilqr":
        return ilqr(model, params, p, us0, iterations=iterations, **options)[0]
    if solver == "shooting":
        return shooting(model, params, p, us0, iterations=iterations, **options)
    return multiple_shooting(model, params, p, us0, iterations=iterations, **options)
