"""tandem's gymnasium ids, registered on ``import tandem``; entry points are strings, loaded on make.

This module imports gymnasium only, so ``import tandem`` stays cheap and no layer of tandem is
imported before an env is made. Every id has a single-env entry point (``gymnasium.make``)
and a vector entry point (``gymnasium.make_vec``, one batched task, no Python loop over envs).
The table is in README.md (*Gymnasium environments*); :data:`ENVS` is its one source.

Two-object ids put the object count in the name; other task options (e.g. a layout mix) are
keyword arguments of ``make`` / ``make_vec``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym


@dataclass(frozen=True)
class EnvEntry:
    """One registered id: its entry points (``module:function``) and their fixed kwargs."""

    id: str
    entry_point: str
    """Single-env factory: returns a ``gymnasium.Env``."""
    vector_entry_point: str
    """Vector factory: takes ``num_envs``, returns a ``gymnasium.vector.VectorEnv``."""
    kwargs: dict = field(default_factory=dict)
    """Keyword arguments both factories get (``make`` kwargs override them)."""
    summary: str = ""


_GYM = "tandem.envs.gym_env"
_TOP = "tandem.gym.entry_points"

SKILL_IDS = {
    "Push": "push",
    "Rotate": "rotate",
    "BiPush": "bi_push",
    "BiRotate": "bi_rotate",
    "BiPickPlace": "bi_pick_place",
}
"""Id name -> skill name in :mod:`tandem.skills.registry` (a test holds the two equal)."""

ENVS: tuple[EnvEntry, ...] = (
    EnvEntry(
        "tandem/Bimanual-v0",
        f"{_GYM}:make_free_play_env",
        f"{_GYM}:make_free_play",
        summary="the scene under end-effector delta control; no reward, episodes end on time",
    ),
    *(
        EnvEntry(
            f"tandem/{name}-v0",
            f"{_TOP}:make_skill_env",
            f"{_TOP}:make_skill_vec",
            {"skill": skill},
            summary=f"{skill}'s goal-conditioned training task (what `tandem train-skill {skill}` trains on)",
        )
        for name, skill in SKILL_IDS.items()
    ),
    *(
        EnvEntry(
            f"tandem/BinFlat-{k}obj-v0",
            f"{_TOP}:make_flat_env",
            f"{_TOP}:make_flat_vec",
            {"objects": k},
            summary=f"the bin task with {k} object(s), rl-scratch's end-effector actions and observation",
        )
        for k in (1, 2)
    ),
    *(
        EnvEntry(
            f"tandem/BinSkills-{k}obj-v0",
            f"{_TOP}:make_skills_env",
            f"{_TOP}:make_skills_vec",
            {"objects": k},
            summary=f"the bin task with {k} object(s), one step = one decision over the shipped skills",
        )
        for k in (1, 2)
    ),
)


def register_envs() -> None:
    """Register every id in :data:`ENVS` (idempotent)."""
    for entry in ENVS:
        if entry.id not in gym.registry:
            gym.register(
                id=entry.id,
                entry_point=entry.entry_point,
                vector_entry_point=entry.vector_entry_point,
                kwargs=dict(entry.kwargs),
            )
