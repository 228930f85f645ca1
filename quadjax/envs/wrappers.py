"""Wrappers: a fresh reset for every episode (:class:`FreshResetWrapper`, :func:`wrap_for_training`) and
sharding a batched environment over devices (:class:`MeshWrapper`)."""

from __future__ import annotations

from typing import Any, Optional

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base

from quadjax.simulation import constrain_vehicles

__all__ = [
    "FreshResetWrapper",
    "MeshWrapper",
    "wrap_for_training",
]

Array = jax.Array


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
