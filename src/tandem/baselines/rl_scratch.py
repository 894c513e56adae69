"""``rl-scratch``: PPO learns the whole bin task from scratch, in end-effector space for both arms.

It is a skill spec (:class:`RLScratchSpec`) run by the skills' batched
:class:`~tandem.skills.task.SkillTask` and trained by the skills' PPO
(:func:`tandem.skills.train.train`), on the task's training layouts
(:func:`tandem.task.layouts.task_layout`, split ``train``) with ``scene.n_boxes = K`` and the
task's time limit (10 s for one object, 20 s for two) as the episode length.

Action [N, 8] in [-1, 1]: per arm (left, then right) dx, dy, dz (times ``max_step_m``) and dyaw
(times ``max_step_rad``) from the pad's current pose, as the single-arm skills act; the
environment clips the targets into its workspace (pads above the table).

Observation [N, 40 + 25 K + 3]: both arms' proprioception and pads (q, 0.1 qd, pad position,
sin/cos pad yaw, pad force / 20 N), per object its state (position, sin/cos 4 yaw, size, linear
velocity, yaw rate), its offsets from both pads, from the bin centre and from the shared region's
centre, the highest stage it reached this episode / 3, whether it is in the bin and whether it is
the object to move next; then the bin goal (x, y) and the time / time limit.

Reward per 20 Hz step: the sum of the named terms below, each a mean over objects (so a term is
at most its scale), stage-conditional so that no term drops when a stage is reached (a term is
full, 1, once its stage is passed). ``m_k`` is the highest stage object k reached this episode
(task/metrics.py: 1 reachable, 2 aligned, 3 in bin), "next" the object not in the bin with the
highest ``m_k`` (ties: the lower index), kernel(d, s) = 1 - tanh(d / s).

=========  ============================================================================
r_stage    m_k / 3: the completion progress (CP) reached so far, paid every step
r_reach    next object: kernel(mean over pads of the pad's distance to the box surface,
           sigma_reach); 1 once in the bin; 0 for the other objects
r_shared   kernel(distance of the box centre to the shared region, sigma_shared); 1 once
           m_k >= 1
r_align    kernel(yaw to the nearest lifting yaw (0 mod pi/2), sigma_align); 1 once m_k >= 2
r_lift     once m_k >= 2, next object: box bottom height / lift_height (capped at 1) while both
           pads press (force > squeeze_force); 1 over the bin or in it; 0 before
r_bin      once m_k >= 2: kernel(xy distance of the box to the bin centre, sigma_bin); 1 in the
           bin; 0 before
r_suc      success: every object placed in the bin (in, at rest, released: the task's success)
c_energy   -energy x sum over both arms' joints of |tau qd| (W), as the skills
=========  ============================================================================

Episodes end at the time limit (truncated) or when a box leaves the table (terminated); like the
skills, they do not end at success: the bonus is paid for every step the task stays solved.
Evaluation (:class:`RLScratchRunner`) ends an episode at its first success, as the executor does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tandem.baselines.checkpoint import load_baseline_config
from tandem.config import ConfigError, EnvConfig, SceneConfig
from tandem.envs.batched import PAD_FORCE_SCALE, BimanualEnv
from tandem.envs.layout import Layout
from tandem.envs.perturb import ObservationNoise, PerturbConfig
from tandem.skills.base import tanh_kernel
from tandem.skills.policy import SkillPolicy
from tandem.skills.rotate import distance_to_box
from tandem.skills.task import LEFT, RIGHT, SkillTask, StepScore, View, make_view, off_table_mask
from tandem.task.contracts import EpisodeResult
from tandem.task.layouts import task_layout
from tandem.task.metrics import completion_progress, episode_duration, in_bin, observed_stage_and_success
from tandem.task.spec import check_objects, time_limit

NAME = "rl-scratch"


@dataclass(frozen=True)
class RLScratchRewards:
    """Scales of the rl-scratch reward terms (module docstring); a term with scale 0 is off."""

    stage: float = 1.0
    """r_stage: CP reached so far (mean over objects of the highest stage / 3), every step."""
    reach: float = 0.3
    """r_reach: both pads near the object to move next."""
    sigma_reach: float = 0.2
    """m."""
    shared: float = 0.3
    """r_shared: the object toward the shared region (where both arms reach it)."""
    sigma_shared: float = 0.2
    """m."""
    align: float = 0.3
    """r_align: the object's yaw toward a lifting yaw."""
    sigma_align: float = 0.2
    """rad."""
    lift: float = 0.5
    """r_lift: the aligned object lifted between both pads."""
    lift_height: float = 0.13
    """Box bottom height at which r_lift is full, m (clears the 0.10 m bin wall)."""
    squeeze_force: float = 5.0
    """Both pads press with more than this for r_lift to count, N."""
    bin: float = 0.5
    """r_bin: the aligned object toward the bin."""
    sigma_bin: float = 0.3
    """m."""
    success: float = 2.0
    """r_suc: every step the task is solved."""
    energy: float = 5e-5
    """c_energy per watt of both arms' mechanical power (the skills' scale)."""


