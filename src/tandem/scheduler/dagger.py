"""``tandem dagger``: the learned scheduler's own states, labelled by the expert (DAgger).

Behaviour cloning learns the expert's choices in the states the expert visits. Run on its own,
a cloned scheduler drifts into states the expert never shows it: on 100 validation ``mixed``
layouts ours started 15 ``bi_pick_place`` with the box nearer the bin than the expert ever
lifts from (9 dropped), and 10 on a box it had tilted (9 dropped), where the expert slides the
box back first (``docs/experiments/approach.md``). DAgger (Ross, Gordon and Bagnell, 2011)
collects those states and their expert labels: here the learned scheduler runs on fresh
training layouts, and at every decision point the privileged expert, driven alongside, is
asked what it would start (:meth:`Expert.label`). The learned scheduler's choice is what runs;
the expert's per-episode bookkeeping (tries, rests, last skills, slots pushed to) follows
what actually started (:meth:`Expert.follow`), so its labels are the ones it would give had
it reached that state itself.

The output is a demo file (the format of ``gen-demos``; ``mode`` is the labelling expert's and
``dagger`` names the scheduler that drove): every rollout that did not end on a physics fault
is kept, successful or not, with the expert's choices as each decision's labels (a busy arm's
entries are its running skill, as in demos). ``train-scheduler --data DEMOS... DAGGER...``
trains on the aggregate. Resumable like gen-demos: rerunning with the same ``--out`` appends,
continuing with layouts the file has not used.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import ConfigError
from tandem.data.demos import DatasetError, DemoDataset, DemoWriter, policy_sha256
from tandem.expert.generate import demo_meta
from tandem.expert.planner import Expert, Mode, expert_config
from tandem.scheduler.configuration import SCHEDULER_DEMOS
from tandem.scheduler.policy import BIN_INSET, check_bin_inset
from tandem.skills import registry
from tandem.task.contracts import Decision, DecisionRequest, EpisodeResult
from tandem.task.executor import HIDDEN_AXIS, Executor
from tandem.task.layouts import resolve_layouts, task_layouts
from tandem.task.library import SkillLibrary
from tandem.task.spec import check_objects


@dataclass
class DaggerArgs:
    """Run a learned scheduler on training layouts and label its decisions with the expert (DAgger)."""

    checkpoint: str
    """The learned scheduler's checkpoint folder (train-scheduler's output)."""
    method: Literal["ours", "sequential", "single-arm"] = "ours"
    """Which scheduler it is: sets its decoding rules and the labelling expert's mode (ours:
    parallel, sequential: sequential, single-arm: single-arm)."""
    objects: int = 1
    """1 or 2 objects."""
    layouts: str | None = None
    """Layout distribution (tandem.task.layouts.LAYOUTS), as for gen-demos."""
    n: int = 500
    """Labelled rollouts the file should hold when done."""
    out: str = "runs/dagger/ours.hdf5"
    num_envs: int = 50
    seed: int = 1
    """Training-layout seed (gen-demos' default is 0: a different seed gives layouts its demos
    did not use; each DAgger round should take its own)."""
    skills: str = "checkpoints/skills"
    low_level_every: int = 0
    """Store the task observation every this many policy steps (0: none; BC reads decisions only)."""
    bin_inset: float | None = None
    """The driving scheduler's bin targets on a slot library, m in from the outermost place a
    pad fits (:func:`~tandem.scheduler.policy.bin_goals`); None: as evaluated (``BIN_INSET``).
    Recorded in the file's ``dagger`` entry. The shipped slot ours' round was driven at 0
    (before session 41), so ``tandem reproduce`` passes what each file records (0 where it
    records none)."""

    json: str | None = None
    """Also write the run's summary (demos, attempts, success rate) here."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "--objects")
        resolve_layouts(self.layouts, self.objects)
        for flag, v, lo in (
            ("--n", self.n, 1),
            ("--num-envs", self.num_envs, 1),
            ("--low-level-every", self.low_level_every, 0),
        ):
            check_arg(v >= lo, flag, v, f">= {lo}")
        check_bin_inset(self.bin_inset)


