"""brax environments: hover, reach a random target, track a figure-8.

Importing this module registers five environments with brax's registry::

    import quadjax.envs
    import brax.envs
    env = brax.envs.get_environment("quadjax_hover", action="ctbr")

=================  ==========================================================
``quadjax_hover``  start within ``start_radius`` (0.5 m) and ``start_tilt``
                   (30°) of a hover point, hold it (:class:`Hover`)
``quadjax_reach``  start level near the origin, fly to a target drawn
                   uniformly in a ball of ``target_radius`` (1 m) (:class:`Reach`)
``quadjax_figure8`` track :func:`quadjax.control.figure_eight` from a
                   random phase (:class:`Figure8`)
``quadjax_takeoff`` start at rest on the ground, motors idle, take off to and
                   hold a point ``height`` (1 m) above (:class:`TakeOff`)
``quadjax_land``   start at hover ``height`` (1 m) up, land on the pad below
                   slower than ``touchdown_speed`` and stay (:class:`Land`)
=================  ==========================================================

They are plain :class:`brax.envs.base.Env` subclasses: ``reset(rng)`` and
``step(state, action)`` for **one** vehicle; batching and episodes come from
brax's wrappers (``VmapWrapper``, ``EpisodeWrapper``, ``AutoResetWrapper``,
or ``brax.envs.training.wrap``), and ``brax.training.agents.ppo.train`` takes
them as they are. :func:`wrap_for_training` swaps brax's auto-reset for
:class:`FreshResetWrapper` (new parameters and start every episode);
:class:`MeshWrapper` shards a batched env over devices.

**Physics.** The core simulator (:func:`quadjax.simulate.step` arithmetic, RK4
by default, motor lag and linear drag on) runs ``substeps`` steps per control
period ``control_dt`` (defaults 4 × 5 ms: a 50 Hz policy). Only
:class:`TakeOff` and :class:`Land` have a ground (:class:`quadjax.model.Ground` at z = 0); the
others fly in free space.

**Actions** (``action=``), each component in ``[-1, 1]``; values outside are
saturated to that range (an actuator limit, like the rotors' own):

* ``"rotor"`` (default): normalised rotor commands. ``a_i`` asks rotor *i* for
  ``(1 + a_i)`` times the *nominal* hover thrust ``m g / n`` (so ``a = 0`` is
  hover for the nominal vehicle and ``a = -1`` is off); the command is the
  nominal thrust law's inverse, saturated to ``[u_min, u_max]``.
* ``"ctbr"``: collective thrust and body rates through the core's rate loop
  (:func:`quadjax.control.body_rate_command`, run at every physics substep):
  thrust ``(1 + a_0) m g`` (nominal mass), rates ``a_{1:4} · max_rate``.

The policy's model of the vehicle is always the nominal preset; the plant uses
the per-episode randomised parameters.

**Observations** (all in SI units): position error ``p - p_ref`` (3, world),
velocity error ``v - v_ref`` (3, world), the rotation matrix ``W_R_B`` row by
row (9), body rates (3, body), the previous action (4); :class:`Figure8`
appends the reference velocity (3). Optional Gaussian noise per group
(:class:`ObservationNoise`).

**Reward** per control step, with ``d = |p - p_ref|`` and the weights of
:class:`RewardWeights`::

    r = exp(-d / pos_scale) + precision · exp(-(d / precision_scale)²)
        - vel · |v - v_ref|² - rate · |ω|² - smooth · |a - a_prev|²
        - yaw · (1 - cos ψ)

where ``ψ`` is the heading error (angle between the world x axis and the
body x axis projected on the ground plane). A terminating step gets
``-crash`` instead. **Termination**: ``d >
max_distance`` (2 m), the vehicle upside down (body z axis pointing down), or
a non-finite state or action (a NaN or inf action is not clipped into range: it ends the
episode with the crash reward), and in :class:`Land` a touchdown faster than
``touchdown_speed``. Episode length is the wrapper's (``EpisodeWrapper``).

**Domain randomisation** (:class:`Randomization`): at every ``reset`` the mass,
thrust and moment coefficients, each principal inertia and the motor time
constants are scaled by factors drawn uniformly in ``[1 - f, 1 + f]``; a
constant wind force (uniform direction, magnitude up to ``wind`` N) may be
added. The sampled parameters live in ``state.pipeline_state.params``; the
env itself is never mutated. brax's ``AutoResetWrapper`` restarts an episode
from the *first* state of its slot (same parameters and start);
:class:`FreshResetWrapper` (through :func:`wrap_for_training`, e.g.
``ppo.train(..., wrap_env_fn=quadjax.envs.wrap_for_training)``) draws fresh
ones for every episode.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace
from typing import Any, Optional

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax.envs import base as brax_base

from quadjax import _components as C
from quadjax import control, dynamics
from quadjax._pytree import pytree_dataclass
from quadjax.control import figure_eight
from quadjax.model import Ground, Model, State, initial_state, rest_height
from quadjax.params import Params, astype, hover_command, preset, thrust_to_command, validate_params
from quadjax.simulate import constrain_vehicles, step_components

Array = jax.Array
ACTIONS = ("rotor", "ctbr")


def _check_nonnegative(obj: Any, expected: str) -> None:
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{type(obj).__name__}.{f.name} = {v!r}: expected {expected}")


@dataclasses.dataclass(frozen=True)
class Randomization:
    """Per-episode parameter randomisation: each factor is drawn in ``[1 - f, 1 + f]``.

    Attributes:
      mass, thrust_coef, moment_coef: relative half-widths.
      inertia: relative half-width, drawn independently for each principal axis.
      motor_tau: relative half-width of the motor time constants (up and down together).
      wind: N, largest magnitude of a constant world-frame force (uniform direction).
    """

    mass: float = 0.0
    thrust_coef: float = 0.0
    moment_coef: float = 0.0
    inertia: float = 0.0
    motor_tau: float = 0.0
    wind: float = 0.0

    def __post_init__(self) -> None:
        _check_nonnegative(self, "a finite number >= 0")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "wind" and v >= 1:
                raise ValueError(f"Randomization.{f.name} = {v!r}: expected < 1 (a factor 1 - f must stay positive)")


#: The default randomisation of the training example: ±5 % mass and thrust
#: coefficient, ±10 % moment coefficient and inertia, ±20 % motor lag.
DEFAULT_RANDOMIZATION = Randomization(mass=0.05, thrust_coef=0.05, moment_coef=0.1, inertia=0.1, motor_tau=0.2)


@dataclasses.dataclass(frozen=True)
class ObservationNoise:
    """Standard deviations of Gaussian observation noise (0 = none).

    Attributes:
      pos: m.  vel: m/s.  rot: per rotation-matrix entry.  omega: rad/s.
    """

    pos: float = 0.0
    vel: float = 0.0
    rot: float = 0.0
    omega: float = 0.0

    def __post_init__(self) -> None:
        _check_nonnegative(self, "a finite standard deviation >= 0")


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward (see the module docstring)."""

    pos_scale: float = 0.5
    precision: float = 1.0
    precision_scale: float = 0.05
    vel: float = 0.05
    rate: float = 0.005
    smooth: float = 0.02
    yaw: float = 0.1
    crash: float = 10.0


