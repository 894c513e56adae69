"""The MJCF scene: compilation, names, mirror symmetry of the arms, reachability of the regions."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tandem.config import REGIONS, PhysicsConfig, SceneConfig
from tandem.control.ik import solve_pad_pose
from tandem.sim import constants as C
from tandem.sim.panda import LINKS, link_reflections
from tandem.sim.scene import box_inertia, build_model

S = np.diag([1.0, -1.0, 1.0])  # reflection about y = 0
LO, HI = np.asarray(C.JOINT_LOWER), np.asarray(C.JOINT_UPPER)
MIRROR = np.asarray(C.MIRROR_SIGNS)


@pytest.fixture(scope="module")
def model():
    return build_model(SceneConfig(), PhysicsConfig())


def _arm_ids(model, arm):
    jid = np.array([model.joint(C.joint(arm, i)).id for i in range(1, 8)])
    return jid, model.jnt_qposadr[jid], model.jnt_dofadr[jid]


# ---------------------------------------------------------------- compilation and names
@pytest.mark.parametrize("n_boxes", [1, 2])
def test_model_compiles_and_names_resolve(n_boxes):
    scene = SceneConfig(n_boxes=n_boxes)
    physics = PhysicsConfig()
    m = build_model(scene, physics)
    assert m.nu == 14
    assert m.nq == 14 + 7 * n_boxes and m.nv == 14 + 6 * n_boxes
    assert m.opt.timestep == physics.timestep
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.opt.impratio == physics.impratio
    for arm in C.ARMS:
        for i in range(1, 8):
            j = m.joint(C.joint(arm, i))
            assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
            np.testing.assert_allclose(j.range, (C.JOINT_LOWER[i - 1], C.JOINT_UPPER[i - 1]))
            a = m.actuator(C.actuator(arm, i))
            assert a.trnid[0] == j.id
            np.testing.assert_allclose(a.ctrlrange, (-C.TORQUE_LIMIT[i - 1], C.TORQUE_LIMIT[i - 1]))
            assert m.actuator_ctrllimited[a.id]
        for i in range(8):
            m.body(C.link(arm, i))
        m.site(C.ee_site(arm))
        m.geom(C.pad_geom(arm))
        assert m.sensor(C.pad_touch(arm)).type[0] == mujoco.mjtSensor.mjSENS_TOUCH
    for k in range(n_boxes):
        body = m.body(C.box_body(k))
        geom = m.geom(C.box_geom(k))
        assert geom.bodyid[0] == body.id
        assert m.joint(C.box_joint(k)).type[0] == mujoco.mjtJoint.mjJNT_FREE
    with pytest.raises(KeyError):
        m.body(C.box_body(n_boxes))
    for name in C.BIN_GEOMS:
        assert m.geom(name).bodyid[0] == m.body(C.BIN).id
    m.geom(C.TABLE)
    m.geom(C.FLOOR)
    # the model runs
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))


def test_table_top_is_z0_and_bin_in_place(model):
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    table = model.geom(C.TABLE).id
    assert d.geom_xpos[table, 2] + model.geom_size[table, 2] == pytest.approx(0.0, abs=1e-12)
    scene = SceneConfig()
    np.testing.assert_allclose(d.xpos[model.body(C.BIN).id][:2], scene.bin_center)


def test_collision_filter():
    """Arms collide with each other, the boxes and static geoms; an arm never with itself."""
    m = build_model(SceneConfig(n_boxes=2), PhysicsConfig())

    def collide(g1, g2):
        ct, ca = m.geom_contype, m.geom_conaffinity
        return bool((ct[g1] & ca[g2]) or (ct[g2] & ca[g1]))

    lpad, rpad = m.geom(C.pad_geom("left")).id, m.geom(C.pad_geom("right")).id
    box0, box1 = m.geom(C.box_geom(0)).id, m.geom(C.box_geom(1)).id
    table = m.geom(C.TABLE).id
    lstick = m.geom("left/stick").id
    assert collide(lpad, rpad)
    assert collide(lpad, box0) and collide(rpad, box1)
    assert collide(box0, box1) and collide(box0, table)
    assert collide(lpad, table)
    assert not collide(lpad, lstick)
    assert not collide(table, m.geom(C.BIN_GEOMS[0]).id)


def test_box_inertia():
    np.testing.assert_allclose(box_inertia(12.0, [1.0, 2.0, 3.0]), [13.0, 10.0, 5.0])
    out = box_inertia(np.array([1.0, 2.0]), np.array([[0.2, 0.2, 0.2], [0.1, 0.2, 0.3]]))
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[0], [0.08 / 12] * 3)


# ---------------------------------------------------------------- mirror symmetry
def test_link_reflections_are_diagonal_signs():
    refl = link_reflections()
    assert len(refl) == len(LINKS) == 8
    for r in refl:
        assert r.shape == (3, 3)
        np.testing.assert_array_equal(r, np.diag(np.diag(r)))
        assert set(np.abs(np.diag(r))) == {1.0}
        assert np.linalg.det(r) == pytest.approx(-1.0)  # a reflection
    # the joint-space mirror signs follow from them: a hinge (about its link's z) keeps its
    # angle iff the reflection keeps the orientation of that link's xy-plane
    signs = np.array([r[0, 0] * r[1, 1] for r in refl[1:]])
    np.testing.assert_array_equal(signs, MIRROR)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_arms_are_mirror_images(model, seed):
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(model)
    q = rng.uniform(LO, HI)
    _, lq, _ = _arm_ids(model, "left")
    _, rq, _ = _arm_ids(model, "right")
    d.qpos[rq] = q
    d.qpos[lq] = MIRROR * q
    mujoco.mj_kinematics(model, d)
    d7 = link_reflections()[-1]
    for i in range(8):
        lb, rb = model.body(C.link("left", i)).id, model.body(C.link("right", i)).id
        np.testing.assert_allclose(d.xpos[lb], S @ d.xpos[rb], atol=1e-12)
        np.testing.assert_allclose(d.xipos[lb], S @ d.xipos[rb], atol=1e-12)  # centres of mass
        assert model.body_mass[lb] == model.body_mass[rb]
        # inertia tensors in the world frame mirror too
        il = d.ximat[lb].reshape(3, 3) @ np.diag(model.body_inertia[lb]) @ d.ximat[lb].reshape(3, 3).T
        ir = d.ximat[rb].reshape(3, 3) @ np.diag(model.body_inertia[rb]) @ d.ximat[rb].reshape(3, 3).T
        np.testing.assert_allclose(il, S @ ir @ S, atol=1e-12)
    # every collision geom of the left arm is the mirror of the right arm's
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith("right/"):
            lg = model.geom("left/" + name[len("right/") :]).id
            np.testing.assert_allclose(d.geom_xpos[lg], S @ d.geom_xpos[g], atol=1e-12)
            np.testing.assert_array_equal(model.geom_size[lg], model.geom_size[g])
    ls, rs = model.site(C.ee_site("left")).id, model.site(C.ee_site("right")).id
    np.testing.assert_allclose(d.site_xpos[ls], S @ d.site_xpos[rs], atol=1e-12)
    rot_l = d.site_xmat[ls].reshape(3, 3)
    rot_r = d.site_xmat[rs].reshape(3, 3)
    # the mirrored frame, made right-handed again by the last link's reflection
    np.testing.assert_allclose(rot_l, S @ rot_r @ d7, atol=1e-12)
    assert np.linalg.norm(d.site_xpos[rs] - d.site_xpos[ls]) > 0.01


def test_home_poses_are_mirror_images_with_pads_down(model):
    d = mujoco.MjData(model)
    for arm, q in (("right", np.asarray(C.HOME_RIGHT)), ("left", MIRROR * C.HOME_RIGHT)):
        d.qpos[_arm_ids(model, arm)[1]] = q
    mujoco.mj_kinematics(model, d)
    ls, rs = model.site(C.ee_site("left")).id, model.site(C.ee_site("right")).id
    np.testing.assert_allclose(d.site_xpos[ls], S @ d.site_xpos[rs], atol=1e-12)
    for s in (ls, rs):
        assert d.site_xmat[s].reshape(3, 3)[2, 2] == pytest.approx(-1.0, abs=1e-6)
        assert d.site_xpos[s, 2] > 0.15  # above any box


# ---------------------------------------------------------------- reachability
YAWS = np.linspace(-np.pi / 2, np.pi / 2, 5)


def _reachable(model, data, arm, xy, yaws=YAWS):
    pos = np.array([xy[0], xy[1], 0.07])
    return any(solve_pad_pose(model, data, arm, pos, yaw) for yaw in yaws)


def test_ik_helper_finds_home_and_rejects_far_points(model):
    d = mujoco.MjData(model)
    assert _reachable(model, d, "right", (0.1, -0.3))
    assert _reachable(model, d, "left", (0.1, 0.3))
    assert not _reachable(model, d, "right", (0.3, 0.6))  # 1.2 m from the right base
    assert not _reachable(model, d, "left", (0.3, -0.6))


@pytest.mark.parametrize("region", REGIONS)
def test_regions_reachable_by_the_right_arms(model, region):
    scene = SceneConfig()
    rect = scene.region(region)
    rng = np.random.default_rng(["left_only", "right_only", "shared"].index(region))
    # the corners are the hardest points; add random interior ones
    pts = [(rect.x[i], rect.y[j]) for i in (0, 1) for j in (0, 1)]
    pts += [(rng.uniform(*rect.x), rng.uniform(*rect.y)) for _ in range(4)]
    expect = {
        "left_only": {"left": True, "right": False},
        "right_only": {"left": False, "right": True},
        "shared": {"left": True, "right": True},
    }[region]
    d = mujoco.MjData(model)
    wrong = []
    for xy in pts:
        for arm, want in expect.items():
            if _reachable(model, d, arm, xy) != want:
                wrong.append((arm, tuple(np.round(xy, 3)), "unreachable" if want else "reachable"))
    assert not wrong, f"{region}: {wrong}"


# ---------------------------------------------------------------- physics settings
def test_physics_friction_applies_to_table_and_bin():
    m = build_model(SceneConfig(), PhysicsConfig(friction=0.5))
    for name in (C.TABLE, *C.BIN_GEOMS):
        assert m.geom(name).friction[0] == pytest.approx(0.5), name


def test_physics_friction_applies_to_pads():
    m = build_model(SceneConfig(), PhysicsConfig(friction=0.5))
    for arm in C.ARMS:
        assert m.geom(C.pad_geom(arm)).friction[0] == pytest.approx(0.5), arm
