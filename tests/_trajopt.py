"""iLQR in the chunks ``quadjax optimize`` runs it in, for the tests that compare the command line with the library."""

import functools

import jax
import jax.numpy as jnp

from quadjax import trajopt as T


@functools.lru_cache(maxsize=None)
def _jitted():
    return jax.jit(T.ilqr_start, static_argnums=0), jax.jit(T.ilqr_continue, static_argnums=(0, 4))


def ilqr_in_chunks(model, params, prob, us, iterations: int, chunk: int):
    """``trajopt.ilqr(..., iterations)``'s solution from ``ilqr_start``, ``ilqr_continue`` ``chunk`` iterations at a
    time and ``ilqr_result``: the programs ``quadjax optimize`` compiles (jitted the same way), so that of a
    command-line run and this on the same problem, the second loads them from the tests' compilation cache."""
    start, more = _jitted()
    state, costs = start(model, params, prob, us), []
    for _ in range(iterations // chunk):
        state, hist = more(model, params, prob, state, chunk)
        costs.append(hist)
    return T.ilqr_result(prob, state, jnp.concatenate(costs))[0]
