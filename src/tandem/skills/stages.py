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
stage 1 from scratch, every later one resuming the run directory the one before it left;
a stage that records ``init_from`` was a fine-tune of the checkpoint the stage before it
shipped (whose resume files were not kept), and its replay starts afresh from the weights the
replay of that stage left (``train_command.replay_fine_tune``).
Where a config gained a field after a stage ran, the shipped file gives that stage the value
that keeps its behaviour, and its ``filled`` names them (a field missing from a file takes
the dataclass default). The run directory's own copy of the file records the replay: the
stage under way (``replaying``), then what each stage ran and where it ended (``replays``);
``tandem ship-skill`` ships it. :func:`check_replay` refuses a replay that would build on
anything but the stage before it of the same chain.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from tandem.config import ConfigError, PPOConfig, atomic_write_text, from_dict, read_json

STAGE_KEYS = ("stage", "skill_config", "ppo", "num_envs")
"""What a stage must hold to be replayed."""


def load(path: str | os.PathLike) -> dict:
    """Read and check a ``stages.json``; errors name the file and what is wrong."""
    data = read_json(path, "stages file")
    stages = data.get("stages") if isinstance(data, dict) else None
    if not isinstance(stages, list) or not stages or not isinstance(data.get("skill"), str):
        raise ConfigError(f"stages file {str(path)!r}: accepted an object with 'skill' and a non-empty 'stages' list")
    for i, s in enumerate(stages, 1):
        lacking = [k for k in STAGE_KEYS if k not in s] if isinstance(s, dict) else list(STAGE_KEYS)
        if lacking or s["stage"] != i:
            number = s.get("stage") if isinstance(s, dict) else s
            raise ConfigError(
                f"stages file {str(path)!r}: stage {i} lacks {lacking} or is numbered {number!r}: "
                f"accepted stages numbered 1.. in order, each an object with {list(STAGE_KEYS)}"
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


RESUME_FIELDS = ("total_steps", "min_steps", "stop_success", "checkpoint_every", "update_threads")
RESUME_FIELDS += ("posture_ramp_steps", "posture_ramp_from")
"""PPO fields a resumed run takes from its command; the others (learning rate, rollout and
batch sizes, nets, ...) it keeps from the checkpoint it resumes, as stable-baselines3 loads it."""


def fixed_changes(before: dict, now: dict) -> list[str]:
    """What ``now`` changes of ``before`` that a resumed run keeps from its checkpoint: the PPO
    fields outside :data:`RESUME_FIELDS` (only those both record: a field added to the config
    after a run is filled), and ``num_envs``. Each dict has ``ppo`` and ``num_envs``."""
    keys = set(before["ppo"]) & set(now["ppo"])
    out = sorted(k for k in keys if before["ppo"][k] != now["ppo"][k] and k not in RESUME_FIELDS)
    return out + (["num_envs"] if before["num_envs"] != now["num_envs"] else [])


def check_resumable(data: dict, n: int) -> None:
    """Refuse a stage ``n`` > 1 that changes what a resumed run cannot: a PPO field outside
    :data:`RESUME_FIELDS`, or the number of envs (the normalisation statistics are per run). A
    fine-tune stage (``init_from``) is a fresh run and may change them."""
    if n <= 1 or stage(data, n).get("init_from") is not None:  # a fine-tune starts a fresh run
        return
    fixed = fixed_changes(stage(data, n - 1), stage(data, n))
    if fixed:
        raise ConfigError(
            f"stage {n} changes {fixed} from stage {n - 1}, which a resumed run keeps from "
            f"its checkpoint: accepted changes to {list(RESUME_FIELDS)} only"
        )


def last_progress(run_dir: str | os.PathLike) -> tuple[int, float]:
    """(env steps, wall minutes) of the last row of ``run_dir/progress.csv``; (0, 0.0) without one."""
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return 0, 0.0
    rows = list(csv.DictReader(path.open()))
    if not rows:
        return 0, 0.0
    return int(float(rows[-1]["env_steps"])), float(rows[-1]["wall_minutes"])


def _record(run_dir: str | os.PathLike) -> dict | None:
    """The replay record in ``run_dir/stages.json`` (None: none); refuses a corrupt one."""
    path = Path(run_dir) / "stages.json"
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
        [int(r["stage"]) for r in rec.get("replays", [])]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError):
        raise ConfigError(
            f"{str(path)!r} is not a replay record (stages.json with replays): replay into a fresh --run-dir"
        ) from None
    return rec


def replayed(run_dir: str | os.PathLike) -> list[int]:
    """The stages whose replay ``run_dir/stages.json`` records as finished."""
    rec = _record(run_dir)
    return [int(r["stage"]) for r in rec.get("replays", [])] if rec else []


def check_replay(run_dir: str | os.PathLike, data: dict, n: int, path: str = "stages.json") -> bool:
    """Whether stage ``n`` of chain ``data`` is still to run in ``run_dir`` (False: replayed
    already, there or by a later stage). Refuses, naming why, a directory that holds another
    training run or another chain's replay, and a stage whose stage before it is not replayed
    there (or was cut short)."""
    run = Path(run_dir)
    rec = _record(run)
    if rec is None and (run / "resume" / "model.zip").exists():
        raise ConfigError(f"{str(run)!r} holds a training run that is no replay of {path!r}: use a fresh --run-dir")
    if rec is not None and rec.get("stages") != data["stages"]:
        raise ConfigError(f"{str(run)!r} holds the replay of another chain than {path!r}: use a fresh --run-dir")
    done = replayed(run)
    if any(m >= n for m in done):
        return False
    under_way = (rec or {}).get("replaying")
    if under_way is not None and under_way != n:
        raise ConfigError(f"{str(run)!r}: stage {under_way} was cut short: replay --stage {under_way} first")
    if n > 1 and n - 1 not in done:
        raise ConfigError(f"--stage {n} resumes stage {n - 1}, but {str(run)!r} holds no replay of it: replay it first")
    return True


def _write(run_dir: str | os.PathLike, data: dict, replays: list[dict], replaying: int | None) -> None:
    """``run_dir/stages.json``: chain ``data`` with the replay record."""
    out = {k: v for k, v in data.items() if k not in ("replays", "replaying")}
    out.update(replays=sorted(replays, key=lambda r: r["stage"]), replaying=replaying)
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(run_dir) / "stages.json", json.dumps(out, indent=1) + "\n")


def mark_replaying(run_dir: str | os.PathLike, data: dict, n: int) -> None:
    """Record in ``run_dir/stages.json`` that stage ``n`` of chain ``data`` is under way."""
    _write(run_dir, data, (_record(run_dir) or {}).get("replays", []), n)


def record_replay(run_dir: str | os.PathLike, data: dict, n: int, command: str, commit: str) -> None:
    """Write ``run_dir/stages.json``: the replayed chain with this stage's replay appended."""
    rec = _record(run_dir) or {}
    replays = rec.get("replays", [])
    steps, minutes = last_progress(run_dir)
    entry = {
        "stage": n,
        "command": command,
        "git_commit": commit,
        "env_steps_at_end": steps,
        "wall_minutes_at_end": round(minutes, 1),
        "shipped_env_steps_at_end": stage(data, n).get("env_steps_at_end"),
    }
    _write(run_dir, data, [r for r in replays if r.get("stage") != n] + [entry], None)
