"""Every registered skill runs; grasp geometry; checkpoint loading refuses bad input."""

import json

import numpy as np
import pytest

from tandem.envs.box_pose import box_extent_along
from tandem.skills import registry
from tandem.skills.bimanual import grasp_state, grasp_targets
from tandem.skills.evaluate import summarise
from tandem.skills.policy import CheckpointError, SkillPolicy
from tandem.skills.rotate import distance_to_box
from tandem.skills.task import LEFT, RIGHT, View


@pytest.mark.parametrize("name", registry.names())
def test_every_skill_resets_and_steps(name):
    bimanual = registry.spec_class(name).bimanual
    for arm in [RIGHT] if bimanual else [LEFT, RIGHT]:
        task = registry.make_task(name, num_envs=3, seed=0, arm=arm)
        obs = task.reset(seed=1)
        assert obs.shape == (3, task.obs_dim) and obs.dtype == np.float32
        rng = np.random.default_rng(0)
        for _ in range(3):
            obs, rew, term, trunc, ex = task.step(rng.uniform(-1, 1, (3, task.action_dim)))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        assert ex["success"].dtype == bool and ex["first_success_step"].shape == (3,)
        assert any(k.startswith("r_") for k in ex) and "c_energy" in ex


def test_unknown_skill_is_refused_with_the_names():
    with pytest.raises(ValueError, match="accepted .*push"):
        registry.make_task("juggle")


def _view(targets_pos, box_yaw=0.0, size=(0.24, 0.3, 0.14)):
    n = targets_pos.shape[0]
    obs = {
        "box_size": np.tile(np.asarray(size), (n, 1))[:, None],
        "box_yaw": np.full((n, 1), box_yaw),
    }
    return View(obs=obs, omega=np.zeros((n, 1)), targets_pos=targets_pos, targets_yaw=np.zeros((n, 2)))


def test_grasp_targets_straddle_the_box_and_invert_to_the_grasp_state():
    from tandem.skills.bimanual import GraspConfig

    cfg = GraspConfig()
    start = np.array([[[0.2, 0.3, 0.1], [0.2, -0.3, 0.1]]])  # centre (0.2, 0, 0.1), yaw 0
    view = _view(start)
    c, yaw = grasp_state(view)
    np.testing.assert_allclose(c, [[0.2, 0.0, 0.1]])
    np.testing.assert_allclose(yaw, [0.0], atol=1e-12)
    action = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])  # turn, squeeze both pads fully
    pos, pad_yaw = grasp_targets(view, action, cfg)
    new_yaw = cfg.max_step_rad
    half = box_extent_along(view.obs["box_size"][:, 0], np.zeros(1), np.array([new_yaw + np.pi / 2]))[0]
    sep = np.linalg.norm(pos[0, 0] - pos[0, 1])
    assert sep == pytest.approx(2 * (half + 0.01 - cfg.max_depth))
    _, yaw2 = grasp_state(_view(pos))
    assert yaw2[0] == pytest.approx(new_yaw)
    np.testing.assert_allclose(pad_yaw[0], [new_yaw - np.pi / 2, new_yaw + np.pi / 2])


def test_box_extent_and_surface_distance():
    size = np.array([[0.2, 0.3, 0.1]])
    assert box_extent_along(size, np.zeros(1), np.zeros(1))[0] == pytest.approx(0.1)
    assert box_extent_along(size, np.zeros(1), np.array([np.pi / 2]))[0] == pytest.approx(0.15)
    d = distance_to_box(np.array([[0.3, 0.0, 0.05]]), np.zeros((1, 3)), np.zeros(1), size)
    assert d[0] == pytest.approx(0.2)
    d = distance_to_box(np.array([[0.0, 0.2, 0.0]]), np.zeros((1, 3)), np.array([np.pi / 2]), size)
    assert d[0] == pytest.approx(0.1)  # turned 90 deg: the 0.2 side now spans y
    assert distance_to_box(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), size)[0] == 0.0


