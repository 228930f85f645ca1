"""brax environments: hover, reach a random target, track a figure-8, take off, land (the ``rl`` extra).

Modules: :mod:`~quadjax.envs.base` (:class:`QuadEnv`, randomisation, noise,
reward weights), :mod:`~quadjax.envs.tasks` (the five tasks),
:mod:`~quadjax.envs.wrappers`, :mod:`~quadjax.envs.gym_vector` (a gymnasium
``VectorEnv`` for torch-based libraries), :mod:`~quadjax.envs.export` (a
trained policy as one C file).

Importing this package registers five environments with brax's registry::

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

from quadjax.envs import (
    _requires,  # noqa: F401  (first: a clear error without the rl extra)
    base,
    export,
    gym_vector,
    tasks,
    wrappers,
)
from quadjax.envs.base import (
    ACTIONS,
    DEFAULT_RANDOMIZATION,
    Look,
    ObservationNoise,
    QuadEnv,
    QuadState,
    Randomization,
    RewardWeights,
)
from quadjax.envs.export import export_policy_c, policy_c_source
from quadjax.envs.gym_vector import GymVectorEnv
from quadjax.envs.tasks import ENVS, TAKEOFF_GROUND, Figure8, Hover, Land, Reach, TakeOff
from quadjax.envs.wrappers import FreshResetWrapper, MeshWrapper, wrap_for_training

__all__ = [
    "ACTIONS",
    "DEFAULT_RANDOMIZATION",
    "ENVS",
    "TAKEOFF_GROUND",
    "Figure8",
    "FreshResetWrapper",
    "GymVectorEnv",
    "Hover",
    "Land",
    "Look",
    "MeshWrapper",
    "ObservationNoise",
    "QuadEnv",
    "QuadState",
    "Randomization",
    "Reach",
    "RewardWeights",
    "TakeOff",
    "base",
    "export",
    "export_policy_c",
    "gym_vector",
    "policy_c_source",
    "tasks",
    "wrap_for_training",
    "wrappers",
]
