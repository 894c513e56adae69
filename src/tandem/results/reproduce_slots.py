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

A scheduler or hrl checkpoint not shipped in the repository has no recipe and is left out.
Paths are relative to the tree the commands run in (``tandem reproduce --root``), so a
from-scratch run builds and evaluates its own checkpoints, never the shipped ones it reads
its recipe from. Each stages file is copied into ``<root>/stages/NAME-<hash>.json`` before
anything runs, the hash (of its content) in the name: a changed recipe is a new command.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from tandem.config import read_json
from tandem.skills import registry as skill_registry
from tandem.task.layouts import LAYOUTS
from tandem.task.spec import time_limit
from tandem.util import REPO

SHIPPED = REPO / "checkpoints"
"""Where the shipped slot checkpoints (the recipe) are read from: the repository's."""
LIBRARY = "checkpoints/skills_neighbour"
SCHEDULERS = "checkpoints/scheduler_slots"
HRL = "checkpoints/baselines_slots/hrl-{k}obj"
RESULTS = "issue15"
"""Subfolder of ``--out`` the evaluations and the summary go to."""
METHODS = ("expert", "expert-sequential", "ours", "sequential", "single-arm", "hrl")
"""The methods the slot task evaluates (those with a checkpoint only where one is shipped)."""
SCHEDULER_METHODS = ("ours", "sequential", "single-arm")
TASKS = ((2, "sides"), (2, "mixed"), (1, None))
EVAL_ENVS = 50
SHIP_MINUTES = 1.5
SCHEDULER_MINUTES = 4.0
DEMOS_PER_MIN = {1: 740.0, 2: 240.0}
"""gen-demos rate on the 2-core machine (slot pipeline, one process beside another), for the ETA."""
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


def skill_steps(step_cls, skills: tuple[str, ...]) -> tuple[list, list]:
    """(training steps, shipping steps) for ``skills`` (all learned skills when empty)."""
    names = skills or skill_registry.learned()
    train, ship = [], []
    for name in names:
        shipped = SHIPPED / "skills_neighbour" / name
        run = f"runs/skills_neighbour/{name}"
        stages_file = shipped / "stages.json"
        if stages_file.exists():
            chain = _read(stages_file)["stages"]
            minutes_before = 0.0
            for s in chain:
                argv = ("train-skill", name, "--replay", stages_copy(stages_file), "--stage", str(s["stage"]))
                argv += ("--run-dir", run)
                minutes = float(s.get("wall_minutes_at_end", 30.0)) - minutes_before
                minutes_before = float(s.get("wall_minutes_at_end", 0.0))
                train.append(step_cls(argv, max(minutes, 1.0) * 60, outputs=(f"{run}/policy.safetensors",)))
        else:
            flags = _flags_of(_read(shipped / "config.json")["command"])
            argv = ("train-skill", name, *flags, "--run-dir", run, "--resume")
            train.append(step_cls(argv, 20 * 60, outputs=(f"{run}/policy.safetensors",)))
        out = f"{LIBRARY}/{name}"
        argv = ("ship-skill", name, "--run-dir", run, "--out", out)
        needs = (f"{run}/policy.safetensors",)
        ship.append(step_cls(argv, SHIP_MINUTES * 60, needs=needs, outputs=(f"{out}/policy.safetensors",)))
    return train, ship


def stages_copy(shipped: Path) -> str:
    """Where in the tree a shipped stages.json is copied to: ``stages/NAME-<hash>.json``."""
    digest = hashlib.sha256(shipped.read_bytes()).hexdigest()[:10]
    return f"stages/{shipped.parent.name}-{digest}.json"


def copy_stages(root: Path) -> None:
    """Copy each shipped slot skill's stages.json into the tree (:func:`stages_copy`), where
    the replay commands read it."""
    for f in sorted((SHIPPED / "skills_neighbour").glob("*/stages.json")):
        dst = root / stages_copy(f)
        if not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dst)


def _layouts_of(stem: str) -> str | None:
    """The two-object layout distribution a demo file's name names, as ``gen-demos`` files were
    named here (``parallel_2obj_sides_1600``); None: the default."""
    return next((word for word in stem.split("_") if word in LAYOUTS[2]), None)


def shipped_schedulers(methods: list[str]) -> list[str]:
    """The Transformer-scheduler methods of ``methods`` with a shipped slot checkpoint."""
    return [m for m in SCHEDULER_METHODS if m in methods and (SHIPPED / "scheduler_slots" / m / "config.json").exists()]


def shipped_hrl() -> list[int]:
    """The object counts hrl has a shipped slot checkpoint for."""
    return [k for k in (1, 2) if (SHIPPED / "baselines_slots" / f"hrl-{k}obj" / "config.json").exists()]


