"""The privileged expert: valid bimanual schedules from a symbolic view of the true state.

Symbolic state of each object: its region (left_only, right_only, shared, elsewhere), whether
it is aligned for a lift (yaw within ``LIFT_YAW`` of 0 modulo pi/2) and whether it is in the
bin. What an object needs next, in order: into the shared region (``push`` by the arm that
reaches it, ``bi_push`` from just outside it), clear of the other box (``bi_push``, when a pad
would have no room beside it), aligned (``bi_rotate``), into the bin (``bi_pick_place``). The
expert re-reads the state at every decision, so a skill that fell short is simply planned
again; after ``RETRIES`` tries of one skill on one object it tries another, and once both
fell short as often they take turns.

Variety, drawn per episode: the order of the objects; whether a free arm pre-aligns an object
in its own region (one-arm ``rotate``) while the other arm pushes; omega sampled from ranges
around the sound values (push targets in the shared region, at its inner end while another
box waits outside it; lift yaws near 0;
bin targets across the bin: the first of two boxes on a side drawn per episode, the second
beside it, a single box anywhere near the middle).

Modes:
- ``parallel``: the paper's expert: single-arm skills on both arms at once where possible.
- ``sequential``: one skill at a time; the other arm waits.
- ``single-arm``: the right arm only, single-arm skills only (it cannot lift, so its
  rollouts never succeed: they are kept when an object got from below stage 2 to as far as
  one arm can take it).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from tandem.config import SceneConfig
from tandem.envs.layout import Layout
from tandem.skills import registry
from tandem.skills.bimanual import box_extent_along
from tandem.skills.task import LEFT, RIGHT
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.metrics import in_bin

WAIT = registry.wait_id()
PUSH, ROTATE, BI_PUSH, BI_ROTATE, BI_PICK = (
    registry.skill_id(n) for n in ("push", "rotate", "bi_push", "bi_rotate", "bi_pick_place")
)


REST_RADIUS = 0.2
"""Pads farther than this from their rest pose (m) return to it before a one-arm skill."""
PAD_ROOM = 0.08
"""A box needs this much free room beside each grasp face (m) for a pad (0.02 m) to squeeze it."""
PAD_CORRIDOR = 0.05
"""Half-width (m, along x) of the lane in which a pad comes in at the middle of a grasp face."""
RETRIES = 2
"""After this many tries of one skill on one object, the expert tries another skill."""
MAX_REST_S = 1.5
"""The expert waits at most this long (s) for an arm to get back to rest before its next skill."""
NEAR_SHARED = 0.15
"""A box this close outside the shared region (m), and not in a one-arm region, is slid in
by both arms (bi_push). (From inside a one-arm region the far arm cannot reach its face.)"""
SHARED_SLACK = 0.04
"""The expert treats a box this close outside the shared region as in it (m): the bimanual
skills handle it, while a push from the gap between regions is outside what push learned."""


LIFT_YAW = 0.12
"""A box within this of a lifting yaw (rad) goes to ``bi_pick_place`` (trained from start yaws
up to 0.15 rad) without another turn. With the task's 0.1 rad (the stage ``aligned``) the
expert turned boxes again and again: ``bi_rotate`` succeeds within 0.1 rad of a target that
is itself up to ``yaw_jitter`` off 0."""


class Mode(StrEnum):
    PARALLEL = "parallel"
    SEQUENTIAL = "sequential"
    SINGLE_ARM = "single-arm"


@dataclass
class Style:
    """One episode's choices."""

    order: np.ndarray
    """Object priority, [K]."""
    prealign: bool
    """A free arm aligns an object in its own region while the other arm pushes
    (``ExpertConfig.prealign``)."""
    bin_side: float
    """+1 or -1: the side of the bin (sign of y) the first of two boxes goes to."""


@dataclass(frozen=True)
class ExpertConfig:
    mode: Mode = Mode.PARALLEL
    push_margin: float = 0.06
    """Push targets lie this far inside the shared region's edges, m."""
    yaw_jitter: float = 0.05
    """Rotate targets: 0 +- this, rad."""
    bin_jitter: float = 0.02
    """Bin targets: the bin centre +- this in x, m; a side slot up to this far in from the
    outermost place a pad still fits (``SceneConfig.bin_slot_y``)."""
    rest_before_pick: bool = True
    """Both arms return to rest (wait) before a ``bi_pick_place`` when a pad is away from
    rest: started from the off-centre pressing grasp that ``bi_rotate`` leaves, one pick in
    three tipped the box over during the carry."""
    prealign: float = 0.25
    """Share of episodes in which a free arm pre-aligns a box in its own region (one-arm
    ``rotate``) while the other arm pushes: the parallel expert's parallel moves. One pad turns
    a box by pushing it, 0.1-0.25 m outward, where push then often fails: on 200 two-object
    layouts, SR 0.965 / 0.94 / 0.895 / 0.775 with shares 0 / 0.25 / 0.5 / 1 (pre-aligning
    whenever the shared region was busy); 0.955 with 0.25 once only beside a push."""
    bin_middle: float = 0.08
    """A box going into an empty bin of the one-object task: y within +- this, m."""


