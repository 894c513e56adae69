"""The hierarchical bin task as a batched VecTask: one step = one decision for the free arms.

Ids ``tandem/BinSkills-1obj-v0`` and ``tandem/BinSkills-2obj-v0``. N episodes run on one
N-simulation :class:`~tandem.task.executor.Executor` with the shipped skills; the caller is
the scheduler. It is the decision task the ``hrl`` baseline learns (:mod:`tandem.baselines.hrl`,
whose :class:`~tandem.baselines.hrl.HRLConfig` sets the reward scales, the omega bins, the
observed frames and the training layout stream), opened to any algorithm.

Observation [frames * D + 2] float32: the newest ``frames`` task observations (what
the learned scheduler sees, :mod:`tandem.task.observation`; they include the time) and which
arms are free [2] (1.0 free).

Action, per arm (0 left, 1 right), the executor's (skill, object, omega):

- ``action="discrete"`` (default; what stable-baselines3 takes): ``MultiDiscrete`` [10], per
  arm skill id (``registry.skills()``), object, three omega bins over the expert's ranges
  (:func:`tandem.baselines.hrl.decode`);
- ``action="decision"``: ``Dict`` with ``skill`` ``MultiDiscrete([6, 6])``, ``object``
  ``MultiDiscrete([K, K])`` and ``omega`` ``Box(-pi, pi, (2, 4))``, each skill reading its
  first ``OMEGA_USED[skill]`` entries (m for positions, rad for yaws).

The executor's rules apply: a busy arm's entries are ignored (rule 1), a bimanual skill needs
both arms free and agreeing on skill and object, else those arms wait (rule 2), and so on
(:mod:`tandem.task.executor`).

Steps of the batch. Envs reach decision points at different times, so a step runs the batch
to the next moment *any* env needs a decision:

1. the envs that need one now (an arm free) take their row of the action; the others (both
   arms busy) ignore it, and ``extras["decided"]`` is False for them;
2. the executor steps every env (20 Hz policy steps) until some env has a free arm, or an
   episode ends (success, time limit or physics error); an ended episode restarts at once
   (same-step autoreset), so its env needs a decision in the next step.

With one env (``gymnasium.make``) every step is a decision of that env.

Reward of a step, per env: the ``hrl`` terms (``r_progress`` = ``progress`` x the rise of CP,
``r_suc`` = ``success`` once at success, ``c_time`` = -``time_cost`` x the step's seconds) over
the interval the step covered, so an episode's return does not depend on how the batch split
it. ``terminated`` at success (every object in the bin, at rest); ``truncated`` at the task's
time limit (10 s, 20 s; the time is in the observation) or after a physics blow-up (reward 0).

``extras`` (arrays [N]): ``final_obs`` [N, obs_dim]; ``decided``; ``seconds`` (simulated time of
the step); ``physics_error``; the three reward terms; and, valid where the episode ended (0
elsewhere), ``success``, ``cp`` and ``ed`` (s): the episode's SR, CP and ED as ``tandem eval``
counts them.
"""

from __future__ import annotations

import functools
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from tandem.baselines.hrl import HRLConfig, action_nvec, decode, observation, transition_terms
from tandem.config import ConfigError
from tandem.skills import registry
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.executor import Executor
from tandem.task.layouts import resolve_layouts, task_layout
from tandem.task.library import SkillLibrary
from tandem.task.metrics import completion_progress
from tandem.task.observation import task_obs_dim
from tandem.util import REPO

ACTIONS = ("discrete", "decision")
"""Action encodings (module docstring)."""
TERMS = ("r_progress", "r_suc", "c_time")


def default_skills_dir() -> Path:
    """``checkpoints/skills`` under the working directory if there is one, else the checkout's."""
    here = Path("checkpoints/skills")
    if here.is_dir():
        return here
    return REPO / "checkpoints" / "skills"


@functools.cache
def _library(root: str) -> SkillLibrary:
    return SkillLibrary.load(root)


def load_library(skills: str | Path | None = None) -> SkillLibrary:
    """The skill library from ``skills`` (default :func:`default_skills_dir`), loaded once per
    process and directory (the policies are stateless, so envs share them)."""
    root = Path(skills) if skills is not None else default_skills_dir()
    if not root.is_dir():
        raise ConfigError(f"skills directory {str(root)!r} does not exist: pass skills=<dir with the five skills>")
    library = _library(str(root.resolve()))
    registry.set_optional(library.optional)  # a cached library's vocabulary, set again
    return library


