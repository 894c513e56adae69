"""Skills that see their neighbour: a second box beside the skill's object (issue 15, item 3).

A skill config's ``neighbour`` section (:class:`NeighbourConfig`) is off by default, so the
shipped skills' observations and start states stay as they were trained. Turned on, the
skill's task holds two boxes: box 0 is the skill's object, box 1 (:data:`NEIGHBOUR`) its
neighbour, and every episode draws one of four modes:

``absent``
    The neighbour is parked on the floor beside the table, out of every reach; its
    observation entries are zero, with the present flag 0.
``standing``
    It stands in a staging slot (``SceneConfig.staging_slots``) other than the one the
    object starts in or is sent to, within ``slot_jitter`` of the slot's centre, at any yaw.
``waiting``
    It stands in a one-arm region at any yaw, as a box waits there for its push: the other
    arm's region for a one-arm skill, either one for a bimanual skill.
``moving`` (one-arm skills only)
    It is pushed from the other arm's one-arm region into such a slot at the same time,
    standing in for the other arm's push. The push is scripted, not simulated with a pad:
    before every policy step its centre is set ``speed`` x dt further along the straight
    line to its slot (yaw and height kept) and its free joint's velocity to the line's, so a
    box in its way is shoved as by a kinematic body. Once it arrives it is free and stands
    like a ``standing`` one.

Each episode draws its mode and the object's slot (the goal's for push, the start's for the
bimanual skills; either slot alike) once, then the rest (boxes, places) until these
clearances hold, m: the object's circumscribed circle (so it may turn anywhere in place), at
its start and at its goal (push, bi_push), stays ``gap`` clear of the neighbour's footprint at
its slot, of a moving neighbour's swept circle (the object's start only), and of the bin;
starts and goals of the object lie at x <= ``reach_x``. Two large boxes turned far from a
lifting yaw do not fit side by side, so with a neighbour the boxes drawn lean slightly small:
a mean circumscribed radius of 0.170-0.176 m for the object, 0.173-0.175 m for the neighbour,
against 0.177 m without one (1,000 starts of each skill's defaults).

The neighbour in the observation (:func:`neighbour_features`, appended to the skill's own
features, in the skill's frame, so mirrored for a left-arm skill like the rest): present flag
(its centre above the table top), its centre minus the object's [3], minus each pad's [3 per
pad], sin and cos of 4 x its yaw, its sides along the wrapped yaw [3]; all zero when absent.

Penalty (:func:`neighbour_terms`, named reward terms, scales here): ``c_neighbour_shift`` per m
the neighbour's centre has moved (xy) from where it came to rest (its start, or its slot for a
moving one), capped at ``shift_cap``, and ``c_neighbour_speed`` per m/s of its xy speed; both
count only while it is free. Success stays the paper's (the object within 0.05 m / 0.1 rad).

extras of :class:`~tandem.skills.task.SkillTask` with a neighbour (arrays [N]):
``neighbour_mode`` (0 absent, 1 standing, 2 moving, 3 waiting; :data:`MODES`), ``neighbour_shift`` (m,
this step), ``neighbour_displaced`` (moved more than ``displaced`` m this episode) and
``neighbour_displaced_until_success`` (the same, counting only steps up to the first success).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from tandem.config import ConfigError, SceneConfig
from tandem.envs.layout import Layout, half_diagonal
from tandem.sim.scene import FLOOR_Z, PARK_X

if TYPE_CHECKING:
    from tandem.envs.batched import BimanualEnv
    from tandem.skills.task import View

NEIGHBOUR = 1
"""Box index of the neighbour; box 0 is the skill's object."""
ABSENT, STANDING, MOVING, WAITING = 0, 1, 2, 3
MODES = ("absent", "standing", "moving", "waiting")
"""Names of the modes, by their number in ``neighbour_mode``."""
MOVER_REGION = "left_only"
"""Where a moving neighbour starts, in the frame of a right-arm skill: the other arm's region."""
ESCORT_HEIGHT, ESCORT_HOVER, ESCORT_NEAR = 0.06, 0.08, 0.15
"""An escorting pad's push height, its hover above the box top and where it comes down, m
(the push skill's defaults: ``PushConfig.push_height``, ``hover``, ``near``)."""
ESCORT_GAP = 0.06
"""An escorting pad's target lies this far behind the face of its box, m: out of touch (the box
is scripted, so a pad against it only shoved it on once it stopped: 1.6-2 cm past its slot
with 0.03 m)."""
ESCORT_BACK_OFF = 0.10
"""Once its box has arrived, the escorting pad's target lies this far behind the box's face, m."""
MAX_DRAWS = 1000
"""Attempts at a start with the clearances before a sampler gives up."""
CfgT = TypeVar("CfgT")


