"""The scripted ``approach`` skill and the vocabularies it lives in: optional registry skills
that a skill library's ``library.json`` enables, checkpoints that refuse another vocabulary,
the expert's use of it beside the last push, and its rest rules."""

import json
import os

import numpy as np
import pytest

from tandem.config import ConfigError
from tandem.expert.planner import (
    BI_PICK,
    BI_PUSH,
    BI_ROTATE,
    PUSH,
    ROTATE,
    ExpertConfig,
    Mode,
    Need,
    Start,
    approach_beside_push,
    expert_config,
    rest_rule,
)
from tandem.skills import approach, registry
from tandem.skills.bimanual import BiRotateConfig, BiRotateSpec
from tandem.task.library import SkillLibrary, library_optional, read_manifest
from tandem.util import REPO

BASE = tuple(n for n in registry.skills())


def test_optional_skill_is_off_until_enabled_and_keeps_the_other_ids():
    assert "approach" not in registry.skills()
    assert registry.active_id("approach") == -2
    ids = {n: registry.skill_id(n) for n in BASE}
    with registry.optional_enabled(("approach",)):
        assert registry.skills() == (*BASE, "approach")
        assert registry.count() == len(BASE) + 1
        assert registry.active_id("approach") == len(BASE)
        assert {n: registry.skill_id(n) for n in BASE} == ids
        assert not registry.bimanual_mask()[registry.skill_id("approach")]
        assert not registry.omega_used_mask()[registry.skill_id("approach")].any()
        assert registry.entry("approach").timeout_s == approach.TIMEOUT_S  # its own limit, not wait's
    assert registry.skills() == BASE
    with pytest.raises(ConfigError, match="accepted \\['approach'\\]"):
        registry.set_optional(["teleport"])


def test_checkpoints_refuse_another_vocabulary():
    registry.check_vocabulary(None, "old checkpoint")  # recorded before optional skills: the base
    registry.check_vocabulary(list(BASE), "x")
    with pytest.raises(ConfigError, match="trained on the skills .*approach.*--skills"):
        registry.check_vocabulary([*BASE, "approach"], "scheduler checkpoint 'c'")
    with registry.optional_enabled(("approach",)):
        with pytest.raises(ConfigError, match="scheduler checkpoint 'c' was trained on the skills"):
            registry.check_vocabulary(None, "scheduler checkpoint 'c'")
        registry.use_vocabulary(list(BASE), "demo file 'd'")  # a file's skills set the vocabulary
        assert registry.skills() == BASE


def _library_dir(tmp_path, manifest: str | None):
    root = tmp_path / "lib"
    root.mkdir()
    for name in registry.learned():
        os.symlink(REPO / "checkpoints" / "skills_neighbour" / name, root / name)
    if manifest is not None:
        (root / "library.json").write_text(manifest)
    return root


def test_a_library_manifest_sets_the_vocabulary_and_the_expert(tmp_path):
    root = _library_dir(
        tmp_path, json.dumps({"optional": ["approach"], "expert": {"sequential": {"rest_before_bimanual": "never"}}})
    )
    try:
        lib = SkillLibrary.load(root)
        assert "approach" in registry.skills()
        assert expert_config(Mode.SEQUENTIAL, lib).rest_before_bimanual == "never"
        assert expert_config(Mode.PARALLEL, lib).rest_before_bimanual is True
        assert expert_config(Mode.PARALLEL, lib).two_slots
        SkillLibrary.load(REPO / "checkpoints" / "skills_neighbour")  # no manifest: the base vocabulary
        assert registry.skills() == BASE
    finally:
        registry.set_optional(())


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "unreadable"),
        ('{"optional": ["approach"], "extras": 1}', "accepted an object with keys"),
        ('{"optional": ["teleport"]}', "teleport"),
        ('{"optional": "approach"}', "list of skill names"),
    ],
)
def test_a_bad_manifest_is_refused_by_name(tmp_path, text, match):
    root = _library_dir(tmp_path, text)
    with pytest.raises(ConfigError, match=match):
        library_optional(root)
    assert read_manifest(tmp_path) == {}  # a folder without one


def test_expert_fields_from_a_manifest_are_checked():
    class Lib:
        skills = {}
        manifest = {"expert": {"parallel": {"rest_before_bimanual": "other_box"}, "sequential": {"speed": 2}}}

    assert expert_config(Mode.PARALLEL, Lib()).rest_before_bimanual == "other_box"
    with pytest.raises(ConfigError, match="speed"):
        expert_config(Mode.SEQUENTIAL, Lib())