@pytree_dataclass
class QuadState:
    """``State.pipeline_state`` of the quadjax envs (one vehicle).

    Attributes:
      vehicle: the core :class:`~quadjax.model.State` (pos, vel, quat, omega, rotor).
      params: this episode's (randomised) physical parameters.
      target: (3,) m, world frame: the hover/reach target (unused by :class:`Figure8`).
      phase: () s, where on its reference the episode started (:class:`Figure8`; 0 otherwise).
      wind: (3,) N, constant world-frame disturbance force.
      time: () s since the episode started.
      action: (4,) previous action.
    """

    vehicle: State
    params: Params
    target: Array
    phase: Array
    wind: Array
    time: Array
    action: Array


class QuadEnv(brax_base.Env):
    """Base class: one quadrotor, a reference point, rewards for staying on it.

    The model is the core's quaternion formulation with motor lag and the
    diagonal of ``params.drag`` (the presets' drag is diagonal).

    Args:
      preset_name: name of the nominal parameter preset (:func:`quadjax.preset`).
      action: ``"rotor"`` or ``"ctbr"`` (see the module docstring).
      control_dt: s, policy period.
      substeps: physics steps per control period.
      integrator: the core's integrator name.
      randomization: :class:`Randomization` (default: :data:`DEFAULT_RANDOMIZATION`); its
        inertia range must keep every draw a physical inertia (checked).
      obs_noise: :class:`ObservationNoise`.
      reward: :class:`RewardWeights`.
      max_distance: m, the episode terminates beyond it.
      max_rate: (3,) rad/s, body rates at ``|a| = 1`` in ``"ctbr"`` mode.
      rate_gain: (3,) 1/s, the rate loop's proportional gains in ``"ctbr"`` mode.
      dtype: floating point type of states and observations.
    """

    def __init__(
        self,
        preset_name: str = "crazyflie21",
        *,
        action: str = "rotor",
        control_dt: float = 0.02,
        substeps: int = 4,
        integrator: str = "rk4",
        randomization: Optional[Randomization] = None,
        obs_noise: ObservationNoise = ObservationNoise(),
        reward: RewardWeights = RewardWeights(),
        max_distance: float = 2.0,
        max_rate: tuple = (8.0, 8.0, 3.0),
        rate_gain: tuple = (25.0, 25.0, 8.0),
        dtype: Any = jnp.float32,
    ):
        if action not in ACTIONS:
            raise ValueError(f"action = {action!r}, expected one of {ACTIONS}")
        if not (control_dt > 0 and math.isfinite(control_dt)):
            raise ValueError(f"control_dt = {control_dt!r}: expected a positive number of seconds")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps = {substeps!r}: expected an integer >= 1")
        if not max_distance > 0:
            raise ValueError(f"max_distance = {max_distance!r}: expected > 0 m")
        self.model = Model(integrator=integrator, motor_lag=True, drag="diagonal")
        if self.model.num_rotors != 4:
            raise NotImplementedError("the envs fly quadrotors (4 rotors)")
        self.nominal = astype(preset(preset_name), dtype)
        validate_params(self.nominal)
        if randomization is not None and not isinstance(randomization, Randomization):
            raise TypeError(
                f"randomization = {randomization!r}: expected a quadjax.envs.Randomization (or None for the default)"
            )
        self.randomization = DEFAULT_RANDOMIZATION if randomization is None else randomization
        self._check_inertia_range(self.randomization.inertia)
        self.action_mode = action
        self.control_dt = float(control_dt)
        self.substeps = substeps
        self.obs_noise = obs_noise
        self._noisy = any(getattr(obs_noise, f.name) > 0 for f in dataclasses.fields(obs_noise))
        self.weights = reward
        self.max_distance = float(max_distance)
        self.max_rate = tuple(float(x) for x in max_rate)
        self.rate_gain = tuple(float(x) for x in rate_gain)
        self.dtype = dtype

    def _check_inertia_range(self, f: float) -> None:
        """Every draw must stay a physical inertia: each principal moment <= the sum of the other two."""
        i = [float(x) for x in self.nominal.inertia]
        worst = min(
            (i[(k + 1) % 3] + i[(k + 2) % 3] - i[k]) / (i[(k + 1) % 3] + i[(k + 2) % 3] + i[k]) for k in range(3)
        )
        if f > worst:
            raise ValueError(
                f"Randomization.inertia = {f!r} can draw inertias that break the triangle inequality "
                f"(Ixx + Iyy >= Izz and permutations) for this preset's inertia {i}; expected <= {worst:.3f}"
            )

    # -- brax interface -----------------------------------------------------

    @property
    def observation_size(self) -> int:
        return 22

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "quadjax"

    @property
    def dt(self) -> float:
        return self.control_dt

    def reset(self, rng: Array) -> brax_base.State:
        k_par, k_start, k_noise, k_info = jax.random.split(rng, 4)
        params, wind = self.sample_params(k_par)
        vehicle, target, phase = self._initial(k_start, params)
        zero = jnp.zeros((), self.dtype)
        qs = QuadState(
            vehicle=vehicle,
            params=params,
            target=target,
            phase=jnp.asarray(phase, self.dtype),
            wind=wind,
            time=zero,
            action=jnp.zeros(4, self.dtype),
        )
        look = self._look(qs)
        metrics = {"distance": look.distance, "tilt_deg": _tilt_deg(look.rot)}
        return brax_base.State(
            pipeline_state=qs,
            obs=self._obs(qs, look, k_noise),
            reward=zero,
            done=zero,
            metrics=metrics,
            info={"rng": k_info},
        )

    def step(self, state: brax_base.State, action: Array) -> brax_base.State:
        qs: QuadState = state.pipeline_state
        if jnp.shape(action) != (4,):
            raise ValueError(
                f"action has shape {jnp.shape(action)}, expected (4,) for one vehicle (batch with brax's VmapWrapper)"
            )
        a = jnp.asarray(action, self.dtype)
        bad_action = ~jnp.all(jnp.isfinite(a))  # a NaN or inf action ends the episode (not clipped into range)
        a = jnp.clip(jnp.where(bad_action, 0.0, a), -1.0, 1.0)
        vehicle = self._physics(qs, a)
        nqs = qs.replace(vehicle=vehicle, time=qs.time + self.control_dt, action=a)
        if self._noisy:
            rng, k_noise = jax.random.split(state.info["rng"])
        else:  # no noise: skip the key split (about 10 % of a batched step on CPU)
            rng = k_noise = state.info["rng"]
        look = self._look(nqs)
        obs = self._obs(nqs, look, k_noise)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(vehicle)]))
        upright = look.rot[2, 2] > 0.0  # body z axis above the horizontal plane
        crashed = (look.distance > self.max_distance) | ~upright | ~finite | bad_action
        own = self._terminal(qs, nqs)
        if own is not None:
            crashed = crashed | own
        reward = jnp.where(crashed, -self.weights.crash, self._reward(nqs, look, a, qs.action))
        # A non-finite state ends the episode; its observation is replaced by zeros so that
        # the learner never sees NaN (the episode is over and reset by the wrapper).
        obs = jnp.where(finite, obs, 0.0)
        info = dict(state.info, rng=rng)
        metrics = dict(state.metrics, distance=look.distance, tilt_deg=_tilt_deg(look.rot))
        return state.replace(
            pipeline_state=nqs,
            obs=obs,
            reward=reward.astype(self.dtype),
            done=crashed.astype(self.dtype),
            metrics=metrics,
            info=info,
        )

    # -- pieces -------------------------------------------------------------

    def sample_params(self, rng: Array) -> tuple[Params, Array]:
        """This episode's parameters and wind force (see :class:`Randomization`)."""
        r, p = self.randomization, self.nominal
        ks = jax.random.split(rng, 7)
        u = lambda k, f, shape=(): 1.0 + f * jax.random.uniform(k, shape, self.dtype, -1.0, 1.0)
        tau = u(ks[4], r.motor_tau)
        params = p.replace(
            mass=p.mass * u(ks[0], r.mass),
            thrust_coef=p.thrust_coef * u(ks[1], r.thrust_coef),
            moment_coef=p.moment_coef * u(ks[2], r.moment_coef),
            inertia=p.inertia * u(ks[3], r.inertia, (3,)),
            tau_up=p.tau_up * tau,
            tau_down=p.tau_down * tau,
        )
        direction = _unit_vector(ks[5], self.dtype)
        wind = direction * r.wind * jax.random.uniform(ks[6], (), self.dtype)
        return params, wind

    def _initial(self, rng: Array, params: Params) -> tuple[State, Array, Array]:
        """``(vehicle state, target (3,), phase ())`` of a new episode."""
        raise NotImplementedError

    def _terminal(self, qs: QuadState, nqs: QuadState) -> Optional[Array]:
        """A task's own crash condition on the step from ``qs`` to ``nqs``; None: the task has none."""
        return None

    def reference(self, qs: QuadState) -> tuple[Array, Array]:
        """Reference position and velocity (world frame) at ``qs.time``."""
        return qs.target, jnp.zeros(3, self.dtype)

    def _look(self, qs: QuadState) -> SimpleNamespace:
        """What observation, reward and termination share, computed once per step."""
        ref_pos, ref_vel = self.reference(qs)
        return SimpleNamespace(
            ref_pos=ref_pos,
            ref_vel=ref_vel,
            rot=_rotmat(qs.vehicle.quat),
            distance=jnp.linalg.norm(qs.vehicle.pos - ref_pos),
        )

    def _command(self, a: Array, omega: Array) -> Array:
        p, n = self.nominal, 4
        if self.action_mode == "rotor":
            force = (1.0 + a) * (p.mass * p.gravity / n)
            return jnp.clip(thrust_to_command(p, force), p.u_min, p.u_max)
        thrust = (1.0 + a[0]) * p.mass * p.gravity
        rates = a[1:] * jnp.asarray(self.max_rate, self.dtype)
        return control.body_rate_command(self.model, p, thrust, rates, omega, self.rate_gain)

    def _physics(self, qs: QuadState, a: Array) -> State:
        model, h = self.model, self.control_dt / self.substeps
        pc = dynamics.component_params(model, qs.params)
        wind = C.unpack(qs.wind)
        held = C.unpack(self._command(a, qs.vehicle.omega)) if self.action_mode == "rotor" else None

        def body(s, _):
            u = held if held is not None else C.unpack(self._command(a, C.pack(s.omega)))
            return step_components(model, pc, s, u, h, ext_force=wind), None

        s, _ = jax.lax.scan(body, C.unpack_tree(qs.vehicle), None, length=self.substeps)
        s = s.replace(quat=C.normalize(s.quat))
        return C.pack_tree(s)

    def _obs(self, qs: QuadState, look: SimpleNamespace, rng: Array) -> Array:
        v = qs.vehicle
        groups = [v.pos - look.ref_pos, v.vel - look.ref_vel, look.rot.reshape(9), v.omega]
        stds = (self.obs_noise.pos, self.obs_noise.vel, self.obs_noise.rot, self.obs_noise.omega)
        keys = jax.random.split(rng, 4)
        groups = [
            g + s * jax.random.normal(k, g.shape, self.dtype) if s > 0 else g for g, s, k in zip(groups, stds, keys)
        ]
        return jnp.concatenate(groups + [qs.action] + self._extra_obs(look))

    def _extra_obs(self, look: SimpleNamespace) -> list:
        return []

    def _reward(self, qs: QuadState, look: SimpleNamespace, a: Array, a_prev: Array) -> Array:
        w, v, d = self.weights, qs.vehicle, look.distance
        e_v = v.vel - look.ref_vel
        r = jnp.exp(-d / w.pos_scale) + w.precision * jnp.exp(-((d / w.precision_scale) ** 2))
        x_b = look.rot[:, 0]
        heading = x_b[0] * jax.lax.rsqrt(x_b[0] ** 2 + x_b[1] ** 2 + 1e-12)  # cos of the heading error
        r = r - w.vel * jnp.sum(e_v**2) - w.rate * jnp.sum(v.omega**2) - w.smooth * jnp.sum((a - a_prev) ** 2)
        return r - w.yaw * (1.0 - heading)

    def _start(self, rng: Array, params: Params, radius: float, tilt_deg: float, centre: Array) -> State:
        """A vehicle at rest within ``radius`` of ``centre`` and ``tilt_deg`` of level, rotors at hover."""
        k_pos, k_axis, k_angle = jax.random.split(rng, 3)
        pos = centre + _in_ball(k_pos, radius, self.dtype)
        axis = _unit_vector(k_axis, self.dtype)
        angle = jnp.deg2rad(tilt_deg) * jax.random.uniform(k_angle, (), self.dtype)
        quat = jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])
        return initial_state(
            self.model, params, pos=pos, quat=quat, rotor=jnp.full(4, hover_command(params)), dtype=self.dtype
        )


