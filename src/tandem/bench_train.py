"""``tandem bench --train SKILL``: PPO's env-steps/s against the env-only rate, and where the time goes.

One process, one skill config, two copies of the skill's batched task:

- the **trained** task runs the real training path: the model and callback of
  :mod:`tandem.skills.train` (SB3 PPO over VecNormalize over the SB3 adapter), including its
  CSV log and one checkpoint per ``ppo.checkpoint_every`` rollouts;
- the **probe** task runs env-only steps, the policy's forward pass included (the same model
  and the same observation normalisation, stochastic actions, nothing stored or learned).

The two alternate: before each PPO rollout the probe runs as many steps as a rollout has
(``ppo.n_steps`` per env), so a change in the machine's load meets both rates alike; the probe's
time is taken out of PPO's. ``ratio`` is PPO's env-steps/s over the env-only rate.

Time is split by wrapping the calls that do each part (exclusive seconds: a part's time without
the parts inside it): simulation (``mujoco.batch`` steps), controller (the OSC kernel),
env bookkeeping (energy, blow-up checks), observation and reward (the skill task: views,
features, scores, resets), the SB3 adapter (per-env info dicts), normalisation (VecNormalize),
policy forward (actions and values during the rollout), rollout storage (buffer writes, GAE),
gradient updates (``PPO.train``), logging (the progress callback with its CSV rows and
checkpoints, SB3's episode-info buffer) and the rest (SB3's rollout loop).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import torch
from stable_baselines3 import __version__ as sb3_version
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.utils import obs_as_tensor

from tandem.config import ConfigError, PPOConfig, to_dict
from tandem.numerics import cpu_model
from tandem.util import git_commit

PARTS_ENV = ("simulation", "controller", "env_bookkeeping", "observation_reward", "policy_forward")
"""The env-only loop's parts (its remainder is ``other``)."""
PARTS_TRAIN = PARTS_ENV + (
    "sb3_adapter",
    "normalisation",
    "rollout_storage",
    "gradient_updates",
    "logging",
)
"""PPO's parts (its remainder, SB3's rollout loop, is ``other``)."""


class _Timers:
    """Exclusive wall and process-CPU time per (phase, part) of wrapped bound methods."""

    def __init__(self) -> None:
        self.phase = "train"
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.cpu: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self._stack: list[list[float]] = []
        self._wrapped: list[tuple[object, str]] = []

    def wrap(self, obj: object, attr: str, part: str) -> None:
        fn = getattr(obj, attr)

        def timed(*args, **kwargs):
            self._stack.append([0.0, 0.0])
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                inner = self._stack.pop()
                key = (self.phase, part)
                self.seconds[key] += dt - inner[0]
                self.cpu[key] += dc - inner[1]
                self.calls[key] += 1
                if self._stack:
                    self._stack[-1][0] += dt
                    self._stack[-1][1] += dc

        setattr(obj, attr, timed)
        self._wrapped.append((obj, attr))

    @contextlib.contextmanager
    def suspended(self):
        """Without the wrappers (e.g. while the model and normaliser pickle themselves)."""
        saved = [(o, a, vars(o).pop(a)) for o, a in self._wrapped if a in vars(o)]
        try:
            yield
        finally:
            for o, a, fn in saved:
                setattr(o, a, fn)

    def reset(self) -> None:
        self.seconds.clear()
        self.cpu.clear()
        self.calls.clear()


def _wrap_task(timers: _Timers, task) -> None:
    """Time a SkillTask's parts: physics, OSC, env bookkeeping, the task's own step."""
    env = task.env
    timers.wrap(env.backend, "step", "simulation")
    timers.wrap(env, "control_torques", "controller")
    timers.wrap(env, "step", "env_bookkeeping")
    timers.wrap(task, "step", "observation_reward")


class _Interleave(BaseCallback):
    """Before each PPO rollout, ``steps`` env-only steps of the probe task with the same policy."""

    def __init__(self, probe, venv, timers: _Timers, steps: int):
        super().__init__()
        self.probe, self.venv, self.timers, self.steps = probe, venv, timers, steps
        self.obs = probe.reset()
        self.seconds: list[float] = []
        self.cpu_seconds: list[float] = []

    def run(self, steps: int) -> None:
        """Step the probe; records the wall and process-CPU time."""
        policy = self.model.policy
        self.timers.phase = "env"
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            with torch.no_grad():
                obs = obs_as_tensor(self.venv.normalize_obs(self.obs), "cpu")
                actions, _, _ = policy(obs)
            self.obs, *_ = self.probe.step(np.clip(actions.numpy(), -1.0, 1.0))
        self.seconds.append(time.perf_counter() - t0)
        self.cpu_seconds.append(time.process_time() - c0)
        self.timers.phase = "train"

    def _on_rollout_start(self) -> None:
        self.run(self.steps)

    def _on_step(self) -> bool:
        return True


def cpu_info() -> dict:
    """CPU model name and logical core count."""
    return {"cpu_model": cpu_model(), "cpu_cores": os.cpu_count() or 0}


