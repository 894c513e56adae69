"""Training curves from a run's progress.csv: success rate and return vs steps and minutes."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

from tandem.config import ConfigError

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

LOG_COLUMNS = ("env_steps", "episodes", "success_rate")
"""The columns of a training log (``progress.csv``) the curves read."""


def _log_rows(csv_path: str | Path) -> list[dict]:
    """A progress.csv's rows in step order. A resumed run re-logs the rollouts after its
    checkpoint: the last row per step count is kept."""
    rows = list(csv.DictReader(Path(csv_path).open()))
    if not rows:
        raise ConfigError(f"{str(csv_path)!r} has no rows: a training log (progress.csv) has one per rollout")
    missing = [c for c in LOG_COLUMNS if c not in rows[0]]
    if missing:
        raise ConfigError(f"{str(csv_path)!r} is not a training progress.csv: no column {', '.join(missing)}")
    return sorted({int(float(r["env_steps"])): r for r in rows}.values(), key=lambda r: float(r["env_steps"]))


def _success_curve(csv_path: str | Path, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, training success) of a progress.csv: success over the episodes that ended in
    the last ``window`` rollouts (weighted by their counts)."""
    rows = _log_rows(csv_path)
    steps = np.array([float(r["env_steps"]) for r in rows])
    n = np.array([int(r["episodes"]) for r in rows], float)
    ok = np.array([float(r["success_rate"]) if int(r["episodes"]) else 0.0 for r in rows]) * n
    kernel = np.ones(window)
    hits, eps = np.convolve(ok, kernel)[: len(ok)], np.convolve(n, kernel)[: len(n)]
    return steps, np.divide(hits, eps, out=np.full_like(hits, np.nan), where=eps > 0)


def compare_training_curves(
    runs: dict[str, str | Path], out: str | Path, title: str = "", window: int = 20, step_unit: str = "env steps"
) -> Path:
    """Training success against env steps of several runs (label -> progress.csv) in one chart,
    each smoothed over its last ``window`` rollouts."""
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for label, path in runs.items():
        steps, sr = _success_curve(path, window)
        ax.plot(steps / 1e6, sr, label=label)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(f"{step_unit} (M)")
    ax.set_ylabel(f"training success (last {window} rollouts)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out, title)


def plot_training_curve(csv_path: str | Path, out: str | Path, title: str = "", step_unit: str = "env steps") -> Path:
    """Two rows (success rate, mean step reward) x two columns (steps, wall minutes);
    ``step_unit`` names what the log's ``env_steps`` column counts (hrl: decisions)."""
    rows = _log_rows(csv_path)
    steps = np.array([float(r["env_steps"]) for r in rows])
    mins = np.array([float(r["wall_minutes"]) for r in rows])
    # Success is logged per rollout over the episodes that ended in it; carry the last value
    # through rollouts where none ended.
    sr = np.array([float(r["success_rate"]) if int(r["episodes"]) else np.nan for r in rows])
    for i in range(1, len(sr)):
        if np.isnan(sr[i]):
            sr[i] = sr[i - 1]
    # The env's own step reward where the log has it (since it was logged), else PPO's normalised one
    raw = all(r.get("mean_raw_reward") not in (None, "") for r in rows)
    ret = np.array([float(r["mean_raw_reward"] if raw else r["mean_reward"]) for r in rows])
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), sharey="row")
    for col, (x, label) in enumerate(((steps / 1e6, f"{step_unit} (M)"), (mins, "wall-clock minutes"))):
        ax[0, col].plot(x, sr, color="#54a24b")
        ax[0, col].set_ylim(-0.02, 1.02)
        ax[1, col].plot(x, ret, color="#4c78a8")
        ax[1, col].set_xlabel(label)
    ax[0, 0].set_ylabel("success rate")
    ax[1, 0].set_ylabel("mean step reward" if raw else "mean step reward (normalised)")
    return _save(fig, out, title)


def plot_scheduler_curve(csv_path: str | Path, out: str | Path, title: str = "") -> Path:
    """Behaviour-cloning curves from a scheduler's metrics.csv: loss and per-arm skill accuracy
    per epoch, train and validation."""
    rows = list(csv.DictReader(Path(csv_path).open()))
    if not rows:
        raise ValueError(f"{csv_path} has no rows")
    epoch = np.array([int(r["epoch"]) for r in rows])

    def col(name):
        return np.array([float(r.get(name, "nan") or "nan") for r in rows])

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for split, ls in (("train", "-"), ("val", "--")):
        ax[0].plot(epoch, col(f"{split}_loss"), ls, color="#4c78a8", label=split)
        for arm, c in (("left", "#4c78a8"), ("right", "#f58518")):
            ax[1].plot(epoch, col(f"{split}_skill_acc_{arm}"), ls, color=c, label=f"{arm} ({split})")
        ax[2].plot(epoch, col(f"{split}_omega_mae"), ls, color="#54a24b", label=split)
    for a, label in zip(ax, ("loss", "skill accuracy", "omega MAE"), strict=True):
        a.set_xlabel("epoch")
        a.set_ylabel(label)
        a.legend(fontsize=8)
    return _save(fig, out, title)


def _save(fig, out: str | Path, title: str) -> Path:
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