class Hover(QuadEnv):
    """Hold a point: start within ``start_radius`` m and ``start_tilt`` degrees
    (a rotation about a uniformly random axis) of it, at rest, rotors at hover.
    The target is the origin (positions are relative; there is no ground)."""

    def __init__(
        self, preset_name: str = "crazyflie21", *, start_radius: float = 0.5, start_tilt: float = 30.0, **kwargs: Any
    ):
        super().__init__(preset_name, **kwargs)
        self.start_radius, self.start_tilt = float(start_radius), float(start_tilt)

    def _initial(self, rng, params):
        target = jnp.zeros(3, self.dtype)
        return self._start(rng, params, self.start_radius, self.start_tilt, target), target, 0.0


class Reach(QuadEnv):
    """Fly to a target drawn uniformly in a ball of ``target_radius`` m around
    the start (near the origin: within ``start_radius`` m and ``start_tilt``
    degrees of level)."""

    def __init__(
        self,
        preset_name: str = "crazyflie21",
        *,
        target_radius: float = 1.0,
        start_radius: float = 0.05,
        start_tilt: float = 5.0,
        **kwargs: Any,
    ):
        super().__init__(preset_name, **kwargs)
        self.target_radius, self.start_radius, self.start_tilt = (
            float(target_radius),
            float(start_radius),
            float(start_tilt),
        )

    def _initial(self, rng, params):
        k_t, k_s = jax.random.split(rng)
        target = _in_ball(k_t, self.target_radius, self.dtype)
        return self._start(k_s, params, self.start_radius, self.start_tilt, jnp.zeros(3, self.dtype)), target, 0.0


