"""Checkpoints that know what they are: the header tandem writes into every safetensors file.

A safetensors file has a JSON header with an optional ``__metadata__`` dict of strings. tandem
puts there, for every policy it ships (skills, schedulers, RL baselines):

    tandem.format       ``HEADER_FORMAT`` ("1")
    tandem.kind         "skill", "scheduler" or "baseline"
    tandem.name         the skill (push, ...), scheduler (ours, sequential, single-arm) or
                        baseline (hrl, rl-scratch) name
    tandem.obs_dim      observation size the weights read (a scheduler: features per frame)
    tandem.action_dim   action size they give (a scheduler: one arm's head outputs, see
                        ``tandem.scheduler.policy.scheduler_header``)
    tandem.config_hash  :func:`config_hash` of the ``config.json`` the weights were trained with
    tandem.norm_hash    :func:`json_hash` of the normalisation file saved with them
                        (``obs_norm.json`` / ``normalization.json``)

Loading compares this header with what the checkpoint's folder says (its ``config.json``, its
normalisation file, the tensors' shapes) and with what the caller expects, and refuses a
mismatch with a :class:`CheckpointError` that names the value found and the value expected.
So weights copied into another skill's folder, or a ``config.json`` edited or taken from
another run, are refused rather than run.

The config hash is defined as: the ``config.json`` object without its provenance keys
(``PROVENANCE_KEYS``: the command line, the commit, the free-text note, which say how the run
was started, not what it trained, and an hrl run's skill hashes, checked on their own),
written as canonical JSON (keys sorted, separators ``,`` and ``:``, ASCII, no NaN), sha256,
the first 16 hex digits.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

HEADER_FORMAT = "1"
PREFIX = "tandem."
KINDS = ("skill", "scheduler", "baseline")
PROVENANCE_KEYS = ("command", "git_commit", "note", "skill_checkpoints")
"""Top-level ``config.json`` keys left out of :func:`config_hash`: how a run was started, and
the hashes of the skill policies an hrl run chose among (checked on their own at load,
:func:`tandem.task.library.check_skill_hashes`)."""
HASH_DIGITS = 16


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not fit the skill, config or caller it is loaded for."""


def read_json_object(path: str | os.PathLike, where: str) -> dict[str, Any]:
    """The JSON object in checkpoint file ``path``; a :class:`CheckpointError` naming ``where``,
    the file and what is wrong (not JSON, not an object, not text)."""
    path = Path(path)
    try:
        value = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{where}: {path.name} is not valid JSON ({e})") from None
    if not isinstance(value, dict):
        raise CheckpointError(f"{where}: {path.name} holds a JSON {type(value).__name__}, not an object")
    return value


def require_keys(record: dict[str, Any], keys: tuple[str, ...], file: str, where: str) -> None:
    """Refuse a checkpoint file's object that lacks any of ``keys``, naming them."""
    missing = [k for k in keys if k not in record]
    if missing:
        raise CheckpointError(f"{where}: {file} lacks {', '.join(map(repr, missing))}")


