"""``tandem ship-skill``: turn a training run into a shipped checkpoint with its evidence.

Copies the policy (safetensors), normalisation (JSON), resolved config and training log from
``runs/skills/<name>`` to ``checkpoints/skills/<name>`` (and the start-state bank the run
trained from, if it holds one), draws the training curve, and runs
``eval-skill`` there, writing ``eval.json``. The SB3 resume files stay in the run directory.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from tandem.cli_errors import check_arg
from tandem.config import ConfigError, atomic_write_text
from tandem.skills import registry
from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill
from tandem.skills.policy import CheckpointError, stamp_folder
from tandem.viz.curves import plot_training_curve

SHIPPED_FILES = ("policy.safetensors", "obs_norm.json", "config.json", "progress.csv")
OPTIONAL_FILES = ("start_bank*.npz", "stages.json")
"""Shipped too when the run has them: the start-state banks it trained from (tandem.skills.start_bank;
``start_bank_stageN.npz`` for a stage of a chain), and the chain of stages it was replayed
from (tandem.skills.stages)."""


@dataclass
class ShipSkillArgs:
    """Copy a trained skill into checkpoints/ with its curve and a fresh evaluation."""

    name: Annotated[str, tyro.conf.Positional]
    """The skill (push, rotate, bi_push, bi_rotate, bi_pick_place)."""
    run_dir: str | None = None
    """Training run (default runs/skills/<name>)."""
    out: str | None = None
    """Destination (default checkpoints/skills/<name>: the shipped skill)."""
    overwrite: bool = False
    """Replace a checkpoint already at the destination (git keeps a tracked one it replaces);
    without it a destination that holds one is refused before anything is copied."""
    episodes: int = 500
    """Evaluation episodes (fresh goals) for eval.json."""
    seed: int = 1000
    """Seed of the evaluation's goals."""
    json: str | None = None
    """Also write the evaluation (the shipped folder's eval.json) here."""

    def __post_init__(self) -> None:
        check_arg(self.name in registry.names(), "SKILL", self.name, ", ".join(registry.names()))
        check_arg(self.episodes >= 1, "--episodes", self.episodes, ">= 1")


def ship_skill(args: ShipSkillArgs) -> dict:
    """Ship run ``args.run_dir`` into ``args.out`` (module docstring); returns its evaluation."""
    run = Path(args.run_dir or f"runs/skills/{args.name}")
    out = Path(args.out or f"checkpoints/skills/{args.name}")
    missing = [f for f in SHIPPED_FILES if not (run / f).is_file()]
    if missing:
        raise FileNotFoundError(f"run {str(run)!r} lacks {missing}: train it first (tandem train-skill {args.name})")
    try:
        trained = json.loads((run / "config.json").read_text()).get("skill")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as e:
        raise CheckpointError(f"run {str(run)!r}: config.json is unreadable ({e})") from None
    if trained != args.name:
        raise CheckpointError(f"run {str(run)!r} trained skill {trained!r}, not {args.name!r}")
    return ship_folder(run, out, lambda tmp: _ship_into(args, run, tmp, out), args.overwrite)


def ship_folder(run: Path, out: Path, fill: Callable[[Path], dict], overwrite: bool = False) -> dict:
    """Make checkpoint folder ``out`` from training run ``run``: ``fill(tmp)`` builds it in a
    temporary sibling (copies, stamps, evaluates; returns the result), which then replaces
    ``out``. A failed ship leaves nothing behind, and its errors name the run's files, not
    their copies. An ``out`` that exists and is not empty is refused first unless ``overwrite``."""
    where, trained = out.resolve(), run.resolve()
    if where == trained or where in trained.parents or trained in where.parents:
        raise ConfigError(
            f"destination {str(out)!r} (--out) holds the run {str(run)!r} (--run-dir) or lies inside it: shipping "
            "there would delete the run's files (its resume files too); accepted an --out outside the run"
        )
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(
            f"destination {str(out)!r} (--out) is not empty: accepted --overwrite to replace what is "
            "there (git keeps a tracked checkpoint), or another --out"
        )
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        result = fill(tmp)
    except (CheckpointError, ConfigError) as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise type(e)(str(e).replace(str(tmp), str(run))) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.is_dir():
        shutil.rmtree(out)
    elif out.exists():
        out.unlink()
    tmp.rename(out)
    return result


def _ship_into(args: ShipSkillArgs, run: Path, tmp: Path, out: Path) -> dict:
    """Copy ``run``'s shipped files into ``tmp``, plot its curve and evaluate it there (the
    evaluation names ``out``, where the folder goes)."""
    for f in SHIPPED_FILES + tuple(p.name for pattern in OPTIONAL_FILES for p in sorted(run.glob(pattern))):
        shutil.copy2(run / f, tmp / f)
    stamp_folder(tmp)  # a run exported before checkpoint headers existed gets its header here
    plot_training_curve(tmp / "progress.csv", tmp / "training_curve.png", title=f"{args.name}: PPO training")
    result = evaluate_skill(
        EvalSkillArgs(
            name=args.name,
            checkpoint=str(tmp),
            episodes=args.episodes,
            seed=args.seed,
            json=str(tmp / "eval.json"),
        )
    )
    result["checkpoint"] = str(out)
    atomic_write_text(tmp / "eval.json", json.dumps(result, indent=2) + "\n")
    return result
