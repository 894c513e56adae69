"""Skill registry: name -> (default config, spec class), with errors listing the names."""

from __future__ import annotations

from typing import Any

from tandem.config import ConfigError
from tandem.skills.bimanual import (
    BiPickPlaceConfig,
    BiPickPlaceSpec,
    BiPushConfig,
    BiPushSpec,
    BiRotateConfig,
    BiRotateSpec,
)
from tandem.skills.push import PushConfig, PushSpec
from tandem.skills.rotate import RotateConfig, RotateSpec
from tandem.skills.task import RIGHT, SkillTask

_SKILLS: dict[str, tuple[type, type]] = {
    "push": (PushConfig, PushSpec),
    "rotate": (RotateConfig, RotateSpec),
    "bi_push": (BiPushConfig, BiPushSpec),
    "bi_rotate": (BiRotateConfig, BiRotateSpec),
    "bi_pick_place": (BiPickPlaceConfig, BiPickPlaceSpec),
}


def register(name: str, config_cls: type, spec_cls: type) -> None:
    """Add a skill; its config needs ``num_envs`` and ``env`` fields."""
    _SKILLS[name] = (config_cls, spec_cls)


def names() -> list[str]:
    return sorted(_SKILLS)


def _entry(name: str) -> tuple[type, type]:
    if name not in _SKILLS:
        raise ConfigError(f"unknown skill {name!r}: accepted {names()}")
    return _SKILLS[name]


def spec_class(name: str) -> type:
    return _entry(name)[1]


def default_config(name: str) -> Any:
    """The skill's default (resolved) config dataclass."""
    return _entry(name)[0]()


def make_task(
    name: str,
    cfg: Any = None,
    seed: int = 0,
    arm: int = RIGHT,
    num_envs: int | None = None,
    warm_starts: bool = True,
) -> SkillTask:
    """A batched task running skill ``name``; ``arm`` 0 (left) or 1 (right) for one-arm skills;
    ``warm_starts`` off for evaluation (see :class:`~tandem.skills.task.SkillTask`)."""
    cfg_cls, spec_cls = _entry(name)
    cfg = cfg if cfg is not None else cfg_cls()
    if not isinstance(cfg, cfg_cls):
        raise ConfigError(f"skill {name!r} needs a {cfg_cls.__name__}, got {type(cfg).__name__}")
    return SkillTask(spec_cls(cfg), num_envs or cfg.num_envs, cfg.env, seed=seed, arm=arm, warm_starts=warm_starts)
