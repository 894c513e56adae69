"""``tandem reproduce``: the whole Table 1 pipeline as stages of resumable ``tandem`` commands.

Stages, in order (``--reuse`` runs only the last four, on the shipped checkpoints):

==============  ====================================================================================
skills          ``tandem train-skill NAME --resume`` for the five skills (:data:`SKILL_RUNS`)
ship            ``tandem ship-skill NAME`` -> ``checkpoints/skills/NAME`` (curve, eval.json)
starts          ``tandem collect-starts``, then bi_pick_place trained on from those states, shipped
demos           ``tandem gen-demos`` parallel, sequential and single-arm, 1 and 2 objects
schedulers      ``tandem train-scheduler ... --resume`` -> ``checkpoints/scheduler/{ours,...}``
baselines       ``tandem train-baseline`` rl-scratch and hrl, 1 and 2 objects (:data:`BASELINE_RUNS`)
ship-baselines  ``tandem ship-baseline`` -> ``checkpoints/baselines/<method>-<K>obj``
eval            ``tandem eval`` per method and object count -> ``results/eval/M_Kobj.json`` + records
videos          one ``tandem eval --video`` episode (seed 0, layout 0) of ours and sequential
gantt           ``tandem plot-schedule`` of the same eval layouts for ours and sequential
report          ``tandem report``: ``results/table1.{md,csv,json}``, bar charts, ``index.html``
==============  ====================================================================================

Every command runs as its own subprocess and is resumable on its own (training takes
``--resume``, ``gen-demos`` appends to its file). ``runs/reproduce/`` holds a done marker per
command (keyed by its exact command line, so a changed flag reruns it) and per stage, and a log
per stage; a rerun skips what is done. Once a stage reruns anything, every later stage reruns
too, since its inputs changed. ``results/reproduce.json`` records the command line, the git
commit and the wall time of every stage and command (a command finished by an earlier run
keeps the wall time that run measured).

A command whose inputs are missing (a method's checkpoint, an eval's records) is skipped with
a message naming the missing path; so is a failed evaluation, and the rest still run; the
training stages stop at the first failure. Either way ``tandem reproduce`` ends non-zero.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from tandem.config import ConfigError, atomic_write_text

# ---------------------------------------------------------------------------------------------
# What the pipeline runs. The flags are those of the shipped checkpoints' own config.json
# ("command"); the minutes are what each took on the 2-core machine (for the ETA only).
# ---------------------------------------------------------------------------------------------

SKILLS = ("push", "rotate", "bi_push", "bi_rotate", "bi_pick_place")
METHODS = ("expert", "expert-sequential", "ours", "sequential", "single-arm", "hrl", "rl-scratch", "do-nothing")
"""Every method ``tandem reproduce`` evaluates (``--methods`` picks a subset)."""
TIME_LIMITS = {1: 10.0, 2: 20.0}
"""Episode time limits (s), as ``tandem.task.executor.TIME_LIMITS``: the Gantt charts' x range."""


@dataclass(frozen=True)
class SkillRun:
    """One skill's PPO training run."""

    name: str
    flags: tuple[str, ...]
    """``tandem train-skill NAME`` flags beyond ``--resume``."""
    minutes: float


SKILL_RUNS = (
    SkillRun("push", (), 37.4),
    SkillRun("rotate", (), 14.8),
    SkillRun("bi_push", (), 10.7),
    SkillRun("bi_rotate", (), 10.5),
    SkillRun("bi_pick_place", ("--ppo.total-steps", "6000000"), 45.0),
)
SHIP_MINUTES = 1.5
"""``ship-skill`` evaluates 500 episodes."""
START_BANK = "runs/skills/bi_pick_place/start_bank.npz"
"""bi_pick_place's second phase starts half its episodes from task states where the expert,
with the skills of the first phase, started it (``tandem collect-starts``)."""
START_BANK_STEPS = (
    ("collect-starts", "--skills", "checkpoints/skills", "--out", START_BANK),
    (
        "train-skill",
        "bi_pick_place",
        "--resume",
        "--start-bank",
        START_BANK,
        "--ppo.total-steps",
        "9000000",
        "--ppo.min-steps",
        "7000000",
    ),
    ("ship-skill", "bi_pick_place"),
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
    DemoRun("parallel", 2, 500, 5.8),
    DemoRun("sequential", 1, 1000, 1.3),
    DemoRun("sequential", 2, 300, 4.0),
    DemoRun("single-arm", 1, 1000, 1.3),  # not shipped yet: counts as for ours
    DemoRun("single-arm", 2, 500, 5.8),
)

