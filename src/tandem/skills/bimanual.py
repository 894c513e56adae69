"""Bimanual skills on a shared grasp frame: bi_push, bi_rotate and bi_pick_place.

Action [N, 6] in [-1, 1]: a move of the grasp centre (dx, dy, dz) and its yaw (dyaw), and a
squeeze depth per pad (left, right). The pads sit on the grasp frame's y axis, one each side
of the centre at the box's half extent along that axis minus the depth; depth runs from
``-open_gap`` (pads apart) to ``max_depth`` (pressing into the box; the OSC's stiffness turns
this capped depth into a capped squeeze force, ~20 N at 3 cm). Each pad's face turns with the
grasp yaw. Both arms receive pose targets, as in the paper; the grasp frame only couples them.

Success (paper): object within 0.05 m and 0.1 rad of omega on the dimensions omega sets.

With ``neighbour.enabled`` (:mod:`tandem.skills.neighbour`) each skill starts with its box
within ``neighbour.start_radius`` of a staging slot (either slot) and, in the
``neighbour.standing`` share of episodes, the neighbour in the other slot; bi_push's goal lies
within ``neighbour.goal_radius`` of the box's slot, and bi_rotate keeps its box near its slot
(not in the shared region, which slot 1 lies outside). The neighbour's pose is appended to
the features; moving it is penalised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tandem.config import ConfigError, EnvConfig, SceneConfig
from tandem.envs.batched import PAD_FORCE_SCALE
from tandem.envs.box_pose import box_extent_along
from tandem.envs.layout import sample_layout
from tandem.skills.base import (
    SUCCESS_POS,
    SUCCESS_ROT,
    RewardScales,
    angle_diff,
    goal_in_region,
    reward_terms,
    start_yaw_needing_turn,
    tanh_kernel,
)
from tandem.skills.neighbour import (
    NeighbourConfig,
    bimanual_start,
    check_bimanual,
    neighbour_extra,
    slot_distance,
    slot_goal,
)
from tandem.skills.task import LEFT, RIGHT, StepScore, View, is_tilted, off_table_mask

SIDE = np.array([1.0, -1.0])
"""The left pad works the grasp frame's +y side, the right pad its -y side."""
PAD_YAW_OFFSET = np.array([-np.pi / 2, np.pi / 2])
"""Pad yaw = grasp yaw + offset: each pad's face normal along the grasp y axis (as at home)."""
PADS = (LEFT, RIGHT)
SIDE_TARGET_BAND = 0.02
"""bi_pick_place's side targets lie this close to the farthest y a pad still fits, m: the
expert's ``bin_jitter``, where the two-object task sets its boxes."""


@dataclass(frozen=True)
class GraspConfig:
    """Limits of the grasp-frame action."""

    max_step_m: float = 0.03
    """Grasp-centre move per policy step at action 1, m (0.6 m/s at 20 Hz)."""
    max_step_rad: float = 0.15
    """Grasp yaw change per policy step at action 1, rad."""
    max_depth: float = 0.03
    """Deepest squeeze: pad targets this far inside the box face, m."""
    open_gap: float = 0.06
    """Widest opening: pad targets this far outside the box face, m."""
    min_height: float = 0.055
    """Lowest grasp-centre height (pad bottom just above the table), m."""


def grasp_state(view: View) -> tuple[np.ndarray, np.ndarray]:
    """The current grasp centre [N, 3] and yaw [N], read from the pads' targets."""
    pos = view.targets_pos
    centre = pos.mean(axis=1)
    d = pos[:, LEFT] - pos[:, RIGHT]  # along the grasp y axis (-sin yaw, cos yaw)
    return centre, np.arctan2(-d[:, 0], d[:, 1])


