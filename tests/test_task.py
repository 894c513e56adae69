"""Task metrics on hand-made cases; the executor's asynchronous timing and its rules."""

import numpy as np
import pytest

from tandem.config import SceneConfig
from tandem.envs.layout import sample_layout
from tandem.skills import registry
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.layouts import task_layout
from tandem.task.library import LoadedSkill, SkillLibrary
from tandem.task.metrics import (
    completion_progress,
    episode_duration,
    in_bin,
    object_stage,
    out_of_reach,
    placed_in_bin,
    skill_outcomes,
    task_success,
)

OMEGA_DIM, skill_id = registry.omega_dim(), registry.skill_id

SCENE = SceneConfig(n_boxes=2)


def test_stages_and_cp_on_hand_made_objects():
    size = np.array([[0.25, 0.25, 0.14]] * 4)
    pos = np.array(
        [
            [0.45, 0.30, 0.07],  # left-only: stage 0
            [0.25, 0.00, 0.07],  # shared, turned: stage 1
            [0.25, 0.00, 0.07],  # shared, aligned: stage 2
            [-0.30, 0.00, 0.09],  # in the bin: stage 3
        ]
    )
    yaw = np.array([0.0, 0.5, 0.05, 0.7])
    still, free = np.zeros((4, 3)), np.zeros((2, 4), dtype=bool)
    placed = placed_in_bin(pos, still, size, free, SCENE)
    assert placed.tolist() == [False, False, False, True]
    assert object_stage(pos, yaw, placed, SCENE).tolist() == [0, 1, 2, 3]
    assert in_bin(pos, size, SCENE).tolist() == [False, False, False, True]
    # A box held above the bin is not in it.
    assert not in_bin(np.array([[-0.30, 0.0, 0.30]]), size[:1], SCENE)[0]
    assert completion_progress(np.array([[3, 3], [2, 0], [0, 0]])).tolist() == [1.0, pytest.approx(1 / 3), 0.0]


def test_boxes_in_the_bin_or_off_the_table_are_out_of_reach():
    size = np.array([[0.25, 0.25, 0.14]] * 5)
    pos = np.array(
        [
            [0.25, 0.00, 0.07],  # on the table
            [-0.30, 0.00, 0.09],  # in the bin
            [-0.30, 0.00, 0.30],  # held above the bin: still to set down
            [0.25, 0.00, -0.30],  # fallen below the table top
            [0.25, SCENE.table_half_width + 0.05, 0.07],  # past the table's side edge
        ]
    )
    assert out_of_reach(pos, size, SCENE).tolist() == [False, True, False, True, True]
    # batched [n, K, ...] as the schedulers pass them
    assert out_of_reach(pos[None, :2], size[None, :2], SCENE).tolist() == [[False, True]]


def test_with_slots_a_box_at_either_staging_slot_is_reachable():
    """The far slot (x 0.51) lies beyond the shared region (x <= 0.40): in the slot task, where
    the skills work at the slots, a box there is reachable (CP's first stage), aligned or not;
    without ``slots`` (Table 1's scene) only the shared region counts."""
    far, near = SCENE.staging_slots[1], SCENE.staging_slots[0]
    pos = np.array(
        [
            [far[0], far[1], 0.07],  # at the far slot, aligned
            [far[0] + 0.05, 0.03, 0.07],  # within 0.08 of it, turned
            [far[0] + 0.07, 0.05, 0.07],  # 0.086 from it: not at it
            [near[0] - 0.04, 0.0, 0.07],  # pushed past the near slot, outside the region
        ]
    )
    yaw = np.array([0.0, 0.5, 0.0, 0.0])
    placed = np.zeros(4, dtype=bool)
    assert object_stage(pos, yaw, placed, SCENE).tolist() == [0, 0, 0, 0]
    assert object_stage(pos, yaw, placed, SCENE, slots=True).tolist() == [2, 1, 0, 2]