class Figure8(QuadEnv):
    """Track the lemniscate :func:`quadjax.control.figure_eight` (``size``
    m, ``period`` s), starting on it at a uniformly random phase, within
    ``start_radius`` m and ``start_tilt`` degrees. The observation appends the
    reference velocity (3)."""

    def __init__(
        self,
        preset_name: str = "crazyflie21",
        *,
        size: tuple = (1.0, 0.5),
        period: float = 8.0,
        start_radius: float = 0.05,
        start_tilt: float = 5.0,
        **kwargs: Any,
    ):
        super().__init__(preset_name, **kwargs)
        self.size, self.period = tuple(float(s) for s in size), float(period)
        self.start_radius, self.start_tilt = float(start_radius), float(start_tilt)

    @property
    def observation_size(self) -> int:
        return 25

    def reference(self, qs):
        ref = figure_eight(qs.time + qs.phase, size=self.size, period=self.period, height=0.0)
        return ref.pos.astype(self.dtype), ref.vel.astype(self.dtype)

    def _extra_obs(self, look):
        return [look.ref_vel]

    def _initial(self, rng, params):
        k_t, k_s = jax.random.split(rng)
        t0 = self.period * jax.random.uniform(k_t, (), self.dtype)
        ref = figure_eight(t0, size=self.size, period=self.period, height=0.0)
        s = self._start(k_s, params, self.start_radius, self.start_tilt, ref.pos.astype(self.dtype))
        return s.replace(vel=ref.vel.astype(self.dtype)), jnp.zeros(3, self.dtype), t0


