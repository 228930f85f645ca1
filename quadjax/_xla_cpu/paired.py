"""The paired loop: held commands, two steps per loop iteration, for XLA's classic CPU emitters.

Used by :func:`quadjax.simulate` where :func:`quadjax._xla_cpu.pairs_steps` says so.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from quadjax.model import Model
from quadjax.params import Params
from quadjax.stepping import stepper

__all__ = [
    "paired_loop",
]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def paired_loop(
    model: Model, num_steps: int, params: Params, state: Any, held: tuple, dt: Any, ext_force: Any, ext_torque: Any
) -> Any:
    """The final component state after ``num_steps`` steps holding ``held``, two steps per loop iteration.

    The first step of each pair sits behind a conditional that is always
    taken (``i >= 0`` on the loop index, which XLA does not prove). XLA cannot
    fuse across it, so the second step reads the first one's outputs instead
    of the loop-carried state, and the loop needs none of the copies of
    carried components a one-step body makes: with XLA's classic CPU emitters,
    batched Euler at N = 4096 runs about 1.3x the vehicle-steps per second.
    Same arithmetic as one step per iteration. Derivatives (``jvp``, and
    through it ``grad``) are those of the one-step loop, which differentiates
    faster than the conditional.
    """
    one = stepper(model, params, dt, ext_force, ext_torque)
    pairs, odd = divmod(num_steps, 2)

    def body(s, i):
        s = jax.lax.cond(i >= 0, lambda z: one(z, held), lambda z: z, s)
        return one(s, held), None

    state, _ = jax.lax.scan(body, state, jnp.arange(pairs))
    return one(state, held) if odd else state


@paired_loop.defjvp
def _paired_loop_jvp(model, num_steps, primals, tangents):
    def plain(params, state, held, dt, ext_force, ext_torque):
        one = stepper(model, params, dt, ext_force, ext_torque)
        return jax.lax.scan(lambda s, _: (one(s, held), None), state, None, length=num_steps)[0]

    return jax.jvp(plain, primals, tangents)
