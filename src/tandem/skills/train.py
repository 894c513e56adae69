"""``tandem train-skill``: PPO (stable-baselines3) on a skill's batched task, resumable.

Files in the run directory (written atomically):
    config.json           resolved skill and training config
    progress.csv          one row per PPO rollout: env steps, wall minutes, success rate, time to
                          success, mean step reward (PPO's normalised one and the env's own,
                          ``mean_raw_reward``), learning rate; with a neighbour, also the share
                          of its episodes in which it was displaced
    resume/model.zip      SB3 model (library format: only for --resume; it unpickles)
    resume/vecnormalize.pkl
    policy.safetensors    the actor weights, for use (no pickle), with a header naming them
                          (tandem.checkpoint)
    obs_norm.json         observation normalisation (mean, var, clip, epsilon)
"""

from __future__ import annotations

import csv
import json
import os
import pickle
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize
from tqdm import tqdm

from tandem import checkpoint
from tandem.config import PPOConfig, atomic_write_text
from tandem.envs.sb3 import SB3VecEnv
from tandem.skills.policy import CheckpointError, SkillPolicy, skill_header
from tandem.util import atomic_write

INFO_KEYS = ("ever_succeeded", "first_success_step", "off_table")
NEIGHBOUR_INFO_KEYS = ("neighbour_mode", "neighbour_displaced")
"""Also passed on for a task with a neighbour (tandem.skills.neighbour)."""


class _Progress(BaseCallback):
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


def export_policy(model: PPO, venv: VecNormalize, run_dir: Path) -> None:
    """Write the actor as safetensors, with the header that names it (``tandem.checkpoint``:
    skill or baseline name and sizes, hashes of ``run_dir/config.json`` and of the
    normalisation), and the observation normalisation as JSON."""
    cfg_path = run_dir / "config.json"
    if not cfg_path.is_file():
        raise CheckpointError(f"cannot export to {str(run_dir)!r}: it has no config.json to name the weights")
    state = {k: v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}
    rms = venv.obs_rms
    norm_text = json.dumps(
        {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "clip_obs": venv.clip_obs, "epsilon": venv.epsilon}
    )
    header = skill_header(json.loads(cfg_path.read_text()), json.loads(norm_text), state, str(run_dir))
    checkpoint.write(run_dir / "policy.safetensors", state, header)
    atomic_write_text(run_dir / "obs_norm.json", norm_text + "\n")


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


def build(task, ppo: PPOConfig, run_dir: str | Path | None = None, resume: bool = False, init_from: str | None = None):
    """The PPO model and its normalising env on ``task`` (fresh, or loaded from
    ``run_dir/resume`` with ``resume``); what :func:`train` runs and ``tandem bench --train`` times.
    ``init_from``: a fresh model starts from that skill checkpoint's weights and observation
    normalisation (:func:`init_from_checkpoint`)."""
    torch.set_num_threads(1)
    neighbour = getattr(task, "neighbour", None) is not None
    base = SB3VecEnv(task, info_keys=INFO_KEYS + (NEIGHBOUR_INFO_KEYS if neighbour else ()))
    resume_dir = Path(run_dir) / "resume" if run_dir is not None else None
    if resume and resume_dir is not None and (resume_dir / "model.zip").exists():
        model, venv = _load_resume(resume_dir, base)
        model.update_threads = ppo.update_threads  # a property of this machine, not of the run
        return model, venv
    if resume:
        print(f"no checkpoint at {resume_dir / 'model.zip' if resume_dir else None}: starting fresh")
    venv = VecNormalize(base, norm_obs=True, norm_reward=True, gamma=ppo.gamma, clip_obs=10.0)
    model = TandemPPO(
        "MlpPolicy",
        venv,
        n_steps=ppo.n_steps,
        policy_kwargs={"net_arch": list(ppo.net_arch), "log_std_init": ppo.log_std_init},
        update_threads=ppo.update_threads,
        **ppo_kwargs(ppo),
    )
    if init_from:
        init_from_checkpoint(model, venv, init_from, task)
    return model, venv


INIT_NORM_COUNT = 1e6
"""The sample count the observation statistics of ``init_from`` start with: a fine-tune's
first rollouts (16 k steps each) move them a little, not back to scratch."""


def init_from_checkpoint(model: TandemPPO, venv: VecNormalize, path: str | Path, task) -> None:
    """Start ``model`` from a shipped skill checkpoint: its actor, critic and action noise
    (``policy.safetensors``, which holds the whole SB3 policy) and its observation
    normalisation (``obs_norm.json``). The reward normalisation, the optimiser's moments and
    the adaptive learning rate start afresh: a fine-tune, not a resume (the library files a
    resume needs are not shipped). Refuses a checkpoint of another skill, observation size
    (the neighbour variant's is larger) or network."""
    spec = task.spec
    SkillPolicy.load(path, skill=spec.name, obs_dim=task.obs_dim, action_dim=spec.action_dim)  # checks it all
    tensors, _ = checkpoint.read(Path(path) / "policy.safetensors")
    norm = json.loads((Path(path) / "obs_norm.json").read_text())
    try:
        model.policy.load_state_dict(tensors)
    except RuntimeError as e:
        raise CheckpointError(
            f"--init-from {str(path)!r}: its weights do not fit this run's policy ({e}); accepted a checkpoint "
            "of the same skill trained with the same --ppo.net-arch"
        ) from None
    venv.obs_rms.mean = np.asarray(norm["mean"], dtype=np.float64)
    venv.obs_rms.var = np.asarray(norm["var"], dtype=np.float64)
    venv.obs_rms.count = INIT_NORM_COUNT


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


