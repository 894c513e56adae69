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

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from tandem.config import ConfigError, SceneConfig
from tandem.envs.box_pose import box_extent_along
from tandem.envs.layout import Layout
from tandem.skills import approach as approach_skill
from tandem.skills import registry
from tandem.skills.neighbour import has_neighbour, in_disc
from tandem.skills.task import LEFT, RIGHT, is_tilted
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.metrics import SLOT_REACH, in_bin, out_of_reach
from tandem.util import EXPERT_STREAM, random_stream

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


REST_RULES = (True, "any", "other_box", "after_push", False, "never")
PICK_REST_RULES = (True, False, "not_after_bi_push")
"""The accepted ``ExpertConfig.rest_before_bimanual`` values."""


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
    rest_before_pick: bool | str = True
    """Both arms return to rest (wait) before a ``bi_pick_place`` when a pad is away from
    rest: started from the off-centre pressing grasp that ``bi_rotate`` leaves, one pick in
    three tipped the box over during the carry. ``"not_after_bi_push"``: not when both pads
    last slid this box (``bi_push``), whose grasp ends centred on its faces."""
    prealign: float = 0.25
    """Share of episodes in which a free arm pre-aligns a box in its own region (one-arm
    ``rotate``) while the other arm pushes: the parallel expert's parallel moves. One pad turns
    a box by pushing it, 0.1-0.25 m outward, where push then often fails: on 200 two-object
    layouts, SR 0.965 / 0.94 / 0.895 / 0.775 with shares 0 / 0.25 / 0.5 / 1 (pre-aligning
    whenever the shared region was busy); 0.955 with 0.25 once only beside a push."""
    bin_side: float = 0.0
    """The side of the bin (sign of y) the first of two boxes goes to: +1 or -1, or 0: drawn per
    episode. The slot library's manifest sets +1: its skills fail more often after a first box
    set down on the -y side (the right arm's; the second box's push and bi_push time out). On
    200 validation layouts, first box at +y against -y: parallel expert SR 0.95 / 0.875,
    ED 11.18 / 11.83 s (``sides``), 0.975 / 0.87, 10.61 / 11.63 s (``mixed``); sequential
    expert 0.885 / 0.835 and 0.95 / 0.86. The episode's draw is made either way, so the other
    draws of its stream are unchanged."""
    bin_middle: float = 0.08
    """A box going into an empty bin of the one-object task: y within +- this, m."""
    two_slots: bool = False
    """Staging-slot bookkeeping (``SceneConfig.staging_slots``), for skills trained with a
    neighbour (:mod:`tandem.skills.neighbour`): every push and bi_push goes to a slot's centre
    (within ``slot_radius``; the near one unless said otherwise), and in parallel mode, while
    one arm pushes a box into the near slot, the other pushes a second box into the far one at
    the same time. Boxes within ``SLOT_CAPTURE`` of a slot count as at it (``at_slots``); the
    near one is worked on first (``waits_behind``), the far one then slid into the near slot
    (``slide_from_far``). False (the default): push goals anywhere in the shared region, which
    holds one box; the second waits. The shipped skills were trained that way, without a
    neighbour: with them and far-slot pushes (code of b1334b3), on 50 validation ``sides``
    layouts (seed 0), half the far-slot pushes timed out and SR fell to 0.42 from 0.90
    (sequential, ED 12.65 s)."""
    rest_before_bimanual: bool | str = True
    """With staging slots: both arms back at rest before a bimanual skill when a pad that last
    ran a skill of ``REST_AFTER`` is away from it (True or ``"any"``; ``"other_box"``: only when
    that pad last worked on another box; ``"after_push"``: a bi_rotate starts right after
    pushes (rests only after ``bi_pick_place``, pads over the bin), other bimanual skills rest
    after ``bi_rotate`` too; False or ``"never"``: never, for skills trained to
    start right after a push, :func:`rest_rule`) (after two pushes at once both pads stand
    behind their boxes, a start the bimanual skills were not trained from, except the approach
    library's bi_rotate, whose stages 5-7 were: its manifest sets ``"after_push"``). After bi_rotate or
    bi_push the pads stand at the box's faces, where the bimanual skills' warm starts begin:
    the next one starts at once (unless ``rest_before_pick``). Resting after every bimanual skill too cost
    a 0.5 s wait each time: 2.7 s of the parallel expert's 12.0 s on 100 validation layouts."""
    slide_from_far: bool = True
    """With staging slots: a box at the far slot is slid to the near one (``bi_push``) before it
    is turned or lifted; False: it is worked on where it stands."""
    pick_at_far: bool = False
    """With ``slide_from_far``: an aligned box that a push brought to the far slot (the parallel
    expert's second box) is lifted where it stands once nothing is ahead of it; a box that needs
    turning, or stood there from the start, is still slid first. After a push both pads rest
    before the slide and again before the lift; the lift from the far slot is 0.9 s slower
    (session 27) but skips the slide (1.45 s) and a rest (0.5 s)."""
    slot_radius: float = 0.03
    """Slot goals lie within this of the slot's centre, m (``NeighbourConfig.goal_radius``)."""
    approach: bool = True
    """With staging slots, parallel mode, and a library whose vocabulary has ``approach``: an
    arm with nothing to do beside the other arm's push of the last box still to do stands
    ready beside it (``approach``, :func:`approach_beside_push`), and a bi_rotate then starts
    as soon as the push ends, from the poses the push and the approach left (that library's
    bi_rotate was trained from such starts), instead of both arms going back to rest first.
    Not before ``bi_pick_place``: started right after an approach it dropped the box in 9 of
    the 10 failures of 50 one-object validation layouts (s20 prototype), so
    ``rest_before_pick`` still rests. Sequential mode never approaches."""

    def __post_init__(self) -> None:
        if self.bin_side not in (-1.0, 0.0, 1.0):
            raise ConfigError(f"bin_side {self.bin_side!r}: accepted -1, 0 (drawn per episode), 1")
        if self.rest_before_pick not in PICK_REST_RULES:
            raise ConfigError(
                f"rest_before_pick {self.rest_before_pick!r}: accepted {', '.join(map(repr, PICK_REST_RULES))}"
            )
        if self.rest_before_bimanual not in REST_RULES:
            raise ConfigError(
                f"rest_before_bimanual {self.rest_before_bimanual!r}: accepted {', '.join(map(repr, REST_RULES))}"
            )


