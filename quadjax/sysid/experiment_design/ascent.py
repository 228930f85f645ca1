"""The search: :func:`design` ascends the D_s-optimality criterion of the reference's amplitudes with Adam,
then checks the whole flight against the limits and scales it down where it exceeds one."""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadjax.model import Model
from quadjax.params import Params, validate_params
from quadjax.sysid import identification as I
from quadjax.sysid.experiment_design.fisher import (
    DEFAULT_FIT,
    DEFAULT_INTEREST,
    figure8_standard_errors,
    fly,
    information,
    information_jit,
    marginal_information,
    standard_errors,
)
from quadjax.sysid.experiment_design.multisine import reference_at, yaw_rate_at
from quadjax.sysid.experiment_design.result import Design, Limits
from quadjax.sysid.synthetic import SensorNoise

__all__ = [
    "design",
]


def design(
    params: Params,
    *,
    duration: float = 20.0,
    fit: Sequence[str] = DEFAULT_FIT,
    interest: Sequence[str] = DEFAULT_INTEREST,
    limits: Limits = Limits(),
    model: Optional[Model] = None,
    rate: float = 500.0,
    window: float = 0.1,
    period: float = 6.0,
    ramp: float = 1.0,
    max_frequency: float = 2.0,
    noise: SensorNoise = SensorNoise(),
    centre: Sequence[float] = (0.0, 0.0, 1.0),
    steps: int = 150,
    learning_rate: float = 0.05,
    seed: int = 0,
    design_rate: float = 250.0,
    debug: bool = False,
) -> Design:
    """Design a position-and-yaw manoeuvre of ``duration`` s that maximises the information about ``interest``.

    Args:
      params: the nominal vehicle (what the identification will start from).
      duration: flight length (s), fades included.
      fit: the parameters the identification will fit (names of
        :data:`quadjax.sysid.identification.FITTABLE`, ``torque_bias``); those not in
        ``interest`` are nuisances.
      interest: the parameters the design is for.
      limits: see :class:`Limits`.
      rate: the log rate (Hz) the flight will be recorded at (the information
        grows with the number of samples).
      window: the identification's window (s).
      period: the multisine's period (s).
      ramp: its fade in and out (s).
      max_frequency: its highest harmonic (Hz).
      noise: sensor noise of the information (gyro and accelerometer).
      centre: (x, y, z) m, where the flight starts and ends in hover.
      steps: steps of the Adam ascent.
      learning_rate: its learning rate.
      seed: its random start.
      design_rate: the rate (Hz) at which the design's flight is simulated
        (lower than ``rate`` for speed; the information is rescaled).

    Raises:
      ValueError: a name that is not fittable, an interest that is not fitted,
        a duration shorter than two fades and one period, bad limits.
    """
    t_start = time.perf_counter()
    validate_params(params)
    model = Model() if model is None else model
    model, names, interest = _checked_names(params, model, fit, interest)
    K = _harmonics(duration, period, ramp, rate, design_rate, window, max_frequency)
    dtype = params.mass.dtype
    dt = 1.0 / design_rate
    centre_a = jnp.asarray(centre, dtype)
    a_max = float(params.gravity) * math.tan(math.radians(limits.tilt_deg))
    freqs = np.arange(1, K + 1) / period
    # Coefficient scales: a unit coefficient on every harmonic reaches about the limits.
    amp_pos = np.minimum(np.asarray(limits.box)[:, None], a_max / (2 * np.pi * freqs[None]) ** 2) / math.sqrt(K)
    amp_yaw = np.minimum(math.pi, limits.yaw_rate / (2 * np.pi * freqs)) / math.sqrt(K)
    amp = jnp.asarray(np.vstack([amp_pos, amp_yaw[None]])[..., None] * np.ones(2), dtype)  # (4, K, 2)
    # The ascent flies the fade-in and one period; the information of the period counts, scaled to the flight.
    t_sim = jnp.asarray(dt * np.arange(int(round((ramp + period) / dt)) + 1), dtype)
    skip = int(round(ramp / dt))
    repeats = (duration - 2 * ramp) / period * rate / design_rate
    plan = _Plan(
        model=model.replace(integrator="euler"),
        names=tuple(names),
        interest=interest,
        window_steps=int(round(window / dt)),
        noise=noise,
        limits=limits,
        skip=skip,
    )
    shape = dict(
        period=jnp.asarray(period, dtype),
        ramp=jnp.asarray(ramp, dtype),
        duration=jnp.asarray(duration, dtype),
        dt=jnp.asarray(dt, dtype),
        repeats=jnp.asarray(repeats, dtype),
    )
    rng = np.random.default_rng(seed)
    coef_raw = jnp.asarray(0.1 * rng.standard_normal((4, K, 2)), dtype)
    best = _ascent(plan, coef_raw, params, amp, t_sim, centre_a, shape, steps, learning_rate, debug)
    notes: list[str] = []
    if not math.isfinite(best[0]):
        raise FloatingPointError(
            "design: the criterion is not finite at the start; check the vehicle parameters "
            "(the nominal flight does not simulate)"
        )
    coef = np.asarray(best[1] * amp)

    t_all = jnp.asarray(dt * np.arange(int(round(duration / dt)) + 1), dtype)
    ref, states, cmds, coef = _within_limits(plan.replace(model=model), coef, params, t_all, centre_a, shape, notes)
    period_part = jax.tree.map(lambda x: x[skip : skip + len(t_sim)], (states, cmds))
    info = np.asarray(
        information_jit(
            model, tuple(names), plan.window_steps, noise, params, *period_part, shape["dt"], shape["repeats"]
        )
    )
    std = standard_errors(info, names)
    m = np.asarray(marginal_information(jnp.asarray(info), names, list(interest)))
    logdet = float(np.linalg.slogdet(m)[1])
    std8 = figure8_standard_errors(
        params,
        duration=duration,
        fit=fit,
        model=model,
        rate=rate,
        window=window,
        noise=noise,
        centre=centre,
        design_rate=design_rate,
    )
    peaks = _peaks(ref, states, cmds, coef, t_all, period, ramp, duration, centre_a, params)
    # Sample the reference at the log rate for the CSV.
    t_out = np.arange(int(round(duration * rate)) + 1) / rate
    r = reference_at(jnp.asarray(coef), jnp.asarray(t_out), period, ramp, duration, centre_a)
    yr = np.asarray(yaw_rate_at(jnp.asarray(coef), jnp.asarray(t_out), period, ramp, duration))
    return Design(
        t=t_out,
        pos=np.asarray(r.pos),
        vel=np.asarray(r.vel),
        acc=np.asarray(r.acc),
        yaw=np.asarray(r.yaw),
        yaw_rate=yr,
        std=std,
        std_figure8=std8,
        peaks=peaks,
        info_log_det=logdet,
        coefficients=coef,
        period=period,
        ramp=ramp,
        rate=rate,
        centre=tuple(float(c) for c in centre),
        fit=tuple(names),
        interest=interest,
        limits=limits,
        notes=notes,
        elapsed_s=time.perf_counter() - t_start,
    )


