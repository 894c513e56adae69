"""``tandem reproduce --task slots``: the staging-slot task (issue 15) as stages, read from
what the shipped slot checkpoints record about how they were made.

==========  ======================================================================================
skills      every stage of each skill's ``checkpoints/skills_neighbour/NAME/stages.json``, replayed
            in order into ``runs/skills_neighbour/NAME`` (``tandem train-skill --replay``); a skill
            without one (rotate, the Table 1 skill, fine-tuned under older code from a 1.55 M-step
            run) trains from scratch in one run with its ``config.json`` command's budget
ship        ``tandem ship-skill`` -> ``checkpoints/skills_neighbour/NAME`` (curve, eval.json, stages.json)
demos       the demo files the shipped slot schedulers were trained on, with the same counts
schedulers  ours, sequential and single-arm -> ``checkpoints/scheduler_slots/M``
baselines   hrl as shipped in ``checkpoints/baselines_slots/hrl-Kobj``, and its shipping
eval        the experts, the schedulers and hrl on 100 held-out layouts x 3 seeds ->
            ``results/issue15`` (JSON and records)
gantt       schedule charts of ours and sequential on the same ``sides`` layouts
summary     ``tandem slot-summary``
==========  ======================================================================================

``--task approach`` is the candidate library of the ``approach`` experiment
(``checkpoints/candidates/skills_approach``, :data:`APPROACH`): its own skill is ``bi_rotate``,
whose chain continues the slot one with stages that start from recorded task states (start
banks, shipped beside its ``stages.json`` and copied into the tree, where the stages read
them: the banks are the recipe's input, not rebuilt); its other skills are links to the slot
library's, trained and shipped by the slot recipe's commands in the same tree; its
``library.json`` is copied. Then its demos, schedulers, hrl and evaluations, into
``checkpoints/candidates/...`` and ``results/issue15/approach``.

A scheduler or hrl checkpoint not shipped in the repository has no recipe and is left out.
Paths are relative to the tree the commands run in (``tandem reproduce --root``), so a
from-scratch run builds and evaluates its own checkpoints, never the shipped ones it reads
its recipe from. Each stages file is copied into ``<root>/stages/NAME-<hash>.json`` before
anything runs, the hash (of its content) in the name: a changed recipe is a new command.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from tandem.config import read_json
from tandem.skills import registry as skill_registry
from tandem.task.layouts import LAYOUTS
from tandem.task.spec import time_limit
from tandem.util import REPO

SHIPPED = REPO
"""The tree the shipped checkpoints (the recipe) are read from: the repository."""


@dataclass(frozen=True)
class Recipe:
    """Where one slot-task pipeline's checkpoints live (relative to a tree) and what it trains."""

    name: str
    library: str
    """The skill library its schedulers, hrl and evaluations run."""
    schedulers: str | None
    """Where its schedulers are shipped (None: a recipe used only for its skills, as a base)."""
    hrl: str | None
    """hrl's checkpoint, ``{k}`` the object count (None as for ``schedulers``)."""
    results: str | None
    """Subfolder of ``--out`` the evaluations and the summary go to (None as for ``schedulers``)."""
    runs: str
    """Where its skills' training runs go."""
    own: tuple[str, ...] | None = None
    """The skills it trains itself (None: every learned skill); the others are links to
    ``base``'s library, trained and shipped by ``base``'s commands."""
    base: Recipe | None = None


SLOTS = Recipe(
    "slots",
    "checkpoints/skills_neighbour",
    "checkpoints/scheduler_slots",
    "checkpoints/baselines_slots/hrl-{k}obj",
    "issue15",
    "runs/skills_neighbour",
)
SLOTS_S19 = Recipe(
    "slots-s19", "checkpoints/candidates/skills_neighbour_s19", None, None, None, "runs/skills_neighbour_s19"
)
"""The slot library as shipped until session 24 (its chains end where session 19 left them;
session 25 resumed bi_push and bi_pick_place): the approach library links to its skills, so it
is :data:`APPROACH`'s base for its skill steps only, with no schedulers, hrl or results."""
APPROACH = Recipe(
    "approach",
    "checkpoints/candidates/skills_approach",
    "checkpoints/candidates/scheduler_approach",
    "checkpoints/candidates/baselines_approach/hrl-{k}obj",
    "issue15/approach",
    "runs/skills_approach",
    own=("bi_rotate",),
    base=SLOTS_S19,
)
RECIPES = {r.name: r for r in (SLOTS, APPROACH)}
"""``tandem reproduce --task`` values beside table1."""
LIBRARY, SCHEDULERS, HRL, RESULTS = SLOTS.library, SLOTS.schedulers, SLOTS.hrl, SLOTS.results
METHODS = ("expert", "expert-sequential", "ours", "sequential", "single-arm", "hrl")
"""The methods the slot task evaluates (those with a checkpoint only where one is shipped)."""
SCHEDULER_METHODS = ("ours", "sequential", "single-arm")
TASKS = ((2, "sides"), (2, "mixed"), (1, None))
EVAL_ENVS = 50
SHIP_MINUTES = 1.5
SCHEDULER_MINUTES = 4.0
DEMOS_PER_MIN = {1: 740.0, 2: 240.0}
"""gen-demos rate on the 2-core machine (slot pipeline, one process beside another), for the ETA."""
DAGGER_PER_MIN = 250.0
"""``tandem dagger`` rate on the 2-core machine (episodes a minute, one process beside another)."""
HRL_MINUTES = 38.0


