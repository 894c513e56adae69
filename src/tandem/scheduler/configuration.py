"""Configuration of the Transformer scheduler and of its behaviour-cloning training."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tandem.config import ConfigError

SCHEDULER_DEMOS = {"ours": "parallel", "sequential": "sequential", "single-arm": "single-arm"}
"""Transformer-scheduler method -> the expert mode of its demos."""


@dataclass(frozen=True)
class SchedulerConfig:
    """Model shape and loss weights."""

    window: int = 10
    """Observation-history length the model reads (must match the demo files)."""
    d_model: int = 128
    n_layers: int = 2
    n_heads: int = 4
    d_ff: int = 256
    dropout: float = 0.1
    lambda_omega: float = 10.0
    """Weight of the omega MSE against the cross-entropies (omega is in m and rad)."""
    lambda_object: float = 1.0
    """Weight of the target-object cross-entropy."""
    condition_arms: bool = True
    """The right arm's heads see the left arm's choice: p(left) p(right | left). False: two
    independent per-arm heads (both arms then pushed at once where the expert had either do
    it; see ``tandem.scheduler.modeling``)."""

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ConfigError(f"--model.window = {self.window!r} is invalid: accepted >= 1")
        for name in ("d_model", "n_layers", "n_heads", "d_ff"):
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"--model.{name.replace('_', '-')} = {getattr(self, name)!r} is invalid: accepted >= 1"
                )
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"--model.dropout = {self.dropout!r} is invalid: accepted 0 <= dropout < 1")
        if self.d_model % self.n_heads:
            raise ConfigError(
                f"--model.d-model = {self.d_model} is invalid: accepted a multiple of --model.n-heads = {self.n_heads}"
            )
        for name in ("lambda_omega", "lambda_object"):
            if getattr(self, name) < 0:
                raise ConfigError(
                    f"--model.{name.replace('_', '-')} = {getattr(self, name)!r} is invalid: accepted >= 0"
                )


@dataclass(frozen=True)
class TrainConfig:
    """Behaviour-cloning optimisation."""

    epochs: int = 30
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    val_fraction: float = 0.1
    """Share of demos (whole episodes) held out for validation."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"--train.val-fraction = {self.val_fraction!r} is invalid: accepted 0 <= v < 1")
        if not 0.0 < self.lr < math.inf:
            raise ConfigError(f"--train.lr = {self.lr!r} is invalid: accepted a finite number > 0")
        if not 0.0 <= self.weight_decay < math.inf:
            raise ConfigError(f"--train.weight-decay = {self.weight_decay!r} is invalid: accepted a finite number >= 0")
        for flag, value in (("--train.epochs", self.epochs), ("--train.batch-size", self.batch_size)):
            if value < 1:
                raise ConfigError(f"{flag} = {value!r} is invalid: accepted an integer >= 1")
