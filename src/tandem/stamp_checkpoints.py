"""``tandem stamp-checkpoints``: the migration that writes checkpoint headers into policies
saved before headers existed (:mod:`tandem.checkpoint`).

For each checkpoint folder it reads the folder's own ``config.json`` and normalisation file,
computes the header (kind, name, sizes, config and normalisation hashes) and rewrites the
safetensors file with the same tensors and that header; the tensors are read back and compared
with the originals (dtype, shape, every value) before the new file replaces the old one. A
folder already stamped is left alone; one whose header disagrees with its folder is refused
(stamping over it would hide the mismatch that loading is there to catch).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from tandem.checkpoint import CheckpointError
from tandem.scheduler.policy import stamp_folder as stamp_scheduler
from tandem.skills.policy import stamp_folder as stamp_actor

GROUPS = ("skills", "scheduler", "baselines")
"""The folders under ``checkpoints/`` whose sub-folders are checkpoints."""


@dataclass
class StampCheckpointsArgs:
    """Write checkpoint headers (kind, name, sizes, config hash) into policies saved before them."""

    folders: Annotated[tuple[str, ...], tyro.conf.Positional] = ()
    """Checkpoint folders (default: every folder in ROOT/skills, ROOT/scheduler, ROOT/baselines)."""
    root: str = "checkpoints"
    """Where the shipped checkpoints are (used when no folders are given)."""


def checkpoint_folders(root: str | Path) -> list[Path]:
    """Every shipped checkpoint folder under ``root`` (those holding a safetensors file)."""
    root = Path(root)
    return sorted(
        d
        for g in GROUPS
        if (root / g).is_dir()
        for d in (root / g).iterdir()
        if d.is_dir() and any(d.glob("*.safetensors"))
    )


def stamp_folder(folder: str | Path) -> bool:
    """Stamp one checkpoint folder (a scheduler's ``model.safetensors`` or a skill's or
    baseline's ``policy.safetensors``); returns whether its file changed."""
    folder = Path(folder)
    if (folder / "model.safetensors").is_file():
        return stamp_scheduler(folder)
    if (folder / "policy.safetensors").is_file():
        return stamp_actor(folder)
    raise CheckpointError(
        f"{str(folder)!r} is not a checkpoint folder: it has no model.safetensors or policy.safetensors"
    )


def stamp_checkpoints(args: StampCheckpointsArgs) -> dict[str, str]:
    """Stamp ``args.folders`` (or every shipped one); folder -> "stamped" or "already stamped"."""
    folders = [Path(f) for f in args.folders] or checkpoint_folders(args.root)
    if not folders:
        raise CheckpointError(f"no checkpoint folders under {args.root!r} (looked in {list(GROUPS)})")
    return {str(f): "stamped" if stamp_folder(f) else "already stamped" for f in folders}