def _checked_names(params: Params, model: Model, fit: Sequence[str], interest: Sequence[str]) -> tuple:
    """The fitted names expanded and checked, the model with a centre of mass where one is fitted, and the
    interest, which must be among them."""
    names = I.expand_names(list(fit), model.num_rotors)
    for n in names:
        if n in (I.DELAY,) or n.startswith("acc_bias") or n in I.AERO or "[" in n:
            raise ValueError(
                f"design: fit name {n!r} is not supported (supported: inertia, C_F, C_M, thrust terms, "
                f"tau, drag, torque_bias, motor_scale)"
            )
        if I.nuisance_of(n) is None and I.motor_index(n) is None:
            I.get_value(params, n)  # raises a clear error for an unknown name
    if any(n in I.COM for n in names):
        model = model.replace(com_offset=True)
    if any(I.motor_index(n) is not None for n in names) and (float(params.thrust_const) or float(params.thrust_lin)):
        raise ValueError(
            "design: motor_scale needs the pure quadratic thrust law (F = C_F u^2), but the vehicle has "
            "thrust_const/thrust_lin; leave motor_scale out of --fit or start from a quadratic preset"
        )
    interest = tuple(interest)
    for n in interest:
        if n not in names:
            raise ValueError(f"design: interest {n!r} is not among the fitted parameters {names}")
    return model, names, interest


