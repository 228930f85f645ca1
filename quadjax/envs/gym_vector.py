"""A gymnasium ``VectorEnv`` over a quadjax brax environment, for torch-based RL libraries.

    from quadjax.envs import Hover
    from quadjax.envs.gym_vector import GymVectorEnv

    venv = GymVectorEnv(Hover(), num_envs=1024, episode_length=200, seed=0)
    obs, info = venv.reset()                       # numpy (1024, 22) float32
    obs, reward, terminated, truncated, info = venv.step(actions)   # actions: (1024, 4) in [-1, 1]

All environments step together in one jitted call; arrays cross to numpy at
the boundary. Autoreset follows gymnasium's default, ``NEXT_STEP``, which its
own vector wrappers (``RecordEpisodeStatistics``, ``NormalizeObservation``,
``NormalizeReward``, ...) expect: the ``step`` in which an environment
terminates or reaches ``episode_length`` returns that episode's last
observation; the next ``step`` resets it (a fresh key: fresh randomised
parameters and start), ignores its action and returns the new episode's first
observation with reward 0 and neither flag set. ``autoreset_mode=
AutoresetMode.SAME_STEP`` resets inside the same ``step`` instead: the
returned observation is the new episode's first one and the finished
episode's last is in ``info["final_obs"]`` where ``info["_final_obs"]`` is
true. Needs the ``rl`` extra (brax and gymnasium).
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

__all__ = [
    "GymVectorEnv",
]


class GymVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of a quadjax env (:mod:`quadjax.envs`) as one gymnasium vector env.

    Args:
      env: a single-vehicle quadjax brax env (e.g. :class:`quadjax.envs.Hover`).
      num_envs: number of environments.
      episode_length: control steps before truncation.
      seed: seed of the first ``reset`` when none is given there.
      autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default) or ``SAME_STEP`` (see the module docstring).
    """

    def __init__(
        self,
        env: Any,
        num_envs: int,
        episode_length: int = 200,
        seed: int = 0,
        autoreset_mode: AutoresetMode = AutoresetMode.NEXT_STEP,
    ):
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs = {num_envs!r}: expected an integer >= 1")
        if not (isinstance(episode_length, int) and episode_length >= 1):
            raise ValueError(f"episode_length = {episode_length!r}: expected an integer >= 1")
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode = {autoreset_mode!r}: expected AutoresetMode.NEXT_STEP or SAME_STEP")
        self.metadata = {"autoreset_mode": autoreset_mode, "render_modes": []}
        self.env, self.num_envs, self.episode_length = env, num_envs, episode_length
        next_step = autoreset_mode == AutoresetMode.NEXT_STEP
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._seed = seed
        self._state = self._steps = self._key = self._pending = None
        reset = jax.vmap(env.reset)

        def _reset(key):
            key, sub = jax.random.split(key)
            return reset(jax.random.split(sub, num_envs)), key

        def pick(mask, a, b):
            return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)

        def _step(state, steps, key, pending, action):
            nxt = jax.vmap(env.step)(state, action)
            steps = steps + 1
            terminated = nxt.done > 0
            truncated = (steps >= episode_length) & ~terminated
            finished = terminated | truncated
            fresh, key = _reset(key)
            if next_step:  # the envs that finished last step start over now; the others step
                out = pick(pending, fresh, nxt)
                reward = jnp.where(pending, 0.0, nxt.reward)
                terminated, truncated = terminated & ~pending, truncated & ~pending
                steps = jnp.where(pending, 0, steps)
                return out, steps, key, terminated | truncated, out.obs, reward, terminated, truncated
            out = pick(finished, fresh, nxt)
            steps = jnp.where(finished, 0, steps)
            return out, steps, key, finished, nxt.obs, nxt.reward, terminated, truncated

        self._reset_fn = jax.jit(_reset)
        self._step_fn = jax.jit(_step)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Reset every environment; returns ``(obs, info)`` (numpy)."""
        if options:
            raise ValueError(f"options = {options!r}: GymVectorEnv.reset takes no options")
        seed = self._seed if seed is None else seed
        self._state, self._key = self._reset_fn(jax.random.PRNGKey(seed))
        self._steps = jnp.zeros(self.num_envs, jnp.int32)
        self._pending = jnp.zeros(self.num_envs, bool)
        return np.asarray(self._state.obs), {}

    def step(self, actions: Any):
        """Step every environment; returns ``(obs, reward, terminated, truncated, info)`` (numpy)."""
        if self._state is None:
            raise RuntimeError("GymVectorEnv.step called before reset()")
        actions = np.asarray(actions, np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions has shape {actions.shape}, expected {self.action_space.shape}")
        self._state, self._steps, self._key, finished, obs, reward, terminated, truncated = self._step_fn(
            self._state, self._steps, self._key, self._pending, jnp.asarray(actions)
        )
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            self._pending = finished
            info = {}
        else:
            info = {"final_obs": np.asarray(obs), "_final_obs": np.asarray(finished)}
        return (np.asarray(self._state.obs), np.asarray(reward), np.asarray(terminated), np.asarray(truncated), info)
