"""The operational space controller: rotation helpers, Jacobians, fused kernel, tracking, limits."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tandem.config import EnvConfig, OSCConfig, PhysicsConfig, SceneConfig
from tandem.control.osc import (
    clip_norm,
    hinge_jacobian,
    mat_to_quat,
    orientation_error,
    yaw_down_rotation,
)
from tandem.envs.batched import TARGET_HIGH, TARGET_LOW, BimanualEnv
from tandem.envs.layout import sample_layout
from tandem.envs.scripted import sweep_targets
from tandem.sim import constants as C
from tandem.sim.panda import PAD_HALF
from tandem.sim.scene import build_model

TORQUE_LIMIT = np.asarray(C.TORQUE_LIMIT)


# ---------------------------------------------------------------- rotation helpers
def axis_angle_mat(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis, float(angle))
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def _cases(rng):
    """(axis, angle) pairs: random, tiny, and close to pi, plus the coordinate axes."""
    cases = []
    for axis in np.eye(3):
        for angle in (1e-10, 1e-6, 0.3, np.pi / 2, 2.0, np.pi - 1e-4, np.pi - 1e-7):
            cases.append((axis, angle))
    for _ in range(30):
        axis = rng.normal(size=3)
        cases.append((axis / np.linalg.norm(axis), rng.uniform(0, np.pi)))
    for _ in range(10):
        axis = rng.normal(size=3)
        cases.append((axis / np.linalg.norm(axis), np.pi - 10 ** rng.uniform(-8, -2)))
    return cases


def test_orientation_error_recovers_axis_angle():
    rng = np.random.default_rng(0)
    cases = _cases(rng)
    base = np.stack([random_rotation(rng) for _ in cases])
    delta = np.stack([axis_angle_mat(a, t) for a, t in cases])
    r_target = delta @ base
    expected = np.stack([a * t for a, t in cases])
    got = orientation_error(r_target, base)  # batched [B, 3]
    assert got.shape == (len(cases), 3)
    np.testing.assert_allclose(got, expected, atol=1e-8)
    # the rotation vector really turns R into R_target
    back = np.stack([axis_angle_mat(v, np.linalg.norm(v)) if np.any(v) else np.eye(3) for v in got])
    np.testing.assert_allclose(back @ base, r_target, atol=1e-8)


def test_orientation_error_identity_is_zero():
    rng = np.random.default_rng(1)
    rs = np.stack([random_rotation(rng) for _ in range(5)] + [np.eye(3)])
    err = orientation_error(rs, rs)
    assert np.all(np.isfinite(err))
    np.testing.assert_allclose(err, 0.0, atol=1e-12)


def test_orientation_error_half_turn():
    # At exactly pi the axis sign is arbitrary, but the vector must be +-axis * pi.
    rng = np.random.default_rng(2)
    for axis in list(np.eye(3)) + [rng.normal(size=3) for _ in range(5)]:
        axis = axis / np.linalg.norm(axis)
        r = random_rotation(rng)
        err = orientation_error(axis_angle_mat(axis, np.pi) @ r, r)
        assert np.linalg.norm(err) == pytest.approx(np.pi, abs=1e-8)
        assert abs(abs(err @ axis) - np.pi) < 1e-6


def test_orientation_error_direction_is_world_frame():
    # R_target = Rz(0.4) R: a world z rotation, whatever R is.
    r = axis_angle_mat([1, 1, 0], 1.1)
    err = orientation_error(axis_angle_mat([0, 0, 1], 0.4) @ r, r)
    np.testing.assert_allclose(err, [0, 0, 0.4], atol=1e-12)


def test_mat_to_quat_matches_mujoco():
    rng = np.random.default_rng(3)
    mats = [random_rotation(rng) for _ in range(50)]
    mats += [axis_angle_mat(a, t) for a, t in _cases(rng)]
    mats += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    mats = np.stack(mats)
    q = mat_to_quat(mats)
    assert q.shape == (len(mats), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    for m, qi in zip(mats, q, strict=True):
        ref = np.zeros(4)
        mujoco.mju_mat2Quat(ref, m.ravel())
        # same rotation: q and -q are equal; compare through the matrix as well as directly
        assert min(np.abs(qi - ref).max(), np.abs(qi + ref).max()) < 1e-9
        back = np.zeros(9)
        mujoco.mju_quat2Mat(back, qi)
        np.testing.assert_allclose(back.reshape(3, 3), m, atol=1e-9)


def test_mat_to_quat_batch_shape():
    rng = np.random.default_rng(4)
    mats = np.stack([random_rotation(rng) for _ in range(6)]).reshape(2, 3, 3, 3)
    q = mat_to_quat(mats)
    assert q.shape == (2, 3, 4)
    np.testing.assert_allclose(q.reshape(6, 4), mat_to_quat(mats.reshape(6, 3, 3)))


def test_clip_norm():
    v = np.array([[3.0, 4.0, 0.0], [0.03, 0.04, 0.0], [0.0, 0.0, 0.0]])
    out = clip_norm(v, 0.5)
    np.testing.assert_allclose(out[0], [0.3, 0.4, 0.0])
    np.testing.assert_allclose(out[1], v[1])
    np.testing.assert_array_equal(out[2], 0.0)


def test_yaw_down_rotation():
    yaw = np.array([0.0, 0.7, -2.0, np.pi])
    r = yaw_down_rotation(yaw)
    assert r.shape == (4, 3, 3)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(r[:, :, 2], np.broadcast_to([0, 0, -1.0], (4, 3)))  # flange down
    np.testing.assert_allclose(np.arctan2(r[:, 1, 0], r[:, 0, 0]), np.angle(np.exp(1j * yaw)), atol=1e-12)


# ---------------------------------------------------------------- Jacobian
def test_hinge_jacobian_matches_mj_jac_site():
    model = build_model(SceneConfig(), PhysicsConfig())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)
    lo, hi = np.asarray(C.JOINT_LOWER), np.asarray(C.JOINT_UPPER)
    for _ in range(3):
        for arm in C.ARMS:
            jid = np.array([model.joint(C.joint(arm, i)).id for i in range(1, 8)])
            data.qpos[model.jnt_qposadr[jid]] = rng.uniform(lo, hi)
        mujoco.mj_forward(model, data)
        for arm in C.ARMS:
            jid = np.array([model.joint(C.joint(arm, i)).id for i in range(1, 8)])
            dof = model.jnt_dofadr[jid]
            site = model.site(C.ee_site(arm)).id
            jacp = np.zeros((3, model.nv))
            jacr = np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jacp, jacr, site)
            ref = np.concatenate([jacp[:, dof], jacr[:, dof]])
            got = hinge_jacobian(data.xaxis[jid], data.xanchor[jid], data.site_xpos[site])
            assert got.shape == (6, 7)
            assert np.abs(ref).max() > 0.1
            np.testing.assert_allclose(got, ref, atol=1e-12)
            # the other arm's and the boxes' dofs do not move this site
            others = np.setdiff1d(np.arange(model.nv), dof)
            assert np.abs(jacp[:, others]).max() == 0.0


# ---------------------------------------------------------------- fused kernel vs numpy
@pytest.mark.parametrize(
    "osc",
    [OSCConfig(), OSCConfig(kp_null=0.0), OSCConfig(max_pos_error=0.01, max_ori_error=0.05, lambda_reg=0.0)],
    ids=["default", "no-null", "tight-clip"],
)
def test_fused_kernel_matches_reference(osc):
    env = BimanualEnv(EnvConfig(num_envs=3, osc=osc), seed=1)
    env.reset()
    for k in range(6):
        pos, yaw = sweep_targets(env, k * env.dt)
        if k == 5:  # a far target, to exercise the error clips and the torque clip
            pos = pos + np.array([0.4, 0.0, 0.2])
            yaw = yaw + 2.5
        env.set_targets(pos, yaw)
        fused = env.control_torques().copy()
        ref = env.control_torques_reference()
        assert fused.shape == ref.shape == (3, 2, 7)
        assert np.abs(ref).max() > 1.0
        np.testing.assert_allclose(fused, ref, rtol=0, atol=1e-9)
        env.step()
    assert env.physics_error_count == 0


# ---------------------------------------------------------------- closed loop
def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_tracking_step_target():
    env = BimanualEnv(EnvConfig(num_envs=4), seed=0)
    env.reset()
    obs = env.observe()
    target = obs["ee_pos"] + np.array([0.1, 0.0, 0.0])
    target_yaw = obs["ee_yaw"] + np.radians(30)
    env.set_targets(target, target_yaw)
    np.testing.assert_array_equal(env.target_pos, target)  # inside TARGET_LOW/HIGH, not clipped
    for _ in range(int(env.cfg.policy_hz)):
        _, err = env.step()
        assert not err.any()
    obs = env.observe()
    pos_err = np.linalg.norm(obs["ee_pos"] - target, axis=-1)
    yaw_err = np.abs(_wrap(obs["ee_yaw"] - target_yaw))
    assert pos_err.max() < 0.005, pos_err
    assert np.degrees(yaw_err).max() < 3.0, np.degrees(yaw_err)
    # still flange down
    rot = env.backend.site_xmat[:, env.idx.ee].reshape(4, 2, 3, 3)
    assert np.all(rot[..., 2, 2] < -0.995)
    # and at rest
    assert np.abs(obs["qd"]).max() < 0.05
    assert env.physics_error_count == 0


def test_set_targets_clips_into_workspace():
    env = BimanualEnv(EnvConfig(num_envs=2), seed=0)
    env.reset()
    far = np.full((2, 2, 3), 10.0)
    far[..., 2] = -5.0
    env.set_targets(far, np.zeros((2, 2)))
    np.testing.assert_array_equal(env.target_pos[..., :2], np.broadcast_to(TARGET_HIGH[:2], (2, 2, 2)))
    np.testing.assert_array_equal(env.target_pos[..., 2], TARGET_LOW[2])


def _check_torques(env, tau):
    assert tau.shape == (env.num_envs, 2, 7)
    assert np.all(np.abs(tau) <= TORQUE_LIMIT + 1e-12), np.abs(tau).max(axis=(0, 1))
    np.testing.assert_array_equal(env.backend.ctrl[:, env.idx.act], tau)


def test_torques_within_limits_during_sweep():
    # policy_hz = control_hz: last_torque then shows every OSC update.
    env = BimanualEnv(EnvConfig(num_envs=4, policy_hz=100.0), seed=2)
    env.reset()
    peak = np.zeros(7)
    for k in range(150):
        pos, yaw = sweep_targets(env, k * env.dt)
        env.set_targets(pos, yaw)
        env.step()
        _check_torques(env, env.last_torque)
        peak = np.maximum(peak, np.abs(env.last_torque).max(axis=(0, 1)))
    assert env.physics_error_count == 0
    assert peak.max() > 5.0  # the arms really worked


def test_torques_clipped_for_far_targets():
    env = BimanualEnv(EnvConfig(num_envs=4, policy_hz=100.0), seed=3)
    env.reset()
    obs = env.observe()
    env.set_targets(obs["ee_pos"] + np.array([1.0, 0.0, 0.0]), obs["ee_yaw"] + np.pi / 2)
    # the unclipped OSC asks for more than the limits
    limit = env.torque_limit
    env.torque_limit = np.full(7, np.inf)
    raw = env.control_torques_reference()
    env.torque_limit = limit
    assert np.any(np.abs(raw) > TORQUE_LIMIT)
    saturated = np.zeros((4, 2, 7), dtype=bool)
    for _ in range(50):
        env.step()
        tau = env.last_torque
        _check_torques(env, tau)
        saturated |= np.abs(tau) == TORQUE_LIMIT
    assert saturated.any(), "no joint reached its torque limit: the clip was not exercised"
    assert saturated.any(axis=(0, 2)).all(), "each arm should saturate some joint"
    assert env.physics_error_count == 0
    assert np.all(np.isfinite(env.backend.qpos))


def test_pressing_box_on_table_is_stable():
    cfg = EnvConfig(num_envs=4)
    env = BimanualEnv(cfg, seed=4)
    rng = np.random.default_rng(4)
    layouts = []
    for _ in range(cfg.num_envs):
        lay = sample_layout(rng, cfg.scene, regions=("shared",))
        lay.yaw[:] = 0.0
        layouts.append(lay)
    env.reset(layouts=layouts)
    box = np.stack([lay.pos[0] for lay in layouts])
    height = np.stack([lay.size[0, 2] for lay in layouts])
    assert all(lay.region == ["shared"] for lay in layouts)
    arm = 1  # the right arm presses, the left one holds its home target
    target = env.target_pos.copy()
    target[:, arm, :2] = box[:, :2]
    target[:, arm, 2] = height + PAD_HALF[2] - 0.02
    yaw = env.target_yaw.copy()
    env.set_targets(target, yaw)
    force = []
    for k in range(int(2 * cfg.policy_hz)):
        _, err = env.step()
        assert not err.any(), f"physics error at step {k}"
        force.append(env.observe()["pad_force"][:, arm])
    obs = env.observe()
    assert env.physics_error_count == 0
    b = env.backend
    assert np.all(np.isfinite(b.qvel)) and np.all(np.isfinite(b.qpos))
    assert np.abs(obs["qd"]).max() < 0.5, np.abs(obs["qd"]).max()
    # the pad rests on the box top (it cannot reach the target 2 cm inside) and pushes down;
    # pad-box friction stops it short of the centre in x, so only its height is checked
    np.testing.assert_allclose(obs["ee_pos"][:, arm, 2], height + PAD_HALF[2], atol=0.01)
    assert np.all(np.abs(obs["ee_pos"][:, arm, :2] - box[:, :2]) < 0.1)
    assert np.all(np.asarray(force[-5:]) > 5.0), force[-1]
    # the box is still on the table, not shoved away (soft contacts let it creep ~1-2 cm)
    np.testing.assert_allclose(obs["box_pos"][:, 0, 2], height / 2, atol=0.01)
    assert np.linalg.norm(obs["box_pos"][:, 0, :2] - box[:, :2], axis=-1).max() < 0.03