def test_scripted_grasp_reaches_bi_pick_place_success():
    """The success condition is reachable: a hand-written squeeze-lift-carry-release does it."""
    n = 16
    task = registry.make_task("bi_pick_place", num_envs=n, seed=3)
    task.reset(seed=3)
    step = task.spec.cfg.grasp.max_step_m
    for _ in range(120):
        v = task.view()
        o = v.obs
        box, size = o["box_pos"][:, 0], o["box_size"][:, 0]
        c, gy = grasp_state(v)
        held = (o["pad_force"] > 8).all(1)
        aligned = (np.linalg.norm(c - box, axis=1) < 0.02) | held
        near = np.linalg.norm(box[:, :2] - v.omega[:, :2], axis=1) < 0.02
        lifted = box[:, 2] - size[:, 2] / 2 >= 0.12
        lift_z = size[:, 2] / 2 + 0.14
        tgt = np.where(aligned[:, None], c, box)
        tgt = np.where((held & ~lifted & ~near)[:, None], np.c_[c[:, :2], lift_z], tgt)
        tgt = np.where((held & lifted & ~near)[:, None], np.c_[v.omega[:, :2], lift_z], tgt)
        tgt = np.where((held & near)[:, None], v.omega[:, :3], tgt)
        a = np.zeros((n, 6))
        a[:, :3] = np.clip((tgt - c) / step, -1, 1)
        a[:, 3] = np.clip(
            ((np.where(held, v.omega[:, 3], o["box_yaw"][:, 0]) - gy + np.pi / 4) % (np.pi / 2) - np.pi / 4)
            / task.spec.cfg.grasp.max_step_rad,
            -1,
            1,
        )
        placed = near & (box[:, 2] - v.omega[:, 2] < 0.02)
        a[:, 4:] = np.where(placed | ~aligned, -1.0, 1.0)[:, None]
        _, _, _, _, ex = task.step(a)
    assert ex["ever_succeeded"].mean() >= 0.25
    assert not ex["physics_error"].any()


def test_skill_policy_loader_refuses_bad_checkpoints(tmp_path):
    from tandem.config import PPOConfig
    from tandem.skills.train import train

    with pytest.raises(CheckpointError, match="no policy.safetensors"):
        SkillPolicy.load(tmp_path / "nowhere")
    task = registry.make_task("push", num_envs=2, seed=0)
    train(
        task,
        PPOConfig(total_steps=16, n_steps=8, batch_size=16, n_epochs=1, net_arch=(8,)),
        tmp_path,
        config_dict={"skill": "push"},
    )
    pol = SkillPolicy.load(tmp_path, skill="push", obs_dim=task.obs_dim, action_dim=4)
    norm = json.loads((tmp_path / "obs_norm.json").read_text())
    a = pol.act(task.reset())
    assert a.shape == (2, 4) and (np.abs(a) <= 1).all()
    with pytest.raises(CheckpointError, match="is for skill 'push', not 'rotate'"):
        SkillPolicy.load(tmp_path, skill="rotate")
    with pytest.raises(CheckpointError, match="expects observations of size"):
        SkillPolicy.load(tmp_path, obs_dim=task.obs_dim + 1)
    (tmp_path / "policy.safetensors").write_bytes(b"not a tensor file")
    with pytest.raises(CheckpointError, match="corrupt"):
        SkillPolicy.load(tmp_path)
    (tmp_path / "obs_norm.json").write_text("{")
    with pytest.raises(CheckpointError, match="obs_norm.json is not valid JSON"):
        SkillPolicy.load(tmp_path)
    (tmp_path / "obs_norm.json").write_text(json.dumps({**norm, "var": [float("nan")] * len(norm["var"])}))
    with pytest.raises(CheckpointError, match="obs_norm.json holds a non-finite value"):
        SkillPolicy.load(tmp_path)


def test_summarise_counts_success_time_and_failures():
    recs = [
        {"arm": "left", "success": True, "time_to_success_s": 1.0, "failure": None},
        {"arm": "right", "success": True, "time_to_success_s": 2.0, "failure": None},
        {"arm": "right", "success": False, "time_to_success_s": None, "failure": "timeout"},
        {"arm": "right", "success": False, "time_to_success_s": None, "failure": "off_table"},
    ]
    s = summarise("push", recs)
    assert s["success_rate"] == 0.5 and s["mean_time_to_success_s"] == 1.5
    assert s["failures"] == {"timeout": 1, "dropped": 0, "off_table": 1, "physics_error": 0}
    assert s["success_rate_by_arm"] == {"left": 1.0, "right": 1 / 3}
    assert s["physics_errors"] == 0
    json.dumps(s)