class FreshResetWrapper(brax_base.Wrapper):
    """brax's ``AutoResetWrapper``, except that a finished episode restarts from a *fresh* reset.

    brax's wrapper restarts each environment slot from its first state, so
    without ``num_resets_per_eval`` every slot replays one start and one set
    of sampled parameters. This one keeps a key per slot (``info["reset_key"]``)
    and, where ``done``, swaps in the state of a new ``reset``: new parameters,
    new start, each episode. Apply it where ``AutoResetWrapper`` goes (outside
    ``EpisodeWrapper``); :func:`wrap_for_training` does, for ``ppo.train(wrap_env_fn=...)``.
    """

    def reset(self, rng: Array) -> brax_base.State:
        state = self.env.reset(rng)
        state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
        return state

    def step(self, state: brax_base.State, action: Array) -> brax_base.State:
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done > 0, jnp.zeros_like(state.info["steps"]), state.info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = jax.vmap(jax.random.split)(state.info["reset_key"])
        fresh = jax.vmap(self.env.unwrapped.reset)(keys[:, 1])
        done = state.done > 0

        def where_done(new, old):
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

        pipeline_state = jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state)
        state.info["reset_key"] = keys[:, 0]
        return state.replace(pipeline_state=pipeline_state, obs=where_done(fresh.obs, state.obs))


