"""Closed-loop rollouts of any controller against a time-varying reference."""

from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp

from quadjax.control.pid import Controller
from quadjax.model import Model, State
from quadjax.params import Params
from quadjax.simulation import rollout

__all__ = [
    "track",
]

Array = jax.Array


def track(
    model: Model,
    params: Params,
    controller: Controller,
    reference: Callable[[Array], Any],
    state: State,
    dt: float,
    num_steps: int,
    *,
    controller_params: Optional[Params] = None,
    substeps: int = 1,
) -> tuple[State, Array]:
    """Fly ``controller`` against ``reference(t)`` for ``num_steps`` control periods of ``dt``.

    The plant uses ``params``; the controller believes ``controller_params``
    (default the same). The physics takes ``substeps`` steps per control
    period. Returns the states after each period (T, ...) and the commands
    (T, n). Pure: ``vmap`` it over initial states and per-vehicle params.
    """
    cparams = params if controller_params is None else controller_params

    def body(carry, k):
        s, cs = carry
        u, cs = controller.update(cs, s, reference(k * dt), cparams, dt)
        s = rollout(model, params, s, u, dt / substeps, num_steps=substeps, trajectory=False)
        return (s, cs), (s, u)

    (_, _), (states, commands) = jax.lax.scan(body, (state, controller.init(cparams)), jnp.arange(num_steps))
    return states, commands