def test_a_success_that_later_dropped_its_box_is_no_failure():
    from tandem.skills.evaluate import failure_label

    # an episode runs on after its first success; what happens then is not how it failed
    assert failure_label(True, physics_error=False, off_table=False, dropped=True) is None
    assert failure_label(True, physics_error=True, off_table=True, dropped=True) is None
    assert failure_label(False, physics_error=True, off_table=True, dropped=True) == "physics_error"
    assert failure_label(False, physics_error=False, off_table=True, dropped=True) == "off_table"
    assert failure_label(False, physics_error=False, off_table=False, dropped=True) == "dropped"
    assert failure_label(False, physics_error=False, off_table=False, dropped=False) == "timeout"
    # so the failure counts add up to the episodes that did not succeed; a fault is counted apart
    recs = [
        {"arm": "right", "success": True, "time_to_success_s": 1.0, "failure": None, "physics_error": True},
        {"arm": "right", "success": False, "time_to_success_s": None, "failure": "dropped", "physics_error": False},
    ]
    s = summarise("bi_push", recs)
    assert sum(s["failures"].values()) == 1 and s["physics_errors"] == 1


def _fresh_view(name: str, n: int, **changes):
    """A fresh task's view of skill ``name`` (n envs), its config changed by ``changes``."""
    import dataclasses

    from tandem.skills.train_command import TrainSkillArgs, skill_config

    cfg = dataclasses.replace(skill_config(TrainSkillArgs(name=name)), num_envs=n, **changes)
    task = registry.make_task(name, cfg, seed=0, num_envs=n)
    task.reset(seed=0)
    return task.spec, task.view()


def test_success_holds_within_the_thresholds_and_fails_just_beyond_them():
    """The paper's success test, 0.05 m and 0.1 rad, in each skill's score: push at 4 and 6 cm
    from its goal; rotate turned but 5 or 20 cm from its keep place (keep_tol 0.08); a lift at
    its target with the pads released, then still squeezing."""
    spec, v = _fresh_view("push", 2)
    v.obs["box_pos"][:, 0, :2] = v.omega + [[0.04, 0.0], [0.06, 0.0]]
    assert spec.score(v, np.zeros(2)).success.tolist() == [True, False]

    spec, v = _fresh_view("rotate", 2, keep_tol=0.08)
    v.obs["box_yaw"][:, 0] = v.omega[:, 0] + [0.09, 0.0]
    v.obs["box_pos"][:, 0, :2] = v.omega[:, 1:] + [[0.05, 0.0], [0.2, 0.0]]
    assert spec.score(v, np.zeros(2)).success.tolist() == [True, False]
    v.obs["box_yaw"][:, 0] = v.omega[:, 0] + 0.11
    v.obs["box_pos"][:, 0, :2] = v.omega[:, 1:]
    assert not spec.score(v, np.zeros(2)).success.any()

    spec, v = _fresh_view("bi_pick_place", 3)
    v.obs["box_pos"][:, 0] = v.omega[:, :3] + [[0.0, 0.04, 0.0], [0.0, 0.0, 0.0], [0.06, 0.0, 0.0]]
    v.obs["box_yaw"][:, 0] = v.omega[:, 3]
    v.obs["pad_force"][:] = [[0.5, 0.5], [5.0, 0.5], [0.5, 0.5]]  # the second still grips
    assert spec.score(v, np.zeros(3)).success.tolist() == [True, False, False]


