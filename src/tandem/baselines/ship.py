"""``tandem ship-baseline``: a baseline's training run into ``checkpoints/baselines/<name>-<K>obj``.

Mirrors ``tandem ship-skill``: copies the policy (safetensors), normalisation (JSON), resolved
config and training log from the run directory, draws the training curve, and evaluates the
copy with the ``evaluate`` it is given (the CLI passes ``tandem eval``'s: held-out layouts,
deterministic actions; evaluation sits above the baselines), writing ``eval.json``. The SB3
resume files stay in the run directory.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from tandem.baselines.checkpoint import checkpoint_dir, run_dir
from tandem.baselines.registry import plot_curve
from tandem.baselines.train import BaselineName
from tandem.cli_errors import check_arg
from tandem.config import ConfigError, atomic_write_text
from tandem.skills.policy import stamp_folder
from tandem.skills.ship import SHIPPED_FILES, ship_folder
from tandem.task.spec import check_objects


@dataclass
class ShipBaselineArgs:
    """Copy a trained RL baseline into checkpoints/baselines/ with its curve and an evaluation."""

    name: Annotated[BaselineName, tyro.conf.Positional]
    """Baseline to ship."""
    objects: int = 1
    """Objects of the task it was trained on: 1 or 2."""
    run_dir: str | None = None
    """Training run (default runs/baselines/<name>-<objects>obj)."""
    out: str | None = None
    """Destination (default checkpoints/baselines/<name>-<objects>obj)."""
    overwrite: bool = False
    """Replace a checkpoint already at the destination; without it one there is refused
    before anything is copied."""
    episodes: int = 100
    """Evaluation episodes per seed (0: no evaluation)."""
    seeds: int = 3
    json: str | None = None
    """Also write the evaluation's metrics (those it prints) here."""
    skills: str = "checkpoints/skills"
    """The skill library hrl runs on."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "--objects")
        check_arg(self.episodes >= 0, "--episodes", self.episodes, ">= 0 (0: no evaluation)")
        check_arg(self.seeds >= 1, "--seeds", self.seeds, ">= 1")


def ship_baseline(args: ShipBaselineArgs, evaluate: Callable[[str], dict] | None = None) -> dict:
    """Ship the run; ``evaluate(checkpoint_dir) -> metrics`` scores the copy (skipped if None
    or ``args.episodes`` is 0)."""
    run = Path(args.run_dir) if args.run_dir else run_dir(args.name, args.objects)
    out = Path(args.out) if args.out else checkpoint_dir(args.name, args.objects)
    missing = [f for f in SHIPPED_FILES if not (run / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"run {str(run)!r} lacks {missing}: train it first "
            f"(tandem train-baseline {args.name} --objects {args.objects})"
        )
    try:
        cfg = json.loads((run / "config.json").read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"run {str(run)!r}: config.json is unreadable ({e})") from None
    trained = {"baseline": cfg.get("baseline"), "objects": cfg.get("objects")} if isinstance(cfg, dict) else {}
    wanted = {"baseline": args.name, "objects": args.objects}
    for key, flag in (("baseline", "the baseline"), ("objects", "--objects")):
        if trained.get(key) is not None and trained[key] != wanted[key]:
            raise ConfigError(
                f"run {str(run)!r} trained {trained['baseline']} on {trained['objects']} object(s), not "
                f"{args.name} on {args.objects} ({flag}): ship it under its own name, or give its --run-dir"
            )

    def fill(tmp: Path) -> dict:
        for f in SHIPPED_FILES:
            shutil.copy2(run / f, tmp / f)
        stamp_folder(tmp)  # a run exported before checkpoint headers existed gets its header here
        plot_curve(args.name, args.objects, tmp / "progress.csv", tmp / "training_curve.png")
        result: dict = {"checkpoint": str(out)}
        if args.episodes > 0 and evaluate is not None:
            result.update(evaluate(str(tmp)))
            result["checkpoint"] = str(out)
            atomic_write_text(tmp / "eval.json", json.dumps(result, indent=2) + "\n")
        return result

    return ship_folder(run, out, fill, args.overwrite)
