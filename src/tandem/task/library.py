"""The skill library the executor runs: the learned skills' specs and policies, loaded from
their checkpoints. Skill ids, which arms a skill occupies and its omega layout are the skill
registry's (:mod:`tandem.skills.registry`); decisions pad omega to ``registry.omega_dim()``.

A library's vocabulary: the registry's skills, plus the optional ones (``approach``) that its
``library.json`` names (``{"optional": ["approach"]}``); loading a library sets the registry's
vocabulary to its own, so the task observation, the schedulers' heads and hrl's action space
follow the library that runs them.

A checkpoint trained with a neighbour (its config.json's ``skill_config.neighbour.enabled``,
:mod:`tandem.skills.neighbour`) gets its skill's neighbour variant: its features append the
other box (the executor puts the skill's object first), all zero in a one-object task.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from tandem.checkpoint import CheckpointError
from tandem.config import ConfigError
from tandem.skills import registry
from tandem.skills.neighbour import neighbour_variant, trained_with_neighbour
from tandem.skills.policy import SkillPolicy
from tandem.util import file_sha256


@dataclass
class LoadedSkill:
    name: str
    spec: object
    policy: object
    """Anything with ``act(features [n, D]) -> actions [n, A]``."""
    timeout_s: float


class SkillLibrary:
    """Specs and policies of the learned skills, loaded from ``root/<name>/``; ``manifest``:
    its ``library.json`` (empty without one)."""

    def __init__(self, skills: dict[str, LoadedSkill], manifest: dict | None = None, root: Path | None = None):
        self.skills = skills
        self.manifest = manifest or {}
        self.root = root
        """The folder it was loaded from (None: made from given policies)."""

    @property
    def optional(self) -> tuple[str, ...]:
        """The optional skills of its vocabulary (its manifest's)."""
        return tuple(self.manifest.get("optional", ()))

    @classmethod
    def load(cls, root: str | Path = "checkpoints/skills", names: tuple[str, ...] | None = None) -> SkillLibrary:
        """Load every learned skill's shipped checkpoint (safetensors + JSON); refuse bad ones."""
        root = Path(root)
        if not root.is_dir():
            raise ConfigError(
                f"skill library {str(root)!r} is not a folder: accepted a folder with a checkpoint per skill "
                "(checkpoints/skills, checkpoints/skills_neighbour)"
            )
        manifest = read_manifest(root)
        registry.set_optional(tuple(manifest.get("optional", ())))
        skills = {}
        for name in registry.learned() if names is None else names:
            neighbour = trained_with_neighbour(root / name)
            cfg = registry.default_config(name)
            if neighbour:
                cfg = neighbour_variant(cfg, name)
            spec = registry.spec_class(name)(cfg)
            task_dims = _dims(name, neighbour)
            policy = SkillPolicy.load(root / name, skill=name, obs_dim=task_dims[0], action_dim=task_dims[1])
            skills[name] = LoadedSkill(name, spec, policy, cfg.timeout_s)
        return cls(skills, manifest, root)

    @classmethod
    def with_policies(cls, policies: dict[str, object]) -> SkillLibrary:
        """A library from given policy objects (tests, scripted stand-ins)."""
        skills = {}
        for name, policy in policies.items():
            cfg = registry.default_config(name)
            skills[name] = LoadedSkill(name, registry.spec_class(name)(cfg), policy, cfg.timeout_s)
        return cls(skills)


MANIFEST = "library.json"


MANIFEST_KEYS = ("optional", "expert", "checkpoints", "note")
"""What a ``library.json`` may hold: ``optional`` (skill names), ``expert`` (ExpertConfig
fields by expert mode, for skills that start differently: :func:`tandem.expert.planner.expert_config`),
``checkpoints`` (:data:`CHECKPOINT_KINDS` -> the folder of the checkpoints made for this library,
which ``tandem eval`` then loads by default), ``note`` (free text)."""
CHECKPOINT_KINDS = {"schedulers": "checkpoints/scheduler", "baselines": "checkpoints/baselines"}
"""Kind -> the default folder of its checkpoints (Table 1's), for a library that names none."""


def read_manifest(root: str | Path) -> dict:
    """A library's ``library.json`` ({} without one); refuses an unreadable one, unknown keys
    and optional skills the registry does not have."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"skill library manifest {str(path)!r} is unreadable: {e}") from None
    if not isinstance(manifest, dict) or set(manifest) - set(MANIFEST_KEYS):
        raise ConfigError(f"skill library manifest {str(path)!r}: accepted an object with keys {list(MANIFEST_KEYS)}")
    names = manifest.get("optional", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{str(path)!r}: 'optional' must be a list of skill names")
    unknown = [n for n in names if n not in registry.optional()]
    if unknown:
        raise ConfigError(f"{str(path)!r}: optional skill(s) {unknown}: accepted {list(registry.optional())}")
    folders = manifest.get("checkpoints", {})
    if not isinstance(folders, dict) or set(folders) - set(CHECKPOINT_KINDS):
        raise ConfigError(f"{str(path)!r}: 'checkpoints' must map some of {list(CHECKPOINT_KINDS)} to folders")
    return manifest


def checkpoint_root(manifest: dict | None, kind: str) -> str:
    """Where the ``kind`` checkpoints (:data:`CHECKPOINT_KINDS`) made for a library live: its
    manifest's ``checkpoints`` entry, else Table 1's folder (also for no manifest)."""
    return (manifest or {}).get("checkpoints", {}).get(kind, CHECKPOINT_KINDS[kind])


def library_optional(root: str | Path) -> tuple[str, ...]:
    """The optional skills a library's ``library.json`` enables (none without one)."""
    return tuple(read_manifest(root).get("optional", ()))


_DIM_CACHE: dict[tuple[str, bool], tuple[int, int]] = {}


def _dims(name: str, neighbour: bool = False) -> tuple[int, int]:
    """(obs_dim, action_dim) of a skill or its neighbour variant, from a 1-env task (cached)."""
    if (name, neighbour) not in _DIM_CACHE:
        cfg = registry.default_config(name)
        task = registry.make_task(name, neighbour_variant(cfg, name) if neighbour else cfg, num_envs=1)
        _DIM_CACHE[name, neighbour] = (task.obs_dim, task.action_dim)
    return _DIM_CACHE[name, neighbour]


NOT_FROM_A_CHECKPOINT = "not-from-a-checkpoint"
"""The hash recorded for a skill whose policy was not read from a checkpoint file (tests)."""


def skill_hashes(root: str | Path | None, names) -> dict[str, str]:
    """Skill name -> sha256 of ``root/<name>/policy.safetensors`` (its weights, and through
    the checkpoint header its normalisation), or :data:`NOT_FROM_A_CHECKPOINT`: what a demo
    file or an hrl run records of the library it was made with."""
    out = {}
    for n in names:
        path = None if root is None else Path(root) / n / "policy.safetensors"
        out[n] = file_sha256(path) if path is not None and path.is_file() else NOT_FROM_A_CHECKPOINT
    return out


def check_skill_hashes(recorded, library, where: str, made_with: str) -> None:
    """Refuse to run a checkpoint made with other skill weights than ``library``'s:
    ``recorded`` is a list of :func:`skill_hashes` dicts (None entries: made before hashes
    were kept, not checked), ``made_with`` says what they record ("was trained on demos made
    with"). A library made from policies in memory (no ``root``) is not checked."""
    root = getattr(library, "root", None)
    if root is None:
        return
    got: dict[str, str] = {}
    for hashes in recorded:
        if hashes is not None and not isinstance(hashes, dict):
            raise CheckpointError(f"{where}: skill_checkpoints {hashes!r}: accepted a dict of skill name -> sha256")
        for skill, want in (hashes or {}).items():
            path = Path(root) / skill / "policy.safetensors"
            if want == NOT_FROM_A_CHECKPOINT or skill not in library.skills or not path.is_file():
                continue
            if skill not in got:
                got[skill] = file_sha256(path)
            if got[skill] != want:
                raise CheckpointError(
                    f"{where} {made_with} another {skill} (policy sha256 {want[:12]}, "
                    f"{str(path)!r}: {got[skill][:12]}): accepted --skills naming the library it was made with "
                    "(the command in its config.json says which)"
                )
