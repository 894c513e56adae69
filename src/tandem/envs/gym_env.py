"""gymnasium vector-env adapter for any :class:`~tandem.envs.vec_task.VecTask`, and the ids.

``gymnasium.make_vec("tandem/Bimanual-v0", num_envs=64)`` builds the free-play scene;
skill ids are registered by :mod:`tandem.skills` under ``tandem/<Skill>-v0``. Episodes auto-reset
in the same step (``AutoresetMode.SAME_STEP``): the final observation of an ended episode is
in ``infos["final_obs"]``.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from tandem.config import EnvConfig
from tandem.envs.vec_task import FreePlayTask, VecTask


class TandemVectorEnv(VectorEnv):
    """A gymnasium ``VectorEnv`` over a VecTask (no Python loop over environments)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, task: VecTask):
        self.task = task
        self.num_envs = task.num_envs
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (task.obs_dim,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (task.action_dim,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self.task.reset(seed=seed), {}

    def step(self, actions):
        obs, reward, terminated, truncated, extras = self.task.step(np.asarray(actions))
        return obs, reward, terminated, truncated, extras

    def close_extras(self, **kwargs) -> None:
        self.task.close()


def make_free_play(num_envs: int = 16, seed: int = 0, config: EnvConfig | None = None, **_: object):
    """Entry point of ``tandem/Bimanual-v0``."""
    cfg = config or EnvConfig()
    if cfg.num_envs != num_envs:
        import dataclasses

        cfg = dataclasses.replace(cfg, num_envs=num_envs)
    return TandemVectorEnv(FreePlayTask(cfg, seed=seed))


def register(env_id: str, entry: Callable[..., VectorEnv]) -> None:
    """Register a vector entry point under ``env_id`` (idempotent)."""
    if env_id not in gym.registry:
        gym.register(id=env_id, vector_entry_point=entry)


register("tandem/Bimanual-v0", make_free_play)
