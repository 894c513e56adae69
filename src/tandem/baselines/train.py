"""``tandem train-baseline``: PPO for rl-scratch or hrl through the skills' training loop.

rl-scratch runs :func:`tandem.skills.train.train` (SB3 PPO + VecNormalize on its SkillTask,
CSV log, tqdm bar, atomic checkpoints, ``--resume`` from ``run_dir/resume/``, safetensors + JSON
export), so its run directory has the layout documented there. hrl runs
:func:`tandem.baselines.decision_ppo.train_decisions`, the same machinery with rollouts of whole
executor episodes; in its ``progress.csv`` ``env_steps`` counts decisions (one PPO step is one
decision). Both log the task's success.

Budgets: rl-scratch trains by default for as many env steps as the shipped skill library took
in total (:func:`tandem.baselines.checkpoint.library_env_steps`, 12.8 M when this was written),
the issue's lower bound; hrl for ``HRL_DEFAULT_DECISIONS`` decisions (each baseline's
``default_steps`` in :mod:`tandem.baselines.registry`). ``config.json`` states
the budget and where it came from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from tandem.baselines import registry
from tandem.baselines.checkpoint import run_dir
from tandem.cli_errors import PPO_RUN_FILES, PPO_RUN_MARKERS, check_arg, check_fresh_run
from tandem.config import ConfigError, PPOConfig, to_dict
from tandem.skills import registry as skill_registry
from tandem.task.library import SkillLibrary, library_optional, skill_hashes
from tandem.task.spec import check_objects
from tandem.util import command_line, git_commit

BaselineName = Literal[tuple(registry.names())]  # type: ignore[valid-type]
"""The registered baselines' names (:mod:`tandem.baselines.registry`)."""


@dataclass
class TrainBaselineArgs:
    """Train an RL baseline (rl-scratch or hrl) with PPO; resumable with --resume."""

    name: Annotated[BaselineName, tyro.conf.Positional]
    """Baseline: rl-scratch (flat PPO in end-effector space) or hrl (PPO choosing skills)."""
    objects: int = 1
    """Objects to put in the bin: 1 or 2."""
    run_dir: str | None = None
    """Output directory (default runs/baselines/<name>-<objects>obj)."""
    resume: bool = False
    """Continue from run_dir/resume/ after an interruption."""
    overwrite: bool = False
    """Train from scratch into a run_dir that holds a run (without it, that is refused)."""
    total_steps: int | None = None
    """Budget: env steps for rl-scratch (default: the shipped skill library's total env steps),
    decisions for hrl (default 300,000)."""
    num_envs: int | None = None
    """Parallel episodes (default 128 for rl-scratch; 64 for hrl, one batched executor whose
    64 synchronous episodes make one PPO rollout)."""
    seed: int = 0
    skills: str = "checkpoints/skills"
    """The shipped skill library (hrl runs it; rl-scratch's default budget is its env steps)."""
    note: str = ""
    """Free text kept in the run's config.json."""
    joint_bimanual: bool = False
    """hrl only: a bimanual skill picked by one of two free arms is run by both
    (``HRLConfig.joint_bimanual``), as ours' decoding does."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "--objects")
        check_arg(
            not self.joint_bimanual or self.name == "hrl", "--joint-bimanual", True, "with hrl only (it chooses skills)"
        )
        for flag, v in (("--total-steps", self.total_steps), ("--num-envs", self.num_envs)):
            check_arg(v is None or v >= 1, flag, v, ">= 1")


def budget(args: TrainBaselineArgs) -> tuple[int, str]:
    """The run's total PPO steps and a sentence saying where the number comes from."""
    baseline = registry.get(args.name)
    unit = baseline.step_unit
    if args.total_steps is None:
        return baseline.default_steps(args.skills)
    if baseline.flat:  # rl-scratch: say what the skill library's total is beside it
        total, _ = baseline.default_steps(args.skills)
        return args.total_steps, f"{args.total_steps:,} {unit} (given; the skill library's total is {total:,})"
    return args.total_steps, f"{args.total_steps:,} {unit} (given)"


def _slot_library(library: SkillLibrary | None, skills: str) -> bool:
    """Whether the library hrl will run has a push trained with a neighbour (goals at the slots)."""
    from tandem.expert.planner import slot_skills
    from tandem.skills.neighbour import trained_with_neighbour

    if library is not None:
        return slot_skills(library)
    push = Path(skills) / "push"
    return push.is_dir() and trained_with_neighbour(push)


