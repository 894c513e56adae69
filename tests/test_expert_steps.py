"""The expert's decision steps, one by one, on small hand-built states (no simulation)."""

import numpy as np
import pytest

from tandem.config import SceneConfig
from tandem.expert.planner import (
    BI_PICK,
    BI_PUSH,
    BI_ROTATE,
    LIFT_YAW,
    MAX_REST_S,
    PUSH,
    REST_RADIUS,
    RETRIES,
    ROTATE,
    Need,
    Start,
    alternative,
    arms_to_rest,
    assign_arms,
    box_region,
    box_symbols,
    far_slot_free,
    next_steps,
    one_push_per_slot,
    open_objects,
    pick_rest_rule,
    retried_steps,
    retry_alternatives,
    running_work,
    shared_region_state,
    single_arm_steps,
    waits_behind,
)
from tandem.skills.task import LEFT, RIGHT, TILT_LIMIT, is_tilted

SCENE = SceneConfig(n_boxes=2)
"""Shared region x 0.12-0.40, |y| < 0.10; left-only x 0.32-0.48, y 0.22-0.40; bases (0, +-0.6)."""
REST = np.array([[0.0, 0.137, 0.28], [0.0, -0.137, 0.28]])
BOTH_FREE = np.array([True, True])
NEITHER_FAR = np.array([False, False])


def _tilt_quat(angle: float) -> np.ndarray:
    """A box rolled by ``angle`` about x, (w, x, y, z)."""
    return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


# ------------------------------------------------------------------ rest before one-arm skills
def test_arm_far_from_rest_waits_until_max_rest_then_goes_on():
    far_left = REST + np.array([[0.0, 0.0, -(REST_RADIUS + 0.05)], [0.0, 0.0, -(REST_RADIUS - 0.05)]])
    waiting = np.array([True, True])
    far, since = arms_to_rest(far_left, REST, waiting, np.full(2, np.inf), time=1.0)
    assert far.tolist() == [True, False]  # only the left pad is beyond REST_RADIUS
    assert since.tolist() == [1.0, np.inf]  # its wait began now
    far, since = arms_to_rest(far_left, REST, waiting, since, time=1.0 + MAX_REST_S - 0.1)
    assert far.tolist() == [True, False] and since[0] == 1.0  # still within MAX_REST_S of the start
    far, _ = arms_to_rest(far_left, REST, waiting, since, time=1.0 + MAX_REST_S)
    assert far.tolist() == [False, False]  # waited long enough: it goes on from where it is


def test_rest_timer_restarts_when_the_arm_stops_waiting():
    far_pads = REST + np.array([0.0, 0.0, -0.3])
    _, since = arms_to_rest(far_pads, REST, np.array([True, True]), np.array([0.5, 0.5]), time=3.0)
    assert since.tolist() == [0.5, 0.5]  # timed from when each wait began
    far, since = arms_to_rest(far_pads, REST, np.array([False, True]), since, time=3.0)
    assert since.tolist() == [np.inf, 0.5]  # the left arm runs a skill: its timer is off
    assert far.tolist() == [True, False]


# ------------------------------------------------------------------ symbolic state
@pytest.mark.parametrize(
    ("p", "region"),
    [
        ((0.25, 0.00), "shared"),
        ((0.25, 0.13), "shared"),  # 3 cm outside: within SHARED_SLACK
        ((0.20, 0.19), "near"),  # 9 cm outside, in no one-arm region
        ((0.20, -0.19), "near"),
        ((0.35, 0.23), "left"),  # as close outside, but in the left-only region
        ((0.35, -0.23), "right"),
        ((-0.20, 0.30), "left"),  # the left arm reaches it
        ((-0.20, -0.30), "right"),
        ((0.75, 0.05), "left"),  # beyond both arms' reach: by its side
    ],
)
def test_box_region(p, region):
    assert box_region(np.array(p), SCENE) == region


def test_box_symbols_alignment_and_done():
    pos = np.array([[0.25, 0.0, 0.07], [0.40, 0.30, 0.07], [-0.30, 0.0, 0.08], [0.25, 0.0, 0.07]])
    yaw = np.array([LIFT_YAW - 0.01, LIFT_YAW + 0.01, 0.5, -(LIFT_YAW - 0.01)])
    size = np.full((4, 3), 0.14)
    quat = np.array([_tilt_quat(0.0), _tilt_quat(TILT_LIMIT - 0.05), _tilt_quat(0.0), _tilt_quat(TILT_LIMIT + 0.05)])
    region, aligned, done = box_symbols(pos, yaw, size, quat, SCENE)
    assert region == ["shared", "left", "right", "shared"]
    assert aligned.tolist() == [True, False, False, True]
    assert done.tolist() == [False, False, True, True]  # in the bin; knocked onto an edge


