"""The bin task's spec: how many objects, the time limit, and the one place those rules live.

The paper's tasks put one or two boxes in the bin within 10 s per box (10 s and 20 s). The
object count is checked against what the scene holds (:data:`tandem.config.MAX_BOXES`); the
observation's layout is :class:`tandem.task.observation.ObsLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass

from tandem.config import MAX_BOXES, ConfigError

SECONDS_PER_OBJECT = 10.0
"""Time limit per object, s (the paper's 10 s for one object, 20 s for two)."""
TIME_SCALE_S = 20.0
"""The task observation's time normaliser, s: the two-object limit the shipped schedulers were
trained with; fixed (not the task's own limit) so one model reads one- and two-object time alike."""


def check_objects(n_objects: int, name: str = "objects") -> int:
    """``n_objects`` if the scene can hold that many boxes; a ConfigError naming ``name`` if not."""
    if not isinstance(n_objects, int) or isinstance(n_objects, bool) or not 1 <= n_objects <= MAX_BOXES:
        accepted = " or ".join(map(str, range(1, MAX_BOXES + 1))) if MAX_BOXES <= 3 else f"1 to {MAX_BOXES}"
        raise ConfigError(f"{name} = {n_objects!r} is invalid: accepted {accepted} (objects in the bin task)")
    return n_objects


@dataclass(frozen=True)
class TaskSpec:
    """One variant of the bin task."""

    n_objects: int = 1
    """Boxes to put in the bin, 1 to MAX_BOXES."""
    time_limit: float | None = None
    """Episode length, s (None: SECONDS_PER_OBJECT per object)."""

    def __post_init__(self) -> None:
        check_objects(self.n_objects, "n_objects")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ConfigError(f"time_limit = {self.time_limit!r} is invalid: accepted > 0 s")

    @property
    def seconds(self) -> float:
        """The time limit, s."""
        return self.time_limit if self.time_limit is not None else SECONDS_PER_OBJECT * self.n_objects


def time_limit(n_objects: int) -> float:
    """The paper's time limit of the task with ``n_objects`` boxes, s."""
    return TaskSpec(n_objects).seconds
