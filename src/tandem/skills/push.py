"""Single-arm push: bring a box to a target (x, y) with one pad.

Trained on the right arm; the left arm uses the same policy through mirroring. The other arm
waits where it is.

Start: box centre anywhere in the acting arm's region (its exclusive region or the shared
one), any yaw. Goal omega = (x, y) anywhere in the shared region, at least 0.1 m away.
Success: box centre within 0.05 m of the goal. The contact distance d_c is measured to a
pre-push point behind the box on the far side from the goal (measured to the box centre, the
calibration run learned nothing), and away from that point to a via point above the box (the
pad otherwise learned to sit against the box's near side, 0.29 m from the pre-push point).
In 30 % of training episodes the pad's first target is above the pre-push point.

With ``neighbour.enabled`` (:mod:`tandem.skills.neighbour`): the goal lies within
``neighbour.goal_radius`` of a staging slot's centre (either slot, drawn per episode; slot 1
lies outside the shared region), the box starts as above, and the neighbour stands in the
other slot, or is pushed into it meanwhile, or is absent. Its pose is appended to the
features; moving it is penalised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.layout import half_diagonal, sample_layout
from tandem.skills.base import SUCCESS_POS, RewardScales, goal_in_region, reward_terms
from tandem.skills.neighbour import (
    NeighbourConfig,
    draw_mode,
    draw_neighbour,
    first_fit,
    neighbour_extra,
    other_slots,
    slot_goal,
    with_neighbour,
)
from tandem.skills.task import RIGHT, StepScore, View, off_table_mask


@dataclass(frozen=True)
class PushConfig:
    """The push skill's task: distributions, limits and reward scales."""

    num_envs: int = 128
    timeout_s: float = 4.0
    """Skill time limit, s."""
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
    hover: float = 0.08
    """Away from the pre-push point the contact target is this far above the box top, m: the
    pad learns to pass over the box rather than get stuck against its near side."""
    near: float = 0.15
    """The contact target's height falls linearly from hover to push height as the pad's xy
    distance to the pre-push point falls from this to 0, m. (A step at 0.06 m taught the pad to
    hover just outside the step.)"""
    rewards: RewardScales = field(default_factory=RewardScales)
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1), start_q_noise=0.15))
    """start_q_noise 0.15 rad: in the task an arm starts in whatever posture earlier skills
    left; trained from home +- 0.02 rad only, success fell to about 0.6 from home +- 0.15."""
    neighbour: NeighbourConfig = field(
        default_factory=lambda: NeighbourConfig(standing=0.3, moving=0.3, waiting=0.2, escort=True)
    )
    """The neighbour variant (off by default): goals at the staging slots, a second box standing
    in the other slot, pushed into it meanwhile with the other arm's pad behind it, or absent
    (tandem.skills.neighbour)."""
    start_bank: str = ""
    """Recorded task states to start training episodes from (``tandem collect-starts --skill
    push``: each with the expert's goal and the scene's other box, as the neighbour), or "" for
    none."""
    start_bank_prob: float = 0.5
    """Share of training episodes that start from ``start_bank``."""


def single_arm_features(view: View, extra: list[np.ndarray]) -> np.ndarray:
    """Shared single-arm policy input: own proprioception and pad, other pad, box, then extra."""
    obs = view.obs
    a, o = RIGHT, 1 - RIGHT
    box = obs["box_pos"][:, 0]
    pad = obs["ee_pos"][:, a]
    yaw = obs["ee_yaw"][:, a]
    byaw = obs["box_yaw"][:, 0]
    parts = [
        obs["q"][:, a],
        obs["qd"][:, a] * 0.1,
        pad,
        np.sin(yaw)[:, None],
        np.cos(yaw)[:, None],
        obs["ee_pos"][:, o],
        box,
        np.sin(4 * byaw)[:, None],
        np.cos(4 * byaw)[:, None],
        obs["box_linvel"][:, 0, :2],
        obs["box_angvel"][:, 0, 2:],
        obs["box_size"][:, 0],
        *extra,
    ]
    return np.concatenate(parts, axis=1).astype(np.float32)


def single_arm_targets(view: View, action: np.ndarray, max_m: float, max_rad: float):
    """Delta control of the right pad from its current pose; the left entries are ignored."""
    pos = view.targets_pos.copy()
    yaw = view.targets_yaw.copy()
    pos[:, RIGHT] = view.obs["ee_pos"][:, RIGHT] + action[:, :3] * max_m
    yaw[:, RIGHT] = view.obs["ee_yaw"][:, RIGHT] + action[:, 3] * max_rad
    return pos, yaw


