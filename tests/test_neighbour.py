"""Skills that see their neighbour: off is today's task; on, the neighbour's starts, features,
mirroring, scripted motion, penalty, flags and evaluation."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tandem.config import ConfigError, PhysicsConfig, PPOConfig
from tandem.envs.layout import half_diagonal
from tandem.sim import constants as C
from tandem.sim.scene import build_model
from tandem.skills import registry
from tandem.skills.base import mirror_observation
from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill, summarise
from tandem.skills.neighbour import (
    ABSENT,
    MOVER_REGION,
    MOVING,
    NEIGHBOUR,
    STANDING,
    WAITING,
    NeighbourConfig,
    bimanual_start,
    neighbour_feature_dim,
    neighbour_terms,
    neighbour_variant,
    point_rect_distance,
    set_box_pose,
    yaw_quat,
)
from tandem.skills.task import LEFT, RIGHT

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "skills"
ARMS = [
    (name, arm)
    for name in registry.names()
    for arm in ([RIGHT] if registry.spec_class(name).bimanual else [LEFT, RIGHT])
]

TODAY = {
    ("bi_pick_place", 1): (71, "04513938814dabe5"),
    ("bi_push", 1): (67, "db4070d9ad7993e0"),
    ("bi_rotate", 1): (65, "09f4c892f65f4e2e"),
    ("push", 0): (46, "bd5f70e9253d4081"),
    ("push", 1): (46, "230f6e0deea3d4c7"),
    ("rotate", 0): (40, "468ec358005f8b68"),
    ("rotate", 1): (40, "c7fcb559073e310e"),
}
"""(obs_dim, digest of the start features, omegas and layouts) of seeded default tasks,
computed at f064b9f, before the neighbour variant existed."""


def _on(name: str, **neighbour):
    cfg = neighbour_variant(registry.default_config(name), name)
    return dataclasses.replace(cfg, neighbour=dataclasses.replace(cfg.neighbour, **neighbour))


def _start_digest(task) -> str:
    feats = task.reset(seed=5)
    h = hashlib.sha256()
    for arr in (feats.astype(np.float64), task.omega):
        h.update(np.round(arr, 5).tobytes())
    for lay in task.env.layouts:
        for arr in (lay.pos, lay.yaw, lay.size, lay.mass, lay.friction):
            h.update(np.round(arr, 9).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("name,arm", ARMS)
def test_off_by_default_gives_todays_starts_and_features(name, arm):
    assert not registry.default_config(name).neighbour.enabled
    task = registry.make_task(name, num_envs=6, seed=3, arm=arm)
    assert (task.obs_dim, _start_digest(task)) == TODAY[(name, arm)]
    assert task.neighbour is None and task.env.n_boxes == 1
    _, _, _, _, ex = task.step(np.zeros((6, task.action_dim)))
    assert not any(k.startswith(("neighbour", "c_neighbour")) for k in ex)
    norm = SHIPPED / name / "obs_norm.json"
    if norm.is_file():  # the shipped policy still fits
        assert len(json.loads(norm.read_text())["mean"]) == task.obs_dim


@pytest.mark.parametrize("name,arm", ARMS)
def test_features_with_a_neighbour(name, arm):
    bimanual = registry.spec_class(name).bimanual
    off = registry.make_task(name, num_envs=2, seed=0, arm=arm).obs_dim
    task = registry.make_task(name, _on(name), num_envs=8, seed=2, arm=arm)
    feats = task.reset(seed=2)
    width = neighbour_feature_dim(2 if bimanual else 1)
    assert task.env.n_boxes == 2 and task.obs_dim == off + width == feats.shape[1]
    block = feats[:, off:]
    view = task.view()
    present = task.neighbour.mode != ABSENT
    assert present.any() and (~present).any()
    np.testing.assert_array_equal(block[:, 0], present)
    assert (block[~present] == 0).all()
    o = view.obs
    nb, box = o["box_pos"][:, NEIGHBOUR], o["box_pos"][:, 0]
    pads = (LEFT, RIGHT) if bimanual else (RIGHT,)
    want = np.concatenate(
        [
            np.ones((8, 1)),
            nb - box,
            *(nb - o["ee_pos"][:, p] for p in pads),
            np.sin(4 * o["box_yaw"][:, NEIGHBOUR, None]),
            np.cos(4 * o["box_yaw"][:, NEIGHBOUR, None]),
            o["box_size"][:, NEIGHBOUR],
        ],
        axis=1,
    )
    np.testing.assert_allclose(block[present], want[present], atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, rew, *_, ex = task.step(rng.uniform(-1, 1, (8, task.action_dim)))
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    for key in ("c_neighbour_shift", "c_neighbour_speed", "neighbour_mode", "neighbour_displaced"):
        assert ex[key].shape == (8,), key


def _mirror_pair():
    """Push tasks with a neighbour on the left arm in a state and on the right arm in its mirror."""
    left = registry.make_task("push", _on("push", standing=1.0, moving=0.0, waiting=0.0), num_envs=1, seed=4, arm=LEFT)
    right = registry.make_task(
        "push", _on("push", standing=1.0, moving=0.0, waiting=0.0), num_envs=1, seed=4, arm=RIGHT
    )
    lay = left.env.layouts[0]
    mirrored = dataclasses.replace(
        lay, pos=lay.pos * [1.0, -1.0, 1.0], yaw=-lay.yaw, size=lay.size.copy(), region=list(lay.region)
    )
    right.env.reset(np.array([0]), [mirrored])
    rng = np.random.default_rng(3)
    q_l, q_r = (rng.uniform(-0.3, 0.3, 7) + left.env.observe()["q"][0, a] for a in (0, 1))
    signs = np.asarray(C.MIRROR_SIGNS)
    for task, (a, b) in ((left, (q_l, q_r)), (right, (q_r * signs, q_l * signs))):
        bk, ix = task.env.backend, task.env.idx
        bk.qpos[0, ix.qpos[0]], bk.qpos[0, ix.qpos[1]] = a, b
        bk.forward()
    right.omega[:] = left.omega * [1.0, -1.0]
    return left, right


def test_neighbour_features_are_mirrored_for_the_left_arm():
    left, right = _mirror_pair()
    # The scene is a mirror pair: the observations agree after mirroring.
    np.testing.assert_allclose(
        mirror_observation(left.env.observe())["box_pos"], right.env.observe()["box_pos"], atol=1e-9
    )
    fl, fr = left.spec.features(left.view()), right.spec.features(right.view())
    off = fl.shape[1] - neighbour_feature_dim(1)
    assert fl[0, off] == 1.0  # present
    assert abs(fl[0, off + 2]) > 0.05  # the neighbour is off the object's y: the mirror matters
    np.testing.assert_allclose(fl, fr, atol=1e-5)
    # Unmirrored, the y entries would have the wrong sign.
    raw = left.env.observe()
    assert np.sign(raw["box_pos"][0, 1, 1] - raw["box_pos"][0, 0, 1]) == -np.sign(fl[0, off + 2])


def test_penalty_terms_and_the_displaced_flag():
    cfg = NeighbourConfig(enabled=True, shift_penalty=20.0, shift_cap=0.25, speed_penalty=2.0)
    t = neighbour_terms(cfg, np.array([0.0, 0.1, 0.5]), np.array([0.0, 0.2, 0.0]))
    np.testing.assert_allclose(t["c_neighbour_shift"], [0.0, -2.0, -5.0])
    np.testing.assert_allclose(t["c_neighbour_speed"], [0.0, -0.4, 0.0])
    # In a task: a standing neighbour moved by hand costs more the farther it moved.
    task = registry.make_task("push", _on("push", standing=1.0, moving=0.0, waiting=0.0), num_envs=3, seed=1)
    task.reset(seed=1)
    o = task.env.observe()
    start = o["box_pos"][:, NEIGHBOUR].copy()
    away = start[:, :2] - o["box_pos"][:, 0, :2]  # moved away from the object, so nothing hits it
    away /= np.linalg.norm(away, axis=1, keepdims=True)
    offset = np.zeros((3, 3))
    offset[:, :2] = np.array([0.0, 0.01, 0.06])[:, None] * away
    set_box_pose(task.env, np.arange(3), NEIGHBOUR, start + offset, task.neighbour.quat.copy())
    _, rew, _, _, ex = task.step(np.zeros((3, 4)))
    shift, cost = ex["neighbour_shift"], ex["c_neighbour_shift"]
    np.testing.assert_allclose(shift, np.linalg.norm(offset[:, :2], axis=1), atol=3e-3)
    assert cost[0] > cost[1] > cost[2] and cost[2] < -1.0
    np.testing.assert_array_equal(ex["neighbour_displaced"], [False, False, True])
    assert all(np.isfinite(ex[k]).all() for k in ("c_neighbour_shift", "c_neighbour_speed"))
    # The flag stays set for the episode, even if the neighbour went back.
    set_box_pose(task.env, np.arange(3), NEIGHBOUR, start, task.neighbour.quat.copy())
    ex = task.step(np.zeros((3, 4)))[4]
    np.testing.assert_array_equal(ex["neighbour_displaced"], [False, False, True])
    assert ex["neighbour_shift"].max() < 0.005


def test_penalty_flags_set_the_neighbour_config_the_task_scores_with():
    """train-skill's --shift-penalty / --shift-cap / --speed-penalty reach the reward terms; they
    need --neighbour, and a bad value names the field."""
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    cfg = skill_config(
        TrainSkillArgs(name="bi_rotate", neighbour=True, shift_penalty=100.0, shift_cap=0.05, speed_penalty=10.0)
    )
    t = neighbour_terms(cfg.neighbour, np.array([0.01, 0.2]), np.array([0.1, 0.0]))
    np.testing.assert_allclose(t["c_neighbour_shift"], [-1.0, -5.0])  # capped at 0.05 m
    np.testing.assert_allclose(t["c_neighbour_speed"], [-1.0, 0.0])
    default = skill_config(TrainSkillArgs(name="bi_rotate", neighbour=True)).neighbour
    assert (default.shift_penalty, default.shift_cap, default.speed_penalty) == (20.0, 0.25, 2.0)
    with pytest.raises(ConfigError, match="--shift-penalty = 100.0 is invalid: accepted only with --neighbour"):
        TrainSkillArgs(name="bi_rotate", shift_penalty=100.0)
    with pytest.raises(ConfigError, match="neighbour.shift_cap"):
        skill_config(TrainSkillArgs(name="push", neighbour=True, shift_cap=0.0))


def _geom_distance(model, data, a, b) -> float:
    return mujoco.mj_geomDistance(model, data, a, b, 0.5, None)


@pytest.mark.parametrize("name", registry.names())
def test_starts_lie_in_their_places_without_overlaps(name):
    """Many starts of each spec (right-arm frame): places as documented, modes at their shares,
    and MuJoCo's geom distances show no box touching the other or the bin."""
    cfg = _on(name)
    nc, scene = cfg.neighbour, cfg.env.scene
    spec = registry.spec_class(name)(cfg)
    slots = np.asarray(scene.staging_slots)
    model = build_model(dataclasses.replace(scene, n_boxes=2), PhysicsConfig())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    modes, object_slots = [], []
    for _ in range(300):
        lay, omega, plan = spec.sample_with_neighbour(rng)
        modes.append(plan.mode)
        obj, nb = lay.pos[0, :2], lay.pos[1, :2]
        r_o = half_diagonal(lay.size[0])
        if spec.bimanual:
            k = int(np.argmin(np.linalg.norm(slots - obj, axis=1)))
            assert np.linalg.norm(obj - slots[k]) <= nc.start_radius + 1e-9 and obj[0] <= nc.reach_x
        else:
            assert any(scene.region(r).contains(obj) for r in cfg.start_regions)
            k = None
        if name in ("push", "bi_push"):
            g = int(np.argmin(np.linalg.norm(slots - omega, axis=1)))
            assert np.linalg.norm(omega - slots[g]) <= nc.goal_radius + 1e-9 and omega[0] <= nc.reach_x
            assert np.linalg.norm(omega - obj) >= cfg.min_distance
            if k is not None and k != g:  # bi_push's cross-slot slide: far slot to near, alone
                assert (k, g, plan.mode) == (len(slots) - 1, 0, ABSENT)
                modes.pop()
                continue
            k = g if k is None else k
        if k is not None:
            object_slots.append(k)
        # Physics check of the start itself: MuJoCo's distances between the box geoms.
        _place(model, data, lay)
        boxes = [model.geom(C.box_geom(i)).id for i in range(2)]
        bin_geoms = [model.geom(g).id for g in C.BIN_GEOMS]
        assert min(_geom_distance(model, data, boxes[0], g) for g in bin_geoms) >= nc.gap - 1e-6
        if plan.mode == ABSENT:
            assert lay.pos[1, 2] < -0.5  # on the floor, out of reach
            continue
        assert _geom_distance(model, data, *boxes) >= nc.gap - 1e-6
        if plan.mode == WAITING:
            # in a one-arm region: the other arm's for a one-arm skill, either for a bimanual one
            regions = [MOVER_REGION] + (["right_only"] if spec.bimanual else [])
            assert any(scene.region(r).contains(nb) for r in regions)
            np.testing.assert_allclose(nb, plan.end)
            continue
        assert min(_geom_distance(model, data, boxes[1], g) for g in bin_geoms) >= nc.gap - 1e-6
        s = int(np.argmin(np.linalg.norm(slots - plan.end, axis=1)))
        assert np.linalg.norm(plan.end - slots[s]) <= nc.slot_jitter + 1e-9
        assert k is None or s != k  # the other slot
        if plan.mode == MOVING:
            assert scene.region(MOVER_REGION).contains(nb) and plan.speed > 0
        else:
            np.testing.assert_allclose(nb, plan.end)
        # The object (at any yaw: its circle) clear of the neighbour where it rests.
        for point in [obj] + ([omega[:2]] if name in ("push", "bi_push") else []):
            assert point_rect_distance(point, plan.end, lay.yaw[1], lay.size[1, :2] / 2) >= r_o + nc.gap - 1e-9
    if object_slots:  # either slot, about as often
        assert abs(np.mean(object_slots) - 0.5) < 0.12
    shares = np.bincount(modes, minlength=4) / len(modes)
    assert abs(shares[STANDING] - nc.standing) < 0.08  # the cross-slot slides left out
    assert abs(shares[MOVING] - nc.moving) < 0.08 and abs(shares[WAITING] - nc.waiting) < 0.08
    assert nc.waiting > 0  # every neighbour skill sees a box waiting in a one-arm region