def test_is_tilted_reads_roll_and_pitch_not_yaw():
    yawed = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5)])  # 1 rad about z
    pitched = np.array([np.cos(0.2), 0.0, np.sin(0.2), 0.0])  # 0.4 rad about y
    assert is_tilted(np.stack([yawed, pitched, _tilt_quat(0.3)])).tolist() == [False, True, False]


def test_running_work_claims_the_busy_arms_objects():
    claimed, pushing = running_work(np.array([False, True]), np.array([PUSH, -1]), np.array([1, 0]))
    assert claimed == {1} and pushing  # the free arm's stale object is not claimed
    claimed, pushing = running_work(np.array([True, False]), np.array([PUSH, ROTATE]), np.array([0, 1]))
    assert claimed == {1} and not pushing  # a free arm's old push is over


def test_open_objects_keeps_priority_order_and_the_single_arms_reach():
    pos = np.array([[0.20, -0.19, 0.07], [0.40, -0.30, 0.07], [0.40, 0.30, 0.07], [0.25, 0.0, 0.07]])
    region = ["near", "right", "left", "shared"]
    done = np.array([False, False, False, True])
    order = np.array([2, 3, 1, 0])
    assert open_objects(order, done, region, pos, SCENE, single_arm=False) == [2, 1, 0]
    assert open_objects(order, done, region, pos, SCENE, single_arm=True) == [1, 0]  # not the left one
    far_near = pos.copy()
    far_near[0] = [0.20, 0.19, 0.07]  # just outside the shared region on the left, beyond the right arm's reach
    assert open_objects(order, done, region, far_near, SCENE, single_arm=True) == [1]


def test_shared_region_state():
    assert shared_region_state(["left", "right"], pushing=False) == (False, False)
    assert shared_region_state(["left", "right"], pushing=True) == (False, True)  # a box on its way
    assert shared_region_state(["left", "shared"], pushing=False) == (True, True)
    assert shared_region_state(["near", "right"], pushing=False) == (False, True)  # a box just outside


# ------------------------------------------------------------------ what each object needs
def _steps(region, aligned, crowded=(), tries=None, pushing=False, prealign=False, far_slot=False, behind=()):
    todo = list(range(len(region)))
    in_shared, shared_busy = shared_region_state(region, pushing)
    return next_steps(
        todo,
        region,
        np.array(aligned),
        set(crowded),
        tries or {},
        pushing,
        in_shared,
        shared_busy,
        prealign,
        far_slot,
        frozenset(behind),
    )


def test_next_steps_far_slot_push_only_beside_a_push_into_the_shared_region():
    # both boxes in one-arm regions: one into the near slot, the other to the far slot at once
    assert _steps(["right", "left"], [True, True], far_slot=True) == {0: Need(PUSH, RIGHT), 1: Need(PUSH, LEFT, 1)}
    # beside a push that is running already
    assert _steps(["left"], [True], pushing=True, far_slot=True) == {0: Need(PUSH, LEFT, 1)}
    # not beside bimanual work on a box in the shared region: that needs both arms
    assert _steps(["shared", "left"], [True, True], far_slot=True) == {0: Need(BI_PICK, None), 1: None}
    # one box to the far slot at most, and only while it is free
    assert _steps(["right", "left", "left"], [True] * 3, far_slot=True)[2] is None
    assert _steps(["right", "left"], [True, True], far_slot=False) == {0: Need(PUSH, RIGHT), 1: None}


