"""The factories behind tandem's gymnasium ids (:mod:`tandem.registration`), two per task.

``make_*_vec(..., num_envs)`` gives a :class:`~tandem.envs.gym_env.TandemVectorEnv` over one
batched task; ``make_*_env(...)`` a :class:`~tandem.envs.gym_env.TandemEnv` over a one-env
task. ``seed`` seeds the task at construction (``reset(seed=...)`` reseeds it), ``config`` is
the task's own config dataclass (defaults: the one its trainer uses).
"""

from __future__ import annotations

from pathlib import Path

from tandem.baselines import rl_scratch
from tandem.baselines.hrl import HRLConfig
from tandem.baselines.rl_scratch import RLScratchConfig
from tandem.config import ConfigError
from tandem.envs.gym_env import TandemEnv, TandemVectorEnv
from tandem.gym.bin_skills import BinSkillsTask, load_library
from tandem.skills import registry
from tandem.skills.task import RIGHT


# ----------------------------------------------------------------- skills
def _skill_task(skill: str, num_envs: int, seed: int, arm: int, config):
    return registry.make_task(skill, config, seed=seed, arm=arm, num_envs=num_envs)


def make_skill_vec(skill: str, num_envs: int = 16, seed: int = 0, arm: int = RIGHT, config=None) -> TandemVectorEnv:
    """``tandem/<Skill>-v0``: the skill's training task (``arm`` 0 left, 1 right, for one-arm skills)."""
    return TandemVectorEnv(_skill_task(skill, num_envs, seed, arm, config))


def make_skill_env(skill: str, seed: int = 0, arm: int = RIGHT, config=None) -> TandemEnv:
    return TandemEnv(_skill_task(skill, 1, seed, arm, config))


# ----------------------------------------------------------------- the flat bin task
def _config(cls: type, objects: int, config):
    """``config`` (checked against ``objects``) or the default ``cls(objects=objects)``."""
    if config is None:
        return cls(objects=objects)
    if not isinstance(config, cls):
        raise ConfigError(f"config must be a {cls.__name__}, got {type(config).__name__}")
    if config.objects != objects:
        raise ConfigError(f"config.objects = {config.objects} but this id is for {objects} object(s)")
    return config


def make_flat_vec(
    objects: int, num_envs: int = 16, seed: int = 0, config: RLScratchConfig | None = None
) -> TandemVectorEnv:
    """``tandem/BinFlat-<K>obj-v0``: the bin task with rl-scratch's observation, actions and reward."""
    cfg = _config(RLScratchConfig, objects, config)
    return TandemVectorEnv(rl_scratch.make_task(cfg, seed=seed, num_envs=num_envs))


def make_flat_env(objects: int, seed: int = 0, config: RLScratchConfig | None = None) -> TandemEnv:
    cfg = _config(RLScratchConfig, objects, config)
    return TandemEnv(rl_scratch.make_task(cfg, seed=seed, num_envs=1))


# ----------------------------------------------------------------- the hierarchical bin task
def _skills_task(objects, num_envs, seed, action, skills, config, layouts) -> BinSkillsTask:
    cfg = _config(HRLConfig, objects, config)
    return BinSkillsTask(cfg, load_library(skills), num_envs, seed=seed, action=action, layouts=layouts)


def make_skills_vec(
    objects: int,
    num_envs: int = 16,
    seed: int = 0,
    action: str = "discrete",
    skills: str | Path | None = None,
    config: HRLConfig | None = None,
    layouts: str | None = None,
) -> TandemVectorEnv:
    """``tandem/BinSkills-<K>obj-v0``: one step = one decision over the skills in ``skills``
    (default: the shipped ``checkpoints/skills``), episodes from the layout distribution
    ``layouts`` (None: the object count's default; two objects: ``mixed`` or ``sides``);
    :mod:`tandem.gym.bin_skills`."""
    return TandemVectorEnv(_skills_task(objects, num_envs, seed, action, skills, config, layouts))


def make_skills_env(
    objects: int,
    seed: int = 0,
    action: str = "discrete",
    skills: str | Path | None = None,
    config: HRLConfig | None = None,
    layouts: str | None = None,
) -> TandemEnv:
    return TandemEnv(_skills_task(objects, 1, seed, action, skills, config, layouts))
