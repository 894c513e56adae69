"""The skill library the executor runs: the learned skills' specs and policies, loaded from
their checkpoints. Skill ids, which arms a skill occupies and its omega layout are the skill
registry's (:mod:`tandem.skills.registry`); decisions pad omega to ``registry.omega_dim()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tandem.skills import registry
from tandem.skills.policy import SkillPolicy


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
    def load(cls, root: str | Path = "checkpoints/skills", names: tuple[str, ...] | None = None) -> SkillLibrary:
        """Load every learned skill's shipped checkpoint (safetensors + JSON); refuse bad ones."""
        root = Path(root)
        skills = {}
        for name in registry.learned() if names is None else names:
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
