"""``tandem reproduce``: the whole Table 1 pipeline (``--task table1``) or the staging-slot
task's (``--task slots``, :mod:`tandem.results.reproduce_slots`) as stages of resumable
``tandem`` commands.

Every command runs in one tree (``--root``): with ``--reuse`` the repository, so that the
shipped checkpoints are evaluated; from scratch ``runs/reproduce/<task>``, so that the run
trains, ships and evaluates checkpoints of its own beside the shipped ones and never over
them (its results, ``reproduce.json`` included, land in ``<root>/results``). ``--skills`` and
``--stages`` run a part: ``tandem reproduce --task slots --skills bi_push --stages skills ship``
replays one skill's chain of stages and ships it into the tree.

Table 1's stages, in order (``--reuse`` runs only the last four, on the shipped checkpoints):

==============  ====================================================================================
skills          ``tandem train-skill NAME --resume`` for the five skills (:data:`SKILL_RUNS`)
ship            ``tandem ship-skill NAME`` -> ``checkpoints/skills/NAME`` (curve, eval.json)
starts          ``tandem collect-starts``, then bi_pick_place trained on from those states, shipped
demos           ``tandem gen-demos`` parallel, sequential and single-arm, 1 and 2 objects
schedulers      ``tandem train-scheduler ... --resume`` -> ``checkpoints/scheduler/{ours,...}``
baselines       ``tandem train-baseline`` rl-scratch and hrl, 1 and 2 objects (:data:`BASELINE_RUNS`)
ship-baselines  ``tandem ship-baseline`` -> ``checkpoints/baselines/<method>-<K>obj``
eval            ``tandem eval`` per method, object count and two-object layout distribution ->
                ``results/eval/M_Kobj.json`` (default layouts), ``M_2obj_sides.json`` + records
videos          one ``tandem eval --video`` episode (seed 0, layout 0) of ours and sequential
gantt           ``tandem plot-schedule`` of the same eval layouts for ours and sequential
robustness      ``tandem robustness``: ours, sequential, expert under each perturbation -> ``results/robustness/``
report          ``tandem report``: ``results/table1.{md,csv,json}``, bar charts, ``index.html``
==============  ====================================================================================

Every command runs as its own subprocess and is resumable on its own (training takes
``--resume``, ``gen-demos`` appends to its file). ``runs/reproduce/`` holds a done marker per
command (keyed by its exact command line, so a changed flag reruns it) and per stage, and a log
per stage; a rerun skips what is done. Once a stage reruns anything, every later stage reruns
too, since its inputs changed. ``<out>/reproduce.json`` records the command line, the git
commit and the wall time and CPU seconds (of the command's processes) of every stage and
command (a command finished by an earlier run keeps what that run measured).

A command whose inputs are missing (a method's checkpoint, an eval's records) is skipped with
a message naming the missing path; so is a failed evaluation, and the rest still run; the
training stages stop at the first failure. Either way ``tandem reproduce`` ends non-zero.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shlex
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from tqdm import tqdm

from tandem import numerics
from tandem.baselines import registry as baselines
from tandem.config import ConfigError, atomic_write_text
from tandem.eval import methods as method_registry
from tandem.results.robustness import METHODS as ROBUSTNESS_METHODS
from tandem.results.robustness import PERTURBATIONS
from tandem.skills import registry as skill_registry
from tandem.task.layouts import LAYOUTS, default_layouts
from tandem.task.spec import time_limit
from tandem.util import REPO

# ---------------------------------------------------------------------------------------------
# What the pipeline runs. The flags are those of the shipped checkpoints' own config.json
# ("command"); the minutes are what each took on the 2-core machine (for the ETA only).
# ---------------------------------------------------------------------------------------------

SKILLS = skill_registry.learned()
METHODS = method_registry.table_methods()
"""Every method ``tandem reproduce`` evaluates (``--methods`` picks a subset): Table 1's rows."""
OBJECTS = tuple(sorted(LAYOUTS))
"""The task variants of Table 1."""


@dataclass(frozen=True)
class SkillRun:
    """One skill's PPO training run."""

    name: str
    flags: tuple[str, ...]
    """``tandem train-skill NAME`` flags beyond ``--resume``."""
    minutes: float


