"""Evaluation options: --first-seed, and each perturbation's effect (physics, shove, pose noise)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stand_ins import zero_library

from tandem.cli import main
from tandem.config import ConfigError, EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.box_pose import quat_yaw
from tandem.envs.layout import sample_layout
from tandem.envs.perturb import ObservationNoise, PerturbConfig
from tandem.envs.scripted import sweep_targets
from tandem.eval.run import EvalArgs, evaluate
from tandem.skills import registry as _skills
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.layouts import task_layouts

OMEGA_DIM, WAIT = _skills.omega_dim(), _skills.wait_id()


LIB = zero_library()
POSE_KEYS = {"box_pos", "box_quat", "box_yaw", "box_size"}


def _env(n=3, boxes=1, perturb=None, seed=0):
    cfg = EnvConfig(num_envs=n, scene=SceneConfig(n_boxes=boxes))
    env = BimanualEnv(cfg, seed=seed, perturb=perturb)
    env.reset(None, task_layouts(cfg.scene, "eval", 0, 0, n))
    return env


# ---------------------------------------------------------------- the config
@pytest.mark.parametrize(
    "field, value, flag",
    [
        ("mass_scale", 0.0, "--perturb.mass-scale"),
        ("mass_scale", float("nan"), "--perturb.mass-scale"),
        ("friction_scale", -1.0, "--perturb.friction-scale"),
        ("pose_noise_pos", 0.5, "--perturb.pose-noise-pos"),
        ("pose_noise_yaw", -0.1, "--perturb.pose-noise-yaw"),
        ("shove_speed", 10.0, "--perturb.shove-speed"),
        ("shove_time", -1.0, "--perturb.shove-time"),
        ("shove_box", 2, "--perturb.shove-box"),
    ],
)
def test_perturb_config_refuses_values_out_of_range_naming_the_flag(field, value, flag):
    with pytest.raises(ConfigError, match=f"^{flag} .*: accepted"):
        PerturbConfig(**{field: value})


def test_cli_refuses_bad_values_naming_the_flag_without_a_traceback(capsys):
    def error(argv):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code != 0
        text = f"{e.value.code} {capsys.readouterr().err}"
        assert "Traceback" not in text
        return " ".join(text.split())  # tyro wraps its message in a box

    assert "--perturb.mass-scale 0.0: accepted a number > 0 and <= 10.0" in error(["eval", "--perturb.mass-scale", "0"])
    shove_box = ["eval", "--objects", "1", "--perturb.shove-speed", "1", "--perturb.shove-box", "1"]
    assert "--perturb.shove-box 1: accepted 0..0: the task has 1 box(es)" in error(shove_box)
    assert "--first-seed -1: accepted an integer >= 0" in error(["eval", "--first-seed", "-1"])


def test_describe_names_each_perturbation():
    assert PerturbConfig().describe() == "nominal" and PerturbConfig().nominal
    cfg = PerturbConfig(mass_scale=1.5, friction_scale=0.7, pose_noise_pos=0.01, pose_noise_yaw=0.05, shove_speed=1)
    assert cfg.describe() == "mass x1.5, friction x0.7, pose noise 1 cm / 0.05 rad, shove 1 m/s at 2 s"
    assert not cfg.nominal


# ---------------------------------------------------------------- physics
def test_nominal_perturbation_leaves_the_sims_as_the_layouts_say_and_the_trajectory_unchanged():
    plain, nominal = _env(), _env(perturb=PerturbConfig())
    ix = plain.idx
    for i, lay in enumerate(nominal.layouts):
        m = nominal.backend.get_model(i)
        np.testing.assert_array_equal(m.body_mass[ix.box_body], lay.mass)
        np.testing.assert_array_equal(m.geom_friction[ix.box_geom, 0], lay.friction)
    for k in range(20):
        for env in (plain, nominal):
            env.set_targets(*sweep_targets(env, k * env.dt))
            env.step()
    np.testing.assert_array_equal(plain.backend.qpos, nominal.backend.qpos)
    np.testing.assert_array_equal(plain.backend.qvel, nominal.backend.qvel)
    obs = nominal.observe()
    assert ObservationNoise(PerturbConfig(), seed=0)(obs) is obs  # nothing drawn, nothing copied


def test_mass_scale_scales_every_box_mass_and_inertia_in_the_sims():
    plain, heavy = _env(boxes=2), _env(boxes=2, perturb=PerturbConfig(mass_scale=1.5))
    ix = heavy.idx
    for i, lay in enumerate(heavy.layouts):
        m, m0 = heavy.backend.get_model(i), plain.backend.get_model(i)
        np.testing.assert_allclose(m.body_mass[ix.box_body], 1.5 * lay.mass)
        np.testing.assert_allclose(m.body_inertia[ix.box_body], 1.5 * m0.body_inertia[ix.box_body])
        others = np.setdiff1d(np.arange(m.nbody), ix.box_body)
        np.testing.assert_array_equal(m.body_mass[others], m0.body_mass[others])


def test_friction_scale_scales_the_friction_of_every_contact_of_the_box():
    plain, slippery = _env(), _env(perturb=PerturbConfig(friction_scale=0.7))
    plain.step(), slippery.step()
    box = plain.idx.box_geom[0]
    for i in range(plain.num_envs):
        f0, f1 = ({}, {})
        for d, f in ((plain.backend.get_data(i), f0), (slippery.backend.get_data(i), f1)):
            for c in range(d.ncon):
                pair = (int(d.contact.geom1[c]), int(d.contact.geom2[c]))
                if box in pair:
                    f[pair] = d.contact.friction[c, 0]
        assert f0 and f0.keys() == f1.keys()  # the box rests on the table
        for pair in f0:
            assert f1[pair] == pytest.approx(0.7 * f0[pair])
        # and not only the box's own coefficient: the table's (1.0) is the larger one here
        np.testing.assert_allclose(
            slippery.backend.get_model(i).geom_friction[:, 0], 0.7 * plain.backend.get_model(i).geom_friction[:, 0]
        )


def test_shove_sets_the_box_velocity_at_the_given_step_once_per_episode():
    speed, at = 1.0, 0.15  # policy step 3
    cfg = PerturbConfig(shove_speed=speed, shove_time=at, shove_direction=np.pi / 2)
    plain, shoved = _env(n=2), _env(n=2, perturb=cfg)
    ix = shoved.idx
    d = ix.box_dof[0]
    for _ in range(3):
        plain.step(), shoved.step()
    np.testing.assert_array_equal(plain.backend.qvel, shoved.backend.qvel)  # nothing before the shove time
    y0 = shoved.observe()["box_pos"][:, 0, 1].copy()
    plain.step(), shoved.step()
    v = shoved.observe()["box_linvel"][:, 0]
    assert np.all(v[:, 1] > 0.3 * speed) and np.all(v[:, 1] <= speed) and np.allclose(v[:, 0], 0.0, atol=0.05)
    assert np.all(shoved.observe()["box_pos"][:, 0, 1] > y0 + 0.01)
    assert np.abs(plain.backend.qvel[:, d : d + 2]).max() < 1e-3
    for _ in range(40):  # 2 s on: the box has stopped and is not shoved again
        shoved.step()
    assert np.abs(shoved.observe()["box_linvel"]).max() < 0.05
    shoved.reset(np.array([0]), task_layouts(shoved.cfg.scene, "eval", 0, 0, 1))  # a new episode: shoved again
    for _ in range(4):
        shoved.step()
    assert shoved.observe()["box_linvel"][0, 0, 1] > 0.3 * speed


def test_shove_directions_are_drawn_per_env_and_reproducible():
    cfg = PerturbConfig(shove_speed=1.0, shove_time=0.0)
    runs = []
    for _ in range(2):
        env = _env(n=4, perturb=cfg)
        env.step()
        runs.append(env.observe()["box_linvel"][:, 0, :2])
    np.testing.assert_array_equal(runs[0], runs[1])
    angles = np.arctan2(runs[0][:, 1], runs[0][:, 0])
    assert np.ptp(angles) > 0.5


# ---------------------------------------------------------------- observation noise
def test_pose_noise_changes_only_the_box_pose_with_the_given_spread():
    env = _env(n=50, boxes=2)
    obs = env.observe()
    noisy = ObservationNoise(PerturbConfig(pose_noise_pos=0.01, pose_noise_yaw=0.05), seed=0)(obs)
    for key in set(obs) - POSE_KEYS:
        np.testing.assert_array_equal(noisy[key], obs[key])
    d_pos = noisy["box_pos"] - obs["box_pos"]
    d_yaw = quat_yaw(noisy["box_quat"]) - quat_yaw(obs["box_quat"])
    d_yaw = (d_yaw + np.pi) % (2 * np.pi) - np.pi
    assert 0.008 < d_pos.std() < 0.012 and abs(d_pos.mean()) < 0.002
    assert 0.04 < d_yaw.std() < 0.06
    np.testing.assert_allclose(np.linalg.norm(noisy["box_quat"], axis=-1), 1.0)
    np.testing.assert_allclose(obs["box_pos"], env.observe()["box_pos"])  # the input is not modified


def test_pose_noise_across_the_yaw_wrap_swaps_the_observed_sizes_as_a_turn_would():
    env = _env(n=1)
    obs = env.observe()
    yaw = np.pi / 4 - 0.01  # noise above 0.01 rad turns it past the wrap, to about -pi/4
    obs["box_quat"] = np.array([[[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]]])
    obs["box_yaw"] = np.array([[yaw]])
    obs["box_size"] = np.array([[[0.2, 0.3, 0.14]]])
    noise = ObservationNoise(PerturbConfig(pose_noise_yaw=0.05), seed=0)
    seen = [noise(obs) for _ in range(40)]
    crossed = [s for s in seen if s["box_yaw"][0, 0] < 0]
    kept = [s for s in seen if s["box_yaw"][0, 0] > 0]
    assert crossed and kept
    assert all(s["box_size"][0, 0].tolist() == [0.3, 0.2, 0.14] for s in crossed)
    assert all(s["box_size"][0, 0].tolist() == [0.2, 0.3, 0.14] for s in kept)


class _Waits:
    """Always waits, and records the box positions it was shown."""

    def __init__(self):
        self.seen = []

    def reset(self, env_ids, layouts):
        pass

    def decide(self, req):
        self.seen.append(req.obs["box_pos"].copy())
        n = req.env_ids.size
        return Decision(np.full((n, 2), WAIT), np.zeros((n, 2), int), np.zeros((n, 2, OMEGA_DIM)))


def test_pose_noise_reaches_the_scheduler_but_not_the_physics_or_the_metrics():
    scene = SceneConfig(n_boxes=1)
    # Boxes in the shared region, 0.3 rad from a lifting yaw: stage 1. Seen through 0.5 rad of
    # noise they often look aligned (stage 2), which the metrics must not count.
    layouts = [sample_layout(np.random.default_rng(i), scene, regions=("shared",)) for i in range(3)]
    for lay in layouts:
        lay.yaw[:] = 0.3
    runs = {}
    for name, cfg in (("plain", None), ("noisy", PerturbConfig(pose_noise_pos=0.02, pose_noise_yaw=0.5))):
        ex = Executor(LIB, n_objects=1, num_envs=3, seed=5, time_limit=1.5, perturb=cfg)
        sched = _Waits()
        res = ex.run(sched, layouts)
        runs[name] = (ex, sched, res)
    (ex0, s0, r0), (ex1, s1, r1) = runs["plain"], runs["noisy"]
    np.testing.assert_array_equal(ex0.env.backend.qpos, ex1.env.backend.qpos)  # the same physics
    np.testing.assert_array_equal(ex0.true_obs["box_pos"], ex1.true_obs["box_pos"])
    assert [r.max_stage for r in r0] == [(1,)] * 3
    assert [(r.cp, r.ed, r.max_stage) for r in r0] == [(r.cp, r.ed, r.max_stage) for r in r1]
    assert len(s0.seen) == len(s1.seen)
    assert all(np.abs(a - b).max() > 1e-3 for a, b in zip(s0.seen, s1.seen, strict=True))  # what it saw
    assert ex0.obs is ex0.true_obs and np.abs(ex1.obs["box_pos"] - ex1.true_obs["box_pos"]).max() > 1e-3


# ---------------------------------------------------------------- tandem eval
def _records(tmp_path, name, **kw):
    rec = tmp_path / f"{name}.jsonl"
    args = EvalArgs(method="expert", objects=1, episodes=2, num_envs=2, records=str(rec), **kw)
    r = evaluate(args, library=LIB, progress=False)
    return r, [json.loads(line) for line in rec.read_text().splitlines()]


def test_first_seed_picks_the_layout_stream_and_is_reproducible(tmp_path):
    r01, rec01 = _records(tmp_path, "s01", seeds=2)
    r1, rec1 = _records(tmp_path, "s1", seeds=1, first_seed=1)
    assert [p["seed"] for p in r1["per_seed"]] == [1] and r1["first_seed"] == 1
    # seed 1 is seed 1 whatever the first seed: the same layouts, the same episodes
    assert rec1 == [r for r in rec01 if r["seed"] == 1]
    assert r1["per_seed"] == r01["per_seed"][1:]
    # another first seed: other layouts (the expert's first choices read them), reproducibly
    _, rec7 = _records(tmp_path, "s7", seeds=1, first_seed=7)
    _, rec7b = _records(tmp_path, "s7b", seeds=1, first_seed=7)
    assert rec7 == rec7b
    first = [r["schedule"][0][0]["omega"] + r["schedule"][1][0]["omega"] for r in rec7]
    assert first != [r["schedule"][0][0]["omega"] + r["schedule"][1][0]["omega"] for r in rec1]


def test_eval_json_records_the_first_seed_and_the_perturbation(tmp_path):
    out = tmp_path / "m.json"
    cfg = PerturbConfig(mass_scale=1.5, shove_speed=1.0)
    args = EvalArgs(method="expert", objects=1, episodes=1, seeds=1, num_envs=1, first_seed=3, perturb=cfg)
    args.json = str(out)
    r = evaluate(args, library=LIB, progress=False)
    data = json.loads(out.read_text())
    assert data == r
    assert data["first_seed"] == 3 and data["per_seed"][0]["seed"] == 3
    assert data["perturb"] == cfg.to_dict() and PerturbConfig(**data["perturb"]) == cfg
    assert data["perturbation"] == "mass x1.5, shove 1 m/s at 2 s"
    nominal = evaluate(EvalArgs(method="expert", objects=1, episodes=1, seeds=1, num_envs=1), LIB, progress=False)
    assert nominal["first_seed"] == 0 and nominal["perturbation"] == "nominal"
    assert nominal["perturb"] == PerturbConfig().to_dict()