def test_cross_slot_slides_start_at_the_far_slot_alone_with_the_goal_at_the_near_one():
    cfg = _on("bi_push", cross=1.0)
    scene, nc = cfg.env.scene, cfg.neighbour
    spec = registry.spec_class("bi_push")(cfg)
    slots = np.asarray(scene.staging_slots)
    rng = np.random.default_rng(3)
    for _ in range(50):
        lay, omega, plan = spec.sample_with_neighbour(rng)
        assert plan.mode == ABSENT
        assert np.linalg.norm(lay.pos[0, :2] - slots[-1]) <= nc.start_radius + 1e-9
        assert np.linalg.norm(omega - slots[0]) <= nc.goal_radius + 1e-9
    # off (the default share 0 elsewhere): a bimanual start's goal stays at its own slot
    lay, omega, plan = bimanual_start(
        rng,
        scene,
        dataclasses.replace(nc, cross=0.0),
        lambda: spec.sample(rng),
        lambda k, xy, r: np.asarray(scene.staging_slots[k], dtype=float),
    )
    assert np.argmin(np.linalg.norm(slots - lay.pos[0, :2], axis=1)) == np.argmin(np.linalg.norm(slots - omega, axis=1))


def _place(model, data, lay) -> None:
    for k in range(2):
        g = model.geom(C.box_geom(k)).id
        model.geom_size[g] = lay.size[k] / 2
        model.geom_rbound[g] = np.linalg.norm(lay.size[k] / 2)
        model.geom_aabb[g, 3:] = lay.size[k] / 2
        adr = model.jnt_qposadr[model.joint(C.box_joint(k)).id]
        data.qpos[adr : adr + 3] = lay.pos[k]
        data.qpos[adr + 3 : adr + 7] = yaw_quat(np.array([lay.yaw[k]]))[0]
    mujoco.mj_kinematics(model, data)


