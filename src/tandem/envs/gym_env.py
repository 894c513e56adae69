"""gymnasium adapters for any :class:`~tandem.envs.vec_task.VecTask`: a vector env and a single env.

Every tandem id (:mod:`tandem.registration`, registered on ``import tandem``) has both entry
points: ``gymnasium.make_vec(id, num_envs=64)`` gives a :class:`TandemVectorEnv` over one
batched task (no Python loop over environments), ``gymnasium.make(id)`` a :class:`TandemEnv`
over a one-environment task, so gymnasium's wrappers and checkers apply.

Spaces: a task may declare ``single_observation_space`` and ``single_action_space``; without
them observations are ``Box(-inf, inf, (obs_dim,), float32)`` and actions ``Box(-1, 1,
(action_dim,), float32)``.

The vector env resets episodes in the same step (``AutoresetMode.SAME_STEP``): the observation
of an env whose episode ended is already its next episode's first, and ``infos["final_obs"]``
[N, obs_dim] holds the last one of the ended episode (rows where ``infos["_final_obs"]`` is
False are undefined). ``infos`` holds the task's ``extras`` (arrays [N], see the task).

The single env returns the last observation of an ended episode and then expects ``reset()``
(the task has already begun a new episode inside; ``reset()`` begins another, so a seeded
run stays reproducible); its ``info`` holds the task's extras as scalars, for that one env.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from tandem.config import EnvConfig
from tandem.envs.vec_task import FreePlayTask, VecTask


def task_spaces(task: VecTask) -> tuple[gym.Space, gym.Space]:
    """The single-env observation and action spaces of ``task`` (module docstring)."""
    obs = getattr(task, "single_observation_space", None)
    act = getattr(task, "single_action_space", None)
    if obs is None:
        obs = gym.spaces.Box(-np.inf, np.inf, (task.obs_dim,), np.float32)
    if act is None:
        act = gym.spaces.Box(-1.0, 1.0, (task.action_dim,), np.float32)
    return obs, act


class TandemVectorEnv(VectorEnv):
    """A gymnasium ``VectorEnv`` over a VecTask (no Python loop over environments)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, task: VecTask):
        self.task = task
        self.num_envs = task.num_envs
        self.single_observation_space, self.single_action_space = task_spaces(task)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episodes in every env; with ``seed`` (an int), env i draws from the stream (seed, i)."""
        if seed is not None and not isinstance(seed, int | np.integer):
            raise ValueError(f"seed {seed!r} is invalid: accepted an int (env i then uses (seed, i)) or None")
        return self.task.reset(seed=seed), {}

    def step(self, actions):
        actions = actions if isinstance(actions, dict) else np.asarray(actions)
        obs, reward, terminated, truncated, extras = self.task.step(actions)
        extras["_final_obs"] = terminated | truncated
        return obs, reward, terminated, truncated, extras

    def close_extras(self, **kwargs) -> None:
        self.task.close()


class TandemEnv(gym.Env):
    """A gymnasium ``Env`` over a one-environment VecTask (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, task: VecTask):
        if task.num_envs != 1:
            raise ValueError(f"TandemEnv needs a task with one environment, got num_envs={task.num_envs}")
        self.task = task
        self.observation_space, self.action_space = task_spaces(task)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self.task.reset(seed=seed)[0].copy(), {}

    def step(self, action):
        if isinstance(action, dict):
            batched = {k: np.asarray(v)[None] for k, v in action.items()}
        else:
            batched = np.asarray(action)[None]
        obs, reward, terminated, truncated, extras = self.task.step(batched)
        done = bool(terminated[0] or truncated[0])
        ob = (extras["final_obs"] if done else obs)[0].copy()
        info = {k: _scalar(v[0]) for k, v in extras.items() if k != "final_obs"}
        return ob, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def close(self) -> None:
        self.task.close()


def _scalar(x):
    """A numpy row entry as a Python scalar (or a fresh array for a vector entry)."""
    x = np.asarray(x)
    return x.item() if x.ndim == 0 else x.copy()


def _free_play_task(num_envs: int, seed: int, config: EnvConfig | None) -> FreePlayTask:
    cfg = config or EnvConfig()
    if cfg.num_envs != num_envs:
        cfg = dataclasses.replace(cfg, num_envs=num_envs)
    return FreePlayTask(cfg, seed=seed)


def make_free_play(num_envs: int = 16, seed: int = 0, config: EnvConfig | None = None) -> TandemVectorEnv:
    """Vector entry point of ``tandem/Bimanual-v0``: the free-play scene on ``num_envs`` simulations."""
    return TandemVectorEnv(_free_play_task(num_envs, seed, config))


def make_free_play_env(seed: int = 0, config: EnvConfig | None = None) -> TandemEnv:
    """Single-env entry point of ``tandem/Bimanual-v0``."""
    return TandemEnv(_free_play_task(1, seed, config))
