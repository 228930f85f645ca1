"""The component stepper every loop is built from, and the plain step on packed states.

A *component state* has fields that are tuples of scalars (see
:mod:`quadjax._components`): once vmapped, one contiguous array per
component, which is what makes batched loops fast. :func:`step_components`
advances one; :func:`stepper` binds a vehicle's parameters, step and external
forces to it (one step of :func:`quadjax.rollout`'s loop); :func:`plain_step`
is :func:`quadjax.step` on packed arrays without any backend-specific code
generation (:mod:`quadjax._xla_cpu` wraps the same arithmetic).
"""

from __future__ import annotations

import functools
from typing import Any

import jax.numpy as jnp

from quadjax import _components as C
from quadjax import dynamics
from quadjax.integrators import Tableau, VectorField, explicit_rk_scan, get_integrator
from quadjax.model import Model
from quadjax.params import Params

__all__ = [
    "finish",
    "plain_step",
    "step_components",
    "step_to_components",
    "stepper",
]


def step_components(
    model: Model,
    p: Any,
    state: Any,
    command: tuple,
    dt: Any,
    ext_force=None,
    ext_torque=None,
    normalize_input: bool = True,
    loop_stages: bool = False,
) -> Any:
    """One step on a state whose fields are tuples of scalars (see :mod:`quadjax._components`).

    The component stepper every loop is built from: :func:`rollout` and :func:`simulate` here, the
    brax environments (:mod:`quadjax.envs`) and the flat step of trajectory optimisation
    (:func:`quadjax.linearize.flat_step`). ``p`` is :func:`quadjax.dynamics.component_params` of the
    parameters, ``command`` a tuple of the rotors' commands.

    The quaternion is renormalised on the way *in* (Dorsey's notes §G), so every step
    integrates from a unit quaternion while the loop carry may hold the
    unnormalised result of the previous step: the same arithmetic as
    normalising after each step, without a separate pass over memory.
    Callers normalise what they hand out (:func:`finish`); :func:`step`,
    whose output is always normalised, skips the entry normalisation (doing
    both would chain two normalisations per step, which XLA's CPU fusion
    emitters handle very badly inside user loops).

    With ``loop_stages`` a chained tableau (midpoint, Heun, RK4) runs its stages in a loop
    (:func:`quadjax.integrators.explicit_rk_scan`): the program holds the dynamics once instead of once
    per stage and compiles faster, with the same arithmetic. Other integrators ignore it.
    """
    if normalize_input and hasattr(state, "quat"):
        state = state.replace(quat=C.normalize(state.quat))
    profile = dynamics.motor_profile_components(model, p, state.rotor, command)

    def field_at(rotors: tuple, y: Any) -> Any:
        """The vector field with the rotors' speeds and rates ``rotors`` (``profile``'s at some point of the step)."""
        return dynamics.vector_field_components(model, p, y, *rotors, ext_force, ext_torque)

    def field(c: float, y: Any) -> Any:
        return field_at(profile(c, dt), y)

    def rates(c: float, y: Any) -> dict:
        rotor, rotor_rate = profile(c, dt)
        return dynamics.rates_components(model, p, y, rotor, rotor_rate, ext_force, ext_torque)

    integrator = get_integrator(model.integrator)
    y = state.replace(rotor=None)
    if loop_stages and isinstance(integrator, Tableau) and integrator.num_stages > 1 and integrator.chained:
        y = explicit_rk_scan(integrator, lambda c: profile(c, dt), field_at, y, dt)
    else:
        system = VectorField(field, rates, lambda y: dynamics.kinematics_components(model, y))
        y = integrator.step(system, y, dt)
    return y.replace(rotor=profile(1.0, dt)[0])


def finish(state: Any, stack: bool = False) -> Any:
    """Normalise the quaternion of a component state and pack it into arrays."""
    if hasattr(state, "quat"):
        state = state.replace(quat=C.normalize(state.quat))
    return C.pack_tree(state, stack=stack)


def stepper(model: Model, params: Params, dt: Any, ext_force: Any, ext_torque: Any, loop_stages: bool = False) -> Any:
    """``(component state, component command) -> component state``: one step of ``rollout``'s loop."""
    ef = None if ext_force is None else C.unpack(jnp.asarray(ext_force))
    et = None if ext_torque is None else C.unpack(jnp.asarray(ext_torque))
    p = dynamics.component_params(model, params)
    return functools.partial(step_components, model, p, dt=dt, ext_force=ef, ext_torque=et, loop_stages=loop_stages)


def plain_step(model, params, state, command, dt, ext_force, ext_torque):
    return finish(step_to_components(model, params, state, command, dt, ext_force, ext_torque))


def step_to_components(model, params, state, command, dt, ext_force, ext_torque):
    one = stepper(model, params, dt, ext_force, ext_torque)
    return one(C.unpack_tree(state), C.unpack(command), normalize_input=False)