def _read(path: Path) -> dict:
    return read_json(path, "the slot recipe's file")


def _flags_of(command: str) -> list[str]:
    """The flags of a recorded ``tandem <sub> NAME ...`` command, without --run-dir, --resume
    and the free-text --note (recorded last, unquoted)."""
    command = command.split(" --note ")[0]
    words = command.split()[3:]
    out, skip = [], False
    for w in words:
        if skip:
            skip = False
        elif w == "--run-dir":
            skip = True
        elif w != "--resume":
            out.append(w)
    return out


def skill_steps(step_cls, skills: tuple[str, ...], recipe: Recipe = SLOTS) -> tuple[list, list]:
    """(training steps, shipping steps) for ``skills`` (all learned skills when empty): a
    skill ``recipe`` does not train itself comes from its base's commands."""
    names = skills or skill_registry.learned()
    train, ship = [], []
    for name in names:
        if recipe.own is not None and name not in recipe.own:
            base_train, base_ship = skill_steps(step_cls, (name,), recipe.base)
            train, ship = train + base_train, ship + base_ship
            continue
        shipped = SHIPPED / recipe.library / name
        run = f"{recipe.runs}/{name}"
        stages_file = shipped / "stages.json"
        if stages_file.exists():
            chain = _read(stages_file)["stages"]
            minutes_before = 0.0
            for s in chain:
                argv = ("train-skill", name, "--replay", stages_copy(stages_file), "--stage", str(s["stage"]))
                argv += ("--run-dir", run)
                # A fine-tune stage (init_from) is a fresh run: its clock starts at 0.
                before = 0.0 if s.get("init_from") is not None else minutes_before
                minutes = float(s.get("wall_minutes_at_end", 30.0)) - before
                minutes_before = float(s.get("wall_minutes_at_end", 0.0))
                train.append(step_cls(argv, max(minutes, 1.0) * 60, outputs=(f"{run}/policy.safetensors",)))
        else:
            flags = _flags_of(_read(shipped / "config.json")["command"])
            argv = ("train-skill", name, *flags, "--run-dir", run, "--resume")
            train.append(step_cls(argv, 20 * 60, outputs=(f"{run}/policy.safetensors",)))
        out = f"{recipe.library}/{name}"
        argv = ("ship-skill", name, "--run-dir", run, "--out", out, "--overwrite")
        needs = (f"{run}/policy.safetensors",)
        ship.append(step_cls(argv, SHIP_MINUTES * 60, needs=needs, outputs=(f"{out}/policy.safetensors",)))
    return train, ship


def skill_home(recipe: Recipe, name: str) -> str:
    """The library a skill of ``recipe``'s library is shipped to (a base's, for a link)."""
    while recipe.own is not None and name not in recipe.own:
        recipe = recipe.base
    return recipe.library


def stages_copy(shipped: Path) -> str:
    """Where in the tree a shipped stages.json is copied to: ``stages/NAME-<hash>.json``."""
    digest = hashlib.sha256(shipped.read_bytes()).hexdigest()[:10]
    return f"stages/{shipped.parent.name}-{digest}.json"


def _copy(src: Path, dst: Path) -> None:
    if not dst.exists():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)