def test_far_slot_free_and_boxes_waiting_behind():
    pos = np.array([[0.15, 0.0, 0.07], [0.50, 0.0, 0.07]])
    idle = np.array([-1, -1]), np.array([0, 0])
    assert not far_slot_free([0, 1], ["shared", "near"], pos, set(), *idle, {}, SCENE)  # a box stands there
    assert far_slot_free([0], ["shared"], pos, set(), *idle, {}, SCENE)  # the other is done
    # a box in the shared region's slack beyond its far end (x 0.40) stands at the far slot too
    slack = np.array([[0.15, 0.0, 0.07], [0.42, 0.0, 0.07]])
    assert box_region(slack[1, :2], SCENE) == "shared"
    assert not far_slot_free([0, 1], ["shared", "shared"], slack, set(), *idle, {}, SCENE)
    # a push running to the far slot holds it; one to the near slot does not
    pushing_left = np.array([PUSH, -1]), np.array([1, 0])
    far = np.array([[0.15, 0.0, 0.07], [0.40, 0.3, 0.07]])
    assert not far_slot_free([0, 1], ["shared", "left"], far, {1}, *pushing_left, {1: 1}, SCENE)
    assert far_slot_free([0, 1], ["shared", "left"], far, {1}, *pushing_left, {1: 0}, SCENE)
    assert far_slot_free([0, 1], ["shared", "left"], far, {1}, *pushing_left, {}, SCENE)  # no slot recorded: near
    # two boxes in the shared region: the one farther from the bin waits
    inside = np.array([[0.15, 0.0, 0.07], [0.40, 0.0, 0.07]])
    assert waits_behind([0, 1], ["shared", "shared"], inside) == [1]
    assert waits_behind([0, 1], ["shared", "shared"], inside[::-1].copy()) == [0]
    assert waits_behind([0, 1], ["shared", "left"], inside) == []
    assert waits_behind([0, 1], ["near", "shared"], inside) == [1]  # one just outside it counts
    close = np.array([[0.15, 0.0, 0.07], [0.25, 0.0, 0.07]])  # 0.10 m apart, under ``apart``: neither waits
    assert waits_behind([0, 1], ["shared", "shared"], close) == []
    assert _steps(["shared", "shared"], [True, True], behind=[1]) == {0: Need(BI_PICK, None), 1: None}


def test_next_steps_one_box_at_a_time_into_the_shared_region():
    # the first box in an arm's region is pushed in by that arm; the second waits
    assert _steps(["right", "left"], [True, True]) == {0: Need(PUSH, RIGHT), 1: None}
    # ... or, pre-aligning, is turned by its own arm if it needs it
    assert _steps(["right", "left"], [True, False], prealign=True) == {0: Need(PUSH, RIGHT), 1: Need(ROTATE, LEFT)}
    assert _steps(["right", "left"], [True, False]) == {0: Need(PUSH, RIGHT), 1: None}  # not this episode
    assert _steps(["right", "left"], [True, True], prealign=True) == {0: Need(PUSH, RIGHT), 1: None}
    assert _steps(["right", "left"], [True, False], prealign=True, tries={(1, ROTATE): RETRIES}) == {
        0: Need(PUSH, RIGHT),
        1: None,
    }
    # no push while a box is in the shared region or being pushed there
    assert _steps(["left", "shared"], [True, True]) == {0: None, 1: Need(BI_PICK, None)}
    assert _steps(["left"], [True], pushing=True) == {0: None}


def test_next_steps_near_the_shared_region_both_arms_slide_it_in():
    assert _steps(["near", "right"], [True, True]) == {0: Need(BI_PUSH, None), 1: None}
    assert _steps(["shared", "near"], [True, True]) == {0: Need(BI_PICK, None), 1: None}  # waits
    assert _steps(["near"], [True], pushing=True) == {0: None}
    assert _steps(["near", "near"], [True, True]) == {0: Need(BI_PUSH, None), 1: None}  # one at a time


def test_next_steps_in_the_shared_region_clear_turn_lift():
    assert _steps(["shared"], [False], crowded=[0]) == {0: Need(BI_PUSH, None)}
    assert _steps(["shared"], [False], crowded=[0], tries={(0, BI_PUSH): RETRIES}) == {0: Need(BI_ROTATE, None)}
    assert _steps(["shared"], [False]) == {0: Need(BI_ROTATE, None)}
    assert _steps(["shared"], [True]) == {0: Need(BI_PICK, None)}


def test_prealigns_are_dropped_without_a_push():
    y, region = np.array([0.3, 0.0]), ["right", "shared"]
    needs = {0: Need(ROTATE, RIGHT), 1: Need(BI_ROTATE, None)}
    assert retried_steps(needs, False, {}, region, y) == {0: None, 1: Need(BI_ROTATE, None)}
    assert retried_steps(needs, True, {}, region, y) == needs
    beside_push = {0: Need(ROTATE, RIGHT), 1: Need(PUSH, LEFT)}
    assert retried_steps(beside_push, False, {}, ["right", "left"], y) == beside_push


def test_a_prealign_stays_beside_a_push_the_retry_rule_plans():
    y = np.array([0.05, 0.3])
    region = ["shared", "left"]
    needs = {0: Need(BI_PUSH, None), 1: Need(ROTATE, LEFT)}  # box 1 pre-aligns in its region
    fell_short = {(0, BI_PUSH): RETRIES}  # box 0's slide is done as a push now
    assert retried_steps(needs, False, fell_short, region, y) == {0: Need(PUSH, LEFT), 1: Need(ROTATE, LEFT)}
    # without the retry (no push anywhere) the pre-align goes, as before
    assert retried_steps(needs, False, {}, region, y) == {0: Need(BI_PUSH, None), 1: None}
    # a rotate standing in for a bi_rotate that fell short is kept, with no push beside it
    turn = {0: Need(BI_ROTATE, None), 1: Need(ROTATE, LEFT)}
    got = retried_steps(turn, False, {(0, BI_ROTATE): RETRIES}, region, y)
    assert got == {0: Need(ROTATE, RIGHT), 1: None}