def scheduler_window(checkpoint: str | Path) -> int:
    """The observation-history length a scheduler checkpoint reads (its config's model.window)."""
    path = Path(checkpoint) / "config.json"
    if not path.is_file():
        raise ConfigError(f"--checkpoint {str(checkpoint)!r}: no config.json there: accepted a train-scheduler folder")
    try:
        return int(json.loads(path.read_text())["model"]["window"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"--checkpoint {str(checkpoint)!r}: unreadable config.json ({e})") from None


def labelled_decision(req: DecisionRequest, j: int, label: Decision, ex: Executor) -> dict:
    """Decision point ``j`` of ``req`` as a demo decision: the expert's choice on the free arms
    (``wait`` with a zero omega, as the executor runs it), the running skill on a busy one."""
    e = int(req.env_ids[j])
    free = req.free[j]
    skill = np.where(free, label.skill[j], ex.skill[e])
    obj = np.where(free, label.obj[j], ex.obj[e])
    omega = np.where(free[:, None], label.omega[j], ex.omega[e, :, : registry.omega_dim()])
    omega[skill == registry.wait_id()] = 0.0
    names = registry.skills()
    for a in np.flatnonzero(free):  # the entries the executor fills as a skill starts, as in demos
        entry = registry.entry(names[skill[a]])
        for i, kind in enumerate(entry.hidden[: omega.shape[1] - entry.omega_dim]):
            omega[a, entry.omega_dim + i] = req.obs["box_pos"][j, obj[a], HIDDEN_AXIS[kind]]
    return {
        "step": ex.step_index,
        "history": req.history[j],
        "free": free.copy(),
        "skill": skill,
        "obj": obj,
        "omega": omega,
    }


def relabelled_rollouts(ex: Executor, learner, expert: Expert, layouts: list) -> list[EpisodeResult]:
    """One episode per env run by ``learner``, each decision labelled by ``expert``, which
    follows what the learner started (the decisions of the results hold the labels)."""
    ex.begin(layouts, learner)
    expert.reset(np.arange(ex.num_envs), layouts)
    omega_dim = registry.omega_dim()
    while not ex.finished:
        req = ex.request()
        if req is not None:
            label = expert.label(req)
            ex.apply(req, learner.decide(req))
            ids = req.env_ids
            started = Decision(ex.skill[ids].copy(), ex.obj[ids].copy(), ex.omega[ids, :, :omega_dim].copy())
            expert.follow(req, started)
            for j, e in enumerate(ids):
                ex.decisions[e].append(labelled_decision(req, j, label, ex))
        ex.step()
    return ex.finish()


def dagger(args: DaggerArgs, make_scheduler, library: SkillLibrary | None = None, progress: bool = True) -> dict:
    """Run one round's rollouts into ``args.out``; ``make_scheduler(method, scene, seed=,
    checkpoint=, library=, bin_inset=)`` builds the learned scheduler (:func:`tandem.eval.methods.make_scheduler`,
    passed in: evaluation's method registry sits above this layer)."""
    layouts = resolve_layouts(args.layouts, args.objects)  # also checks --objects
    mode = Mode(SCHEDULER_DEMOS[args.method])
    window = scheduler_window(args.checkpoint)
    library = library or SkillLibrary.load(args.skills)
    weights = Path(args.checkpoint) / "model.safetensors"
    inset = BIN_INSET if args.bin_inset is None else args.bin_inset
    driver = {
        "method": args.method,
        "checkpoint": str(args.checkpoint),
        "sha256": policy_sha256(weights),
        "bin_inset": inset,
    }
    meta = demo_meta(library, args.skills, mode, args.objects, layouts, args.seed, window, args.low_level_every)
    meta["dagger"] = driver
    if Path(args.out).exists():
        have = DemoDataset(args.out).meta.get("dagger")
        if isinstance(have, dict) and "bin_inset" not in have:  # written before session 41: the edge
            have = {**have, "bin_inset": 0.0}
        if have != driver:
            raise DatasetError(
                f"demo file {args.out!r}: it was driven by {have!r}, but {driver!r} was requested: "
                "accepted the same scheduler and --bin-inset (or a new --out)"
            )
    writer = DemoWriter(args.out, meta)
    start_total, t0 = writer.total, time.time()
    bar = tqdm(total=args.n, initial=writer.total, desc="dagger", unit="episode", disable=not progress)
    first, faults, successes = writer.next_layout_index, 0, 0
    while writer.total < args.n:
        n = min(args.num_envs, args.n - writer.total)
        ex = Executor(
            library,
            n_objects=args.objects,
            num_envs=n,
            seed=args.seed * 7919 + first,
            window=window,
            low_level_every=args.low_level_every,
        )
        lays = task_layouts(ex.scene, "train", args.seed, first, n, layouts)
        learner = make_scheduler(
            args.method, ex.scene, seed=args.seed, checkpoint=args.checkpoint, library=library, bin_inset=inset
        )
        expert = Expert(ex.scene, expert_config(mode, library), seed=args.seed * 104729 + first)
        results = relabelled_rollouts(ex, learner, expert, lays)
        kept = [(r, first + i) for i, r in enumerate(results) if not r.fault]
        writer.append([r for r, _ in kept], [i for _, i in kept], attempts=len(results), next_layout=first + n)
        faults += len(results) - len(kept)
        successes += sum(r.success for r, _ in kept)
        bar.update(len(kept))
        made = writer.total - start_total
        bar.set_postfix(
            per_min=f"{made / max((time.time() - t0) / 60, 1e-9):.0f}",
            learner_sr=f"{successes / max(made + faults, 1):.2f}",
        )
        first += n
    bar.close()
    minutes = (time.time() - t0) / 60
    made = writer.total - start_total
    return {
        "file": args.out,
        "layouts": layouts,
        "episodes": writer.total,
        "new_episodes": made,
        # over every rollout of this run: a faulted one (not kept) is a failure, as in SR
        "learner_success_rate": successes / max(made + faults, 1),
        "faults": faults,
        "minutes": minutes,
        "episodes_per_min": made / max(minutes, 1e-9),
    }