@dataclass(frozen=True)
class NeighbourConfig:
    """The neighbour variant of a skill's task (module docstring)."""

    enabled: bool = False
    """Two boxes: the skill's object and a neighbour. False: the one-box task (the shipped skills')."""
    standing: float = 0.5
    """Share of episodes with the neighbour standing in another staging slot."""
    moving: float = 0.0
    """Share of episodes with the neighbour pushed into another slot meanwhile (one-arm skills
    only)."""
    waiting: float = 0.0
    """Share of episodes with the neighbour standing in a one-arm region (``waiting``); the rest
    of the episodes have none (``absent``). Without it, a skill saw a box waiting there (the
    sequential expert's first push, the bimanual skills' start beside it) only as the start
    of a moving one."""
    slot_jitter: float = 0.02
    """The neighbour stands (or arrives) within this of its slot's centre, m."""
    start_radius: float = 0.05
    """Bimanual skills: the object starts within this of a slot's centre, m."""
    goal_radius: float = 0.03
    """push and bi_push: the goal lies within this of a slot's centre, m."""
    reach_x: float = 0.52
    """No start or goal of the object beyond this x, m: both arms reach the bimanual grasp
    poses up to x = 0.52 (``SceneConfig.staging_slots``)."""
    gap: float = 0.01
    """Least free space at the start between the object's circumscribed circle and the
    neighbour's footprint (or a moving one's swept circle), and between either and the bin, m."""
    speed: tuple[float, float] = (0.12, 0.25)
    """Range of a moving neighbour's speed, m/s (drawn per episode): a scripted one-arm push
    of about 0.35 m in 1.4-2.9 s, as the expert's pushes take (about 2.35 s, issue 15)."""
    shift_penalty: float = 20.0
    """Penalty per m the neighbour's centre has moved (xy) from where it came to rest."""
    shift_cap: float = 0.25
    """The shift penalty stops growing beyond this shift, m."""
    speed_penalty: float = 2.0
    """Penalty per m/s of the neighbour's xy speed while it is free."""
    displaced: float = 0.02
    """A neighbour moved more than this (xy, m) from where it came to rest is displaced."""
    far_slot: float | None = None
    """Bimanual skills: the share of episodes (outside ``cross``) whose object starts at the
    last staging slot, the one farthest from the bin; the other slots share the rest alike.
    None: every slot alike (the shipped stages' draw). The expert works on no box there with
    another on the table: it slides a box at the far slot to the near one first
    (``ExpertConfig.slide_from_far``), and there the pads pass beside a box waiting in a one-arm
    region or reach past one standing in the near slot, where the shipped skills moved it."""
    off_slot: float = 0.0
    """Bimanual skills: the share of episodes (outside ``cross``) whose object starts where the
    skill's own start distribution puts it, anywhere in the shared region, not at a slot, with
    the neighbour waiting in a one-arm region. That is the `mixed` task's start: a box that
    begins in the shared region is turned and lifted where it stands while the other box waits
    for its push (``tandem.expert.planner``). A bi_rotate resumed with 0.3 (session 26) kept
    that box still in the task, but the experts' `mixed` SR fell: the push after it was weak
    from where the box waited (``docs/experiments/neighbour.md``). 0: never (the shipped
    stages' draw, unchanged)."""
    cross: float = 0.0
    """bi_push only: share of episodes that start at the far staging slot with the goal at the
    near one and no neighbour (the far box's slide once the near one is in the bin; trained
    without, bi_push kept a box within its slot only). The rest draw their slot as before."""
    escort: bool = False
    """One-arm skills: a moving neighbour comes with its pusher. The idle arm's pad follows
    behind it at push height, as the other arm's push in the task (:meth:`NeighbourTracker.
    escort`). Without one (stage 1 of the shipped push), 10 of 50 pushes into the near slot
    timed out while the other arm pushed beside them (50 validation layouts of the slot
    expert)."""

    def __post_init__(self) -> None:
        for name in ("standing", "moving", "waiting"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"config field 'neighbour.{name}' = {v!r} is invalid: accepted a share in [0, 1]")
        if self.standing + self.moving + self.waiting > 1.0 + 1e-12:
            raise ConfigError(
                "config fields 'neighbour.standing' + 'neighbour.moving' + 'neighbour.waiting' = "
                f"{self.standing + self.moving + self.waiting!r} are invalid: accepted a sum <= 1 "
                "(the rest of the episodes have no neighbour)"
            )
        for name in ("slot_jitter", "start_radius", "goal_radius", "gap", "shift_penalty", "speed_penalty"):
            v = getattr(self, name)
            if v < 0:
                raise ConfigError(f"config field 'neighbour.{name}' = {v!r} is invalid: accepted >= 0")
        if self.far_slot is not None and not 0.0 <= self.far_slot <= 1.0:
            raise ConfigError(
                f"config field 'neighbour.far_slot' = {self.far_slot!r} is invalid: accepted a share in [0, 1] or None"
            )
        if not 0.0 <= self.off_slot <= 1.0:
            raise ConfigError(
                f"config field 'neighbour.off_slot' = {self.off_slot!r} is invalid: accepted a share in [0, 1]"
            )
        if not 0.0 <= self.cross <= 1.0:
            raise ConfigError(f"config field 'neighbour.cross' = {self.cross!r} is invalid: accepted a share in [0, 1]")
        for name in ("shift_cap", "displaced"):
            v = getattr(self, name)
            if v <= 0:
                raise ConfigError(f"config field 'neighbour.{name}' = {v!r} is invalid: accepted > 0 m")
        lo, hi = self.speed
        if not 0 < lo <= hi <= 1.0:
            raise ConfigError(
                f"config field 'neighbour.speed' = {self.speed!r} is invalid: "
                "accepted (min, max) with 0 < min <= max <= 1 m/s"
            )


