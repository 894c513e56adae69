"""PPO (stable-baselines3) on batches of whole executor episodes: the hrl baseline's trainer.

A rollout is one :meth:`~tandem.baselines.hrl.DecisionCollector.collect` batch: N synchronous
episodes on one batched executor, the policy sampling every decision inside the executor's loop.
Their decisions, concatenated episode by episode (each episode's first decision marked as an
episode start, its last one terminal, so GAE never crosses episodes), fill a ``RolloutBuffer`` of
that length, and SB3's ``PPO.train`` updates on it (through tandem's ``TandemPPO``: its update
threads and adaptive learning rate). Observations and rewards are normalised as
``VecNormalize`` does (running mean and variance, clipped at 10; rewards divided by the running
standard deviation of the discounted return).

The rest is the skills' training machinery (:mod:`tandem.skills.train`): its progress callback
(CSV log, tqdm bar, checkpoints every few rollouts), atomic checkpoints in ``run_dir/resume/``
(``model.zip`` and ``normaliser.json``), ``--resume``, the safetensors + ``obs_norm.json``
export and the log truncation on resume. ``ppo.n_steps`` is unused: a rollout is
``num_envs`` episodes (several hundred to a few thousand decisions).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from tandem.baselines.hrl import DecisionCollector, DecisionEpisode
from tandem.checkpoint import CheckpointError
from tandem.config import PPOConfig, atomic_write_text
from tandem.skills.ppo import RESUME_ERRORS, Progress, TandemPPO, ppo_kwargs, resume_message, truncate_log
from tandem.skills.train import export_policy
from tandem.util import atomic_write


class Normaliser:
    """VecNormalize's observation and reward normalisation, for data that arrives by episode.

    Has the attributes :func:`tandem.skills.train.export_policy` reads (``obs_rms``,
    ``clip_obs``, ``epsilon``).
    """

    def __init__(self, obs_dim: int, gamma: float, clip_obs: float = 10.0, clip_reward: float = 10.0):
        self.obs_rms = RunningMeanStd(shape=(obs_dim,))
        self.ret_rms = RunningMeanStd(shape=())
        self.gamma, self.clip_obs, self.clip_reward, self.epsilon = gamma, clip_obs, clip_reward, 1e-8

    def obs(self, x: np.ndarray, update: bool = True) -> np.ndarray:
        """Normalised observations [n, D] float32 (the statistics first take in ``x``)."""
        if update:
            self.obs_rms.update(x)
        z = (x - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def rewards(self, episodes: list[np.ndarray], update: bool = True) -> list[np.ndarray]:
        """Each episode's rewards [T] divided by the std of the discounted return, clipped."""
        if update:
            returns = []
            for r in episodes:
                ret = 0.0
                for x in r:
                    ret = ret * self.gamma + float(x)
                    returns.append(ret)
            if returns:
                self.ret_rms.update(np.asarray(returns))
        scale = np.sqrt(self.ret_rms.var + self.epsilon)
        return [np.clip(r / scale, -self.clip_reward, self.clip_reward).astype(np.float32) for r in episodes]

    def state(self) -> dict:
        return {
            name: {"mean": np.asarray(rms.mean).tolist(), "var": np.asarray(rms.var).tolist(), "count": rms.count}
            for name, rms in (("obs", self.obs_rms), ("ret", self.ret_rms))
        }

    def load_state(self, state: dict) -> None:
        for name, rms in (("obs", self.obs_rms), ("ret", self.ret_rms)):
            rms.mean = np.asarray(state[name]["mean"], dtype=np.float64)
            rms.var = np.asarray(state[name]["var"], dtype=np.float64)
            rms.count = float(state[name]["count"])


class _Spaces(VecEnv):
    """A one-env VecEnv that only carries the spaces: DecisionPPO collects without it."""

    def __init__(self, obs_dim: int, nvec: np.ndarray):
        obs = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        super().__init__(1, obs, spaces.MultiDiscrete(nvec))

    def reset(self):
        return np.zeros((1, *self.observation_space.shape), dtype=np.float32)

    def step_async(self, actions) -> None:
        raise NotImplementedError("DecisionPPO collects through its DecisionCollector")

    def step_wait(self):
        raise NotImplementedError("DecisionPPO collects through its DecisionCollector")

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [None]

    def set_attr(self, attr_name, value, indices=None) -> None:
        pass

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [None]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False]


