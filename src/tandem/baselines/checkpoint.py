"""Where the RL baselines' runs and checkpoints lie, and reading a checkpoint's config back.

A baseline checkpoint directory (``checkpoints/baselines/<name>-<K>obj``) holds what a skill
checkpoint holds: ``policy.safetensors`` (the SB3 actor), ``obs_norm.json``, ``config.json``
(command, seed, commit, ``baseline``, the resolved ``config`` and ``ppo``) and
``progress.csv``; shipped ones add ``training_curve.png`` and ``eval.json``. Each baseline's
module (:mod:`~tandem.baselines.hrl`, :mod:`~tandem.baselines.rl_scratch`) loads its own
checkpoints through :func:`load_baseline_config`; the registry of baselines
(:mod:`tandem.baselines.registry`) sits above them.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tandem.config import ConfigError, from_dict
from tandem.skills import registry as skill_registry


def run_dir(name: str, objects: int) -> Path:
    """Default training run directory."""
    return Path("runs/baselines") / f"{name}-{objects}obj"


def checkpoint_dir(name: str, objects: int, root: str | Path = "checkpoints/baselines") -> Path:
    """Where ``tandem ship-baseline`` puts a baseline and ``tandem eval`` looks for it."""
    return Path(root) / f"{name}-{objects}obj"


def load_baseline_config(path: str | Path, name: str, config_cls: type, objects: int | str = "K"):
    """The resolved ``config_cls`` a baseline checkpoint was trained with; clear errors if it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise ConfigError(
            f"baseline checkpoint {str(path)!r} does not exist: train and ship it "
            f"(tandem train-baseline {name} --objects {objects}, then tandem ship-baseline {name} --objects {objects})"
        )
    cfg_path = path / "config.json"
    try:
        data = json.loads(cfg_path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"baseline checkpoint {str(path)!r} has no config.json") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{str(cfg_path)!r} is not valid JSON: {e}") from None
    found = data.get("baseline")
    if found is None:
        raise ConfigError(
            f"checkpoint {str(path)!r} is not a baseline checkpoint (its config.json names no baseline; "
            f"a scheduler's or a skill's?): accepted a {name} checkpoint from tandem ship-baseline {name}"
        )
    if found != name:
        raise ConfigError(f"checkpoint {str(path)!r} is for baseline {found!r}, not {name!r}")
    return from_dict(config_cls, data["config"])


def library_env_steps(root: str | Path = "checkpoints/skills") -> dict[str, int]:
    """Env steps each shipped learned skill trained for (last row of its progress.csv)."""
    out = {}
    for name in skill_registry.learned():
        path = Path(root) / name / "progress.csv"
        if not path.is_file():
            raise ConfigError(f"skill library {str(root)!r} has no {name}/progress.csv: ship the skills first")
        rows = list(csv.DictReader(path.open()))
        if not rows:
            raise ConfigError(f"{str(path)!r} has no rows")
        out[name] = int(float(rows[-1]["env_steps"]))
    return out
