"""Small helpers with no better home."""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from collections.abc import Callable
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


REPO = Path(__file__).resolve().parents[2]
"""The checkout tandem runs from (src/tandem/..): the shipped checkpoints' home."""


OUTPUTS = ("results",)
"""Tracked folders that only hold what commands write (``tandem reproduce --reuse`` rewrites
``results/`` stage by stage): changes there do not make a checkout dirty."""


def _git(root: Path, *args: str, timeout: float = 5) -> bytes:
    """stdout of ``git -C root ARGS``; raises OSError or SubprocessError where git cannot run."""
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, timeout=timeout).stdout


def _head(root: Path) -> str:
    """The checkout's commit, or "" outside a git checkout."""
    return _git(root, "rev-parse", "HEAD").decode().strip()


def git_commit(root: Path = REPO) -> str:
    """The checkout's commit, with '+dirty' if it has uncommitted changes to tracked files
    outside :data:`OUTPUTS` (code, configs, checkpoints, docs), or 'unknown'."""
    try:
        sha = _head(root)
        outside = ["--", ".", *(f":(exclude){d}" for d in OUTPUTS)]
        dirty = _git(root, "status", "--porcelain", "--untracked-files=no", *outside).strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha + ("+dirty" if dirty else "")) if sha else "unknown"


CODE = ("src", "pyproject.toml", "requirements.lock")
"""The tracked paths whose contents are tandem's code and its pinned environment."""


def code_version(root: Path = REPO) -> str:
    """The code as it stands: the commit and the sha256 of the uncommitted changes to
    :data:`CODE` (``git diff HEAD``), or 'unknown' outside a git checkout. Unlike
    :func:`git_commit` it tells two different sets of uncommitted edits apart, and ignores
    changes outside the code (docs, checkpoints' evaluation files)."""
    try:
        sha = _head(root)
        diff = _git(root, "diff", "HEAD", "--", *CODE, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not sha:
        return "unknown"
    return sha + (f"+{hashlib.sha256(diff).hexdigest()[:12]}" if diff else "")


# ----------------------------------------------------------------------------- files
def atomic_write(
    path: str | os.PathLike,
    data: str | bytes | Callable[[Path], object],
    *,
    suffix: str | None = None,
) -> Path:
    """Write ``path`` atomically: a reader sees the old file or the new one, never part of one.

    ``data`` is text (written as UTF-8), bytes, or a writer ``data(tmp)`` that creates the file
    at the path it is given (``lambda p: h5py.File(p, "w")``, ``torch.save(obj, p)``,
    safetensors' ``save_file(tensors, p)``, ``np.savez(p, ...)``, an SB3 model's ``save(p)``).
    The temporary file lies beside ``path`` and its name ends in ``suffix`` (default: the suffix
    of ``path``), so that a writer that picks a format by it (imageio) or appends its own when
    missing (``np.savez``: pass ``suffix=".npz"``) writes where it is told. The file is synced
    to disk, made readable by all (0644: outputs are for sharing) and renamed over ``path``; on
    any error it is removed and ``path`` is left as it was. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    end = path.suffix if suffix is None else suffix
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{end}")
    tmp = Path(name)
    try:
        if callable(data):
            os.close(fd)
            data(tmp)
            with tmp.open("rb") as f:
                os.fsync(f.fileno())
        else:
            if not isinstance(data, (str, bytes, bytearray, memoryview)):
                raise TypeError(f"atomic_write({str(path)!r}): data must be str, bytes or a writer, got {type(data)}")
            with os.fdopen(fd, "wb") as f:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


_INVOCATION: list[str] = []
"""The arguments of the running ``tandem`` command (``tandem.cli.main``'s argv)."""


def set_invocation(argv: list[str]) -> None:
    """Record the running command's arguments (``tandem.cli.main`` does, before it runs it)."""
    _INVOCATION[:] = argv


def command_line(quoted: bool = False) -> str:
    """The running command as typed: ``tandem SUB ...`` (shell-quoted with ``quoted``), as the
    outputs record it. From ``main``'s argv, so that a call from Python records its own."""
    import shlex
    import sys

    words = ["tandem", *(_INVOCATION or sys.argv[1:])]
    return shlex.join(words) if quoted else " ".join(words)


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 hex digest of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


BEHAVIOUR_FILES = ("config.json", "normalization.json", "obs_norm.json", "library.json")
"""The JSON files of a checkpoint folder that decide what it does (beside its ``*.safetensors``
weights): configs, observation normalisation, a skill library's manifest. Not its evaluation
results (``eval*.json``), stage records, demo statistics or resume files."""


def decides_behaviour(name: str) -> bool:
    """Whether a checkpoint folder's file named ``name`` decides what the checkpoint does:
    weights (``*.safetensors``) and :data:`BEHAVIOUR_FILES`."""
    return name.endswith(".safetensors") or name in BEHAVIOUR_FILES


def folder_digest(path: str | os.PathLike) -> str | None:
    """sha256 over the files of a folder that :func:`decides_behaviour` (links followed;
    ``resume/`` folders, which hold the training library's own files, and ``*.parts/`` ones,
    an evaluation's kept batches, left out): their paths relative to it and their bytes. None
    if ``path`` is not a folder."""
    root = Path(path)
    if not root.is_dir():
        return None
    h = hashlib.sha256()
    found = []
    for top, dirs, files in os.walk(root, followlinks=True):
        dirs[:] = sorted(d for d in dirs if d != "resume" and not d.endswith(".parts"))
        found += [Path(top, f) for f in files if decides_behaviour(f)]
    for f in sorted(found, key=lambda p: p.relative_to(root).as_posix()):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + file_sha256(f).encode() + b"\n")
    return h.hexdigest()
