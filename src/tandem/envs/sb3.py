"""stable-baselines3 ``VecEnv`` adapter for any :class:`~tandem.envs.vec_task.VecTask`.

SB3 wants per-environment info dicts with ``terminal_observation`` and
``TimeLimit.truncated``; this is the only place tandem builds them.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from tandem.envs.vec_task import VecTask


class SB3VecEnv(VecEnv):
    """Wraps a VecTask; extras arrays become per-env infos (only the keys in ``info_keys``)."""

    def __init__(self, task: VecTask, info_keys: tuple[str, ...] = ()):
        self.task = task
        obs_space = gym.spaces.Box(-np.inf, np.inf, (task.obs_dim,), np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, (task.action_dim,), np.float32)
        super().__init__(task.num_envs, obs_space, act_space)
        self.info_keys = info_keys
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs = self.task.reset(seed=self._seed)
        self._seed = None
        return obs

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [seed] * self.num_envs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, extras = self.task.step(self._actions)
        done = terminated | truncated
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            values = extras[key]
            for i in range(self.num_envs):
                infos[i][key] = values[i]
        final = extras["final_obs"]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = final[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward, done, infos

    def close(self) -> None:
        self.task.close()

    def get_attr(self, attr_name, indices=None):
        # SB3 asks every env for render_mode; tasks render through tandem.sim.render instead.
        value = None if attr_name == "render_mode" else getattr(self.task, attr_name)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.task, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.task, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