def _harmonics(duration, period, ramp, rate, design_rate, window, max_frequency) -> int:
    """The multisine's number of harmonics, after checking the flight's times and rates."""
    if not duration >= period + 2 * ramp:
        raise ValueError(
            f"duration = {duration!r} s: expected at least one period ({period} s) plus two fades ({ramp} s each)"
        )
    for name, v in (
        ("rate", rate),
        ("design_rate", design_rate),
        ("window", window),
        ("period", period),
        ("ramp", ramp),
        ("max_frequency", max_frequency),
    ):
        if not v > 0:
            raise ValueError(f"{name} = {v!r}: expected > 0")
    K = int(math.floor(max_frequency * period + 1e-9))
    if K < 1:
        raise ValueError(f"max_frequency = {max_frequency} Hz: below the period's fundamental {1 / period:.3g} Hz")
    return K


def _ascent(plan, coef_raw, params, amp, t_sim, centre_a, shape: dict, steps: int, learning_rate: float, debug):
    """Adam on the criterion: the best (value, raw coefficients) of ``steps`` steps, or of those before the
    criterion stopped being finite."""
    opt = optax.adam(learning_rate)
    state = opt.init(coef_raw)
    best = (math.inf, coef_raw)
    for k in range(steps):
        (val, ld), g = _ascent_step(plan, coef_raw, params, amp, t_sim, centre_a, **shape)
        if debug:
            print(f"step {k}: objective {float(val):.4g}, log det {float(ld):.4g}, |g| {float(jnp.linalg.norm(g)):.3g}")
        if not np.isfinite(float(val)):
            break
        if float(val) < best[0]:
            best = (float(val), coef_raw)
        upd, state = opt.update(g, state)
        coef_raw = optax.apply_updates(coef_raw, upd)
    return best


def _within_limits(check, coef, params, t_all, centre_a, shape: dict, notes: list) -> tuple:
    """The whole flight with the model itself, checked against the limits and scaled down (7 % a time) where it
    exceeds one: its reference, states and commands, and the coefficients flown."""
    dtype = params.mass.dtype
    factor = 1.0
    binding: list[str] = []
    for _ in range(30):
        ref, states, cmds, worst = _whole_flight(
            check, jnp.asarray(coef * factor, dtype), params, t_all, centre_a, **shape
        )
        worst = {k: float(v) for k, v in worst.items()}
        binding = binding or [k for k, v in worst.items() if v > 0.0]
        if max(worst.values()) <= 0.0:
            break
        factor *= 0.93
    else:
        raise RuntimeError(
            f"design: no scaling of the manoeuvre keeps within the limits ({worst}); "
            f"relax the limits or check the vehicle parameters"
        )
    if factor < 1.0:
        notes.append(
            f"amplitudes scaled by {factor:.2f} after the ascent: at full amplitude the whole flight "
            f"exceeded the {', '.join(binding)} limit{'s' if len(binding) > 1 else ''}"
        )
    coef = coef * factor
    return ref, states, cmds, coef


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The static part of a design (hashable: the jitted ascent is compiled once per plan and shapes)."""

    model: Model
    names: tuple
    interest: tuple
    window_steps: int
    noise: SensorNoise
    limits: Limits
    skip: int

    def replace(self, **changes: Any) -> "_Plan":
        return dataclasses.replace(self, **changes)


def _command_band(params: Params, limits: Limits) -> tuple:
    span = params.u_max - params.u_min
    return params.u_min + limits.command[0] * span, params.u_min + limits.command[1] * span, span


@functools.partial(jax.jit, static_argnums=0)
def _ascent_step(plan: _Plan, coef_raw, params, amp, t_sim, centre, *, period, ramp, duration, dt, repeats):
    """Value (minus log det plus penalties), log det, and the gradient with respect to the raw coefficients."""

    def objective(c_raw):
        coef = c_raw * amp
        ref = reference_at(coef, t_sim, period, ramp, duration, centre)
        states, cmds = fly(plan.model, params, ref, dt)
        s = plan.skip
        info = information(
            plan.model,
            params,
            jax.tree.map(lambda x: x[s:], states),
            cmds[s:],
            dt,
            plan.names,
            plan.window_steps * dt,
            plan.noise,
            scale=repeats,
            window_steps=plan.window_steps,
        )
        m = marginal_information(info, plan.names, plan.interest)
        _, logdet = jnp.linalg.slogdet(m + 1e-12 * jnp.trace(m) * jnp.eye(m.shape[0], dtype=m.dtype))
        viol = _whole_violations(
            ref,
            states,
            cmds,
            coef,
            t_sim,
            period,
            ramp,
            duration,
            centre,
            plan.limits,
            params.gravity,
            *_command_band(params, plan.limits),
        )
        pen = sum(jnp.mean(jax.nn.relu(v) ** 2) + jnp.max(jax.nn.relu(v)) ** 2 for v in viol.values())
        return -logdet + 1e3 * pen, logdet

    return jax.value_and_grad(objective, has_aux=True)(coef_raw)


@functools.partial(jax.jit, static_argnums=0)
def _whole_flight(plan: _Plan, coef, params, t, centre, *, period, ramp, duration, dt, repeats):
    """The whole flight flown by the cascaded PID, and each limit's worst relative excess."""
    ref = reference_at(coef, t, period, ramp, duration, centre)
    states, cmds = fly(plan.model, params, ref, dt)
    viol = _whole_violations(
        ref,
        states,
        cmds,
        coef,
        t,
        period,
        ramp,
        duration,
        centre,
        plan.limits,
        params.gravity,
        *_command_band(params, plan.limits),
    )
    return ref, states, cmds, {k: jnp.max(v) for k, v in viol.items()}


