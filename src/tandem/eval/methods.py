"""Method registry: name -> a scheduler factory for the executor, with errors listing names."""

from __future__ import annotations

from collections.abc import Callable

from tandem.config import ConfigError, SceneConfig
from tandem.expert.planner import Expert, ExpertConfig, Mode

# factory(scene, seed) -> Scheduler
_METHODS: dict[str, Callable] = {
    "expert": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.PARALLEL), seed=seed),
    "expert-sequential": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.SEQUENTIAL), seed=seed),
    "expert-single-arm": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.SINGLE_ARM), seed=seed),
}


def _learned(name: str, allowed: list[str] | None = None):
    def factory(scene, seed):
        from tandem.scheduler.policy import LearnedScheduler
        from tandem.task.library import skill_id

        ids = None if allowed is None else [skill_id(s) for s in allowed]
        return LearnedScheduler.load(f"checkpoints/scheduler/{name}", allowed_skills=ids)

    return factory


_METHODS["ours"] = _learned("ours")
_METHODS["sequential"] = _learned("sequential")
_METHODS["single-arm"] = _learned("single-arm", ["wait", "push", "rotate"])


def register(name: str, factory: Callable) -> None:
    _METHODS[name] = factory


def names() -> list[str]:
    return sorted(_METHODS)


def make_scheduler(name: str, scene: SceneConfig, seed: int = 0):
    if name not in _METHODS:
        raise ConfigError(f"unknown method {name!r}: accepted {names()}")
    return _METHODS[name](scene, seed)
