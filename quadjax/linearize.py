"""The flat state and step that trajectory optimisation and the linear controllers share.

Below both :mod:`quadjax.trajopt` and :mod:`quadjax.control` (neither imports the other at
the top): the 17-vector state ``x = (pos, vel, quat wxyz, omega, rotor)``, one step of the
quaternion model on it (what ``jax.jacfwd`` linearises), and the reparameterisation of the
commands that keeps them inside their bounds. ``p`` in :func:`to_command` and
:func:`from_command` is anything with ``u_min`` and ``u_max`` (a :class:`quadjax.trajopt.Problem`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from quadjax import _components as C
from quadjax import dynamics
from quadjax.model import Model, State
from quadjax.params import Params
from quadjax.stepping import step_components

__all__ = [
    "flat_step",
    "from_command",
    "state_to_vec",
    "to_command",
    "vec_to_state",
]

Array = jax.Array


def state_to_vec(s: State) -> Array:
    """(..., 17) = pos, vel, quat, omega, rotor."""
    return jnp.concatenate([s.pos, s.vel, s.quat, s.omega, s.rotor], axis=-1)


def vec_to_state(x: Array, n: int = 4) -> State:
    q = x[..., 6:10]
    return State(
        pos=x[..., 0:3],
        vel=x[..., 3:6],
        quat=q / jnp.linalg.norm(q, axis=-1, keepdims=True),
        omega=x[..., 10:13],
        rotor=x[..., 13 : 13 + n],
    )


def flat_step(model: Model, params: Params, x: Array, u: Array, dt: Any) -> Array:
    """One step of the quaternion model on the flat state: ``x_next = f(x, u)`` (17,) for one vehicle.

    The same arithmetic as :func:`quadjax.step`, assembled with ``jnp.stack``
    from the scalar components: under ``vmap`` of ``jax.jacfwd`` (linearising
    along a trajectory) this is about 1000x faster on CPU than going through
    the packed state, whose slice updates XLA batches very poorly.
    """
    if model.formulation != "quaternion":
        raise ValueError(f"trajectory optimisation uses the quaternion formulation, got {model.formulation!r}")
    cp = dynamics.component_params(model, params)
    q = x[6:10]
    s = State(
        pos=C.unpack(x[0:3]),
        vel=C.unpack(x[3:6]),
        quat=C.normalize(C.unpack(q)),
        omega=C.unpack(x[10:13]),
        rotor=C.unpack(x[13:]),
    )
    out = step_components(model, cp, s, C.unpack(u), dt, normalize_input=False)
    comps = list(out.pos) + list(out.vel) + list(C.normalize(out.quat)) + list(out.omega) + list(out.rotor)
    return jnp.stack(comps, axis=-1)


def to_command(p: Any, z: Array) -> Array:
    """``u = u_min + (u_max - u_min) · sigmoid(z)``: always inside the bounds, gradients never cut."""
    return p.u_min + (p.u_max - p.u_min) * jax.nn.sigmoid(z)


def from_command(p: Any, u: Array) -> Array:
    """Inverse of :func:`to_command` (commands at a bound map to ±9.2, just inside)."""
    frac = jnp.clip((u - p.u_min) / (p.u_max - p.u_min), 1e-4, 1.0 - 1e-4)
    return jnp.log(frac) - jnp.log1p(-frac)
