"""``tandem collect-starts``: run the expert with the shipped skills and record a start-state bank.

Each time the expert starts the chosen skill, the arms, the target box and the pad targets are
recorded (:meth:`~tandem.envs.batched.BimanualEnv.snapshot`); the file format and its loader
are :mod:`tandem.skills.start_bank` (the skill layer reads banks, this layer writes them).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np
from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import ConfigError, atomic_write_text
from tandem.expert.planner import Expert, Mode, expert_config
from tandem.skills import registry
from tandem.skills.start_bank import BANK_KEYS, TASK_KEYS, has_task_keys
from tandem.skills.task import LEFT, RIGHT, mirror_rows
from tandem.task.executor import Executor
from tandem.task.layouts import resolve_layouts, task_layouts
from tandem.task.library import SkillLibrary
from tandem.task.metrics import in_bin
from tandem.task.spec import check_objects
from tandem.util import atomic_write, git_commit

RecordMode = Literal["parallel", "sequential"]
RECORD_MODES: tuple[str, ...] = get_args(RecordMode)
"""The expert modes ``collect-starts`` records with: the two whose schedules the skills run in
the evaluated methods (the single-arm expert's episodes never succeed, and its demos are kept
by another rule)."""


@dataclass
class CollectStartsArgs:
    """Record task states where the expert starts a skill (a start bank for its training)."""

    skill: str = "bi_pick_place"
    """The skill whose starts are recorded."""
    out: str = "runs/starts/bi_pick_place.npz"
    objects: tuple[int, ...] = (1, 2)
    """Task variants to run (one or two objects); episodes are split evenly."""
    episodes: int = 400
    num_envs: int = 100
    seed: int = 0
    """Training-split layouts of this seed (disjoint from evaluation layouts)."""
    skills: str = "checkpoints/skills"
    min_rest_distance: float = 0.0
    """Keep only starts where a pad's target lies farther than this from its rest pose (m):
    0 keeps all; 0.06 keeps the starts right after other skills (after a push beside an
    ``approach``, after a bimanual skill), not those from both arms at rest."""
    layouts: tuple[str, ...] = ()
    """Two-object layout distributions to split the two-object episodes over (``mixed``,
    ``sides``); empty: the default one."""
    modes: tuple[RecordMode, ...] = ("parallel",)
    """Expert modes to record with (``parallel``, ``sequential``); the episodes are split evenly
    over them after the other splits. The sequential expert starts skills from states the
    parallel one does not (both arms at rest before every bimanual skill, one box at a time)."""
    with_goals: bool = False
    """A bimanual skill's starts also keep the expert's goal and the scene's other box, which
    then becomes the neighbour where it stood (a one-arm skill's always do). Off, its training
    draws a goal and places a neighbour itself, as the shipped banks were made."""
    resume: bool = False
    """Continue an interrupted run: each chunk of --num-envs episodes is kept in OUT.parts/ as
    it ends, and a resumed run (the same settings) skips the chunks there."""
    overwrite: bool = False
    """Start again over the chunks an interrupted run left in OUT.parts/ (without it, and
    without --resume, they are refused, not deleted)."""

    def __post_init__(self) -> None:
        check_arg(bool(self.objects), "--objects", self.objects, "one or more object counts")
        for k in self.objects:
            check_objects(k, "--objects")
        for name in self.layouts:
            resolve_layouts(name, 2)
        check_arg(
            not self.layouts or 2 in self.objects,
            "--layouts",
            self.layouts,
            "with --objects 2 only (one object has one)",
        )
        check_arg(bool(self.modes), "--modes", self.modes, f"one or more of {', '.join(RECORD_MODES)}")
        for mode in self.modes:
            check_arg(mode in RECORD_MODES, "--modes", mode, f"one or more of {', '.join(RECORD_MODES)}")
        check_arg(len(set(self.modes)) == len(self.modes), "--modes", self.modes, "each mode once")
        check_arg(self.min_rest_distance >= 0, "--min-rest-distance", self.min_rest_distance, ">= 0")
        check_arg(self.num_envs >= 1, "--num-envs", self.num_envs, ">= 1")
        least = count_needed(self.objects, self.layouts, self.modes)
        check_arg(self.episodes >= least, "--episodes", self.episodes, f">= {least} (one per task run)")


class _Recorder:
    """A scheduler wrapper: passes the expert's decisions on and snapshots the envs where it
    starts ``skill`` on both arms (a bimanual skill) or on a free arm (a one-arm skill), with a
    pad target farther than ``min_rest`` from its rest pose.

    A one-arm start also records its goal and the scene's other box, where that stands on the
    table (not in the bin, not lifted), and a left-arm start is recorded mirrored: the bank is
    in the right arm's frame, the one the skill is trained in (:mod:`tandem.skills.start_bank`)."""

    def __init__(self, inner, executor: Executor, skill_id: int, min_rest: float = 0.0, with_goals: bool = False):
        self.inner, self.executor, self.env, self.skill_id = inner, executor, executor.env, skill_id
        self.min_rest = min_rest
        self.bimanual = bool(registry.bimanual_mask()[skill_id])
        self.spec = registry.spec_class(registry.skills()[skill_id])
        self.with_goals = with_goals
        self.rows: list[dict[str, np.ndarray]] = []

    def reset(self, env_ids, layouts):
        self.inner.reset(env_ids, layouts)

    def decide(self, req):
        dec = self.inner.decide(req)
        starts = (np.asarray(dec.skill) == self.skill_id) & req.free
        if self.bimanual:
            hit = self._away(req, np.flatnonzero(starts.all(1)))
            if hit.size and self.with_goals:
                self.rows.append(self._task_rows(req, dec, hit, LEFT))  # a bimanual goal: the left lane
            elif hit.size:
                obj = np.asarray(dec.obj)[hit, 0]
                self.rows.append(self.env.snapshot(req.env_ids[hit], obj))
            return dec
        for arm in (LEFT, RIGHT):
            hit = self._away(req, np.flatnonzero(starts[:, arm]), arm)
            if hit.size:
                self.rows.append(self._task_rows(req, dec, hit, arm))
        return dec

    def _away(self, req, hit: np.ndarray, arm: int | None = None) -> np.ndarray:
        """The starts ``hit`` (rows of ``req``) with a pad target away from rest (``min_rest``):
        either pad's for a bimanual skill, the acting arm's (``arm``) for a one-arm skill."""
        if self.min_rest <= 0 or not hit.size:
            return hit
        e = req.env_ids[hit]
        rest = self.executor.rest_pos[e]  # set when the episodes begin
        away = np.linalg.norm(self.env.target_pos[e] - rest, axis=-1)
        return hit[(away.max(1) if arm is None else away[:, arm]) > self.min_rest]

    def _task_rows(self, req, dec, hit: np.ndarray, arm: int) -> dict[str, np.ndarray]:
        """Snapshots of the starts ``hit`` on ``arm`` with their goal and the other box (the
        bank's ``TASK_KEYS``), mirrored into the right arm's frame for a one-arm start on the left."""
        e = req.env_ids[hit]
        obj = np.asarray(dec.obj)[hit, arm]
        obs = self.env.observe()
        n_boxes = obs["box_pos"].shape[1]
        other = np.full(hit.size, -1)
        if n_boxes == 2:  # the bank keeps one other box: the scene's second
            other = 1 - obj
            pos, size = obs["box_pos"][e, other], obs["box_size"][e, other]
            inside = in_bin(pos, size, self.executor.scene)
            lifted = pos[:, 2] - size[:, 2] / 2 > RESTING_CLEARANCE
            moving = np.linalg.norm(obs["box_linvel"][e, other, :2], axis=1) > MOVING_SPEED
            other = np.where(inside | lifted | moving, -1, other)
        rows = self.env.snapshot(e, obj, others=other)
        rows["omega"] = np.asarray(dec.omega)[hit, arm, : self.spec.omega_dim].astype(np.float64)
        return mirror_rows(rows, self.spec) if arm == LEFT and not self.bimanual else rows


RESTING_CLEARANCE = 0.02
"""A box whose bottom is higher than this above the table is being carried (m): not recorded
as standing beside a one-arm start."""
MOVING_SPEED = 0.02
"""A box sliding faster than this (m/s) is being worked on by the other arm: in training it
would stand still as a neighbour whose motion the skill is charged for, so it is not recorded
(5 of 891 recorded neighbours in session 32's first push bank moved so)."""


class NoStartsError(ValueError):
    """No state was recorded: the expert never started the skill under these settings."""


def count_needed(objects: tuple[int, ...], layouts: tuple[str, ...], modes: tuple[str, ...] = ("parallel",)) -> int:
    """The fewest episodes that give every run of :func:`episode_runs` one: the two-object share
    is split over ``layouts`` after the split over object counts, and each share over ``modes``."""
    per_object = len(layouts) if 2 in objects and layouts else 1
    return len(objects) * per_object * len(modes)


def episode_runs(
    objects: tuple[int, ...], layouts: tuple[str, ...], episodes: int, modes: tuple[str, ...] = ("parallel",)
) -> list[tuple[int, str | None, str, int]]:
    """(object count, layout distribution or None for its default, expert mode, episodes) per
    run: the episodes split evenly over the object counts, a two-object share evenly over
    ``layouts``, and each share evenly over ``modes``."""
    per = episodes // len(objects)
    out = []
    for k in objects:
        names = layouts if k == 2 and layouts else (None,)
        out += [(k, name, mode, per // len(names) // len(modes)) for name in names for mode in modes]
    return out


def collect_starts(args: CollectStartsArgs, command: str = "") -> Path:
    """Record the task states where the expert starts ``args.skill`` into a start bank
    (:mod:`tandem.skills.start_bank`); returns its path. ``command`` goes into its metadata."""
    banked = registry.banked()
    check_arg(args.skill in banked, "--skill", args.skill, f"a skill that trains from a bank: {', '.join(banked)}")
    library = SkillLibrary.load(args.skills)
    rows: list[dict[str, np.ndarray]] = []
    runs = episode_runs(args.objects, args.layouts, args.episodes, args.modes)
    parts = _parts_dir(args)
    bar = tqdm(total=sum(run[-1] for run in runs), desc=f"collect {args.skill} starts", unit="ep")
    for k, layouts, mode, count in runs:
        start = 0
        while start < count:
            n = min(args.num_envs, count - start)
            part = parts / f"{mode}_{k}obj_{layouts or 'default'}_{start}.npz"
            if part.is_file():  # done before the interruption: the same seeds give the same states
                rows += _read_part(part)
            else:
                # Each mode runs the same layouts: the bank holds both experts' starts from them.
                ex = Executor(library, n_objects=k, num_envs=n, seed=args.seed + 17 * k + start)
                expert = Expert(ex.scene, expert_config(Mode(mode), library), seed=args.seed + start)
                rec = _Recorder(expert, ex, registry.skill_id(args.skill), args.min_rest_distance, args.with_goals)
                ex.run(rec, task_layouts(ex.scene, "train", args.seed + 10_000, start, n, layouts))
                _write_part(part, rec.rows)
                rows += rec.rows
            start += n
            bar.update(n)
            bar.set_postfix(states=sum(len(r["box_mass"]) for r in rows))
    bar.close()
    if not rows:
        shutil.rmtree(parts)
        raise NoStartsError(
            f"the expert never started {args.skill!r} in {args.episodes} episodes with --min-rest-distance "
            f"{args.min_rest_distance}: nothing written (more --episodes, a smaller --min-rest-distance, or a skill "
            "the expert runs in these tasks)"
        )
    bank = _stack(rows)
    meta = {
        "command": command,
        "git_commit": git_commit(),
        "skill": args.skill,
        "skills": args.skills,
        "objects": list(args.objects),
        "layouts": list(args.layouts),
        "min_rest_distance": args.min_rest_distance,
        "with_goals": args.with_goals,
        "modes": list(args.modes),
        "episodes": sum(run[-1] for run in runs),
        "seed": args.seed,
        "states": int(len(bank["box_mass"])),
    }
    out = Path(args.out)
    atomic_write(out, lambda p: np.savez_compressed(p, meta=np.array(json.dumps(meta)), **bank), suffix=".npz")
    shutil.rmtree(parts)
    return out


PART_FORMAT = 3
"""The chunks' format: 2 since one-arm starts keep their goal and other box (``TASK_KEYS``), 3
since chunk names carry the expert mode; a resume refuses chunks of another format (their
settings differ in ``part_format``)."""


def _parts_dir(args: CollectStartsArgs) -> Path:
    """``OUT.parts/``, holding the chunks of this run; emptied unless ``--resume``, and then
    refused if it was made with other settings."""
    parts = Path(args.out).with_suffix(".parts")
    settings = {k: v for k, v in dataclasses.asdict(args).items() if k not in ("out", "resume", "overwrite")}
    settings["part_format"] = PART_FORMAT
    settings = json.loads(json.dumps(settings))  # tuples as lists, as read back
    if parts.is_dir() and args.resume:
        made = json.loads((parts / "settings.json").read_text()) if (parts / "settings.json").is_file() else None
        if made != settings:
            changed = sorted(k for k in settings if made is None or made.get(k) != settings[k])
            raise ConfigError(
                f"--resume: {str(parts)!r} was made with other settings ({', '.join(changed)} differ): "
                "resume with the same ones, or start again without --resume"
            )
        return parts
    chunks = sorted(parts.glob("*.npz")) if parts.is_dir() else []
    if chunks and not args.overwrite:
        raise ConfigError(
            f"{str(parts)!r} holds {len(chunks)} chunk(s) of an interrupted run: --resume to continue it, "
            "--overwrite to start again, or another --out"
        )
    shutil.rmtree(parts, ignore_errors=True)
    parts.mkdir(parents=True)
    atomic_write_text(parts / "settings.json", json.dumps(settings, indent=2) + "\n")
    return parts


def _stack(rows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Recorded rows as one array per bank key (with ``TASK_KEYS`` where the rows have them)."""
    keys = BANK_KEYS + (TASK_KEYS if rows and has_task_keys(rows[0]) else ())
    return {key: np.concatenate([r[key] for r in rows]) for key in keys}


def _write_part(path: Path, rows: list[dict[str, np.ndarray]]) -> None:
    arrays = _stack(rows) if rows else {}
    atomic_write(path, lambda p: np.savez(p, n_rows=np.array(len(rows)), **arrays), suffix=".npz")


def _read_part(path: Path) -> list[dict[str, np.ndarray]]:
    with np.load(path) as f:
        keys = BANK_KEYS + (TASK_KEYS if TASK_KEYS[0] in f.files else ())
        return [{key: f[key] for key in keys}] if int(f["n_rows"]) else []
