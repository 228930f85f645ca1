"""The fenced step: a batched multi-stage step's arithmetic behind a conditional XLA cannot fold (CPU).

Used by :func:`quadjax.step` where :func:`quadjax._xla_cpu.fences` says so.
"""

from __future__ import annotations

import functools
from typing import Any

import jax

from quadjax.model import Model
from quadjax.stepping import finish, plain_step, step_to_components

__all__ = [
    "FENCE_MIN_BATCH",
    "fenced_step",
]

# Batches from this size on take the conditional in fenced_step. RK4, M
# vehicle-steps/s with / without it, step in a user's scan: N = 16: 1.9 / 3.2,
# 64: 5.8 / 3.3, 128: 3.9 / 4.5, 256: 5.5 / 4.6, 4096: 19.6 / 7.1; closed loop
# with the cascaded PID: 16: 2.0 / 2.2, 128: 3.4 / 2.6, 4096: 10.7 / 4.9. Below
# a few hundred vehicles XLA's choices vary; above, the conditional wins.
FENCE_MIN_BATCH = 129


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def fenced_step(model, params, state, command, dt, ext_force, ext_torque):
    """:func:`step` for multi-stage integrators on CPU; batched, its arithmetic sits behind a conditional.

    The packed state a step returns (``pos`` (3,), ``quat`` (4,), ...) goes
    into the next step, in a closed loop through the controller. XLA fuses
    each packed output with the whole multi-stage step that computes it,
    which its CPU emitters turn into slow strided code (RK4, N = 4096: 7.1 M
    vehicle-steps/s in a user's scan, 4.9 M with the cascaded PID). Behind a
    conditional XLA cannot fold, both branches this same computation, the
    step's results are written once as whole components and packed after
    (19.6 M and 10.7 M/s). The predicate reads one rotor speed of the state
    (``r == r``; a loop-invariant one, such as a held command, is hoisted and
    the fence lost); false (NaN) takes the other branch, which computes the
    same, so the result never depends on it. Unbatched, or for up to 128
    vehicles, the conditional costs as much as it saves or more: a
    ``custom_vmap`` rule, which sees the batch size, decides. Derivatives are
    those of the plain step.
    """
    return _batchable_step(model)(params, state, command, dt, ext_force, ext_torque)


@fenced_step.defjvp
def _fenced_step_jvp(model, primals, tangents):
    return jax.jvp(functools.partial(plain_step, model), primals, tangents)


@functools.lru_cache(maxsize=None)
def _batchable_step(model: Model) -> Any:
    @jax.custom_batching.custom_vmap
    def one(params, state, command, dt, ext_force, ext_torque):
        return plain_step(model, params, state, command, dt, ext_force, ext_torque)

    @one.def_vmap
    def batched(axis_size, in_batched, params, state, command, dt, ext_force, ext_torque):
        args = (params, state, command, dt, ext_force, ext_torque)
        axes = tuple(jax.tree.map(lambda b: 0 if b else None, in_batched))
        if axis_size < FENCE_MIN_BATCH:
            out = jax.vmap(functools.partial(plain_step, model), in_axes=axes)(*args)
        else:
            # the step's components behind the conditional, packed after it
            fn = jax.vmap(functools.partial(step_to_components, model), in_axes=axes)
            r = state.rotor.reshape(-1)[0]
            out = jax.vmap(finish)(jax.lax.cond(r == r, fn, fn, *args))
        return out, jax.tree.map(lambda _: True, out)

    return one