def test_the_executor_reports_slot_stages_in_cp_only_with_a_slot_library():
    """CP reads the slot stages where the library's push was trained for the slots; the stages
    that the single-arm demos' filter and hrl's reward read (``max_stage``) stay the region's."""
    from pathlib import Path

    root = Path(__file__).parents[1] / "checkpoints"
    slot, table1 = SkillLibrary.load(root / "skills_neighbour"), SkillLibrary.load(root / "skills")
    scene = SceneConfig(n_boxes=2)
    far = scene.staging_slots[1]
    lay = task_layout(scene, "validation", 0, 0)
    lay.pos[0, :2] = far  # the first box waits at the far slot from the start
    lay.yaw[0] = 0.0
    for library, stage in ((slot, 2), (table1, 0)):
        ex = Executor(library, n_objects=2, num_envs=1, seed=0)
        ex.begin([lay])
        assert ex.slot_stages == (library is slot)
        assert ex.cp_stage[0, 0] == stage and ex.max_stage[0, 0] == 0
        ex.step()  # nothing runs: the box stays where it stands
        assert ex.cp_stage[0, 0] == stage and ex.max_stage[0, 0] == 0
        other = int(ex.cp_stage[0, 1])
        assert ex.finish()[0].cp == pytest.approx((stage + other) / 6)  # CP reads cp_stage
        moved = task_layout(scene, "validation", 0, 0)  # the same layout, the box where it was drawn
        ex.restart(np.array([0]), [moved])
        assert ex.cp_stage[0, 0] == ex.max_stage[0, 0]  # a new episode's stages start afresh


def test_a_box_inside_the_bin_is_placed_only_at_rest_and_released():
    """Stage 3 is the task's success for one box: inside and set down, at rest, no paddle on it."""
    size = np.array([[0.25, 0.25, 0.14]])
    pos = np.array([[-0.30, 0.00, 0.09]])  # inside the walls, bottom below the set-down height
    still, free = np.zeros((1, 3)), np.zeros((2, 1), dtype=bool)
    moving = np.array([[0.0, 0.0, -0.2]])
    held = np.array([[True], [False]])  # the left paddle still touches it
    assert in_bin(pos, size, SCENE)[0]  # the geometric test (observation, rule 3) holds for all
    assert placed_in_bin(pos, still, size, free, SCENE)[0]
    assert not placed_in_bin(pos, moving, size, free, SCENE)[0]
    assert not placed_in_bin(pos, still, size, held, SCENE)[0]
    assert not placed_in_bin(pos, still, size, held[::-1], SCENE)[0]  # either arm
    for vel, contact in ((still, free), (moving, free), (still, held)):
        placed = placed_in_bin(pos, vel, size, contact, SCENE)
        stage = object_stage(pos, np.zeros(1), placed, SCENE)
        # CP and SR agree on the box: stage 3 exactly when the task counts it done.
        assert (stage[0] == 3) == bool(task_success(placed))
    # One paddle on box 1 does not hold box 0.
    two = np.array([[-0.30, -0.15, 0.09], [-0.30, 0.15, 0.09]])
    placed = placed_in_bin(
        two, np.zeros((2, 3)), np.tile(size, (2, 1)), np.array([[False, True], [False, False]]), SCENE
    )
    assert placed.tolist() == [True, False] and not task_success(placed)


def test_success_needs_every_object_in_the_bin_and_at_rest():
    size = np.array([[[0.25, 0.25, 0.14], [0.2, 0.2, 0.12]]])
    pos = np.array([[[-0.30, 0.05, 0.09], [-0.28, -0.08, 0.08]]])
    still = np.zeros((1, 2, 3))
    free = np.zeros((1, 2, 2), dtype=bool)

    def success(p, v):
        return task_success(placed_in_bin(p, v, size, free, SCENE))[0]

    assert success(pos, still)
    moving = still.copy()
    moving[0, 1, 2] = -0.3
    assert not success(pos, moving)
    pos2 = pos.copy()
    pos2[0, 1] = [0.25, 0.0, 0.06]
    assert not success(pos2, still)
    np.testing.assert_allclose(episode_duration(np.array([6.2, np.nan, 12.0]), 10.0), [6.2, 10.0, 10.0])