SKILL_RUNS = (
    SkillRun("push", ("--ppo.total-steps", "7500000", "--ppo.min-steps", "6000000"), 55.0),
    SkillRun("rotate", ("--ppo.total-steps", "3000000", "--ppo.min-steps", "2100000"), 20.0),
    SkillRun("bi_push", (), 10.7),
    SkillRun("bi_rotate", (), 10.5),
    SkillRun("bi_pick_place", ("--ppo.total-steps", "6000000"), 45.0),
)
"""The shipped skills' final step budgets (their config.json commands). Their earlier stages
ran under code this tree no longer has (the bin was resized after them), so each trains here in
one run to its shipped budget; the slot library's chains are replayed stage by stage instead
(``--task slots``)."""
SHIP_MINUTES = 1.5
"""``ship-skill`` evaluates 500 episodes."""
START_BANK = "runs/skills/bi_pick_place/start_bank.npz"
"""bi_pick_place's second phase starts half its episodes from task states where the expert,
with the skills of the first phase, started it (``tandem collect-starts``)."""
START_BANK_STEPS = (
    ("collect-starts", "--skills", "checkpoints/skills", "--out", START_BANK, "--resume"),
    (
        "train-skill",
        "bi_pick_place",
        "--resume",
        "--start-bank",
        START_BANK,
        "--ppo.total-steps",
        "9000000",
        "--ppo.min-steps",
        "8000000",
    ),
    ("ship-skill", "bi_pick_place", "--overwrite"),  # over the one the ship stage shipped
)
START_BANK_MINUTES = (3.0, 15.0, SHIP_MINUTES)


@dataclass(frozen=True)
class DemoRun:
    """One ``tandem gen-demos`` file."""

    mode: str
    objects: int
    n: int
    minutes: float

    @property
    def path(self) -> str:
        return f"runs/demos/{self.mode.replace('-', '_')}_{self.objects}obj.hdf5"


DEMO_RUNS = (
    DemoRun("parallel", 1, 1000, 1.3),
    DemoRun("parallel", 2, 1000, 11.6),
    DemoRun("sequential", 1, 1000, 1.3),
    DemoRun("sequential", 2, 1000, 13.3),
    DemoRun("single-arm", 1, 1000, 1.3),
    DemoRun("single-arm", 2, 500, 5.8),
)
"""As many demos as the shipped schedulers were trained on (their config.json ``data``)."""

SCHEDULER_DEMOS = {m: method_registry.get(m).demos for m in METHODS if method_registry.get(m).demos}
"""Transformer-scheduler method -> the expert mode of its demos."""
SCHEDULER_MINUTES = 3.0


@dataclass(frozen=True)
class BaselineRun:
    """One RL baseline: its training and shipping commands, and where ``tandem eval`` finds it."""

    method: str
    objects: int
    train: tuple[str, ...]
    """``tandem`` argv that trains it (into ``runs/baselines/<method>-<K>obj``)."""
    ship: tuple[str, ...]
    """``tandem`` argv that copies the run to ``checkpoint`` with its curve and eval."""
    checkpoint: str
    """Shipped directory (as ``tandem.baselines.checkpoint.checkpoint_dir``), with training_curve.png."""
    minutes: float

    @property
    def policy(self) -> str:
        return f"{self.checkpoint}/policy.safetensors"


# ---- RL baselines: `tandem train-baseline` / `ship-baseline` are still being written; edit here.
BASELINE_RUNS = tuple(
    BaselineRun(
        method,
        k,
        train=("train-baseline", method, "--objects", str(k), "--resume"),
        ship=("ship-baseline", method, "--objects", str(k), "--overwrite"),
        checkpoint=baselines.get(method).checkpoint(k).as_posix(),
        minutes=60.0,
    )
    for method in (m for m in METHODS if m in baselines.names())
    for k in OBJECTS
)
# ----

EVAL_S_PER_EPISODE_OBJECT = 0.1
"""Rough eval cost (s) per episode and object, batched 100 envs at a time, for the ETA."""
GANTT_LAYOUTS = 3
VIDEO_METHODS = tuple(m for m in METHODS if method_registry.get(m).video)


TASKS = ("table1", "slots", "approach")
SCRATCH_ROOT = "runs/reproduce"
"""A from-scratch run's tree: ``runs/reproduce/<task>``."""


