"""Task metrics as pure functions: success (SR), completion progress (CP), duration (ED).

Stages of one object, in their optimal order (the order the task has to achieve them):

1. ``reachable``: the object's centre is in the shared region (both arms reach it), or, in
   the slot task, at a staging slot (:data:`SLOT_REACH`; the far slot lies beyond the region);
2. ``aligned``: its yaw is within 0.1 rad of a lifting yaw (0 modulo pi/2);
3. ``in_bin``: it is placed in the bin (:func:`placed_in_bin`): inside the bin's walls and set
   down (on its floor, or on the other box), at rest, and released (no paddle touches it).
   This is exactly what the task's success asks of each box, so a finished box counts the
   same for CP and SR: success is every box placed at once (:func:`task_success`).

An object reaches stage k when stages 1..k all hold at once; a placed object has all three
(it was necessarily lifted from the shared region). A stage that already holds at the start
of an episode counts as completed: an object that starts in the shared region and aligned has
2 of its 3 stages done before any skill runs. CP of an episode is the mean over objects of
(highest stage reached during the episode) / 3, so CP is 1 exactly when every object was
placed in the bin at some point. ED is the time of success, or the time limit on failure.

:func:`in_bin` alone (inside the walls and set down, held or not) is the looser, geometric
test that the scheduler's task observation and executor rule 3 read: the shipped schedulers
were trained on that feature, and a skill on a box lowered into the bin but still held is
pointless either way. It is not the stage.
"""

from __future__ import annotations

import numpy as np

from tandem.config import SceneConfig
from tandem.skills.task import off_table_mask

STAGES = ("reachable", "aligned", "in_bin")
ALIGN_TOL = 0.1
"""Aligned: |yaw| modulo pi/2 within this, rad (the success tolerance of the paper)."""
REST_SPEED = 0.05
"""At rest: linear speed below this, m/s."""


STACK_CLEARANCE = 0.20
"""A box counts as set down in the bin while its bottom is below this height, m: on the bin
floor, or on a box already in the bin (the expert sets two boxes side by side; a box set down
on the other still counts)."""