def neighbour_variant(cfg: CfgT, skill: str) -> CfgT:
    """A skill config with its neighbour section enabled; refuses a skill without one."""
    if not isinstance(getattr(cfg, "neighbour", None), NeighbourConfig):
        raise ConfigError(f"skill {skill!r} has no neighbour variant (its {type(cfg).__name__} has no neighbour)")
    return dataclasses.replace(cfg, neighbour=dataclasses.replace(cfg.neighbour, enabled=True))


def has_neighbour(spec) -> bool:
    """Whether a skill spec is its neighbour variant (its config's ``neighbour.enabled``)."""
    nb = getattr(getattr(spec, "cfg", None), "neighbour", None)
    return isinstance(nb, NeighbourConfig) and nb.enabled


def trained_with_neighbour(ckpt: str | os.PathLike) -> bool:
    """Whether the checkpoint's config.json says it was trained with a neighbour."""
    try:
        cfg = json.loads((Path(ckpt) / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False  # the policy loader names what is wrong with the checkpoint
    return bool(((cfg.get("skill_config") or {}).get("neighbour") or {}).get("enabled", False))


def check_bimanual(cfg: NeighbourConfig, skill: str) -> None:
    """Refuse a moving neighbour for a bimanual skill: with both arms busy nobody pushes it."""
    if cfg.enabled and cfg.moving > 0:
        raise ConfigError(
            f"config field 'neighbour.moving' = {cfg.moving!r} is invalid for {skill}: accepted 0 "
            "(a bimanual skill occupies both arms, so no neighbour is pushed meanwhile)"
        )


@dataclass
class NeighbourPlan:
    """What the neighbour does in an episode (spec frame until the task mirrors it)."""

    mode: int
    """:data:`ABSENT`, :data:`STANDING`, :data:`MOVING` or :data:`WAITING`."""
    end: np.ndarray
    """[2] where it comes to rest (its start unless moving), m."""
    speed: float = 0.0
    """A moving neighbour's speed, m/s."""

    def mirrored(self) -> NeighbourPlan:
        """The plan in the mirror scene (about y = 0)."""
        return NeighbourPlan(self.mode, self.end * np.array([1.0, -1.0]), self.speed)


@dataclass
class NeighbourBox:
    """A drawn neighbour: its box and its plan."""

    pos: np.ndarray
    """Centre [3], m."""
    yaw: float
    size: np.ndarray
    """Full sides [3], m."""
    mass: float
    friction: float
    region: str
    """``"parked"``, ``"slot<k>"`` or the region a moving neighbour starts in."""
    plan: NeighbourPlan


# ---------------------------------------------------------------------------- geometry
def point_rect_distance(p: np.ndarray, centre: np.ndarray, yaw: float, half: np.ndarray) -> float:
    """Distance from a point [2] to a rectangle (centre [2], yaw, half sides [2]), m (0 inside)."""
    d = np.asarray(p, float) - np.asarray(centre, float)
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(half, float)[:2], 0.0)))


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from a point [2] to the segment a-b, m."""
    ab = np.asarray(b, float) - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def clear_of_bin(scene: SceneConfig, xy: np.ndarray, radius: float, gap: float) -> bool:
    """Whether a circle (centre [2], radius) stays ``gap`` clear of the bin and its walls."""
    half = scene.bin_half + scene.bin_wall_thickness
    return point_rect_distance(xy, np.asarray(scene.bin_center), 0.0, half) >= radius + gap


def slot_distance(xy: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """Distance of points [N, 2] to the nearest staging slot's centre, [N], m."""
    slots = np.asarray(scene.staging_slots)
    return np.linalg.norm(np.asarray(xy)[:, None] - slots[None], axis=-1).min(1)


