"""Start-state banks: task states recorded where a skill begins, to train the skill from them.

A skill trained only from its own start distribution meets other states in the task: the
arms in the postures earlier skills left, pads still pressing, the box nudged or tipped by
them. ``tandem collect-starts`` runs the expert through the executor with the shipped skills
and, each time the expert starts the chosen skill, records the arms, the target box and the
pad targets (:meth:`~tandem.envs.batched.BimanualEnv.snapshot`). A skill config's
``start_bank`` names such a file; that share of training episodes starts from one of its
states (:class:`~tandem.skills.task.SkillTask`).

The file is an ``.npz`` of plain arrays (loaded with ``allow_pickle=False``) with the keys of
``BANK_KEYS`` and a ``meta`` JSON string (command, commit, skill checkpoints, counts).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tandem.cli_errors import check_arg

BANK_KEYS = (
    "arm_qpos",
    "arm_qvel",
    "box_qpos",
    "box_qvel",
    "box_size",
    "box_mass",
    "box_friction",
    "target_pos",
    "target_yaw",
)
_SHAPES = {
    "arm_qpos": (14,),
    "arm_qvel": (14,),
    "box_qpos": (7,),
    "box_qvel": (6,),
    "box_size": (3,),
    "box_mass": (),
    "box_friction": (),
    "target_pos": (2, 3),
    "target_yaw": (2,),
}


class StartBankError(ValueError):
    """A start-state bank file that is missing, corrupt or of the wrong shape."""


def load_start_bank(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check a bank; refuse a missing, corrupt or malformed one by name."""
    path = Path(path)
    if not path.is_file():
        raise StartBankError(f"start bank {str(path)!r} does not exist (make it with `tandem collect-starts`)")
    try:
        with np.load(path, allow_pickle=False) as f:
            bank = {k: np.asarray(f[k], dtype=np.float64) for k in BANK_KEYS}
    except (OSError, ValueError, KeyError) as e:
        raise StartBankError(f"start bank {str(path)!r} is corrupt or incomplete: {e}") from None
    n = len(bank["box_mass"])
    if n == 0:
        raise StartBankError(f"start bank {str(path)!r} holds no states")
    for k, shape in _SHAPES.items():
        if bank[k].shape != (n, *shape):
            raise StartBankError(f"start bank {str(path)!r}: {k} has shape {bank[k].shape}, expected {(n, *shape)}")
        if not np.isfinite(bank[k]).all():
            raise StartBankError(f"start bank {str(path)!r}: {k} holds non-finite values")
    return bank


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

    def __post_init__(self) -> None:
        check_arg(bool(self.objects) and set(self.objects) <= {1, 2}, "--objects", self.objects, "1 and/or 2")
        for flag, v in (("--episodes", self.episodes), ("--num-envs", self.num_envs)):
            check_arg(v >= 1, flag, v, ">= 1")


class _Recorder:
    """A scheduler wrapper: passes the expert's decisions on and snapshots the envs where it
    starts ``skill`` on both arms (bimanual) or on a free arm (one-arm)."""

    def __init__(self, inner, env, skill_id: int):
        self.inner, self.env, self.skill_id = inner, env, skill_id
        self.rows: list[dict[str, np.ndarray]] = []

    def reset(self, env_ids, layouts):
        self.inner.reset(env_ids, layouts)

    def decide(self, req):
        dec = self.inner.decide(req)
        starts = (np.asarray(dec.skill) == self.skill_id) & req.free
        hit = np.flatnonzero(starts.all(1))
        if hit.size:
            obj = np.asarray(dec.obj)[hit, 0]
            self.rows.append(self.env.snapshot(req.env_ids[hit], obj))
        return dec


def collect_starts(args: CollectStartsArgs, command: str = "") -> Path:
    from tandem.eval.methods import make_scheduler
    from tandem.task.executor import Executor
    from tandem.task.layouts import task_layouts
    from tandem.task.library import SKILLS, SkillLibrary, skill_id
    from tandem.util import git_commit

    check_arg(args.skill in SKILLS[1:], "--skill", args.skill, ", ".join(SKILLS[1:]))
    library = SkillLibrary.load(args.skills)
    rows: list[dict[str, np.ndarray]] = []
    per = args.episodes // len(args.objects)
    bar = tqdm(total=per * len(args.objects), desc=f"collect {args.skill} starts", unit="ep")
    for k in args.objects:
        start = 0
        while start < per:
            n = min(args.num_envs, per - start)
            ex = Executor(library, n_objects=k, num_envs=n, seed=args.seed + 17 * k + start)
            rec = _Recorder(make_scheduler("expert", ex.scene, seed=args.seed + start), ex.env, skill_id(args.skill))
            ex.run(rec, task_layouts(ex.scene, "train", args.seed + 10_000, start, n))
            rows += rec.rows
            start += n
            bar.update(n)
            bar.set_postfix(states=sum(len(r["box_mass"]) for r in rows))
    bar.close()
    if not rows:
        raise RuntimeError(f"the expert never started {args.skill!r} in {args.episodes} episodes")
    bank = {key: np.concatenate([r[key] for r in rows]) for key in BANK_KEYS}
    meta = {
        "command": command,
        "git_commit": git_commit(),
        "skill": args.skill,
        "skills": args.skills,
        "objects": list(args.objects),
        "episodes": per * len(args.objects),
        "seed": args.seed,
        "states": int(len(bank["box_mass"])),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.npz")
    np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **bank)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    return out
