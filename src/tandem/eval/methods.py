"""The method registry: everything tandem knows of each method of Table 1, registered once.

One :class:`Method` entry per name gives its factory, its Table 1 row (display order is the
registration order; ``paper_row`` the paper's name), its chart colour, and for learned
schedulers the demos it is trained on. ``tandem eval``, ``tandem reproduce``, the table, the
bar charts and the report read it, and so do the RL baselines' entries
(:mod:`tandem.baselines.registry`), which add the trainer and the checkpoint loader.

Hierarchical methods are schedulers run by the executor (``do-nothing``, both arms waiting
throughout, calibrates CP); ``rl-scratch`` is not hierarchical and has its own rollout (a
"flat" method: :func:`make_flat`). Without a given checkpoint, the learned schedulers and hrl
load the one made for the skill library they run (:func:`default_checkpoint`): Table 1's
``checkpoints/scheduler/<name>`` and ``checkpoints/baselines/<name>-<K>obj``, or the folders
the library's ``library.json`` names; rl-scratch runs no skills and loads Table 1's.
To add a method: one :func:`register` call (``docs/ARCHITECTURE.md``, *Adding a method*).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tandem.baselines import registry as baselines
from tandem.config import ConfigError, SceneConfig
from tandem.expert.planner import Expert, Mode, expert_config, slot_skills
from tandem.scheduler.configuration import SCHEDULER_DEMOS
from tandem.scheduler.policy import BIN_INSET, LearnedScheduler
from tandem.skills import registry as skills
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.library import checkpoint_root


class DoNothing:
    """Both arms wait at every decision: the floor of Table 1. Its CP is what the stages that
    hold at an episode's start give every method for free (a box that starts in the shared
    region, aligned, has 2 of its 3 stages)."""

    def reset(self, env_ids: np.ndarray, layouts: list) -> None:
        pass

    def decide(self, req: DecisionRequest) -> Decision:
        n = req.env_ids.size
        return Decision(
            skill=np.full((n, 2), skills.wait_id()),
            obj=np.zeros((n, 2), dtype=np.int64),
            omega=np.zeros((n, 2, skills.omega_dim())),
        )


@dataclass(frozen=True)
class Method:
    """One method (module docstring)."""

    name: str
    make: Callable[..., Any]
    """Scheduler methods: (scene, seed, checkpoint, first_episode=) -> Scheduler, with ``library=``
    (the skill library it will run) for those that ``reads_library``. Flat methods:
    (scene, num_envs, seed, checkpoint, perturb=, first_episode=) -> a runner with
    ``run(layouts, on_step)``. ``first_episode`` keys a random method's per-episode streams
    by the episode's index in its seed's stream (:func:`tandem.eval.run.evaluate`)."""
    colour: str
    """Its colour in every chart."""
    paper_row: str | None = None
    """Its row in the paper's Table 1 (None: the paper has no such row)."""
    in_table: bool = True
    """A row of tandem's Table 1 (``tandem reproduce``'s default methods)."""
    flat: bool = False
    checkpointed: bool = False
    """Takes ``--checkpoint`` (a baseline's trained policy)."""
    demos: str | None = None
    """Learned schedulers: the expert mode of the demos they are trained on."""
    video: bool = False
    """``tandem reproduce`` records its rollout videos and Gantt charts."""
    reads_library: bool = False
    """Its scheduler is made for the skill library it runs (``make(..., library=)``): the expert
    plans with staging slots when the skills were trained with a neighbour."""


_METHODS: dict[str, Method] = {}


def register(method: Method) -> None:
    if method.name in _METHODS:
        raise ConfigError(f"method {method.name!r} is registered already")
    _METHODS[method.name] = method


def get(name: str) -> Method:
    if name not in _METHODS:
        raise ConfigError(f"unknown method {name!r}: accepted {names()}")
    return _METHODS[name]


def names() -> list[str]:
    return sorted(_METHODS)