@dataclass
class ReproduceArgs:
    """Reproduce Table 1 or the slot task: train everything from scratch into a tree of its own,
    or with --reuse evaluate the shipped checkpoints."""

    task: Literal["table1", "slots", "approach"] = "table1"
    """table1: the paper's Table 1 (checkpoints/skills, scheduler, baselines). slots: the
    staging-slot task of issue 15, its skills replayed stage by stage from their stages.json
    (tandem.results.reproduce_slots); it evaluates its own three tasks, so --layouts and
    --robustness apply to table1 only. approach: the slot task on the candidate library of
    docs/experiments/approach.md (checkpoints/candidates/; its bi_rotate's chain, the slot
    recipe's other skills)."""
    reuse: bool = False
    """Skip training (skills, demos, schedulers, baselines): evaluate the shipped checkpoints only."""
    episodes: int = 100
    """Evaluation episodes (layouts) per seed."""
    seeds: int = 3
    """Evaluation seeds."""
    methods: tuple[str, ...] = METHODS
    """Methods to train and evaluate (a subset of the default)."""
    layouts: tuple[str, ...] = LAYOUTS[2]
    """Two-object layout distributions to evaluate, each its own row of Table 1 (one object has
    one distribution)."""
    out: str = "results"
    """Results directory, inside --root: eval/, videos/, gantt/, plots/, table1.*, index.html,
    reproduce.json (slots: issue15/)."""
    root: str | None = None
    """The tree every command runs in: the runs/, checkpoints/ and results it writes land under
    it. Default: the repository (.) with --reuse; runs/reproduce/<task> from scratch, so that a
    from-scratch run trains and evaluates its own checkpoints and never overwrites the shipped ones."""
    state_dir: str | None = None
    """Done markers and per-stage logs (default <root>/runs/reproduce/state-<task>-<reuse|scratch>)."""
    skills: tuple[str, ...] = ()
    """Train and ship only these skills (default all); e.g. one skill's whole chain. Not with
    --reuse, which trains nothing."""
    stages: tuple[str, ...] = ()
    """Run only these stages, in pipeline order (default all): e.g. skills ship."""
    dry_run: bool = False
    """Print the stages and commands (and which are done) without running anything."""
    robustness: bool = True
    """Also evaluate ours, sequential and the expert under each perturbation (`tandem robustness`)."""
    jobs: int = 1
    """Commands of an evaluation or demonstration stage run at once (and `tandem robustness
    --jobs`); training stages run one command at a time. The results do not depend on it. On 2 cores two
    evaluations at once took 0.62 of the time of one after the other."""

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError(f"--methods {list(self.methods)!r}: accepted a non-empty subset of {list(METHODS)}")
        bad = [name for name in self.layouts if name not in LAYOUTS[2]]
        if bad or not self.layouts:
            raise ConfigError(f"--layouts {list(self.layouts)!r}: accepted a non-empty subset of {list(LAYOUTS[2])}")
        if self.task != "table1" and tuple(self.layouts) != tuple(LAYOUTS[2]):
            raise ConfigError(
                f"--layouts {list(self.layouts)!r} with --task {self.task}: accepted with --task table1 only "
                "(the slot task evaluates both two-object distributions)"
            )
        if self.jobs < 1:
            raise ConfigError(f"--jobs {self.jobs}: accepted an integer >= 1")
        if self.episodes < 1 or self.seeds < 1:
            raise ConfigError(f"--episodes {self.episodes} --seeds {self.seeds}: accepted >= 1 each")
        bad = [s for s in self.skills if s not in SKILLS]
        if bad:
            raise ConfigError(f"--skills {list(self.skills)!r}: accepted a subset of {list(SKILLS)}")
        if self.task not in TASKS:
            raise ConfigError(f"--task {self.task!r}: accepted one of {list(TASKS)}")
        if self.skills and self.reuse:
            raise ConfigError(
                f"--skills {list(self.skills)!r} with --reuse: accepted without --reuse (it trains nothing)"
            )
        if self.reuse and self.root is not None and not (Path(self.root) / "checkpoints").is_dir():
            raise ConfigError(
                f"--root {self.root!r} with --reuse holds no checkpoints/ folder: accepted a tree that a from-scratch "
                "run made (or the repository, the default)"
            )
        if not self.reuse and not self.dry_run and self.tree.resolve() == REPO:
            raise ConfigError(
                f"--root {self.root!r} from scratch in the repository: accepted another directory "
                "(a from-scratch run would write over the shipped checkpoints)"
            )

    @property
    def tree(self) -> Path:
        """The directory the commands run in."""
        if self.root is not None:
            return Path(self.root)
        return Path(".") if self.reuse else Path(SCRATCH_ROOT) / self.task

    @property
    def state(self) -> Path:
        """The done markers' directory."""
        if self.state_dir is not None:
            return Path(self.state_dir)
        return self.tree / SCRATCH_ROOT / f"state-{self.task}-{'reuse' if self.reuse else 'scratch'}"