def test_a_moving_neighbour_arrives_in_its_slot_and_then_stands_free():
    cfg = _on("push", standing=0.0, moving=1.0, waiting=0.0, speed=(0.25, 0.25), escort=False)
    task = registry.make_task("push", cfg, num_envs=4, seed=0, arm=LEFT)
    task.reset(seed=0)
    tr = task.neighbour
    assert (tr.mode == MOVING).all() and not tr.free.any()
    assert (task.env.observe()["box_pos"][:, NEIGHBOUR, 1] < 0).all()  # the right arm's region, mirrored
    start = task.env.observe()["box_pos"][:, NEIGHBOUR, :2].copy()
    steps = int(np.ceil(np.linalg.norm(tr.end - start, axis=1).max() / (0.25 * task.env.dt))) + 1
    idle = np.zeros((4, 4))
    idle[:, 2] = 1.0  # the pad rises, out of the way
    for _ in range(steps):
        ex = task.step(idle)[4]
    assert tr.free.all()
    xy = task.env.observe()["box_pos"][:, NEIGHBOUR, :2]
    np.testing.assert_allclose(xy, tr.end, atol=0.01)
    np.testing.assert_allclose(tr.rest, xy, atol=1e-4)  # at rest since it arrived
    for _ in range(5):
        ex = task.step(idle)[4]
    assert not ex["neighbour_displaced"].any() and ex["neighbour_shift"].max() < 0.01