def _library_hashes(args: TrainBaselineArgs, library: SkillLibrary | None) -> dict:
    """hrl: the sha256 of each skill policy it chooses among (``skill_checkpoints``), which its
    checkpoint is then refused without (:meth:`tandem.baselines.hrl.HRLScheduler.load`)."""
    if args.name != "hrl":
        return {}
    root = args.skills if library is None else getattr(library, "root", None)
    names = library.skills if library is not None else skill_registry.names()
    return {"skill_checkpoints": skill_hashes(root, names)}


def _check_same_library(run: Path, hashes: dict | None) -> None:
    """Refuse to resume an hrl run on other skill policies than those it started with (its
    config.json would then record the new library's hashes for weights trained on both)."""
    path = run / "config.json"
    if hashes is None or not path.is_file():
        return
    before = json.loads(path.read_text()).get("skill_checkpoints") or {}
    for skill, want in before.items():
        if hashes.get(skill, want) != want:
            raise ConfigError(
                f"{str(run)!r} was trained with another {skill} (policy sha256 {want[:12]}, now "
                f"{hashes[skill][:12]}): accepted --skills naming the library it started with, or --overwrite"
            )


RESUME_FIXED = {"seed": "--seed", "num_envs": "--num-envs", "objects": "--objects", "baseline": "the baseline"}
"""What a resumed baseline run must keep (its config.json keys and their flags): the seed that
draws its episodes and the batch its PPO rollouts are made of."""


def _check_same_run(run: Path, meta: dict) -> None:
    """Refuse a resume whose ``RESUME_FIXED`` settings differ from the run's ``config.json``."""
    path = run / "config.json"
    if not (run / "resume" / "model.zip").is_file() or not path.is_file():
        return  # nothing to resume: the run starts fresh
    before = json.loads(path.read_text())
    said = [
        f"{flag} {meta[k]} (the run: {before[k]})"
        for k, flag in RESUME_FIXED.items()
        if k in before and before[k] != meta[k]
    ]
    run_cfg, now_cfg = before.get("config"), json.loads(json.dumps(meta["config"], default=str))
    if isinstance(run_cfg, dict):  # the baseline's own settings (hrl's --joint-bimanual, ...)
        said += [
            f"config {k} {now_cfg.get(k)!r} (the run: {run_cfg[k]!r})"
            for k in sorted(set(run_cfg) & set(now_cfg))
            if run_cfg[k] != now_cfg[k] and k not in RESUME_FIXED
        ]
    if said:
        raise ConfigError(
            f"--resume: {str(run)!r}: {'; '.join(said)}: resume with the run's settings, or train into a new "
            "--run-dir (or --overwrite)"
        )


def train_baseline(args: TrainBaselineArgs, ppo: PPOConfig | None = None, library: SkillLibrary | None = None) -> Path:
    """Train ``args.name`` into its run directory; returns the directory.

    ``ppo`` replaces the baseline's PPO settings (its total_steps wins over the budget);
    ``library`` the shipped skills hrl runs (tests use stand-ins).
    """
    check_objects(args.objects, "--objects")
    baseline = registry.get(args.name)
    out = Path(args.run_dir) if args.run_dir else run_dir(args.name, args.objects)
    check_fresh_run(out, PPO_RUN_MARKERS, args.resume, args.overwrite, PPO_RUN_FILES)
    total, why = budget(args) if ppo is None else (ppo.total_steps, f"{ppo.total_steps:,} (given PPO settings)")
    ppo = ppo or baseline.ppo(total, args.seed)
    extra = {"joint_bimanual": True} if args.joint_bimanual else {}
    if args.name == "hrl" and _slot_library(library, args.skills):
        extra["slot_goals"] = True  # its push goals must be the slots its push was trained for
    if library is None:
        skill_registry.set_optional(library_optional(args.skills))  # its action space is the library's vocabulary
    cfg = baseline.config(objects=args.objects, num_envs=args.num_envs or baseline.num_envs, **extra)
    runner = baseline.make_runner(cfg, lambda: library or SkillLibrary.load(args.skills), args.seed)
    meta = {
        "command": command_line(),
        "seed": args.seed,
        "git_commit": git_commit(),
        "baseline": args.name,
        "skill": args.name,  # what SkillPolicy.load checks
        "objects": args.objects,
        "num_envs": runner.num_envs,
        "budget": why,
        "step_unit": baseline.step_name,
        "skills": list(skill_registry.skills()),
        "config": to_dict(cfg),
        **_library_hashes(args, library),
        "ppo": to_dict(ppo),
        "note": args.note,
    }
    if args.resume:
        _check_same_library(out, meta.get("skill_checkpoints"))
        _check_same_run(out, meta)
    baseline.train(runner, ppo, out, resume=args.resume, config_dict=meta)
    return out