def test_alternatives_of_a_skill_that_fell_short():
    assert alternative(Need(BI_PUSH, None), "shared", 0.05) == Need(PUSH, LEFT)  # by the arm on its side
    assert alternative(Need(BI_PUSH, None), "shared", -0.05) == Need(PUSH, RIGHT)
    assert alternative(Need(BI_ROTATE, None), "shared", 0.05) == Need(ROTATE, RIGHT)
    assert alternative(Need(PUSH, LEFT), "near", 0.15) == Need(BI_PUSH, None)
    assert alternative(Need(PUSH, LEFT), "left", 0.3) is None
    assert alternative(Need(BI_PICK, None), "shared", 0.0) is None


def test_retry_alternatives_take_turns():
    needs = {0: Need(BI_ROTATE, None), 1: None}
    y = np.array([0.0, 0.3])
    assert retry_alternatives(needs, {(0, BI_ROTATE): RETRIES - 1}, ["shared", "left"], y) == needs
    turned = {0: Need(ROTATE, RIGHT), 1: None}
    assert retry_alternatives(needs, {(0, BI_ROTATE): RETRIES}, ["shared", "left"], y) == turned
    # the alternative fell short as often: back to the first skill, then the alternative again
    even = {(0, BI_ROTATE): RETRIES, (0, ROTATE): RETRIES}
    assert retry_alternatives(needs, even, ["shared", "left"], y) == needs
    ahead = {(0, BI_ROTATE): RETRIES + 1, (0, ROTATE): RETRIES}
    assert retry_alternatives(needs, ahead, ["shared", "left"], y) == turned


def test_no_two_pushes_go_to_one_slot_at_once():
    wait = -1
    # The seed-51 case: a box whose slide fell short twice is pushed the other way, to the
    # near slot, while the next box's first push goes there too: the later one waits.
    both_near = [Start(PUSH, 1, RIGHT, 0), Start(PUSH, 0, LEFT, 0)]
    idle = np.array([wait, wait])
    assert one_push_per_slot(both_near, BOTH_FREE, idle, np.array([-1, -1]), {}) == both_near[:1]
    apart = [Start(PUSH, 1, RIGHT, 0), Start(PUSH, 0, LEFT, 1)]
    assert one_push_per_slot(apart, BOTH_FREE, idle, np.array([-1, -1]), {}) == apart
    # a push still running to a slot holds it; one to the other slot goes ahead
    left_pushes = (np.array([False, True]), np.array([PUSH, wait]), np.array([0, -1]))
    assert one_push_per_slot([Start(PUSH, 1, RIGHT, 1)], *left_pushes, {0: 1}) == []
    assert one_push_per_slot([Start(PUSH, 1, RIGHT, 0)], *left_pushes, {0: 1}) == [Start(PUSH, 1, RIGHT, 0)]
    # other skills are not held back by a slot, nor is a finished push's slot held
    others = [Start(ROTATE, 1, RIGHT), Start(BI_PICK, 0, None)]
    assert one_push_per_slot(others, *left_pushes, {0: 0}) == others
    done = (BOTH_FREE, np.array([PUSH, wait]), np.array([0, -1]))  # both free: the push has ended
    assert one_push_per_slot(both_near[:1], *done, {0: 0}) == both_near[:1]


def test_single_arm_steps_do_what_one_arm_can():
    needs = {0: Need(BI_PUSH, None), 1: Need(BI_ROTATE, None), 2: Need(BI_PICK, None), 3: None, 4: Need(PUSH, LEFT)}
    assert single_arm_steps(needs) == {0: Need(PUSH, RIGHT), 1: Need(ROTATE, RIGHT), 4: Need(PUSH, RIGHT)}


# ------------------------------------------------------------------ which arm starts what
def test_assign_a_bimanual_step_needs_both_arms():
    needs = {0: Need(BI_ROTATE, None), 1: Need(PUSH, RIGHT)}
    assert assign_arms([0, 1], needs, BOTH_FREE, NEITHER_FAR, False, True) == [Start(BI_ROTATE, 0, None)]
    # one arm busy: the bimanual step waits, the next object's push goes ahead
    assert assign_arms([0, 1], needs, np.array([False, True]), NEITHER_FAR, False, True) == [Start(PUSH, 1, RIGHT)]
    # an arm already given a step: the bimanual step waits
    needs = {1: Need(PUSH, RIGHT), 0: Need(BI_ROTATE, None)}
    assert assign_arms([1, 0], needs, BOTH_FREE, NEITHER_FAR, False, True) == [Start(PUSH, 1, RIGHT)]