def _load_resume(resume_dir: Path, base) -> tuple[TandemPPO, VecNormalize]:
    """The model and normaliser of ``resume_dir`` on env ``base``; a :class:`CheckpointError`
    naming the file if either is corrupt or was made for another task."""
    files = (resume_dir / "vecnormalize.pkl", resume_dir / "model.zip")
    for f in files:
        if not f.is_file():
            raise CheckpointError(f"cannot resume from {str(resume_dir)!r}: {f.name} is missing")
    try:
        venv = VecNormalize.load(str(files[0]), base)
    except RESUME_ERRORS as e:
        raise CheckpointError(_resume_message(files[0], e)) from None
    try:
        model = TandemPPO.load(str(files[1]), env=venv, device="cpu")
    except RESUME_ERRORS as e:
        raise CheckpointError(_resume_message(files[1], e)) from None
    return model, venv


def _resume_message(path: Path, e: Exception) -> str:
    return (
        f"cannot resume from {str(path)!r}: {type(e).__name__}: {str(e) or 'unreadable'} (corrupt, or made for another "
        "skill, task or config: resume with the run's own settings, or train into a new --run-dir)"
    )


def save_checkpoint(model: TandemPPO, venv: VecNormalize, run_dir: Path) -> None:
    """Write the resume files (model, normalisation) and the exported policy, atomically."""
    atomic_write(run_dir / "resume" / "model.zip", lambda p: model.save(str(p)))
    atomic_write(run_dir / "resume" / "vecnormalize.pkl", lambda p: venv.save(str(p)))
    export_policy(model, venv, run_dir)


def train(
    task,
    ppo: PPOConfig,
    run_dir: str | Path,
    resume: bool = False,
    config_dict: dict | None = None,
    init_from: str | None = None,
):
    """Train PPO on ``task`` (a VecTask) into ``run_dir``, a fresh run from the weights of
    ``init_from`` if given (:func:`build`); returns the model."""
    run_dir = Path(run_dir)
    (run_dir / "resume").mkdir(parents=True, exist_ok=True)
    neighbour = getattr(task, "neighbour", None) is not None
    resuming = resume and (run_dir / "resume" / "model.zip").exists()
    model, venv = build(task, ppo, run_dir, resume, None if resuming else init_from)
    if resuming:
        _truncate_log(run_dir / "progress.csv", model.num_timesteps)
    else:
        (run_dir / "progress.csv").unlink(missing_ok=True)
    # The config goes beside the weights it describes: a resume's with its next checkpoint (the
    # exported policy's header hashes it), a fresh run's now (a fine-tune cut off before its
    # first checkpoint starts again from what it records).
    config_text = None if config_dict is None else json.dumps(config_dict, indent=2, default=str) + "\n"
    if config_text is not None and not resuming:
        atomic_write_text(run_dir / "config.json", config_text)

    def save() -> None:
        if config_text is not None:
            atomic_write_text(run_dir / "config.json", config_text)
        save_checkpoint(model, venv, run_dir)

    remaining = max(0, ppo.total_steps - model.num_timesteps)
    cb = _Progress(
        run_dir,
        ppo.total_steps,
        ppo.checkpoint_every,
        task.env.cfg.policy_hz,
        save,
        ppo.stop_success,
        ppo.min_steps,
        neighbour,
        posture_curriculum(task, ppo),
    )
    model.learn(remaining, callback=cb, reset_num_timesteps=False, progress_bar=False)
    save()
    return model


def posture_curriculum(task, ppo: PPOConfig) -> Callable[[int], None] | None:
    """The setter of the task's start-posture noise for env step t (``ppo.posture_ramp_steps``);
    None without a curriculum. Episodes reset after it is set start from the new noise."""
    if ppo.posture_ramp_steps <= 0:
        return None
    env = task.env
    final = float(env.cfg.start_q_noise)

    def set_noise(t: int) -> None:
        frac = min(1.0, t / ppo.posture_ramp_steps)
        env.start_q_noise = ppo.posture_ramp_from + frac * (final - ppo.posture_ramp_from)

    return set_noise


def _truncate_log(path: Path, steps: int) -> None:
    """Drop log rows written after the checkpoint a resume starts from (they will be redone)."""
    if not path.exists():
        return
    rows = list(csv.DictReader(path.open()))
    keep = [r for r in rows if int(float(r["env_steps"])) <= steps]
    if len(keep) == len(rows):
        return
    lines = [",".join(rows[0].keys())] + [",".join(r.values()) for r in keep]
    atomic_write_text(path, "\n".join(lines) + "\n")
