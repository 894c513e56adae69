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

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from tandem import checkpoint
from tandem.config import PPOConfig, atomic_write_text
from tandem.envs.sb3 import SB3VecEnv
from tandem.skills.policy import CheckpointError, SkillPolicy, skill_header
from tandem.skills.ppo import (
    INFO_KEYS,
    NEIGHBOUR_INFO_KEYS,
    RESUME_ERRORS,
    AdaptiveLR,
    Progress,
    TandemPPO,
    ppo_kwargs,
    resume_message,
    truncate_log,
)
from tandem.util import atomic_write

__all__ = ["AdaptiveLR", "TandemPPO", "build", "export_policy", "save_checkpoint", "train"]
"""``AdaptiveLR`` and ``TandemPPO`` stay importable from here: resume files (``model.zip``)
written before :mod:`tandem.skills.ppo` existed name this module for their pickled rate."""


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
        raise CheckpointError(resume_message(files[0], e)) from None
    try:
        model = TandemPPO.load(str(files[1]), env=venv, device="cpu")
    except RESUME_ERRORS as e:
        raise CheckpointError(resume_message(files[1], e)) from None
    return model, venv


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
        truncate_log(run_dir / "progress.csv", model.num_timesteps)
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
    cb = Progress(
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