def copy_stages(root: Path, recipe: Recipe = SLOTS) -> None:
    """Set up a from-scratch tree for ``recipe`` (and its base): each shipped skill's
    stages.json copied in (:func:`stages_copy`), where the replay commands read it; the start
    banks its stages read, at the paths they name and in the skill's run directory (which
    ship-skill ships them from); the library's ``library.json`` (its vocabulary and expert
    settings, e.g. the slot library's bin side), and with ``own`` skills links to the base
    library's skills."""
    if recipe.base is not None:
        copy_stages(root, recipe.base)
    own = recipe.own or skill_registry.learned()
    for name in own:
        f = SHIPPED / recipe.library / name / "stages.json"
        if not f.exists():
            continue
        _copy(f, root / stages_copy(f))
        for s in _read(f)["stages"]:
            bank = s.get("skill_config", {}).get("start_bank", "")
            if bank:
                _copy(SHIPPED / bank, root / bank)
                _copy(SHIPPED / bank, root / recipe.runs / name / Path(bank).name)
    lib = root / recipe.library
    if (SHIPPED / recipe.library / "library.json").exists():  # the expert's settings for this library
        _copy(SHIPPED / recipe.library / "library.json", lib / "library.json")
    if recipe.own is None:
        return
    for name in skill_registry.learned():
        link = lib / name
        if name not in recipe.own and not link.is_symlink() and not link.exists():
            link.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(os.path.relpath(root / recipe.base.library / name, lib), link)


def _layouts_of(stem: str) -> str | None:
    """The two-object layout distribution a demo file's name names, as ``gen-demos`` files were
    named here (``parallel_2obj_sides_1600``); None: the default."""
    return next((word for word in stem.split("_") if word in LAYOUTS[2]), None)


def shipped_schedulers(methods: list[str], recipe: Recipe = SLOTS) -> list[str]:
    """The Transformer-scheduler methods of ``methods`` with a shipped checkpoint of ``recipe``."""
    return [m for m in SCHEDULER_METHODS if m in methods and (SHIPPED / recipe.schedulers / m / "config.json").exists()]


def shipped_hrl(recipe: Recipe = SLOTS) -> list[int]:
    """The object counts hrl has a shipped checkpoint of ``recipe`` for."""
    return [k for k in (1, 2) if (SHIPPED / recipe.hrl.format(k=k) / "config.json").exists()]


def _data_layouts(d: dict) -> str | None:
    """A scheduler config's data entry's two-object layout distribution (None: one object)."""
    if d["n_objects"] != 2:
        return None
    return d.get("layouts") or _layouts_of(Path(d["file"]).stem)


def dagger_rounds(data: list[dict]) -> list[list[dict]]:
    """A scheduler config's data entries by DAgger round: round 0 the demos, round r the files
    driven by the r-th scheduler their ``dagger`` entries name (in order of appearance); the
    driver of round r was trained on rounds 0 to r - 1."""
    drivers: list[str] = []
    for d in data:
        if "dagger" in d and d["dagger"]["checkpoint"] not in drivers:
            drivers.append(d["dagger"]["checkpoint"])
    rounds: list[list[dict]] = [[] for _ in range(len(drivers) + 1)]
    for d in data:
        rounds[drivers.index(d["dagger"]["checkpoint"]) + 1 if "dagger" in d else 0].append(d)
    return rounds


def demo_and_scheduler_steps(step_cls, methods: list[str], recipe: Recipe = SLOTS) -> tuple[list, list]:
    """gen-demos and train-scheduler steps for the shipped schedulers, as their configs list; a
    scheduler trained with DAgger data (:mod:`tandem.scheduler.dagger`) gets, per round, the
    scheduler that drove it (trained on the rounds before) and its ``tandem dagger`` runs."""
    demos, schedulers = {}, []
    for m in shipped_schedulers(methods, recipe):
        cfg = _read(SHIPPED / recipe.schedulers / m / "config.json")
        rounds = dagger_rounds(cfg["data"])
        data = []
        for d in rounds[0]:
            layouts = _data_layouts(d)
            path = f"runs/demos_{recipe.name}/{d['mode']}_{d['n_objects']}obj{'_' + layouts if layouts else ''}.hdf5"
            argv = ("gen-demos", "--mode", d["mode"], "--objects", str(d["n_objects"]))
            argv += ("--layouts", layouts) if layouts else ()
            argv += ("--n", str(d["demos"]), "--skills", recipe.library, "--out", path)
            demos[path] = step_cls(argv, 60 * d["demos"] / DEMOS_PER_MIN[d["n_objects"]], outputs=(path,))
            data.append(path)
        for r, files in enumerate(rounds[1:], start=1):
            driver = f"runs/schedulers_{recipe.name}/{m}_round{r - 1}"
            argv = ("train-scheduler", "--data", *data, "--out", driver, "--resume")
            schedulers.append(step_cls(argv, SCHEDULER_MINUTES * 60, outputs=(f"{driver}/model.safetensors",)))
            for d in files:
                layouts = _data_layouts(d)
                path = (
                    f"runs/dagger_{recipe.name}/{m}_round{r}_{d['n_objects']}obj{'_' + layouts if layouts else ''}.hdf5"
                )
                argv = ("dagger", "--checkpoint", driver, "--method", m, "--objects", str(d["n_objects"]))
                argv += ("--layouts", layouts) if layouts else ()
                argv += ("--n", str(d["demos"]), "--skills", recipe.library, "--seed", str(d["seed"]), "--out", path)
                # The driver's bin targets as the file records them; files from before session 41
                # record none and were driven at the outermost place (0).
                argv += ("--bin-inset", str(d["dagger"].get("bin_inset", 0.0)))
                needs = (f"{driver}/model.safetensors",)
                schedulers.append(step_cls(argv, 60 * d["demos"] / DAGGER_PER_MIN, needs=needs, outputs=(path,)))
                data.append(path)
        out = f"{recipe.schedulers}/{m}"
        argv = ("train-scheduler", "--data", *data, "--out", out, "--resume")
        schedulers.append(step_cls(argv, SCHEDULER_MINUTES * 60, outputs=(f"{out}/model.safetensors",)))
    return list(demos.values()), schedulers