def in_disc(rng: np.random.Generator, centre, radius: float) -> np.ndarray:
    """A point [2] uniform in the disc of ``radius`` around ``centre``."""
    r = radius * np.sqrt(rng.random())
    a = rng.uniform(-np.pi, np.pi)
    return np.asarray(centre, float) + r * np.array([np.cos(a), np.sin(a)])


# ---------------------------------------------------------------------------- sampling
T = TypeVar("T")


def first_fit(draw: Callable[[], T | None], what: str) -> T:
    """The first of up to :data:`MAX_DRAWS` calls of ``draw`` that returns a start (not None)."""
    for _ in range(MAX_DRAWS):
        out = draw()
        if out is not None:
            return out
    raise RuntimeError(
        f"{what}: no start with the neighbour's clearances in {MAX_DRAWS} draws: lower neighbour.gap, "
        "neighbour.slot_jitter or neighbour.start_radius, or shrink scene.box_footprint"
    )


def draw_mode(rng: np.random.Generator, cfg: NeighbourConfig) -> int:
    """This episode's mode, with the configured shares."""
    u = rng.random()
    if u < cfg.standing:
        return STANDING
    if u < cfg.standing + cfg.moving:
        return MOVING
    return WAITING if u < cfg.standing + cfg.moving + cfg.waiting else ABSENT


