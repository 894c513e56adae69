"""The array-in, array-out vectorised task contract, and the free-play task on the bare scene.

A :class:`VecTask` is what skills and the long-horizon task implement on top of
:class:`~tandem.envs.batched.BimanualEnv`. The gymnasium and stable-baselines3 adapters
(:mod:`tandem.envs.gym_env`, :mod:`tandem.envs.sb3`) wrap any VecTask.

``step(actions)`` returns ``(obs, reward, terminated, truncated, extras)``:

- ``obs`` [N, obs_dim] float32, ``reward`` [N] float32, ``terminated`` / ``truncated`` [N] bool;
- environments that are done are reset inside ``step``: ``obs`` is already the first
  observation of their next episode and ``extras["final_obs"]`` [N, obs_dim] holds the last
  observation of the one that ended (rows of other environments are undefined);
- ``extras["physics_error"]`` [N] bool marks environments reset after a physics blow-up
  (they count as truncated); tasks add their own keys, each an array [N].
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from tandem.config import EnvConfig
from tandem.envs.batched import BimanualEnv

ARM_ACTION = 4
"""Per arm: dx, dy, dz, dyaw in [-1, 1], scaled by the task's step limits."""


class VecTask(Protocol):
    num_envs: int
    obs_dim: int
    action_dim: int
    max_episode_steps: int

    def reset(self, seed: int | None = None) -> np.ndarray: ...

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]: ...

    def close(self) -> None: ...


def flat_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Both arms' proprioception and pad poses, and every box's state, as [N, D] float32."""
    n = obs["q"].shape[0]
    parts = [
        obs["q"],
        obs["qd"],
        obs["ee_pos"],
        obs["ee_quat"],
        obs["box_pos"],
        obs["box_quat"],
        obs["box_linvel"],
        obs["box_angvel"],
        obs["box_size"],
    ]
    return np.concatenate([p.reshape(n, -1) for p in parts], axis=1).astype(np.float32)


class FreePlayTask:
    """The bare scene under end-effector delta control: no reward, episodes end on time.

    It is the scene's own gymnasium environment (``tandem/Bimanual-v0``), for scripted
    motion, benchmarking and as the template that skill tasks follow. Action [N, 8]: per arm
    (left, right) dx, dy, dz (times ``max_step_m``) and dyaw (times ``max_step_rad``) applied
    to the current pad pose.
    """

    max_step_m = 0.05
    max_step_rad = 0.2

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0):
        self.cfg = cfg or EnvConfig()
        self.env = BimanualEnv(self.cfg, seed=seed)
        self.num_envs = self.env.num_envs
        self.action_dim = 2 * ARM_ACTION
        self.max_episode_steps = self.cfg.max_episode_steps
        self.env.reset()
        self.obs_dim = flat_observation(self.env.observe()).shape[1]

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.env.seed(seed)
        self.env.reset()
        return flat_observation(self.env.observe())

    def step(self, actions: np.ndarray):
        actions = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2, ARM_ACTION), -1, 1)
        obs = self.env.observe()
        pos = obs["ee_pos"] + actions[..., :3] * self.max_step_m
        yaw = obs["ee_yaw"] + actions[..., 3] * self.max_step_rad
        self.env.set_targets(pos, yaw)
        _, physics_error = self.env.step()
        truncated = (self.env.step_count >= self.max_episode_steps) | physics_error
        terminated = np.zeros(self.num_envs, dtype=bool)
        flat = flat_observation(self.env.observe())
        extras = {"final_obs": flat.copy(), "physics_error": physics_error}
        done = np.flatnonzero(truncated & ~physics_error)  # blown-up envs were reset already
        if done.size:
            self.env.reset(done)
            flat[done] = flat_observation(self.env.observe())[done]
        reward = np.zeros(self.num_envs, dtype=np.float32)
        return flat, reward, terminated, truncated, extras

    def close(self) -> None:
        pass