def test_bi_pick_place_side_targets_lie_at_a_bin_side_and_leave_the_default_stream_alone():
    import dataclasses

    from tandem.config import ConfigError
    from tandem.skills.bimanual import SIDE_TARGET_BAND, BiPickPlaceConfig, BiPickPlaceSpec

    size = np.array([0.24, 0.2, 0.14])
    default = BiPickPlaceSpec(BiPickPlaceConfig())
    scene = default.cfg.env.scene
    # side_targets 0 draws exactly what the shipped stages drew: yaw, y across, x jitter.
    rng, ref = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(20):
        om = default.goal(rng, size)
        yaw = ref.uniform(-0.1, 0.1)
        y_max = scene.bin_slot_y(box_extent_along(size[None], np.array([yaw]), np.pi / 2)[0])
        y = ref.uniform(-y_max, y_max)
        x = scene.bin_center[0] + ref.uniform(-0.03, 0.03)
        np.testing.assert_allclose(om, [x, y, scene.bin_wall_thickness + 0.07, yaw])
    side = BiPickPlaceSpec(dataclasses.replace(BiPickPlaceConfig(), side_targets=1.0))
    rng = np.random.default_rng(0)
    ys, edges = [], []
    for _ in range(200):
        om = side.goal(rng, size)
        y_max = scene.bin_slot_y(box_extent_along(size[None], np.array([om[3]]), np.pi / 2)[0])
        ys.append(om[1])
        edges.append(y_max - abs(om[1]))
    assert (np.array(edges) >= -1e-12).all() and (np.array(edges) <= SIDE_TARGET_BAND).all()
    assert 60 < sum(y > 0 for y in ys) < 140  # both sides
    with pytest.raises(ConfigError, match="side_targets"):
        BiPickPlaceSpec(dataclasses.replace(BiPickPlaceConfig(), side_targets=1.5))


def test_eval_skill_reads_the_side_targets_a_checkpoint_was_trained_with(tmp_path):
    from tandem.skills.evaluate import trained_side_targets

    (tmp_path / "config.json").write_text(json.dumps({"skill_config": {"side_targets": 0.6}}))
    assert trained_side_targets(tmp_path) == 0.6
    (tmp_path / "config.json").write_text(json.dumps({"skill_config": {"target_yaw": 0.1}}))  # from before it
    assert trained_side_targets(tmp_path) == 0.0


def test_side_target_flags_set_the_field_and_are_refused_where_they_mean_nothing(tmp_path):
    import dataclasses

    from tandem.config import ConfigError
    from tandem.expert.planner import ExpertConfig
    from tandem.skills.bimanual import SIDE_TARGET_BAND, BiPickPlaceConfig, BiPickPlaceSpec
    from tandem.skills.evaluate import EvalSkillArgs, eval_config
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    assert SIDE_TARGET_BAND == ExpertConfig().bin_jitter  # where the task sets its boxes
    assert skill_config(TrainSkillArgs(name="bi_pick_place", side_targets=0.6)).side_targets == 0.6
    with pytest.raises(ConfigError, match="skills with one: bi_pick_place"):
        skill_config(TrainSkillArgs(name="push", side_targets=0.5))
    with pytest.raises(ConfigError, match="target_across"):
        BiPickPlaceSpec(dataclasses.replace(BiPickPlaceConfig(), side_targets=0.5, target_across=False))
    # eval-skill: the trained share, unless the command line sets one; rules checked on parse
    (tmp_path / "config.json").write_text(json.dumps({"skill_config": {"side_targets": 0.6}}))
    cfg, _ = eval_config(EvalSkillArgs(name="bi_pick_place", checkpoint=str(tmp_path), neighbour=False), tmp_path)
    assert cfg.side_targets == 0.6
    args = EvalSkillArgs(name="bi_pick_place", checkpoint=str(tmp_path), neighbour=False, side_targets=1.0)
    assert eval_config(args, tmp_path)[0].side_targets == 1.0
    args = EvalSkillArgs(name="bi_pick_place", neighbour=True, far_slot=1.0, standing=0.0)
    cfg, neighbour = eval_config(args, tmp_path)
    assert neighbour and (cfg.neighbour.far_slot, cfg.neighbour.standing) == (1.0, 0.0)
    with pytest.raises(ConfigError, match="neighbour variant only"):
        eval_config(EvalSkillArgs(name="bi_pick_place", neighbour=False, far_slot=1.0), tmp_path)
    with pytest.raises(ConfigError, match="only for bi_pick_place"):
        EvalSkillArgs(name="push", side_targets=0.5)
    with pytest.raises(ConfigError, match="a share in"):
        EvalSkillArgs(name="bi_pick_place", far_slot=1.5)
    (tmp_path / "config.json").write_text(json.dumps({"skill_config": {"side_targets": "most"}}))
    with pytest.raises(ConfigError, match="side_targets = 'most' is invalid"):
        eval_config(EvalSkillArgs(name="bi_pick_place", checkpoint=str(tmp_path), neighbour=False), tmp_path)
