"""The PPO that every tandem learner shares (skills, hrl's decisions, rl-scratch): stable-baselines3's
``PPO`` with its update threads and an optional KL-adaptive learning rate (:class:`TandemPPO`),
the arguments it takes from a :class:`~tandem.config.PPOConfig` (:func:`ppo_kwargs`), the
per-rollout log, progress bar and checkpoint timing (:class:`Progress`), and the resume helpers.
A skill's training run is :mod:`tandem.skills.train`."""

from __future__ import annotations

import csv
import os
import pickle
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from tqdm import tqdm

from tandem.config import PPOConfig, atomic_write_text

INFO_KEYS = ("ever_succeeded", "first_success_step", "off_table")
NEIGHBOUR_INFO_KEYS = ("neighbour_mode", "neighbour_displaced")
"""Also passed on for a task with a neighbour (tandem.skills.neighbour)."""


class Progress(BaseCallback):
    """Logs per rollout (CSV + tqdm bar), checkpoints every few rollouts."""

    def __init__(
        self,
        run_dir: Path,
        total: int,
        every: int,
        policy_hz: float,
        save_fn,
        stop_success: float = 2.0,
        min_steps: int = 0,
        neighbour: bool = False,
        posture: Callable[[int], None] | None = None,
    ):
        super().__init__()
        self.posture = posture
        self.stop_success, self.min_steps = stop_success, min_steps
        self.recent: list[float] = []
        self.stop = False
        self.run_dir, self.total, self.every, self.policy_hz = run_dir, total, every, policy_hz
        self.save_fn = save_fn
        self.ep_success: list[float] = []
        self.ep_time: list[float] = []
        self.ep_displaced: list[float] = []
        self.raw_reward = [0.0, 0]  # the rollout's sum of unnormalised step rewards, and their count
        self.neighbour = neighbour
        self.rollouts = 0
        self.save_due = False
        self.t0 = time.time()
        self.bar = None
        self.csv_path = run_dir / "progress.csv"

    def _on_training_start(self) -> None:
        self._norm = self.model.get_vec_normalize_env()  # None for hrl's decisions
        self.bar = tqdm(
            total=self.total,
            initial=self.num_timesteps,
            unit="step",
            unit_scale=True,
            desc="train",
            dynamic_ncols=True,
        )
        self.t0 = time.time() - self._previous_minutes() * 60

    def _previous_minutes(self) -> float:
        if not self.csv_path.exists():
            return 0.0
        rows = list(csv.DictReader(self.csv_path.open()))
        return float(rows[-1]["wall_minutes"]) if rows else 0.0

    def _on_step(self) -> bool:
        dones = self.locals["dones"]
        infos = self.locals["infos"]
        for i in np.flatnonzero(dones):
            ok = bool(infos[i]["ever_succeeded"])
            self.ep_success.append(float(ok))
            if ok:
                self.ep_time.append(infos[i]["first_success_step"] / self.policy_hz)
            if self.neighbour and infos[i]["neighbour_mode"] != 0:
                self.ep_displaced.append(float(infos[i]["neighbour_displaced"]))
        # the env's own rewards: VecNormalize keeps them; hrl's decisions pass them unnormalised
        rewards = self._norm.get_original_reward() if self._norm is not None else self.locals["rewards"]
        self.raw_reward[0] += float(np.sum(rewards))
        self.raw_reward[1] += int(np.size(rewards))
        self.bar.update(self.training_env.num_envs)
        return not self.stop

    def _on_rollout_start(self) -> None:
        # A checkpoint due at the last rollout's end is written now, after that rollout's
        # update: written before it, a resume would collect the rollout again without ever
        # applying its update (one PPO update lost per resume).
        if self.save_due:
            self.save_fn()
            self.save_due = False
        if self.posture is not None:
            self.posture(self.num_timesteps)

    def _on_rollout_end(self) -> None:
        self.rollouts += 1
        sr = float(np.mean(self.ep_success)) if self.ep_success else 0.0
        row = {
            "env_steps": self.num_timesteps,
            "wall_minutes": (time.time() - self.t0) / 60,
            "success_rate": sr,
            "episodes": len(self.ep_success),
            "mean_time_to_success_s": float(np.mean(self.ep_time)) if self.ep_time else float("nan"),
            # PPO's reward (VecNormalize scales it) and the task's own, as the env returned it
            "mean_reward": float(np.mean(self.locals["rollout_buffer"].rewards)),
            "mean_raw_reward": self.raw_reward[0] / max(self.raw_reward[1], 1),
            # The rate of this rollout's update (the adaptive schedule moves it).
            "learning_rate": float(self.model.lr_schedule(self.model._current_progress_remaining)),
        }
        if self.neighbour:
            row["neighbour_displaced_share"] = float(np.mean(self.ep_displaced)) if self.ep_displaced else float("nan")
        self.bar.set_postfix(success=f"{sr:.2f}", refresh=False)
        new = not self.csv_path.exists()
        # A resumed log keeps the columns it began with (logs from before a column was added).
        fields = list(row) if new else self.csv_path.open().readline().strip().split(",")
        with self.csv_path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        if self.ep_success:
            self.recent = (self.recent + [sr])[-3:]
        if len(self.recent) == 3 and min(self.recent) >= self.stop_success and self.num_timesteps >= self.min_steps:
            self.stop = True
        self.ep_success.clear()
        self.ep_time.clear()
        self.ep_displaced.clear()
        self.raw_reward = [0.0, 0]
        if self.rollouts % self.every == 0:
            self.save_due = True

    def _on_training_end(self) -> None:
        self.bar.close()


