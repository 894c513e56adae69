"""Small helpers with no better home."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------------------- random streams
# A seeded random stream is ``default_rng([seed, TAG, index])``: the tag keeps the streams of
# different users of one seed apart. (Task layouts use their own ``(split seed, seed, index)``
# streams: ``tandem.task.layouts.SPLIT_SEEDS``; an env's physics draws are ``(seed, env)``.)
SKILL_START_STREAM = 7
"""Tag of a skill task's start and goal draws, one stream per env: ``(seed, 7, env)``."""
EXPERT_STREAM = 13
"""Tag of the expert's per-episode choices (style, omega): ``(seed, 13, episode)``."""
HRL_LAYOUT_STREAM = 17
"""Tag of hrl's training-layout draws, one stream per batch: ``(seed, 17, batch)``."""


def random_stream(seed: int, tag: int, index: int) -> np.random.Generator:
    """The random stream ``(seed, tag, index)``; ``tag`` is one of the ``*_STREAM`` tags above."""
    return np.random.default_rng([int(seed), tag, int(index)])


def git_commit() -> str:
    """The checkout's commit (with '+dirty' if it has uncommitted changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha + ("+dirty" if dirty else "")) if sha else "unknown"
