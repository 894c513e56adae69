"""Method registry: name -> a scheduler factory for the executor, with errors listing names.

Hierarchical methods are schedulers run by the executor (``do-nothing``, both arms waiting
throughout, calibrates CP); ``rl-scratch`` is not hierarchical and has its own rollout (a
"flat" method: :func:`make_flat`). The RL baselines load
``checkpoints/baselines/<name>-<K>obj`` for the task's K objects, or the given checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tandem.config import ConfigError, SceneConfig
from tandem.expert.planner import Expert, ExpertConfig, Mode
from tandem.task.executor import Decision, DecisionRequest
from tandem.task.library import OMEGA_DIM, WAIT


class DoNothing:
    """Both arms wait at every decision: the floor of Table 1. Its CP is what the stages that
    hold at an episode's start give every method for free (a box that starts in the shared
    region, aligned, has 2 of its 3 stages)."""

    def reset(self, env_ids: np.ndarray, layouts: list) -> None:
        pass

    def decide(self, req: DecisionRequest) -> Decision:
        n = req.env_ids.size
        return Decision(
            skill=np.full((n, 2), WAIT), obj=np.zeros((n, 2), dtype=np.int64), omega=np.zeros((n, 2, OMEGA_DIM))
        )


# factory(scene, seed) -> Scheduler
_METHODS: dict[str, Callable] = {
    "expert": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.PARALLEL), seed=seed),
    "expert-sequential": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.SEQUENTIAL), seed=seed),
    "expert-single-arm": lambda scene, seed: Expert(scene, ExpertConfig(mode=Mode.SINGLE_ARM), seed=seed),
    "do-nothing": lambda scene, seed: DoNothing(),
}


def _learned(name: str, allowed: list[str] | None = None, one_at_a_time: bool = False):
    def factory(scene, seed):
        from tandem.scheduler.policy import LearnedScheduler
        from tandem.task.library import skill_id

        ids = None if allowed is None else [skill_id(s) for s in allowed]
        return LearnedScheduler.load(f"checkpoints/scheduler/{name}", allowed_skills=ids, one_at_a_time=one_at_a_time)

    return factory


_METHODS["ours"] = _learned("ours")
# The paper's sequential-only planner selects one skill per decision step: enforced, not only learned.
_METHODS["sequential"] = _learned("sequential", one_at_a_time=True)
_METHODS["single-arm"] = _learned("single-arm", ["wait", "push", "rotate"])


def _baseline_path(name: str, scene: SceneConfig, checkpoint: str | None) -> str:
    from tandem.baselines.registry import checkpoint_dir

    return checkpoint or str(checkpoint_dir(name, scene.n_boxes))


def _hrl(scene: SceneConfig, seed: int, checkpoint: str | None = None):
    from tandem.baselines.hrl import HRLScheduler

    return HRLScheduler.load(_baseline_path("hrl", scene, checkpoint), scene)


def _rl_scratch(scene: SceneConfig, num_envs: int, seed: int, checkpoint: str | None = None):
    from tandem.baselines.rl_scratch import NAME, RLScratchRunner

    return RLScratchRunner.load(_baseline_path(NAME, scene, checkpoint), scene, num_envs, seed)


_METHODS["hrl"] = _hrl
_CHECKPOINTED = {"hrl"}
"""Scheduler methods whose factory takes a ``checkpoint`` directory."""
# factory(scene, num_envs, seed, checkpoint) -> a runner: run(layouts, on_step) -> EpisodeResults
_FLAT: dict[str, Callable] = {"rl-scratch": _rl_scratch}


def register(name: str, factory: Callable) -> None:
    _METHODS[name] = factory


def names() -> list[str]:
    return sorted([*_METHODS, *_FLAT])


def is_flat(name: str) -> bool:
    """Whether ``name`` runs without the executor (its own rollout, no schedule)."""
    return name in _FLAT


def make_scheduler(name: str, scene: SceneConfig, seed: int = 0, checkpoint: str | None = None):
    if name in _FLAT:
        raise ConfigError(f"method {name!r} is not a scheduler: it runs on its own (make_flat)")
    if name not in _METHODS:
        raise ConfigError(f"unknown method {name!r}: accepted {names()}")
    if checkpoint is not None:
        if name not in _CHECKPOINTED:
            raise ConfigError(f"method {name!r} takes no checkpoint: only {sorted(_CHECKPOINTED | set(_FLAT))} do")
        return _METHODS[name](scene, seed, checkpoint)
    return _METHODS[name](scene, seed)


def make_flat(name: str, scene: SceneConfig, num_envs: int, seed: int = 0, checkpoint: str | None = None):
    """The runner of a non-hierarchical method for ``num_envs`` episodes at a time."""
    if name not in _FLAT:
        raise ConfigError(f"method {name!r} is not a flat method: accepted {sorted(_FLAT)}")
    return _FLAT[name](scene, num_envs, seed, checkpoint)