def test_approach_targets_beside_the_face_or_the_push_goal_and_fly_over_the_box():
    box = np.array([[0.3, 0.0, 0.07], [0.3, 0.0, 0.07]])
    size = np.array([[0.2, 0.3, 0.14], [0.2, 0.3, 0.14]])
    yaw = np.zeros(2)
    arm = np.array([0, 1])  # left at +y, right at -y
    face = 0.15 + 0.01 + approach.GAP
    pad = np.array([[0.3, face, 0.07], [0.3, -0.6, 0.3]])  # left ready, right far away
    pos, pyaw, ready = approach.targets(pad, box, yaw, size, arm)
    np.testing.assert_allclose(pos[0], [0.3, face, 0.07], atol=1e-9)
    assert ready.tolist() == [True, False]
    assert pos[1, 1] == pytest.approx(-face)
    assert pos[1, 2] == pytest.approx(0.07 + 0.07 + approach.CLEARANCE)  # away: above the box's top
    # Beside a push, at where the box is being pushed to, GAP_MOVING out.
    goal = np.array([[0.2, 0.0], [np.nan, np.nan]])
    pos, _, _ = approach.targets(pad, box, yaw, size, arm, goal)
    assert pos[0, 0] == pytest.approx(0.2)
    assert pos[0, 1] == pytest.approx(0.15 + 0.01 + approach.GAP_MOVING)


def test_the_expert_approaches_only_beside_the_push_of_the_last_box():
    with registry.optional_enabled(("approach",)):
        aid = registry.active_id("approach")
        free = np.array([True, True])
        idle = np.full(2, -1)
        push_left = [Start(PUSH, 0, 0, 0)]
        # The box the left arm starts pushing is the last to do: the right arm stands ready at it.
        out = approach_beside_push(push_left, [0], {0: Need(PUSH, 0)}, free, idle, np.zeros(2, int))
        assert out == [Start(aid, 0, 1)]
        # Another box still to do: no approach (the free arm stays for it).
        assert approach_beside_push(push_left, [0, 1], {0: Need(PUSH, 0), 1: None}, free, idle, np.zeros(2, int)) == []
        # A push already running on the right arm, box 1 the last: the free left arm approaches it.
        out = approach_beside_push([], [], {}, np.array([True, False]), np.array([-1, PUSH]), np.array([0, 1]))
        assert out == [Start(aid, 1, 0)]
        # A busy arm, or one given a skill already, does not approach; nor does one beside a
        # skill that is not a push (the right arm turning box 0, or running a push while free).
        busy = np.array([True, False])  # the right arm, which would approach, busy
        assert approach_beside_push(push_left, [0], {0: Need(PUSH, 0)}, busy, idle, np.zeros(2, int)) == []
        both = [*push_left, Start(ROTATE, 0, 1)]
        assert approach_beside_push(both, [0], {0: Need(PUSH, 0)}, free, idle, np.zeros(2, int)) == []
        turn = [Start(ROTATE, 0, 0)]
        assert approach_beside_push(turn, [0], {0: Need(ROTATE, 0)}, free, idle, np.zeros(2, int)) == []
        free_right = np.array([True, True])  # the right arm free: its last push has ended
        assert approach_beside_push([], [1], {}, free_right, np.array([-1, PUSH]), np.array([0, 1])) == []
        # the right arm's push starting: the free left arm approaches its box
        out = approach_beside_push([Start(PUSH, 0, 1)], [0], {0: Need(PUSH, 1)}, free, idle, np.zeros(2, int))
        assert out == [Start(aid, 0, 0)]