def draw_neighbour(
    rng: np.random.Generator,
    scene: SceneConfig,
    cfg: NeighbourConfig,
    mode: int,
    slots: Sequence[int],
    start: tuple[np.ndarray, float],
    goal: np.ndarray | None = None,
    size: np.ndarray | None = None,
    waiting_sides: int = 1,
) -> NeighbourBox | None:
    """A neighbour in ``mode`` (spec frame) in one of ``slots`` (indices into the scene's
    staging slots), clear of the object's circle (``start`` = (centre [2], radius)) there and
    at ``goal`` [2]; None if this draw breaks a clearance. ``size`` [3] keeps a given box.
    A waiting one stands in the other arm's one-arm region, or (``waiting_sides`` 2, the
    bimanual skills) in either."""
    if size is None:
        size = np.array([rng.uniform(*scene.box_footprint), rng.uniform(*scene.box_footprint)])
        size = np.append(size, rng.uniform(*scene.box_height))
    mass, friction = rng.uniform(*scene.box_mass), rng.uniform(*scene.box_friction)
    yaw = rng.uniform(-np.pi / 4, np.pi / 4)
    if mode == ABSENT:
        pos = np.array([PARK_X + NEIGHBOUR, 0.0, FLOOR_Z + size[2] / 2])
        return NeighbourBox(pos, 0.0, size, mass, friction, "parked", NeighbourPlan(ABSENT, pos[:2].copy()))
    xy_o, r_o = start
    points = [xy_o] + ([] if goal is None else [goal])

    def in_the_way(at: np.ndarray) -> bool:
        """The object's circle at its start or goal comes within ``gap`` of a neighbour at ``at``."""
        return any(point_rect_distance(p, at, yaw, size[:2] / 2) < r_o + cfg.gap for p in points)

    if mode == WAITING:
        region = "right_only" if waiting_sides == 2 and rng.random() < 0.5 else MOVER_REGION
        rect = scene.region(region)
        at = np.array([rng.uniform(*rect.x), rng.uniform(*rect.y)])
        if in_the_way(at):
            return None
        pos = np.array([at[0], at[1], size[2] / 2])
        return NeighbourBox(pos, yaw, size, mass, friction, region, NeighbourPlan(WAITING, at))
    k = int(rng.choice(np.asarray(slots)))
    end = in_disc(rng, scene.staging_slots[k], cfg.slot_jitter)
    r = float(half_diagonal(size))
    if in_the_way(end):
        return None
    if not clear_of_bin(scene, end, r, cfg.gap):
        return None
    if mode == STANDING:
        pos = np.array([end[0], end[1], size[2] / 2])
        return NeighbourBox(pos, yaw, size, mass, friction, f"slot{k}", NeighbourPlan(STANDING, end))
    rect = scene.region(MOVER_REGION)
    begin = np.array([rng.uniform(*rect.x), rng.uniform(*rect.y)])
    if point_segment_distance(xy_o, begin, end) < r_o + r + cfg.gap:
        return None
    pos = np.array([begin[0], begin[1], size[2] / 2])
    plan = NeighbourPlan(MOVING, end, float(rng.uniform(*cfg.speed)))
    return NeighbourBox(pos, yaw, size, mass, friction, MOVER_REGION, plan)


def with_neighbour(obj: Layout, nb: NeighbourBox) -> Layout:
    """The two-box layout: the one-box layout ``obj``'s box, then the neighbour."""
    return Layout(
        pos=np.stack([obj.pos[0], nb.pos]),
        yaw=np.array([obj.yaw[0], nb.yaw]),
        size=np.stack([obj.size[0], nb.size]),
        mass=np.array([obj.mass[0], nb.mass]),
        friction=np.array([obj.friction[0], nb.friction]),
        region=[obj.region[0], nb.region],
    )


def other_slots(scene: SceneConfig, slot: int) -> list[int]:
    return [k for k in range(len(scene.staging_slots)) if k != slot]


def move_to_slot(rng: np.random.Generator, scene: SceneConfig, cfg: NeighbourConfig, obj: Layout, k: int) -> bool:
    """Put the one-box layout's box within ``start_radius`` of slot ``k`` (in place); False
    (and unmoved) if the draw lies beyond ``reach_x`` or too near the bin."""
    xy = in_disc(rng, scene.staging_slots[k], cfg.start_radius)
    if xy[0] > cfg.reach_x or not clear_of_bin(scene, xy, float(half_diagonal(obj.size[0])), cfg.gap):
        return False
    obj.pos[0, :2] = xy
    obj.region[0] = f"slot{k}"
    return True