def test_assign_one_arm_steps_in_parallel_and_one_per_arm():
    needs = {0: Need(PUSH, LEFT), 1: Need(ROTATE, RIGHT), 2: Need(PUSH, RIGHT)}
    got = assign_arms([0, 1, 2], needs, BOTH_FREE, NEITHER_FAR, False, True)
    assert got == [Start(PUSH, 0, LEFT), Start(ROTATE, 1, RIGHT)]
    # a busy arm is given nothing
    assert assign_arms([0, 1], needs, np.array([False, True]), NEITHER_FAR, False, True) == [Start(ROTATE, 1, RIGHT)]
    # sequential: the first only, and nothing while an arm is busy
    assert assign_arms([0, 1, 2], needs, BOTH_FREE, NEITHER_FAR, True, True) == [Start(PUSH, 0, LEFT)]
    assert assign_arms([1], needs, np.array([False, True]), NEITHER_FAR, True, True) == []


def test_assign_an_arm_far_from_rest_waits():
    needs = {0: Need(PUSH, LEFT), 1: Need(PUSH, LEFT), 2: Need(ROTATE, RIGHT)}
    far_left = np.array([True, False])
    # the left arm waits (back to rest) and takes no later object either; the right arm goes on
    assert assign_arms([0, 1, 2], needs, BOTH_FREE, far_left, False, True) == [Start(ROTATE, 2, RIGHT)]
    # an arm waiting to get back to rest holds up a bimanual step of a later object too
    assert assign_arms([0, 1], {0: Need(PUSH, LEFT), 1: Need(BI_ROTATE, None)}, BOTH_FREE, far_left, False, True) == []
    # before a lift both wait while a pad is away from rest, unless told not to
    lift = {0: Need(BI_PICK, None)}
    assert assign_arms([0], lift, BOTH_FREE, far_left, False, True) == []
    assert assign_arms([0], lift, BOTH_FREE, far_left, False, False) == [Start(BI_PICK, 0, None)]
    assert assign_arms([0], {0: Need(BI_ROTATE, None)}, BOTH_FREE, far_left, False, True) == [Start(BI_ROTATE, 0, None)]
    # rest_first (the slot expert, after a push or a lift): both wait before a bimanual step
    # on an object it names, unless the step's skill is one of ``direct``
    turn = {0: Need(BI_ROTATE, None)}
    assert assign_arms([0], turn, BOTH_FREE, far_left, False, True, rest_first=lambda k, skill: True) == []
    assert assign_arms([0], turn, BOTH_FREE, far_left, False, True, rest_first=lambda k, skill: k != 0) == [
        Start(BI_ROTATE, 0, None)
    ]
    assert assign_arms([0], turn, BOTH_FREE, far_left, False, True, lambda k, skill: True, (BI_ROTATE,)) == [
        Start(BI_ROTATE, 0, None)
    ]


def test_the_lift_after_a_slide_of_its_box_skips_the_rest_only_when_asked():
    """``rest_before_pick="not_after_bi_push"``: no rest before the lift when both pads last slid
    that box; after a turn, one pad's other skill, or a slide of another box, both still rest."""
    from tandem.config import ConfigError
    from tandem.expert.planner import ExpertConfig

    slid = np.array([BI_PUSH, BI_PUSH])
    rule = pick_rest_rule("not_after_bi_push", slid, np.array([0, 0]))
    assert not rule(0) and rule(1)
    assert pick_rest_rule("not_after_bi_push", np.array([BI_PUSH, BI_ROTATE]), np.array([0, 0]))(0)
    assert pick_rest_rule("not_after_bi_push", np.array([BI_ROTATE, BI_ROTATE]), np.array([0, 0]))(0)
    assert pick_rest_rule(True, slid, np.array([0, 0]))(0) and not pick_rest_rule(False, slid, np.array([0, 0]))(0)
    lift, far_left = {0: Need(BI_PICK, None)}, np.array([True, False])
    assert assign_arms([0], lift, BOTH_FREE, far_left, False, rule) == [Start(BI_PICK, 0, None)]
    assert assign_arms([0], lift, BOTH_FREE, far_left, False, lambda k: True) == []
    with pytest.raises(ConfigError, match="rest_before_pick 'sometimes'"):
        ExpertConfig(rest_before_pick="sometimes")


