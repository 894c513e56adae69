"""The contracts between the task's parts: what a scheduler is asked and answers, and what an
episode gives back. The executor, the expert, the learned scheduler, the demo files, the
baselines and evaluation all speak these types, and import them from here (not from the
executor).

Skill ids index :func:`tandem.skills.registry.skills`; arms are 0 (left) and 1 (right).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tandem.envs.layout import Layout


@dataclass
class DecisionRequest:
    """Envs that need a decision now (arrays [n, ...])."""

    env_ids: np.ndarray
    free: np.ndarray
    """[n, 2] bool: arms without a running skill."""
    history: np.ndarray
    """[n, window, D]: the recent task observations, what a learned scheduler sees
    (:class:`~tandem.task.observation.ObsLayout`)."""
    obs: dict[str, np.ndarray]
    """The privileged observation dict of these envs (only the expert reads it)."""
    time: np.ndarray
    """[n] s since the episode began."""
    running: np.ndarray
    """[n, 2] skill id each busy arm runs (-1 for a free arm)."""
    running_obj: np.ndarray
    """[n, 2] the object a busy arm works on."""


@dataclass
class Decision:
    """A scheduler's answer to a :class:`DecisionRequest`: one row per requested env, in its order."""

    skill: np.ndarray
    """[n, 2] int skill ids (:func:`tandem.skills.registry.skills`), per arm (0 left, 1 right)."""
    obj: np.ndarray
    """[n, 2] int object ids."""
    omega: np.ndarray
    """[n, 2, omega_dim()] skill parameters (the skill's registry entry says which dims are read)."""


class Scheduler(Protocol):
    """What the executor (:class:`tandem.task.executor.Executor`) runs: it calls :meth:`reset`
    as episodes start and :meth:`decide` at every policy step where some arm is free."""

    def reset(self, env_ids: np.ndarray, layouts: list[Layout]) -> None:
        """New episodes start in these envs."""

    def decide(self, request: DecisionRequest) -> Decision:
        """Skills, objects and omegas for the ``n`` envs of ``request`` ([n, 2] per arm).

        Only the free arms' entries (``request.free``) are read; a busy arm's are ignored. The
        executor makes every answer valid rather than refusing it (its rules, in
        :mod:`tandem.task.executor`): an unknown skill id, an object that does not exist or is
        in the bin, or a skill the library has not loaded becomes ``wait``; a bimanual skill
        runs only when both arms are free and both choose it on one object (with the left
        arm's omega), else both wait."""


@dataclass
class Segment:
    """One skill run on one arm."""

    skill: str
    obj: int
    omega: list[float]
    start: float
    end: float
    outcome: str
    """success, timeout, dropped, off_table, preempted (a wait cut short), unfinished, or
    physics_error (the simulation diverged: the episode ended there, see ``EpisodeResult.fault``)."""
    others_moved: float | None = None
    """A learned skill's run: how far (xy, m) it moved the boxes it was not run on, the most of
    them, counting those that stood on the table outside the bin as it started and that no
    learned skill on the other arm worked on meanwhile; None where there were none (one box,
    the other in the bin or worked on) and for ``wait`` and ``approach``. Moving more than 2 cm
    is a displaced neighbour (``NeighbourConfig.displaced``, item 3 of issue 15)."""


def schedule_to_json(schedule: list[list[Segment]]) -> list[list[dict]]:
    """A per-arm schedule as JSON-ready rows (the form of episode records and kept batches)."""
    return [[dataclasses.asdict(s) for s in lane] for lane in schedule]


def schedule_from_json(rows: list[list[dict]]) -> list[list[Segment]]:
    """The inverse of :func:`schedule_to_json`."""
    return [[Segment(**s) for s in lane] for lane in rows]


@dataclass
class EpisodeResult:
    """One episode as the executor ends it: its metrics and, per arm, its schedule."""

    success: bool
    cp: float
    ed: float
    schedule: list[list[Segment]]
    """Per arm (left, right), its segments in order."""
    decisions: list[dict] = field(default_factory=list)
    """Per decision point: step, history [W, D], labels (skill, obj, omega per arm), free [2]."""
    low_level: np.ndarray | None = None
    """[T, D] task observations at every ``low_level_every``-th policy step."""
    max_stage: tuple[int, ...] = ()
    """Per object, the highest task stage it reached (``tandem.task.metrics``)."""
    start_stage: tuple[int, ...] = ()
    """Per object, its task stage at the start of the episode."""
    fault: bool = False
    """The physics diverged during the episode: it ended there as a failure (``ed`` is the time
    limit, ``cp`` counts the stages reached before the fault), never replaced by a new layout."""