def bench_train(
    skill: str,
    ppo: PPOConfig,
    rollouts: int,
    seed: int = 0,
    start_bank: str | None = None,
    num_envs: int | None = None,
) -> dict:
    """Time ``rollouts`` PPO rollouts (with updates) of ``skill`` against as many env-only rollouts.

    Returns the metrics dict (rates, ratio, per-part seconds per 1,000 env steps, CPU, load).
    """
    from tandem.skills import registry
    from tandem.skills.ppo import Progress
    from tandem.skills.train import build, save_checkpoint

    if rollouts < 1:
        raise ConfigError(f"--rollouts must be >= 1, got {rollouts}")
    cfg = registry.default_config(skill)
    if start_bank:
        if skill not in registry.banked():
            raise ConfigError(f"--start-bank: skill {skill!r} takes no start bank")
        cfg = dataclasses.replace(cfg, start_bank=start_bank)
    n_envs = num_envs or cfg.num_envs
    task = registry.make_task(skill, cfg, seed=seed, num_envs=n_envs)
    probe = registry.make_task(skill, cfg, seed=seed + 1, num_envs=n_envs)
    model, venv = build(task, ppo)
    timers = _Timers()
    for t in (task, probe):
        _wrap_task(timers, t)
    timers.wrap(venv.venv, "step_wait", "sb3_adapter")
    timers.wrap(venv, "step_wait", "normalisation")
    timers.wrap(model.policy, "forward", "policy_forward")
    timers.wrap(model.policy, "predict_values", "policy_forward")
    timers.wrap(model.rollout_buffer, "add", "rollout_storage")
    timers.wrap(model.rollout_buffer, "compute_returns_and_advantage", "rollout_storage")
    timers.wrap(model, "train", "gradient_updates")
    timers.wrap(model, "_update_info_buffer", "logging")

    per_rollout = n_envs * ppo.n_steps
    with tempfile.TemporaryDirectory(prefix="tandem-bench-") as tmp:
        run_dir = Path(tmp)
        (run_dir / "resume").mkdir()
        # What train-skill writes beside its checkpoints: the export's header names the skill from it.
        config = {"skill": skill, "skill_config": to_dict(cfg), "ppo": to_dict(ppo), "bench": True}
        (run_dir / "config.json").write_text(json.dumps(config, default=str))

        def save() -> None:
            with timers.suspended():  # the model and the normaliser pickle their attributes
                save_checkpoint(model, venv, run_dir)

        total_steps = per_rollout * (rollouts + 1)
        log = Progress(run_dir, total_steps, ppo.checkpoint_every, cfg.env.policy_hz, save, 2.0, 0)
        timers.wrap(log, "_on_step", "logging")
        timers.wrap(log, "_on_rollout_end", "logging")
        inter = _Interleave(probe, venv, timers, ppo.n_steps)
        # Warm-up (untimed): one PPO rollout and update, and env-only steps, compile and fill caches.
        model.learn(per_rollout, callback=CallbackList([inter]), reset_num_timesteps=True, progress_bar=False)
        inter.seconds.clear()
        inter.cpu_seconds.clear()
        timers.reset()
        load_before = os.getloadavg()
        t0, c0 = time.perf_counter(), time.process_time()
        model.learn(
            per_rollout * rollouts, callback=CallbackList([log, inter]), reset_num_timesteps=False, progress_bar=False
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        load_after = os.getloadavg()
    env_wall, env_cpu = float(np.sum(inter.seconds)), float(np.sum(inter.cpu_seconds))
    train_wall, train_cpu = wall - env_wall, cpu - env_cpu
    steps = per_rollout * rollouts
    env_rate = steps / env_wall
    train_rate = steps / train_wall

    def parts(table: dict, phase: str, names: tuple[str, ...], total: float) -> dict:
        out = {p: table.get((phase, p), 0.0) for p in names}
        out["other"] = total - sum(out.values())
        return {p: 1e6 * s / steps for p, s in out.items()}

    updates = timers.calls.get(("train", "gradient_updates"), 0)
    minibatches = ppo.n_epochs * -(-per_rollout // ppo.batch_size)
    return {
        "skill": skill,
        "env_steps_per_s": env_rate,
        "train_steps_per_s": train_rate,
        "ratio": train_rate / env_rate,
        "ms_per_1k_steps": {
            "env_only": parts(timers.seconds, "env", PARTS_ENV, env_wall),
            "train": parts(timers.seconds, "train", PARTS_TRAIN, train_wall),
        },
        "ms_per_1k_steps_total": {"env_only": 1e6 * env_wall / steps, "train": 1e6 * train_wall / steps},
        "cpu_ms_per_1k_steps": {
            "env_only": parts(timers.cpu, "env", PARTS_ENV, env_cpu),
            "train": parts(timers.cpu, "train", PARTS_TRAIN, train_cpu),
        },
        "cpu_ms_per_1k_steps_total": {"env_only": 1e6 * env_cpu / steps, "train": 1e6 * train_cpu / steps},
        "ratio_cpu": env_cpu / train_cpu,
        "gradient_update_s_per_rollout": timers.seconds.get(("train", "gradient_updates"), 0.0) / max(updates, 1),
        "minibatches_per_rollout": minibatches,
        "rollouts": rollouts,
        "steps_per_rollout": per_rollout,
        "num_envs": n_envs,
        "per_rollout_env_only_s": inter.seconds,
        "wall_s": wall,
        "mujoco_threads": task.env.backend.nthread,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        **cpu_info(),
        "git_commit": git_commit(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": {"torch": torch.__version__, "mujoco": mujoco.__version__, "stable_baselines3": sb3_version},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "load_avg_1_5_15_before": list(load_before),
        "load_avg_1_5_15_after": list(load_after),
        "ppo": to_dict(ppo),
        "start_bank": start_bank or "",
        "seed": seed,
    }