def wrap_for_training(
    env: brax_base.Env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn: Any = None
) -> brax_base.Wrapper:
    """``VmapWrapper`` + ``EpisodeWrapper`` + :class:`FreshResetWrapper`; pass as ``ppo.train(wrap_env_fn=...)``.

    brax's ``randomization_fn`` (which edits a brax ``System``) does not apply:
    these envs randomise themselves (:class:`Randomization`).
    """
    from brax.envs.wrappers import training

    if randomization_fn is not None:
        raise NotImplementedError(
            "randomization_fn: quadjax envs randomise their parameters themselves "
            "(pass randomization=quadjax.envs.Randomization(...) to the env)"
        )
    env = training.EpisodeWrapper(training.VmapWrapper(env), episode_length, action_repeat)
    return FreshResetWrapper(env)


class MeshWrapper(brax_base.Wrapper):
    """Shard a *batched* env (after ``VmapWrapper``) over ``mesh``'s vehicle axis.

    Every array with a leading batch axis in the state (and the reset keys) is
    constrained to ``NamedSharding(mesh, P(axis))``, so under ``jit`` each
    device steps its own share of the environments; results equal the
    unsharded env. The batch size must be divisible by the number of devices
    on ``axis``. Build the mesh with :func:`quadjax.vehicle_mesh`.
    """

    def __init__(self, env: brax_base.Env, mesh: jax.sharding.Mesh, axis: Optional[str] = None):
        super().__init__(env)
        self.mesh = mesh
        self.axis = axis or mesh.axis_names[0]

    def _constrain(self, tree: Any) -> Any:
        return constrain_vehicles(tree, self.mesh, self.axis)

    def reset(self, rng: Array) -> brax_base.State:
        return self._constrain(self.env.reset(self._constrain(rng)))

    def step(self, state: brax_base.State, action: Array) -> brax_base.State:
        return self._constrain(self.env.step(state, self._constrain(action)))