def in_bin(box_pos: np.ndarray, box_size: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[..., K] bool: box centres [..., K, 3] inside the bin's walls, set down (see STACK_CLEARANCE)."""
    half = scene.bin_half
    d = np.abs(box_pos[..., :2] - np.asarray(scene.bin_center))
    low = box_pos[..., 2] - box_size[..., 2] / 2 < STACK_CLEARANCE
    return (d < half).all(-1) & low


def out_of_reach(box_pos: np.ndarray, box_size: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[..., K] bool: boxes no skill can act on: :func:`in_bin`, or off the table (fallen below
    its top or past its edges). A learned scheduler's object heads skip them
    (:class:`~tandem.scheduler.policy.LearnedScheduler`); the executor turns a skill on a box
    in the bin into ``wait`` whoever chose it. (A box knocked onto an edge,
    :func:`~tandem.skills.task.is_tilted`, is not among them: a push has set such a box back
    on its face, after which it was lifted; the expert leaves it alone, ``box_symbols``.)
    box_pos, box_size [..., K, 3] m."""
    shape = box_pos.shape[:-1]
    off = off_table_mask(box_pos.reshape(-1, 3), scene.table_x, scene.table_half_width).reshape(shape)
    return in_bin(box_pos, box_size, scene) | off


def at_rest(box_linvel: np.ndarray) -> np.ndarray:
    """[..., K] bool: box linear velocities [..., K, 3] below REST_SPEED."""
    return np.linalg.norm(box_linvel, axis=-1) < REST_SPEED


def released(pad_box_contact: np.ndarray) -> np.ndarray:
    """[..., K] bool: no arm's paddle touches the box; from contacts [..., A, K] (arm, box)."""
    return ~np.asarray(pad_box_contact, dtype=bool).any(-2)


def placed_in_bin(
    box_pos: np.ndarray, box_linvel: np.ndarray, box_size: np.ndarray, pad_box_contact: np.ndarray, scene: SceneConfig
) -> np.ndarray:
    """[..., K] bool: each box done as the task means it: :func:`in_bin`, at rest and released.

    box_pos, box_linvel [..., K, 3]; box_size [..., K, 3] full sides; pad_box_contact [..., A, K].
    """
    return in_bin(box_pos, box_size, scene) & at_rest(box_linvel) & released(pad_box_contact)


SLOT_REACH = 0.08
"""With ``slots``, a box this close to a staging slot's centre (m) is reachable: both arms
reach the slots (``SceneConfig.staging_slots``; the far one lies beyond the shared region),
and the slot experts treat a box this close as at the slot (``expert.planner.SLOT_CAPTURE``)."""


def object_stage(
    box_pos: np.ndarray, box_yaw: np.ndarray, placed: np.ndarray, scene: SceneConfig, slots: bool = False
) -> np.ndarray:
    """Highest stage each object holds now, [..., K] int in 0..3 (0: not even reachable).

    box_pos [..., K, 3]; box_yaw [..., K] wrapped to [-pi/4, pi/4); placed [..., K] from
    :func:`placed_in_bin` (stage 3). ``slots``: a box at a staging slot (within
    :data:`SLOT_REACH`) is reachable too, as the slot task's skills and experts work there.
    """
    shared = scene.shared.contains(box_pos[..., :2])
    if slots:
        at_slot = np.linalg.norm(box_pos[..., None, :2] - np.asarray(scene.staging_slots), axis=-1).min(-1)
        shared = shared | (at_slot < SLOT_REACH)
    aligned = np.abs(box_yaw) < ALIGN_TOL
    stage = np.where(shared, 1, 0) + np.where(shared & aligned, 1, 0)
    return np.where(placed, 3, stage)


def completion_progress(max_stage: np.ndarray) -> np.ndarray:
    """CP [...] in [0, 1] from the highest stage each object reached, [..., K]."""
    return np.asarray(max_stage, dtype=float).mean(-1) / len(STAGES)


def task_success(placed: np.ndarray) -> np.ndarray:
    """[...] bool: every object placed in the bin (``placed`` [..., K] from :func:`placed_in_bin`)."""
    return np.asarray(placed, dtype=bool).all(-1)


def observed_stage_and_success(obs: dict[str, np.ndarray], scene: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Stages [N, K] and task success [N] of a state, from a ``BimanualEnv.observe()`` dict."""
    placed = placed_in_bin(obs["box_pos"], obs["box_linvel"], obs["box_size"], obs["pad_box_contact"], scene)
    return object_stage(obs["box_pos"], obs["box_yaw"], placed, scene), task_success(placed)


def episode_duration(success_time: np.ndarray, time_limit: float) -> np.ndarray:
    """ED [...] in s: the time of success, or the time limit where success_time is NaN."""
    t = np.asarray(success_time, dtype=float)
    return np.where(np.isnan(t), time_limit, np.minimum(t, time_limit))


def two_at_once(lanes: list[list[tuple[str, float, float]]], ed: float, one_arm: set[str]) -> float:
    """Share of an episode's duration ``ed`` (s) in which the two arms run two skills at once:
    each a one-arm skill of ``one_arm`` (``wait`` is not one; a bimanual skill is one skill on
    both arms). ``lanes``: per arm (left, right), its segments as (skill name, start s, end s).
    The measure of the paper's Q3: parallel scheduling shows as time with both arms at work."""
    if ed <= 0:
        return 0.0
    left, right = ([(s, min(e, ed)) for name, s, e in lane if name in one_arm] for lane in lanes)
    both = sum(max(0.0, min(e1, e2) - max(s1, s2)) for s1, e1 in left for s2, e2 in right)
    return float(both / ed)


def skill_outcomes(
    lanes: list[list[tuple[str, float, str]]], bimanual: set[str], scripted: frozenset[str] = frozenset({"wait"})
) -> dict:
    """How each skill run of an episode ended: {skill: {outcome: runs}}, a run of a skill of
    ``bimanual`` counted once (it is a segment in both lanes, with the same start), the skills
    of ``scripted`` left out. ``lanes``: per arm, its segments as (skill name, start s,
    outcome) (:class:`~tandem.task.contracts.Segment`: success, timeout, dropped, off_table,
    unfinished, ...). Where a method fails: timed-out pushes, dropped lifts."""
    seen, out = set(), {}
    for lane in lanes:
        for name, start, outcome in lane:
            if name in scripted or (name in bimanual and (name, round(start, 6)) in seen):
                continue
            seen.add((name, round(start, 6)))
            out.setdefault(name, {})
            out[name][outcome] = out[name].get(outcome, 0) + 1
    return out


def pooled_outcomes(episodes, bimanual: set[str], scripted: frozenset[str] = frozenset({"wait"})) -> dict:
    """:func:`skill_outcomes` summed over ``episodes`` (each its lanes, as there): {skill:
    {outcome: runs}}, skills and outcomes in name order."""
    total: dict[str, dict[str, int]] = {}
    for lanes in episodes:
        for name, counts in skill_outcomes(lanes, bimanual, scripted).items():
            for outcome, n in counts.items():
                total.setdefault(name, {})[outcome] = total.get(name, {}).get(outcome, 0) + n
    return {k: dict(sorted(v.items())) for k, v in sorted(total.items())}


ACTIVITIES = ("two one-arm skills", "one-arm skill, other arm idle", "bimanual skill", "both arms idle")
"""What the two arms are doing at an instant (:func:`time_budget`); an arm is idle while it
runs nothing or a scripted skill (``wait``, ``approach``)."""


def time_budget(
    lanes: list[list[tuple[str, float, float]]],
    ed: float,
    bimanual: set[str],
    idle: frozenset[str] = frozenset({"wait"}),
) -> dict[str, float]:
    """Seconds of an episode's duration ``ed`` spent in each of :data:`ACTIVITIES`; they sum to
    ``ed``. ``lanes``: per arm, its segments as (skill name, start s, end s); a skill of
    ``idle`` (the scripted ones: ``wait``, and ``approach``, which only readies a pad) is idle,
    a skill of ``bimanual`` is one skill on both arms (it is in both lanes), any other skill a
    one-arm skill. The shares bound what pairing one-arm skills can gain: only the time with one
    arm at a one-arm skill while the other idles can become time with two skills at once (less
    idle time is another matter)."""
    spans = [[(n, max(0.0, s), min(e, ed)) for n, s, e in lane if n not in idle and min(e, ed) > s] for lane in lanes]
    cuts = sorted({0.0, float(ed), *(t for lane in spans for _, s, e in lane for t in (s, e))})
    out = dict.fromkeys(ACTIVITIES, 0.0)
    for a, b in zip(cuts, cuts[1:], strict=False):
        mid = 0.5 * (a + b)
        doing = [next((n for n, s, e in lane if s <= mid < e), None) for lane in spans]
        if any(n in bimanual for n in doing):
            kind = ACTIVITIES[2]
        else:
            kind = {2: ACTIVITIES[0], 1: ACTIVITIES[1], 0: ACTIVITIES[3]}[sum(n is not None for n in doing)]
        out[kind] += b - a
    return out