def test_an_escorted_neighbour_has_the_idle_arms_pad_behind_it():
    """With ``escort`` the idle arm follows a moving neighbour as its pusher: its pad ends
    behind the box (on the side away from its slot) at push height; without, it stays at rest."""
    from tandem.skills.neighbour import ESCORT_HEIGHT

    def run(escort: bool):
        cfg = _on("push", standing=0.0, moving=1.0, waiting=0.0, speed=(0.12, 0.12), escort=escort)
        task = registry.make_task("push", cfg, num_envs=4, seed=0, arm=RIGHT)
        task.reset(seed=0)
        start = task.env.observe()["ee_pos"][:, LEFT].copy()
        hold = np.zeros((4, 4))
        hold[:, 2] = 1.0  # the skill's own pad rises, out of the way
        for _ in range(40):
            task.step(hold)
        return task, start

    task, _ = run(True)
    o = task.env.observe()
    nb, pad = o["box_pos"][:, NEIGHBOUR], o["ee_pos"][:, LEFT]
    tr = task.neighbour
    to_slot = (tr.end - nb[:, :2]) / np.linalg.norm(tr.end - nb[:, :2], axis=1, keepdims=True)
    moving = ~tr.free
    assert moving.any()
    behind = np.einsum("ij,ij->i", pad[:, :2] - nb[:, :2], to_slot)  # < 0: on the far side from the slot
    assert (behind[moving] < -0.08).all()
    assert np.abs(pad[moving, 2] - ESCORT_HEIGHT).max() < 0.04
    task, start = run(False)
    np.testing.assert_allclose(task.env.observe()["ee_pos"][:, LEFT], start, atol=0.02)