@dataclass(frozen=True)
class Step:
    """One ``tandem`` command of a stage."""

    argv: tuple[str, ...]
    """Arguments of ``tandem``, the subcommand first."""
    estimate_s: float
    """Rough duration on the 2-core machine, for the ETA."""
    needs: tuple[str, ...] = ()
    """Paths it reads that must exist when it starts (checkpoints, records)."""
    outputs: tuple[str, ...] = ()
    """Paths it writes: its done marker counts only while they all exist."""

    @property
    def command(self) -> str:
        return shlex.join(("tandem", *self.argv))

    @property
    def key(self) -> str:
        return hashlib.sha1(self.command.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class Stage:
    """A named list of commands; done when all are."""

    name: str
    title: str
    steps: tuple[Step, ...]
    keep_going: bool = False
    """After a failed or skipped command, still run the rest (independent evaluations)."""
    concurrent: bool = False
    """Its commands read nothing another of them writes (the demo files of the experts), so
    with --jobs they run at once, as a ``keep_going`` stage's do."""
    always: bool = False
    """Run on every call (no done marker): cheap and must see the latest inputs."""


def required_checkpoints(method: str, objects: int) -> tuple[str, ...]:
    """The files ``tandem eval --method METHOD --objects OBJECTS`` loads."""
    paths = [f"checkpoints/skills/{s}/policy.safetensors" for s in SKILLS]
    if method in SCHEDULER_DEMOS:
        paths.append(f"checkpoints/scheduler/{method}/model.safetensors")
    paths += [b.policy for b in BASELINE_RUNS if b.method == method and b.objects == objects]
    return tuple(paths)


def _training_stages(methods: list[str], skills: tuple[str, ...] = ()) -> list[Stage]:
    """Skills (``skills``, default all), their shipping, demos, schedulers and baselines for ``methods``."""
    skills = skills or SKILLS
    skill_steps = [
        Step(
            ("train-skill", s.name, "--resume", *s.flags),
            s.minutes * 60,
            outputs=(f"runs/skills/{s.name}/policy.safetensors",),
        )
        for s in SKILL_RUNS
        if s.name in skills
    ]
    ship_steps = [
        Step(
            ("ship-skill", s, "--overwrite"), SHIP_MINUTES * 60, outputs=(f"checkpoints/skills/{s}/policy.safetensors",)
        )
        for s in SKILLS
        if s in skills
    ]
    schedulers = [m for m in methods if m in SCHEDULER_DEMOS]
    demos = [d for d in DEMO_RUNS if d.mode in {SCHEDULER_DEMOS[m] for m in schedulers}]
    demo_steps = [
        Step(
            ("gen-demos", "--objects", str(d.objects), "--n", str(d.n), "--mode", d.mode, "--out", d.path),
            d.minutes * 60,
            outputs=(d.path,),
        )
        for d in demos
    ]
    scheduler_steps = []
    for m in schedulers:
        data = [d.path for d in demos if d.mode == SCHEDULER_DEMOS[m]]
        out = f"checkpoints/scheduler/{m}"
        argv = ("train-scheduler", "--data", *data, "--out", out, "--resume")
        scheduler_steps.append(Step(argv, SCHEDULER_MINUTES * 60, outputs=(f"{out}/model.safetensors",)))
    baselines = [b for b in BASELINE_RUNS if b.method in methods]
    baseline_steps = [Step(b.train, b.minutes * 60) for b in baselines]
    baseline_ship_steps = [Step(b.ship, SHIP_MINUTES * 60, outputs=(b.policy,)) for b in baselines]
    bank_steps = [
        Step(argv, minutes * 60, outputs=(START_BANK,) if argv[0] == "collect-starts" else ())
        for argv, minutes in zip(START_BANK_STEPS, START_BANK_MINUTES, strict=True)
        if "bi_pick_place" in skills
    ]
    stages = [
        Stage("skills", "train the five skills with PPO", tuple(skill_steps)),
        Stage("ship", "ship the skills to checkpoints/skills", tuple(ship_steps)),
        Stage("starts", "bi_pick_place again, half from recorded task states", tuple(bank_steps)),
        Stage("demos", "generate expert demonstrations", tuple(demo_steps), concurrent=True),
        Stage("schedulers", "train the Transformer schedulers by behaviour cloning", tuple(scheduler_steps)),
        Stage("baselines", "train the RL baselines", tuple(baseline_steps)),
        Stage("ship-baselines", "ship the RL baselines to checkpoints/baselines", tuple(baseline_ship_steps)),
    ]
    return [s for s in stages if s.steps]


def _eval_argv(method: str, objects: int, episodes: int, seeds: int) -> tuple[str, ...]:
    return ("eval", "--method", method, "--objects", str(objects), "--episodes", str(episodes), "--seeds", str(seeds))


def _evaluation_stages(methods: list[str], args: ReproduceArgs) -> list[Stage]:
    """Evaluations, the videos and Gantt charts of ours and sequential."""
    out = args.out
    evals, videos, gantt = [], [], []
    for m in methods:
        for k, layouts in [(1, default_layouts(1)), *((2, name) for name in LAYOUTS[2] if name in args.layouts)]:
            # The default distribution keeps the command and file names it had before they were named.
            default = layouts == default_layouts(k)
            stem = f"{out}/eval/{m}_{k}obj" + ("" if default else f"_{layouts}")
            argv = _eval_argv(m, k, args.episodes, args.seeds) + (() if default else ("--layouts", layouts))
            argv += ("--json", f"{stem}.json", "--records", f"{stem}_records.jsonl")
            est = args.episodes * args.seeds * k * EVAL_S_PER_EPISODE_OBJECT
            outputs = (f"{stem}.json", f"{stem}_records.jsonl")
            evals.append(Step(argv, est, needs=required_checkpoints(m, k), outputs=outputs))
    for m in (m for m in VIDEO_METHODS if m in methods):
        for k in OBJECTS:
            # One episode, seed 0: layout 0 of the evaluation above (default layouts); its schedule
            # chart lands beside the MP4.
            argv = (*_eval_argv(m, k, 1, 1), "--num-envs", "1", "--video", f"{out}/videos")
            argv += ("--json", f"{out}/videos/{m}_obj{k}_seed0.json")
            outputs = (f"{out}/videos/{m}_obj{k}_seed0.mp4",)
            videos.append(Step(argv, 30.0 * k, needs=required_checkpoints(m, k), outputs=outputs))
            if k == 2 and default_layouts(2) not in args.layouts:
                continue  # the charts draw the default distribution's evaluation, not run here
            records = f"{out}/eval/{m}_{k}obj_records.jsonl"
            argv = ("plot-schedule", records, "--out", f"{out}/gantt/{m}_{k}obj", "--first", str(GANTT_LAYOUTS))
            argv += ("--time-limit", str(time_limit(k)))
            gantt.append(Step(argv, 5.0, needs=(records,), outputs=(f"{out}/gantt/{m}_{k}obj/seed0_layout0.png",)))
    robust = []
    robust_methods = [m for m in ROBUSTNESS_METHODS if m in methods]
    if args.robustness and robust_methods:
        argv = ("robustness", "--out", out, "--episodes", str(args.episodes), "--seeds", str(args.seeds))
        argv += ("--methods", *robust_methods) + (("--jobs", str(args.jobs)) if args.jobs > 1 else ())
        est = args.episodes * args.seeds * 3 * EVAL_S_PER_EPISODE_OBJECT * len(PERTURBATIONS) * len(robust_methods)
        needs = tuple(dict.fromkeys(p for m in robust_methods for k in (1, 2) for p in required_checkpoints(m, k)))
        robust.append(Step(argv, est, needs=needs, outputs=(f"{out}/robustness.md",)))
    stages = [
        Stage("eval", "evaluate every method on held-out layouts", tuple(evals), keep_going=True),
        Stage("videos", "rollout videos of seed 0, layout 0", tuple(videos), keep_going=True),
        Stage("gantt", "schedule charts of the same eval layouts", tuple(gantt), keep_going=True),
        Stage("robustness", "ours, sequential and the expert under perturbations", tuple(robust), keep_going=True),
    ]
    return [s for s in stages if s.steps]


def _slot_stages(args: ReproduceArgs, methods: list[str]) -> list[Stage]:
    """The slot task's stages (tandem.results.reproduce_slots), for the recipe ``args.task`` names."""
    from tandem.results import reproduce_slots as slots

    recipe = slots.RECIPES[args.task]
    stages = []
    if not args.reuse:
        train, ship = slots.skill_steps(Step, args.skills, recipe)
        demos, schedulers = slots.demo_and_scheduler_steps(Step, methods, recipe)
        baselines, ship_baselines = slots.baseline_steps(Step, methods, recipe)
        stages += [
            Stage("skills", "replay each slot skill's chain of training stages", tuple(train)),
            Stage("ship", f"ship the skills of {recipe.library} (into the libraries it links to)", tuple(ship)),
            Stage("demos", "generate the slot task's expert demonstrations", tuple(demos), concurrent=True),
            Stage("schedulers", f"train the schedulers into {recipe.schedulers}", tuple(schedulers)),
            Stage("baselines", f"train hrl on {recipe.library}", tuple(baselines)),
            Stage("ship-baselines", f"ship hrl to {Path(recipe.hrl).parent}", tuple(ship_baselines)),
        ]
    evals = slots.eval_steps(Step, methods, args.out, args.episodes, args.seeds, recipe)
    stages.append(Stage("eval", "evaluate every method on the slot task's held-out layouts", tuple(evals), True))
    gantt = slots.gantt_steps(Step, methods, args.out, recipe)
    stages.append(Stage("gantt", "schedule charts of ours and sequential on the same layouts", tuple(gantt), True))
    summary = Step(("slot-summary", f"{args.out}/{recipe.results}"), 5.0)
    stages.append(Stage("summary", "the slot table, ED ratios and same-slot pushes", (summary,), always=True))
    return [s for s in stages if s.steps]


def build_stages(args: ReproduceArgs, command: str, commit: str) -> list[Stage]:
    """The stages ``args`` asks for, in order; the report names ``command`` and ``commit``."""
    methods = [m for m in METHODS if m in args.methods]
    if args.task != "table1":
        stages = _slot_stages(args, methods)
    else:
        stages = [] if args.reuse else _training_stages(methods, args.skills)
        stages += _evaluation_stages(methods, args)
        report = Step(("report", "--out", args.out, "--command", command, "--commit", commit), 20.0)
        stages.append(Stage("report", "Table 1, bar charts and index.html", (report,), always=True))
    if args.stages:
        names = [s.name for s in stages]
        bad = [n for n in args.stages if n not in names]
        if bad:
            raise ConfigError(f"--stages {list(args.stages)!r}: accepted a subset of {names}")
        stages = [s for s in stages if s.name in args.stages]
    return stages


# ---------------------------------------------------------------------------------------------
# Markers and the plan
# ---------------------------------------------------------------------------------------------


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _step_marker(state: Path, stage: Stage, step: Step) -> Path:
    return state / "steps" / f"{stage.name}-{step.key}.done"


def _step_done(state: Path, stage: Stage, step: Step, root: Path) -> dict | None:
    marker = _read_json(_step_marker(state, stage, step))
    if marker is None or marker.get("command") != step.command:
        return None
    return marker if all((root / p).exists() for p in step.outputs) else None


def _stage_done(state: Path, stage: Stage, root: Path) -> bool:
    marker = _read_json(state / f"{stage.name}.done")
    if stage.always or marker is None or marker.get("commands") != [s.command for s in stage.steps]:
        return False
    return all(_step_done(state, stage, s, root) for s in stage.steps)


@dataclass
class Planned:
    """A stage with, per step, whether it runs and what an earlier run recorded."""

    stage: Stage
    skip_stage: bool
    runs: list[bool]
    previous: list[dict | None]


def plan(stages: list[Stage], state: Path, root: Path = Path(".")) -> list[Planned]:
    """What a run would do: a stage whose marker holds is skipped, unless an earlier stage
    reruns. Outputs are looked for under ``root``, the tree the commands run in."""
    out, upstream_ran = [], False
    for stage in stages:
        skip = not upstream_ran and _stage_done(state, stage, root)
        fresh = upstream_ran or stage.always
        previous = [None if fresh else _step_done(state, stage, s, root) for s in stage.steps]
        runs = [not skip and p is None for p in previous]
        upstream_ran = upstream_ran or any(runs)
        out.append(Planned(stage, skip, runs, previous))
    return out


def missing_inputs(planned: list[Planned], root: Path = Path(".")) -> dict[str, list[str]]:
    """Command -> its needed paths that neither exist (under ``root``) nor come from an earlier
    command of the plan."""
    made: set[str] = set()
    missing = {}
    for p in planned:
        for step, runs in zip(p.stage.steps, p.runs, strict=True):
            if runs:
                lacking = [n for n in step.needs if n not in made and not (root / n).exists()]
                if lacking:
                    missing[step.command] = lacking
                made.update(step.outputs)
    return missing


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------

Runner = Callable[[tuple[str, ...], Path, Path], "int | tuple[int, float]"]
"""(tandem argv, log file, working directory) -> exit status, or (exit status, the command's
CPU seconds); for a bare status the CPU time is what this process's children used meanwhile,
which counts the others' too while ``--jobs`` runs several at once."""


def run_subprocess(argv: tuple[str, ...], log: Path, cwd: Path = Path(".")) -> tuple[int, float]:
    """Run ``tandem ARGV`` as a subprocess (this Python) in ``cwd``, appending its output to
    ``log``; returns its exit status and CPU seconds (user + system, its own worker processes
    included)."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    cwd.mkdir(parents=True, exist_ok=True)
    with log.open("a") as f:
        f.write(f"\n$ (cd {shlex.quote(str(cwd))} && {shlex.join(('tandem', *argv))})\n")
        f.flush()
        proc = subprocess.Popen(
            [sys.executable, "-m", "tandem.cli", *argv], stdout=f, stderr=subprocess.STDOUT, env=env, cwd=cwd
        )
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        proc.returncode = os.waitstatus_to_exitcode(status)
        return proc.returncode, usage.ru_utime + usage.ru_stime


def _children_cpu_s() -> float:
    """CPU seconds (user + system) used so far by this process's finished children."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def describe(planned: list[Planned], missing: dict[str, list[str]]) -> str:
    """The plan as text: each stage, then each command marked run / done / missing."""
    lines = []
    for i, p in enumerate(planned, 1):
        state = "done" if p.skip_stage else ("run" if any(p.runs) else "done")
        lines.append(f"[{i}/{len(planned)}] {p.stage.name}: {p.stage.title} ({state})")
        for step, runs in zip(p.stage.steps, p.runs, strict=True):
            if step.command in missing:
                lines.append(f"  skip (missing {', '.join(missing[step.command])})  {step.command}")
            else:
                lines.append(f"  {'run ' if runs else 'done'}  {step.command}")
    return "\n".join(lines)


def record_path(args: ReproduceArgs, root: Path) -> Path:
    """Where the run's record goes: ``<root>/<out>/reproduce.json``, for the slot task
    ``<root>/<out>/issue15/reproduce.json`` beside its results (never over Table 1's)."""
    from tandem.results.reproduce_slots import RECIPES

    sub = RECIPES[args.task].results if args.task in RECIPES else ""
    return root / args.out / sub / "reproduce.json"


def _run_step(step: Step, log: Path, root: Path, runner: Runner) -> dict:
    """Run one command (its needed paths checked first); what reproduce.json records of it."""
    lacking = [n for n in step.needs if not (root / n).exists()]
    if lacking:
        return {"status": f"skipped: missing {', '.join(lacking)}", "wall_s": 0.0, "cpu_s": 0.0}
    t0, cpu0 = time.perf_counter(), _children_cpu_s()
    out = runner(step.argv, log, root)
    rc, cpu = out if isinstance(out, tuple) else (out, _children_cpu_s() - cpu0)
    status = "ran" if rc == 0 else f"failed (exit {rc})"
    return {"status": status, "wall_s": round(time.perf_counter() - t0, 2), "cpu_s": round(cpu, 2)}


def _run_concurrently(todo: list[tuple[int, Step]], log: Path, root: Path, runner: Runner, jobs: int, finished) -> None:
    """``_run_step`` of each (index, step) in ``todo``, ``jobs`` at a time, each writing its own
    log, appended to ``log`` as it ends; ``finished(index, result)`` then (in this thread). On
    Ctrl-C or an error the commands not started yet are dropped (the running ones get the
    terminal's SIGINT themselves)."""
    lock = threading.Lock()

    def one(step: Step) -> dict:
        own = log.with_name(f"{log.stem}.{step.key}.log")
        own.unlink(missing_ok=True)
        try:
            return _run_step(step, own, root, runner)
        finally:
            if own.exists():
                with lock, log.open("a") as f:
                    f.write(own.read_text())
                own.unlink()

    pool = ThreadPoolExecutor(jobs)
    try:
        futures = {pool.submit(one, step): i for i, step in todo}
        for f in as_completed(futures):
            finished(futures[f], f.result())
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _run_stage(
    p: Planned, state: Path, root: Path, runner: Runner, bar: tqdm, problems: list[str], jobs: int = 1
) -> tuple[dict, bool]:
    """Run a planned stage's commands in ``root`` (a ``keep_going`` or ``concurrent`` stage's
    ``jobs`` at a time);
    returns its record for reproduce.json and whether to stop."""
    stage = p.stage
    log = state / f"{stage.name}.log"
    steps: list[dict] = []
    todo: list[tuple[int, Step]] = []
    for step, runs, prev in zip(stage.steps, p.runs, p.previous, strict=True):
        prev = prev or {}
        entry = {"command": step.command, "status": "done earlier", "wall_s": prev.get("wall_s", 0.0)}
        entry["cpu_s"] = prev.get("cpu_s", 0.0)
        steps.append(entry)
        if runs:
            todo.append((len(steps) - 1, step))
    stop, complete = False, True

    def finished(i: int, result: dict) -> None:
        nonlocal stop, complete
        step, entry = stage.steps[i], steps[i]
        entry.update(result)
        bar.update(round(step.estimate_s))
        if entry["status"] == "ran":
            marker = {"command": step.command, "wall_s": entry["wall_s"], "cpu_s": entry["cpu_s"], "finished": _now()}
            atomic_write_text(_step_marker(state, stage, step), json.dumps(marker) + "\n")
            return
        complete = False
        if entry["status"].startswith("skipped"):
            problem = f"{stage.name}: skipped `{step.command}`: {entry['status'].removeprefix('skipped: ')}"
        else:
            problem = f"{stage.name}: `{step.command}` {entry['status']}; its output is in {log}"
        problems.append(problem)
        tqdm.write(problem, file=sys.stderr)
        stop = not stage.keep_going

    running = {i for i, _ in todo}
    earlier = sum(e["wall_s"] for j, e in enumerate(steps) if j not in running)
    t0 = time.perf_counter()
    if jobs > 1 and (stage.keep_going or stage.concurrent) and len(todo) > 1:
        _run_concurrently(todo, log, root, runner, jobs, finished)
    else:
        for i, step in todo:
            if stop:
                steps[i].update(status="not reached", wall_s=0.0, cpu_s=0.0)
                continue
            finished(i, _run_step(step, log, root, runner))
    record = {"name": stage.name, "title": stage.title, "log": str(log), "steps": steps}
    # the stage's own clock (commands at once overlap) plus what earlier runs took for the rest
    if todo:
        record["wall_s"] = round(earlier + time.perf_counter() - t0, 2)
    else:  # done earlier: what the run that did it measured
        record["wall_s"] = (_read_json(state / f"{stage.name}.done") or {}).get("wall_s", round(earlier, 2))
    record["cpu_s"] = round(sum(e["cpu_s"] for e in steps), 2)
    record["status"] = "done earlier" if p.skip_stage else ("done" if complete else "incomplete")
    if complete and not p.skip_stage and not stage.always:
        commands = [s.command for s in stage.steps]
        marker = {"commands": commands, "wall_s": record["wall_s"], "finished": _now()}
        atomic_write_text(state / f"{stage.name}.done", json.dumps(marker, indent=2) + "\n")
    return record, stop


def reproduce(
    args: ReproduceArgs,
    command: str,
    commit: str | None = None,
    runner: Runner | None = None,
    progress: bool = True,
) -> dict:
    """Run (or, with ``--dry-run``, print) the plan; returns the summary also written to reproduce.json.

    The summary's ``ok`` is False when any command failed or was skipped for missing inputs;
    ``problems`` then says which and why.
    """
    from tandem.util import git_commit

    commit = commit or git_commit()
    runner = runner or run_subprocess
    state, root = args.state, args.tree
    planned = plan(build_stages(args, command, commit), state, root)
    missing = missing_inputs(planned, root)
    mode = "reuse" if args.reuse else "scratch"
    if args.dry_run:
        print(f"{command}: {args.task}, {mode}, {len(planned)} stages, commit {commit}, in {root}")
        print(describe(planned, missing))
        problems = [f"`{cmd}` would be skipped: missing {', '.join(paths)}" for cmd, paths in missing.items()]
        return {"ok": not missing, "dry_run": True, "problems": problems}
    for cmd, paths in missing.items():
        print(f"will skip `{cmd}`: missing {', '.join(paths)}", file=sys.stderr)
    state.mkdir(parents=True, exist_ok=True)
    root.mkdir(parents=True, exist_ok=True)
    if args.task != "table1" and not args.reuse:
        from tandem.results.reproduce_slots import RECIPES, copy_stages

        copy_stages(root, RECIPES[args.task])
    summary = {
        "command": command,
        "git_commit": commit,
        "environment": numerics.environment(),
        "task": args.task,
        "mode": mode,
        "root": str(root),
        "episodes": args.episodes,
        "seeds": args.seeds,
        "methods": list(args.methods),
        "jobs": args.jobs,
        "started": _now(),
        "finished": None,
        "wall_s": 0.0,
        "ok": None,
        "problems": [],
        "stages": [],
    }
    out_json = record_path(args, root)
    # The bar counts estimated seconds, so its ETA weighs a 40-minute training above a table.
    total = sum(s.estimate_s for p in planned for s, r in zip(p.stage.steps, p.runs, strict=True) if r)
    bar = tqdm(
        total=round(total),
        disable=not progress,
        bar_format="{desc} {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]",
    )
    t_start = time.perf_counter()
    stop = False
    try:
        for i, p in enumerate(planned, 1):
            if stop:
                summary["stages"].append({"name": p.stage.name, "title": p.stage.title, "status": "not reached"})
                continue
            bar.set_description(f"reproduce [{i}/{len(planned)}] {p.stage.name}")
            record, stop = _run_stage(p, state, root, runner, bar, summary["problems"], args.jobs)
            summary["stages"].append(record)
            summary["wall_s"] = round(time.perf_counter() - t_start, 2)
            atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    finally:
        bar.close()
        summary["wall_s"] = round(time.perf_counter() - t_start, 2)
        summary["cpu_s"] = round(sum(s.get("cpu_s", 0.0) for s in summary["stages"]), 2)
        summary["finished"] = _now()
        summary["ok"] = not summary["problems"] and all(s["status"].startswith("done") for s in summary["stages"])
        atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    return summary