def bimanual_start(
    rng: np.random.Generator,
    scene: SceneConfig,
    cfg: NeighbourConfig,
    sample: Callable[[], tuple[Layout, np.ndarray]],
    goal: Callable[[int, np.ndarray, float], np.ndarray | None] | None = None,
    what: str = "bimanual skill",
) -> tuple[Layout, np.ndarray, NeighbourPlan]:
    """A bimanual skill's start: the spec's one-box ``sample()`` (layout, omega) moved into a
    slot, and the neighbour in another one (or absent). ``goal(slot, start_xy, radius)``
    gives a new omega near the slot, or None to redraw (bi_push); in the ``cross`` share it
    starts at the far slot, its goal at the near one, with no neighbour; in the ``off_slot``
    share (of the rest) the object stays where ``sample()`` put it and the neighbour waits in a
    one-arm region. The slot and the mode are drawn once per episode (so each slot and mode
    keeps its share), the rest until it fits; with ``off_slot`` 0 no draw is added, so the
    stages trained before it draw the same starts."""
    mode = draw_mode(rng, cfg)
    k = start_slot(rng, cfg, len(scene.staging_slots))
    to = k  # the goal's slot
    crossing = goal is not None and cfg.cross > 0 and rng.random() < cfg.cross
    if crossing:
        mode, k, to = ABSENT, len(scene.staging_slots) - 1, 0
    off = not crossing and cfg.off_slot > 0 and rng.random() < cfg.off_slot
    if off:
        mode = WAITING

    def draw():
        lay, omega = sample()
        if not off and not move_to_slot(rng, scene, cfg, lay, k):
            return None
        if off and lay.pos[0, 0] > cfg.reach_x:
            return None
        xy, r = lay.pos[0, :2].copy(), float(half_diagonal(lay.size[0]))
        target = None
        if goal is not None:
            omega = goal(to, xy, r)
            if omega is None:
                return None
            target = omega[:2]
        nb = draw_neighbour(rng, scene, cfg, mode, other_slots(scene, k), (xy, r), target, waiting_sides=2)
        return None if nb is None else (with_neighbour(lay, nb), omega, nb.plan)

    return first_fit(draw, what)


def start_slot(rng: np.random.Generator, cfg: NeighbourConfig, n_slots: int) -> int:
    """The staging slot a bimanual skill's object starts in: the last one in the ``far_slot``
    share, else any other alike; with ``far_slot`` None any slot alike (one draw, as before)."""
    if cfg.far_slot is None:
        return int(rng.integers(n_slots))
    if n_slots == 1 or rng.random() < cfg.far_slot:
        return n_slots - 1
    return int(rng.integers(n_slots - 1))


def slot_goal(
    rng: np.random.Generator,
    scene: SceneConfig,
    cfg: NeighbourConfig,
    slot: int,
    start_xy: np.ndarray,
    radius: float,
    min_distance: float,
) -> np.ndarray | None:
    """A goal (x, y) within ``goal_radius`` of a slot's centre, at least ``min_distance`` from
    the start, in reach and clear of the bin for a box of circumscribed ``radius``; or None."""
    g = in_disc(rng, scene.staging_slots[slot], cfg.goal_radius)
    ok = g[0] <= cfg.reach_x and np.linalg.norm(g - start_xy) >= min_distance
    return g if ok and clear_of_bin(scene, g, radius, cfg.gap) else None


def neighbour_beside(
    rng: np.random.Generator, scene: SceneConfig, cfg: NeighbourConfig, xy: np.ndarray, radius: float, size
) -> NeighbourBox:
    """A neighbour of given ``size`` for a recorded start (object at ``xy`` [2]): standing in the
    slot farthest from the object in the ``standing`` share, else (or if it does not fit) absent."""
    far = int(np.argmax([np.linalg.norm(np.asarray(s) - xy) for s in scene.staging_slots]))
    if draw_mode(rng, cfg) == STANDING:
        for _ in range(50):
            nb = draw_neighbour(rng, scene, cfg, STANDING, [far], (xy, radius), size=size)
            if nb is not None:
                return nb
    return draw_neighbour(rng, scene, cfg, ABSENT, [far], (xy, radius), size=size)


# ---------------------------------------------------------------------------- observation
def neighbour_feature_dim(pads: int) -> int:
    return 1 + 3 + 3 * pads + 2 + 3