SCHEDULER_DEMOS = {"ours": "parallel", "sequential": "sequential", "single-arm": "single-arm"}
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
    """Shipped directory (as ``tandem.baselines.registry.checkpoint_dir``), with training_curve.png."""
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
        ship=("ship-baseline", method, "--objects", str(k)),
        checkpoint=f"checkpoints/baselines/{method}-{k}obj",
        minutes=60.0,
    )
    for method in ("rl-scratch", "hrl")
    for k in (1, 2)
)
# ----

EVAL_S_PER_EPISODE_OBJECT = 0.1
"""Rough eval cost (s) per episode and object, batched 100 envs at a time, for the ETA."""
GANTT_LAYOUTS = 3
VIDEO_METHODS = ("ours", "sequential")


@dataclass
class ReproduceArgs:
    """Reproduce Table 1: train everything from scratch, or with --reuse evaluate the shipped checkpoints."""

    reuse: bool = False
    """Skip training (skills, demos, schedulers, baselines): evaluate the shipped checkpoints only."""
    episodes: int = 100
    """Evaluation episodes (layouts) per seed."""
    seeds: int = 3
    """Evaluation seeds."""
    methods: tuple[str, ...] = METHODS
    """Methods to train and evaluate (a subset of the default)."""
    out: str = "results"
    """Results directory: eval/, videos/, gantt/, plots/, table1.*, index.html, reproduce.json."""
    state_dir: str = "runs/reproduce"
    """Done markers and per-stage logs."""
    dry_run: bool = False
    """Print the stages and commands (and which are done) without running anything."""

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError(f"--methods {list(self.methods)!r}: accepted a non-empty subset of {list(METHODS)}")
        if self.episodes < 1 or self.seeds < 1:
            raise ConfigError(f"--episodes {self.episodes} --seeds {self.seeds}: accepted >= 1 each")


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
    always: bool = False
    """Run on every call (no done marker): cheap and must see the latest inputs."""


def required_checkpoints(method: str, objects: int) -> tuple[str, ...]:
    """The files ``tandem eval --method METHOD --objects OBJECTS`` loads."""
    paths = [f"checkpoints/skills/{s}/policy.safetensors" for s in SKILLS]
    if method in SCHEDULER_DEMOS:
        paths.append(f"checkpoints/scheduler/{method}/model.safetensors")
    paths += [b.policy for b in BASELINE_RUNS if b.method == method and b.objects == objects]
    return tuple(paths)