def table_methods() -> tuple[str, ...]:
    """Table 1's rows, in display order."""
    return tuple(m.name for m in _METHODS.values() if m.in_table)


def order() -> tuple[str, ...]:
    """Every method in display order."""
    return tuple(_METHODS)


def _expert(mode: Mode):
    def factory(scene, seed, checkpoint=None, library=None, first_episode=0):
        return Expert(scene, expert_config(mode, library), seed=seed, first_episode=first_episode)

    return factory


def _learned(name: str, allowed: list[str] | None = None, one_at_a_time: bool = False):
    def factory(scene, seed, checkpoint=None, library=None, first_episode=0, bin_inset=BIN_INSET):
        # Deterministic (argmax decoding): neither seed nor first_episode changes a decision.
        ids = None if allowed is None else [skills.skill_id(s) for s in allowed]
        places = scene if slot_skills(library) else None
        return LearnedScheduler.load(
            checkpoint_for(name, scene.n_boxes, checkpoint, library),
            allowed_skills=ids,
            one_at_a_time=one_at_a_time,
            name=name,
            places=places,
            library=library,
            scene=scene,
            bin_inset=bin_inset,
        )

    return factory


def _baseline(name: str):
    entry = baselines.get(name)

    def factory(scene: SceneConfig, *args, checkpoint: str | None = None, perturb=None, first_episode=0, library=None):
        # scheduler: (scene, seed); flat: (scene, num_envs, seed), with perturb and the first
        # episode's index for its own env (hrl's scheduler is deterministic: it takes neither)
        num_envs, seed = (args[0], args[1]) if entry.flat else (None, args[0])
        path = checkpoint_for(name, scene.n_boxes, checkpoint, library)
        if entry.flat:
            return entry.load(path, scene, num_envs, seed, perturb, first_episode)
        return entry.load(path, scene, num_envs, seed, library=library)

    return factory


register(Method("expert", _expert(Mode.PARALLEL), "#7f7f7f", reads_library=True))
register(Method("expert-sequential", _expert(Mode.SEQUENTIAL), "#bab0ac", reads_library=True))


def _scheduler_method(name: str, factory: Callable, colour: str, paper_row: str, video: bool = False) -> Method:
    """A learned scheduler's entry: trained on its demos, loaded from a checkpoint folder, told
    the skill library it runs (a slot library changes how its goals are decoded)."""
    return Method(
        name,
        factory,
        colour,
        paper_row=paper_row,
        demos=SCHEDULER_DEMOS[name],
        video=video,
        checkpointed=True,
        reads_library=True,
    )


register(_scheduler_method("ours", _learned("ours"), "#54a24b", "Ours", video=True))
# The paper's sequential-only planner selects one skill per decision step: enforced, not only learned.
register(
    _scheduler_method(
        "sequential", _learned("sequential", one_at_a_time=True), "#4c78a8", "Sequential Planning", video=True
    )
)
register(
    _scheduler_method("single-arm", _learned("single-arm", ["wait", "push", "rotate"]), "#f58518", "Ours (Single Arm)")
)
register(Method("hrl", _baseline("hrl"), "#b279a2", paper_row="Hierarchical RL", checkpointed=True, reads_library=True))
register(Method("rl-scratch", _baseline("rl-scratch"), "#e45756", paper_row="RL-Scratch", flat=True, checkpointed=True))
register(Method("do-nothing", lambda scene, seed, checkpoint=None, first_episode=0: DoNothing(), "#d9d9d9"))
register(Method("expert-single-arm", _expert(Mode.SINGLE_ARM), "#c7c7c7", in_table=False, reads_library=True))


