"""Experiment design by autodiff: a flyable manoeuvre that maximises what a flight says about chosen parameters.

A closed-loop figure-8 tells little about the inertia: the controller keeps
the body rates small and smooth, so the torques that would reveal ``Ixx``
hide inside the trim. :func:`design` instead searches for a position
trajectory (what the Crazyflie's high-level commander or crazyswarm2 fly) that
makes the identification as precise as possible, by differentiating the whole
chain -- reference, cascaded PID, vehicle, the identification's open-loop
windows and their sensitivities -- with respect to the trajectory.

Method:

1. The reference is a periodic multisine in x, y, z and yaw: harmonics
   ``k / period`` up to ``max_frequency`` with free sine and cosine
   amplitudes, faded in and out over ``ramp`` seconds (it starts and ends in
   hover at ``centre``). Velocity, acceleration and yaw rate are its exact
   derivatives.
2. One period (after the fade-in) is flown in simulation by
   :func:`quadjax.control.cascaded_pid` with the nominal ``params``, at the
   log rate ``rate``.
3. That flight is cut into the identification's windows (``window`` s, the
   measured state at the start, logged commands open loop: the output-error
   problem of :func:`quadjax.sysid.identification.identify`); the sensitivities ``J`` of
   the gyro and accelerometer over each window to the fitted parameters
   (relative for positive ones, e.g. ``d gyro / d log Ixx``) give the Fisher
   information ``F = Σ Jᵀ J / σ²`` with the sensor noise ``σ`` of
   :class:`quadjax.sysid.synthetic.SensorNoise`, scaled to the whole flight.
4. The criterion is D_s-optimality: ``log det`` of the information about the
   parameters of ``interest`` with the other fitted ones (thrust coefficient,
   motor lag, the per-flight torque bias) marginalised out (the Schur
   complement), so a design is not credited for what a nuisance could absorb.
   Adam ascends it; limits on space, speed, tilt, body rates and the rotor
   commands enter as quadratic penalties.
5. The result is checked against the limits on the whole flight and, where
   it still exceeds one, scaled down in amplitude until it does not (said in
   ``notes``). The predicted standard errors are Cramér–Rao bounds: what white
   sensor noise alone would leave. A real vehicle's model errors (motor
   spread, centre-of-mass offset, vibration that is not white) make the
   actual errors larger -- fly it and let ``quadjax identify`` judge.

The CSV (:meth:`Design.to_csv`) has one row per sample:
``t,x,y,z,vx,vy,vz,ax,ay,az,yaw,yaw_rate`` (s, m, m/s, m/s², rad, rad/s; world
frame, z up, relative to where the flight starts in hover at ``centre``).
Stream it as full-state set-points (crazyswarm2 ``cmd_full_state``, or the
firmware's ``setpoint`` with position, velocity and acceleration), or fly the
positions alone (``cmd_position``) if the controller has no feed-forward.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadjax import control
from quadjax.control import Reference
from quadjax.dynamics import specific_force
from quadjax.model import Model, State, initial_state
from quadjax.params import Params, validate_params
from quadjax.simulation import rollout
from quadjax.sysid import identification as I
from quadjax.sysid.synthetic import SensorNoise

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_FIT",
    "DEFAULT_INTEREST",
    "Design",
    "Limits",
    "design",
    "figure8_standard_errors",
    "fly",
    "information",
    "marginal_information",
    "read_csv",
    "standard_errors",
]

Array = jax.Array
#: The parameters a design is for, unless told otherwise; the other fitted ones are nuisances.
DEFAULT_INTEREST = ("Ixx", "Iyy", "Izz", "C_M")
DEFAULT_FIT = ("C_F", "C_M", "Ixx", "Iyy", "Izz", "tau", "torque_bias", "motor_scale", "com")
CSV_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate")
#: Signed parameters enter the information additively, in these units (N m, m); positive ones relatively.
_BIAS_SCALE = 1e-5
_COM_SCALE = 1e-3


def _additive_unit(name: str) -> Optional[tuple[float, str]]:
    if I.nuisance_of(name):
        return _BIAS_SCALE, "N m"
    if name in I.COM:
        return _COM_SCALE, "m"
    return None


@dataclasses.dataclass(frozen=True)
class Limits:
    """What the designed flight may do (checked on the simulated closed-loop flight).

    Attributes:
      box: (x, y, z) m, half-extent of the flight volume around ``centre``.
      speed: m/s, reference speed.
      tilt_deg: deg, tilt of the vehicle (the reference's thrust direction and the simulated attitude).
      rate: rad/s, roll and pitch body rates of the simulated flight.
      yaw_rate: rad/s, yaw body rate of the simulated flight.
      command: (low, high) fractions of the command range the rotors may use
        (room for the controller below saturation).
    """

    box: tuple = (0.6, 0.6, 0.3)
    speed: float = 1.5
    tilt_deg: float = 30.0
    rate: float = 5.0
    yaw_rate: float = 2.5
    command: tuple = (0.1, 0.9)

    def __post_init__(self):
        for name in ("speed", "tilt_deg", "rate", "yaw_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"Limits.{name} = {v!r}: expected a positive number")
        if self.tilt_deg >= 80:
            raise ValueError(f"Limits.tilt_deg = {self.tilt_deg!r}: expected below 80 deg")
        if len(self.box) != 3 or not all(b > 0 for b in self.box):
            raise ValueError(f"Limits.box = {self.box!r}: expected three positive half-extents (m)")
        lo, hi = self.command
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"Limits.command = {self.command!r}: expected 0 <= low < high <= 1")


@dataclasses.dataclass
class Design:
    """A designed manoeuvre: the reference to fly, and what it is predicted to give.

    Attributes:
      t, pos, vel, acc, yaw, yaw_rate: the reference sampled at ``rate`` (see
        the CSV columns in the module docstring).
      std: parameter -> predicted relative standard error (Cramér–Rao bound,
        white sensor noise, the other fitted parameters free), for every
        fitted parameter and ``C_M/Izz``; ``std_figure8`` the same for a
        closed-loop figure-8 of the same duration, as the yardstick.
      peaks: what the simulated flight reaches: ``tilt_deg``, ``rate``,
        ``yaw_rate``, ``speed``, ``command`` (fraction of the range, min and
        max), ``box`` (largest excursion per axis).
      info_log_det: the criterion (log det of the interest parameters' information).
      coefficients: (4, K, 2) multisine amplitudes (x, y, z in m, yaw in rad).
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    std: dict
    std_figure8: dict
    peaks: dict
    info_log_det: float
    coefficients: np.ndarray
    period: float
    ramp: float
    rate: float
    centre: tuple
    fit: tuple
    interest: tuple
    limits: Limits
    notes: list
    elapsed_s: float = 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def reference(self, t: Any = None) -> Reference:
        """The reference at times ``t`` (default: the design's samples), as :class:`quadjax.control.Reference`."""
        t = self.t if t is None else np.asarray(t, float)
        r = _reference(
            jnp.asarray(self.coefficients),
            jnp.asarray(t),
            self.period,
            self.ramp,
            self.duration,
            jnp.asarray(self.centre),
        )
        return jax.tree.map(np.asarray, r)

    def to_csv(self, path: str | Path) -> Path:
        """Write the reference as CSV (columns :data:`CSV_COLUMNS`); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        table = np.column_stack([self.t, self.pos, self.vel, self.acc, self.yaw, self.yaw_rate])
        np.savetxt(path, table, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")
        return path

    def summary(self) -> str:
        lines = [
            f"designed manoeuvre: {self.duration:.1f} s (period {self.period:g} s, fade {self.ramp:g} s), "
            f"{self.coefficients.shape[1]} harmonics up to {self.coefficients.shape[1] / self.period:.2f} Hz",
            "predicted standard errors (Cramér–Rao bounds, white sensor noise; real flights do worse):",
            f"  {'parameter':<14} {'designed':>12} {'figure-8':>12}   (* the design's interest)",
        ]
        for name, s in self.std.items():
            mark = " *" if name in self.interest or name == I.RATIO else ""
            show = functools.partial(_show, unit=(_additive_unit(name) or (None, None))[1])
            lines.append(f"  {name:<14} {show(s):>12} {show(self.std_figure8.get(name)):>12}{mark}")
        p = self.peaks
        lines.append(
            f"peaks: tilt {p['tilt_deg']:.1f} deg, roll/pitch rate {p['rate']:.2f} rad/s, yaw rate "
            f"{p['yaw_rate']:.2f} rad/s, speed {p['speed']:.2f} m/s, commands {p['command'][0]:.0%}-"
            f"{p['command'][1]:.0%} of range, excursion ±({', '.join(f'{b:.2f}' for b in p['box'])}) m"
        )
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return I.jsonable(
            {
                "duration_s": self.duration,
                "period_s": self.period,
                "ramp_s": self.ramp,
                "rate_hz": self.rate,
                "centre": self.centre,
                "fit": self.fit,
                "interest": self.interest,
                "std": self.std,
                "std_figure8": self.std_figure8,
                "peaks": self.peaks,
                "info_log_det": self.info_log_det,
                "limits": dataclasses.asdict(self.limits),
                "csv_columns": CSV_COLUMNS,
                "notes": self.notes,
            }
        )


def read_csv(path: str | Path) -> "Any":
    """A designed CSV as a function of time returning :class:`quadjax.control.Reference` (linear interpolation).

    What a user flies: e.g. ``quadjax.sysid.synthetic.excitation_flight(params, path=read_csv("design.csv"))``
    simulates flying it. Raises ``ValueError`` naming the file where columns are missing or not numbers.
    """
    path = Path(path)
    try:
        with path.open() as f:
            header = f.readline().strip().split(",")
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable design CSV: {e}") from None
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: columns {missing} missing (expected {', '.join(CSV_COLUMNS)})")
    if table.shape[1] != len(header) or len(table) < 2 or not np.isfinite(table).all():
        raise ValueError(f"{path}: expected {len(header)} finite numbers per row and at least two rows")
    col = {c: table[:, header.index(c)] for c in CSV_COLUMNS}
    t = col["t"]
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{path}: the t column is not increasing")

    def at(tt: Any) -> Reference:
        tt = np.asarray(tt, float)
        f = lambda *cs: np.stack([np.interp(tt, t, col[c]) for c in cs], -1)
        return Reference(
            pos=f("x", "y", "z"),
            vel=f("vx", "vy", "vz"),
            acc=f("ax", "ay", "az"),
            jerk=np.zeros(tt.shape + (3,)),
            yaw=np.interp(tt, t, col["yaw"]),
        )

    return at


def _show(s: Optional[float], unit: Optional[str] = None) -> str:
    """A relative standard error in per cent, or an absolute one with its unit."""
    if s is None:
        return "-"
    if not math.isfinite(s):
        return "undetermined"
    if unit is not None:
        return f"{s:.2g} {unit}"
    return f"{100 * s:.2g} %" if s < 10 else "> 1000 %"


# --------------------------------------------------------------------------
# The reference: a faded periodic multisine and its exact derivatives
# --------------------------------------------------------------------------


def _fade(t: Array, ramp: float, duration: float) -> Array:
    """0 -> 1 over ``ramp`` s at the start, 1 -> 0 over the last ``ramp`` s (C² smoothstep)."""

    def s(x):
        x = jnp.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x * x)

    return s(t / ramp) * s((duration - t) / ramp)


def _offsets(coef: Array, t: Array, period: float, ramp: float, duration: float) -> Array:
    """(4,) x, y, z, yaw offsets at scalar time ``t``."""
    k = jnp.arange(1, coef.shape[1] + 1, dtype=coef.dtype)
    ph = 2 * jnp.pi * k * (t - ramp) / period
    wave = coef[..., 0] @ jnp.sin(ph) + coef[..., 1] @ jnp.cos(ph)
    return _fade(t, ramp, duration) * wave


def _reference(coef: Array, t: Array, period: float, ramp: float, duration: float, centre: Array) -> Reference:
    def f(tt):
        return _offsets(coef, tt, period, ramp, duration)

    def derivs(tt):
        one = jnp.ones_like(tt)
        v_fn = lambda s: jax.jvp(f, (s,), (one,))[1]
        x, v = jax.jvp(f, (tt,), (one,))
        _, a = jax.jvp(v_fn, (tt,), (one,))
        return x, v, a

    x, v, a = jax.vmap(derivs)(t)
    return Reference(
        pos=centre[None, :] + x[:, :3], vel=v[:, :3], acc=a[:, :3], jerk=jnp.zeros_like(a[:, :3]), yaw=x[:, 3]
    )


def _yaw_rate(coef: Array, t: Array, period: float, ramp: float, duration: float) -> Array:
    yaw = lambda u: _offsets(coef, u, period, ramp, duration)[3]
    return jax.vmap(lambda s: jax.jvp(yaw, (s,), (jnp.ones_like(s),))[1])(t)


# --------------------------------------------------------------------------
# Closed-loop flight and the identification's information
# --------------------------------------------------------------------------


def fly(model: Model, params: Params, ref: Reference, dt: float) -> tuple[State, Array]:
    """Fly ``ref`` (sampled every ``dt``) with the cascaded PID; returns states before each step and the commands."""
    ctrl = control.cascaded_pid(model)
    s0 = initial_state(model, params, pos=ref.pos[0])

    def one(carry, xs):
        s, cs = carry
        p, v, y = xs
        u, cs = ctrl.update(cs, s, control.Setpoint(pos=p, vel=v, yaw=y), params, dt)
        u = jnp.clip(u, params.u_min, params.u_max)
        s_next = rollout(model, params, s, u, dt, num_steps=1, trajectory=False)
        return (s_next, cs), (s, u)

    _, (states, commands) = jax.lax.scan(one, (s0, ctrl.init(params)), (ref.pos, ref.vel, ref.yaw))
    return states, commands


def _theta_to_params(
    names: Sequence[str], params: Params, theta: Array, num_rotors: int
) -> tuple[Params, Array, Array]:
    """Params at ``theta`` (relative for positive parameters, 1e-5 N m units for the torque bias), the bias, and
    the square roots of the per-rotor thrust scales (mean-1 scales, applied to the commands as identify does)."""
    bias = jnp.zeros(3, params.mass.dtype)
    log_scale = jnp.zeros(num_rotors, params.mass.dtype)
    p = params
    for i, name in enumerate(names):
        nb, k = I.nuisance_of(name), I.motor_index(name)
        if nb is not None:
            bias = bias.at[nb[1]].set(_BIAS_SCALE * theta[i])
        elif k is not None:
            log_scale = log_scale.at[k].set(theta[i])
        elif name in I.COM:
            p = I.set_value(p, name, I.get_value(params, name) + _COM_SCALE * theta[i])
        else:
            p = I.set_value(p, name, I.get_value(params, name) * jnp.exp(theta[i]))
    e = jnp.exp(log_scale)
    return p, bias, jnp.sqrt(e / jnp.mean(e))


def information(
    model: Model,
    params: Params,
    states: State,
    commands: Array,
    dt: Any,
    names: Sequence[str],
    window: float,
    noise: SensorNoise,
    scale: Any = 1.0,
    window_steps: Optional[int] = None,
) -> Array:
    """Fisher information of ``names`` from a flight (states before each command), in the identification's windows.

    Each window of ``window`` seconds starts from the true state (rotor speeds
    included) and is simulated open loop with the flight's commands, as
    :func:`quadjax.sysid.identification.identify` does; the sensitivities of its gyro and
    accelerometer samples to ``names`` (relative for positive parameters) are
    weighted by the sensor noise. ``scale`` multiplies the result (e.g. the
    number of times the flight is repeated). ``window_steps`` gives the window
    in steps where ``dt`` is traced.
    """
    L = int(round(window / dt)) if window_steps is None else window_steps
    W = (commands.shape[0] - 1) // L
    idx = jnp.arange(W) * L
    start = jax.tree.map(lambda x: x[idx], states)
    cmds = commands[: W * L].reshape(W, L, -1)
    sig = [(s, getattr(noise, s)) for s in ("gyro", "accel") if getattr(noise, s)]
    if not sig:
        raise ValueError("information: the sensor noise has neither gyro nor accelerometer (nothing is measured)")

    def outputs(theta):
        p, bias, root = _theta_to_params(names, params, theta, model.num_rotors)

        def one(s0, u):
            s0 = s0.replace(rotor=s0.rotor * root)
            traj = rollout(model, p, s0, u * root[None, :], dt, ext_torque=bias)
            out = {"gyro": traj.omega, "accel": specific_force(model, p, traj)}
            return jnp.concatenate([out[s].reshape(-1) / sd for s, sd in sig])

        return jax.vmap(one)(start, cmds).reshape(-1)

    theta0 = jnp.zeros(len(names), commands.dtype)
    jac = jax.jacfwd(outputs)(theta0)
    return scale * jac.T @ jac


def marginal_information(info: Array, names: Sequence[str], interest: Sequence[str]) -> Array:
    """The information about ``interest`` with the other parameters free: the Schur complement."""
    i = np.array([names.index(n) for n in interest])
    o = np.array([k for k in range(len(names)) if names[k] not in interest], int)
    a = info[np.ix_(i, i)]
    if len(o) == 0:
        return a
    b, c = info[np.ix_(i, o)], info[np.ix_(o, o)]
    c = c + 1e-9 * jnp.trace(c) / len(o) * jnp.eye(len(o), dtype=c.dtype)
    return a - b @ jnp.linalg.solve(c, b.T)


def standard_errors(info: np.ndarray, names: Sequence[str]) -> dict:
    """Standard errors from an information matrix (inf where it is singular), plus ``C_M/Izz``: relative for
    positive parameters, absolute for the torque bias (N m) and the centre-of-mass offset (m)."""
    info = np.asarray(info, float)
    d = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    w, v = np.linalg.eigh(info / np.outer(d, d))  # correlation form: the scales drop out
    good = w > 1e-12 * max(float(w.max()), 1e-300)
    cov = (v[:, good] / w[good]) @ v[:, good].T / np.outer(d, d)
    var = np.diag(cov).copy()
    if not good.all():  # a direction without information: every parameter with a share in it is undetermined
        var[np.abs(v[:, ~good]).max(axis=1) > 1e-3] = np.inf
    out = {}
    for k, name in enumerate(names):
        s = float(np.sqrt(var[k])) if np.isfinite(var[k]) else math.inf
        add = _additive_unit(name)
        out[name] = s * add[0] if add else s  # signed parameters: absolute (N m, m)
    if "C_M" in names and "Izz" in names:
        a, b = names.index("C_M"), names.index("Izz")
        r = var[a] + var[b] - 2 * cov[a, b]
        out[I.RATIO] = float(np.sqrt(max(r, 0.0))) if np.isfinite(r) else math.inf
    return out


# --------------------------------------------------------------------------
# The design
# --------------------------------------------------------------------------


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
    notes: list[str] = []
    if not math.isfinite(best[0]):
        raise FloatingPointError(
            "design: the criterion is not finite at the start; check the vehicle parameters "
            "(the nominal flight does not simulate)"
        )
    coef = np.asarray(best[1] * amp)

    # The whole flight with the model itself, checked against the limits; scaled down where it exceeds one.
    t_all = jnp.asarray(dt * np.arange(int(round(duration / dt)) + 1), dtype)
    check = plan.replace(model=model)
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
    period_part = jax.tree.map(lambda x: x[skip : skip + len(t_sim)], (states, cmds))
    info = np.asarray(
        _information_jit(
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
    r = _reference(jnp.asarray(coef), jnp.asarray(t_out), period, ramp, duration, centre_a)
    yr = np.asarray(_yaw_rate(jnp.asarray(coef), jnp.asarray(t_out), period, ramp, duration))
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
        ref = _reference(coef, t_sim, period, ramp, duration, centre)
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
    ref = _reference(coef, t, period, ramp, duration, centre)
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


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _information_jit(model, names, window_steps, noise, params, states, commands, dt, scale):
    return information(
        model, params, states, commands, dt, names, window_steps * dt, noise, scale=scale, window_steps=window_steps
    )


def _whole_violations(
    ref, states, cmds, coef, t, period, ramp, duration, centre, limits, grav, u_lo, u_hi, u_range
) -> dict:
    """Each limit's relative excess over time (> 0 where exceeded), in forms smooth everywhere (squares, not
    norms: their derivatives exist at rest)."""
    yr = _yaw_rate(jnp.asarray(coef), jnp.asarray(t), period, ramp, duration)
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


def figure8_standard_errors(
    params: Params,
    *,
    duration: float = 20.0,
    fit: Sequence[str] = DEFAULT_FIT,
    model: Optional[Model] = None,
    rate: float = 500.0,
    window: float = 0.1,
    noise: SensorNoise = SensorNoise(),
    centre: Sequence[float] = (0.0, 0.0, 1.0),
    design_rate: float = 250.0,
    size: tuple = (1.0, 0.5),
    period: float = 8.0,
    max_yaw: float = 1.0,
    yaw_period: float = 6.0,
) -> dict:
    """Predicted relative standard errors from a closed-loop figure-8 (with slow yaw) of ``duration`` s.

    The yardstick for :func:`design`: the lemniscate of
    :func:`quadjax.control.figure_eight` with its velocity as
    feed-forward, heading swinging ±``max_yaw`` rad, the flight of
    :func:`quadjax.sysid.synthetic.excitation_flight` with ``path="figure8"``.
    """
    from quadjax.control import figure_eight

    model = Model() if model is None else model
    names = I.expand_names(list(fit), model.num_rotors)
    if any(n in I.COM for n in names):
        model = model.replace(com_offset=True)
    dt = 1.0 / design_rate
    t = jnp.asarray(dt * np.arange(int(round(duration / dt)) + 1), params.mass.dtype)
    ref = figure_eight(t, size=size, period=period, height=float(centre[2]))
    ref = ref.replace(
        pos=ref.pos + jnp.asarray([centre[0], centre[1], 0.0], ref.pos.dtype)[None, :],
        yaw=max_yaw * jnp.sin(2 * jnp.pi * t / yaw_period),
    )
    states, cmds = _fly_jit(model, params, ref, dt)
    # The vehicle starts on the lemniscate at rest: skip the first second of catching up.
    skip = int(round(1.0 / dt))
    info = _information_jit(
        model,
        tuple(names),
        int(round(window / dt)),
        noise,
        params,
        jax.tree.map(lambda x: x[skip:], states),
        cmds[skip:],
        dt,
        rate / design_rate,
    )
    return standard_errors(np.asarray(info), names)


@functools.partial(jax.jit, static_argnames=("model",))
def _fly_jit(model, params, ref, dt):
    return fly(model, params, ref, dt)