LR_BOUNDS = (1e-5, 1e-2)
"""The adaptive learning rate stays within these."""


class AdaptiveLR:
    """A learning rate steered by each update's KL (``PPOConfig.lr_schedule = "adaptive"``).

    SB3 calls it like a schedule (with its progress, which it ignores) before each update;
    :meth:`update` moves it after each. Its state pickles with the model, so --resume goes on
    from the rate it had.
    """

    def __init__(self, start: float, target_kl: float, bounds: tuple[float, float] = LR_BOUNDS):
        self.lr, self.target_kl, self.bounds = float(start), float(target_kl), bounds

    def __call__(self, progress_remaining: float) -> float:
        return self.lr

    def update(self, kl: float) -> None:
        """Divide by 1.5 after a mean approximate KL above 2 x target, multiply below half of it."""
        if kl > 2.0 * self.target_kl:
            self.lr = max(self.bounds[0], self.lr / 1.5)
        elif kl < 0.5 * self.target_kl:
            self.lr = min(self.bounds[1], self.lr * 1.5)

    def __repr__(self) -> str:
        return f"AdaptiveLR(lr={self.lr:.3g}, target_kl={self.target_kl})"


class TandemPPO(PPO):
    """stable-baselines3 PPO with gradient updates on ``update_threads`` torch threads (rollouts
    keep one) and the adaptive learning rate. Loads checkpoints written by plain ``PPO``.
    (torch's fused Adam was no faster here: 0.48 against 0.44 s CPU per update of 4,096 steps.)"""

    def __init__(self, *args, update_threads: int = 1, **kwargs):
        super().__init__(*args, **kwargs)
        self.update_threads = update_threads
        # tandem writes its own training log (progress.csv); SB3's default logger would make an
        # empty tempdir/SB3-<date> folder on every learn() call. One without outputs still
        # keeps the values that train() reads back (train/approx_kl).
        self.set_logger(Logger(folder=None, output_formats=[]))

    def train(self) -> None:
        before = torch.get_num_threads()
        torch.set_num_threads(getattr(self, "update_threads", 1) or os.cpu_count() or 1)
        try:
            super().train()
        finally:
            torch.set_num_threads(before)
        if isinstance(self.learning_rate, AdaptiveLR):
            kl = self.logger.name_to_value.get("train/approx_kl")
            if kl is not None and np.isfinite(kl):
                self.learning_rate.update(float(kl))
            self.logger.record("train/adaptive_lr", self.learning_rate.lr)


def learning_rate(ppo: PPOConfig):
    """The SB3 ``learning_rate`` argument: a float, or an :class:`AdaptiveLR`."""
    if ppo.lr_schedule == "adaptive":
        return AdaptiveLR(ppo.learning_rate, ppo.target_kl)
    return ppo.learning_rate


def ppo_kwargs(ppo: PPOConfig) -> dict:
    """The SB3 ``PPO`` arguments every tandem PPO run takes from its config."""
    return {
        "batch_size": ppo.batch_size,
        "n_epochs": ppo.n_epochs,
        "learning_rate": learning_rate(ppo),
        "gamma": ppo.gamma,
        "gae_lambda": ppo.gae_lambda,
        "clip_range": ppo.clip_range,
        "ent_coef": ppo.ent_coef,
        "seed": ppo.seed,
        "device": "cpu",
        "verbose": 0,
    }


RESUME_ERRORS = (
    ValueError,
    AssertionError,
    EOFError,
    KeyError,
    IndexError,
    TypeError,
    AttributeError,
    ImportError,
    RuntimeError,
    OSError,
    pickle.UnpicklingError,
)
"""What stable-baselines3 raises on resume files that are corrupt (a truncated zip, a garbled
pickle) or made for another task (its observation or action space differs: an assertion)."""


def resume_message(path: Path, e: Exception) -> str:
    """The one-line refusal of a resume file that ``path`` could not load with (``e``)."""
    return (
        f"cannot resume from {str(path)!r}: {type(e).__name__}: {str(e) or 'unreadable'} (corrupt, or made for another "
        "skill, task or config: resume with the run's own settings, or train into a new --run-dir)"
    )


def truncate_log(path: Path, steps: int) -> None:
    """Drop log rows written after the checkpoint a resume starts from (they will be redone),
    and a row cut off mid-line by the interruption (other fields than the header's, or an
    unreadable step count), so that the resumed rows start on a line of their own."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    header, body = rows[0], rows[1:]
    where = header.index("env_steps") if "env_steps" in header else None

    def kept(row: list[str]) -> bool:
        if len(row) != len(header) or where is None:
            return False
        try:
            return int(float(row[where])) <= steps
        except ValueError:
            return False

    keep = [r for r in body if kept(r)]
    if len(keep) == len(body) and path.read_text().endswith("\n"):
        return
    atomic_write_text(path, "\n".join(",".join(r) for r in [header, *keep]) + "\n")