def slot_skills(library) -> bool:
    """Whether a skill library's push was trained with a neighbour (goals at the staging slots,
    :mod:`tandem.skills.neighbour`): then the expert plans with the slots (``two_slots``)."""
    push = library.skills.get("push") if library is not None else None
    return push is not None and has_neighbour(push.spec)


def expert_config(mode: Mode, library=None) -> ExpertConfig:
    """The expert's config for ``mode`` and the skill library it runs (None: the shipped kind):
    with the library manifest's ``expert`` fields for ``mode``, if any (a library whose
    bimanual skills were trained to start right after a push needs no rest before them)."""
    fields = dict(getattr(library, "manifest", {}).get("expert", {}).get(str(mode), {}))
    known = {f.name for f in dataclasses.fields(ExpertConfig)} - {"mode", "two_slots"}
    if set(fields) - known:
        raise ConfigError(f"library.json expert.{mode}: fields {sorted(set(fields) - known)}: accepted {sorted(known)}")
    return ExpertConfig(mode=mode, two_slots=slot_skills(library), **fields)


class Expert:
    """A :class:`~tandem.task.contracts.Scheduler` with privileged access to the state."""

    def __init__(self, scene: SceneConfig, cfg: ExpertConfig = ExpertConfig(), seed: int = 0, first_episode: int = 0):
        """``first_episode``: how many episodes of this seed's stream came before the first
        :meth:`reset` (an evaluation run in batches passes each batch's first layout index);
        the n-th episode reset draws its style and parameters from (seed, EXPERT_STREAM, n)."""
        self.scene = scene
        self.cfg = cfg
        self.seed = seed
        self.styles: dict[int, Style] = {}
        self.rngs: dict[int, np.random.Generator] = {}
        self.episode = int(first_episode)
        self.rest: dict[int, np.ndarray] = {}
        self.tries: dict[int, dict[tuple[int, int], int]] = {}
        """Per env: how often each (object, skill) was started this episode."""
        self.resting: dict[int, np.ndarray] = {}
        """Per env and arm: since when (s) the arm has been waiting to get back to rest."""
        self.pushed: dict[int, dict[int, int]] = {}
        """Per env: object -> the staging slot of the last push started on it."""
        self.last: dict[int, np.ndarray] = {}
        """Per env and arm: the last skill other than ``wait`` started on it (-1: none yet)."""
        self.last_obj: dict[int, np.ndarray] = {}
        """Per env and arm: the object of that skill (-1: none yet)."""

    def reset(self, env_ids: np.ndarray, layouts: list[Layout]) -> None:
        for e, lay in zip(env_ids, layouts, strict=True):
            self.episode += 1
            rng = random_stream(self.seed, EXPERT_STREAM, self.episode)
            k = len(lay.yaw)
            self.rngs[int(e)] = rng
            self.resting.pop(int(e), None)
            self.tries[int(e)] = {}
            self.pushed[int(e)] = {}
            self.last[int(e)] = np.full(2, -1)
            self.last_obj[int(e)] = np.full(2, -1)
            order = rng.permutation(k)
            prealign = bool(rng.random() < self.cfg.prealign)
            drawn = float(rng.choice([-1.0, 1.0]))  # drawn either way: the stream's later draws stay
            self.styles[int(e)] = Style(order=order, prealign=prealign, bin_side=float(self.cfg.bin_side or drawn))

    # ------------------------------------------------------------------ decisions
    def decide(self, req: DecisionRequest) -> Decision:
        """The expert's choice for the free arms of ``req``, which it then runs
        (:meth:`label`, then :meth:`follow` with that choice)."""
        dec = self.label(req)
        self.follow(req, dec)
        return dec

    def label(self, req: DecisionRequest) -> Decision:
        """What the expert would start on the free arms of ``req``, without counting it as
        started: its per-episode bookkeeping (tries, slots pushed to, last skills, rest timers)
        moves on only by :meth:`follow`. DAgger (:mod:`tandem.scheduler.dagger`) asks for
        labels while another scheduler's choice runs, and has the expert follow that one."""
        n = req.env_ids.size
        skill = np.full((n, 2), WAIT)
        obj = np.zeros((n, 2), dtype=np.int64)
        omega = np.zeros((n, 2, registry.omega_dim()))
        for j, e in enumerate(req.env_ids):
            self._decide_one(int(e), j, req, skill[j], obj[j], omega[j])
        return Decision(skill=skill, obj=obj, omega=omega)

    def follow(self, req: DecisionRequest, started: Decision) -> None:
        """Book what started on the free arms of ``req`` (after the executor's rules; entries of
        busy arms are ignored), whoever chose it: the last skill and object of each arm, the
        tries of each (object, skill), the staging slot of each push (the one nearest its goal),
        and the rest timers, which run only while an arm waits (a skill started restarts them)."""
        bimanual = registry.bimanual_mask()
        approach_id = registry.active_id(approach_skill.NAME)
        for j, e in enumerate(req.env_ids):
            e = int(e)
            free, skill, obj = req.free[j], np.asarray(started.skill[j]), np.asarray(started.obj[j])
            if free.all() and skill[0] == skill[1] and obj[0] == obj[1] and bimanual[skill[0]]:
                starts = [(int(skill[0]), int(obj[0]), slice(None), started.omega[j][0])]
            else:
                starts = [
                    (int(skill[a]), int(obj[a]), a, started.omega[j][a])
                    for a in (LEFT, RIGHT)
                    if free[a] and skill[a] != WAIT
                ]
            tries = self.tries.setdefault(e, {})
            for s, k, arms, om in starts:
                self.last[e][arms] = s
                self.last_obj[e][arms] = k
                if s == approach_id:
                    continue  # no try counted
                if s == PUSH:
                    self.pushed.setdefault(e, {})[k] = self._slot_of(om)
                    single_arm = self.cfg.mode is Mode.SINGLE_ARM and not self.cfg.two_slots
                    if single_arm and self._region(req, j, k) in ("shared", "near"):
                        # The single-arm expert's stand-in for a bimanual slide (single_arm_steps)
                        # counts as a try of that slide too, so that next_steps' cap on sliding
                        # a crowded box clear fires (it counted bi_push tries, which never grew;
                        # with the staging slots no box counts as crowded).
                        tries[(k, BI_PUSH)] = tries.get((k, BI_PUSH), 0) + 1
                tries[(k, s)] = tries.get((k, s), 0) + 1
            if e in self.resting:
                self.resting[e][(skill != WAIT) & free] = np.inf

    def _region(self, req: DecisionRequest, j: int, k: int) -> str:
        """The region symbol of box ``k`` in row ``j`` of ``req`` (without slots), as a decision reads it."""
        obs = req.obs
        region, _, _ = box_symbols(
            obs["box_pos"][j], obs["box_yaw"][j], obs["box_size"][j], obs["box_quat"][j], self.scene
        )
        return region[k]

    def _slot_of(self, omega: np.ndarray) -> int:
        """The staging slot a push goal ``omega`` goes to: the nearest one (0 without slots)."""
        if not self.cfg.two_slots:
            return 0
        slots = np.asarray(self.scene.staging_slots)
        return int(np.argmin(np.linalg.norm(slots - np.asarray(omega[:2]), axis=1)))

    def _decide_one(self, e, j, req, skill, obj, omega) -> None:
        """Env ``e`` (row ``j`` of ``req``): fill its skill [2], obj [2] and omega [2, O]
        rows in place, by the steps below in order; arms given nothing wait."""
        cfg, style, obs = self.cfg, self.styles[e], req.obs
        if req.time[j] == 0.0:
            self.rest[e] = obs["ee_pos"][j].copy()
        waiting = req.free[j] | (req.running[j] == WAIT)
        since = self.resting.get(e, np.full(2, np.inf))
        far, self.resting[e] = arms_to_rest(obs["ee_pos"][j], self.rest[e], waiting, since, req.time[j])
        region, aligned, done = box_symbols(
            obs["box_pos"][j], obs["box_yaw"][j], obs["box_size"][j], obs["box_quat"][j], self.scene
        )
        two_slots = cfg.two_slots
        if two_slots:
            region = at_slots(region, obs["box_pos"][j], self.scene)
        claimed, pushing = running_work(req.free[j], req.running[j], req.running_obj[j])
        todo = open_objects(style.order, done, region, obs["box_pos"][j], self.scene, cfg.mode is Mode.SINGLE_ARM)
        # With the slots the shared region's state is the near slot's: a box in the far one
        # holds neither a push nor a slide into the near one.
        pos_x = obs["box_pos"][j][:, 0]
        at_far = {k for k in todo if two_slots and pos_x[k] > self.scene.shared.x[1]}  # the far slot's side
        behind = frozenset(waits_behind(todo, region, obs["box_pos"][j]) if two_slots else ())
        # A box waiting behind another does not hold the shared region: the box ahead of it
        # does (it is "shared" or "near"). Counted, it kept a "near" box ahead from being slid
        # in while it waited for that box: both waited until the time ran out (2 of the parallel
        # expert's 59 failures on 1,000 validation `mixed` layouts, seeds 42-51).
        near_slot = [k for k in todo if k not in at_far and k not in behind]
        in_shared, shared_busy = shared_region_state([region[k] for k in near_slot], pushing)
        pushed = self.pushed.setdefault(e, {})
        far_slot = (
            two_slots
            and cfg.mode is Mode.PARALLEL
            and far_slot_free(
                todo, region, obs["box_pos"][j], claimed, req.running[j], req.running_obj[j], pushed, self.scene
            )
        )
        # A box at the far slot slides to the near one before anything else is done to it: the
        # far slot lies at the arms' reach, where bi_rotate pushed boxes beyond it and
        # bi_pick_place is 0.9 s slower. With pick_at_far, an aligned box a push brought there
        # is lifted where it stands (the slide and a rest cost more than that).
        lift_far = frozenset(k for k in at_far if cfg.pick_at_far and aligned[k] and pushed.get(k) == 1)
        in_far = frozenset(k for k in at_far if cfg.slide_from_far and region[k] == "shared" and k not in lift_far)
        todo = [k for k in todo if k not in claimed]
        if two_slots:
            # Nearest the bin first: into the near slot goes the box with the smaller x, so that
            # two boxes pushed at once move apart along x instead of crossing.
            todo = sorted(todo, key=lambda k: pos_x[k])
        # With the slots, a box beside another is one the skills were trained beside (in the
        # other slot): no sliding clear, which sent bi_push to the slot the box stood in.
        crowded = set() if two_slots else {k for k in todo if region[k] == "shared" and self._crowded(obs, j, k, done)}
        tries = self.tries.setdefault(e, {})
        prealign = style.prealign and cfg.mode is not Mode.SEQUENTIAL
        needs = next_steps(
            todo, region, aligned, crowded, tries, pushing, in_shared, shared_busy, prealign, far_slot, behind, in_far
        )
        needs = retried_steps(needs, pushing, tries, region, obs["box_pos"][j][:, 1])
        if cfg.mode is Mode.SINGLE_ARM:
            needs = single_arm_steps(needs)
        approach_id = registry.active_id(approach_skill.NAME)
        approach = two_slots and cfg.approach and cfg.mode is Mode.PARALLEL and approach_id >= 0
        # An arm that stood ready beside the other's push: the bimanual step starts from the
        # poses the push and the approach left (the skills were trained from such starts).
        last = self.last[e]
        ready = approach and bool((last == approach_id).any() and np.isin(last, (approach_id, PUSH)).all())
        starts = assign_arms(
            todo,
            needs,
            req.free[j],
            far,
            cfg.mode is Mode.SEQUENTIAL,
            pick_rest_rule(cfg.rest_before_pick, last, self.last_obj[e]),
            rest_rule(two_slots, cfg.rest_before_bimanual, far, last, self.last_obj[e]),
            (BI_ROTATE,) if ready else (),
        )
        if two_slots:
            starts = one_push_per_slot(starts, req.free[j], req.running[j], req.running_obj[j], pushed)
        if approach:
            starts += approach_beside_push(starts, todo, needs, req.free[j], req.running[j], req.running_obj[j])
        for s, k, arm, slot in starts:
            arms = slice(None) if arm is None else arm
            skill[arms], obj[arms] = s, k
            if s == approach_id:
                continue  # no omega
            if two_slots and s in (PUSH, BI_PUSH):
                omega[arms] = self._slot_omega(slot, self.rngs[e])
            else:
                omega[arms] = self._omega(s, k, req, j, self.rngs[e])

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

    def _slot_omega(self, slot: int, rng) -> np.ndarray:
        """A push or bi_push goal at staging slot ``slot``: within ``slot_radius`` of its centre,
        at the near slot on its far side from the bin (x >= the centre's): a box stopped within
        the skills' 0.05 m of the goal then stands clear of ``SLOT_MIN_X`` more often."""
        om = np.zeros(registry.omega_dim())
        centre = np.asarray(self.scene.staging_slots[slot])
        xy = in_disc(rng, centre, self.cfg.slot_radius)
        if slot == 0:
            xy[0] = centre[0] + abs(xy[0] - centre[0])
        om[:2] = xy
        return om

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


