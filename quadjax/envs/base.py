"""The environment base class :class:`QuadEnv`: physics, actions, observations, reward, termination and
domain randomisation shared by every task (see :mod:`quadjax.envs`)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base

from quadjax import _components as C
from quadjax import control, dynamics
from quadjax._pytree import pytree_dataclass
from quadjax.envs._geometry import in_ball, rotmat, tilt_deg, unit_vector
from quadjax.model import Model, State, initial_state
from quadjax.params import Params, astype, hover_command, preset, thrust_to_command, validate_params
from quadjax.stepping import step_components

__all__ = [
    "ACTIONS",
    "DEFAULT_RANDOMIZATION",
    "Look",
    "ObservationNoise",
    "QuadEnv",
    "QuadState",
    "Randomization",
    "RewardWeights",
]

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
class Look:
    """What observation, reward and termination share, computed once per step.

    Attributes:
      ref_pos, ref_vel: (3,) the reference position (m) and velocity (m/s), world frame.
      rot: (3, 3) the body-to-world rotation matrix ``W_R_B``.
      distance: () m, ``|p - ref_pos|``.
    """

    ref_pos: Array
    ref_vel: Array
    rot: Array
    distance: Array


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
        metrics = {"distance": look.distance, "tilt_deg": tilt_deg(look.rot)}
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
        metrics = dict(state.metrics, distance=look.distance, tilt_deg=tilt_deg(look.rot))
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
        direction = unit_vector(ks[5], self.dtype)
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

    def _look(self, qs: QuadState) -> Look:
        """What observation, reward and termination share, computed once per step."""
        ref_pos, ref_vel = self.reference(qs)
        return Look(
            ref_pos=ref_pos,
            ref_vel=ref_vel,
            rot=rotmat(qs.vehicle.quat),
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

    def _obs(self, qs: QuadState, look: Look, rng: Array) -> Array:
        v = qs.vehicle
        groups = [v.pos - look.ref_pos, v.vel - look.ref_vel, look.rot.reshape(9), v.omega]
        stds = (self.obs_noise.pos, self.obs_noise.vel, self.obs_noise.rot, self.obs_noise.omega)
        keys = jax.random.split(rng, 4)
        groups = [
            g + s * jax.random.normal(k, g.shape, self.dtype) if s > 0 else g for g, s, k in zip(groups, stds, keys)
        ]
        return jnp.concatenate(groups + [qs.action] + self._extra_obs(look))

    def _extra_obs(self, look: Look) -> list:
        return []

    def _reward(self, qs: QuadState, look: Look, a: Array, a_prev: Array) -> Array:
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
        pos = centre + in_ball(k_pos, radius, self.dtype)
        axis = unit_vector(k_axis, self.dtype)
        angle = jnp.deg2rad(tilt_deg) * jax.random.uniform(k_angle, (), self.dtype)
        quat = jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])
        return initial_state(
            self.model, params, pos=pos, quat=quat, rotor=jnp.full(4, hover_command(params)), dtype=self.dtype
        )