class Expert:
    """A :class:`~tandem.task.executor.Scheduler` with privileged access to the state."""

    def __init__(self, scene: SceneConfig, cfg: ExpertConfig = ExpertConfig(), seed: int = 0):
        self.scene = scene
        self.cfg = cfg
        self.seed = seed
        self.styles: dict[int, Style] = {}
        self.rngs: dict[int, np.random.Generator] = {}
        self.episode = 0
        self.rest: dict[int, np.ndarray] = {}
        self.tries: dict[int, dict[tuple[int, int], int]] = {}
        """Per env: how often each (object, skill) was started this episode."""
        self.resting: dict[int, np.ndarray] = {}
        """Per env and arm: since when (s) the arm has been waiting to get back to rest."""

    def reset(self, env_ids: np.ndarray, layouts: list[Layout]) -> None:
        for e, lay in zip(env_ids, layouts, strict=True):
            self.episode += 1
            rng = np.random.default_rng([self.seed, 13, self.episode])
            k = len(lay.yaw)
            self.rngs[int(e)] = rng
            self.resting.pop(int(e), None)
            self.tries[int(e)] = {}
            self.styles[int(e)] = Style(
                order=rng.permutation(k),
                prealign=bool(rng.random() < self.cfg.prealign),
                bin_side=float(rng.choice([-1.0, 1.0])),
            )

    # ------------------------------------------------------------------ symbolic state
    def _symbols(self, obs: dict, j: int):
        pos = obs["box_pos"][j]
        region = []
        sh = self.scene.shared
        m = SHARED_SLACK
        for p in pos[:, :2]:
            gap = np.hypot(max(sh.x[0] - p[0], 0.0, p[0] - sh.x[1]), max(sh.y[0] - p[1], 0.0, p[1] - sh.y[1]))
            one_arm = self.scene.left_only.contains(p) or self.scene.right_only.contains(p)
            if gap <= m:
                region.append("shared")
            elif gap <= NEAR_SHARED and not one_arm:
                region.append("near")
            elif self.scene.left_only.contains(p) or (p[1] > 0 and _near(p, self.scene, LEFT)):
                region.append("left")
            elif self.scene.right_only.contains(p) or (p[1] <= 0 and _near(p, self.scene, RIGHT)):
                region.append("right")
            else:
                region.append("left" if p[1] > 0 else "right")
        aligned = np.abs(obs["box_yaw"][j]) < LIFT_YAW
        inside = in_bin(obs["box_pos"][j], obs["box_size"][j], self.scene)
        # A box knocked onto an edge (rolled or pitched) is beyond every skill: leave it.
        tilted = np.abs(obs["box_quat"][j][:, 1:3]).max(1) > np.sin(0.35 / 2)
        return region, aligned, inside | tilted

    # ------------------------------------------------------------------ decisions
    def decide(self, req: DecisionRequest) -> Decision:
        n = req.env_ids.size
        skill = np.full((n, 2), WAIT)
        obj = np.zeros((n, 2), dtype=np.int64)
        omega = np.zeros((n, 2, registry.omega_dim()))
        for j, e in enumerate(req.env_ids):
            self._decide_one(int(e), j, req, skill[j], obj[j], omega[j])
            # The rest timer runs only while an arm waits: a skill started restarts it.
            self.resting[int(e)][(skill[j] != WAIT) & req.free[j]] = np.inf
        return Decision(skill=skill, obj=obj, omega=omega)

    def _decide_one(self, e, j, req, skill, obj, omega) -> None:
        style, rng = self.styles[e], self.rngs[e]
        if req.time[j] == 0.0:
            self.rest[e] = req.obs["ee_pos"][j].copy()
        # An arm left far from its rest pose by a bimanual skill first waits (and so returns to
        # rest) before a one-arm skill: those were trained starting from rest.
        far = np.linalg.norm(req.obs["ee_pos"][j] - self.rest[e], axis=1) > REST_RADIUS
        # ... but not for ever: a pad held off its rest pose (against a box, say) goes on.
        resting = self.resting.setdefault(e, np.full(2, np.inf))
        waiting = req.free[j] | (req.running[j] == WAIT)
        resting[:] = np.where(far & waiting, np.minimum(resting, req.time[j]), np.inf)
        far &= req.time[j] - resting < MAX_REST_S
        region, aligned, inside = self._symbols(req.obs, j)
        free = req.free[j]
        cfg = self.cfg
        mode = cfg.mode
        busy = ~free
        claimed = {int(req.running_obj[j, a]) for a in (LEFT, RIGHT) if busy[a]}
        pushing = any(busy[a] and req.running[j, a] == PUSH for a in (LEFT, RIGHT))
        todo = [k for k in style.order if not inside[k]]
        if mode is Mode.SINGLE_ARM:
            # The right arm alone: a box out of its reach (in the left arm's region, or just
            # outside the shared region on the left) neither gets a step nor holds the region.
            pos = req.obs["box_pos"][j][:, :2]
            reach = [region[k] != "left" and (region[k] != "near" or _near(pos[k], self.scene, RIGHT)) for k in todo]
            todo = [k for k, r in zip(todo, reach, strict=True) if r]
        if not todo:
            return
        tries = self.tries.setdefault(e, {})
        # The shared region holds one box: it is busy while a box is in it or on its way.
        # A box just outside it (``near``, where bimanual skills sometimes leave one) holds it
        # too: a box pushed in beside it collided with it.
        in_shared = any(region[k] == "shared" for k in todo)
        shared_busy = pushing or in_shared or any(region[k] == "near" for k in todo)
        todo = [k for k in todo if k not in claimed]
        # The next step each object needs: (skill, arm or None for both).
        needs = {}
        for k in todo:
            if region[k] == "near":
                # Just outside the shared region (where a one-arm push has not been trained to
                # start): both arms slide it in.
                needs[k] = (BI_PUSH, None) if not (pushing or in_shared) else None
                in_shared = True
            elif region[k] != "shared":
                arm = LEFT if region[k] == "left" else RIGHT
                if not shared_busy:
                    needs[k] = (PUSH, arm)
                    shared_busy = True  # the next box waits or pre-aligns: one box at a time
                elif (
                    not aligned[k]
                    and style.prealign
                    and mode is not Mode.SEQUENTIAL
                    and tries.get((k, ROTATE), 0) < RETRIES
                ):
                    needs[k] = (ROTATE, arm)
                else:
                    needs[k] = None  # waits for the shared region to clear
            elif self._crowded(req.obs, j, k, inside) and tries.get((k, BI_PUSH), 0) < RETRIES:
                # A pad would squeeze in beside the other box: first slide this one clear of it.
                needs[k] = (BI_PUSH, None)
            elif not aligned[k]:
                # Both arms align a box in the shared region: a one-arm rotate there moved boxes
                # out of it in trials. One-arm rotates pre-align boxes in an arm's own region.
                needs[k] = (BI_ROTATE, None)
            else:
                needs[k] = (BI_PICK, None)
        # Pre-aligning is parallel work: only while the other arm pushes (or is about to). With
        # no push, the arms' next step is a bimanual one on the other box.
        if not (pushing or any(v is not None and v[0] == PUSH for v in needs.values())):
            needs = {k: None if v is not None and v[0] == ROTATE else v for k, v in needs.items()}
        # A skill that fell short RETRIES times on an object gets another way: the box may sit
        # where that skill was not trained to start, or the other box may be in an arm's way.
        # Once both fell short as often, they take turns.
        pos_y = req.obs["box_pos"][j][:, 1]
        for k, need in needs.items():
            if need is None or tries.get((k, need[0]), 0) < RETRIES:
                continue
            if need[0] == BI_PUSH:
                alt = (PUSH, LEFT if pos_y[k] > 0 else RIGHT)
            elif need[0] == BI_ROTATE:
                alt = (ROTATE, RIGHT)
            elif need[0] == PUSH and region[k] == "near":
                alt = (BI_PUSH, None)
            else:
                continue
            if tries.get((k, alt[0]), 0) < tries[(k, need[0])]:
                needs[k] = alt
        if mode is Mode.SINGLE_ARM:
            # One arm does the bimanual steps it can do alone; lifting it cannot.
            one_arm = {BI_PUSH: PUSH, BI_ROTATE: ROTATE}
            for k in needs:
                if needs[k] is not None and needs[k][0] in one_arm:
                    needs[k] = (one_arm[needs[k][0]], RIGHT)
            needs = {k: (s, RIGHT) for k, v in needs.items() if v is not None for s in [v[0]] if s in (PUSH, ROTATE)}
        if mode is Mode.SEQUENTIAL and busy.any():
            return  # one skill at a time: the free arm waits
        assigned = [False, False]
        for k in todo:
            need = needs.get(k)
            if need is None:
                continue
            s, arm = need
            if arm is None:
                if s == BI_PICK and cfg.rest_before_pick and far.any() and free.all() and not any(assigned):
                    return  # both wait: back to rest, where bi_pick_place starts most surely
                if free.all() and not any(assigned):
                    skill[:] = s
                    obj[:] = k
                    omega[:] = self._omega(s, k, req, j, rng)
                    tries[(k, s)] = tries.get((k, s), 0) + 1
                    return
                continue
            if free[arm] and not assigned[arm]:
                if far[arm]:
                    assigned[arm] = True  # wait: back to rest first
                    continue
                skill[arm], obj[arm] = s, k
                omega[arm] = self._omega(s, k, req, j, rng)
                tries[(k, s)] = tries.get((k, s), 0) + 1
                assigned[arm] = True
                if mode is Mode.SEQUENTIAL:
                    return

    def _crowded(self, obs: dict, j: int, k: int, inside: np.ndarray) -> bool:
        """Box k has another box (not in the bin) beside one of its grasp faces (across y),
        closer than a pad needs, in the way of a pad that comes in at the middle of the face."""
        pos, size, yaw = obs["box_pos"][j], obs["box_size"][j], obs["box_yaw"][j]
        ex = box_extent_along(size, yaw, 0.0)
        ey = box_extent_along(size, yaw, np.pi / 2)
        for o in range(len(pos)):
            if o == k or inside[o]:
                continue
            overlap_x = abs(pos[o, 0] - pos[k, 0]) < ex[o] + PAD_CORRIDOR
            gap_y = abs(pos[o, 1] - pos[k, 1]) - ey[o] - ey[k]
            if overlap_x and gap_y < PAD_ROOM:
                return True
        return False

    def _clear_x(self, obs: dict, j: int, k: int) -> tuple[float, float]:
        """The x range of push goals for box k: the inner end of the shared region while
        another box waits outside it (the one-arm regions lie at its outer end)."""
        sh, m = self.scene.shared, self.cfg.push_margin
        pos = obs["box_pos"][j]
        others = [o for o in range(len(pos)) if o != k and not self.scene.shared.contains(pos[o, :2])]
        if any(pos[o, 0] > sh.x[0] + 0.5 * (sh.x[1] - sh.x[0]) for o in others):
            return sh.x[0] + 0.02, sh.x[0] + m
        return sh.x[0] + m, sh.x[1] - m

    def _omega(self, s: int, k: int, req: DecisionRequest, j: int, rng) -> np.ndarray:
        cfg, sc = self.cfg, self.scene
        om = np.zeros(registry.omega_dim())
        if s in (PUSH, BI_PUSH):
            m = cfg.push_margin
            om[0] = rng.uniform(*self._clear_x(req.obs, j, k))
            om[1] = rng.uniform(sc.shared.y[0] + m, sc.shared.y[1] - m)
        elif s in (ROTATE, BI_ROTATE):
            om[0] = rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter)
        elif s == BI_PICK:
            size = req.obs["box_size"][j, k]
            yaw = rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter)
            y_max = float(sc.bin_slot_y(box_extent_along(size[None], np.array([yaw]), np.pi / 2)[0]))
            pos, sizes = req.obs["box_pos"][j], req.obs["box_size"][j]
            inside = in_bin(pos, sizes, sc)
            others = [o for o in range(len(pos)) if o != k and inside[o]]
            if others:
                # Beside the box already in the bin, on the other side.
                side = -np.sign(pos[others[0], 1]) or 1.0
                om[1] = side * (y_max - rng.uniform(0, cfg.bin_jitter))
            elif len(pos) > 1:
                om[1] = self.styles[req.env_ids[j].item()].bin_side * (y_max - rng.uniform(0, cfg.bin_jitter))
            else:
                om[1] = rng.uniform(-cfg.bin_middle, cfg.bin_middle)
            om[0] = sc.bin_center[0] + rng.uniform(-cfg.bin_jitter, cfg.bin_jitter)
            om[2] = sc.bin_wall_thickness + size[2] / 2
            om[3] = yaw
        return om


def _near(p: np.ndarray, scene: SceneConfig, arm: int) -> bool:
    base = np.array([scene.arm_base_x, scene.arm_base_y if arm == LEFT else -scene.arm_base_y])
    return bool(np.linalg.norm(p - base) < scene.reach_radius)