class PushSpec:
    warm_start_prob = 0.3
    name = "push"
    bimanual = False
    omega_dim = 2
    omega_kinds = ("x", "y")
    action_dim = 4

    def __init__(self, cfg: PushConfig):
        self.cfg = cfg
        self.timeout_s = cfg.timeout_s
        self.start_bank_prob = cfg.start_bank_prob

    def sample(self, rng):
        scene = self.cfg.env.scene
        lay = sample_layout(rng, scene, regions=(str(rng.choice(self.cfg.start_regions)),))
        return lay, goal_in_region(rng, scene.shared, lay.pos[0, :2], self.cfg.min_distance)

    def sample_with_neighbour(self, rng):
        """A start and goal with the neighbour (module docstring): (layout, omega, plan)."""
        cfg, nc = self.cfg, self.cfg.neighbour
        scene = cfg.env.scene
        mode = draw_mode(rng, nc)
        k = int(rng.integers(len(scene.staging_slots)))  # the goal's slot: drawn once, keeps its share

        def draw():
            lay = sample_layout(rng, scene, regions=(str(rng.choice(cfg.start_regions)),))
            start, radius = lay.pos[0, :2], float(half_diagonal(lay.size[0]))
            goal = slot_goal(rng, scene, nc, k, start, radius, cfg.min_distance)
            if goal is None:
                return None
            nb = draw_neighbour(rng, scene, nc, mode, other_slots(scene, k), (start, radius), goal)
            return None if nb is None else (with_neighbour(lay, nb), goal, nb.plan)

        return first_fit(draw, "push")

    def prepush_point(self, view: View) -> np.ndarray:
        """Where the pad should be to push the box goal-wards: behind it, at push height [N, 3]."""
        box = view.obs["box_pos"][:, 0]
        to_goal = view.omega - box[:, :2]
        d_p = np.linalg.norm(to_goal, axis=1)
        direction = to_goal / np.maximum(d_p[:, None], 1e-6)
        reach_back = view.obs["box_size"][:, 0, :2].max(1) / 2 + 0.03
        xy = box[:, :2] - direction * reach_back[:, None]
        return np.concatenate([xy, np.full((len(box), 1), self.cfg.push_height)], 1)

    def contact_target(self, view: View) -> np.ndarray:
        """The via point d_c is measured to, [N, 3]: the pre-push point's xy, at a height that
        falls from hover above the box to push height as the pad closes in (in xy)."""
        pre = self.prepush_point(view)
        pad = view.obs["ee_pos"][:, RIGHT]
        top = view.obs["box_size"][:, 0, 2]
        blend = np.clip(np.linalg.norm(pad[:, :2] - pre[:, :2], axis=1) / self.cfg.near, 0.0, 1.0)
        pre[:, 2] = self.cfg.push_height + blend * (top + self.cfg.hover - self.cfg.push_height)
        return pre

    def warm_start_targets(self, view: View, rng: np.random.Generator):
        """Pad above the pre-push point (the right arm's entry; the other arm keeps home)."""
        pos = view.targets_pos.copy()
        tgt = self.contact_target(view)
        tgt[:, 2] = view.obs["box_size"][:, 0, 2] + self.cfg.hover
        pos[:, RIGHT] = tgt
        to_goal = view.omega - view.obs["box_pos"][:, 0, :2]
        yaw = view.targets_yaw.copy()
        yaw[:, RIGHT] = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        yaw[:, RIGHT] = (yaw[:, RIGHT] + np.pi / 2) % np.pi - np.pi / 2  # the pad is two-faced
        return pos, yaw

    def features(self, view: View) -> np.ndarray:
        box = view.obs["box_pos"][:, 0]
        pad = view.obs["ee_pos"][:, RIGHT]
        # The pre-push point is a nonlinear function of box and goal; given explicitly, the
        # policy need not learn to compute it.
        return single_arm_features(
            view,
            [
                view.omega,
                view.omega - box[:, :2],
                pad - box,
                self.prepush_point(view) - pad,
                self.contact_target(view) - pad,
                *neighbour_extra(self.cfg.neighbour, view, (RIGHT,)),
            ],
        )

    def targets(self, view, action):
        return single_arm_targets(view, action, self.cfg.max_step_m, self.cfg.max_step_rad)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        obs = view.obs
        box = obs["box_pos"][:, 0]
        pad = obs["ee_pos"][:, RIGHT]
        d_p = np.linalg.norm(view.omega - box[:, :2], axis=1)
        d_c = np.linalg.norm(pad - self.contact_target(view), axis=1)
        success = d_p < SUCCESS_POS
        terms = reward_terms(self.cfg.rewards, d_c, d_p, np.zeros_like(d_p), success, power)
        scene = self.cfg.env.scene
        off = off_table_mask(box, scene.table_x, scene.table_half_width)
        return StepScore(terms=terms, success=success, dropped=np.zeros_like(off), off_table=off)
