"""Single-arm push: bring a box to a target (x, y) with one pad.

Trained on the right arm; the left arm uses the same policy through mirroring
(:func:`tandem.skills.base.mirror_observation`). The other arm holds its home pose (``wait``).

Start: box centre anywhere in the acting arm's region (its exclusive region or the shared
one), any yaw. Goal omega = (x, y) anywhere in the shared region, at least 0.1 m away.
Success: box centre within 0.05 m of the goal. The contact distance d_c is measured to a
pre-push point behind the box on the far side from the goal (measured to the box centre, the
calibration run learned nothing).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.layout import sample_layout
from tandem.skills.base import SUCCESS_POS, RewardScales, mirror_action, mirror_observation, reward_terms

RIGHT = 1


@dataclass(frozen=True)
class PushConfig:
    """The push skill's task: distributions, limits and reward scales."""

    num_envs: int = 128
    timeout_s: float = 4.0
    """Episode (skill) time limit, s."""
    max_step_m: float = 0.04
    """Pad displacement per policy step at action 1, m."""
    max_step_rad: float = 0.25
    """Pad yaw change per policy step at action 1, rad."""
    start_regions: tuple[str, ...] = ("right_only", "shared")
    """Regions the box starts in, for the right arm (mirrored for the left)."""
    min_distance: float = 0.10
    """Goals are at least this far from the start, m."""
    push_height: float = 0.06
    """Height of the pre-push point (pad centre), m."""
    rewards: RewardScales = field(default_factory=RewardScales)
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1)))


class PushTask:
    """:class:`~tandem.envs.vec_task.VecTask` for the push skill (arrays [N, ...])."""

    name = "push"
    arms = "single"
    omega_dim = 2
    action_dim = 4

    def __init__(self, cfg: PushConfig | None = None, seed: int = 0, arm: int = RIGHT):
        cfg = cfg or PushConfig()
        self.cfg = cfg
        env_cfg = dataclasses.replace(cfg.env, num_envs=cfg.num_envs, episode_seconds=cfg.timeout_s)
        self.env = BimanualEnv(env_cfg, seed=seed)
        self.num_envs = cfg.num_envs
        self.arm = arm
        self.mirrored = arm != RIGHT
        self.max_episode_steps = env_cfg.max_episode_steps
        self.goal = np.zeros((self.num_envs, 2))
        self.ever_succeeded = np.zeros(self.num_envs, dtype=bool)
        self.first_success_step = np.full(self.num_envs, -1)
        self._goal_rng = [np.random.default_rng([seed, 7, i]) for i in range(self.num_envs)]
        self._sample(np.arange(self.num_envs))
        self.obs_dim = self._features(self._view()).shape[1]

    # ---------------------------------------------------------------- episodes
    def _sample(self, ids: np.ndarray) -> None:
        scene = self.cfg.env.scene
        layouts = []
        for i in ids:
            rng = self._goal_rng[i]
            lay = sample_layout(rng, scene, regions=(str(rng.choice(self.cfg.start_regions)),))
            shared = scene.shared
            for _ in range(100):
                g = np.array([rng.uniform(*shared.x), rng.uniform(*shared.y)])
                if np.linalg.norm(g - lay.pos[0, :2]) >= self.cfg.min_distance:
                    break
            if self.mirrored:  # the right arm's distributions, reflected for the left arm
                lay.pos[:, 1] *= -1
                lay.yaw *= -1
                g[1] *= -1
            layouts.append(lay)
            self.goal[i] = g
        self.env.reset(ids, layouts)
        self.ever_succeeded[ids] = False
        self.first_success_step[ids] = -1

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.env.seed(seed)
            self._goal_rng = [np.random.default_rng([seed, 7, i]) for i in range(self.num_envs)]
        self._sample(np.arange(self.num_envs))
        return self._features(self._view())

    def _view(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The observation dict and goal as the right arm sees them (mirrored for the left)."""
        obs = self.env.observe()
        goal = self.goal.copy()
        if self.mirrored:
            obs = mirror_observation(obs)
            goal[:, 1] *= -1
        return obs, goal

    def _features(self, view) -> np.ndarray:
        obs, goal = view
        a, o = RIGHT, 1 - RIGHT
        box = obs["box_pos"][:, 0]
        pad = obs["ee_pos"][:, a]
        yaw = obs["ee_yaw"][:, a]
        byaw = obs["box_yaw"][:, 0]
        parts = [
            obs["q"][:, a], obs["qd"][:, a] * 0.1, pad, np.sin(yaw)[:, None], np.cos(yaw)[:, None],
            obs["ee_pos"][:, o], box, np.sin(4 * byaw)[:, None], np.cos(4 * byaw)[:, None],
            obs["box_linvel"][:, 0, :2], obs["box_angvel"][:, 0, 2:], obs["box_size"][:, 0], goal,
            goal - box[:, :2], pad - box,
        ]
        return np.concatenate(parts, axis=1).astype(np.float32)

    # ---------------------------------------------------------------- stepping
    def step(self, actions: np.ndarray):
        act = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 4), -1, 1)
        if self.mirrored:
            act = mirror_action(act)
        obs = self.env.observe()
        pos = obs["ee_pos"].copy()
        yaw = obs["ee_yaw"].copy()
        a = self.arm
        pos[:, a] += act[:, :3] * self.cfg.max_step_m
        yaw[:, a] += act[:, 3] * self.cfg.max_step_rad
        # The other arm waits at its home pose: targets fixed where home puts its pad.
        other = 1 - a
        pos[:, other] = self.env.target_pos[:, other]
        yaw[:, other] = self.env.target_yaw[:, other]
        self.env.set_targets(pos, yaw)
        power, physics_error = self.env.step()
        view = self._view()
        reward, success, terms, off_table = self._reward(view, power[:, a])
        first = success & ~self.ever_succeeded
        self.first_success_step[first] = self.env.step_count[first]
        self.ever_succeeded |= success
        terminated = off_table
        truncated = (self.env.step_count >= self.max_episode_steps) | physics_error
        feats = self._features(view)
        extras = {
            "final_obs": feats.copy(),
            "physics_error": physics_error,
            "success": success,
            "ever_succeeded": self.ever_succeeded.copy(),
            "first_success_step": self.first_success_step.copy(),
            "off_table": off_table,
            **terms,
        }
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            self._sample(done)
            feats[done] = self._features(self._view())[done]
        reward = np.where(physics_error, 0.0, reward)
        return feats, reward.astype(np.float32), terminated, truncated, extras

    def _reward(self, view, power):
        obs, goal = view
        box = obs["box_pos"][:, 0]
        pad = obs["ee_pos"][:, RIGHT]
        to_goal = goal - box[:, :2]
        d_p = np.linalg.norm(to_goal, axis=1)
        direction = to_goal / np.maximum(d_p[:, None], 1e-6)
        reach_back = obs["box_size"][:, 0, :2].max(1) / 2 + 0.03
        prepush = np.concatenate(
            [box[:, :2] - direction * reach_back[:, None], np.full((len(box), 1), self.cfg.push_height)], 1
        )
        d_c = np.linalg.norm(pad - prepush, axis=1)
        success = d_p < SUCCESS_POS
        terms = reward_terms(self.cfg.rewards, d_c, d_p, np.zeros_like(d_p), success, power)
        scene = self.cfg.env.scene
        off_table = (
            (box[:, 2] < 0.02)
            | (box[:, 0] < scene.table_x[0]) | (box[:, 0] > scene.table_x[1])
            | (np.abs(box[:, 1]) > scene.table_half_width)
        )
        return sum(terms.values()), success, terms, off_table

    def close(self) -> None:
        pass