def test_recorded_starts_get_a_neighbour_in_the_far_slot_or_none():
    bank = SHIPPED / "bi_pick_place" / "start_bank.npz"
    if not bank.is_file():
        pytest.skip("no shipped start bank")
    cfg = dataclasses.replace(
        _on("bi_pick_place", standing=1.0, waiting=0.0), start_bank=str(bank), start_bank_prob=1.0
    )
    task = registry.make_task("bi_pick_place", cfg, num_envs=12, seed=0)
    task.reset(seed=0)
    o = task.env.observe()
    slots = np.asarray(cfg.env.scene.staging_slots)
    for i in range(12):
        obj, nb = o["box_pos"][i, 0, :2], o["box_pos"][i, NEIGHBOUR]
        if task.neighbour.mode[i] == ABSENT:
            assert nb[2] < 0
            continue
        far = np.argmax(np.linalg.norm(slots - obj, axis=1))
        assert np.linalg.norm(nb[:2] - slots[far]) <= cfg.neighbour.slot_jitter + 1e-6
        gap = point_rect_distance(obj, nb[:2], o["box_yaw"][i, NEIGHBOUR], o["box_size"][i, NEIGHBOUR, :2] / 2)
        assert gap >= half_diagonal(o["box_size"][i, 0]) + cfg.neighbour.gap - 1e-6
    # The recorded boxes stand mid-shared (the one-slot expert's): a neighbour fits beside some.
    assert (task.neighbour.mode == STANDING).any()


def test_config_checks():
    with pytest.raises(ConfigError, match="neighbour.standing"):
        NeighbourConfig(standing=1.5)
    with pytest.raises(ConfigError, match="sum <= 1"):
        NeighbourConfig(standing=0.7, moving=0.5)
    with pytest.raises(ConfigError, match="sum <= 1"):
        NeighbourConfig(standing=0.7, waiting=0.5)
    with pytest.raises(ConfigError, match="neighbour.cross"):
        NeighbourConfig(cross=1.5)
    with pytest.raises(ConfigError, match="neighbour.speed"):
        NeighbourConfig(speed=(0.3, 0.1))
    with pytest.raises(ConfigError, match="bimanual skill occupies both arms"):
        registry.make_task("bi_rotate", _on("bi_rotate", moving=0.2), num_envs=1)


def test_summary_reports_the_displaced_share_per_mode():
    recs = [
        {"arm": "right", "success": True, "time_to_success_s": 1.0, "failure": None, "neighbour": m,
         "neighbour_displaced": d, "neighbour_displaced_until_success": u}
        for m, d, u in [("absent", False, False), ("standing", True, False), ("standing", False, False),
                        ("moving", True, True), ("moving", False, False)]
    ]  # fmt: skip
    r = summarise("push", recs)
    assert r["neighbour"]["episodes_with_neighbour"] == 4
    assert r["neighbour_displaced_share"] == r["neighbour"]["displaced_share"] == 0.5
    assert r["neighbour"]["displaced_share_until_success"] == 0.25
    assert r["neighbour"]["by_mode"]["standing"] == {"episodes": 2, "success_rate": 1.0, "displaced_share": 0.5}
    assert "neighbour" not in summarise("push", [{k: v for k, v in recs[0].items() if "neighbour" not in k}])