def checkpoint_for(name: str, n_objects: int, checkpoint: str | None, library=None) -> str | None:
    """The checkpoint method ``name`` loads: ``checkpoint`` if given, else
    :func:`default_checkpoint` for ``library``. A slot library (skills trained beside a
    neighbour) runs only checkpoints made for it, so one whose ``library.json`` names no folder
    for them is refused rather than given Table 1's."""
    if checkpoint is not None:
        return checkpoint
    manifest = getattr(library, "manifest", None)
    kind = "baselines" if name in baselines.names() else "schedulers"
    if get(name).checkpointed and slot_skills(library) and kind not in (manifest or {}).get("checkpoints", {}):
        raise ConfigError(
            f"method {name!r} without --checkpoint: this skill library is a slot library whose library.json "
            f"names no {kind} folder, and Table 1's checkpoints were made for another library: accepted "
            "--checkpoint FOLDER, or a library that names one (checkpoints/skills_neighbour)"
        )
    return default_checkpoint(name, n_objects, manifest)


def default_checkpoint(name: str, n_objects: int, manifest: dict | None = None) -> str | None:
    """The checkpoint ``tandem eval --method NAME`` loads without ``--checkpoint`` (None: the
    method has none): in the folder that the skill library's manifest (``library.json``
    ``checkpoints``, :func:`tandem.task.library.checkpoint_root`) names for its schedulers or
    baselines, else Table 1's: ``checkpoints/scheduler/NAME``, ``checkpoints/baselines/NAME-Kobj``.
    rl-scratch runs no skills, so its default is always Table 1's."""
    if not get(name).checkpointed:
        return None
    if name in baselines.names():
        root = checkpoint_root(None if get(name).flat else manifest, "baselines")
        return str(baselines.get(name).checkpoint(n_objects, root))
    return f"{checkpoint_root(manifest, 'schedulers')}/{name}"


def is_flat(name: str) -> bool:
    """Whether ``name`` runs without the executor (its own rollout, no schedule)."""
    return get(name).flat


def make_scheduler(
    name: str,
    scene: SceneConfig,
    seed: int = 0,
    checkpoint: str | None = None,
    library=None,
    first_episode: int = 0,
    bin_inset: float | None = None,
):
    """The scheduler of method ``name``; ``library``: the skill library it will run (read by the
    methods that plan for it, ``Method.reads_library``); ``first_episode``: the index in the
    seed's stream of the first episode it is reset for (keys a random scheduler's streams);
    ``bin_inset``: a learned scheduler's bin targets on a slot library (m in from the outermost
    place, :func:`~tandem.scheduler.policy.bin_goals`; None: ``BIN_INSET``)."""
    method = get(name)
    if method.flat:
        raise ConfigError(f"method {name!r} is not a scheduler: it runs on its own (make_flat)")
    if checkpoint is not None and not method.checkpointed:
        accepted = sorted(m.name for m in _METHODS.values() if m.checkpointed)
        raise ConfigError(f"method {name!r} takes no checkpoint: only {accepted} do")
    extra = {}
    if bin_inset is not None:
        if name not in SCHEDULER_DEMOS:
            raise ConfigError(f"method {name!r} takes no bin inset: only {sorted(SCHEDULER_DEMOS)} do")
        extra["bin_inset"] = bin_inset
    if method.reads_library:
        return method.make(scene, seed, checkpoint=checkpoint, library=library, first_episode=first_episode, **extra)
    return method.make(scene, seed, checkpoint=checkpoint, first_episode=first_episode, **extra)


def make_flat(
    name: str,
    scene: SceneConfig,
    num_envs: int,
    seed: int = 0,
    checkpoint: str | None = None,
    perturb=None,
    first_episode: int = 0,
):
    """The runner of a non-hierarchical method for ``num_envs`` episodes at a time (``perturb``:
    a :class:`tandem.envs.perturb.PerturbConfig`, None for none), env i running episode
    ``first_episode + i`` of the seed's stream."""
    method = get(name)
    if not method.flat:
        flat = sorted(m.name for m in _METHODS.values() if m.flat)
        raise ConfigError(f"method {name!r} is not a flat method: accepted {flat}")
    return method.make(scene, num_envs, seed, checkpoint=checkpoint, perturb=perturb, first_episode=first_episode)
