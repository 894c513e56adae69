"""The skill library the executor runs: ids, which arms each occupies, and their policies.

Skill ids are fixed, so schedulers and datasets agree: 0 ``wait`` (scripted), then the five
learned skills. omega is padded to ``OMEGA_DIM`` with zeros; each skill reads its own
first dimensions (``OMEGA_USED``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tandem.skills import registry
from tandem.skills.policy import SkillPolicy

SKILLS = ("wait", "push", "rotate", "bi_push", "bi_rotate", "bi_pick_place")
WAIT = 0
BIMANUAL = np.array([False, False, False, True, True, True])
OMEGA_DIM = 4
OMEGA_USED = {"wait": 0, "push": 2, "rotate": 1, "bi_push": 2, "bi_rotate": 1, "bi_pick_place": 4}
"""omega dimensions a scheduler chooses per skill: push/bi_push (x, y), rotate/bi_rotate (yaw),
bi_pick_place (x, y, z, yaw)."""


def skill_id(name: str) -> int:
    if name not in SKILLS:
        raise ValueError(f"unknown skill {name!r}: accepted {list(SKILLS)}")
    return SKILLS.index(name)


@dataclass
class LoadedSkill:
    name: str
    spec: object
    policy: object
    """Anything with ``act(features [n, D]) -> actions [n, A]``."""
    timeout_s: float


class SkillLibrary:
    """Specs and policies of the learned skills, loaded from ``root/<name>/``."""

    def __init__(self, skills: dict[str, LoadedSkill]):
        self.skills = skills

    @classmethod
    def load(cls, root: str | Path = "checkpoints/skills", names: tuple[str, ...] = SKILLS[1:]) -> SkillLibrary:
        """Load every learned skill's shipped checkpoint (safetensors + JSON); refuse bad ones."""
        root = Path(root)
        skills = {}
        for name in names:
            cfg = registry.default_config(name)
            spec = registry.spec_class(name)(cfg)
            task_dims = _dims(name)
            policy = SkillPolicy.load(root / name, skill=name, obs_dim=task_dims[0], action_dim=task_dims[1])
            skills[name] = LoadedSkill(name, spec, policy, cfg.timeout_s)
        return cls(skills)

    @classmethod
    def with_policies(cls, policies: dict[str, object]) -> SkillLibrary:
        """A library from given policy objects (tests, scripted stand-ins)."""
        skills = {}
        for name, policy in policies.items():
            cfg = registry.default_config(name)
            skills[name] = LoadedSkill(name, registry.spec_class(name)(cfg), policy, cfg.timeout_s)
        return cls(skills)


_DIM_CACHE: dict[str, tuple[int, int]] = {}


def _dims(name: str) -> tuple[int, int]:
    """(obs_dim, action_dim) of a skill, from a 1-env task (cached)."""
    if name not in _DIM_CACHE:
        task = registry.make_task(name, num_envs=1)
        _DIM_CACHE[name] = (task.obs_dim, task.action_dim)
    return _DIM_CACHE[name]