def grasp_targets(view: View, action: np.ndarray, cfg: GraspConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pad targets [N, 2, 3] and yaws [N, 2] for grasp-frame actions [N, 6]."""
    centre, yaw = grasp_state(view)
    centre = centre + action[:, :3] * cfg.max_step_m
    centre[:, 2] = np.maximum(centre[:, 2], cfg.min_height)
    yaw = yaw + action[:, 3] * cfg.max_step_rad
    obs = view.obs
    # Half-width of the box across the grasp (pad centres sit this far out, plus pad thickness).
    half = box_extent_along(obs["box_size"][:, 0], obs["box_yaw"][:, 0], yaw + np.pi / 2)
    depth = np.interp(action[:, 4:6], [-1.0, 1.0], [-cfg.open_gap, cfg.max_depth])  # [N, 2]
    offset = half[:, None] + 0.01 - depth  # 0.01: pad half-thickness
    axis = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], -1)  # grasp y axis
    pos = centre[:, None] + SIDE[None, :, None] * offset[..., None] * axis[:, None]
    pad_yaw = yaw[:, None] + PAD_YAW_OFFSET[None]
    return pos, pad_yaw


def bimanual_features(view: View, extra: list[np.ndarray]) -> np.ndarray:
    """Policy input: both arms' proprioception and pads, pad forces, the box, the grasp, extra."""
    obs = view.obs
    box = obs["box_pos"][:, 0]
    byaw = obs["box_yaw"][:, 0]
    centre, gyaw = grasp_state(view)
    n = box.shape[0]
    pad_yaw = obs["ee_yaw"]
    parts = [
        obs["q"].reshape(n, -1),
        0.1 * obs["qd"].reshape(n, -1),
        obs["ee_pos"].reshape(n, -1),
        np.sin(pad_yaw),
        np.cos(pad_yaw),
        obs["pad_force"] / PAD_FORCE_SCALE,
        box,
        np.sin(4 * byaw)[:, None],
        np.cos(4 * byaw)[:, None],
        obs["box_linvel"][:, 0],
        obs["box_angvel"][:, 0, 2:],
        obs["box_size"][:, 0],
        centre - box,
        np.sin(4 * (gyaw - byaw))[:, None],
        np.cos(4 * (gyaw - byaw))[:, None],
        (obs["ee_pos"] - box[:, None]).reshape(n, -1),
        *extra,
    ]
    return np.concatenate(parts, axis=1).astype(np.float32)


def pad_face_distance(view: View) -> np.ndarray:
    """Mean distance of the two pads to the centres of the box faces they should hold, [N], m.

    The faces are the two box faces most nearly perpendicular to the world y axis (the axis
    along which the arms face each other), at the box's mid height.
    """
    obs = view.obs
    box = obs["box_pos"][:, 0]
    byaw = obs["box_yaw"][:, 0]
    half = box_extent_along(obs["box_size"][:, 0], byaw, byaw + np.pi / 2)
    axis = np.stack([-np.sin(byaw), np.cos(byaw), np.zeros_like(byaw)], -1)
    faces = box[:, None] + SIDE[None, :, None] * (half[:, None, None] + 0.01) * axis[:, None]
    return np.linalg.norm(obs["ee_pos"] - faces, axis=-1).mean(1)


def pregrasp_targets(view: View, gap: float | np.ndarray = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Pad targets beside the box's two faces across y, ``gap`` (scalar or [N]) outside them,
    at mid height."""
    obs = view.obs
    box = obs["box_pos"][:, 0]
    byaw = obs["box_yaw"][:, 0]
    half = box_extent_along(obs["box_size"][:, 0], byaw, byaw + np.pi / 2)
    axis = np.stack([-np.sin(byaw), np.cos(byaw), np.zeros_like(byaw)], -1)
    centre = box.copy()
    centre[:, 2] = np.maximum(centre[:, 2], GraspConfig().min_height)
    gap = np.broadcast_to(np.asarray(gap, dtype=float), half.shape)
    pos = centre[:, None] + SIDE[None, :, None] * (half + 0.01 + gap)[:, None, None] * axis[:, None]
    return pos, byaw[:, None] + PAD_YAW_OFFSET[None]


def squeeze_force_term(force: np.ndarray, target: float, limit: float) -> np.ndarray:
    """Per env [N]: mean over pads of closeness of pad force [N, 2] to ``target`` N, minus an
    overload penalty above ``limit`` N."""
    close = 1.0 - np.minimum(np.abs(force - target) / target, 1.0)
    over = np.maximum(force - limit, 0.0) / limit
    return (close - over).mean(1)


# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BiPickPlaceConfig:
    """Squeeze-lift a box from the shared region and set it into the bin."""

    num_envs: int = 128
    timeout_s: float = 6.0
    start_yaw: float = 0.15
    """Start yaws in [-start_yaw, start_yaw], rad: what bi_rotate leaves (within 0.1 rad) and more."""
    target_jitter: float = 0.03
    """Targets: the bin centre +- this in x, m, resting on the bin floor."""
    target_across: bool = True
    """Target y anywhere across the bin where a pad still fits beside the box
    (``SceneConfig.bin_slot_y``): the two-object task sets boxes side by side. False: the bin
    centre +- ``target_jitter``."""
    warm_gap: tuple[float, float] = (-0.02, 0.04)
    """Warm starts put the pads this far outside the box faces (negative: pressing in, as
    bi_rotate leaves them), m, drawn per episode, with the grasp centre and yaw off by up to
    ``warm_offset`` m and 10 times that in rad. Pick-ups after bi_rotate dropped 1 in 5
    boxes while warm starts were only a 0.03 m gap."""
    warm_offset: float = 0.02
    start_bank: str = ""
    """Recorded task states to start training episodes from (``tandem collect-starts``;
    ``train-skill --start-bank``), or "" for none."""
    start_bank_prob: float = 0.5
    """Share of training episodes that start from ``start_bank``."""
    target_yaw: float = 0.1
    """Target yaws in [-target_yaw, target_yaw], rad."""
    side_targets: float = 0.0
    """With ``target_across``: the share of episodes whose target y lies at one side of the
    bin, within ``SIDE_TARGET_BAND`` of the farthest a pad still fits, where the two-object
    task sets every box (``ExpertConfig.bin_jitter``). 0 (the shipped stages 1-4): y uniform
    across the bin, so a lift from the far slot to a side was rare in training; there the
    stage-4 skill succeeded in 87.3 % of 300 episodes (``eval-skill --far-slot 1 --standing 0
    --waiting 0 --side-targets 1 --seed 2000``), against 98.3 % to anywhere in the bin."""
    release_force: float = 2.0
    """Success needs both pad forces below this (the box let go), N."""
    squeeze_target: float = 20.0
    """Squeeze force the force term rewards, N."""
    squeeze_limit: float = 40.0
    """Squeeze force above which the force term penalises, N."""
    lift: float = 1.0
    """Extra shaping: box bottom height (to 0.13 m) while both pads squeeze; full once the box
    is over its target."""
    force: float = 1.0
    """Extra shaping: squeeze force near ``squeeze_target``; full once the box is placed. At 0.3
    the policy learned to hover its pads 2 cm off the faces and never squeezed."""
    carry: float = 3.0
    """Extra shaping, per m/s: the lifted box's speed towards its target in xy (capped at
    0.5 m/s). Without it the policy lifted every box but stalled 0.4 m from the bin."""
    place: float = 2.0
    """Extra shaping: once over the target, the box's height closeness to the target's,
    linear over 0.5 m. Without it the policy carried boxes over the bin and held them there,
    0.35-0.45 m up (the paper's 0.05 m position term is flat that far away, and so was a
    1 - tanh(dz / 0.15) version of this term)."""
    grasp: GraspConfig = field(default_factory=lambda: GraspConfig(max_depth=0.02))
    rewards: RewardScales = field(default_factory=lambda: RewardScales(rot=0.5, success=4.0, sigma_pos_coarse=0.5))
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1), start_q_noise=0.15))
    """start_q_noise 0.15 rad: in the task the arms start a pick-up in whatever posture the
    skills before left them (0.07-0.33 rad from home measured), and more of those carries
    tipped the box over."""
    neighbour: NeighbourConfig = field(default_factory=lambda: NeighbourConfig(standing=0.5, waiting=0.25))
    """The neighbour variant (off by default): the box starts at a staging slot, a second box
    stands in the other slot in the ``standing`` share of episodes (tandem.skills.neighbour);
    episodes from ``start_bank`` get it in the slot farthest from their box, if it fits (beside
    46 % of the shipped bank's boxes, which the one-slot expert left mid-shared; measured with
    random neighbour sizes)."""


class BiPickPlaceSpec:
    warm_start_prob = 0.5

    def warm_start_targets(self, view: View, rng: np.random.Generator):
        n = len(view.omega)
        gap = rng.uniform(*self.cfg.warm_gap, n)
        pos, yaw = pregrasp_targets(view, gap=gap)
        off = self.cfg.warm_offset
        byaw = view.obs["box_yaw"][:, 0]
        along = rng.uniform(-off, off, n)[:, None] * np.stack([np.cos(byaw), np.sin(byaw)], -1)
        pos[:, :, :2] += along[:, None]
        return pos, yaw + rng.uniform(-10 * off, 10 * off, n)[:, None]

    name = "bi_pick_place"
    bimanual = True
    omega_dim = 4
    omega_kinds = ("x", "y", "z", "yaw")
    action_dim = 6

    def __init__(self, cfg: BiPickPlaceConfig):
        check_bimanual(cfg.neighbour, self.name)
        if not 0.0 <= cfg.side_targets <= 1.0:
            bad = cfg.side_targets
            raise ConfigError(f"config field 'side_targets' = {bad!r} is invalid: accepted a share in [0, 1]")
        if cfg.side_targets > 0.0 and not cfg.target_across:
            raise ConfigError(
                f"config field 'side_targets' = {cfg.side_targets!r} needs 'target_across' = True (targets "
                "across the bin): accepted 0 with target_across False"
            )
        self.cfg = cfg
        self.timeout_s = cfg.timeout_s
        self.start_bank_prob = cfg.start_bank_prob

    def sample(self, rng):
        scene = self.cfg.env.scene
        lay = sample_layout(rng, scene, regions=("shared",), yaw_range=(-self.cfg.start_yaw, self.cfg.start_yaw))
        return lay, self.goal(rng, lay.size[0])

    def sample_with_neighbour(self, rng):
        """The box at a staging slot, the neighbour in the other or absent: (layout, omega, plan)."""
        return bimanual_start(rng, self.cfg.env.scene, self.cfg.neighbour, lambda: self.sample(rng), what=self.name)

    def goal(self, rng, size: np.ndarray) -> np.ndarray:
        """A target in the bin for a box of full sides ``size`` [3]: omega [4]."""
        scene = self.cfg.env.scene
        bx, by = scene.bin_center
        j = self.cfg.target_jitter
        yaw = rng.uniform(-self.cfg.target_yaw, self.cfg.target_yaw)
        if self.cfg.target_across:
            y_max = scene.bin_slot_y(box_extent_along(size[None], np.array([yaw]), np.pi / 2)[0])
            # Drawn only with side targets on, so the shipped stages' goal streams stay as they were.
            if self.cfg.side_targets > 0.0 and rng.random() < self.cfg.side_targets:
                y = rng.choice((-1.0, 1.0)) * (y_max - rng.uniform(0.0, SIDE_TARGET_BAND))
            else:
                y = rng.uniform(-y_max, y_max)
        else:
            y = by + rng.uniform(-j, j)
        return np.array([bx + rng.uniform(-j, j), y, scene.bin_wall_thickness + size[2] / 2, yaw])

    def features(self, view: View) -> np.ndarray:
        box = view.obs["box_pos"][:, 0]
        err_yaw = view.omega[:, 3] - view.obs["box_yaw"][:, 0]
        return bimanual_features(
            view,
            [
                view.omega,
                view.omega[:, :3] - box,
                np.sin(err_yaw)[:, None],
                *neighbour_extra(self.cfg.neighbour, view, PADS),
            ],
        )

    def targets(self, view, action):
        return grasp_targets(view, action, self.cfg.grasp)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        obs, cfg = view.obs, self.cfg
        scene = cfg.env.scene
        box = obs["box_pos"][:, 0]
        size = obs["box_size"][:, 0]
        d_p = np.linalg.norm(view.omega[:, :3] - box, axis=1)
        d_r = angle_diff(obs["box_yaw"][:, 0], view.omega[:, 3], period=np.pi / 2)
        force = obs["pad_force"]
        released = (force < cfg.release_force).all(1)
        success = (d_p < SUCCESS_POS) & (d_r < SUCCESS_ROT) & released
        terms = reward_terms(cfg.rewards, pad_face_distance(view), d_p, d_r, success, power)
        d_xy = np.linalg.norm(view.omega[:, :2] - box[:, :2], axis=1)
        # Carrying is judged in xy: in 3D the low target would pull the box into the bin wall.
        terms["r_pos_coarse"] = cfg.rewards.pos_coarse * tanh_kernel(d_xy, cfg.rewards.sigma_pos_coarse)
        bottom = box[:, 2] - size[:, 2] / 2
        squeezing = (force > 5.0).all(1)
        # Stage credit: once over the target the lift term pays in full, and once placed the
        # squeeze term does, so lowering and letting go never lose reward. (With both terms
        # switched off over the bin the policy learned to hold the box high beside it.)
        over_target = d_xy < 0.08
        placed = d_p < SUCCESS_POS
        lift = np.where(over_target, 1.0, np.clip(bottom / 0.13, 0.0, 1.0) * squeezing)
        terms["r_lift"] = cfg.lift * lift
        squeeze = np.where(placed, 1.0, squeeze_force_term(force, cfg.squeeze_target, cfg.squeeze_limit))
        terms["r_force"] = cfg.force * squeeze
        to_target = (view.omega[:, :2] - box[:, :2]) / np.maximum(d_xy[:, None], 1e-6)
        v_toward = np.sum(obs["box_linvel"][:, 0, :2] * to_target, axis=1)
        lifted = (bottom > 0.03) & squeezing & ~over_target
        terms["r_carry"] = cfg.carry * np.clip(v_toward, -0.5, 0.5) * lifted
        dz = np.abs(box[:, 2] - view.omega[:, 2])
        terms["r_place"] = cfg.place * over_target * (1.0 - np.minimum(dz, 0.5) / 0.5)
        in_bin_xy = (np.abs(box[:, :2] - np.asarray(scene.bin_center)) < scene.bin_half).all(1)
        tilted = is_tilted(obs["box_quat"][:, 0])
        dropped = tilted | ((bottom < 0.005) & ~in_bin_xy & (obs["box_linvel"][:, 0, 2] < -0.3))
        off = off_table_mask(box, scene.table_x, scene.table_half_width)
        return StepScore(terms=terms, success=success, dropped=dropped, off_table=off)


# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BiRotateConfig:
    """Turn a box in the shared region to a target yaw with both pads."""

    num_envs: int = 128
    timeout_s: float = 4.0
    min_turn: float = 0.15
    """Turns of at least this much, rad (up to pi/4: a box repeats every pi/2)."""
    target_yaw: float = 0.1
    """Targets in [-target_yaw, target_yaw]: aligned for a lift, as the task needs."""
    keep_place: float = 0.5
    """Extra shaping: the box stays within ~0.1 m of where it started."""
    keep_radius: float | None = None
    """With a neighbour: the box is kept within this of a slot's centre (m); None:
    ``neighbour.start_radius``. The expert slides a box back to the near slot (``bi_push``)
    once it is 3 cm nearer the bin (``tandem.expert.planner.SLOT_MIN_X``)."""
    place_radius: float | None = None
    """With a neighbour: success also needs the box within this of a staging slot's centre (m),
    so that the turn ends where the next skill starts; None: the turn alone."""
    start_bank: str = ""
    """Recorded task states to start training episodes from (``tandem collect-starts``;
    ``train-skill --start-bank``), or "" for none: with ``approach``, bi_rotate starts right
    after a push, one pad behind the box where the push left it and the other at its
    pre-grasp pose."""
    start_bank_prob: float = 0.5
    """Share of training episodes that start from ``start_bank``."""
    grasp: GraspConfig = field(default_factory=GraspConfig)
    rewards: RewardScales = field(default_factory=lambda: RewardScales(pos=0.0, pos_coarse=0.0, rot=1.5))
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1)))
    neighbour: NeighbourConfig = field(default_factory=lambda: NeighbourConfig(standing=0.5, waiting=0.25))
    """The neighbour variant (off by default): the box starts at a staging slot, a second box
    stands in the other slot in the ``standing`` share of episodes (tandem.skills.neighbour);
    ``keep_place`` then keeps the box within ``neighbour.start_radius`` of a slot."""


class BiRotateSpec:
    warm_start_prob = 0.5

    def warm_start_targets(self, view: View, rng: np.random.Generator):
        return pregrasp_targets(view)

    name = "bi_rotate"
    bimanual = True
    omega_dim = 1
    omega_kinds = ("yaw",)
    action_dim = 6

    def __init__(self, cfg: BiRotateConfig):
        check_bimanual(cfg.neighbour, self.name)
        self.cfg = cfg
        self.timeout_s = cfg.timeout_s
        self.start_bank_prob = cfg.start_bank_prob

    def sample(self, rng):
        scene = self.cfg.env.scene
        target = rng.uniform(-self.cfg.target_yaw, self.cfg.target_yaw)
        lay = sample_layout(rng, scene, regions=("shared",))
        lay.yaw[0] = start_yaw_needing_turn(rng, lay.yaw[0], target, self.cfg.min_turn)
        return lay, np.array([target])

    def sample_with_neighbour(self, rng):
        """The box at a staging slot, the neighbour in the other or absent: (layout, omega, plan)."""
        return bimanual_start(rng, self.cfg.env.scene, self.cfg.neighbour, lambda: self.sample(rng), what=self.name)

    def goal(self, rng, size: np.ndarray) -> np.ndarray:
        """A target yaw for a start-bank episode (the recorded box needed a turn): omega [1]."""
        return np.array([rng.uniform(-self.cfg.target_yaw, self.cfg.target_yaw)])

    def features(self, view: View) -> np.ndarray:
        err = view.omega[:, 0] - view.obs["box_yaw"][:, 0]
        return bimanual_features(
            view,
            [np.sin(4 * err)[:, None], np.cos(4 * err)[:, None], *neighbour_extra(self.cfg.neighbour, view, PADS)],
        )

    def targets(self, view, action):
        return grasp_targets(view, action, self.cfg.grasp)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        obs, cfg = view.obs, self.cfg
        scene = cfg.env.scene
        box = obs["box_pos"][:, 0]
        d_r = angle_diff(obs["box_yaw"][:, 0], view.omega[:, 0], period=np.pi / 2)
        success = d_r < SUCCESS_ROT
        if cfg.neighbour.enabled and cfg.place_radius is not None:
            success &= slot_distance(box[:, :2], scene) <= cfg.place_radius
        terms = reward_terms(cfg.rewards, pad_face_distance(view), np.zeros_like(d_r), d_r, success, power)
        shared = scene.shared
        centre = np.array([np.mean(shared.x), np.mean(shared.y)])
        # Keep the box in the shared region (where the lift that follows starts).
        terms["r_keep"] = cfg.keep_place * tanh_kernel(
            np.linalg.norm(np.maximum(np.abs(box[:, :2] - centre) - [np.ptp(shared.x) / 2, shared.y[1]], 0), axis=1),
            0.1,
        )
        tilted = is_tilted(obs["box_quat"][:, 0])
        off = off_table_mask(box, scene.table_x, scene.table_half_width)
        if cfg.neighbour.enabled:
            # With a neighbour, keep the box at its staging slot instead (slot 1 lies outside shared).
            radius = cfg.neighbour.start_radius if cfg.keep_radius is None else cfg.keep_radius
            outside = np.maximum(slot_distance(box[:, :2], scene) - radius, 0.0)
            terms["r_keep"] = cfg.keep_place * tanh_kernel(outside, 0.1)
        return StepScore(terms=terms, success=success, dropped=tilted, off_table=off)


# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BiPushConfig:
    """Slide a box within the shared region to a target (x, y), held between both pads."""

    num_envs: int = 128
    timeout_s: float = 4.0
    min_distance: float = 0.08
    """Goals at least this far from the start, m."""
    force: float = 0.3
    """Extra shaping: squeeze force near ``squeeze_target``."""
    squeeze_target: float = 20.0
    squeeze_limit: float = 40.0
    grasp: GraspConfig = field(default_factory=GraspConfig)
    rewards: RewardScales = field(default_factory=RewardScales)
    env: EnvConfig = field(default_factory=lambda: EnvConfig(scene=SceneConfig(n_boxes=1)))
    neighbour: NeighbourConfig = field(
        default_factory=lambda: NeighbourConfig(
            standing=0.5, waiting=0.25, start_radius=0.10, goal_radius=0.10, cross=0.3
        )
    )
    """The neighbour variant (off by default): the box starts within 0.1 m of a staging slot
    and is sent to within 0.1 m of it, a second box stands in the other slot in the
    ``standing`` share of episodes (tandem.skills.neighbour); in the ``cross`` share it starts
    at the far slot and goes to the near one, alone."""


class BiPushSpec:
    warm_start_prob = 0.5

    def warm_start_targets(self, view: View, rng: np.random.Generator):
        return pregrasp_targets(view)

    name = "bi_push"
    bimanual = True
    omega_dim = 2
    omega_kinds = ("x", "y")
    action_dim = 6

    def __init__(self, cfg: BiPushConfig):
        check_bimanual(cfg.neighbour, self.name)
        self.cfg = cfg
        self.timeout_s = cfg.timeout_s

    def sample(self, rng):
        scene = self.cfg.env.scene
        lay = sample_layout(rng, scene, regions=("shared",))
        return lay, goal_in_region(rng, scene.shared, lay.pos[0, :2], self.cfg.min_distance)

    def sample_with_neighbour(self, rng):
        """The box near a staging slot, a goal near it, the neighbour in the other slot or
        absent: (layout, omega, plan)."""
        cfg = self.cfg
        scene = cfg.env.scene

        def goal(slot, start, radius):
            return slot_goal(rng, scene, cfg.neighbour, slot, start, radius, cfg.min_distance)

        return bimanual_start(rng, scene, cfg.neighbour, lambda: self.sample(rng), goal, what=self.name)

    def features(self, view: View) -> np.ndarray:
        box = view.obs["box_pos"][:, 0]
        return bimanual_features(
            view, [view.omega, view.omega - box[:, :2], *neighbour_extra(self.cfg.neighbour, view, PADS)]
        )

    def targets(self, view, action):
        return grasp_targets(view, action, self.cfg.grasp)

    def score(self, view: View, power: np.ndarray) -> StepScore:
        obs, cfg = view.obs, self.cfg
        scene = cfg.env.scene
        box = obs["box_pos"][:, 0]
        d_p = np.linalg.norm(view.omega - box[:, :2], axis=1)
        success = d_p < SUCCESS_POS
        terms = reward_terms(cfg.rewards, pad_face_distance(view), d_p, np.zeros_like(d_p), success, power)
        terms["r_force"] = cfg.force * squeeze_force_term(obs["pad_force"], cfg.squeeze_target, cfg.squeeze_limit)
        tilted = is_tilted(obs["box_quat"][:, 0])
        off = off_table_mask(box, scene.table_x, scene.table_half_width)
        return StepScore(terms=terms, success=success, dropped=tilted, off_table=off)
