"""The batched environment: observations, seeding, rest stability, fault containment, layouts."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tandem.config import REGIONS, ConfigError, EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.box_pose import quat_yaw, wrap_box_yaw
from tandem.envs.layout import half_diagonal, sample_layout
from tandem.envs.scripted import sweep_targets

N_ARMS = 2


def _sweep(env, steps):
    for k in range(steps):
        env.set_targets(*sweep_targets(env, k * env.dt))
        env.step()


# ---------------------------------------------------------------- observations
def test_reset_observe_shapes():
    n, k = 3, 2
    env = BimanualEnv(EnvConfig(num_envs=n, scene=SceneConfig(n_boxes=k)), seed=0)
    env.reset()
    obs = env.observe()
    expected = {
        "q": (n, N_ARMS, 7),
        "qd": (n, N_ARMS, 7),
        "ee_pos": (n, N_ARMS, 3),
        "ee_quat": (n, N_ARMS, 4),
        "ee_yaw": (n, N_ARMS),
        "ee_linvel": (n, N_ARMS, 3),
        "pad_force": (n, N_ARMS),
        "pad_box_contact": (n, N_ARMS, k),
        "box_pos": (n, k, 3),
        "box_quat": (n, k, 4),
        "box_yaw": (n, k),
        "box_linvel": (n, k, 3),
        "box_angvel": (n, k, 3),
        "box_size": (n, k, 3),
        "time": (n,),
    }
    assert set(obs) == set(expected)
    for key, shape in expected.items():
        assert obs[key].shape == shape, key
        assert np.all(np.isfinite(obs[key])), key
    # the state is the sampled layout, at rest, at time 0
    for i, lay in enumerate(env.layouts):
        np.testing.assert_allclose(obs["box_pos"][i], lay.pos, atol=1e-12)
        np.testing.assert_allclose(obs["box_size"][i], lay.size, atol=1e-12)
        np.testing.assert_allclose(obs["box_yaw"][i], lay.yaw, atol=1e-12)
    np.testing.assert_array_equal(obs["time"], 0.0)
    np.testing.assert_array_equal(obs["qd"], 0.0)
    np.testing.assert_array_equal(obs["pad_force"], 0.0)
    assert not obs["pad_box_contact"].any()
    np.testing.assert_allclose(np.linalg.norm(obs["ee_quat"], axis=-1), 1.0)
    # targets start at the pads' own poses
    np.testing.assert_allclose(env.target_pos, obs["ee_pos"])
    np.testing.assert_allclose(env.target_yaw, obs["ee_yaw"])
    env.step()
    assert np.allclose(env.observe()["time"], env.dt)


def test_observation_velocities_match_mujoco():
    env = BimanualEnv(EnvConfig(num_envs=2), seed=3)
    env.reset()
    _sweep(env, 8)
    obs = env.observe()
    assert np.abs(obs["ee_linvel"]).max() > 0.01
    for i in range(env.num_envs):
        m, d = env.backend.get_model(i), env.backend.get_data(i)
        mujoco.mj_forward(m, d)
        for a in range(N_ARMS):
            res = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, env.idx.ee[a], res, 0)
            np.testing.assert_allclose(obs["ee_linvel"][i, a], res[3:], atol=1e-10)
            ref = np.zeros(4)
            mujoco.mju_mat2Quat(ref, d.site_xmat[env.idx.ee[a]])
            ref *= np.sign(ref[0])
            np.testing.assert_allclose(obs["ee_quat"][i, a], ref, atol=1e-10)
        res = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, env.idx.box_body[0], res, 0)
        np.testing.assert_allclose(obs["box_angvel"][i, 0], res[:3], atol=1e-10)
        np.testing.assert_allclose(obs["box_linvel"][i, 0], res[3:], atol=1e-10)


def test_box_size_follows_the_wrapped_yaw():
    """A box turned a quarter turn reports the wrapped yaw and its x and y sides swapped."""
    from dataclasses import replace

    env = BimanualEnv(EnvConfig(num_envs=3), seed=0)
    env.reset()
    size = np.array([[0.20, 0.30, 0.14]])
    lays = [replace(env.layouts[0], yaw=np.array([yaw]), size=size) for yaw in (0.1, 1.6, -1.5)]
    env.reset(np.arange(3), lays)
    obs = env.observe()
    np.testing.assert_allclose(obs["box_yaw"][:, 0], [0.1, 1.6 - np.pi / 2, -1.5 + np.pi / 2], atol=1e-6)
    swapped = [0.30, 0.20, 0.14]
    np.testing.assert_allclose(obs["box_size"][:, 0], [[0.20, 0.30, 0.14], swapped, swapped], atol=1e-9)


def test_box_randomisation_reaches_the_physics():
    env = BimanualEnv(EnvConfig(num_envs=3, scene=SceneConfig(n_boxes=2)), seed=5)
    env.reset()
    for i, lay in enumerate(env.layouts):
        m = env.backend.get_model(i)
        for k in range(2):
            g, b = env.idx.box_geom[k], env.idx.box_body[k]
            np.testing.assert_allclose(m.geom_size[g], lay.size[k] / 2)
            assert m.geom_friction[g, 0] == pytest.approx(lay.friction[k])
            assert m.body_mass[b] == pytest.approx(lay.mass[k])
    sizes = np.stack([lay.size for lay in env.layouts])
    assert np.ptp(sizes[:, 0, 0]) > 0  # differs between simulations


def test_partial_reset_leaves_other_envs_alone():
    env = BimanualEnv(EnvConfig(num_envs=3), seed=6)
    env.reset()
    _sweep(env, 4)
    before = env.backend.qpos.copy()
    old = env.layouts[1]
    env.reset(np.array([1]))
    after = env.backend.qpos
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    assert env.layouts[1] is not old
    assert not np.array_equal(after[1], before[1])
    np.testing.assert_array_equal(env.episode_count, [1, 2, 1])
    np.testing.assert_array_equal(env.step_count, [4, 0, 4])
    with pytest.raises(ValueError):
        env.reset(np.array([0, 1]), layouts=[old])


# ---------------------------------------------------------------- seeding
def test_same_seed_same_trajectory():
    cfg = EnvConfig(num_envs=3)
    a, b = BimanualEnv(cfg, seed=11), BimanualEnv(cfg, seed=11)
    a.reset()
    b.reset()
    np.testing.assert_array_equal(a.backend.qpos, b.backend.qpos)
    q0 = a.backend.qpos.copy()
    for k in range(10):
        pos, yaw = sweep_targets(a, k * a.dt)
        a.set_targets(pos, yaw)
        b.set_targets(pos, yaw)
        a.step()
        b.step()
    assert np.array_equal(a.backend.qpos, b.backend.qpos)
    assert np.array_equal(a.backend.qvel, b.backend.qvel)
    assert np.abs(a.backend.qpos - q0).max() > 0.05  # the arms really moved
    # and the next episode's layouts are the same too
    a.reset()
    b.reset()
    np.testing.assert_array_equal(a.backend.qpos, b.backend.qpos)


def test_different_seed_different_layout():
    cfg = EnvConfig(num_envs=3)
    a, b = BimanualEnv(cfg, seed=11), BimanualEnv(cfg, seed=12)
    a.reset()
    b.reset()
    for la, lb in zip(a.layouts, b.layouts, strict=True):
        assert not np.allclose(la.pos, lb.pos)
        assert not np.allclose(la.size, lb.size)
    # and simulations within one env differ from each other
    assert not np.allclose(a.layouts[0].pos, a.layouts[1].pos)


# ---------------------------------------------------------------- rest stability
def _quat_angle(q0, q1):
    dot = np.abs(np.sum(q0 * q1, axis=-1))
    return 2 * np.arccos(np.clip(dot, -1.0, 1.0))


@pytest.mark.parametrize("n_boxes", [1, 2])
def test_boxes_at_rest_stay_put(n_boxes):
    env = BimanualEnv(EnvConfig(num_envs=6, scene=SceneConfig(n_boxes=n_boxes)), seed=7)
    env.reset()
    start = env.observe()
    ee0 = start["ee_pos"]
    for _ in range(int(env.cfg.policy_hz)):
        _, err = env.step()
        assert not err.any()
    obs = env.observe()
    moved = np.linalg.norm(obs["box_pos"] - start["box_pos"], axis=-1)
    turned = _quat_angle(obs["box_quat"], start["box_quat"])
    assert moved.max() < 0.001, moved
    assert turned.max() < 0.01, turned
    assert np.abs(obs["box_linvel"]).max() < 0.01
    sizes = obs["box_size"]
    np.testing.assert_allclose(obs["box_pos"][..., 2], sizes[..., 2] / 2, atol=0.001)
    # the arms hold their home poses too
    assert np.linalg.norm(obs["ee_pos"] - ee0, axis=-1).max() < 0.005
    assert env.physics_error_count == 0


# ---------------------------------------------------------------- fault containment
def _fault_nan_qpos(env):
    env.backend.qpos[1, env.idx.qpos[1, 3]] = np.nan


def _fault_huge_qvel(env):
    env.backend.qvel[1, env.idx.dof[0, 1]] = 1e6


def _fault_runaway_box(env):
    env.backend.qvel[1, env.idx.box_dof[0] + 2] = 100.0  # launched upwards at 100 m/s


FAULTS = {"nan-qpos": _fault_nan_qpos, "huge-qvel": _fault_huge_qvel, "runaway-box": _fault_runaway_box}


@pytest.fixture
def log_in_tmp(tmp_path, monkeypatch):
    """MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory: keep it out of the repo."""
    monkeypatch.chdir(tmp_path)


def _faulted_pair(fault):
    cfg = EnvConfig(num_envs=4)
    env, twin = BimanualEnv(cfg, seed=0), BimanualEnv(cfg, seed=0)
    env.reset()
    twin.reset()
    FAULTS[fault](env)
    _, err = env.step()
    twin.step()
    return env, twin, err


@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_does_not_spread(fault, log_in_tmp):
    env, twin, _ = _faulted_pair(fault)
    b = env.backend
    assert np.all(np.isfinite(b.qpos)) and np.all(np.isfinite(b.qvel))
    for i in (0, 2, 3):
        np.testing.assert_array_equal(b.qpos[i], twin.backend.qpos[i])
        np.testing.assert_array_equal(b.qvel[i], twin.backend.qvel[i])
    # the others keep stepping normally afterwards
    for _ in range(3):
        env.step()
        twin.step()
    for i in (0, 2, 3):
        np.testing.assert_array_equal(b.qpos[i], twin.backend.qpos[i])
    np.testing.assert_array_equal(env.step_count[[0, 2, 3]], 4)


def _check_flagged_and_reset(env, err):
    np.testing.assert_array_equal(err, [False, True, False, False])
    assert env.physics_error_count == 1
    obs = env.observe()
    # env 1 was reset to a fresh layout: its box rests on the table where the layout says
    lay = env.layouts[1]
    np.testing.assert_allclose(obs["box_pos"][1], lay.pos, atol=1e-9)
    assert env.step_count[1] == 0
    assert env.episode_count[1] == 2
    np.testing.assert_array_equal(env.episode_count[[0, 2, 3]], 1)


def test_runaway_flagged_and_reset(log_in_tmp):
    env, _, err = _faulted_pair("runaway-box")
    _check_flagged_and_reset(env, err)


@pytest.mark.parametrize("fault", ["nan-qpos", "huge-qvel"])
def test_mujoco_detected_fault_flagged_and_reset(fault, log_in_tmp):
    env, _, err = _faulted_pair(fault)
    _check_flagged_and_reset(env, err)


# ---------------------------------------------------------------- layout sampler
@pytest.mark.parametrize("n_boxes", [1, 2])
def test_layout_sampler_valid(n_boxes):
    scene = SceneConfig(n_boxes=n_boxes)
    bin_half = scene.bin_half + scene.bin_wall_thickness
    bin_xy = np.asarray(scene.bin_center)
    seen_regions = set()
    for seed in range(50):
        lay = sample_layout(np.random.default_rng(seed), scene)
        assert lay.pos.shape == (n_boxes, 3) and lay.size.shape == (n_boxes, 3)
        assert len(lay.region) == n_boxes
        r = half_diagonal(lay.size)
        for k in range(n_boxes):
            assert lay.region[k] in REGIONS
            seen_regions.add(lay.region[k])
            assert scene.region(lay.region[k]).contains(lay.pos[k, :2]), (seed, k, lay.region[k], lay.pos[k])
            # the circumscribed circle is clear of the bin's outer square
            d = np.maximum(np.abs(lay.pos[k, :2] - bin_xy) - bin_half, 0.0)
            assert np.linalg.norm(d) > r[k], (seed, k)
            assert lay.pos[k, 2] == pytest.approx(lay.size[k, 2] / 2)
            for j in range(k):
                assert np.linalg.norm(lay.pos[k, :2] - lay.pos[j, :2]) > r[k] + r[j], (seed, j, k)
        assert np.all(lay.yaw >= -np.pi / 4) and np.all(lay.yaw < np.pi / 4)
        lo, hi = scene.box_footprint
        assert np.all((lay.size[:, :2] >= lo) & (lay.size[:, :2] <= hi))
        assert np.all((lay.size[:, 2] >= scene.box_height[0]) & (lay.size[:, 2] <= scene.box_height[1]))
        assert np.all((lay.mass >= scene.box_mass[0]) & (lay.mass <= scene.box_mass[1]))
        assert np.all((lay.friction >= scene.box_friction[0]) & (lay.friction <= scene.box_friction[1]))
    assert seen_regions == set(REGIONS)


def test_layout_pinned_regions():
    scene = SceneConfig(n_boxes=2)
    for seed in range(10):
        lay = sample_layout(np.random.default_rng(seed), scene, regions=("left_only", "right_only"))
        assert lay.region == ["left_only", "right_only"]
        assert scene.left_only.contains(lay.pos[0, :2]) and scene.right_only.contains(lay.pos[1, :2])
    lay = sample_layout(np.random.default_rng(0), SceneConfig(), regions=("shared",))
    assert lay.region == ["shared"] and SceneConfig().shared.contains(lay.pos[0, :2])
    with pytest.raises(ConfigError, match="nowhere"):
        sample_layout(np.random.default_rng(0), scene, regions=("nowhere",))


def test_layout_that_fits_nowhere_is_drawn_again_and_others_are_unchanged():
    # Two of the largest boxes can leave the second one no room in any region: about 1 %
    # of first draws with these sizes (RL from scratch hit one with the default sizes after about
    # 33,000 two-object training episodes).
    import dataclasses

    from tandem.envs import layout as layout_mod

    scene = dataclasses.replace(SceneConfig(n_boxes=2), box_footprint=(0.28, 0.30))
    redrawn = 0
    for i in range(300):
        first = layout_mod._draw(np.random.default_rng(i), scene, REGIONS, False, (-np.pi / 4, np.pi / 4), 200)
        lay = sample_layout(np.random.default_rng(i), scene)  # never raises
        if first is None:
            redrawn += 1
        else:
            np.testing.assert_array_equal(lay.pos, first.pos)
        assert np.linalg.norm(lay.pos[0, :2] - lay.pos[1, :2]) > half_diagonal(lay.size).sum()
    assert redrawn > 0
    with pytest.raises(RuntimeError, match="box_footprint"):
        sample_layout(np.random.default_rng(0), scene, regions=("shared", "shared"))


def test_layout_sampler_deterministic():
    scene = SceneConfig(n_boxes=2)
    a = sample_layout(np.random.default_rng(3), scene)
    b = sample_layout(np.random.default_rng(3), scene)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.size, b.size)
    assert a.region == b.region


def test_yaw_helpers():
    yaw = np.array([0.0, np.pi / 4, -np.pi / 4, np.pi / 2 + 0.1, -3.0])
    w = wrap_box_yaw(yaw)
    assert np.all((w >= -np.pi / 4) & (w < np.pi / 4))
    np.testing.assert_allclose(np.cos(4 * w), np.cos(4 * yaw), atol=1e-12)  # same modulo pi/2
    np.testing.assert_allclose(w[[0, 1, 2, 3]], [0.0, -np.pi / 4, -np.pi / 4, 0.1], atol=1e-12)
    quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    np.testing.assert_allclose(np.exp(1j * quat_yaw(quat)), np.exp(1j * yaw), atol=1e-12)


def test_bench_json_names_the_machine(tmp_path):
    import json
    import os

    from tandem.bench import BenchArgs, cpu_model, run_bench

    out = tmp_path / "bench.json"
    r = run_bench(BenchArgs(env=EnvConfig(num_envs=2), steps=2, warmup=1, json=str(out)), progress=False)
    data = json.loads(out.read_text())
    assert data["env_policy_steps_per_s"] == r["env_policy_steps_per_s"] > 0
    m = data["machine"]
    assert m["cpu_model"] == cpu_model() and m["cpu_count"] == os.cpu_count() and len(m["load_average"]) == 3
