"""The skill registry: one entry per skill carries everything the rest of tandem knows of it.

Skill ids are the registration order (``wait`` is 0), so schedulers and datasets agree; a new
skill appends and keeps every existing id. Everything keyed by skill elsewhere (the executor's
rules, the task observation's one-hots, the scheduler's heads and masks, hrl's action space,
the Gantt colours, the demo files' skill list) is read from here at run time, never restated:

========  =======================================================================================
field     meaning
========  =======================================================================================
name      the id used on the command line, in schedules and in checkpoint folders
bimanual  occupies both arms (read from the spec class; ``wait`` and one-arm skills: False)
omega     the omega dimensions a scheduler chooses, in order (``"x"``, ``"y"``, ``"z"``,
          ``"yaw"``; m and rad); the spec may take more (``hidden``)
hidden    further omega slots the executor fills when the skill starts (``"box_x"``,
          ``"box_y"``: where its object is now, e.g. rotate's stay-in-place anchor)
goal      what the chosen omega aims at: ``"none"``, ``"shared_xy"`` (a place in the shared
          region), ``"yaw"`` (a lifting yaw), ``"bin_pose"`` (a place in the bin, x y z yaw);
          a planner that builds its own action space (hrl) maps each goal kind to ranges
colour    the skill's colour in schedule charts
config    the dataclass of its (training) config; ``timeout_s`` is read from it
spec      its :class:`~tandem.skills.task.SkillSpec` class (``None``: scripted, like ``wait``)
========  =======================================================================================

An *optional* skill (``approach``) takes an id after all others and is in no vocabulary
until :func:`set_optional` names it, which a skill library's ``library.json`` does when it is
loaded (:mod:`tandem.task.library`); checkpoints record the vocabulary they were trained on
and :func:`check_vocabulary` refuses another.

Success tolerances are the paper's for every skill (:data:`SUCCESS_POS`, :data:`SUCCESS_ROT`,
on the dimensions omega sets). To add a skill: write its spec and config in a module of this
package and add one :func:`register` line below (``docs/ARCHITECTURE.md``, *Adding a skill*).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from tandem.config import ConfigError
from tandem.skills import approach, wait
from tandem.skills.base import SUCCESS_POS, SUCCESS_ROT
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

OMEGA_KINDS = ("x", "y", "z", "yaw")
HIDDEN_KINDS = ("box_x", "box_y")
GOAL_KINDS = ("none", "shared_xy", "yaw", "bin_pose")
WAIT = "wait"


@dataclass(frozen=True)
class Skill:
    """One registry entry (module docstring)."""

    name: str
    omega: tuple[str, ...]
    goal: str
    colour: str
    config: type | None = None
    spec: type | None = None
    hidden: tuple[str, ...] = ()
    scripted_timeout_s: float = wait.TIMEOUT_S
    """A scripted skill's time limit, s (a learned one's is its config's ``timeout_s``)."""

    def __post_init__(self) -> None:
        bad = [k for k in self.omega if k not in OMEGA_KINDS] + [k for k in self.hidden if k not in HIDDEN_KINDS]
        if bad:
            raise ConfigError(f"skill {self.name!r}: omega kinds {bad} unknown: accepted {OMEGA_KINDS + HIDDEN_KINDS}")
        if self.goal not in GOAL_KINDS:
            raise ConfigError(f"skill {self.name!r}: goal {self.goal!r} unknown: accepted {list(GOAL_KINDS)}")
        if (self.config is None) != (self.spec is None):
            raise ConfigError(f"skill {self.name!r}: give both a config and a spec class, or neither (scripted)")
        if self.spec is not None and self.spec.omega_dim != len(self.omega) + len(self.hidden):
            raise ConfigError(
                f"skill {self.name!r}: its spec takes omega_dim = {self.spec.omega_dim}, "
                f"but the entry names {len(self.omega)} chosen + {len(self.hidden)} hidden dimensions"
            )

    @property
    def learned(self) -> bool:
        """A PPO policy (not scripted)."""
        return self.spec is not None

    @property
    def bimanual(self) -> bool:
        return bool(self.spec.bimanual) if self.spec is not None else False

    @property
    def omega_dim(self) -> int:
        """Omega dimensions a scheduler chooses."""
        return len(self.omega)

    @property
    def slot_dim(self) -> int:
        """Omega dimensions the skill's spec reads: the chosen ones, then the hidden ones."""
        return len(self.omega) + len(self.hidden)

    @property
    def timeout_s(self) -> float:
        return float(self.default_config().timeout_s) if self.config is not None else self.scripted_timeout_s

    @property
    def success_tolerance(self) -> dict[str, float]:
        """Success: within these of omega, on the dimensions omega sets (m, rad)."""
        tol = {}
        if {"x", "y", "z"} & set(self.omega):
            tol["position"] = SUCCESS_POS
        if "yaw" in self.omega:
            tol["yaw"] = SUCCESS_ROT
        return tol

    def default_config(self) -> Any:
        if self.config is None:
            raise ConfigError(f"skill {self.name!r} is scripted: it has no config")
        return self.config()


