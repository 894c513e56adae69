"""Single-arm rotate: turn a box in place to a target yaw with one pad.

Trained on the right arm, mirrored for the left. Start: box anywhere in the acting arm's
region. Goal omega = target yaw; a box looks alike every pi/2, so turns are at most pi/4, and
targets are near 0 (aligned for a bimanual lift), as the long-horizon task needs them.
Success: box yaw within 0.1 rad of the target (modulo pi/2). The contact distance d_c is
measured to the box's surface (any face), the rotation reward carries the direction.

With ``neighbour.enabled`` (:mod:`tandem.skills.neighbour`): the box starts as above and the
neighbour stands in a staging slot clear of it, or is pushed into one meanwhile, or is
absent. Its pose is appended to the features; moving it is penalised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.layout import half_diagonal, sample_layout
from tandem.skills.base import (
    SUCCESS_ROT,
    RewardScales,
    angle_diff,
    reward_terms,
    start_yaw_needing_turn,
    tanh_kernel,
)
from tandem.skills.neighbour import (
    NeighbourConfig,
    draw_mode,
    draw_neighbour,
    first_fit,
    neighbour_extra,
    with_neighbour,
)
from tandem.skills.push import single_arm_features, single_arm_targets
from tandem.skills.task import RIGHT, StepScore, View, off_table_mask


@dataclass(frozen=True)
class RotateConfig:
    num_envs: int = 128
    timeout_s: float = 4.0
    max_step_m: float = 0.04
    max_step_rad: float = 0.25
    start_regions: tuple[str, ...] = ("right_only", "shared")
    min_turn: float = 0.15
    """Turns of at least this much, rad."""
    target_yaw: float = 0.1
    """Targets in [-target_yaw, target_yaw], rad."""
    keep_place: float = 0.3
    """Extra shaping: the box stays near where it started (1 - tanh(d / 0.1))."""
    keep_tol: float = 1.0
    """Success also needs the box within this of where it started, m (1.0: off). The shipped
    rotate moves a box 0.1-0.25 m as it turns it (29.5 % of its turns keep within 0.08 m). A
    3.0 -> 5.5 M-step fine-tune with keep_tol 0.08 and keep_place 1.0 reached 40 % within
    0.08 m but fell from 93 % to 82.5 % on the turn alone, so it is not shipped: one pad turns a
    box by pushing it."""
    rewards: RewardScales = field(default_factory=lambda: RewardScales(pos=0.0, pos_coarse=0.0, rot=1.5))
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1), start_q_noise=0.15))
    """start_q_noise 0.15 rad: in the task an arm starts in whatever posture earlier skills
    left; trained from home +- 0.02 rad only, success fell to about 0.6 from home +- 0.15."""
    neighbour: NeighbourConfig = field(
        default_factory=lambda: NeighbourConfig(standing=0.4, moving=0.3, waiting=0.15, escort=True)
    )
    """The neighbour variant (off by default): a second box standing in a staging slot, pushed
    into one meanwhile, or absent (tandem.skills.neighbour)."""


def distance_to_box(point: np.ndarray, box_pos: np.ndarray, box_yaw: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Distance from points [N, 3] to the surfaces of boxes (yawed), [N], m (0 inside)."""
    d = point - box_pos
    c, s = np.cos(-box_yaw), np.sin(-box_yaw)
    local = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)
    out = np.maximum(np.abs(local) - size / 2, 0.0)
    return np.linalg.norm(out, axis=1)


class RotateSpec:
    """omega = (target yaw, start x, start y): the scheduler sets the yaw; whoever starts the
    skill fills in where the box is now, which anchors the stay-in-place term."""

    name = "rotate"
    bimanual = False
    omega_dim = 3
    omega_kinds = ("yaw", "x", "y")
    action_dim = 4

    def __init__(self, cfg: RotateConfig):
        self.cfg = cfg
        self.timeout_s = cfg.timeout_s

    def sample(self, rng):
        scene = self.cfg.env.scene
        lay = sample_layout(rng, scene, regions=(str(rng.choice(self.cfg.start_regions)),))
        target = rng.uniform(-self.cfg.target_yaw, self.cfg.target_yaw)
        lay.yaw[0] = start_yaw_needing_turn(rng, lay.yaw[0], target, self.cfg.min_turn)
        return lay, np.array([target, lay.pos[0, 0], lay.pos[0, 1]])

    def sample_with_neighbour(self, rng):
        """A start with the neighbour (module docstring): (layout, omega, plan)."""
        nc, scene = self.cfg.neighbour, self.cfg.env.scene
        mode = draw_mode(rng, nc)
        slots = range(len(scene.staging_slots))

        def draw():
            lay, omega = self.sample(rng)
            start = (lay.pos[0, :2], float(half_diagonal(lay.size[0])))
            nb = draw_neighbour(rng, scene, nc, mode, slots, start)
            return None if nb is None else (with_neighbour(lay, nb), omega, nb.plan)

        return first_fit(draw, "rotate")

    def features(self, view: View) -> np.ndarray:
        o = view.obs
        err = view.omega[:, 0] - o["box_yaw"][:, 0]
        box = o["box_pos"][:, 0]
        pad = o["ee_pos"][:, RIGHT]
        return single_arm_features(
            view,
            [
                np.sin(4 * err)[:, None],
                np.cos(4 * err)[:, None],
                pad - box,
                view.omega[:, 1:] - box[:, :2],
                *neighbour_extra(self.cfg.neighbour, view, (RIGHT,)),
            ],
        )

    def targets(self, view, action):
        return single_arm_targets(view, action, self.cfg.max_step_m, self.cfg.max_step_rad)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        o, cfg = view.obs, self.cfg
        scene = cfg.env.scene
        box = o["box_pos"][:, 0]
        d_r = angle_diff(o["box_yaw"][:, 0], view.omega[:, 0], period=np.pi / 2)
        d_c = distance_to_box(o["ee_pos"][:, RIGHT], box, o["box_yaw"][:, 0], o["box_size"][:, 0])
        drift = np.linalg.norm(box[:, :2] - view.omega[:, 1:], axis=1)
        success = (d_r < SUCCESS_ROT) & (drift < cfg.keep_tol)
        terms = reward_terms(cfg.rewards, d_c, np.zeros_like(d_r), d_r, success, power)
        terms["r_keep"] = cfg.keep_place * tanh_kernel(drift, 0.1)
        off = off_table_mask(box, scene.table_x, scene.table_half_width)
        return StepScore(terms=terms, success=success, dropped=np.zeros_like(off), off_table=off)