def test_layout_splits_are_reproducible_and_disjoint():
    a = task_layout(SCENE, "train", 0, 5)
    b = task_layout(SCENE, "train", 0, 5)
    c = task_layout(SCENE, "eval", 0, 5)
    np.testing.assert_array_equal(a.pos, b.pos)
    assert not np.allclose(a.pos, c.pos)
    with pytest.raises(ValueError, match="accepted"):
        task_layout(SCENE, "test", 0, 0)


class _Zero:
    def __init__(self, dim):
        self.dim = dim

    def act(self, feats):
        return np.zeros((feats.shape[0], self.dim))


def _library(timeouts):
    skills = {}
    for name, t in timeouts.items():
        cfg = registry.default_config(name)
        dim = 6 if registry.spec_class(name).bimanual else 4
        skills[name] = LoadedSkill(name, registry.spec_class(name)(cfg), _Zero(dim), t)
    return SkillLibrary(skills)


class _Script:
    """Scheduler that replays per-call choices (or a function of the time) and records its calls."""

    def __init__(self, choices):
        self.choices = choices if callable(choices) else list(choices)
        self.calls = []

    def reset(self, env_ids, layouts):
        pass

    def decide(self, req):
        t = float(req.time[0])
        self.calls.append((t, req.free[0].copy()))
        if callable(self.choices):
            skill, obj = self.choices(t)
        else:
            skill, obj = self.choices.pop(0) if self.choices else ((0, 0), (0, 0))
        n = req.env_ids.size
        omega = np.zeros((n, 2, OMEGA_DIM))
        omega[:, :, :2] = [0.25, 0.0]
        return Decision(skill=np.tile(skill, (n, 1)), obj=np.tile(obj, (n, 1)), omega=omega)


def _far_layout():
    """One box far from both arms' paths, so zero-action skills never succeed by chance."""
    scene = SceneConfig(n_boxes=1)
    lay = sample_layout(np.random.default_rng(0), scene, regions=("left_only",))
    lay.yaw[:] = 0.6
    return lay


def test_parallel_skills_end_independently_and_only_the_free_arm_replans():
    push, rotate = skill_id("push"), skill_id("rotate")
    lib = _library({"push": 1.0, "rotate": 2.0})
    sched = _Script([((push, rotate), (0, 0)), ((rotate, 0), (0, 0))])
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=3.0)
    res = ex.run(sched, [_far_layout()])[0]
    (t0, f0), (t1, f1) = sched.calls[:2]
    assert t0 == 0.0 and f0.tolist() == [True, True]
    assert t1 == pytest.approx(1.0) and f1.tolist() == [True, False]  # right arm still rotating
    left, right = res.schedule
    assert (left[0].skill, left[0].start, left[0].end, left[0].outcome) == ("push", 0.0, pytest.approx(1.0), "timeout")
    assert (right[0].skill, right[0].end) == ("rotate", pytest.approx(2.0))
    assert left[1].skill == "rotate" and left[1].start == pytest.approx(1.0)
    assert not res.success and res.ed == 3.0


def test_a_skill_run_records_how_far_it_moved_the_boxes_it_was_not_run_on():
    """``Segment.others_moved``: the idle box's shift during a learned skill's run; None for a
    wait, for a box the other arm works on, and with one box."""
    from tandem.skills.neighbour import set_box_pose

    push, wait_ = skill_id("push"), registry.wait_id()
    lib = _library({"push": 1.0})
    two = sample_layout(np.random.default_rng(0), SceneConfig(n_boxes=2), regions=("left_only", "right_only"))

    def nudge(ex):  # box 1 slides 5 cm in x once, a while into the run
        if ex.step_index == 5:
            pos = ex.env.observe()["box_pos"][:, 1].copy()
            pos[:, 0] += 0.05
            set_box_pose(ex.env, np.arange(1), 1, pos, ex.env.backend.qpos[:1, ex.env.idx.box_qpos[1] + 3 :][:, :4])

    ex = Executor(lib, n_objects=2, num_envs=1, time_limit=1.0)
    res = ex.run(_Script([((push, wait_), (0, 0))]), [two], on_step=nudge)[0]
    left, right = res.schedule
    assert left[0].skill == "push" and left[0].others_moved == pytest.approx(0.05, abs=5e-3)
    assert right[0].skill == "wait" and right[0].others_moved is None
    # Unnudged, the idle box stands still under a zero-action push.
    res = Executor(lib, n_objects=2, num_envs=1, time_limit=1.0).run(_Script([((push, wait_), (0, 0))]), [two])[0]
    assert res.schedule[0][0].others_moved < 0.005
    # Both arms push, each its own box: neither run has an idle box to keep still.
    res = Executor(lib, n_objects=2, num_envs=1, time_limit=1.0).run(_Script([((push, push), (0, 1))]), [two])[0]
    assert [lane[0].others_moved for lane in res.schedule] == [None, None]
    res = Executor(lib, n_objects=1, num_envs=1, time_limit=1.0).run(
        _Script([((push, wait_), (0, 0))]), [_far_layout()]
    )
    assert res[0].schedule[0][0].others_moved is None