class DecisionPPO(TandemPPO):
    """PPO whose rollout is one batch of executor episodes (module docstring).

    Set ``collector``, ``normaliser`` and ``data_seed`` after construction or loading.
    """

    collector: DecisionCollector
    normaliser: Normaliser
    data_seed: int = 0

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "collector", "normaliser"]

    def _decide(self, obs: np.ndarray):
        x = self.normaliser.obs(obs)
        with th.no_grad():
            actions, values, log_probs = self.policy(th.as_tensor(x, device=self.device))
        extras = {"obs": x, "value": values.flatten().cpu().numpy(), "log_prob": log_probs.cpu().numpy()}
        return actions.cpu().numpy(), extras

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        self.policy.set_training_mode(False)
        callback.on_rollout_start()
        layouts = self.collector.layouts(self.data_seed, self.num_timesteps)
        episodes = [ep for ep in self.collector.collect(self._decide, layouts) if len(ep.actions)]
        rewards = self.normaliser.rewards([ep.rewards for ep in episodes])
        total = sum(len(ep.actions) for ep in episodes)
        buf = RolloutBuffer(
            total, self.observation_space, self.action_space, self.device, self.gae_lambda, self.gamma, n_envs=1
        )
        for ep, rew in zip(episodes, rewards, strict=True):
            self._add_episode(buf, ep, rew)
        buf.compute_returns_and_advantage(last_values=th.zeros(1), dones=np.ones(1))
        self.rollout_buffer = buf
        for ep in episodes:
            for t in range(len(ep.actions)):
                last = t == len(ep.actions) - 1
                info = {"ever_succeeded": ep.success and last, "first_success_step": ep.success_step}
                self.num_timesteps += 1
                # ``rewards``: the decision's own reward (the buffer holds the normalised one)
                raw = np.asarray(ep.rewards[t : t + 1], np.float64)
                callback.update_locals(
                    {"dones": np.array([last]), "infos": [info], "rollout_buffer": buf, "rewards": raw}
                )
                if not callback.on_step():
                    return False
        callback.update_locals({"rollout_buffer": buf})
        callback.on_rollout_end()
        return True

    @staticmethod
    def _add_episode(buf: RolloutBuffer, ep: DecisionEpisode, rewards: np.ndarray) -> None:
        for t in range(len(ep.actions)):
            buf.add(
                ep.extras["obs"][t][None],
                ep.actions[t][None],
                rewards[t : t + 1],
                np.array([t == 0], dtype=np.float32),
                th.as_tensor(ep.extras["value"][t : t + 1]),
                th.as_tensor(ep.extras["log_prob"][t : t + 1]),
            )


def train_decisions(
    collector: DecisionCollector,
    ppo: PPOConfig,
    run_dir: str | Path,
    resume: bool = False,
    config_dict: dict | None = None,
) -> DecisionPPO:
    """Train a MultiDiscrete PPO policy on ``collector``'s episodes into ``run_dir``; returns it."""
    run_dir = Path(run_dir)
    (run_dir / "resume").mkdir(parents=True, exist_ok=True)
    th.set_num_threads(1)
    stub = _Spaces(collector.obs_dim, collector.nvec)
    model_path = run_dir / "resume" / "model.zip"
    norm_path = run_dir / "resume" / "normaliser.json"
    normaliser = Normaliser(collector.obs_dim, ppo.gamma)
    resumed = resume and model_path.exists()
    if resumed:
        try:
            model = DecisionPPO.load(str(model_path), env=stub, device="cpu")
        except RESUME_ERRORS as e:
            raise CheckpointError(resume_message(model_path, e)) from None
        try:
            normaliser.load_state(json.loads(norm_path.read_text()))
        except RESUME_ERRORS as e:
            raise CheckpointError(resume_message(norm_path, e)) from None
        truncate_log(run_dir / "progress.csv", model.num_timesteps)
    else:
        if resume:
            print(f"no checkpoint at {model_path}: starting fresh")
        model = DecisionPPO(
            "MlpPolicy",
            stub,
            n_steps=ppo.batch_size,  # unused (rollouts are whole episodes); sized to keep SB3's checks quiet
            policy_kwargs={"net_arch": list(ppo.net_arch)},
            update_threads=ppo.update_threads,
            **ppo_kwargs(ppo),
        )
        (run_dir / "progress.csv").unlink(missing_ok=True)
    model.collector, model.normaliser, model.data_seed = collector, normaliser, ppo.seed
    model.update_threads = ppo.update_threads  # a property of this machine, not of the run
    config_text = None if config_dict is None else json.dumps(config_dict, indent=2, default=str) + "\n"
    if config_text is not None and not resumed:  # a resume's config goes beside its next weights
        atomic_write_text(run_dir / "config.json", config_text)

    def save() -> None:
        if config_text is not None:
            atomic_write_text(run_dir / "config.json", config_text)
        atomic_write(model_path, lambda p: model.save(str(p)))
        atomic_write_text(norm_path, json.dumps(normaliser.state()) + "\n")
        export_policy(model, normaliser, run_dir)

    remaining = max(0, ppo.total_steps - model.num_timesteps)
    policy_hz = collector.executor.env.cfg.policy_hz
    cb = Progress(run_dir, ppo.total_steps, ppo.checkpoint_every, policy_hz, save, ppo.stop_success, ppo.min_steps)
    model.learn(remaining, callback=cb, reset_num_timesteps=False, progress_bar=False)
    save()
    return model
