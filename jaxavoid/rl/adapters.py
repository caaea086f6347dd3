"""Adapters of :class:`~jaxavoid.rl.env.AvoidEnv` for other training loops.

- :func:`legacy`: PureJaxRL's five-value step, ``(obs, state, reward, done, info)`` with
  ``done = terminated or truncated`` (gymnax before 1.0), ``info["terminated"]``, ``info["truncated"]`` and
  ``info["discount"]`` (0 where terminated, else 1) kept, so a loop can still bootstrap truncated steps.
- :class:`AvoidVectorEnv`: a :class:`gymnasium.vector.VectorEnv` of N environments stepped in one jitted, vmapped
  call, NumPy in and out. Its autoreset mode is ``SAME_STEP`` (declared in ``metadata["autoreset_mode"]``): an
  environment that ends returns the first observation of its next episode at once, and the last observation of the
  ended one is ``infos["final_obs"][i]`` where ``infos["_final_obs"][i]`` (gymnax's own auto-reset, unchanged).
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from jaxavoid.rl.env import AvoidEnv


class LegacyEnv:
    """``env`` with the five-value step of gymnax 0.x (module docstring); everything else passes through."""

    def __init__(self, env: AvoidEnv):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self, key, params=None):
        return self._env.reset(key, params)

    def step(self, key, state, action, params=None):
        obs, state, reward, terminated, truncated, info = self._env.step(key, state, action, params)
        info = {**info, "discount": jnp.where(terminated, 0.0, 1.0)}
        return obs, state, reward, terminated | truncated, info


def legacy(env: AvoidEnv) -> LegacyEnv:
    """PureJaxRL's five-value step for ``env`` (module docstring)."""
    return LegacyEnv(env)


def _box(space) -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(np.asarray(space.low, np.float32) * np.ones(space.shape, np.float32),
                                np.asarray(space.high, np.float32) * np.ones(space.shape, np.float32),
                                space.shape, np.float32)


class AvoidVectorEnv(gymnasium.vector.VectorEnv):
    """N :class:`~jaxavoid.rl.env.AvoidEnv` environments as one Gymnasium vector environment (module docstring).

    Args:
        env: the environment.  num_envs: N.  params: its :class:`~jaxavoid.rl.env.EnvParams` (default: its own).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env: AvoidEnv, num_envs: int, params=None):
        self.env, self.num_envs = env, int(num_envs)
        self.params = env.default_params if params is None else params
        self.single_observation_space = _box(env.observation_space(self.params))
        self.single_action_space = _box(env.action_space(self.params))
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
        self._step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
        self._key, self._state = jax.random.PRNGKey(0), None

    def reset(self, *, seed: int | None = None, options=None):
        """(obs (N, D), infos {}) of N fresh episodes; ``seed`` reseeds the environments' key."""
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, key = jax.random.split(self._key)
        obs, self._state = self._reset(jax.random.split(key, self.num_envs), self.params)
        return np.asarray(obs), {}

    def step(self, actions):
        """(obs, rewards, terminations, truncations, infos), each with leading axis N (module docstring)."""
        if self._state is None:
            raise RuntimeError("AvoidVectorEnv.step before reset")
        self._key, key = jax.random.split(self._key)
        actions = jnp.asarray(actions, jnp.float32).reshape(self.action_space.shape)
        obs, self._state, reward, terminated, truncated, info = self._step(
            jax.random.split(key, self.num_envs), self._state, actions, self.params)
        ended = np.asarray(terminated | truncated)
        infos = {name: np.asarray(value) for name, value in info.items() if name != "final_observation"}
        infos |= {"final_obs": np.asarray(info["final_observation"]), "_final_obs": ended}
        return (np.asarray(obs), np.asarray(reward), np.asarray(terminated), np.asarray(truncated), infos)
