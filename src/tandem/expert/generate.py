"""``tandem gen-demos``: run the privileged expert and keep its successful rollouts as demos.

Resumable: rerunning with the same ``--out`` appends to the file, continuing with layouts the
file has not used; an interruption loses at most the batch of episodes in flight.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import to_dict
from tandem.data.demos import DemoWriter
from tandem.expert.planner import Expert, Mode, expert_config
from tandem.skills import registry
from tandem.task.contracts import EpisodeResult
from tandem.task.executor import Executor
from tandem.task.layouts import resolve_layouts, task_layouts
from tandem.task.library import SkillLibrary, skill_hashes
from tandem.task.observation import task_obs_dim
from tandem.task.spec import check_objects
from tandem.util import git_commit

SINGLE_ARM_STAGE = 2
"""One arm cannot lift: single-arm demos are kept when an object that started below stage 2
reached it (in the shared region and aligned), everything one arm can do for it. (Of two objects, the shared
region takes one at a time and the right arm cannot reach the left-only region, so asking
both to get there kept 1 of the first 300 two-object attempts.)"""


@dataclass
class GenDemosArgs:
    """Generate expert demonstrations (HDF5) for the scheduler."""

    objects: int = 1
    """1 or 2 objects."""
    layouts: str | None = None
    """Layout distribution (tandem.task.layouts.LAYOUTS): 1 object: default; 2 objects: mixed
    (the default) or sides. Stored in the file; a resume must ask for the same."""
    n: int = 1000
    """Successful demos the file should hold when done."""
    mode: Literal["parallel", "sequential", "single-arm"] = "parallel"
    """The expert's mode (see tandem.expert.planner)."""
    out: str = "runs/demos/demos.hdf5"
    num_envs: int = 64
    seed: int = 0
    window: int = 10
    """Observation-history length stored at each decision point."""
    low_level_every: int = 4
    """Store the task observation every this many policy steps (20 Hz / 4 = 5 Hz); 0: none."""
    skills: str = "checkpoints/skills"
    max_attempts: int = 0
    """Give up after this many episodes in this run (0: 20 x n); reported, not an error."""

    json: str | None = None
    """Also write the run's summary (demos, attempts, the file's success rate: demos / attempts) here."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "--objects")
        resolve_layouts(self.layouts, self.objects)
        for flag, v, lo in (
            ("--n", self.n, 1),
            ("--num-envs", self.num_envs, 1),
            ("--window", self.window, 1),
            ("--low-level-every", self.low_level_every, 0),
            ("--max-attempts", self.max_attempts, 0),
        ):
            check_arg(v >= lo, flag, v, f">= {lo}")


def keep(result: EpisodeResult, mode: Mode) -> bool:
    """Whether an expert rollout becomes a demo (never one that ended on a physics fault)."""
    if result.fault:
        return False
    if mode is Mode.SINGLE_ARM:
        return any(hi >= SINGLE_ARM_STAGE > lo for hi, lo in zip(result.max_stage, result.start_stage, strict=True))
    return result.success


def demo_meta(
    library: SkillLibrary,
    skills: str,
    mode: Mode,
    objects: int,
    layouts: str,
    seed: int,
    window: int,
    low_level_every: int,
) -> dict:
    """A demo file's metadata (:class:`~tandem.data.demos.DemoWriter`): the env config, each
    skill's checkpoint hash (from ``skills/NAME``), the labelling expert's mode, the task, the
    seed, the commit and the observation sizes."""
    probe = Executor(library, n_objects=objects, num_envs=1)
    return {
        "env_config": to_dict(probe.cfg),
        "skill_checkpoints": skill_hashes(skills, library.skills),
        "mode": mode.value,
        "n_objects": objects,
        "layouts": layouts,
        "seed": seed,
        "code_version": git_commit(),
        "window": window,
        "task_obs_dim": task_obs_dim(),
        "omega_dim": registry.omega_dim(),
        "skills": list(registry.skills()),
        "low_level_hz": probe.cfg.policy_hz / low_level_every if low_level_every else 0.0,
    }


def generate(args: GenDemosArgs, library: SkillLibrary | None = None, progress: bool = True) -> dict:
    """Run the expert on ``args.n`` training layouts and append its successful episodes to
    ``args.out`` (HDF5, :mod:`tandem.data.demos`; a rerun resumes the count); returns a summary."""
    mode = Mode(args.mode)
    layouts = resolve_layouts(args.layouts, args.objects)  # also checks --objects
    library = library or SkillLibrary.load(args.skills)
    meta = demo_meta(library, args.skills, mode, args.objects, layouts, args.seed, args.window, args.low_level_every)
    writer = DemoWriter(args.out, meta)
    start_total, t0 = writer.total, time.time()
    bar = tqdm(total=args.n, initial=writer.total, desc="demos", unit="demo", disable=not progress)
    attempts = faults = 0
    # Layouts run in chunks of --num-envs from layout 0, each chunk seeded by its first layout.
    # A resume reruns the chunk that holds the next layout not yet accounted for, from its
    # start, and takes only the layouts from there on: with the same --num-envs, the file ends
    # as an uninterrupted run's would.
    done = writer.next_layout_index
    first = done - done % args.num_envs
    limit = args.max_attempts or 20 * args.n
    while writer.total < args.n and attempts < limit:
        ex = Executor(
            library,
            n_objects=args.objects,
            num_envs=args.num_envs,
            seed=args.seed * 7919 + first,
            window=args.window,
            low_level_every=args.low_level_every,
        )
        lays = task_layouts(ex.scene, "train", args.seed, first, args.num_envs, layouts)
        expert = Expert(ex.scene, expert_config(mode, library), seed=args.seed * 104729 + first)
        results = ex.run(expert, lays, record_decisions=True)
        skip = max(done - first, 0)  # layouts of this chunk the file already accounts for
        kept = [(r, first + i) for i, r in enumerate(results) if i >= skip and keep(r, mode)]
        room = args.n - writer.total
        # Where the file fills up, the layouts after the last demo it takes are not counted:
        # a resume runs them.
        end = kept[room - 1][1] + 1 if len(kept) > room else first + len(results)
        kept = kept[:room]
        tried = end - (first + skip)
        writer.append([r for r, _ in kept], [i for _, i in kept], attempts=tried, next_layout=end)
        attempts += tried
        faults += sum(r.fault for r in results[skip : end - first])
        done = end
        made = writer.total - start_total
        minutes = (time.time() - t0) / 60
        bar.update(len(kept))
        bar.set_postfix(per_min=f"{made / max(minutes, 1e-9):.0f}", success=f"{made / max(attempts, 1):.2f}")
        first += args.num_envs
    bar.close()
    if writer.total < args.n:
        print(
            f"gen-demos: stopped after {attempts} episodes with {writer.total} of {args.n} demos "
            f"(success rate {(writer.total - start_total) / max(attempts, 1):.2f}); rerun to continue"
        )
    minutes = (time.time() - t0) / 60
    return {
        "file": args.out,
        "layouts": layouts,
        "demos": writer.total,
        "attempts": writer.attempts,
        "faults": faults,
        "new_demos": writer.total - start_total,
        "success_rate": writer.total / writer.attempts if writer.attempts else None,
        "minutes": minutes,
        "demos_per_min": (writer.total - start_total) / max(minutes, 1e-9),
    }