def test_a_bimanual_choice_for_one_free_arm_becomes_a_wait_that_the_other_arm_preempts():
    push, bi = skill_id("push"), skill_id("bi_rotate")
    lib = _library({"push": 1.0, "bi_rotate": 2.0})
    # Both arms free: left pushes, right chooses a bimanual skill alone -> right waits.
    sched = _Script(lambda t: ((push, bi), (0, 0)) if t == 0 else ((bi, bi), (0, 0)) if t >= 1.0 else ((0, 0), (0, 0)))
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=2.0)
    res = ex.run(sched, [_far_layout()])[0]
    left, right = res.schedule
    # The right arm waits (its wait re-plans at 0.5 s into another wait; back-to-back waits
    # merge into one segment); the left push ending at 1.0 s cuts it short ...
    assert right[0].skill == "wait" and right[0].outcome == "preempted" and right[0].end == pytest.approx(1.0)
    # ... then both arms are free and agree on bi_rotate.
    bis = [s for s in left if s.skill == "bi_rotate"]
    assert bis and bis[0].start == pytest.approx(1.0)
    assert right[1].skill == "bi_rotate" and right[1].start == pytest.approx(1.0)


def test_choices_on_missing_objects_or_unknown_skills_wait():
    push = skill_id("push")
    lib = _library({"push": 1.0})
    sched = _Script([((push, 99), (5, 0))])
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=0.5)
    res = ex.run(sched, [_far_layout()])[0]
    assert res.schedule[0][0].skill == "wait" and res.schedule[1][0].skill == "wait"


def test_a_waiting_pad_below_rest_rises_and_backs_out_before_returning():
    lib = _library({"push": 1.0})
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=0.5)
    ex.run(_Script([((0, 0), (0, 0))]), [_far_layout()])
    obs = ex.env.observe()
    low = {k: v.copy() for k, v in obs.items()}
    low["ee_pos"] = ex.rest_pos.copy()
    low["ee_pos"][0, :, 2] -= 0.2  # both pads 0.2 m under rest, beside a box say
    low["ee_pos"][0, :, 0] += 0.2
    target, _ = ex._wait_targets(low)
    # up to rest height, straight above, and out towards its own arm (left +y, right -y)
    np.testing.assert_allclose(target[0, :, 2], ex.rest_pos[0, :, 2])
    np.testing.assert_allclose(target[0, :, 0], low["ee_pos"][0, :, 0])
    assert target[0, 0, 1] > low["ee_pos"][0, 0, 1] and target[0, 1, 1] < low["ee_pos"][0, 1, 1]
    high, _ = ex._wait_targets(obs | {"ee_pos": ex.rest_pos + np.array([0.1, 0.0, 0.0])})
    np.testing.assert_allclose(high, ex.rest_pos)  # at rest height: straight back to rest


def _expert_request(box_pos, box_yaw, size=(0.24, 0.24, 0.14), time=0.0):
    from tandem.envs.batched import HOME  # noqa: F401  (the rest pose is read from ee_pos at t=0)
    from tandem.task.contracts import DecisionRequest

    k = len(box_pos)
    obs = {
        "box_pos": np.array([box_pos], dtype=float),
        "box_yaw": np.array([box_yaw], dtype=float),
        "box_size": np.tile(np.array(size, dtype=float), (1, k, 1)),
        "box_quat": np.tile(np.array([1.0, 0, 0, 0]), (1, k, 1)),
        "box_linvel": np.zeros((1, k, 3)),
        "ee_pos": np.array([[[0.0, 0.137, 0.28], [0.0, -0.137, 0.28]]]),
    }
    return DecisionRequest(
        np.array([0]),
        np.array([[True, True]]),
        np.zeros((1, 10, 77)),
        obs,
        np.array([time]),
        np.full((1, 2), -1),
        np.zeros((1, 2), dtype=np.int64),
    )


