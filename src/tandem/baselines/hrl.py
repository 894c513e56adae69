"""``hrl``: a high-level PPO policy that picks each free arm's (skill, object, omega) from the
skill library, trained by RL on the task reward, run by the same asynchronous executor.

Action (stable-baselines3 ``MultiDiscrete``), per arm (left, then right) five entries:

=========  ======================  ==============================================================
entry      choices                 meaning
=========  ======================  ==============================================================
skill      S (6)                   ``registry.skills()``: wait, push, rotate, bi_push, bi_rotate,
                                   bi_pick_place
object     K (1 or 2)              the object the skill works on
omega 0-2  ``omega_bins`` each     bins over the skill's free omega dimensions (below); bin i of
                                   B is lo + (hi - lo) i / (B - 1); unused entries are ignored
=========  ======================  ==============================================================

The omega ranges cover what the expert samples (``expert.planner.Expert._omega``, with its
config's margins, copied into :class:`HRLConfig`): push and bi_push (x, y) over the shared region
in x and within ``push_margin`` of its centre line in y (the expert's push goals fill one or two
slots along x); rotate and bi_rotate a yaw in +-``yaw_jitter``; bi_pick_place x at the bin centre
+-``bin_jitter``, y across the bin as far as the box still leaves a pad room beside it
(``SceneConfig.bin_slot_y``: both sides and the middle, where the expert puts one or two boxes)
and a yaw in +-``yaw_jitter``; its height z is the box resting on the bin floor, as the expert
sets it. Box sizes come from the observation, never the simulator.
The executor's rules apply as to every scheduler: entries of a busy arm are ignored, a bimanual
skill starts only when both arms choose it on the same object (the left arm's omega is used).
With ``joint_bimanual`` the choice of a bimanual skill is joint, as ours' decoding makes it:
when both arms are free and one of them (the left first) picks a bimanual skill, the other's
entries become the same (skill, object, omega), so the skill starts; without it the arms
choose independently and a bimanual skill starts only when they happen to agree (the shipped
two-object checkpoint, in the 300 episodes of Table 1: 12 times, while its right arm ran
``rotate`` 6,233 times).

Observation: the last ``frames`` frames of the task observation the learned scheduler sees
(``DecisionRequest.history``, :mod:`tandem.task.observation`) flattened, then which arms are
free [2].

Reward of one decision (from it to the next decision of the same episode, or the episode's
end), named terms:

==========  ================================================================================
r_progress  ``progress`` x the rise of CP (mean over objects of the highest stage reached / 3)
r_suc       ``success`` once, when the task is solved (every object in the bin, at rest and
            released: ``metrics.placed_in_bin``)
c_time      -``time_cost`` x the seconds the decision's interval lasted
==========  ================================================================================

An episode ends at success or at the task's time limit, both terminal (the time is part of the
observation). SB3 steps all its envs in lockstep, while decision points of different episodes
come at different times: :class:`DecisionCollector` runs a batch of episodes on one batched
executor and lets the policy decide inside its loop (measured: 6 times the decisions/s of one
one-simulation executor per SB3 env); :mod:`tandem.baselines.decision_ppo` trains on them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tandem.baselines.checkpoint import load_baseline_config
from tandem.config import ConfigError, SceneConfig
from tandem.expert.planner import ExpertConfig
from tandem.skills import registry
from tandem.skills.policy import SkillPolicy
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.executor import Executor
from tandem.task.layouts import task_layout
from tandem.task.library import SkillLibrary, check_skill_hashes
from tandem.task.metrics import completion_progress
from tandem.task.observation import obs_layout, task_obs_dim
from tandem.task.spec import check_objects
from tandem.util import HRL_LAYOUT_STREAM, random_stream

NAME = "hrl"
_EXPERT = ExpertConfig()
PER_ARM = 5
"""Action entries per arm: skill, object, three omega bins."""
OMEGA_SLOTS = 3


@dataclass(frozen=True)
class HRLConfig:
    """The hrl baseline's decision task: objects, action encoding, reward scales."""

    objects: int = 1
    """Objects to put in the bin: 1 or 2 (time limit 10 or 20 s)."""
    num_envs: int = 64
    """Training episodes run side by side on one batched executor; each batch is a PPO rollout."""
    omega_bins: int = 5
    """Bins per omega entry (>= 2), spread evenly over the expert's range of that dimension."""
    frames: int = 1
    """Task-observation frames in the policy input (the newest last), 1 to the window (10)."""
    progress: float = 1.0
    """r_progress per unit of CP gained."""
    success: float = 1.0
    """r_suc when the task is solved."""
    time_cost: float = 0.02
    """c_time per second of the episode, 1/s."""
    layout_seed: int = 0
    """Seed of the training layout stream (split ``train``; evaluation uses split ``eval``)."""
    push_margin: float = _EXPERT.push_margin
    """Push goals: y within the shared region's sides less this, m (the expert's margin)."""
    yaw_jitter: float = _EXPERT.yaw_jitter
    """Rotate and place yaws in +- this, rad (the expert's)."""
    bin_jitter: float = _EXPERT.bin_jitter
    """Place x at the bin centre +- this, m (the expert's)."""
    joint_bimanual: bool = False
    """A bimanual skill picked by one of two free arms is run by both (module docstring).
    False keeps the independent choice the shipped checkpoints were trained with (a config
    without the field is one of them); ``tandem train-baseline hrl --joint-bimanual``."""
    slot_goals: bool = False
    """Push and bi_push goals span the staging slots (``SceneConfig.staging_slots``): x from
    the near slot's to the far one's, y within ``SLOT_Y`` of 0, for a library whose skills
    were trained with a neighbour (goals at the slots only); set by ``tandem train-baseline``
    from the library it runs. False: the shared region, as the shipped checkpoints."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "config field 'objects'")
        if self.omega_bins < 2:
            raise ConfigError(f"config field 'omega_bins' = {self.omega_bins!r} is invalid: accepted >= 2")
        if not 1 <= self.frames <= 10:
            raise ConfigError(f"config field 'frames' = {self.frames!r} is invalid: accepted 1 to 10")


SLOT_Y = 0.02
"""With ``slot_goals``, push goals lie within this of y = 0, m (the slots' y; the push trained
with goals within 0.03 m of a slot's centre)."""


def action_nvec(cfg: HRLConfig) -> np.ndarray:
    """MultiDiscrete sizes [2 * PER_ARM]: per arm (skill, object, omega bin x 3)."""
    arm = [registry.count(), cfg.objects] + [cfg.omega_bins] * OMEGA_SLOTS
    return np.array(arm + arm, dtype=np.int64)


def omega_ranges(
    scene: SceneConfig, cfg: HRLConfig, size_y: np.ndarray | float = 0.3
) -> dict[int, list[tuple[int, np.ndarray | float, np.ndarray | float]]]:
    """skill id -> [(omega index, lo, hi)] of the dimensions hrl chooses (module docstring),
    by each registered skill's goal kind (:mod:`tandem.skills.registry`).

    ``size_y`` (m, scalar or array) is the side along y of the box a bi_pick_place carries: it
    sets how far across the bin its centre may go.
    """
    sh, m, yj, bj = scene.shared, cfg.push_margin, cfg.yaw_jitter, cfg.bin_jitter
    xy = [(0, sh.x[0], sh.x[1]), (1, sh.y[0] + m, sh.y[1] - m)]
    if cfg.slot_goals:
        xs = [x for x, _ in scene.staging_slots]
        xy = [(0, min(xs), max(xs)), (1, -SLOT_Y, SLOT_Y)]
    yaw = [(0, -yj, yj)]
    bx, by = scene.bin_center
    y_max = np.maximum(scene.bin_slot_y(np.asarray(size_y, dtype=float) / 2), 0.0)
    place = [(0, bx - bj, bx + bj), (1, by - y_max, by + y_max), (3, -yj, yj)]
    by_goal = {"none": [], "shared_xy": xy, "yaw": yaw, "bin_pose": place}
    return {k: by_goal[registry.entry(name).goal] for k, name in enumerate(registry.skills())}


def object_sizes(frame: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """Sizes [n, A, 3] (m) of the objects ``obj`` [n, A] from task-observation frames [n, D]."""
    layout = obs_layout()
    sizes = layout.object_field(frame, "size").astype(np.float64)
    return np.take_along_axis(sizes, np.clip(obj, 0, layout.max_objects - 1)[..., None], 1)


def decode(
    action: np.ndarray, frame: np.ndarray, cfg: HRLConfig, scene: SceneConfig, free: np.ndarray | None = None
) -> Decision:
    """A :class:`Decision` from MultiDiscrete actions [n, 2 * PER_ARM] and the newest frames [n, D];
    ``free`` [n, 2] bool (which arms decide) for ``cfg.joint_bimanual``."""
    a = np.asarray(action, dtype=np.int64).reshape(-1, 2, PER_ARM)
    n = a.shape[0]
    nvec = action_nvec(cfg).reshape(2, PER_ARM)
    a = np.clip(a, 0, nvec - 1)
    if cfg.joint_bimanual and free is not None:
        a = joint_bimanual_choice(a, free)
    skill, obj, bins = a[..., 0], a[..., 1], a[..., 2:]
    frac = bins / (cfg.omega_bins - 1)
    size = object_sizes(frame, obj)  # [n, 2, 3]
    omega = np.zeros((n, 2, registry.omega_dim()))
    for s, dims in omega_ranges(scene, cfg, size[..., 1]).items():
        sel = skill == s
        for slot, (index, lo, hi) in enumerate(dims):
            omega[..., index] = np.where(sel, lo + (hi - lo) * frac[..., slot], omega[..., index])
    pick = np.isin(skill, [k for k, s in enumerate(registry.skills()) if registry.entry(s).goal == "bin_pose"])
    omega[..., 2] = np.where(pick, scene.bin_wall_thickness + size[..., 2] / 2, omega[..., 2])
    return Decision(skill=skill, obj=obj, omega=omega)


def joint_bimanual_choice(a: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Actions [n, 2, PER_ARM] with a bimanual skill chosen by one of two free arms copied to the
    other (the left arm's choice first); ``free`` [n, 2] bool."""
    bimanual = registry.bimanual_mask()[a[..., 0]]  # [n, 2]
    both = free.all(1)
    out = a.copy()
    left = both & bimanual[:, 0]
    right = both & ~bimanual[:, 0] & bimanual[:, 1]
    out[left, 1] = a[left, 0]
    out[right, 0] = a[right, 1]
    return out


def observation(history: np.ndarray, free: np.ndarray, frames: int) -> np.ndarray:
    """Policy input [n, frames * D + 2]: the newest frames of ``history`` [n, W, D], free arms."""
    n = history.shape[0]
    return np.concatenate([history[:, -frames:].reshape(n, -1), free.astype(np.float32)], 1).astype(np.float32)


def transition_terms(cfg: HRLConfig, cp_before, cp_after, solved, seconds) -> dict[str, np.ndarray]:
    """Named, scaled reward terms of decisions (arrays or scalars; module docstring)."""
    return {
        "r_progress": cfg.progress * (np.asarray(cp_after, float) - np.asarray(cp_before, float)),
        "r_suc": cfg.success * np.asarray(solved, float),
        "c_time": -cfg.time_cost * np.asarray(seconds, float),
    }


@dataclass
class DecisionEpisode:
    """One training episode as its sequence of decisions (T of them)."""

    obs: np.ndarray
    """[T, obs_dim] policy inputs (unnormalised)."""
    actions: np.ndarray
    """[T, 2 * PER_ARM] the MultiDiscrete actions taken."""
    extras: dict[str, np.ndarray]
    """[T, ...] each: what the decision callback returned beside the actions (e.g. values)."""
    terms: dict[str, np.ndarray]
    """[T] each: the reward terms of every decision (module docstring)."""
    success: bool
    success_step: int
    """Policy step (20 Hz) of success, -1 if none."""
    cp: float
    physics_error: bool
    """The simulation blew up: the record stops there, its last decision's reward is 0."""

    @property
    def rewards(self) -> np.ndarray:
        """[T] the reward of each decision: the sum of its terms."""
        return sum(self.terms.values())


class DecisionCollector:
    """Runs a batch of N synchronous training episodes on one N-simulation :class:`Executor`,
    asking ``decide`` for every decision; returns each episode's decisions and rewards.

    SB3 steps its envs in lockstep, while decision points of different episodes come at
    different times, so the policy decides inside the executor's loop instead (batched over the
    envs that need a decision at that step) and the PPO update sees whole episodes
    (:mod:`tandem.baselines.decision_ppo`). An episode that succeeds early idles until the batch
    ends (at the latest at the time limit).
    """

    def __init__(self, cfg: HRLConfig, library: SkillLibrary, num_envs: int | None = None, seed: int = 0):
        self.cfg = cfg
        self.num_envs = num_envs or cfg.num_envs
        self.executor = Executor(library, cfg.objects, num_envs=self.num_envs, seed=seed)
        self.scene = self.executor.scene
        self.obs_dim = cfg.frames * task_obs_dim() + 2
        self.nvec = action_nvec(cfg)

    def layouts(self, seed: int, batch: int) -> list:
        """Training layouts (split ``train``) of batch number ``batch``: fresh draws each batch."""
        rng = random_stream(seed, HRL_LAYOUT_STREAM, batch)
        index = rng.integers(0, 2**31 - 1, self.num_envs)
        return [task_layout(self.scene, "train", self.cfg.layout_seed, int(i)) for i in index]

    def collect(self, decide, layouts: list) -> list[DecisionEpisode]:
        """One episode per env; ``decide(obs [n, obs_dim]) -> (actions [n, A], extras {name: [n, ...]})``."""
        cfg, ex, n = self.cfg, self.executor, self.num_envs
        dt = ex.env.dt
        ex.begin(layouts)
        rec = [{"obs": [], "actions": [], "extras": [], "terms": []} for _ in range(n)]
        open_ = np.zeros(n, dtype=bool)
        cp0 = np.zeros(n)
        t0 = np.zeros(n, dtype=np.int64)
        dead = np.zeros(n, dtype=bool)
        solved = np.zeros(n, dtype=bool)

        def close(e: int, success: bool, scale: float = 1.0) -> None:
            cp = float(completion_progress(ex.max_stage[e]))
            terms = transition_terms(cfg, cp0[e], cp, success, (ex.step_index - t0[e]) * dt)
            rec[e]["terms"].append({k: scale * float(v) for k, v in terms.items()})
            open_[e] = False

        while not ex.finished:
            req = ex.request()
            if req is not None:
                ids = req.env_ids
                for e in ids[open_[ids]]:
                    close(int(e), False)  # this decision's interval ends here
                live = ~dead[ids]
                action = np.zeros((ids.size, len(self.nvec)), dtype=np.int64)  # dead envs: both arms wait
                if live.any():
                    obs = observation(req.history[live], req.free[live], cfg.frames)
                    act, extra = decide(obs)
                    action[live] = act
                    for j, e in enumerate(ids[live]):
                        r = rec[e]
                        r["obs"].append(obs[j])
                        r["actions"].append(np.asarray(act[j]))
                        r["extras"].append({k: v[j] for k, v in extra.items()})
                        open_[e], cp0[e], t0[e] = True, completion_progress(ex.max_stage[e]), ex.step_index
                ex.apply(req, decode(action, req.history[:, -1], cfg, self.scene, req.free))
            ex.step()
            for e in np.flatnonzero(ex.physics_error & ~dead):
                if open_[e]:
                    close(int(e), False, scale=0.0)
                dead[e] = True
            for e in np.flatnonzero(ex.done & ~solved & ~dead):
                solved[e] = True
                if open_[e]:
                    close(int(e), True)
        for e in np.flatnonzero(open_):
            close(int(e), False)  # the time limit
        results = ex.finish()
        out = []
        for e in range(n):
            r = rec[e]
            ok = bool(solved[e])
            keys = r["extras"][0].keys() if r["extras"] else ()
            out.append(
                DecisionEpisode(
                    obs=np.asarray(r["obs"], dtype=np.float32).reshape(-1, self.obs_dim),
                    actions=np.asarray(r["actions"], dtype=np.int64).reshape(-1, len(self.nvec)),
                    extras={k: np.asarray([x[k] for x in r["extras"]]) for k in keys},
                    terms={k: np.array([t[k] for t in r["terms"]]) for k in ("r_progress", "r_suc", "c_time")},
                    success=ok,
                    success_step=int(round(ex.success_time[e] / dt)) if ok else -1,
                    cp=results[e].cp,
                    physics_error=bool(dead[e]),
                )
            )
        return out


class HRLScheduler:
    """The trained hrl policy as an executor :class:`~tandem.task.contracts.Scheduler`:
    deterministic (the most likely choice of every action entry)."""

    def __init__(self, policy: SkillPolicy, cfg: HRLConfig, scene: SceneConfig):
        torch.set_num_threads(1)
        self.policy = policy
        self.cfg = cfg
        self.scene = scene
        self.nvec = action_nvec(cfg)

    @classmethod
    def load(cls, path: str | Path, scene: SceneConfig, library=None) -> HRLScheduler:
        """From a checkpoint written by ``tandem train-baseline hrl`` (safetensors + JSON, no
        pickle); ``library``: the skill library it will run, refused when its policies are not
        those it was trained with (the config's ``skill_checkpoints``; unchecked for a
        checkpoint that records none, or a library from policies in memory)."""
        cfg = load_baseline_config(path, NAME, HRLConfig, scene.n_boxes)
        where = f"hrl checkpoint {str(path)!r}"
        if cfg.objects != scene.n_boxes:
            raise ConfigError(f"{where} is for {cfg.objects} object(s), the task has {scene.n_boxes}")
        recorded = json.loads((Path(path) / "config.json").read_text())
        registry.check_vocabulary(recorded.get("skills"), where)
        check_skill_hashes([recorded.get("skill_checkpoints")], library, where, "was trained with")
        obs_dim = cfg.frames * task_obs_dim() + 2
        policy = SkillPolicy.load(path, skill=NAME, obs_dim=obs_dim, action_dim=int(action_nvec(cfg).sum()))
        return cls(policy, cfg, scene)

    def reset(self, env_ids, layouts) -> None:
        pass

    def decide(self, req: DecisionRequest) -> Decision:
        logits = self.policy.outputs(observation(req.history, req.free, self.cfg.frames))
        action = np.stack([seg.argmax(1) for seg in np.split(logits, np.cumsum(self.nvec)[:-1], axis=1)], 1)
        return decode(action, req.history[:, -1], self.cfg, self.scene, req.free)