# ------------------------------------------------------------------ the steps of a decision
class Need(NamedTuple):
    """The next step an object needs: a skill id, the arm that runs it (None: both arms) and,
    for a push, the staging slot it goes to (``SceneConfig.staging_slots``)."""

    skill: int
    arm: int | None
    slot: int = 0


class Start(NamedTuple):
    """A skill to start now: skill id, object, the arm that runs it (None: both arms) and, for
    a push, the staging slot it goes to."""

    skill: int
    obj: int
    arm: int | None
    slot: int = 0


ONE_ARM_FOR = {BI_PUSH: PUSH, BI_ROTATE: ROTATE}
"""The one-arm skill that does a bimanual skill's step alone (the single-arm expert's)."""
REST_AFTER = (PUSH, ROTATE, BI_PICK)
"""With staging slots, skills after which the arms go back to rest before a bimanual skill: the
one-arm ones (a pad behind a box) and ``bi_pick_place`` (pads over the bin)."""


def arms_to_rest(
    ee_pos: np.ndarray, rest: np.ndarray, waiting: np.ndarray, since: np.ndarray, time: float
) -> tuple[np.ndarray, np.ndarray]:
    """Which arms must first get back to rest before a one-arm skill ([2] bool), and the new
    wait timers ([2] s: since when each arm waits far from rest; inf where it does not).

    An arm farther than ``REST_RADIUS`` from its rest pose (a bimanual skill left it there)
    waits, and so returns to rest: one-arm skills were trained starting from rest. But not for
    ever: after ``MAX_REST_S`` of waiting (a pad held off rest against a box, say) it goes on.
    ee_pos, rest: [2, 3] m; waiting: [2] bool, the arm is free or runs ``wait``; since: [2] s,
    the timers so far; time: s since the episode began.
    """
    far = np.linalg.norm(ee_pos - rest, axis=1) > REST_RADIUS
    since = np.where(far & waiting, np.minimum(since, time), np.inf)
    return far & (time - since < MAX_REST_S), since


