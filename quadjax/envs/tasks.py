"""The tasks: hover, reach, figure-8, take-off and landing; importing :mod:`quadjax.envs` registers them
with brax (:data:`ENVS`)."""

from __future__ import annotations

import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
from brax import envs as brax_envs

from quadjax.control import figure_eight
from quadjax.envs._geometry import in_ball
from quadjax.envs.base import Look, QuadEnv, QuadState
from quadjax.model import STABLE_CONTACT, Ground, initial_state, rest_height
from quadjax.params import hover_command

__all__ = [
    "ENVS",
    "Figure8",
    "Hover",
    "Land",
    "Reach",
    "TAKEOFF_GROUND",
    "TakeOff",
]

Array = jax.Array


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
        target = in_ball(k_t, self.target_radius, self.dtype)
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
        stiff = ground.contact_number(h)
        if stiff > STABLE_CONTACT:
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
        xy = in_ball(k_xy, self.start_radius, self.dtype)[:2]  # within the disc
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
        xy = in_ball(rng, self.start_radius, self.dtype)[:2]
        pos = jnp.concatenate([xy, jnp.full((1,), self.height, self.dtype)])
        return (
            initial_state(self.model, params, pos=pos, rotor=jnp.full(4, hover_command(params)), dtype=self.dtype),
            target,
            0.0,
        )

    def _reward(self, qs: QuadState, look: Look, a: Array, a_prev: Array) -> Array:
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