def test_rest_rules_before_a_bimanual_skill():
    far = np.array([True, False])  # the left pad is away after a push of box 0
    last, last_obj = np.array([PUSH, -1]), np.array([0, -1])
    assert rest_rule(True, True, far, last, last_obj)(0, BI_ROTATE)
    assert rest_rule(True, "any", far, last, last_obj)(1, BI_ROTATE)
    assert not rest_rule(True, "any", far, np.array([BI_ROTATE, -1]), last_obj)(0, BI_PUSH)  # pads on the faces
    assert not rest_rule(True, "other_box", far, last, last_obj)(0, BI_ROTATE)
    assert rest_rule(True, "other_box", far, last, last_obj)(1, BI_ROTATE)
    assert not rest_rule(True, "never", far, last, last_obj)(1, BI_ROTATE)
    assert not rest_rule(False, True, far, last, last_obj)(0, BI_ROTATE)  # one-slot libraries never rest so
    # after_push: a bi_rotate starts right after pushes, not after a lift (pads over the bin);
    # any other bimanual skill rests after a push, a lift or a bi_rotate that left a pad away.
    after_push = rest_rule(True, "after_push", far, last, last_obj)
    assert not after_push(0, BI_ROTATE) and after_push(0, BI_PUSH)
    assert rest_rule(True, "after_push", far, np.array([BI_PICK, BI_PICK]), last_obj)(1, BI_ROTATE)
    assert rest_rule(True, "after_push", far, np.array([BI_ROTATE, BI_ROTATE]), last_obj)(0, BI_PUSH)
    assert not rest_rule(True, "after_push", np.zeros(2, bool), np.array([BI_PICK, BI_PICK]), last_obj)(1, BI_ROTATE)
    # pads back at rest after pushes: nothing to rest for
    assert not rest_rule(True, "after_push", np.zeros(2, bool), np.array([PUSH, PUSH]), last_obj)(0, BI_PUSH)
    assert rest_rule(True, "never", far, last, last_obj)(0, BI_PUSH) is False
    with pytest.raises(ValueError, match="accepted"):
        rest_rule(True, "sometimes", far, last, last_obj)
    assert ExpertConfig().rest_before_bimanual is True
    with pytest.raises(ConfigError, match="rest_before_bimanual 'sometimes': accepted"):
        ExpertConfig(rest_before_bimanual="sometimes")  # refused when configured, not mid-episode


def test_bi_rotate_start_bank_goals_are_lifting_yaws():
    spec = BiRotateSpec(BiRotateConfig())
    rng = np.random.default_rng(0)
    goals = np.array([spec.goal(rng, np.array([0.2, 0.3, 0.14])) for _ in range(200)])
    assert goals.shape == (200, 1)
    assert np.abs(goals).max() <= BiRotateConfig().target_yaw
    assert spec.start_bank_prob == BiRotateConfig().start_bank_prob


def test_with_the_approach_library_the_expert_readies_the_idle_arm_and_turns_at_once():
    """One object, parallel expert: an approach runs beside the push, and where bi_rotate follows
    the push it starts the step the push ends (no rest between)."""
    from tandem.expert.planner import Expert
    from tandem.task.executor import Executor
    from tandem.task.layouts import task_layouts

    root = REPO / "checkpoints" / "candidates" / "skills_approach"
    try:
        lib = SkillLibrary.load(root)
        ex = Executor(lib, n_objects=1, num_envs=6, seed=3)
        res = ex.run(
            Expert(ex.scene, expert_config(Mode.PARALLEL, lib), seed=3), task_layouts(ex.scene, "validation", 0, 0, 6)
        )
    finally:
        registry.set_optional(())
    beside, direct = 0, 0
    for r in res:
        lanes = r.schedule
        for a in (0, 1):
            for s in lanes[a]:
                if s.skill == "push":
                    other = [t for t in lanes[1 - a] if t.start < s.end and t.end > s.start]
                    beside += any(t.skill == "approach" for t in other)
                    after = [t for t in lanes[a] if t.start == s.end]
                    direct += any(t.skill == "bi_rotate" for t in after)
    assert beside >= 1 and direct >= 1
    assert BI_ROTATE == registry.skill_id("bi_rotate")


def test_the_approach_schedulers_load_only_with_their_library():
    from tandem.scheduler.policy import LearnedScheduler

    ours = REPO / "checkpoints" / "candidates" / "scheduler_approach" / "ours"
    try:
        SkillLibrary.load(REPO / "checkpoints" / "candidates" / "skills_approach")
        model = LearnedScheduler.load(ours, name="ours").model
        assert model.n_skills == len(BASE) + 1
        SkillLibrary.load(REPO / "checkpoints" / "skills_neighbour")
        with pytest.raises(ConfigError, match="trained on the skills"):
            LearnedScheduler.load(ours, name="ours")
    finally:
        registry.set_optional(())


def test_a_skill_registered_after_an_optional_one_keeps_its_id_when_that_is_enabled():
    from tandem.skills.push import PushConfig, PushSpec

    class NudgeSpec(PushSpec):
        name = "nudge"

    with registry.registered(registry.Skill("nudge", ("x", "y"), "shared_xy", "#123456", PushConfig, NudgeSpec)):
        nudge = registry.skill_id("nudge")
        with registry.optional_enabled(("approach",)):
            assert registry.skill_id("nudge") == nudge
            assert registry.skills()[-1] == "approach"