def demo_and_scheduler_steps(step_cls, methods: list[str]) -> tuple[list, list]:
    """gen-demos and train-scheduler steps for the shipped slot schedulers, as their configs list."""
    demos, schedulers = {}, []
    for m in shipped_schedulers(methods):
        cfg = _read(SHIPPED / "scheduler_slots" / m / "config.json")
        data = []
        for d in cfg["data"]:
            layouts = _layouts_of(Path(d["file"]).stem) if d["n_objects"] == 2 else None
            path = f"runs/demos_slots/{d['mode']}_{d['n_objects']}obj{'_' + layouts if layouts else ''}.hdf5"
            argv = ("gen-demos", "--mode", d["mode"], "--objects", str(d["n_objects"]))
            argv += ("--layouts", layouts) if layouts else ()
            argv += ("--n", str(d["demos"]), "--skills", LIBRARY, "--out", path)
            demos[path] = step_cls(argv, 60 * d["demos"] / DEMOS_PER_MIN[d["n_objects"]], outputs=(path,))
            data.append(path)
        out = f"{SCHEDULERS}/{m}"
        argv = ("train-scheduler", "--data", *data, "--out", out, "--resume")
        schedulers.append(step_cls(argv, SCHEDULER_MINUTES * 60, outputs=(f"{out}/model.safetensors",)))
    return list(demos.values()), schedulers


def baseline_steps(step_cls, methods: list[str]) -> tuple[list, list]:
    """hrl per shipped object count: its training (the shipped command's flags) and its shipping."""
    if "hrl" not in methods:
        return [], []
    train, ship = [], []
    for k in shipped_hrl():
        flags = _flags_of(_read(SHIPPED / "baselines_slots" / f"hrl-{k}obj" / "config.json")["command"])
        flags = [LIBRARY if f.endswith("skills_neighbour") else f for f in flags]
        run, out = f"runs/baselines_slots/hrl-{k}obj", HRL.format(k=k)
        argv = ("train-baseline", "hrl", *flags, "--run-dir", run, "--resume")
        train.append(step_cls(argv, HRL_MINUTES * 60 * k, outputs=(f"{run}/policy.safetensors",)))
        argv = ("ship-baseline", "hrl", "--objects", str(k), "--run-dir", run, "--out", out, "--skills", LIBRARY)
        ship.append(step_cls(argv, SHIP_MINUTES * 60 * 3, outputs=(f"{out}/policy.safetensors",)))
    return train, ship


def eval_steps(step_cls, methods: list[str], out: str, episodes: int, seeds: int) -> list:
    """Each method on each slot task -> ``out/issue15``, then the summary."""
    steps = []
    learned = set(shipped_schedulers(methods))
    for m in (m for m in METHODS if m in methods):
        if m in SCHEDULER_METHODS and m not in learned:
            continue
        for k, layouts in TASKS:
            if m == "hrl" and k not in shipped_hrl():
                continue
            stem = f"{out}/{RESULTS}/{m}_{k}obj" + (f"_{layouts}" if layouts else "")
            argv = ("eval", "--method", m, "--objects", str(k), *(("--layouts", layouts) if layouts else ()))
            argv += ("--episodes", str(episodes), "--seeds", str(seeds), "--num-envs", str(EVAL_ENVS))
            argv += ("--skills", LIBRARY)
            needs = [f"{LIBRARY}/{s}/policy.safetensors" for s in skill_registry.learned()]
            if m in SCHEDULER_METHODS:
                argv += ("--checkpoint", f"{SCHEDULERS}/{m}")
                needs.append(f"{SCHEDULERS}/{m}/model.safetensors")
            if m == "hrl":
                argv += ("--checkpoint", HRL.format(k=k))
                needs.append(f"{HRL.format(k=k)}/policy.safetensors")
            argv += ("--json", f"{stem}.json", "--records", f"{stem}_records.jsonl")
            est = episodes * seeds * k * 0.15
            steps.append(step_cls(argv, est, needs=tuple(needs), outputs=(f"{stem}.json", f"{stem}_records.jsonl")))
    return steps


GANTT_LAYOUTS = 4


def gantt_steps(step_cls, methods: list[str], out: str) -> list:
    """Schedule charts of ours and sequential on the first ``sides`` layouts of their evaluations."""
    steps = []
    for m in (m for m in ("ours", "sequential") if m in shipped_schedulers(methods)):
        records = f"{out}/{RESULTS}/{m}_2obj_sides_records.jsonl"
        charts = f"{out}/{RESULTS}/gantt/{m}_2obj"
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
