"""Weighted nonlinear least squares, the way :func:`quadjax.sysid.identification.identify` runs it.

Three pieces, each usable and tested on its own (``tests/test_least_squares.py``):

- :class:`WeightedResiduals`: the objective. Residual functions return a dict signal -> array
  of unweighted residuals (simulated − measured, leading axis the windows); each signal is
  divided by its noise level ``σ_s``, the RMS of its own residuals (the maximum-likelihood
  estimate for an unknown per-signal noise) unless the user fixed it.
- :func:`fit`: the stages, an optax optimiser on the mean squared weighted residual, then
  Levenberg–Marquardt, the noise levels re-estimated from its residuals, and
  Levenberg–Marquardt again with them.
- :func:`covariance`: Gauss–Newton and window-clustered sandwich covariances at the optimum,
  correlations and near-collinear groups (:class:`Uncertainty`).

Everything here works on numpy arrays (residuals and Jacobians come back from the jitted
simulation once per iteration); nothing is specific to quadrotors.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Callable, Mapping, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

__all__ = [
    "FitResult",
    "Uncertainty",
    "WeightedResiduals",
    "covariance",
    "eigh",
    "fit",
    "levenberg_marquardt",
    "pseudo_inverse",
]

Array = jax.Array


class WeightedResiduals:
    """The weighted residual vector ``r(θ)`` of every signal, stacked, and its Jacobian, as numpy.

    Args:
      residuals: ``θ -> {signal: (W, ...) array}``, unweighted residuals.
      linearise: ``θ -> (residuals, jacobians)``, the jacobians shaped like the residuals with a
        trailing parameter axis.
      signals: the signals to stack, in order.
      noise: signal -> fixed noise level (kept by :meth:`reweight`); the others are estimated.

    Attributes:
      sigma: signal -> the noise level dividing its residuals (set by :meth:`reweight`).
      nonfinite: indices of parameters whose sensitivity overflowed in some :meth:`linearise`
        (their Jacobian column is zeroed, so no step is taken along them).
    """

    def __init__(
        self,
        residuals: Callable[[Array], dict],
        linearise: Callable[[Array], tuple[dict, dict]],
        signals: Sequence[str],
        noise: Optional[Mapping[str, float]] = None,
    ):
        self.residuals = residuals
        self._linearise = linearise
        self.signals = list(signals)
        self.noise = dict(noise or {})
        self.sigma = {s: float(self.noise.get(s, 1.0)) for s in self.signals}
        self.nonfinite: set[int] = set()

    def reweight(self, res: dict) -> dict:
        """Noise levels from unweighted residuals ``res``: each signal's RMS (floored at 1e-12), or its fixed value."""
        self.sigma = {
            s: float(self.noise[s])
            if s in self.noise
            else max(float(np.sqrt(np.mean(np.asarray(res[s], float) ** 2))), 1e-12)
            for s in self.signals
        }
        return self.sigma

    def flat(self, res: dict) -> np.ndarray:
        """Weighted residuals stacked signal by signal, each in (window, sample, channel) order."""
        return np.concatenate([np.asarray(res[s], float).reshape(-1) / self.sigma[s] for s in self.signals])

    def block_sizes(self, res: dict) -> list[int]:
        """Residuals per window of each signal (for :func:`covariance`)."""
        return [int(np.prod(np.shape(res[s])[1:])) for s in self.signals]

    def linearise(self, theta: Array) -> tuple[np.ndarray, np.ndarray]:
        """``(r, J)`` at ``θ``: (N,) weighted residuals and their (N, p) Jacobian."""
        res, jac = self._linearise(theta)
        p = int(np.shape(theta)[0])
        r = self.flat(res)
        j = np.concatenate([np.asarray(jac[s], float).reshape(-1, p) / self.sigma[s] for s in self.signals])
        bad = ~np.isfinite(j).all(axis=0)
        if bad.any():
            self.nonfinite.update(int(i) for i in np.flatnonzero(bad))
            j = np.where(np.isfinite(j), j, 0.0)
        return r, j

    def cost(self, theta: Array) -> float:
        """``½|r(θ)|²`` (infinite for a trial step that diverges)."""
        r = self.flat(self.residuals(theta))
        with np.errstate(over="ignore", invalid="ignore"):
            c = 0.5 * float(r @ r)
        return c if math.isfinite(c) else math.inf


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` returns.

    Attributes:
      theta: the parameters at the end.
      converged: the last Levenberg–Marquardt stage met its tolerance (or found no descent left).
      iterations: Levenberg–Marquardt iterations over both stages.
      history: the cost after every accepted step (the optax stage's, then each LM stage's; the scale
        changes where the noise levels are re-estimated).
      sigma: the final noise levels.
    """

    theta: Array
    converged: bool
    iterations: int
    history: list
    sigma: dict


def fit(
    objective: WeightedResiduals,
    theta: Array,
    *,
    optimizer: Optional[optax.GradientTransformation] = None,
    optax_steps: int = 20,
    max_iterations: int = 50,
    tol: float = 1e-9,
    reweight: bool = True,
    progress: bool = False,
    desc: str = "fit",
) -> FitResult:
    """Minimise ``½|r(θ)|²`` from ``θ``: optax, then Levenberg–Marquardt, re-weight, Levenberg–Marquardt.

    Stage 1: ``optax_steps`` steps of ``optimizer`` (default ``optax.adam(0.02)``) on the mean squared
    weighted residual, gradient ``Jᵀr / N``; it stops early once the cost changes by less than 1e-4
    over five steps and keeps the best point it saw. Stage 2: :func:`levenberg_marquardt`; with
    ``reweight``, the noise levels are then re-estimated from its residuals
    (:meth:`WeightedResiduals.reweight`) and a second Levenberg–Marquardt stage refines the fit.
    The progress bar (stderr, with ``progress``) counts the iterations that really run.
    """
    bar = tqdm(
        total=optax_steps + (2 if reweight else 1) * max_iterations,
        desc=desc,
        file=sys.stderr,
        leave=False,
        disable=not progress,
    )
    history: list[float] = []
    opt = optimizer if optimizer is not None else optax.adam(0.02)
    if optax_steps:
        state = opt.init(theta)
        best = (math.inf, theta)
        for k in range(optax_steps):
            r, jac = objective.linearise(theta)
            with np.errstate(over="ignore", invalid="ignore"):
                val = 0.5 * float(r @ r) / r.size
            if not math.isfinite(val):
                break
            if val < best[0]:
                best = (val, theta)
            history.append(val * r.size)
            _tick(bar, f"optax {k + 1}/{optax_steps} cost {val * r.size:.6g}")
            g = jnp.asarray(jac.T @ r / r.size, theta.dtype)
            upd, state = opt.update(g, state, theta)
            theta = optax.apply_updates(theta, upd)
            if k >= 5 and abs(history[-5] - history[-1]) <= 1e-4 * history[-1]:
                break
        theta = best[1]
    rounds = 2 if reweight else 1
    _retotal(bar, rounds * max_iterations)  # a stage that stops early shortens the bar: it ends at its total
    converged, iterations = False, 0
    for rnd in range(rounds):
        if rnd == 1:
            objective.reweight(objective.residuals(theta))
        label = "LM" if rnd == 0 else "LM, noise re-weighted,"  # the cost's scale changes with the weights
        theta, converged, it, hist = levenberg_marquardt(
            objective.linearise, objective.cost, theta, max_iterations, tol, bar, label
        )
        iterations += it
        history.extend(hist)
        _retotal(bar, max_iterations if rnd < rounds - 1 else 0)
    bar.close()
    return FitResult(theta, converged, iterations, history, dict(objective.sigma))


def levenberg_marquardt(
    linearise: Callable,
    cost_at: Callable,
    theta: Array,
    max_iterations: int,
    tol: float,
    bar: Optional[tqdm] = None,
    label: str = "LM",
) -> tuple[Array, bool, int, list]:
    """Minimise ½|r(θ)|² by Levenberg–Marquardt with Marquardt's diagonal scaling.

    ``linearise(θ) -> (r, J)`` as numpy arrays, ``cost_at(θ) -> ½|r|²``. Stops when the scaled
    gradient, the relative cost decrease or the step falls below ``tol`` (``converged`` True), when
    no damping up to 1e12 times the start finds a descent (True: none left at working precision), or
    after ``max_iterations`` (False). Returns ``(θ, converged, iterations, cost history)``.
    """
    lam = 1e-3
    r, jac = linearise(theta)
    cost = 0.5 * float(r @ r)
    hist = [cost]
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        jtj, g = jac.T @ jac, jac.T @ r
        diag = np.maximum(np.diag(jtj), 1e-12 * max(float(np.max(np.diag(jtj))), 1e-300))
        if np.max(np.abs(g) / np.sqrt(diag)) <= tol * max(math.sqrt(2.0 * cost), 1e-300):
            converged = True
            break
        improved = False
        for _ in range(12):
            a = jtj + lam * np.diag(diag)
            try:
                delta = -np.linalg.solve(a, g)
            except np.linalg.LinAlgError:  # singular even with damping: the least-norm step, else more damping
                try:
                    delta = -np.linalg.lstsq(a, g, rcond=None)[0]
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
            cand = theta + jnp.asarray(delta, theta.dtype)
            c_new = cost_at(cand)
            if math.isfinite(c_new) and c_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            converged = True  # no descent left at working precision
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        theta, cost = cand, c_new
        lam = max(lam / 10.0, 1e-9)
        hist.append(cost)
        if bar is not None:
            _tick(bar, f"{label} {it} cost {cost:.6g} lambda {lam:.1e}")
        if rel < tol or np.max(np.abs(delta)) < 1e-9:
            converged = True
            break
        r, jac = linearise(theta)
    return theta, converged, it, hist


@dataclasses.dataclass
class Uncertainty:
    """Covariance of the parameters at the optimum (:func:`covariance`).

    Attributes:
      cov: (p, p) Gauss–Newton covariance ``s² (JᵀJ)⁺`` with ``s²`` the weighted residual variance.
      cov_robust: (p, p) window-clustered sandwich ``B (Σ_w g_w g_wᵀ) B · W/(W−1)``, ``B = (JᵀJ)⁺``,
        ``g_w = J_wᵀ r_w``: allows residuals correlated within a window (vibration, model error).
      std, std_robust: (p,) square roots of their diagonals.
      corr: (p, p) correlation matrix of ``cov`` (0 for a parameter the data do not move).
      collinear: parameter index -> the others in a near-collinear group with it: a direction of
        ``corr`` with eigenvalue below ``1 - poor_correlation`` weighting both by more than 0.3.
    """

    cov: np.ndarray
    cov_robust: np.ndarray
    std: np.ndarray
    std_robust: np.ndarray
    corr: np.ndarray
    collinear: dict


def covariance(
    r: np.ndarray,
    jac: np.ndarray,
    num_windows: int,
    block_sizes: Sequence[int],
    names: Sequence[str],
    notes: list,
    *,
    poor_correlation: float = 0.99,
) -> Uncertainty:
    """Standard errors and correlations from weighted residuals ``r`` (N,) and their Jacobian ``jac`` (N, p).

    ``r`` and ``jac`` are blocks per signal, each ordered (window, sample, channel) over ``num_windows``
    windows, ``block_sizes[k]`` residuals per window in signal block k, as :class:`WeightedResiduals`
    stacks them. A singular ``JᵀJ`` is pseudo-inverted, with a note naming the parameters the data do not see.
    """
    p = jac.shape[1]
    dof = max(r.size - p, 1)
    s2 = float(r @ r) / dof
    jtj = jac.T @ jac
    bread = pseudo_inverse(jtj, names, notes)
    cov = s2 * bread
    eig, vecs = eigh(jtj)
    if eig[0] <= 1e-10 * max(eig[-1], 1e-300):
        vec = vecs[:, 0]
        involved = [names[i] for i in np.argsort(-np.abs(vec)) if abs(vec[i]) > 0.3]
        rounding = 100 * np.finfo(jtj.dtype).eps * max(eig[-1], 1e-300)  # eigh's error on a symmetric matrix
        how = (
            "singular to rounding (its smallest eigenvalue within 100 eps of the largest"
            if abs(eig[0]) <= rounding
            else f"nearly singular (its smallest eigenvalue {eig[0] / eig[-1]:.2g} times the largest"
        )
        notes.append(
            f"the information matrix is {how}, {eig[-1]:.3g}): "
            f"the data do not see a combination of {', '.join(involved)}"
        )
    # Window-clustered sandwich: g_w = J_wᵀ r_w summed over each window's residuals in every signal block.
    if sum(block_sizes) * num_windows != r.size:
        raise ValueError(
            f"covariance: {r.size} residuals, but {num_windows} windows of {list(block_sizes)} per signal "
            f"make {sum(block_sizes) * num_windows}"
        )
    g_w = np.zeros((num_windows, p))
    off = 0
    for m in block_sizes:
        n = num_windows * m
        g_w += np.einsum(
            "wm,wmp->wp", r[off : off + n].reshape(num_windows, m), jac[off : off + n].reshape(num_windows, m, p)
        )
        off += n
    meat = g_w.T @ g_w
    cov_robust = bread @ meat @ bread * num_windows / max(num_windows - 1, 1)
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    std_robust = np.sqrt(np.clip(np.diag(cov_robust), 0, None))
    d = np.where(std > 1e-12, std, np.inf)  # a parameter the data do not move has no correlation
    corr = np.nan_to_num(np.clip(cov / np.outer(d, d), -1.0, 1.0), nan=0.0)
    np.fill_diagonal(corr, 1.0)
    # Near-collinear groups: a direction of the correlation matrix with eigenvalue below 1 - r (for two
    # parameters exactly |correlation| > r) is a combination the data barely see; the parameters with weight
    # in it are poorly identified together even when no single pairwise correlation passes r (a centre-of-mass
    # offset and the roll/pitch pattern of the motor scales, in hover).
    collinear: dict[int, list[int]] = {}
    c_eig, c_vec = eigh(corr)
    for k in np.flatnonzero(c_eig < 1.0 - poor_correlation):
        group = [int(i) for i in np.flatnonzero(np.abs(c_vec[:, k]) > 0.3)]
        if len(group) > 1:
            for i in group:
                collinear.setdefault(i, sorted(set(collinear.get(i, [])) | set(group) - {i}))
    return Uncertainty(cov, cov_robust, std, std_robust, corr, collinear)


def pseudo_inverse(a: np.ndarray, names: Sequence[str], notes: list) -> np.ndarray:
    """Moore–Penrose inverse of a symmetric information matrix; never a bare LinAlgError.

    Falls back from the SVD to a symmetric eigendecomposition; where both fail
    (non-finite entries), the parameters involved get infinite variance and a note.
    """
    bad = ~np.isfinite(a).all(axis=0)
    if bad.any():
        notes.append(
            f"the information matrix is not finite for {[names[i] for i in np.flatnonzero(bad)]}: "
            f"their standard errors are unknown (reported as infinite)"
        )
        out = np.full_like(a, np.inf)
        good = np.flatnonzero(~bad)
        out[np.ix_(good, good)] = pseudo_inverse(a[np.ix_(good, good)], [names[i] for i in good], notes)
        return out
    try:
        return np.linalg.pinv(a)
    except np.linalg.LinAlgError:
        w, v = eigh(a)
        keep = w > 1e-12 * max(float(w[-1]), 1e-300)
        notes.append("the SVD of the information matrix did not converge; standard errors from its eigendecomposition")
        return (v[:, keep] / w[keep]) @ v[:, keep].T


def eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and vectors of a symmetric matrix; non-finite entries read as 0, failures give zeros."""
    a = np.where(np.isfinite(a), a, 0.0)
    try:
        return np.linalg.eigh(a)
    except np.linalg.LinAlgError:
        return np.zeros(a.shape[0]), np.eye(a.shape[0])


def _retotal(bar: tqdm, remaining: int) -> None:
    """Set the bar's total to what is done plus what may still come."""
    bar.total = bar.n + remaining
    bar.refresh()


def _tick(bar: tqdm, text: str) -> None:
    """Advance the progress bar by one iteration, showing ``text``."""
    bar.set_postfix_str(text, refresh=False)
    bar.update(1)