@dataclass(frozen=True)
class RLScratchConfig:
    """The rl-scratch task: objects, action limits, reward scales, environment."""

    objects: int = 1
    """Objects to put in the bin: 1 or 2 (the episode lasts the task's time limit, 10 or 20 s)."""
    num_envs: int = 128
    max_step_m: float = 0.04
    """Pad displacement per policy step at action 1, m (the single-arm skills' limit)."""
    max_step_rad: float = 0.25
    """Pad yaw change per policy step at action 1, rad."""
    layout_seed: int = 0
    """Seed of the training layout stream (split ``train``; evaluation uses split ``eval``)."""
    rewards: RLScratchRewards = field(default_factory=RLScratchRewards)
    env: EnvConfig = field(default_factory=EnvConfig)
    """Environment; ``scene.n_boxes`` is taken from ``objects`` (see ``task_env``)."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "config field 'objects'")

    @property
    def task_env(self) -> EnvConfig:
        """``env`` with ``scene.n_boxes = objects``."""
        return dataclasses.replace(self.env, scene=dataclasses.replace(self.env.scene, n_boxes=self.objects))

    @property
    def timeout_s(self) -> float:
        return time_limit(self.objects)


def region_distance(xy: np.ndarray, rect) -> np.ndarray:
    """Distance of points [..., 2] to an axis-aligned rectangle (0 inside), m."""
    dx = np.maximum(np.maximum(rect.x[0] - xy[..., 0], xy[..., 0] - rect.x[1]), 0.0)
    dy = np.maximum(np.maximum(rect.y[0] - xy[..., 1], xy[..., 1] - rect.y[1]), 0.0)
    return np.hypot(dx, dy)


def next_object(max_stage: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """[N] index of the object to move next: not in the bin, highest stage reached, lowest index."""
    key = np.where(inside, -1, max_stage)
    return np.argmax(key, axis=1)


def reward_terms(
    scales: RLScratchRewards,
    scene: SceneConfig,
    obs: dict[str, np.ndarray],
    max_stage: np.ndarray,
    power: np.ndarray,
) -> dict[str, np.ndarray]:
    """The named, scaled reward terms [N] each (module docstring) for the state ``obs``.

    ``max_stage`` [N, K] is the highest stage each object reached, this state included; power
    [N] in W.
    """
    box, size, yaw = obs["box_pos"], obs["box_size"], obs["box_yaw"]
    n, k = yaw.shape
    inside = in_bin(box, size, scene)
    nxt = next_object(max_stage, inside)
    is_next = np.arange(k)[None] == nxt[:, None]
    passed1, passed2 = max_stage >= 1, max_stage >= 2
    pads = obs["ee_pos"]
    d_pads = np.stack(
        [
            np.mean(
                [distance_to_box(pads[:, a], box[:, j], yaw[:, j], size[:, j]) for a in (LEFT, RIGHT)],
                axis=0,
            )
            for j in range(k)
        ],
        1,
    )
    reach = np.where(inside, 1.0, np.where(is_next, tanh_kernel(d_pads, scales.sigma_reach), 0.0))
    shared = np.where(
        passed1 | inside, 1.0, tanh_kernel(region_distance(box[..., :2], scene.shared), scales.sigma_shared)
    )
    align = np.where(passed2 | inside, 1.0, tanh_kernel(np.abs(yaw), scales.sigma_align))
    d_bin = np.linalg.norm(box[..., :2] - np.asarray(scene.bin_center), axis=-1)
    over_bin = (np.abs(box[..., :2] - np.asarray(scene.bin_center)) < scene.bin_half).all(-1)
    squeezing = (obs["pad_force"] > scales.squeeze_force).all(1)[:, None]
    bottom = box[..., 2] - size[..., 2] / 2
    lifted = np.clip(bottom / scales.lift_height, 0.0, 1.0) * squeezing * is_next
    lift = np.where(inside | (passed2 & over_bin), 1.0, np.where(passed2, lifted, 0.0))
    to_bin = np.where(inside, 1.0, np.where(passed2, tanh_kernel(d_bin, scales.sigma_bin), 0.0))
    _, solved = observed_stage_and_success(obs, scene)
    return {
        "r_stage": scales.stage * completion_progress(max_stage),
        "r_reach": scales.reach * reach.mean(1),
        "r_shared": scales.shared * shared.mean(1),
        "r_align": scales.align * align.mean(1),
        "r_lift": scales.lift * lift.mean(1),
        "r_bin": scales.bin * to_bin.mean(1),
        "r_suc": scales.success * solved.astype(np.float64),
        "c_energy": -scales.energy * np.asarray(power, dtype=np.float64),
    }


def features(view: View, max_stage: np.ndarray, time_limit: float, scene: SceneConfig) -> np.ndarray:
    """Policy input [N, 40 + 25 K + 3] float32 (module docstring)."""
    obs = view.obs
    n = obs["q"].shape[0]
    box, size, yaw = obs["box_pos"], obs["box_size"], obs["box_yaw"]
    k = yaw.shape[1]
    pads = obs["ee_pos"]
    inside = in_bin(box, size, scene)
    is_next = np.arange(k)[None] == next_object(max_stage, inside)[:, None]
    goal = np.asarray(scene.bin_center)
    centre = np.array([np.mean(scene.shared.x), np.mean(scene.shared.y)])
    pad_yaw = obs["ee_yaw"]
    arms = [
        obs["q"].reshape(n, -1),
        0.1 * obs["qd"].reshape(n, -1),
        pads.reshape(n, -1),
        np.sin(pad_yaw),
        np.cos(pad_yaw),
        obs["pad_force"] / PAD_FORCE_SCALE,
    ]
    per_obj = np.concatenate(
        [
            box,
            np.sin(4 * yaw)[..., None],
            np.cos(4 * yaw)[..., None],
            size,
            obs["box_linvel"],
            obs["box_angvel"][..., 2:],
            box - pads[:, LEFT, None],
            box - pads[:, RIGHT, None],
            goal - box[..., :2],
            centre - box[..., :2],
            max_stage[..., None] / 3.0,
            inside[..., None],
            is_next[..., None],
        ],
        -1,
    )
    rest = [np.broadcast_to(goal, (n, 2)), obs["time"][:, None] / time_limit]
    return np.concatenate([*arms, per_obj.reshape(n, -1), *rest], axis=1).astype(np.float32)


def arm_targets(view: View, action: np.ndarray, max_m: float, max_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Pad targets [N, 2, 3] and yaws [N, 2] from actions [N, 8]: per arm a delta from its pad's pose."""
    a = action.reshape(-1, 2, 4)
    pos = view.obs["ee_pos"] + a[..., :3] * max_m
    yaw = view.obs["ee_yaw"] + a[..., 3] * max_rad
    return pos, yaw