_SKILLS: dict[str, Skill] = {}
_OPTIONAL: list[str] = []
"""Skills that exist only in the vocabularies that name them (``approach``): their ids come
after every other skill's, so that enabling one appends an id and keeps the others'."""
_ENABLED: set[str] = set()
_VERSION = [0]
"""Bumped on every change, so cached lookups below follow a registration."""


def register(skill: Skill, optional: bool = False) -> None:
    """Add a skill at the next id; a learned skill's config needs ``num_envs``, ``env`` and
    ``timeout_s``. ``optional``: off until :func:`set_optional` names it (a skill library's
    vocabulary, :class:`~tandem.task.library.SkillLibrary`)."""
    if skill.name in _SKILLS:
        raise ConfigError(f"skill {skill.name!r} is registered already")
    _SKILLS[skill.name] = skill
    if optional:
        _OPTIONAL.append(skill.name)
    _VERSION[0] += 1


def optional() -> tuple[str, ...]:
    """The optional skills' names, enabled or not."""
    return tuple(_OPTIONAL)


def set_optional(names: tuple[str, ...] | list[str]) -> None:
    """Enable exactly these optional skills (the others are off); ids of the rest stay."""
    unknown = [n for n in names if n not in _OPTIONAL]
    if unknown:
        raise ConfigError(f"optional skill(s) {unknown}: accepted {list(_OPTIONAL)}")
    if set(names) != _ENABLED:
        _ENABLED.clear()
        _ENABLED.update(names)
        _VERSION[0] += 1


@contextmanager
def optional_enabled(names: tuple[str, ...] | list[str]) -> Iterator[None]:
    """``with optional_enabled(("approach",)):`` that vocabulary inside the block only."""
    before = tuple(n for n in _OPTIONAL if n in _ENABLED)
    set_optional(names)
    try:
        yield
    finally:
        set_optional(before)


def check_vocabulary(recorded: list[str] | None, where: str) -> None:
    """Refuse a checkpoint trained on another vocabulary than the registry's now: ``recorded``,
    its config's ``skills`` (None, for checkpoints from before optional skills: the
    vocabulary without them)."""
    want = tuple(recorded) if recorded is not None else tuple(n for n in _SKILLS if n not in _OPTIONAL)
    if want != skills():
        raise ConfigError(
            f"{where} was trained on the skills {list(want)}, but the loaded skill library gives "
            f"{list(skills())}: run it with the skill library it was trained with (--skills)"
        )


def use_vocabulary(recorded: list[str], where: str) -> None:
    """Enable the optional skills of ``recorded`` (a data file's skill list) and check that the
    rest is the registry's."""
    set_optional(tuple(n for n in recorded if n in _OPTIONAL))
    check_vocabulary(recorded, where)


def active_id(name: str) -> int:
    """The skill's id, or -2 (no id) while it is an optional skill that is off."""
    return skills().index(name) if name in skills() else -2


def unregister(name: str) -> None:
    """Remove a skill (tests' throwaway skills); later ids move down by one."""
    entry(name)
    del _SKILLS[name]
    if name in _OPTIONAL:
        _OPTIONAL.remove(name)
        _ENABLED.discard(name)
    _VERSION[0] += 1


@contextmanager
def registered(skill: Skill) -> Iterator[Skill]:
    """``with registered(Skill(...)):`` the skill exists inside the block only."""
    register(skill)
    try:
        yield skill
    finally:
        unregister(skill.name)


register(Skill(WAIT, omega=(), goal="none", colour="#d9d9d9"))
register(Skill("push", ("x", "y"), "shared_xy", "#4c78a8", PushConfig, PushSpec))
register(Skill("rotate", ("yaw",), "yaw", "#72b7b2", RotateConfig, RotateSpec, hidden=("box_x", "box_y")))
register(Skill("bi_push", ("x", "y"), "shared_xy", "#f58518", BiPushConfig, BiPushSpec))
register(Skill("bi_rotate", ("yaw",), "yaw", "#e45756", BiRotateConfig, BiRotateSpec))
register(Skill("bi_pick_place", ("x", "y", "z", "yaw"), "bin_pose", "#54a24b", BiPickPlaceConfig, BiPickPlaceSpec))
register(
    Skill(approach.NAME, omega=(), goal="none", colour="#b279a2", scripted_timeout_s=approach.TIMEOUT_S), optional=True
)