def _whole_violations(
    ref, states, cmds, coef, t, period, ramp, duration, centre, limits, grav, u_lo, u_hi, u_range
) -> dict:
    """Each limit's relative excess over time (> 0 where exceeded), in forms smooth everywhere (squares, not
    norms: their derivatives exist at rest)."""
    yr = yaw_rate_at(jnp.asarray(coef), jnp.asarray(t), period, ramp, duration)
    acc = ref.acc
    tan2 = math.tan(math.radians(limits.tilt_deg)) ** 2
    cos_lim = math.cos(math.radians(limits.tilt_deg))
    z_b = 1.0 - 2.0 * (states.quat[:, 1] ** 2 + states.quat[:, 2] ** 2)  # cos(tilt) of the simulated flight
    sq = lambda v: jnp.sum(v * v, axis=-1)
    box = jnp.asarray(limits.box, states.pos.dtype)
    return {
        "box": jnp.abs(states.pos - centre[None, :]) / box[None, :] - 1.0,
        "speed": sq(ref.vel) / limits.speed**2 - 1.0,
        "tilt": jnp.maximum(sq(acc[:, :2]) / ((grav + acc[:, 2]) ** 2 * tan2) - 1.0, (cos_lim - z_b) / (1.0 - cos_lim)),
        "rate": sq(states.omega[:, :2]) / limits.rate**2 - 1.0,
        "yaw_rate": jnp.maximum(states.omega[:, 2] ** 2, yr**2) / limits.yaw_rate**2 - 1.0,
        "command": jnp.maximum(cmds - u_hi, u_lo - cmds) / u_range,
    }


def _peaks(ref, states, cmds, coef, t, period, ramp, duration, centre, params) -> dict:
    z_b = 1.0 - 2.0 * (states.quat[:, 1] ** 2 + states.quat[:, 2] ** 2)
    frac = (np.asarray(cmds) - float(params.u_min)) / float(params.u_max - params.u_min)
    return {
        "tilt_deg": float(np.degrees(np.arccos(np.clip(np.asarray(z_b), -1, 1)).max())),
        "rate": float(np.linalg.norm(np.asarray(states.omega)[:, :2], axis=-1).max()),
        "yaw_rate": float(np.abs(np.asarray(states.omega)[:, 2]).max()),
        "speed": float(np.linalg.norm(np.asarray(ref.vel), axis=-1).max()),
        "command": [float(frac.min()), float(frac.max())],
        "box": [float(b) for b in np.abs(np.asarray(states.pos) - np.asarray(centre)).max(axis=0)],
    }