class RLScratchSpec:
    """The whole task as a :class:`~tandem.skills.task.SkillSpec` (module docstring).

    It remembers the highest stage each object reached in each env's episode (the reward and
    the observation depend on it): ``score`` commits it, and a row whose clock reads 0 or one
    step (a new episode) starts again from the current stages.
    """

    name = NAME
    bimanual = True
    omega_dim = 2
    omega_kinds = ("x", "y")
    action_dim = 8

    def __init__(self, cfg: RLScratchConfig):
        self.cfg = cfg
        self.scene = cfg.task_env.scene
        self.timeout_s = cfg.timeout_s
        self.dt = 1.0 / cfg.env.policy_hz
        self._max_stage: np.ndarray | None = None

    def sample(self, rng: np.random.Generator) -> tuple[Layout, np.ndarray]:
        """A training layout of the task (split ``train``) and the bin goal as omega."""
        index = int(rng.integers(0, 2**31 - 1))
        return task_layout(self.scene, "train", self.cfg.layout_seed, index), np.asarray(self.scene.bin_center, float)

    def forget(self) -> None:
        """Drop the remembered stages (before new episodes in every row)."""
        self._max_stage = None

    def max_stage(self, view: View) -> np.ndarray:
        """[N, K] highest stage reached in each env's episode, the state of ``view`` included."""
        obs = view.obs
        now, _ = observed_stage_and_success(obs, self.scene)
        if self._max_stage is None or self._max_stage.shape != now.shape:
            return now
        fresh = obs["time"] < 1.5 * self.dt
        return np.where(fresh[:, None], now, np.maximum(self._max_stage, now))

    def features(self, view: View) -> np.ndarray:
        return features(view, self.max_stage(view), self.timeout_s, self.scene)

    def targets(self, view: View, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return arm_targets(view, action, self.cfg.max_step_m, self.cfg.max_step_rad)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        self._max_stage = m = self.max_stage(view)
        obs = view.obs
        terms = reward_terms(self.cfg.rewards, self.scene, obs, m, power)
        _, success = observed_stage_and_success(obs, self.scene)
        sc = self.scene
        off = np.stack(
            [off_table_mask(obs["box_pos"][:, j], sc.table_x, sc.table_half_width) for j in range(self.cfg.objects)], 1
        ).any(1)
        return StepScore(terms=terms, success=success, dropped=np.zeros_like(off), off_table=off)


def make_task(cfg: RLScratchConfig, seed: int = 0, num_envs: int | None = None) -> SkillTask:
    """The batched training task (a VecTask) of rl-scratch."""
    return SkillTask(RLScratchSpec(cfg), num_envs or cfg.num_envs, cfg.task_env, seed=seed)


class RLScratchRunner:
    """Deterministic rollouts of a trained rl-scratch policy on given layouts, by the executor's
    rules: an episode ends at its first success (every object placed in the bin) or at the time
    limit; CP from the highest stage each object reached; ED the time of success or the limit.
    With ``perturb``, as the executor: perturbed physics, the policy sees noisy box poses, the
    metrics read the true state."""

    def __init__(
        self,
        policy: SkillPolicy,
        cfg: RLScratchConfig,
        num_envs: int,
        seed: int = 0,
        perturb: PerturbConfig | None = None,
        first_episode: int = 0,
    ):
        self.policy = policy
        self.spec = RLScratchSpec(cfg)
        self.time_limit = cfg.timeout_s
        self.cfg = dataclasses.replace(cfg.task_env, num_envs=num_envs, episode_seconds=self.time_limit)
        self.scene = self.cfg.scene
        perturb = perturb or PerturbConfig()
        self.env = BimanualEnv(self.cfg, seed=seed, perturb=perturb, first_episode=first_episode)
        self.perceive = ObservationNoise(perturb, seed, first_episode)
        self.num_envs = num_envs

    @classmethod
    def load(
        cls,
        path: str | Path,
        scene: SceneConfig,
        num_envs: int,
        seed: int = 0,
        perturb: PerturbConfig | None = None,
        first_episode: int = 0,
    ) -> RLScratchRunner:
        """From a checkpoint directory written by ``tandem train-baseline rl-scratch`` (no pickle),
        for the task of ``scene`` (its ``n_boxes`` must be the checkpoint's)."""
        cfg = load_baseline_config(path, NAME, RLScratchConfig, scene.n_boxes)
        if cfg.objects != scene.n_boxes:
            raise ConfigError(
                f"rl-scratch checkpoint {str(path)!r} is for {cfg.objects} object(s), the task has {scene.n_boxes}"
            )
        probe = make_task(cfg, num_envs=1)
        policy = SkillPolicy.load(path, skill=NAME, obs_dim=probe.obs_dim, action_dim=probe.action_dim)
        return cls(policy, cfg, num_envs, seed, perturb, first_episode)

    def run(self, layouts: list[Layout], on_step=None) -> list[EpisodeResult]:
        """One episode per env; ``on_step(runner)`` after every policy step (e.g. to render)."""
        n, env, spec, scene = self.num_envs, self.env, self.spec, self.scene
        if len(layouts) != n:
            raise ValueError(f"need one layout per env: got {len(layouts)} for {n} envs")
        env.reset(np.arange(n), layouts)
        spec.forget()
        goal = np.broadcast_to(np.asarray(scene.bin_center, float), (n, 2))
        true = env.observe()
        obs = self.perceive(true)
        max_stage, _ = observed_stage_and_success(true, scene)
        done = np.zeros(n, dtype=bool)
        fault = np.zeros(n, dtype=bool)
        success_time = np.full(n, np.nan)
        for step in range(int(round(self.time_limit / env.dt))):
            view = make_view(spec, obs, goal, env.target_pos, env.target_yaw, False)
            pos, yaw = spec.targets(view, self.policy.act(spec.features(view)))
            env.set_targets(pos, yaw)
            power, physics_error = env.step()
            true = env.observe()
            obs = self.perceive(true)
            # A physics fault resets that env to a fresh layout: its episode ends here, failed.
            fault |= physics_error & ~done
            done |= fault
            spec.score(make_view(spec, obs, goal, env.target_pos, env.target_yaw, False), power.sum(1))
            stage, success = observed_stage_and_success(true, scene)
            max_stage = np.where(done[:, None], max_stage, np.maximum(max_stage, stage))
            now_ok = success & ~done
            success_time[now_ok] = (step + 1) * env.dt
            done |= now_ok
            if on_step is not None:
                on_step(self)
            if done.all():
                break
        cp = completion_progress(max_stage)
        success = done & ~fault
        ed = episode_duration(np.where(success, success_time, np.nan), self.time_limit)
        return [
            EpisodeResult(
                success=bool(success[e]), cp=float(cp[e]), ed=float(ed[e]), schedule=[[], []], fault=bool(fault[e])
            )
            for e in range(n)
        ]