def _rotmat(q: Array) -> Array:
    rows = C.quat_to_rotmat_rows(C.unpack(q))
    return jnp.stack([jnp.stack(r) for r in rows])


def _tilt_deg(rot: Array) -> Array:
    """Angle between the body z axis and the world z axis, from ``W_R_B``."""
    return jnp.rad2deg(jnp.arccos(jnp.clip(rot[2, 2], -1.0, 1.0)))


def _unit_vector(rng: Array, dtype: Any) -> Array:
    v = jax.random.normal(rng, (3,), dtype)
    return v / jnp.maximum(jnp.linalg.norm(v), 1e-12)


def _in_ball(rng: Array, radius: float, dtype: Any) -> Array:
    k_dir, k_r = jax.random.split(rng)
    r = radius * jax.random.uniform(k_r, (), dtype) ** (1.0 / 3.0)
    return r * _unit_vector(k_dir, dtype)


#: The default ground of :class:`TakeOff` and :class:`Land`: softer than Ground()'s 30 Hz, for the environments'
#: 5 ms physics step.
TAKEOFF_GROUND = Ground(frequency=15.0)


class _OnGround(QuadEnv):
    """A :class:`QuadEnv` over a ground plane at z = 0 (:class:`quadjax.model.Ground`), checked stable for the
    physics step; ``rest_z`` is where a vehicle at rest sits (the plane's static penetration), ``height`` the
    task's height above the plane."""

    def __init__(self, preset_name: str, ground: Optional[Ground], start_radius: float, height: float, **kwargs: Any):
        if not (math.isfinite(height) and height > 0):
            raise ValueError(f"height = {height!r}: expected a height > 0 m")
        super().__init__(preset_name, **kwargs)
        ground = TAKEOFF_GROUND if ground is None else ground
        if not isinstance(ground, Ground):
            raise TypeError(f"ground = {ground!r}: expected a quadjax.model.Ground")
        h = self.control_dt / self.substeps
        stiff = 2.0 * ground.damping_ratio * 2.0 * math.pi * ground.frequency * h
        if stiff > 2.5:
            raise ValueError(
                f"ground: frequency {ground.frequency:g} Hz, damping ratio {ground.damping_ratio:g} with a {h:g} s "
                f"physics step gives 2 zeta omega dt = {stiff:.3g} > 2.5, which RK4 does not integrate stably; "
                f"raise substeps or soften the ground"
            )
        if not (math.isfinite(start_radius) and start_radius >= 0):
            raise ValueError(f"start_radius = {start_radius!r}: expected a radius >= 0 m")
        self.model = self.model.replace(ground=ground)
        self.start_radius, self.height = float(start_radius), float(height)
        self.rest_z = rest_height(ground, float(self.nominal.gravity))  # per unit mass: the same for every mass