def _training_stages(methods: list[str]) -> list[Stage]:
    """Skills, their shipping, demos, schedulers and baselines for ``methods``."""
    skill_steps = [
        Step(
            ("train-skill", s.name, "--resume", *s.flags),
            s.minutes * 60,
            outputs=(f"runs/skills/{s.name}/policy.safetensors",),
        )
        for s in SKILL_RUNS
    ]
    ship_steps = [
        Step(("ship-skill", s), SHIP_MINUTES * 60, outputs=(f"checkpoints/skills/{s}/policy.safetensors",))
        for s in SKILLS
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
    ]
    stages = [
        Stage("skills", "train the five skills with PPO", tuple(skill_steps)),
        Stage("ship", "ship the skills to checkpoints/skills", tuple(ship_steps)),
        Stage("starts", "bi_pick_place again, half from recorded task states", tuple(bank_steps)),
        Stage("demos", "generate expert demonstrations", tuple(demo_steps)),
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
        for k in (1, 2):
            stem = f"{out}/eval/{m}_{k}obj"
            argv = (*_eval_argv(m, k, args.episodes, args.seeds), "--json", f"{stem}.json")
            argv += ("--records", f"{stem}_records.jsonl")
            est = args.episodes * args.seeds * k * EVAL_S_PER_EPISODE_OBJECT
            outputs = (f"{stem}.json", f"{stem}_records.jsonl")
            evals.append(Step(argv, est, needs=required_checkpoints(m, k), outputs=outputs))
    for m in (m for m in VIDEO_METHODS if m in methods):
        for k in (1, 2):
            # One episode, seed 0: layout 0 of the evaluation above; its schedule chart lands beside the MP4.
            argv = (*_eval_argv(m, k, 1, 1), "--num-envs", "1", "--video", f"{out}/videos")
            argv += ("--json", f"{out}/videos/{m}_obj{k}_seed0.json")
            outputs = (f"{out}/videos/{m}_obj{k}_seed0.mp4",)
            videos.append(Step(argv, 30.0 * k, needs=required_checkpoints(m, k), outputs=outputs))
            records = f"{out}/eval/{m}_{k}obj_records.jsonl"
            argv = ("plot-schedule", records, "--out", f"{out}/gantt/{m}_{k}obj", "--first", str(GANTT_LAYOUTS))
            argv += ("--time-limit", str(TIME_LIMITS[k]))
            gantt.append(Step(argv, 5.0, needs=(records,), outputs=(f"{out}/gantt/{m}_{k}obj/seed0_layout0.png",)))
    stages = [
        Stage("eval", "evaluate every method on held-out layouts", tuple(evals), keep_going=True),
        Stage("videos", "rollout videos of seed 0, layout 0", tuple(videos), keep_going=True),
        Stage("gantt", "schedule charts of the same eval layouts", tuple(gantt), keep_going=True),
    ]
    return [s for s in stages if s.steps]


def build_stages(args: ReproduceArgs, command: str, commit: str) -> list[Stage]:
    """The stages ``args`` asks for, in order; the report names ``command`` and ``commit``."""
    methods = [m for m in METHODS if m in args.methods]
    stages = [] if args.reuse else _training_stages(methods)
    stages += _evaluation_stages(methods, args)
    report = Step(("report", "--out", args.out, "--command", command, "--commit", commit), 20.0)
    stages.append(Stage("report", "Table 1, bar charts and index.html", (report,), always=True))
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


def _step_done(state: Path, stage: Stage, step: Step) -> dict | None:
    marker = _read_json(_step_marker(state, stage, step))
    if marker is None or marker.get("command") != step.command:
        return None
    return marker if all(Path(p).exists() for p in step.outputs) else None


def _stage_done(state: Path, stage: Stage) -> bool:
    marker = _read_json(state / f"{stage.name}.done")
    if stage.always or marker is None or marker.get("commands") != [s.command for s in stage.steps]:
        return False
    return all(_step_done(state, stage, s) for s in stage.steps)


@dataclass
class Planned:
    """A stage with, per step, whether it runs and what an earlier run recorded."""

    stage: Stage
    skip_stage: bool
    runs: list[bool]
    previous: list[dict | None]


def plan(stages: list[Stage], state: Path) -> list[Planned]:
    """What a run would do: a stage whose marker holds is skipped, unless an earlier stage reruns."""
    out, upstream_ran = [], False
    for stage in stages:
        skip = not upstream_ran and _stage_done(state, stage)
        fresh = upstream_ran or stage.always
        previous = [None if fresh else _step_done(state, stage, s) for s in stage.steps]
        runs = [not skip and p is None for p in previous]
        upstream_ran = upstream_ran or any(runs)
        out.append(Planned(stage, skip, runs, previous))
    return out


def missing_inputs(planned: list[Planned]) -> dict[str, list[str]]:
    """Command -> its needed paths that neither exist nor come from an earlier command of the plan."""
    made: set[str] = set()
    missing = {}
    for p in planned:
        for step, runs in zip(p.stage.steps, p.runs, strict=True):
            if runs:
                lacking = [n for n in step.needs if n not in made and not Path(n).exists()]
                if lacking:
                    missing[step.command] = lacking
                made.update(step.outputs)
    return missing


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------

Runner = Callable[[tuple[str, ...], Path], int]
"""(tandem argv, log file) -> exit status."""


def run_subprocess(argv: tuple[str, ...], log: Path) -> int:
    """Run ``tandem ARGV`` as a subprocess (this Python), appending its output to ``log``."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    with log.open("a") as f:
        f.write(f"\n$ {shlex.join(('tandem', *argv))}\n")
        f.flush()
        return subprocess.run(
            [sys.executable, "-m", "tandem.cli", *argv], stdout=f, stderr=subprocess.STDOUT, env=env
        ).returncode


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


def _run_stage(p: Planned, state: Path, runner: Runner, bar: tqdm, problems: list[str]) -> tuple[dict, bool]:
    """Run a planned stage's commands; returns its record for reproduce.json and whether to stop."""
    stage = p.stage
    log = state / f"{stage.name}.log"
    steps: list[dict] = []
    stop, complete = False, True
    for step, runs, prev in zip(stage.steps, p.runs, p.previous, strict=True):
        entry = {"command": step.command, "status": "done earlier", "wall_s": (prev or {}).get("wall_s", 0.0)}
        steps.append(entry)
        if not runs:
            continue
        if stop:
            entry.update(status="not reached", wall_s=0.0)
            continue
        lacking = [n for n in step.needs if not Path(n).exists()]
        if lacking:
            entry.update(status=f"skipped: missing {', '.join(lacking)}", wall_s=0.0)
            problem = f"{stage.name}: skipped `{step.command}`: missing {', '.join(lacking)}"
        else:
            t0 = time.perf_counter()
            rc = runner(step.argv, log)
            entry.update(status="ran" if rc == 0 else f"failed (exit {rc})", wall_s=round(time.perf_counter() - t0, 2))
            problem = f"{stage.name}: `{step.command}` failed (exit {rc}); its output is in {log}"
        bar.update(round(step.estimate_s))
        if entry["status"] == "ran":
            marker = {"command": step.command, "wall_s": entry["wall_s"], "finished": _now()}
            atomic_write_text(_step_marker(state, stage, step), json.dumps(marker) + "\n")
            continue
        complete = False
        problems.append(problem)
        tqdm.write(problem, file=sys.stderr)
        stop = not stage.keep_going
    record = {"name": stage.name, "title": stage.title, "log": str(log), "steps": steps}
    record["wall_s"] = round(sum(e["wall_s"] for e in steps), 2)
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
    state = Path(args.state_dir)
    planned = plan(build_stages(args, command, commit), state)
    missing = missing_inputs(planned)
    mode = "reuse" if args.reuse else "scratch"
    if args.dry_run:
        print(f"{command}: {mode}, {len(planned)} stages, commit {commit}")
        print(describe(planned, missing))
        problems = [f"`{cmd}` would be skipped: missing {', '.join(paths)}" for cmd, paths in missing.items()]
        return {"ok": not missing, "dry_run": True, "problems": problems}
    for cmd, paths in missing.items():
        print(f"will skip `{cmd}`: missing {', '.join(paths)}", file=sys.stderr)
    state.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": command,
        "git_commit": commit,
        "mode": mode,
        "episodes": args.episodes,
        "seeds": args.seeds,
        "methods": list(args.methods),
        "started": _now(),
        "finished": None,
        "wall_s": 0.0,
        "ok": None,
        "problems": [],
        "stages": [],
    }
    out_json = Path(args.out) / "reproduce.json"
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
            record, stop = _run_stage(p, state, runner, bar, summary["problems"])
            summary["stages"].append(record)
            summary["wall_s"] = round(time.perf_counter() - t_start, 2)
            atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    finally:
        bar.close()
        summary["wall_s"] = round(time.perf_counter() - t_start, 2)
        summary["finished"] = _now()
        summary["ok"] = not summary["problems"] and all(s["status"].startswith("done") for s in summary["stages"])
        atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    return summary