def baseline_steps(step_cls, methods: list[str], recipe: Recipe = SLOTS) -> tuple[list, list]:
    """hrl per shipped object count: its training (the shipped command's flags, its library
    ``recipe``'s) and its shipping."""
    if "hrl" not in methods:
        return [], []
    train, ship = [], []
    for k in shipped_hrl(recipe):
        flags = _flags_of(_read(SHIPPED / recipe.hrl.format(k=k) / "config.json")["command"])
        if "--skills" in flags:
            flags[flags.index("--skills") + 1] = recipe.library
        run, out = f"runs/baselines_{recipe.name}/hrl-{k}obj", recipe.hrl.format(k=k)
        argv = ("train-baseline", "hrl", *flags, "--run-dir", run, "--resume")
        train.append(step_cls(argv, HRL_MINUTES * 60 * k, outputs=(f"{run}/policy.safetensors",)))
        argv = (
            "ship-baseline",
            "hrl",
            "--objects",
            str(k),
            "--run-dir",
            run,
            "--out",
            out,
            "--skills",
            recipe.library,
            "--overwrite",
        )
        ship.append(step_cls(argv, SHIP_MINUTES * 60 * 3, outputs=(f"{out}/policy.safetensors",)))
    return train, ship


def eval_steps(step_cls, methods: list[str], out: str, episodes: int, seeds: int, recipe: Recipe = SLOTS) -> list:
    """Each method on each slot task -> ``out/<recipe.results>``, then the summary."""
    steps = []
    learned = set(shipped_schedulers(methods, recipe))
    lib, hrl = recipe.library, recipe.hrl
    for m in (m for m in METHODS if m in methods):
        if m in SCHEDULER_METHODS and m not in learned:
            continue
        for k, layouts in TASKS:
            if m == "hrl" and k not in shipped_hrl(recipe):
                continue
            stem = f"{out}/{recipe.results}/{m}_{k}obj" + (f"_{layouts}" if layouts else "")
            argv = ("eval", "--method", m, "--objects", str(k), *(("--layouts", layouts) if layouts else ()))
            argv += ("--episodes", str(episodes), "--seeds", str(seeds), "--num-envs", str(EVAL_ENVS))
            argv += ("--skills", lib)
            needs = [f"{skill_home(recipe, s)}/{s}/policy.safetensors" for s in skill_registry.learned()]
            if m in SCHEDULER_METHODS:
                argv += ("--checkpoint", f"{recipe.schedulers}/{m}")
                needs.append(f"{recipe.schedulers}/{m}/model.safetensors")
            if m == "hrl":
                argv += ("--checkpoint", hrl.format(k=k))
                needs.append(f"{hrl.format(k=k)}/policy.safetensors")
            argv += ("--json", f"{stem}.json", "--records", f"{stem}_records.jsonl")
            est = episodes * seeds * k * 0.15
            steps.append(step_cls(argv, est, needs=tuple(needs), outputs=(f"{stem}.json", f"{stem}_records.jsonl")))
    return steps


GANTT_LAYOUTS = 4


def gantt_steps(step_cls, methods: list[str], out: str, recipe: Recipe = SLOTS) -> list:
    """Schedule charts of ours and sequential on the first ``sides`` layouts of their evaluations."""
    steps = []
    for m in (m for m in ("ours", "sequential") if m in shipped_schedulers(methods, recipe)):
        records = f"{out}/{recipe.results}/{m}_2obj_sides_records.jsonl"
        charts = f"{out}/{recipe.results}/gantt/{m}_2obj"
        argv = (
            "plot-schedule",
            records,
            "--out",
            charts,
            "--first",
            str(GANTT_LAYOUTS),
            "--time-limit",
            str(time_limit(2)),
        )
        steps.append(step_cls(argv, 5.0, needs=(records,), outputs=(f"{charts}/seed0_layout0.png",)))
    return steps