@pytest.mark.parametrize("name", ["bi_rotate", "bi_push"])
def test_far_slot_sets_the_share_of_starts_at_the_far_slot(name):
    """``far_slot`` draws the bimanual object's slot: 1 all at the far slot, 0 none (bi_push's
    cross-slot slides aside), a share in between; None keeps the one draw of old stages."""
    scene = registry.default_config(name).env.scene
    far = np.asarray(scene.staging_slots)[-1]

    def at_far(share, n=200):
        spec = registry.spec_class(name)(_on(name, far_slot=share, cross=0.0))
        rng = np.random.default_rng(3)
        return np.mean([np.linalg.norm(spec.sample_with_neighbour(rng)[0].pos[0, :2] - far) < 0.1 for _ in range(n)])

    assert at_far(1.0) == 1.0 and at_far(0.0) == 0.0
    assert 0.1 < at_far(0.25) < 0.4
    assert 0.35 < at_far(None) < 0.65  # every slot alike
    with pytest.raises(ConfigError, match="neighbour.far_slot"):
        NeighbourConfig(far_slot=1.5)
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    assert skill_config(TrainSkillArgs(name=name, neighbour=True, far_slot=0.1)).neighbour.far_slot == 0.1
    with pytest.raises(ConfigError, match="--far-slot: skill 'push' is not bimanual"):
        TrainSkillArgs(name="push", neighbour=True, far_slot=0.1)  # refused while parsing


BEFORE_OFF_SLOT = {
    "bi_rotate": [[0.162219, -0.009624], [0.511796, 0.006563], [0.500732, 0.029837]],
    "bi_pick_place": [[0.100502, 0.029587], [0.500434, -0.031625], [0.13769, -0.037216]],
    "bi_push": [[0.17641, -0.082076], [0.422224, 0.022431], [0.482794, -0.040851]],
}
"""The first three objects' xy of ``sample_with_neighbour`` (seed 5, cross 0) before ``off_slot`` existed."""


@pytest.mark.parametrize("name", ["bi_rotate", "bi_pick_place", "bi_push"])
def test_off_slot_starts_lie_in_the_shared_region_beside_a_waiting_neighbour(name):
    """``off_slot``: that share of bimanual starts keeps the spec's own start (anywhere in the
    shared region, mostly away from the slots) with the neighbour waiting in a one-arm region;
    0 draws exactly what the default draws; the cross-slot slides keep their share."""
    scene = registry.default_config(name).env.scene
    slots, shared = np.asarray(scene.staging_slots), scene.shared

    def draws(n=200, **kw):
        spec = registry.spec_class(name)(_on(name, cross=0.0, **kw))
        rng = np.random.default_rng(5)
        return [spec.sample_with_neighbour(rng) for _ in range(n)]

    def at_slot(lay):
        return np.linalg.norm(lay.pos[0, :2] - slots, axis=1).min() <= _on(name).neighbour.start_radius + 1e-9

    off = draws(off_slot=1.0)
    assert all(plan.mode == WAITING and lay.region[1] in ("left_only", "right_only") for lay, _, plan in off)
    assert all(shared.contains(lay.pos[0, :2]) for lay, _, _ in off)
    assert np.mean([not at_slot(lay) for lay, _, _ in off]) > 0.5
    assert 0.1 < np.mean([not at_slot(lay) for lay, _, _ in draws(off_slot=0.3)]) < 0.4
    # off_slot 0 draws what the code before it drew (its first objects, at commit 043a92d)
    first = [lay.pos[0, :2] for lay, _, _ in draws(3, off_slot=0.0)]
    np.testing.assert_allclose(first, BEFORE_OFF_SLOT[name], atol=1e-6)
    if name == "bi_push":  # a cross-slot slide stays one: at the far slot, alone
        spec = registry.spec_class(name)(_on(name, cross=1.0, off_slot=1.0))
        rng = np.random.default_rng(0)
        assert all(spec.sample_with_neighbour(rng)[2].mode == ABSENT for _ in range(20))
    with pytest.raises(ConfigError, match="neighbour.off_slot"):
        NeighbourConfig(off_slot=-0.1)
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    assert skill_config(TrainSkillArgs(name=name, neighbour=True, off_slot=0.3)).neighbour.off_slot == 0.3
    with pytest.raises(ConfigError, match="--off-slot: skill 'push' is not bimanual"):
        TrainSkillArgs(name="push", neighbour=True, off_slot=0.3)  # refused while parsing