def test_expert_slides_a_box_clear_of_a_neighbour_before_turning_it():
    from tandem.expert.planner import Expert

    scene = SceneConfig(n_boxes=2)
    ex = Expert(scene, seed=0)
    lay = _far_layout()
    ex.reset(np.array([0]), [lay])
    # box 0 in the shared region needing a turn; box 1 waits in the left-only region right
    # beside its left grasp face: the left pad has no room
    req = _expert_request([[0.34, 0.0, 0.07], [0.36, 0.25, 0.07]], [0.5, 0.0])
    ex.styles[0].order = np.array([0, 1])
    dec = ex.decide(req)
    assert dec.skill[0].tolist() == [skill_id("bi_push")] * 2 and dec.obj[0].tolist() == [0, 0]
    # the goal is the shared region's inner end, away from the waiting box
    assert dec.omega[0, 0, 0] <= scene.shared.x[0] + ex.cfg.push_margin
    # with the neighbour far away the box is turned at once
    req = _expert_request([[0.20, 0.0, 0.07], [0.36, 0.40, 0.07]], [0.5, 0.0])
    assert ex.decide(req).skill[0].tolist() == [skill_id("bi_rotate")] * 2


def test_expert_tries_another_skill_after_two_that_fell_short():
    from tandem.expert.planner import Expert

    scene = SceneConfig(n_boxes=1)
    ex = Expert(scene, seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    req = _expert_request([[0.25, 0.0, 0.07]], [0.5])
    got = [tuple(ex.decide(req).skill[0]) for _ in range(6)]
    bi, rot = skill_id("bi_rotate"), skill_id("rotate")
    assert got[:2] == [(bi, bi), (bi, bi)]
    # then the right arm turns it alone
    assert got[2] == got[3] == (0, rot)
    # and once both fell short twice, they take turns
    assert got[4:] == [(bi, bi), (0, rot)]


def test_expert_rest_wait_is_timed_from_when_the_arm_last_started_waiting():
    from tandem.expert.planner import MAX_REST_S, Expert

    ex = Expert(SceneConfig(n_boxes=1), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    ex.decide(_expert_request([[0.25, 0.0, 0.07]], [0.0]))  # t = 0: the pads' rest pose
    far_pads = np.array([[[0.30, 0.10, 0.12], [0.30, -0.10, 0.12]]])

    def decide(yaw, t):
        req = _expert_request([[0.25, 0.0, 0.07]], [yaw], time=t)
        req.obs["ee_pos"] = far_pads
        return tuple(ex.decide(req).skill[0])

    wait, bi_rot, bi_pick = skill_id("wait"), skill_id("bi_rotate"), skill_id("bi_pick_place")
    assert decide(0.0, 1.0) == (wait, wait)  # aligned, pads away: back to rest first
    assert decide(0.5, 2.0) == (bi_rot, bi_rot)  # turned by both arms: no rest needed
    t = 2.0 + MAX_REST_S
    assert decide(0.0, t) == (wait, wait)  # a new wait, not one left over from t = 1
    assert decide(0.0, t + MAX_REST_S) == (bi_pick, bi_pick)  # waited long enough


def test_expert_pushes_no_box_in_while_another_sits_just_outside_the_shared_region():
    from tandem.expert.planner import Expert, ExpertConfig

    ex = Expert(SceneConfig(n_boxes=2), ExpertConfig(prealign=0.0), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    ex.styles[0].order = np.array([1, 0])  # box 1 (right-only region) comes first
    # box 0 was left just outside the shared region (by a turn, say): both arms slide it back
    # in before the right arm pushes box 1 in beside it
    req = _expert_request([[0.20, 0.19, 0.07], [0.40, -0.30, 0.07]], [0.0, 0.0])
    dec = ex.decide(req)
    assert dec.skill[0].tolist() == [skill_id("bi_push")] * 2 and dec.obj[0].tolist() == [0, 0]


def test_expert_pre_aligns_only_beside_a_push():
    from tandem.expert.planner import Expert, ExpertConfig

    ex = Expert(SceneConfig(n_boxes=2), ExpertConfig(prealign=1.0), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    ex.styles[0].order = np.array([0, 1])
    bi_rot, rot, push = (skill_id(n) for n in ("bi_rotate", "rotate", "push"))
    # box 0 waits unaligned in the right-only region, box 1 sits unaligned in the shared one:
    # no push is going on, so both arms turn box 1 rather than the right arm turning box 0
    dec = ex.decide(_expert_request([[0.44, -0.34, 0.07], [0.16, 0.05, 0.07]], [0.5, 0.5]))
    assert dec.skill[0].tolist() == [bi_rot, bi_rot] and dec.obj[0].tolist() == [1, 1]
    # box 1 in the left-only region instead: the left arm pushes it in while the right arm
    # turns box 0 in its own region
    ex.styles[0].order = np.array([1, 0])
    dec = ex.decide(_expert_request([[0.40, -0.30, 0.07], [0.40, 0.30, 0.07]], [0.5, 0.5]))
    assert dec.skill[0].tolist() == [push, rot] and dec.obj[0].tolist() == [1, 0]


def test_single_arm_expert_leaves_a_box_only_the_left_arm_reaches():
    from tandem.expert.planner import Expert, ExpertConfig, Mode

    ex = Expert(SceneConfig(n_boxes=2), ExpertConfig(mode=Mode.SINGLE_ARM), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    ex.styles[0].order = np.array([0, 1])
    # box 0 just outside the shared region on the left, beyond the right arm's reach: the
    # right arm pushes box 1 in from its own region
    dec = ex.decide(_expert_request([[0.20, 0.19, 0.07], [0.40, -0.30, 0.07]], [0.0, 0.0]))
    assert dec.skill[0].tolist() == [skill_id("wait"), skill_id("push")] and dec.obj[0, 1] == 1


def test_expert_counts_a_box_as_crowded_only_in_a_pads_lane():
    from tandem.expert.planner import Expert

    ex = Expert(SceneConfig(n_boxes=2), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    inside = np.array([False, False])

    def crowded(other):
        req = _expert_request([[0.25, 0.0, 0.07], other], [0.0, 0.0])
        return ex._crowded(req.obs, 0, 0, inside)

    assert crowded([0.25, 0.30, 0.07])  # 6 cm beside the left grasp face: no room for a pad
    assert not crowded([0.45, 0.28, 0.07])  # as close across y, but off the pad's lane
    assert not crowded([0.25, 0.40, 0.07])  # in the lane, with room to spare


def _two_box_layout(box0_in_bin: bool = False):
    """Two boxes far from both arms' paths (left-only region); box 0 optionally set in the bin."""
    scene = SceneConfig(n_boxes=2)
    lay = sample_layout(np.random.default_rng(1), scene, regions=("left_only", "right_only"))
    lay.yaw[:] = 0.6
    if box0_in_bin:
        bx, by = scene.bin_center
        lay.pos[0] = [bx, by - 0.15, scene.bin_wall_thickness + lay.size[0, 2] / 2]
    return lay


def _first_skills(res):
    return res.schedule[0][0].skill, res.schedule[1][0].skill


@pytest.mark.parametrize(
    ("skills", "objs", "started"),
    [
        (("bi_rotate", "bi_rotate"), (0, 1), False),  # rule 2: the same skill on different objects
        (("bi_rotate", "bi_push"), (1, 1), False),  # rule 2: different bimanual skills
        (("bi_rotate", "bi_rotate"), (1, 1), True),  # agreement: it starts
    ],
)
def test_rule_2_a_bimanual_skill_needs_both_arms_on_the_same_skill_and_object(skills, objs, started):
    lib = _library({"bi_rotate": 2.0, "bi_push": 2.0})
    sched = _Script([(tuple(skill_id(s) for s in skills), objs)])
    ex = Executor(lib, n_objects=2, num_envs=1, time_limit=0.3)
    res = ex.run(sched, [_two_box_layout()])[0]
    assert _first_skills(res) == (skills if started else ("wait", "wait"))
    if started:
        assert res.schedule[0][0].obj == res.schedule[1][0].obj == 1


def test_rule_3_a_skill_on_a_box_already_in_the_bin_becomes_wait():
    push, rotate, bi_rot = skill_id("push"), skill_id("rotate"), skill_id("bi_rotate")
    lib = _library({"push": 2.0, "rotate": 2.0, "bi_rotate": 2.0})
    lay = _two_box_layout(box0_in_bin=True)
    # left: push box 0 (in the bin) -> wait; right: rotate box 1 (on the table) -> runs
    ex = Executor(lib, n_objects=2, num_envs=1, time_limit=0.3)
    res = ex.run(_Script([((push, rotate), (0, 1))]), [lay])[0]
    assert _first_skills(res) == ("wait", "rotate")
    # and a bimanual skill on it: both arms wait
    ex = Executor(lib, n_objects=2, num_envs=1, time_limit=0.3)
    res = ex.run(_Script([((bi_rot, bi_rot), (0, 0))]), [lay])[0]
    assert _first_skills(res) == ("wait", "wait")


def test_rule_4_a_wait_asks_again_after_wait_s():
    from tandem.task.executor import WAIT_S

    lib = _library({"push": 1.0})
    sched = _Script(lambda t: ((0, 0), (0, 0)))
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=1.6)
    res = ex.run(sched, [_far_layout()])[0]
    times = [t for t, _ in sched.calls]
    assert times == pytest.approx([0.0, WAIT_S, 2 * WAIT_S, 3 * WAIT_S])
    assert all(f.tolist() == [True, True] for _, f in sched.calls)
    # back-to-back waits of one arm merge into one segment
    assert [(s.skill, s.start, s.end) for s in res.schedule[0]] == [("wait", 0.0, pytest.approx(1.6))]


def test_rule_4_a_wait_ends_when_the_other_arms_skill_ends():
    from tandem.task.executor import WAIT_S

    push = skill_id("push")
    lib = _library({"push": 0.7})
    # left pushes (its timeout, 0.7 s, is not a multiple of WAIT_S), right waits
    sched = _Script(lambda t: ((push, 0), (0, 0)) if t == 0 else ((0, 0), (0, 0)))
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=0.9)
    res = ex.run(sched, [_far_layout()])[0]
    times = [t for t, _ in sched.calls]
    assert times[:3] == pytest.approx([0.0, WAIT_S, 0.7])  # the right wait re-plans at 0.5 s, then is cut short
    assert sched.calls[1][1].tolist() == [False, True] and sched.calls[2][1].tolist() == [True, True]
    assert res.schedule[0][0].end == pytest.approx(0.7) and res.schedule[1][0].skill == "wait"


def test_the_executor_records_decisions_segments_and_low_level_steps():
    """What demonstrations are made of: each decision's step, history, free arms and labels;
    each segment's omega; task observations every ``low_level_every`` steps; scheduler resets."""
    from tandem.task.observation import task_obs_dim

    TASK_OBS_DIM = task_obs_dim()

    push, rotate = skill_id("push"), skill_id("rotate")
    lib = _library({"push": 0.5, "rotate": 0.5})

    class Recording(_Script):
        def reset(self, env_ids, layouts):
            self.resets = (env_ids.tolist(), layouts)

    sched = Recording([((push, rotate), (0, 0))])
    ex = Executor(lib, n_objects=1, num_envs=1, time_limit=1.0, low_level_every=4)
    lay = _far_layout()
    res = ex.run(sched, [lay], record_decisions=True)[0]
    assert sched.resets == ([0], [lay])
    first = res.decisions[0]
    assert set(first) == {"step", "history", "free", "skill", "obj", "omega"} and first["step"] == 0
    assert first["history"].shape == (10, TASK_OBS_DIM) and first["free"].tolist() == [True, True]
    assert first["skill"].tolist() == [push, rotate] and first["obj"].tolist() == [0, 0]
    np.testing.assert_allclose(first["omega"][0], [0.25, 0.0, 0.0, 0.0])  # push: the goal (x, y)
    # rotate anchors its stay-in-place term at the box's position when it starts
    np.testing.assert_allclose(first["omega"][1, 1:3], lay.pos[0, :2], atol=1e-3)
    assert [d["step"] for d in res.decisions] == [0, 10]  # both skills time out at 0.5 s together
    left, right = res.schedule
    assert left[0].omega == [0.25, 0.0] and right[0].omega == [0.25]  # the dims each skill reads
    assert res.low_level.shape == (5, TASK_OBS_DIM)  # steps 0, 4, 8, 12, 16 of 20


def test_slot_expert_pushes_at_once_and_slides_a_box_back_beside_one_in_the_far_slot():
    from tandem.expert.planner import Expert, ExpertConfig

    ex = Expert(SceneConfig(n_boxes=2), ExpertConfig(prealign=0.0, two_slots=True), seed=0)
    ex.reset(np.array([0]), [_far_layout()])
    ex.styles[0].order = np.array([0, 1])  # box 0 first: the slots order them by x instead
    push, bi_push = skill_id("push"), skill_id("bi_push")
    # one box in each one-arm region: both arms push at once, the box nearer the bin (the
    # right one here) into the near slot, the other into the far one
    dec = ex.decide(_expert_request([[0.46, 0.30, 0.07], [0.36, -0.30, 0.07]], [0.0, 0.0]))
    assert dec.skill[0].tolist() == [push, push] and dec.obj[0].tolist() == [0, 1]
    near, far = (np.asarray(s) for s in SceneConfig().staging_slots)
    assert np.linalg.norm(dec.omega[0, 1, :2] - near) <= 0.03 and np.linalg.norm(dec.omega[0, 0, :2] - far) <= 0.03
    # box 0 was left just outside the near slot, box 1 stands in the far one: both arms slide
    # box 0 back (the far box neither blocks that nor is lifted first)
    ex.reset(np.array([0]), [_far_layout()])
    ex.styles[0].order = np.array([1, 0])  # the far box first
    dec = ex.decide(_expert_request([[0.056, -0.041, 0.07], [0.56, 0.01, 0.07]], [0.0, 0.0]))
    assert dec.skill[0].tolist() == [bi_push, bi_push] and dec.obj[0].tolist() == [0, 0]


def test_time_budget_splits_an_episode_by_what_the_arms_do():
    """Two one-arm skills at once, one beside an idle (waiting) arm, a bimanual skill (in both
    lanes), both idle: the four spans sum to ED; time after ED does not count."""
    from tandem.task.metrics import time_budget

    left = [("push", 0.0, 2.0), ("wait", 2.0, 3.0), ("bi_rotate", 3.0, 4.0), ("push", 4.5, 9.0)]
    right = [("rotate", 1.0, 2.5), ("bi_rotate", 3.0, 4.0), ("wait", 4.0, 6.0)]
    b = time_budget([left, right], 6.0, {"bi_rotate"})
    assert b == pytest.approx(
        {
            "two one-arm skills": 1.0,  # 1-2
            "one-arm skill, other arm idle": 3.0,  # 0-1, 2-2.5, 4.5-6
            "bimanual skill": 1.0,  # 3-4
            "both arms idle": 1.0,  # 2.5-3, 4-4.5
        }
    )


def test_skill_outcomes_count_a_bimanual_run_once_and_no_waits():
    left = [("push", 0.0, "timeout"), ("wait", 4.0, "timeout"), ("bi_rotate", 4.5, "success"), ("push", 5.0, "success")]
    right = [("push", 0.0, "success"), ("bi_rotate", 4.5, "success"), ("bi_pick_place", 6.0, "dropped")]
    assert skill_outcomes([left, right], {"bi_rotate", "bi_pick_place"}) == {
        "push": {"timeout": 1, "success": 2},  # two pushes at once are two runs
        "bi_rotate": {"success": 1},
        "bi_pick_place": {"dropped": 1},
    }
