"""A skill made by a chain of training runs, each resumed from the last: its ``stages.json``.

A shipped skill trained in one go has its command in ``config.json``. One fine-tuned through
several stages (each resuming the previous run with changed settings, as the slot library of
issue 15 was) also has ``stages.json``::

    {"skill": "bi_push",
     "stages": [{"stage": 1, "command": ..., "git_commit": ..., "note": ...,
                 "skill_config": {...}, "ppo": {...}, "num_envs": 128,
                 "env_steps_at_end": ..., "wall_minutes_at_end": ...}, ...],
     "replays": [...]}

Each stage holds the resolved skill and PPO configs it ran with, so that
``tandem train-skill NAME --replay stages.json --stage N`` runs it again under this code:
stage 1 from scratch, every later one resuming the run directory the one before it left.
A field added to a config after a stage ran is filled with the value that keeps that stage's
behaviour (``filled`` names them). A replay appends what it ran and where it ended to the run
directory's own copy of the file (``replays``), which ``tandem ship-skill`` ships.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from tandem.config import ConfigError, PPOConfig, atomic_write_text, from_dict

STAGE_KEYS = ("stage", "skill_config", "ppo", "num_envs")
"""What a stage must hold to be replayed."""


def load(path: str | os.PathLike) -> dict:
    """Read and check a ``stages.json``; errors name the file and what is wrong."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"stages file {str(path)!r} does not exist") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"stages file {str(path)!r} is not valid JSON: {e}") from None
    stages = data.get("stages") if isinstance(data, dict) else None
    if not isinstance(stages, list) or not stages or not isinstance(data.get("skill"), str):
        raise ConfigError(f"stages file {str(path)!r}: accepted an object with 'skill' and a non-empty 'stages' list")
    for i, s in enumerate(stages, 1):
        lacking = [k for k in STAGE_KEYS if k not in s] if isinstance(s, dict) else list(STAGE_KEYS)
        if lacking or s["stage"] != i:
            raise ConfigError(
                f"stages file {str(path)!r}: stage {i} lacks {lacking} or is numbered {s.get('stage')!r}: "
                f"accepted stages numbered 1.. in order, each with {list(STAGE_KEYS)}"
            )
    return data


def stage(data: dict, n: int, path: str | os.PathLike = "stages.json") -> dict:
    """Stage ``n`` (1-based) of loaded stages; refuses a number out of range."""
    count = len(data["stages"])
    if not 1 <= n <= count:
        raise ConfigError(f"--stage {n}: {str(path)!r} has stages 1..{count}")
    return data["stages"][n - 1]


def configs(data: dict, n: int, default_skill_config: Any) -> tuple[Any, PPOConfig, int]:
    """Stage ``n``'s skill config (of ``default_skill_config``'s class), PPO config and env count."""
    s = stage(data, n)
    skill_cfg = from_dict(type(default_skill_config), s["skill_config"])
    return skill_cfg, from_dict(PPOConfig, s["ppo"]), int(s["num_envs"])


def last_progress(run_dir: str | os.PathLike) -> tuple[int, float]:
    """(env steps, wall minutes) of the last row of ``run_dir/progress.csv``; (0, 0.0) without one."""
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return 0, 0.0
    rows = list(csv.DictReader(path.open()))
    if not rows:
        return 0, 0.0
    return int(float(rows[-1]["env_steps"])), float(rows[-1]["wall_minutes"])


def replayed(run_dir: str | os.PathLike) -> list[int]:
    """The stages whose replay ``run_dir/stages.json`` records as finished."""
    path = Path(run_dir) / "stages.json"
    try:
        return [int(r["stage"]) for r in json.loads(path.read_text()).get("replays", [])]
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return []


def record_replay(run_dir: str | os.PathLike, data: dict, n: int, command: str, commit: str) -> None:
    """Write ``run_dir/stages.json``: the replayed chain with this stage's replay appended
    (a stage replayed again after an interruption replaces its earlier entry)."""
    path = Path(run_dir) / "stages.json"
    try:
        replays = json.loads(path.read_text()).get("replays", []) if path.exists() else []
    except json.JSONDecodeError:
        replays = []
    steps, minutes = last_progress(run_dir)
    entry = {
        "stage": n,
        "command": command,
        "git_commit": commit,
        "env_steps_at_end": steps,
        "wall_minutes_at_end": round(minutes, 1),
        "shipped_env_steps_at_end": stage(data, n).get("env_steps_at_end"),
    }
    replays = [r for r in replays if r.get("stage") != n] + [entry]
    out = {k: v for k, v in data.items() if k != "replays"}
    out["replays"] = sorted(replays, key=lambda r: r["stage"])
    atomic_write_text(path, json.dumps(out, indent=1) + "\n")