class BinSkillsTask:
    """The hierarchical bin task on N simulations (module docstring), a VecTask."""

    def __init__(
        self,
        cfg: HRLConfig,
        library: SkillLibrary,
        num_envs: int,
        seed: int = 0,
        action: str = "discrete",
        layouts: str | None = None,
    ):
        if action not in ACTIONS:
            raise ConfigError(f"action {action!r} is invalid: accepted {list(ACTIONS)}")
        if num_envs < 1:
            raise ConfigError(f"num_envs {num_envs!r} is invalid: accepted >= 1")
        # The skills' small per-step batches run slower on several torch threads (the other
        # executor drivers, hrl and the scheduler, set one thread too).
        torch.set_num_threads(1)
        self.cfg = cfg
        self.action = action
        self.num_envs = num_envs
        self.layouts = resolve_layouts(layouts, cfg.objects, "layouts")
        """The layout distribution episodes start from (tandem.task.layouts.LAYOUTS)."""
        self.ex = Executor(library, cfg.objects, num_envs=num_envs, seed=seed)
        self.scene = self.ex.scene
        self.dt = self.ex.env.dt
        self.max_episode_steps = int(round(self.ex.time_limit / self.dt))
        """Policy steps (20 Hz) of the time limit: an upper bound on an episode's decisions."""
        self.obs_dim = cfg.frames * task_obs_dim() + 2
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        if action == "discrete":
            self.single_action_space: gym.Space = gym.spaces.MultiDiscrete(action_nvec(cfg))
        else:
            self.single_action_space = gym.spaces.Dict(
                {
                    "skill": gym.spaces.MultiDiscrete([registry.count()] * 2),
                    "object": gym.spaces.MultiDiscrete([cfg.objects] * 2),
                    "omega": gym.spaces.Box(-np.pi, np.pi, (2, registry.omega_dim()), np.float32),
                }
            )
        self.action_dim = gym.spaces.flatdim(self.single_action_space)
        self._seed(seed)
        self._begin()

    # ----------------------------------------------------------------- episodes
    def _seed(self, seed: int) -> None:
        self.ex.env.seed(seed)
        self._rngs = [np.random.default_rng([int(seed), 29, e]) for e in range(self.num_envs)]

    def _layouts(self, ids: np.ndarray) -> list:
        """A fresh training layout (split ``train``, ``cfg.layout_seed``, distribution
        ``self.layouts``) for each env in ``ids``."""
        seed = self.cfg.layout_seed
        return [
            task_layout(self.scene, "train", seed, int(self._rngs[e].integers(0, 2**31 - 1)), self.layouts) for e in ids
        ]

    def _begin(self) -> None:
        ids = np.arange(self.num_envs)
        self.ex.begin(self._layouts(ids))
        self.episode_start = np.zeros(self.num_envs, dtype=np.int64)
        self.cp = completion_progress(self.ex.max_stage)
        self.request: DecisionRequest | None = self.ex.request()

    def _observe(self) -> np.ndarray:
        ex = self.ex
        free = (ex.skill < 0) & ~ex.done[:, None]
        return observation(ex.history.get(np.arange(self.num_envs)), free, self.cfg.frames)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start new episodes in every env (reseeded first if ``seed`` is given): obs [N, obs_dim]."""
        if seed is not None:
            self._seed(seed)
        self._begin()
        return self._observe()

    # ----------------------------------------------------------------- decisions
    def _decision(self, actions, rows: np.ndarray) -> Decision:
        """The executor's Decision for env rows ``rows`` from the batched action."""
        if self.action == "discrete":
            a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs, -1)[rows]
            return decode(a, self.request.history[:, -1], self.cfg, self.scene, self.request.free)
        return Decision(
            skill=np.asarray(actions["skill"], dtype=np.int64).reshape(self.num_envs, 2)[rows],
            obj=np.asarray(actions["object"], dtype=np.int64).reshape(self.num_envs, 2)[rows],
            omega=np.asarray(actions["omega"], dtype=np.float64).reshape(self.num_envs, 2, registry.omega_dim())[rows],
        )

    def step(self, actions):
        """Apply the decisions, run to the next decision point (module docstring)."""
        ex, n = self.ex, self.num_envs
        decided = np.zeros(n, dtype=bool)
        req = self.request
        if req is not None:
            decided[req.env_ids] = True
            ex.apply(req, self._decision(actions, req.env_ids))
        t0 = ex.step_index
        while True:
            ex.step()
            success = ex.success.copy()  # a fault ends an episode too (ex.done), not as a success
            physics = ex.physics_error.copy()
            limit = (ex.step_index - self.episode_start) >= self.max_episode_steps
            ended = success | physics | limit
            if ended.any():
                break
            req = ex.request()
            if req is not None:
                break
        cp = completion_progress(ex.max_stage)
        seconds = (ex.step_index - t0) * self.dt
        terms = transition_terms(self.cfg, self.cp, cp, success, np.full(n, seconds))
        terms = {k: np.where(physics, 0.0, v).astype(np.float32) for k, v in terms.items()}
        reward = sum(terms.values()).astype(np.float32)
        terminated = success & ~physics
        truncated = ended & ~terminated
        obs = self._observe()
        ed = np.where(terminated, (ex.step_index - self.episode_start) * self.dt, ex.time_limit)
        extras = {
            "final_obs": obs.copy(),
            "decided": decided,
            "seconds": np.full(n, seconds),
            "physics_error": physics,
            **terms,
            "success": terminated.copy(),
            # as tandem eval reports it (the slot stages with a slot library); the reward's CP
            # terms keep the region's stages (Executor.max_stage), as hrl's do
            "cp": np.where(ended, completion_progress(ex.cp_stage), 0.0),
            "ed": np.where(ended, ed, 0.0),
        }
        self.cp = cp
        ids = np.flatnonzero(ended)
        if ids.size:
            ex.restart(ids, self._layouts(ids))
            self.episode_start[ids] = ex.step_index
            self.cp[ids] = completion_progress(ex.max_stage[ids])
            obs[ids] = self._observe()[ids]
            req = ex.request()
        self.request = req
        return obs, reward, terminated, truncated, extras

    def close(self) -> None:
        pass