def test_the_slot_expert_rests_after_a_push_or_a_lift_not_between_turn_and_slide():
    """The slot expert's rest rule from what each arm last ran: after bi_rotate the pads stand
    at the faces and the next bimanual skill starts at once; after a push (or a lift) both go
    back to rest first (a wait)."""
    from tandem.expert.planner import BI_ROTATE as TURN
    from tandem.expert.planner import Expert, ExpertConfig
    from tandem.task.contracts import DecisionRequest

    ex = Expert(SCENE, ExpertConfig(two_slots=True))
    lay_pos = np.array([[[0.16, 0.0, 0.07], [0.51, 0.0, 0.07]]])
    ex.reset(np.array([0]), [type("L", (), {"yaw": np.zeros(2)})()])
    rest = np.array([[[0.0, 0.3, 0.4], [0.0, -0.3, 0.4]]])
    away = rest + np.array([0.3, 0.0, -0.3])  # both pads 0.42 m from rest, e.g. at the box faces
    obs = {
        "ee_pos": rest,
        "box_pos": lay_pos,
        "box_yaw": np.array([[0.5, 0.0]]),
        "box_size": np.full((1, 2, 3), 0.2),
        "box_quat": np.tile([1.0, 0, 0, 0], (1, 2, 1)),
    }

    def decide(t, ee):
        req = DecisionRequest(
            env_ids=np.array([0]),
            obs={**obs, "ee_pos": ee},
            free=np.array([[True, True]]),
            history=np.zeros((1, 1, 1)),
            running=np.array([[-1, -1]]),
            running_obj=np.zeros((1, 2), dtype=int),
            time=np.array([t]),
        )
        return ex.decide(req).skill[0].tolist()

    assert decide(0.0, rest) == [TURN, TURN]  # the near box, not aligned: both arms turn it
    ex.last[0][:] = TURN
    assert decide(1.0, away) == [TURN, TURN]  # after a turn: the next bimanual skill at once
    ex.last[0][:] = PUSH
    assert decide(2.0, away) == [0, 0]  # after a push: both wait, back to rest


@pytest.mark.parametrize(
    "near_box",
    [[0.10, 0.0, 0.07], [0.20, 0.19, 0.07]],  # against the bin (x < SLOT_MIN_X); just beside the region
    ids=["against-the-bin", "beside-the-region"],
)
def test_a_box_waiting_behind_a_near_box_lets_it_slide_in(near_box):
    """Box 1 in the shared region waits behind box 0, which lies "near" it, nearer the bin:
    box 0 is slid in first (bi_push, both arms). Until session 39 the waiting box counted as
    holding the shared region, which refused that slide, and both boxes waited until the time
    ran out (validation seeds 49 and 50 of `mixed`)."""
    from tandem.expert.planner import Expert, ExpertConfig, at_slots

    pos = np.array([near_box, [0.36, 0.0, 0.07]])
    region = at_slots([box_region(p, SCENE) for p in pos[:, :2]], pos, SCENE)
    assert region == ["near", "shared"] and waits_behind([0, 1], region, pos) == [1]
    ex = Expert(SCENE, ExpertConfig(two_slots=True))
    ex.reset(np.array([0]), [type("L", (), {"yaw": np.zeros(2)})()])
    req = _idle_request(pos)
    d = ex.decide(req)
    assert d.skill[0].tolist() == [BI_PUSH, BI_PUSH] and d.obj[0].tolist() == [0, 0]


def test_a_box_at_a_staging_slot_counts_as_in_the_shared_region():
    from tandem.expert.planner import SLOT_CAPTURE, at_slots

    x0, x1 = SCENE.staging_slots[0][0], SCENE.staging_slots[1][0]
    pos = np.array(
        [
            [x0 - SLOT_CAPTURE + 0.01, 0.0, 0.07],
            [x0 - SLOT_CAPTURE - 0.01, 0.0, 0.07],
            [x1 + SLOT_CAPTURE - 0.01, 0.0, 0.07],
            [x1 + SLOT_CAPTURE + 0.01, 0.0, 0.07],
            [0.4, 0.3, 0.07],
        ]
    )
    regions = [box_region(p, SCENE) for p in pos[:, :2]]
    assert "shared" not in regions  # all outside the shared region's slack
    # at the near slot but nearer the bin than SLOT_MIN_X: slid back ("near")
    assert at_slots(regions, pos, SCENE) == ["near", regions[1], "shared", regions[3], regions[4]]
    # the far one then waits for the near one
    assert waits_behind([0, 2], at_slots(regions, pos, SCENE), pos) == [2]