def box_region(p: np.ndarray, scene: SceneConfig) -> str:
    """The region of a box at p [2] (x, y; m) as the expert sees it.

    "shared": within ``SHARED_SLACK`` of the shared region; "near": within ``NEAR_SHARED`` of
    it and in neither one-arm region (both arms slide it in); otherwise "left" or "right": the
    arm whose one-arm region holds it, or that reaches it on its side (y > 0 left), or else
    just the side it lies on. (With each one-arm region on its own arm's side, as in the
    default scene, all three come to the side of y.)
    """
    sh = scene.shared
    gap = np.hypot(max(sh.x[0] - p[0], 0.0, p[0] - sh.x[1]), max(sh.y[0] - p[1], 0.0, p[1] - sh.y[1]))
    one_arm = scene.left_only.contains(p) or scene.right_only.contains(p)
    if gap <= SHARED_SLACK:
        return "shared"
    if gap <= NEAR_SHARED and not one_arm:
        return "near"
    if scene.left_only.contains(p) or (p[1] > 0 and _near(p, scene, LEFT)):
        return "left"
    if scene.right_only.contains(p) or (p[1] <= 0 and _near(p, scene, RIGHT)):
        return "right"
    return "left" if p[1] > 0 else "right"


def box_symbols(
    pos: np.ndarray, yaw: np.ndarray, size: np.ndarray, quat: np.ndarray, scene: SceneConfig
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Every box's symbolic state: (region [K] (:func:`box_region`), aligned [K] bool (yaw
    within ``LIFT_YAW`` of 0), done [K] bool (in the bin or off the table,
    :func:`~tandem.task.metrics.out_of_reach`, or knocked onto an edge, which no skill was
    trained for: left alone)).

    pos [K, 3] m, yaw [K] rad, size [K, 3] m (full sides), quat [K, 4] (w, x, y, z).
    """
    region = [box_region(p, scene) for p in pos[:, :2]]
    aligned = np.abs(yaw) < LIFT_YAW
    done = out_of_reach(pos, size, scene) | is_tilted(quat)
    return region, aligned, done


def running_work(free: np.ndarray, running: np.ndarray, running_obj: np.ndarray) -> tuple[set[int], bool]:
    """What the busy arms do: (the objects they work on, which get no other step; whether one
    of them pushes). free [2] bool, running [2] skill ids, running_obj [2] object ids."""
    busy = ~free
    claimed = {int(running_obj[a]) for a in (LEFT, RIGHT) if busy[a]}
    pushing = any(busy[a] and running[a] == PUSH for a in (LEFT, RIGHT))
    return claimed, pushing


def open_objects(
    order: np.ndarray, done: np.ndarray, region: list[str], pos: np.ndarray, scene: SceneConfig, single_arm: bool
) -> list[int]:
    """The objects still to do, in the episode's priority ``order`` [K]: those not ``done`` [K].

    With one arm (the right), only those it reaches: a box in the left arm's region, or just
    outside the shared region beyond the right arm's reach, neither gets a step nor holds the
    shared region. pos [K, 3] m.
    """
    todo = [k for k in order if not done[k]]
    if single_arm:
        todo = [k for k in todo if region[k] != "left" and (region[k] != "near" or _near(pos[k, :2], scene, RIGHT))]
    return todo


def shared_region_state(regions: list[str], pushing: bool) -> tuple[bool, bool]:
    """(a box is in the shared region, the shared region is busy), from the regions of the
    objects still to do and whether an arm pushes.

    The shared region holds one box: it is busy while a box is in it or on its way. A box just
    outside it ("near", where bimanual skills sometimes leave one) holds it too: a box pushed
    in beside it collided with it.
    """
    in_shared = "shared" in regions
    return in_shared, pushing or in_shared or "near" in regions


def next_steps(
    todo: list[int],
    region: list[str],
    aligned: np.ndarray,
    crowded: set[int],
    tries: dict[tuple[int, int], int],
    pushing: bool,
    in_shared: bool,
    shared_busy: bool,
    prealign: bool,
    far_slot: bool = False,
    behind: frozenset[int] = frozenset(),
    in_far: frozenset[int] = frozenset(),
) -> dict[int, Need | None]:
    """The next step each object of ``todo`` (unclaimed, in priority order) needs; None: it waits.

    - "near" the shared region (where a one-arm push has not been trained to start): both arms
      slide it in (``bi_push``), unless a box is in the shared region or pushed there; either
      way the region is now taken.
    - in an arm's region: that arm pushes it in if the shared region is free (then it is busy:
      one box at a time); else, with ``far_slot`` (the far staging slot is free, parallel mode)
      and a push into the shared region running or planned, that arm pushes it to the far slot
      at the same time; else, with ``prealign`` (this episode's style, not sequential), that
      arm turns it if it is not aligned and ``rotate`` fell short on it under ``RETRIES`` times;
      else it waits for the shared region to clear.
    - in the shared region and in ``behind`` (another box stands in it nearer the bin): it waits;
    - in ``in_far`` (at the far staging slot), with nothing ahead of it: both arms slide it to
      the near slot (``bi_push``, slot 0);
    - in the shared region: in ``crowded`` (a pad would squeeze in beside the other box) and
      ``bi_push`` tried under ``RETRIES`` times: both arms slide it clear; else not aligned:
      both arms turn it (a one-arm rotate there moved boxes out of it in trials); else both
      lift it into the bin.

    region [K], aligned [K]; tries: how often each (object, skill) was started this episode.
    """
    needs: dict[int, Need | None] = {}
    near_push = pushing
    for k in todo:
        if region[k] == "near":
            needs[k] = Need(BI_PUSH, None) if not (pushing or in_shared) else None
            in_shared = True
        elif region[k] != "shared":
            arm = LEFT if region[k] == "left" else RIGHT
            if not shared_busy:
                needs[k] = Need(PUSH, arm)
                shared_busy = near_push = True  # the next box waits, pre-aligns or takes the far slot
            elif far_slot and near_push:
                needs[k] = Need(PUSH, arm, slot=1)
                far_slot = False
            elif not aligned[k] and prealign and tries.get((k, ROTATE), 0) < RETRIES:
                needs[k] = Need(ROTATE, arm)
            else:
                needs[k] = None
        elif k in behind:
            needs[k] = None
        elif k in in_far:
            needs[k] = Need(BI_PUSH, None, slot=0)
        elif k in crowded and tries.get((k, BI_PUSH), 0) < RETRIES:
            needs[k] = Need(BI_PUSH, None)
        elif not aligned[k]:
            needs[k] = Need(BI_ROTATE, None)
        else:
            needs[k] = Need(BI_PICK, None)
    return needs


SLOT_CAPTURE = SLOT_REACH
"""With staging slots, a box this close to a slot's centre (m) counts as in the shared region,
where the bimanual skills work: the skills trained with a neighbour start at either slot (the
far one lies outside the region; the near one 0.02 m inside its edge, where a bimanual skill
may leave a box just outside the region's slack). The far box waits for the near one
(:func:`waits_behind`)."""


SLOT_MIN_X = 0.11
"""With staging slots, a box nearer the bin than this x (m) is slid back to the near slot
before a bimanual skill starts on it ("near"): the near slot is as close to the bin as a box
at any yaw may stand, and a box pushed past it stood against the bin wall. The shipped
bi_pick_place, trained from x >= 0.12, dropped 20 of the 93 boxes it started on in the slot
expert's 100 validation layouts, at a median start x of 0.097 m (its successes: 0.146 m)."""


def at_slots(region: list[str], pos: np.ndarray, scene: SceneConfig) -> list[str]:
    """``region`` [K] with boxes within ``SLOT_CAPTURE`` of a staging slot as "shared", or as
    "near" at x < ``SLOT_MIN_X`` (both arms slide them back)."""
    slots = np.asarray(scene.staging_slots)
    d = np.linalg.norm(pos[:, None, :2] - slots[None], axis=2).min(1)
    out = []
    for r, captured, x in zip(region, d < SLOT_CAPTURE, pos[:, 0], strict=True):
        if x < SLOT_MIN_X and (captured or r == "shared"):
            r = "near"
        elif captured:
            r = "shared"
        out.append(r)
    return out


def far_slot_free(
    todo: list[int],
    region: list[str],
    pos: np.ndarray,
    claimed: set[int],
    running: np.ndarray,
    running_obj: np.ndarray,
    pushed: dict[int, int],
    scene: SceneConfig,
) -> bool:
    """The far staging slot is free: no open box stands beyond the shared region's far end
    (where the far slot lies, "near" or at the region's slack), and no running push goes there.
    todo: the open objects (claimed ones included); pos [K, 3] m; running, running_obj [2];
    pushed: object -> the slot of the last push started on it."""
    for k in todo:
        if region[k] in ("near", "shared") and pos[k, 0] > scene.shared.x[1]:
            return False
    for a in (LEFT, RIGHT):
        k = int(running_obj[a])
        if running[a] == PUSH and k in claimed and pushed.get(k, 0) == 1:
            return False
    return True


def waits_behind(todo: list[int], region: list[str], pos: np.ndarray, apart: float = 0.15) -> list[int]:
    """Boxes in the shared region with another open box in it or just outside it ("near")
    nearer the bin (smaller x, by more than ``apart`` m): the staging slots empty in order, the
    near one first, so that no box is carried over another. pos [K, 3] m."""
    inside = [k for k in todo if region[k] == "shared"]
    ahead = [k for k in todo if region[k] in ("shared", "near")]
    return [k for k in inside if any(pos[o, 0] < pos[k, 0] - apart for o in ahead if o != k)]


def alternative(need: Need, region: str, y: float) -> Need | None:
    """Another way to do a step whose skill fell short (None: there is none).

    ``bi_push``: a push by the arm on the box's side (y > 0: left); ``bi_rotate``: a rotate by
    the right arm; a push from "near" the shared region: ``bi_push``. The box may sit where the
    skill was not trained to start, or the other box may be in an arm's way.
    """
    if need.skill == BI_PUSH:
        return Need(PUSH, LEFT if y > 0 else RIGHT)
    if need.skill == BI_ROTATE:
        return Need(ROTATE, RIGHT)
    if need.skill == PUSH and region == "near":
        return Need(BI_PUSH, None)
    return None


def retry_alternatives(
    needs: dict[int, Need | None], tries: dict[tuple[int, int], int], region: list[str], pos_y: np.ndarray
) -> dict[int, Need | None]:
    """A step whose skill fell short ``RETRIES`` times on an object is done the
    :func:`alternative` way while that fell short fewer times: once both fell short as often,
    they take turns. pos_y [K] m."""
    out = dict(needs)
    for k, need in needs.items():
        if need is None or tries.get((k, need.skill), 0) < RETRIES:
            continue
        alt = alternative(need, region[k], pos_y[k])
        if alt is not None and tries.get((k, alt.skill), 0) < tries[(k, need.skill)]:
            out[k] = alt
    return out


def retried_steps(
    needs: dict[int, Need | None],
    pushing: bool,
    tries: dict[tuple[int, int], int],
    region: list[str],
    pos_y: np.ndarray,
) -> dict[int, Need | None]:
    """``needs`` after :func:`retry_alternatives`, then without lone pre-aligns. Pre-aligning
    is parallel work: a one-arm ``rotate`` planned by :func:`next_steps` stays only while the
    other arm pushes (``pushing``) or is about to, a push the retry rule plans included (a
    ``bi_push`` that fell short, done as a push); with no push the arms' next step is a
    bimanual one on another box. A ``rotate`` the retry rule plans in place of ``bi_rotate``
    is no pre-align. (Until session 40 the pre-aligns were dropped before the retry rule ran,
    which lost the one beside such a push.)"""
    retried = retry_alternatives(needs, tries, region, pos_y)
    if pushing or any(v is not None and v.skill == PUSH for v in retried.values()):
        return retried
    # No push now or planned: the pre-aligns (the rotates planned before the retry rule) go.
    return {k: None if needs[k] is not None and needs[k].skill == ROTATE else v for k, v in retried.items()}


def single_arm_steps(needs: dict[int, Need | None]) -> dict[int, Need]:
    """The single-arm expert's steps: the right arm does every step it can do alone (a
    bimanual push or turn as the one-arm skill, ``ONE_ARM_FOR``); lifting it cannot."""
    out = {}
    for k, need in needs.items():
        s = None if need is None else ONE_ARM_FOR.get(need.skill, need.skill)
        if s in (PUSH, ROTATE):
            out[k] = Need(s, RIGHT)
    return out


def assign_arms(
    todo: list[int],
    needs: dict[int, Need | None],
    free: np.ndarray,
    far: np.ndarray,
    sequential: bool,
    rest_before_pick: bool | Callable[[int], bool] = True,
    rest_first=lambda k, skill: False,
    direct: tuple[int, ...] = (),
) -> list[Start]:
    """The skills to start now, in order, from the ``needs`` of ``todo`` (priority order).

    A bimanual step starts when both arms are free and neither was given anything yet, and then
    nothing else does; where ``rest_before_pick(k)``, before a ``bi_pick_place`` on k with an
    arm far from rest both wait instead (back to rest, where it starts most surely); with
    ``rest_first``, before any bimanual step but those of ``direct`` (which start from where
    the arms are). A one-arm step goes
    to its arm if that is free and not given one yet; an arm ``far`` from rest waits instead
    (and is given nothing else). ``sequential``: nothing while an arm is busy, at most one start.
    free, far: [2] bool.
    """
    if sequential and not free.all():
        return []  # one skill at a time: the free arm waits
    rest_pick = rest_before_pick if callable(rest_before_pick) else lambda k: bool(rest_before_pick)
    starts: list[Start] = []
    assigned = [False, False]
    for k in todo:
        need = needs.get(k)
        if need is None:
            continue
        if need.arm is None:
            if not free.all() or any(assigned):
                continue
            if (rest_first(k, need.skill) and need.skill not in direct) or (
                need.skill == BI_PICK and rest_pick(k) and far.any()
            ):
                return starts  # both wait: back to rest first
            return [*starts, Start(need.skill, k, None)]
        if free[need.arm] and not assigned[need.arm]:
            assigned[need.arm] = True
            if far[need.arm]:
                continue  # wait: back to rest first
            starts.append(Start(need.skill, k, need.arm, need.slot))
            if sequential:
                return starts
    return starts


def one_push_per_slot(
    starts: list[Start], free: np.ndarray, running: np.ndarray, running_obj: np.ndarray, pushed: dict[int, int]
) -> list[Start]:
    """``starts`` without a push to a staging slot that a push running or started before it
    (in priority order) already goes to: that arm waits. The slot rules of :func:`next_steps`
    keep first pushes apart, but a push planned the other way (:func:`retry_alternatives`:
    a box whose slide into the near slot fell short twice) goes to the near slot too; on
    1,000 validation ``mixed`` layouts (seeds 42-51) the parallel expert twice pushed two
    boxes at once into one slot, both in failing episodes. free [2] bool, running,
    running_obj [2]: the busy arms' skills and objects; pushed: object -> the slot of the last
    push started on it."""
    taken = {pushed.get(int(running_obj[a]), 0) for a in (LEFT, RIGHT) if not free[a] and running[a] == PUSH}
    out = []
    for start in starts:
        if start.skill == PUSH:
            if start.slot in taken:
                continue
            taken.add(start.slot)
        out.append(start)
    return out


def pick_rest_rule(rule: bool | str, last: np.ndarray, last_obj: np.ndarray):
    """``k -> bool``: whether both arms go back to rest before ``bi_pick_place`` on object k
    (when a pad is away from it), by ``rule`` (``ExpertConfig.rest_before_pick``); last [2]:
    the skills the pads last ran, last_obj [2]: their objects."""
    if rule == "not_after_bi_push":
        return lambda k: not bool(((last == BI_PUSH) & (last_obj == k)).all())
    return lambda k: bool(rule)


def rest_rule(two_slots: bool, rule: bool | str, far: np.ndarray, last: np.ndarray, last_obj: np.ndarray):
    """``(k, skill) -> bool``: whether both arms go back to rest before bimanual ``skill`` on
    object k, by ``rule`` (``ExpertConfig.rest_before_bimanual``; the slot task only). far [2]
    bool: the pads away from rest; last [2]: the skills they last ran; last_obj [2]: their objects.
    A pad counts as away after a skill of ``REST_AFTER`` (``"after_push"``: and after bi_rotate,
    except before a bi_rotate, which rests only after ``bi_pick_place``)."""
    away = far & np.isin(last, REST_AFTER)
    if not two_slots or rule is False or rule == "never":
        return lambda k, skill: False
    if rule in (True, "any"):
        return lambda k, skill: bool(away.any())
    if rule == "other_box":
        return lambda k, skill: bool((away & (last_obj != k)).any())
    if rule == "after_push":
        picked = bool((far & (last == BI_PICK)).any())
        turned = bool((far & np.isin(last, (*REST_AFTER, BI_ROTATE))).any())
        return lambda k, skill: picked if skill == BI_ROTATE else turned
    raise ValueError(f"rest_before_bimanual {rule!r}: accepted True/'any', 'other_box', 'after_push', False/'never'")


def approach_beside_push(
    starts: list[Start],
    todo: list[int],
    needs: dict[int, Need | None],
    free: np.ndarray,
    running: np.ndarray,
    running_obj: np.ndarray,
) -> list[Start]:
    """``approach`` for a free arm given nothing while the other arm pushes (starting now or
    running) the last box still to do (none other in ``todo``): it stands ready beside where
    that box is being pushed. Beside a push with another box still to do, approaching (that
    box, or the pushed one) cut the parallel expert's SR from 0.90 to 0.70 on 100 validation
    ``sides`` layouts and from 0.91 to 0.77 on ``mixed`` (the approach library's bi_rotate
    after stage 3): bi_push then timed out from the poses it left.
    free [2] bool, running [2] skill ids, running_obj [2]."""
    given = {s.arm for s in starts}
    out = []
    for a in (LEFT, RIGHT):
        if not free[a] or a in given:
            continue
        o = 1 - a
        push = next((s for s in starts if s.arm == o and s.skill == PUSH), None)
        pushed = push.obj if push is not None else (int(running_obj[o]) if not free[o] and running[o] == PUSH else None)
        if pushed is None or any(k != pushed for k in todo):
            continue
        out.append(Start(registry.active_id(approach_skill.NAME), pushed, a))
    return out


def _near(p: np.ndarray, scene: SceneConfig, arm: int) -> bool:
    base = np.array([scene.arm_base_x, scene.arm_base_y if arm == LEFT else -scene.arm_base_y])
    return bool(np.linalg.norm(p - base) < scene.reach_radius)