def test_train_skill_share_flags_set_the_neighbour_modes():
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    nc = skill_config(TrainSkillArgs(name="push", neighbour=True, standing=0.2, moving=0.25, waiting=0.3)).neighbour
    assert (nc.standing, nc.moving, nc.waiting) == (0.2, 0.25, 0.3)
    spec = registry.spec_class("push")(_on("push", standing=0.2, moving=0.25, waiting=0.3))
    rng = np.random.default_rng(2)
    modes = np.bincount([spec.sample_with_neighbour(rng)[2].mode for _ in range(400)], minlength=4) / 400
    assert abs(modes[STANDING] - 0.2) < 0.06 and abs(modes[WAITING] - 0.3) < 0.06 and abs(modes[ABSENT] - 0.25) < 0.06
    with pytest.raises(ConfigError, match="accepted a sum <= 1"):
        skill_config(TrainSkillArgs(name="push", neighbour=True, standing=0.6, waiting=0.6))
    with pytest.raises(ConfigError, match="--waiting = 0.3 is invalid: accepted only with --neighbour"):
        TrainSkillArgs(name="push", waiting=0.3)


def test_eval_uses_the_start_distribution_the_checkpoint_was_trained_on(tmp_path):
    """eval-skill draws from the checkpoint's neighbour section (here: every start at the far
    slot; then every start off-slot) and splits a bimanual skill's displaced share by start slot."""
    from tandem.config import to_dict
    from tandem.skills.train import train

    for share, key in ((dict(far_slot=1.0), "1"), (dict(off_slot=1.0), "off")):
        cfg = _on("bi_rotate", **share)
        task = registry.make_task("bi_rotate", cfg, num_envs=4, seed=0)
        ppo = PPOConfig(total_steps=32, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
        run = tmp_path / key
        train(task, ppo, run, config_dict={"skill": "bi_rotate", "skill_config": to_dict(cfg)})
        r = evaluate_skill(EvalSkillArgs(name="bi_rotate", checkpoint=str(run), episodes=8, num_envs=4), progress=False)
        assert {k: r["neighbour_config"][k] for k in share} == share
        by_slot = r["neighbour"]["by_start_slot"]
        # An off-slot start within a slot's start disc counts as that slot's.
        assert key in by_slot and set(by_slot) <= {key, "0"} and sum(v["episodes"] for v in by_slot.values()) == 8
        assert key == "off" or by_slot[key]["episodes"] == 8
    # --far-slot evaluates on part of the distribution instead: here every start at the near slot.
    args = EvalSkillArgs(name="bi_rotate", checkpoint=str(tmp_path / "1"), episodes=8, num_envs=4, far_slot=0.0)
    r = evaluate_skill(args, progress=False)
    assert r["neighbour_config"]["far_slot"] == 0.0 and r["overrides"] == {"far_slot": 0.0}
    assert set(r["neighbour"]["by_start_slot"]) == {"0"}


def test_summary_splits_the_displaced_share_by_start_slot():
    recs = [
        {"arm": "right", "success": True, "time_to_success_s": 1.0, "failure": None, "neighbour": m,
         "neighbour_displaced": d, "neighbour_displaced_until_success": d, "start_slot": k}
        for m, d, k in [("standing", False, 0), ("waiting", False, 0), ("absent", False, 0),
                        ("standing", True, 1), ("waiting", False, 1)]
    ]  # fmt: skip
    n = summarise("bi_rotate", recs)["neighbour"]
    assert n["by_start_slot"]["0"] == {
        "episodes": 3, "episodes_with_neighbour": 2, "displaced_share": 0.0, "displaced_share_until_success": 0.0
    }  # fmt: skip
    assert n["by_start_slot"]["1"]["displaced_share"] == 0.5
    assert (
        "by_start_slot"
        not in summarise("push", [{k: v for k, v in r.items() if k != "start_slot"} for r in recs])["neighbour"]
    )


def test_train_and_evaluate_with_a_neighbour(tmp_path):
    from tandem.config import to_dict
    from tandem.skills.train import train

    cfg = _on("push")
    task = registry.make_task("push", cfg, num_envs=4, seed=0)
    ppo = PPOConfig(total_steps=64, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
    train(task, ppo, tmp_path, config_dict={"skill": "push", "skill_config": to_dict(cfg)})
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    assert "neighbour_displaced_share" in header
    # eval-skill reads the variant from the checkpoint's config.json ...
    r = evaluate_skill(EvalSkillArgs(name="push", checkpoint=str(tmp_path), episodes=8, num_envs=4), progress=False)
    assert r["neighbour_variant"] and r["episodes"] == 8
    n = r["neighbour"]
    assert sum(m["episodes"] for m in n["by_mode"].values()) == 8
    assert n["episodes_with_neighbour"] == 8 - n["by_mode"]["absent"]["episodes"]
    # ... and refuses the one-box task for it (the observation is larger).
    with pytest.raises(ValueError, match="expects observations of size"):
        evaluate_skill(
            EvalSkillArgs(name="push", checkpoint=str(tmp_path), episodes=2, num_envs=2, neighbour=False),
            progress=False,
        )


def test_the_task_library_loads_a_neighbour_checkpoint_as_its_variant(tmp_path):
    import shutil

    from tandem.config import to_dict
    from tandem.expert.planner import Mode, expert_config
    from tandem.skills.train import train
    from tandem.task.library import SkillLibrary

    cfg = _on("push")
    task = registry.make_task("push", cfg, num_envs=4, seed=0)
    ppo = PPOConfig(total_steps=32, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
    run = tmp_path / "run"
    train(task, ppo, run, config_dict={"skill": "push", "skill_config": to_dict(cfg)})
    shutil.copytree(run, tmp_path / "lib" / "push", ignore=shutil.ignore_patterns("resume"))
    library = SkillLibrary.load(tmp_path / "lib", names=("push",))
    loaded = library.skills["push"]
    assert loaded.spec.cfg.neighbour.enabled
    # ... and the expert plans with the staging slots for it, in either mode
    assert expert_config(Mode.PARALLEL, library).two_slots and expert_config(Mode.SEQUENTIAL, library).two_slots
    # The executor puts the skill's object first and the other box second: its features are
    # the neighbour's, and the policy takes them.
    feats = loaded.spec.features(task.view())
    assert feats.shape == (4, task.obs_dim)
    assert np.isfinite(loaded.policy.act(feats)).all()
    # Once the other box is in the bin it is no neighbour: the executor shows it absent.
    from types import SimpleNamespace

    from tandem.task.executor import Executor

    view = task.view()
    pos = view.obs["box_pos"].copy()
    pos[:2, 1] = [task.env.cfg.scene.bin_center[0], 0.0, 0.1]  # envs 0 and 1: in the bin
    pos[2:, 1] = [0.51, 0.0, 0.07]  # the others: standing in the far slot
    view = dataclasses.replace(view, obs={**view.obs, "box_pos": pos})
    shown = Executor._neighbour_view(SimpleNamespace(scene=task.env.cfg.scene), loaded.spec, view)
    block = loaded.spec.features(shown)[:, -neighbour_feature_dim(1) :]
    assert (block[:2] == 0).all() and (block[2:, 0] == 1).all()
    assert (view.obs["box_pos"] == pos).all()  # the executor's own observation is left alone
    # A checkpoint trained without one keeps the one-box features.
    if (SHIPPED / "push" / "policy.safetensors").is_file():
        shipped = SkillLibrary.load(SHIPPED, names=("push",)).skills["push"]
        assert not shipped.spec.cfg.neighbour.enabled
        assert not expert_config(Mode.PARALLEL, SkillLibrary.load(SHIPPED, names=("push",))).two_slots
        assert shipped.spec.features(task.view()).shape[1] == task.obs_dim - neighbour_feature_dim(1)


def test_summary_splits_bank_and_own_starts_and_names_what_it_lacks():
    """With --start-bank the summary splits success and the displaced share by where the
    episode started (the figures the neighbour experiments quote for a skill's new start
    distribution); an absent neighbour has no displaced share; no success, no mean time."""
    recs = [
        {"arm": "right", "success": s, "time_to_success_s": 1.0, "failure": None, "neighbour": m,
         "neighbour_displaced": d, "neighbour_displaced_until_success": d, "from_bank": b}
        for s, m, d, b in [(True, "standing", True, True), (True, "waiting", False, True),
                           (False, "absent", False, True), (True, "standing", False, False),
                           (False, "moving", False, False)]
    ]  # fmt: skip
    r = summarise("push", recs)
    assert r["skill"] == "push" and r["episodes"] == 5 and r["success_rate"] == 0.6
    bank, own = r["by_start"]["bank"], r["by_start"]["own"]
    assert bank["episodes"] == 3 and bank["success_rate"] == pytest.approx(2 / 3)
    assert bank["neighbour"]["displaced_share"] == 0.5 and own["neighbour"]["displaced_share"] == 0.0
    assert "displaced_share" not in r["neighbour"]["by_mode"]["absent"]
    failed = [{**x, "success": False} for x in recs]
    assert summarise("push", failed)["mean_time_to_success_s"] is None
    none_from_bank = summarise("push", [{**x, "from_bank": False} for x in recs])["by_start"]["bank"]
    assert none_from_bank == {"episodes": 0, "success_rate": None}
    assert summarise("push", [])["success_rate"] == 0.0