def test_near_slot_boxes_against_the_bin_are_slid_back_and_far_slot_boxes_slide_in():
    from tandem.expert.planner import SLOT_CAPTURE, SLOT_MIN_X, at_slots

    x0 = SCENE.staging_slots[0][0]
    pos = np.array([[SLOT_MIN_X - 0.005, 0.0, 0.07], [SLOT_MIN_X + 0.005, 0.0, 0.07], [x0, 0.0, 0.07]])
    regions = [box_region(p, SCENE) for p in pos[:, :2]]
    assert regions == ["shared"] * 3  # within the shared region's slack
    assert at_slots(regions, pos, SCENE) == ["near", "shared", "shared"]
    # in the shared region's slack but beyond the slot's capture radius, still nearer the bin: "near"
    off = np.array([[SLOT_MIN_X - 0.005, 0.10, 0.07]])
    assert np.linalg.norm(off[0, :2] - SCENE.staging_slots[0]) > SLOT_CAPTURE
    assert at_slots(["shared"], off, SCENE) == ["near"]
    # "near": both arms slide it (to the near slot: Need.slot 0)
    assert _steps(["near", "right"], [True, True]) == {0: Need(BI_PUSH, None, 0), 1: None}
    # a box at the far slot, nothing ahead of it: slid to the near slot before any turn or lift
    steps = next_steps(
        [0], ["shared"], np.array([False]), set(), {}, False, True, True, False, False, frozenset(), frozenset({0})
    )
    assert steps == {0: Need(BI_PUSH, None, 0)}
    # ... but it waits while another box is ahead of it
    steps = next_steps(
        [1, 0],
        ["shared", "shared"],
        np.array([False, True]),
        set(),
        {},
        False,
        True,
        True,
        False,
        False,
        frozenset({0}),
        frozenset({0}),
    )
    assert steps == {1: Need(BI_PICK, None), 0: None}


def test_near_slot_goals_lie_on_the_slots_far_side_from_the_bin():
    from tandem.expert.planner import Expert, ExpertConfig

    ex = Expert(SCENE, ExpertConfig(two_slots=True))
    rng = np.random.default_rng(0)
    near = np.array([ex._slot_omega(0, rng)[:2] for _ in range(200)])
    far = np.array([ex._slot_omega(1, rng)[:2] for _ in range(200)])
    (x0, y0), (x1, _) = SCENE.staging_slots
    assert (near[:, 0] >= x0).all() and np.linalg.norm(near - [x0, y0], axis=1).max() <= ex.cfg.slot_radius + 1e-9
    assert (far[:, 0] < x1).any() and (far[:, 0] > x1).any()  # the far slot's whole disc


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_fixed_bin_side_sets_every_first_box_there_and_leaves_the_other_draws(side):
    from tandem.config import ConfigError
    from tandem.envs.layout import Layout
    from tandem.expert.planner import Expert, ExpertConfig

    lay = Layout(
        pos=np.zeros((2, 3)),
        yaw=np.zeros(2),
        size=np.full((2, 3), 0.1),
        mass=np.ones(2),
        friction=np.ones(2),
        region=("shared", "shared"),
    )
    ids = np.arange(40)
    drawn, fixed = Expert(SCENE, ExpertConfig(), seed=3), Expert(SCENE, ExpertConfig(bin_side=side), seed=3)
    for ex in (drawn, fixed):
        ex.reset(ids, [lay] * ids.size)
    assert {drawn.styles[e].bin_side for e in ids} == {1.0, -1.0}
    assert {fixed.styles[e].bin_side for e in ids} == {side}
    for e in ids:
        np.testing.assert_array_equal(fixed.styles[e].order, drawn.styles[e].order)
        assert fixed.styles[e].prealign == drawn.styles[e].prealign
        assert fixed.rngs[e].integers(1 << 30) == drawn.rngs[e].integers(1 << 30)  # its later draws
    with pytest.raises(ConfigError, match="bin_side 0.5"):
        ExpertConfig(bin_side=0.5)