def neighbour_features(view: View, pads: Sequence[int]) -> np.ndarray:
    """The neighbour as the skill sees it, [N, 9 + 3 len(pads)] float (module docstring)."""
    obs = view.obs
    n = obs["box_pos"].shape[0]
    out = np.zeros((n, neighbour_feature_dim(len(pads))))
    if obs["box_pos"].shape[1] <= NEIGHBOUR:
        return out
    nb = obs["box_pos"][:, NEIGHBOUR]
    present = nb[:, 2] > 0.0
    yaw = obs["box_yaw"][:, NEIGHBOUR]
    parts = [
        np.ones((n, 1)),
        nb - obs["box_pos"][:, 0],
        *(nb - obs["ee_pos"][:, p] for p in pads),
        np.sin(4 * yaw)[:, None],
        np.cos(4 * yaw)[:, None],
        obs["box_size"][:, NEIGHBOUR],
    ]
    out[present] = np.concatenate(parts, axis=1)[present]
    return out


def neighbour_extra(cfg: NeighbourConfig, view: View, pads: Sequence[int]) -> list[np.ndarray]:
    """``[neighbour_features(view, pads)]`` with the neighbour on, ``[]`` with it off."""
    return [neighbour_features(view, pads)] if cfg.enabled else []


# ---------------------------------------------------------------------------- reward
def neighbour_terms(cfg: NeighbourConfig, shift: np.ndarray, speed: np.ndarray) -> dict[str, np.ndarray]:
    """The named, scaled penalty terms [N] (negative) for a neighbour's shift (m) and speed (m/s)."""
    return {
        "c_neighbour_shift": -cfg.shift_penalty * np.minimum(shift, cfg.shift_cap),
        "c_neighbour_speed": -cfg.speed_penalty * speed,
    }


