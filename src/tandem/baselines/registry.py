"""The RL baselines by name: one entry each carries its config, PPO settings, step unit,
trainer and checkpoint loader, read by ``train-baseline``, ``ship-baseline``, ``eval``
(:mod:`tandem.eval.methods`), ``reproduce`` and the report's curves.

========  ===================================================================================
field     meaning
========  ===================================================================================
name      the method name (``tandem eval --method``), also the checkpoint folder's prefix
config    its task/encoding config dataclass (``objects``, ``num_envs``)
step_unit what one PPO step (a ``progress.csv`` ``env_steps`` row) counts
num_envs  default parallel episodes
flat      runs without the executor (its own rollout, no schedule): rl-scratch
========  ===================================================================================

To add a baseline: its module (config, trainer runner, ``load``) in this package and one
:func:`register` call below (``docs/ARCHITECTURE.md``, *Adding a baseline*).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tandem.baselines import hrl, rl_scratch
from tandem.baselines.checkpoint import checkpoint_dir, library_env_steps, load_baseline_config
from tandem.baselines.decision_ppo import train_decisions
from tandem.config import ConfigError, PPOConfig
from tandem.skills.train import train
from tandem.viz.curves import plot_training_curve


@dataclass(frozen=True)
class Baseline:
    """One RL baseline (module docstring)."""

    name: str
    config: type
    step_unit: str
    """What a ``progress.csv`` ``env_steps`` row counts, plural (curves' axis)."""
    step_name: str
    """One step, as ``config.json`` names it."""
    num_envs: int
    make_runner: Callable[[Any, Callable[[], Any], int], Any]
    """(config, load_library, seed) -> what the trainer runs on (a task or a decision collector)."""
    train: Callable[..., Any]
    """(runner, ppo, out, resume=, config_dict=) -> None: PPO with CSV log, bar, resume."""
    ppo: Callable[[int, int], PPOConfig]
    """(total_steps, seed) -> its default PPO settings."""
    load: Callable[..., Any]
    """(checkpoint dir, scene, num_envs, seed) -> its runner (flat; also ``perturb``,
    ``first_episode``), or (checkpoint dir, scene, num_envs, seed, library=None) -> its
    scheduler (hierarchical; ``library``: the skills it will run, for its checks)."""
    flat: bool = False
    default_steps: Callable[[str], tuple[int, str]] | None = None
    """(skills dir) -> its default budget and why; None: give ``--total-steps``."""

    def load_config(self, path: str | Path, objects: int | str = "K"):
        return load_baseline_config(path, self.name, self.config, objects)

    def checkpoint(self, objects: int, root: str | Path = "checkpoints/baselines") -> Path:
        return checkpoint_dir(self.name, objects, root)


_BASELINES: dict[str, Baseline] = {}


def register(baseline: Baseline) -> None:
    if baseline.name in _BASELINES:
        raise ConfigError(f"baseline {baseline.name!r} is registered already")
    _BASELINES[baseline.name] = baseline


def names() -> list[str]:
    return sorted(_BASELINES)


def get(name: str) -> Baseline:
    if name not in _BASELINES:
        raise ConfigError(f"unknown baseline {name!r}: accepted {names()}")
    return _BASELINES[name]


HRL_DEFAULT_DECISIONS = 300_000
"""hrl's default budget, decisions (see ``tandem train-baseline --help``)."""
_COMMON = {"gamma": 0.99, "gae_lambda": 0.95, "stop_success": 2.0, "min_steps": 0}
"""Neither baseline stops early: each trains for its whole budget."""


def _rl_scratch_ppo(total_steps: int, seed: int) -> PPOConfig:
    """The skills' settings with a longer rollout (64 steps x 128 envs) and horizon (gamma 0.99:
    a 10-20 s episode is 200-400 steps)."""
    return PPOConfig(
        n_steps=64,
        batch_size=2048,
        n_epochs=5,
        ent_coef=0.0,
        checkpoint_every=10,
        seed=seed,
        total_steps=total_steps,
        **_COMMON,
    )


def _hrl_ppo(total_steps: int, seed: int) -> PPOConfig:
    """One step is one decision (about 10-30 per episode); a rollout is a batch of whole episodes
    (``n_steps`` unused), 10 epochs of minibatches of 256 decisions, an entropy bonus for the
    discrete choices."""
    return PPOConfig(
        n_steps=64,
        batch_size=256,
        n_epochs=10,
        ent_coef=0.01,
        checkpoint_every=5,
        seed=seed,
        total_steps=total_steps,
        **_COMMON,
    )


def _library_budget(skills: str) -> tuple[int, str]:
    lib = library_env_steps(skills)
    total = sum(lib.values())
    return total, f"{total:,} env steps: the shipped skill library's total ({skills}: {lib})"


register(
    Baseline(
        name=rl_scratch.NAME,
        config=rl_scratch.RLScratchConfig,
        step_unit="env steps",
        step_name="env step (20 Hz)",
        num_envs=128,
        make_runner=lambda cfg, library, seed: rl_scratch.make_task(cfg, seed=seed),
        train=train,
        ppo=_rl_scratch_ppo,
        load=lambda path, scene, num_envs, seed, perturb=None, first_episode=0: rl_scratch.RLScratchRunner.load(
            path, scene, num_envs, seed, perturb, first_episode
        ),
        flat=True,
        default_steps=_library_budget,
    )
)
register(
    Baseline(
        name=hrl.NAME,
        config=hrl.HRLConfig,
        step_unit="decisions",
        step_name="decision",
        num_envs=64,
        make_runner=lambda cfg, library, seed: hrl.DecisionCollector(cfg, library(), seed=seed),
        train=train_decisions,
        ppo=_hrl_ppo,
        load=lambda path, scene, num_envs, seed, library=None: hrl.HRLScheduler.load(path, scene, library),
        default_steps=lambda skills: (HRL_DEFAULT_DECISIONS, f"{HRL_DEFAULT_DECISIONS:,} decisions (the default)"),
    )
)


def plot_curve(name: str, objects: int, csv_path: str | Path, out: str | Path) -> Path:
    """A baseline's training curve from its ``progress.csv``."""
    title = f"{name}, {objects} object(s): PPO training"
    return plot_training_curve(csv_path, out, title=title, step_unit=get(name).step_unit)