@pytest.mark.parametrize("pick_at_far", [False, True])
def test_an_aligned_box_at_the_far_slot_is_lifted_there_only_with_pick_at_far(pick_at_far):
    """``ExpertConfig.pick_at_far``: an aligned box that a push brought to the far slot is lifted
    where it stands; without it, for a box that needs turning, and for one that was not pushed
    there, it is slid to the near slot first."""
    from tandem.expert.planner import Expert, ExpertConfig
    from tandem.skills import registry
    from tandem.task.contracts import Decision, DecisionRequest

    WAIT_ID = registry.wait_id()
    scene = SceneConfig(n_boxes=1)
    far = np.array([*scene.staging_slots[1], 0.07])
    rest = np.array([[[0.0, 0.3, 0.4], [0.0, -0.3, 0.4]]])

    def decide(yaw, pushed_to=1):
        ex = Expert(scene, ExpertConfig(two_slots=True, pick_at_far=pick_at_far))
        ex.reset(np.array([0]), [type("L", (), {"yaw": np.zeros(1)})()])
        if pushed_to is not None:  # book a push of box 0 by the left arm, to that slot
            omega = np.zeros((1, 2, registry.omega_dim()))
            omega[0, LEFT, :2] = scene.staging_slots[pushed_to]
            push = Decision(skill=np.array([[PUSH, WAIT_ID]]), obj=np.zeros((1, 2), dtype=int), omega=omega)
            ex.follow(request(0.0, yaw), push)
        return ex.decide(request(0.0, yaw)).skill[0].tolist()

    def request(t, yaw):
        return DecisionRequest(
            env_ids=np.array([0]),
            obs={
                "ee_pos": rest,
                "box_pos": far[None, None],
                "box_yaw": np.array([[yaw]]),
                "box_size": np.full((1, 1, 3), 0.2),
                "box_quat": np.array([[[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]]]),
            },
            free=np.array([[True, True]]),
            history=np.zeros((1, 1, 1)),
            running=np.array([[-1, -1]]),
            running_obj=np.zeros((1, 2), dtype=int),
            time=np.array([t]),
        )

    assert decide(2 * LIFT_YAW) == [BI_PUSH, BI_PUSH]  # not aligned: slid first either way
    assert decide(0.0) == ([BI_PICK, BI_PICK] if pick_at_far else [BI_PUSH, BI_PUSH])
    assert decide(0.0, pushed_to=0) == [BI_PUSH, BI_PUSH]  # pushed to the near slot, then moved
    assert decide(0.0, pushed_to=None) == [BI_PUSH, BI_PUSH]  # stood there from the start


def test_the_slot_libraries_experts_lift_at_the_far_slot_and_the_default_expert_does_not():
    """The shipped slot library's experts (and the far-lift candidate's, which links to it) lift
    an aligned pushed box at the far slot where it stands, in both modes (the sequential expert
    never pushes there); an expert without a manifest, or the approach library's, slides it."""
    from pathlib import Path

    from tandem.expert.planner import Mode, expert_config
    from tandem.task.library import read_manifest

    root = Path(__file__).resolve().parents[1] / "checkpoints"

    class Lib:
        def __init__(self, folder):
            self.manifest = read_manifest(root / folder)
            self.skills = {}

    for mode in (Mode.PARALLEL, Mode.SEQUENTIAL):
        assert not expert_config(mode).pick_at_far
        assert not expert_config(mode, Lib("candidates/skills_approach")).pick_at_far
        assert expert_config(mode, Lib("skills_neighbour")).pick_at_far
        assert expert_config(mode, Lib("candidates/skills_far_lift")).pick_at_far


def test_the_single_arm_expert_stops_sliding_a_crowded_box_after_its_retries():
    """Without slots, a box crowded beside another in the shared region is slid clear at most
    RETRIES times; the single-arm expert slides it with a one-arm push standing in for bi_push,
    and until session 40 those never counted, so it pushed on until the time ran out."""
    from tandem.expert.planner import Expert, ExpertConfig, Mode

    pos = np.array([[0.26, 0.065, 0.07], [0.26, -0.065, 0.07]])
    assert [box_region(p, SCENE) for p in pos[:, :2]] == ["shared", "shared"]
    ex = Expert(SCENE, ExpertConfig(mode=Mode.SINGLE_ARM))
    ex.reset(np.array([0]), [type("L", (), {"yaw": np.zeros(2)})()])
    req = _idle_request(pos)
    pushes = [int(ex.decide(req).skill[0, 1] == PUSH) for _ in range(2 * RETRIES + 2)]
    assert 0 < sum(pushes) <= 2 * RETRIES and pushes[-1] == 0  # each box's slides capped


def _idle_request(pos: np.ndarray):
    """A decision request for one env: both arms free at their rest poses at time 0, the boxes
    [K, 3] of 0.12 m sides at ``pos``, unturned."""
    from tandem.task.contracts import DecisionRequest

    k = len(pos)
    obs = {
        "ee_pos": np.array([[[0.0, 0.3, 0.4], [0.0, -0.3, 0.4]]]),
        "box_pos": np.asarray(pos)[None],
        "box_yaw": np.zeros((1, k)),
        "box_size": np.full((1, k, 3), 0.12),
        "box_quat": np.tile([1.0, 0, 0, 0], (1, k, 1)),
    }
    return DecisionRequest(
        env_ids=np.array([0]),
        obs=obs,
        free=np.array([[True, True]]),
        history=np.zeros((1, 1, 1)),
        running=np.array([[-1, -1]]),
        running_obj=np.zeros((1, 2), dtype=int),
        time=np.array([0.0]),
    )