def canonical_json(obj: Any) -> str:
    """One fixed text for a JSON value: keys sorted, no spaces, ASCII, NaN refused."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def json_hash(obj: Any) -> str:
    """sha256 of :func:`canonical_json`, first ``HASH_DIGITS`` hex digits."""
    return hashlib.sha256(canonical_json(obj).encode("ascii")).hexdigest()[:HASH_DIGITS]


def config_hash(cfg: dict) -> str:
    """The hash of a resolved ``config.json`` object, its ``PROVENANCE_KEYS`` left out."""
    return json_hash({k: v for k, v in cfg.items() if k not in PROVENANCE_KEYS})


@dataclass(frozen=True)
class Header:
    """What a checkpoint is (the fields of the module docstring)."""

    kind: str
    """One of ``KINDS``."""
    name: str
    """Skill, scheduler or baseline name."""
    obs_dim: int
    """Observation size the weights read."""
    action_dim: int
    """Action size they give."""
    config_hash: str
    """:func:`config_hash` of the training config."""
    norm_hash: str
    """:func:`json_hash` of the normalisation saved with the weights."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CheckpointError(f"checkpoint kind {self.kind!r} is invalid: accepted {list(KINDS)}")

    def to_metadata(self) -> dict[str, str]:
        """The safetensors ``__metadata__`` strings."""
        meta = {f"{PREFIX}format": HEADER_FORMAT}
        meta.update({f"{PREFIX}{f.name}": str(getattr(self, f.name)) for f in dataclasses.fields(self)})
        return meta

    @classmethod
    def from_metadata(cls, meta: dict[str, str] | None, where: str) -> Header | None:
        """The header in ``meta``; None if the file has no tandem header at all."""
        if not meta or f"{PREFIX}format" not in meta:
            return None
        if meta[f"{PREFIX}format"] != HEADER_FORMAT:
            raise CheckpointError(
                f"{where}: header format {meta[f'{PREFIX}format']!r} is not the one this code reads ({HEADER_FORMAT!r})"
            )
        try:
            values = {f.name: meta[f"{PREFIX}{f.name}"] for f in dataclasses.fields(cls)}
            values["obs_dim"], values["action_dim"] = int(values["obs_dim"]), int(values["action_dim"])
        except (KeyError, ValueError) as e:
            raise CheckpointError(f"{where}: malformed tandem header ({e!r})") from None
        return cls(**values)


def read(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], Header | None]:
    """Tensors and tandem header of a safetensors file (header None if it has none)."""
    path = Path(path)
    try:
        tensors = load_file(str(path))
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{str(path)!r} is corrupt: not a readable safetensors file ({e})") from None
    return tensors, Header.from_metadata(meta, repr(str(path)))


def write(path: str | os.PathLike, tensors: dict[str, torch.Tensor], header: Header) -> None:
    """Save ``tensors`` with ``header`` atomically (a reader sees the old file or the new one)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp), metadata=header.to_metadata())
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def check(path: str | os.PathLike, found: Header | None, expected: Header) -> None:
    """Refuse a file whose header differs from what its folder and its caller say it should be.

    ``found``: the header in the file at ``path``; ``expected``: the header that the config,
    normalisation and tensors beside it imply (and the caller asks for). The error names every
    field that differs, the value in the file and the value expected.
    """
    where = repr(str(path))
    if found is None:
        raise CheckpointError(
            f"{where} has no tandem header (it predates checkpoint headers): stamp it from its own "
            f"config.json with `tandem stamp-checkpoints {Path(path).parent}`"
        )
    diffs = [
        f"{f.name} {getattr(found, f.name)!r} in its header, {getattr(expected, f.name)!r} expected"
        for f in dataclasses.fields(Header)
        if getattr(found, f.name) != getattr(expected, f.name)
    ]
    if diffs:
        raise CheckpointError(
            f"{where} holds other weights than its folder describes (config.json, normalisation, caller): "
            + "; ".join(diffs)
        )


def stamp(path: str | os.PathLike, header: Header, overwrite: bool = False) -> bool:
    """Write ``header`` into an existing file, keeping its tensors; returns whether it changed.

    A file that already holds a different header is refused unless ``overwrite`` (stamping
    over it would hide the mismatch loading is there to catch). The tensors are read back
    after writing and compared with the originals (dtype, shape and every value); a
    difference raises and leaves the original file in place.
    """
    path = Path(path)
    tensors, old = read(path)
    if old == header:
        return False
    if old is not None and not overwrite:
        check(path, old, header)
    tmp = path.with_name(f".{path.name}.stamp")
    save_file(tensors, str(tmp), metadata=header.to_metadata())
    again, got = read(tmp)
    same = again.keys() == tensors.keys() and all(
        again[k].dtype == v.dtype and again[k].shape == v.shape and torch.equal(again[k], v) for k, v in tensors.items()
    )
    if not same or got != header:
        tmp.unlink()
        raise CheckpointError(f"stamping {str(path)!r} changed its tensors or header: left unchanged")
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return True