# ------------------------------------------------------------------ lookups (derived, cached)
def skills() -> tuple[str, ...]:
    """Every skill name in id order (``wait`` first; optional skills only while enabled)."""
    return _tables(_VERSION[0])["names"]


def learned() -> tuple[str, ...]:
    """The learned skills' names in id order."""
    return _tables(_VERSION[0])["learned"]


def scripted() -> frozenset[str]:
    """Every registered scripted skill (``wait``, and the optional ``approach`` even while off):
    they move an arm but work on no object."""
    return frozenset(s.name for s in _SKILLS.values() if not s.learned)


def one_arm() -> frozenset[str]:
    """The learned skills that run on one arm (``wait`` is none of them)."""
    return frozenset(n for n in learned() if not _SKILLS[n].bimanual)


def bimanual() -> frozenset[str]:
    """The learned skills that run on both arms at once."""
    return frozenset(n for n in learned() if _SKILLS[n].bimanual)


def banked() -> list[str]:
    """The learned skills that can train from a start-state bank (their config has a
    ``start_bank`` setting), sorted."""
    return sorted(n for n in learned() if hasattr(default_config(n), "start_bank"))


def names() -> list[str]:
    """The learned skills' names, sorted (what ``train-skill`` and friends accept)."""
    return sorted(learned())


def entry(name: str) -> Skill:
    if name not in _SKILLS:
        raise ConfigError(f"unknown skill {name!r}: accepted {list(skills())}")
    return _SKILLS[name]


def _learned_entry(name: str) -> Skill:
    if name not in _SKILLS or not _SKILLS[name].learned:
        raise ConfigError(f"unknown skill {name!r}: accepted {names()}")
    return _SKILLS[name]


def skill_id(name: str) -> int:
    return skills().index(entry(name).name)


def wait_id() -> int:
    return skill_id(WAIT)


def count() -> int:
    return len(skills())


def bimanual_mask() -> np.ndarray:
    """[S] bool by skill id: occupies both arms."""
    return _tables(_VERSION[0])["bimanual"]


def scripted_mask() -> np.ndarray:
    """[S] bool by skill id: a scripted skill (``wait``, and ``approach`` while enabled)."""
    return _tables(_VERSION[0])["scripted"]


def omega_used_mask() -> np.ndarray:
    """[S, omega_dim()] bool by skill id: which omega dimensions a scheduler chooses."""
    return _tables(_VERSION[0])["omega_mask"]


def omega_dim() -> int:
    """Omega entries per arm in a decision: the most any skill chooses."""
    return _tables(_VERSION[0])["omega_dim"]


def slot_dim() -> int:
    """Omega entries per arm the executor keeps: the most any skill's spec reads."""
    return _tables(_VERSION[0])["slot_dim"]


def colours() -> dict[str, str]:
    return {s.name: s.colour for s in _SKILLS.values()}


@cache
def _tables(version: int) -> dict:
    del version  # the cache key
    # Every other skill first, then the enabled optional ones: no id depends on what is enabled.
    entries = [s for s in _SKILLS.values() if s.name not in _OPTIONAL]
    entries += [_SKILLS[n] for n in _OPTIONAL if n in _ENABLED]
    width = max(s.omega_dim for s in entries)
    return {
        "names": tuple(s.name for s in entries),
        "learned": tuple(s.name for s in entries if s.learned),
        "bimanual": np.array([s.bimanual for s in entries]),
        "scripted": np.array([not s.learned for s in entries]),
        "omega_mask": np.array([[d < s.omega_dim for d in range(width)] for s in entries]),
        "omega_dim": width,
        "slot_dim": max(s.slot_dim for s in entries),
    }


# ------------------------------------------------------------------ training tasks
def spec_class(name: str) -> type:
    return _learned_entry(name).spec


def default_config(name: str) -> Any:
    """The skill's default (resolved) config dataclass."""
    return _learned_entry(name).default_config()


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
    skill = _learned_entry(name)
    cfg = cfg if cfg is not None else skill.config()
    if not isinstance(cfg, skill.config):
        raise ConfigError(f"skill {name!r} needs a {skill.config.__name__}, got {type(cfg).__name__}")
    return SkillTask(skill.spec(cfg), num_envs or cfg.num_envs, cfg.env, seed=seed, arm=arm, warm_starts=warm_starts)
