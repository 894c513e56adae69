"""The RL baselines by name: their configs, default PPO settings, run and checkpoint paths.

A baseline checkpoint directory (``checkpoints/baselines/<name>-<K>obj``) holds what a skill
checkpoint holds: ``policy.safetensors`` (the SB3 actor), ``obs_norm.json``, ``config.json``
(command, seed, commit, ``baseline``, the resolved ``config`` and ``ppo``) and
``progress.csv``; shipped ones add ``training_curve.png`` and ``eval.json``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tandem.baselines.hrl import HRLConfig
from tandem.baselines.rl_scratch import RLScratchConfig
from tandem.config import ConfigError, PPOConfig, from_dict
from tandem.task.library import SKILLS

CONFIGS: dict[str, type] = {"rl-scratch": RLScratchConfig, "hrl": HRLConfig}
STEP_UNITS = {"rl-scratch": "env steps", "hrl": "decisions"}
"""What a baseline's ``progress.csv`` counts in its ``env_steps`` column."""


def names() -> list[str]:
    return sorted(CONFIGS)


def check_name(name: str) -> None:
    if name not in CONFIGS:
        raise ConfigError(f"unknown baseline {name!r}: accepted {names()}")


def run_dir(name: str, objects: int) -> Path:
    """Default training run directory."""
    return Path("runs/baselines") / f"{name}-{objects}obj"


def checkpoint_dir(name: str, objects: int, root: str | Path = "checkpoints/baselines") -> Path:
    """Where ``tandem ship-baseline`` puts a baseline and ``tandem eval`` looks for it."""
    return Path(root) / f"{name}-{objects}obj"


def default_ppo(name: str, total_steps: int, seed: int) -> PPOConfig:
    """PPO settings of each baseline (stable-baselines3 names).

    rl-scratch: the skills' settings with a longer rollout (64 steps x 128 envs) and horizon
    (gamma 0.99: a 10-20 s episode is 200-400 steps). hrl: one step is one decision (about 10-30
    per episode); a rollout is a batch of whole episodes (``n_steps`` unused), 10 epochs of
    minibatches of 256 decisions, an entropy bonus for the discrete choices. Neither stops
    early: each trains for its whole budget.
    """
    check_name(name)
    common = {"total_steps": total_steps, "gamma": 0.99, "gae_lambda": 0.95, "stop_success": 2.0, "min_steps": 0}
    if name == "rl-scratch":
        return PPOConfig(
            n_steps=64, batch_size=2048, n_epochs=5, ent_coef=0.0, checkpoint_every=10, seed=seed, **common
        )
    return PPOConfig(n_steps=64, batch_size=256, n_epochs=10, ent_coef=0.01, checkpoint_every=5, seed=seed, **common)


HRL_DEFAULT_DECISIONS = 300_000
"""hrl's default budget, decisions (see ``tandem train-baseline --help``)."""


def library_env_steps(root: str | Path = "checkpoints/skills") -> dict[str, int]:
    """Env steps each shipped learned skill trained for (last row of its progress.csv)."""
    out = {}
    for name in SKILLS[1:]:
        path = Path(root) / name / "progress.csv"
        if not path.is_file():
            raise ConfigError(f"skill library {str(root)!r} has no {name}/progress.csv: ship the skills first")
        rows = list(csv.DictReader(path.open()))
        if not rows:
            raise ConfigError(f"{str(path)!r} has no rows")
        out[name] = int(float(rows[-1]["env_steps"]))
    return out


def load_baseline_config(path: str | Path, name: str, objects: int | str = "K"):
    """The resolved config a baseline checkpoint was trained with; clear errors if it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise ConfigError(
            f"baseline checkpoint {str(path)!r} does not exist: train and ship it "
            f"(tandem train-baseline {name} --objects {objects}, then tandem ship-baseline {name} --objects {objects})"
        )
    check_name(name)
    cfg_path = path / "config.json"
    try:
        data = json.loads(cfg_path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"baseline checkpoint {str(path)!r} has no config.json") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{str(cfg_path)!r} is not valid JSON: {e}") from None
    found = data.get("baseline")
    if found != name:
        raise ConfigError(f"checkpoint {str(path)!r} is for baseline {found!r}, not {name!r}")
    return from_dict(CONFIGS[name], data["config"])


def plot_curve(name: str, objects: int, csv_path: str | Path, out: str | Path) -> Path:
    """A baseline's training curve from its ``progress.csv``."""
    from tandem.viz.curves import plot_training_curve

    title = f"{name}, {objects} object(s): PPO training"
    return plot_training_curve(csv_path, out, title=title, step_unit=STEP_UNITS[name])