class TakeOff(_OnGround):
    """Take off from the ground and hold a point: start at rest on a ground
    plane at z = 0 (:class:`quadjax.model.Ground`), motors idle, within
    ``start_radius`` m (horizontally) of below the target, which is
    ``height`` m up. Positions are world positions (the ground at z = 0).

    The default ground is softer than :class:`~quadjax.model.Ground`'s (15 Hz,
    1 mm of static penetration) so that the environment's 5 ms physics step
    integrates it stably (``2 ζ ω dt < 2.5``, checked).

    ``air_starts``: the fraction of episodes that start in the air instead, at
    rest with the rotors at hover, level, at a height drawn uniformly between
    the ground and the target: a curriculum for training (near the target,
    holding it pays at once; from the ground with motors off, a policy can
    settle for staying down); 0 (the default) is the task itself, which is
    how it is evaluated.
    """

    def __init__(
        self,
        preset_name: str = "crazyflie21",
        *,
        height: float = 1.0,
        start_radius: float = 0.3,
        ground: Optional[Ground] = None,
        air_starts: float = 0.0,
        **kwargs: Any,
    ):
        if not (isinstance(air_starts, (int, float)) and 0.0 <= air_starts <= 1.0):
            raise ValueError(f"air_starts = {air_starts!r}: expected a fraction of episodes in [0, 1]")
        super().__init__(preset_name, ground, start_radius, height, **kwargs)
        self.air_starts = float(air_starts)

    def _initial(self, rng, params):
        target = jnp.array([0.0, 0.0, self.height], self.dtype)
        k_xy, k_air, k_z = jax.random.split(rng, 3)
        xy = _in_ball(k_xy, self.start_radius, self.dtype)[:2]  # within the disc
        z, rotor = jnp.asarray(self.rest_z, self.dtype), jnp.zeros(4, self.dtype)
        if self.air_starts > 0.0:
            air = jax.random.uniform(k_air, (), self.dtype) < self.air_starts
            z_air = self.rest_z + (self.height - self.rest_z) * jax.random.uniform(k_z, (), self.dtype)
            z = jnp.where(air, z_air, z)
            rotor = jnp.where(air, jnp.full(4, hover_command(params), self.dtype), rotor)
        pos = jnp.concatenate([xy, z[None]])
        s = initial_state(self.model, params, pos=pos, rotor=rotor, dtype=self.dtype)
        return s, target, 0.0


class Land(_OnGround):
    """Land on a pad and stay there: start at rest in the air, level, rotors at
    hover, ``height`` m above the ground plane (z = 0) and within
    ``start_radius`` m (horizontally) of above the pad; the target is the pad:
    the origin's point at rest on the ground (z = ``rest_z``). A touchdown
    faster than ``touchdown_speed`` m/s downward (the vertical speed at the
    last control step above the plane, when the next one is on or in it) ends
    the episode like a crash. Ground as in :class:`TakeOff`.

    Reward: the common one plus ``landed_bonus`` at every step in contact with
    the ground (the centre of mass at or below the plane). Without it a policy
    settles for hovering a centimetre above the pad, which the distance terms
    reward almost as much as sitting on it (measured: 27.5 % of 1000 episodes
    on the ground at the end, all within 2 cm of the pad).
    """

    def __init__(
        self,
        preset_name: str = "crazyflie21",
        *,
        height: float = 1.0,
        start_radius: float = 0.3,
        touchdown_speed: float = 0.5,
        landed_bonus: float = 1.0,
        ground: Optional[Ground] = None,
        **kwargs: Any,
    ):
        if not (math.isfinite(touchdown_speed) and touchdown_speed > 0):
            raise ValueError(f"touchdown_speed = {touchdown_speed!r}: expected a speed > 0 m/s")
        if not (math.isfinite(landed_bonus) and landed_bonus >= 0):
            raise ValueError(f"landed_bonus = {landed_bonus!r}: expected a reward >= 0")
        super().__init__(preset_name, ground, start_radius, height, **kwargs)
        self.touchdown_speed, self.landed_bonus = float(touchdown_speed), float(landed_bonus)

    def _initial(self, rng, params):
        target = jnp.array([0.0, 0.0, self.rest_z], self.dtype)
        xy = _in_ball(rng, self.start_radius, self.dtype)[:2]
        pos = jnp.concatenate([xy, jnp.full((1,), self.height, self.dtype)])
        return (
            initial_state(self.model, params, pos=pos, rotor=jnp.full(4, hover_command(params)), dtype=self.dtype),
            target,
            0.0,
        )

    def _reward(self, qs: QuadState, look: SimpleNamespace, a: Array, a_prev: Array) -> Array:
        on_ground = qs.vehicle.pos[2] <= self.model.ground.height
        return super()._reward(qs, look, a, a_prev) + self.landed_bonus * on_ground.astype(self.dtype)

    def _terminal(self, qs: QuadState, nqs: QuadState) -> Array:
        ground = self.model.ground.height
        touch = (qs.vehicle.pos[2] > ground) & (nqs.vehicle.pos[2] <= ground)
        return touch & (qs.vehicle.vel[2] < -self.touchdown_speed)


ENVS = {
    "quadjax_hover": Hover,
    "quadjax_reach": Reach,
    "quadjax_figure8": Figure8,
    "quadjax_takeoff": TakeOff,
    "quadjax_land": Land,
}
for _name, _cls in ENVS.items():
    brax_envs.register_environment(_name, _cls)