# ---------------------------------------------------------------------------- bookkeeping
def set_box_pose(
    env: BimanualEnv,
    ids: np.ndarray,
    k: int,
    pos: np.ndarray,
    quat: np.ndarray,
    linvel: np.ndarray | None = None,
) -> None:
    """Place box ``k`` of envs ``ids`` at centres [n, 3] and orientations [n, 4] (w, x, y, z),
    at rest or moving at ``linvel`` [n, 2] in xy; the derived fields are recomputed."""
    b, ix = env.backend, env.idx
    a, d = ix.box_qpos[k], ix.box_dof[k]
    b.qpos[ids, a : a + 3] = pos
    b.qpos[ids, a + 3 : a + 7] = quat
    b.qvel[ids, d : d + 6] = 0.0
    if linvel is not None:
        b.qvel[ids, d : d + 2] = linvel
    b.forward(ids)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Quaternions [n, 4] (w, x, y, z) of turns about z by ``yaw`` [n]."""
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], -1)


class NeighbourTracker:
    """The neighbour's bookkeeping in a :class:`~tandem.skills.task.SkillTask` (world frame):
    its plan, the scripted motion of a moving one, where it came to rest, penalty and flags."""

    def __init__(self, cfg: NeighbourConfig, num_envs: int, dt: float):
        self.cfg, self.dt = cfg, dt
        n = num_envs
        self.mode = np.zeros(n, dtype=np.int64)
        self.end = np.zeros((n, 2))
        self.speed = np.zeros(n)
        self.ref = np.zeros((n, 2))
        """Where the script has put a moving neighbour, [N, 2]."""
        self.height = np.zeros(n)
        self.quat = np.zeros((n, 4))
        self.free = np.ones(n, dtype=bool)
        self.rest = np.zeros((n, 2))
        self.displaced = np.zeros(n, dtype=bool)
        self.displaced_until_success = np.zeros(n, dtype=bool)
        self._arriving = np.zeros(n, dtype=bool)
        self.direction = np.zeros((n, 2))
        """A moving neighbour's direction of travel (xy unit vector), as the escort last saw it."""

    def begin(self, env: BimanualEnv, ids: np.ndarray, plans: list[NeighbourPlan]) -> None:
        """New episodes in ``ids`` (their neighbours already placed), with their plans."""
        ids = np.asarray(ids, dtype=np.int64)
        a = env.idx.box_qpos[NEIGHBOUR]
        qpos = env.backend.qpos[ids, a : a + 7]
        self.mode[ids] = [p.mode for p in plans]
        self.end[ids] = [p.end for p in plans]
        self.speed[ids] = [p.speed for p in plans]
        self.ref[ids] = qpos[:, :2]
        self.height[ids] = qpos[:, 2]
        self.quat[ids] = qpos[:, 3:]
        self.rest[ids] = qpos[:, :2]
        self.free[ids] = self.mode[ids] != MOVING
        self.displaced[ids] = False
        self.displaced_until_success[ids] = False
        self._arriving[ids] = False

    def drive(self, env: BimanualEnv) -> None:
        """Before a policy step: move each scripted neighbour ``speed`` x dt along its line."""
        ids = np.flatnonzero(~self.free)
        if ids.size == 0:
            return
        to_end = self.end[ids] - self.ref[ids]
        dist = np.linalg.norm(to_end, axis=1)
        step = self.speed[ids] * self.dt
        direction = to_end / np.maximum(dist, 1e-9)[:, None]
        arrive = dist <= step
        self.ref[ids] = np.where(arrive[:, None], self.end[ids], self.ref[ids] + direction * step[:, None])
        vel = np.where(arrive[:, None], 0.0, direction * self.speed[ids][:, None])
        pos = np.concatenate([self.ref[ids], self.height[ids, None]], axis=1)
        set_box_pose(env, ids, NEIGHBOUR, pos, self.quat[ids], vel)
        self._arriving[ids] = arrive

    def escort(self, obs: dict[str, np.ndarray], pos: np.ndarray, arm: int) -> None:
        """Pad targets ``pos`` [N, 2, 3] (world, in place), from the world observation ``obs``:
        arm ``arm``'s pad behind each moving
        neighbour that is still scripted, as a pusher's: at its pre-push point (its far side
        from its slot, ``ESCORT_GAP`` behind half its longer side, at ``ESCORT_HEIGHT``), coming in from
        ``ESCORT_HOVER`` above its top while farther than ``ESCORT_NEAR`` in xy (the push
        skill's contact target). Once it has arrived the pad backs off and rises to that hover,
        as an arm does after its push (a pad left behind it ran on into the box and shoved it
        up to 1.6 cm past its slot)."""
        ids = np.flatnonzero(self.mode == MOVING)
        if ids.size == 0:
            return
        to_end = self.end[ids] - self.ref[ids]
        dist = np.linalg.norm(to_end, axis=1)
        scripted = ~self.free[ids]
        self.direction[ids[scripted]] = to_end[scripted] / np.maximum(dist[scripted], 1e-9)[:, None]
        size = obs["box_size"][ids, NEIGHBOUR]
        gap = np.where(scripted, ESCORT_GAP, ESCORT_BACK_OFF)
        back = self.ref[ids] - self.direction[ids] * (size[:, :2].max(1) / 2 + gap)[:, None]
        pad = obs["ee_pos"][ids, arm]
        blend = np.clip(np.linalg.norm(pad[:, :2] - back, axis=1) / ESCORT_NEAR, 0.0, 1.0)
        blend = np.where(scripted, blend, 1.0)
        z = ESCORT_HEIGHT + blend * (size[:, 2] + ESCORT_HOVER - ESCORT_HEIGHT)
        pos[ids, arm] = np.concatenate([back, z[:, None]], axis=1)

    def after_step(
        self, obs: dict[str, np.ndarray], physics_error: np.ndarray, counting: np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """After a policy step, from the world observation: penalty terms and extras [N] each.
        ``counting`` [N] bool: the step is at or before the episode's first success."""
        arrived = self._arriving & ~self.free
        self.free |= arrived
        self.rest[arrived] = obs["box_pos"][arrived, NEIGHBOUR, :2]
        self._arriving[:] = False
        active = self.free & (self.mode != ABSENT) & ~physics_error
        xy = obs["box_pos"][:, NEIGHBOUR, :2]
        shift = np.where(active, np.linalg.norm(xy - self.rest, axis=1), 0.0)
        speed = np.where(active, np.linalg.norm(obs["box_linvel"][:, NEIGHBOUR, :2], axis=1), 0.0)
        moved = shift > self.cfg.displaced
        self.displaced |= moved
        self.displaced_until_success |= moved & counting
        extras = {
            "neighbour_mode": self.mode.copy(),
            "neighbour_shift": shift,
            "neighbour_displaced": self.displaced.copy(),
            "neighbour_displaced_until_success": self.displaced_until_success.copy(),
        }
        return neighbour_terms(self.cfg, shift, speed), extras
