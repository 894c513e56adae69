"""The RL baselines: rl-scratch's reward terms, hrl's action encoding and episodes, tiny trainings
that change weights and resume, and `tandem eval` on just-trained checkpoints."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file
from stand_ins import zero_library

from tandem.baselines import hrl, rl_scratch
from tandem.baselines.checkpoint import checkpoint_dir, library_env_steps
from tandem.baselines.train import TrainBaselineArgs, train_baseline
from tandem.config import ConfigError, PPOConfig, SceneConfig
from tandem.eval.run import EvalArgs, evaluate
from tandem.skills import registry
from tandem.skills.base import tanh_kernel
from tandem.skills.rotate import distance_to_box
from tandem.task.observation import ARM_DIM, OBJ_DIM, task_obs_dim

OMEGA_DIM, SKILLS, skill_id, TASK_OBS_DIM = registry.omega_dim(), registry.skills(), registry.skill_id, task_obs_dim()

SCENE1 = SceneConfig(n_boxes=1)
SCENE2 = SceneConfig(n_boxes=2)
SIZE = (0.24, 0.26, 0.14)


LIB = zero_library()
TINY = {"n_steps": 8, "batch_size": 16, "n_epochs": 1, "net_arch": (16,), "checkpoint_every": 1, "stop_success": 2.0}


def _obs(box_pos, box_yaw, pads, force=(0.0, 0.0), speed=0.0):
    """An observation dict of N envs with K boxes of SIZE at the given poses."""
    box_pos = np.asarray(box_pos, float)
    n, k = box_pos.shape[:2]
    vel = np.zeros((n, k, 3))
    vel[..., 0] = speed
    return {
        "box_pos": box_pos,
        "box_yaw": np.asarray(box_yaw, float),
        "box_size": np.broadcast_to(np.array(SIZE), (n, k, 3)).copy(),
        "box_linvel": vel,
        "ee_pos": np.asarray(pads, float),
        "pad_force": np.broadcast_to(np.asarray(force, float), (n, 2)).copy(),
        "pad_box_contact": np.zeros((n, 2, k), dtype=bool),
    }


# ------------------------------------------------------------------------------- rl-scratch
def test_rl_scratch_reward_terms_on_hand_made_states():
    s = rl_scratch.RLScratchRewards()
    z = SIZE[2] / 2
    pads = [[[0.45, 0.30 + 0.14, z], [0.45, 0.30 - 0.14, z]], [[0.26, 0.14, z], [0.26, -0.14, z]]]
    pads += [[[-0.30, 0.20, 0.30], [-0.30, -0.20, 0.30]]] * 2
    obs = _obs(
        [
            [[0.45, 0.30, z]],  # left-only region, turned: stage 0
            [[0.26, 0.00, z + 0.10]],  # lifted between the pads after aligning
            [[-0.30, 0.00, z + 0.02]],  # in the bin, at rest: solved
            [[-0.30, 0.00, z + 0.02]],  # in the bin, still moving
        ],
        [[0.5], [0.0], [0.0], [0.0]],
        pads,
        force=(20.0, 20.0),
        speed=0.0,
    )
    obs["box_linvel"][3, 0, 0] = 0.3
    max_stage = np.array([[0], [2], [3], [3]])
    t = rl_scratch.reward_terms(s, SCENE1, obs, max_stage, power=np.array([100.0, 0.0, 0.0, 0.0]))
    # Stage 0, left-only: partial shaping, nothing for lift and bin.
    d_shared = np.hypot(0.45 - SCENE1.shared.x[1], 0.30 - SCENE1.shared.y[1])
    assert t["r_shared"][0] == pytest.approx(s.shared * tanh_kernel(d_shared, s.sigma_shared))
    assert t["r_align"][0] == pytest.approx(s.align * tanh_kernel(0.5, s.sigma_align))
    assert t["r_lift"][0] == 0.0 and t["r_bin"][0] == 0.0 and t["r_stage"][0] == 0.0
    d_pads = [distance_to_box(np.array([p]), obs["box_pos"][0], obs["box_yaw"][0], obs["box_size"][0]) for p in pads[0]]
    assert t["r_reach"][0] == pytest.approx(s.reach * tanh_kernel(np.mean(d_pads), s.sigma_reach))
    assert t["c_energy"][0] == pytest.approx(-s.energy * 100.0)
    # Lifted after aligning: the passed stages stay full, lift and bin terms count.
    assert t["r_shared"][1] == pytest.approx(s.shared) and t["r_align"][1] == pytest.approx(s.align)
    assert t["r_stage"][1] == pytest.approx(s.stage * 2 / 3)
    assert t["r_lift"][1] == pytest.approx(s.lift * 0.10 / s.lift_height)
    d_bin = np.hypot(0.26 - SCENE1.bin_center[0], 0.0)
    assert t["r_bin"][1] == pytest.approx(s.bin * tanh_kernel(d_bin, s.sigma_bin))
    # In the bin: every term full; the success bonus only at rest.
    for name in ("r_stage", "r_reach", "r_shared", "r_align", "r_lift", "r_bin"):
        assert t[name][2] == pytest.approx(getattr(s, name[2:])), name
    assert t["r_suc"].tolist() == [0.0, 0.0, s.success, 0.0]


def test_rl_scratch_next_object_and_two_object_means():
    inside = np.array([[True, False], [False, False], [False, False]])
    stage = np.array([[3, 0], [1, 2], [1, 1]])
    assert rl_scratch.next_object(stage, inside).tolist() == [1, 1, 0]
    z = SIZE[2] / 2
    obs = _obs([[[-0.30, 0.0, z], [0.45, 0.30, z]]], [[0.0, 0.5]], [[[0.0, 0.3, 0.3], [0.0, -0.3, 0.3]]])
    t = rl_scratch.reward_terms(rl_scratch.RLScratchRewards(), SCENE2, obs, np.array([[3, 0]]), np.zeros(1))
    assert t["r_stage"][0] == pytest.approx(0.5)  # CP: one of two objects done
    assert t["r_lift"][0] == pytest.approx(0.5 * 0.5)  # full for the box in the bin, 0 for the other


def test_rl_scratch_task_steps_and_remembers_stages_per_episode():
    cfg = rl_scratch.RLScratchConfig(objects=2, num_envs=3)
    task = rl_scratch.make_task(cfg, seed=0)
    obs = task.reset(seed=0)
    assert obs.shape == (3, 40 + 25 * 2 + 3) and task.max_episode_steps == 400
    assert task.action_dim == 8
    obs, rew, term, trunc, ex = task.step(np.zeros((3, 8)))
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert {"r_stage", "r_reach", "r_shared", "r_align", "r_lift", "r_bin", "r_suc", "c_energy"} <= set(ex)
    # Every training layout starts boxes on the table in a task region.
    assert (task.env.observe()["box_pos"][..., 2] > 0.05).all()
    # The remembered stages hold within an episode and restart with the next one.
    task.step(np.zeros((3, 8)))
    spec, view = task.spec, task.view()
    spec.score(view, np.zeros(3))
    now = spec.max_stage(view).copy()
    spec._max_stage = np.full_like(now, 3)
    assert (spec.max_stage(view) == 3).all()
    view.obs["time"] = np.zeros(3)
    assert np.array_equal(spec.max_stage(view), now)


# ------------------------------------------------------------------------------- hrl encoding
def _frame(n, sizes):
    """Task-observation frames [n, D] with objects of the given sizes present."""
    f = np.zeros((n, TASK_OBS_DIM), np.float32)
    for k, size in enumerate(sizes):
        o = 2 * ARM_DIM + k * OBJ_DIM
        f[:, o] = 1.0
        f[:, o + 6 : o + 9] = size
    return f


def test_hrl_actions_decode_into_the_expert_ranges():
    cfg = hrl.HRLConfig(objects=2, omega_bins=5)
    nvec = hrl.action_nvec(cfg)
    assert nvec.tolist() == [len(SKILLS), 2, 5, 5, 5] * 2
    rng = np.random.default_rng(0)
    acts = rng.integers(0, nvec, size=(500, len(nvec)))
    sizes = [(0.22, 0.28, 0.12), (0.30, 0.20, 0.16)]
    dec = hrl.decode(acts, _frame(500, sizes), cfg, SCENE2)
    assert dec.skill.shape == (500, 2) and dec.omega.shape == (500, 2, OMEGA_DIM)
    assert np.array_equal(dec.skill, acts.reshape(500, 2, 5)[..., 0])
    assert np.array_equal(dec.obj, acts.reshape(500, 2, 5)[..., 1])
    for arm in (0, 1):
        for s, dims in hrl.omega_ranges(SCENE2, cfg, np.array([sz[1] for sz in sizes])).items():
            sel = dec.skill[:, arm] == s
            assert sel.any()
            om = dec.omega[sel, arm]
            objs = dec.obj[sel, arm]
            used = {i for i, _, _ in dims}
            for index, lo, hi in dims:
                lo, hi = np.broadcast_to(lo, (2,))[objs], np.broadcast_to(hi, (2,))[objs]
                assert ((om[:, index] >= lo - 1e-12) & (om[:, index] <= hi + 1e-12)).all(), (SKILLS[s], index)
            if s == skill_id("bi_pick_place"):
                z = SCENE2.bin_wall_thickness + np.array([sz[2] for sz in sizes])[objs] / 2
                np.testing.assert_allclose(om[:, 2], z)
                used.add(2)
            for index in set(range(OMEGA_DIM)) - used:
                assert (om[:, index] == 0).all()
    # The end bins hit the ends of the range.
    push = skill_id("push")
    lo_hi = hrl.decode(np.array([[push, 0, 0, 0, 0, push, 0, 4, 4, 0]]), _frame(1, sizes), cfg, SCENE2).omega[0]
    (_, xlo, xhi), (_, ylo, yhi) = hrl.omega_ranges(SCENE2, cfg)[push]
    np.testing.assert_allclose(lo_hi[:, :2], [[xlo, ylo], [xhi, yhi]])


def test_hrl_joint_bimanual_choice_runs_a_bimanual_pick_on_both_arms():
    sizes = [(0.22, 0.28, 0.12), (0.30, 0.20, 0.16)]
    push, pick, rot = skill_id("push"), skill_id("bi_pick_place"), skill_id("bi_rotate")
    acts = np.array(
        [
            [pick, 1, 0, 2, 4, push, 0, 1, 1, 1],  # left picks bimanual: the right follows
            [push, 0, 1, 1, 1, rot, 1, 3, 3, 3],  # right picks bimanual: the left follows
            [pick, 1, 0, 2, 4, rot, 0, 1, 1, 1],  # both bimanual: the left's choice
            [push, 0, 1, 1, 1, rotate_id(), 1, 3, 3, 3],  # both one-arm: unchanged
            [pick, 1, 0, 2, 4, push, 0, 1, 1, 1],  # only the right is free: unchanged
        ]
    )
    free = np.array([[True, True]] * 4 + [[False, True]])
    joint = hrl.HRLConfig(objects=2, joint_bimanual=True)
    dec = hrl.decode(acts, _frame(5, sizes), joint, SCENE2, free)
    assert dec.skill.tolist() == [[pick, pick], [rot, rot], [pick, pick], [push, rotate_id()], [pick, push]]
    assert dec.obj.tolist() == [[1, 1], [1, 1], [1, 1], [0, 1], [1, 0]]
    np.testing.assert_array_equal(dec.omega[:3, 0], dec.omega[:3, 1])
    # Without the option (the shipped checkpoints), or without knowing the free arms: independent.
    for cfg, f in ((hrl.HRLConfig(objects=2), free), (joint, None)):
        assert np.array_equal(hrl.decode(acts, _frame(5, sizes), cfg, SCENE2, f).skill, acts[:, [0, 5]])
    with pytest.raises(ConfigError, match="--joint-bimanual"):
        TrainBaselineArgs(name="rl-scratch", joint_bimanual=True)


def rotate_id():
    return skill_id("rotate")


def test_hrl_transition_terms():
    cfg = hrl.HRLConfig(progress=2.0, success=1.5, time_cost=0.1)
    t = hrl.transition_terms(cfg, np.array([0.0, 1 / 3]), np.array([1 / 3, 1.0]), np.array([False, True]), [2.0, 0.5])
    np.testing.assert_allclose(t["r_progress"], [2 / 3, 4 / 3])
    np.testing.assert_allclose(t["r_suc"], [0.0, 1.5])
    np.testing.assert_allclose(t["c_time"], [-0.2, -0.05])


def test_hrl_episodes_run_to_their_time_limit():
    cfg = hrl.HRLConfig(objects=2)
    col = hrl.DecisionCollector(cfg, LIB, num_envs=2, seed=0)
    rng = np.random.default_rng(0)

    def decide(obs):
        assert obs.shape[1] == col.obs_dim and np.isfinite(obs).all()
        return rng.integers(0, col.nvec, size=(len(obs), len(col.nvec))), {"n": np.full(len(obs), 7)}

    eps = col.collect(decide, col.layouts(seed=0, batch=0))
    for ep in eps:
        # Zero-action skills never solve the task: every episode lasts the 20 s limit.
        assert not ep.success and not ep.physics_error
        assert len(ep.actions) >= 2 and ep.obs.shape == (len(ep.actions), col.obs_dim)
        assert -ep.terms["c_time"].sum() / cfg.time_cost == pytest.approx(20.0)
        assert (ep.extras["n"] == 7).all() and np.isfinite(ep.rewards).all()


# ------------------------------------------------------------------------------- training + eval
def _train(name, tmp_path, total, **kw):
    args = TrainBaselineArgs(name=name, objects=1, run_dir=str(tmp_path / name), num_envs=2, **kw)
    ppo = PPOConfig(total_steps=total, **TINY)
    return train_baseline(args, ppo=ppo, library=LIB), ppo


@pytest.mark.parametrize("name", ["rl-scratch", "hrl"])
def test_tiny_training_changes_weights_resumes_and_evaluates(tmp_path, name):
    run, _ = _train(name, tmp_path, 32)
    weights = load_file(str(run / "policy.safetensors"))
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["baseline"] == name and cfg["objects"] == 1 and "git_commit" in cfg and "budget" in cfg
    assert (run / "progress.csv").read_text().count("\n") >= 2 and (run / "resume" / "model.zip").is_file()
    log = list(csv.DictReader((run / "progress.csv").open()))
    assert all(np.isfinite(float(r["mean_raw_reward"])) for r in log)  # the env's or decisions' own reward
    first = weights["action_net.weight"].clone()
    steps = int(float((run / "progress.csv").read_text().splitlines()[-1].split(",")[0]))
    with pytest.raises(ConfigError, match=r"--seed 3 \(the run: 0\)"):  # its episodes' seed stays
        _train(name, tmp_path, steps + 16, resume=True, seed=3)
    if name == "hrl":  # and so do the baseline's own settings
        with pytest.raises(ConfigError, match=r"config joint_bimanual True \(the run: False\)"):
            _train(name, tmp_path, steps + 16, resume=True, joint_bimanual=True)
    run2, _ = _train(name, tmp_path, steps + 16, resume=True)
    rows = (run2 / "progress.csv").read_text().splitlines()
    assert int(float(rows[-1].split(",")[0])) > steps and int(float(rows[1].split(",")[0])) <= steps
    assert not np.allclose(first.numpy(), load_file(str(run2 / "policy.safetensors"))["action_net.weight"].numpy())
    out = tmp_path / f"{name}.json"
    args = EvalArgs(method=name, objects=1, episodes=2, seeds=2, num_envs=2, checkpoint=str(run2), json=str(out))
    r = evaluate(args, library=LIB, progress=False)
    data = json.loads(out.read_text())
    assert data == r and data["method"] == name and data["objects"] == 1 and len(data["per_seed"]) == 2
    for k in ("sr", "cp", "ed"):
        assert set(data[k]) == {"mean", "std"}
    assert 0 <= data["cp"]["mean"] <= 1 and 0 < data["ed"]["mean"] <= 10.0


def test_baseline_methods_name_the_missing_checkpoint(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no checkpoints/ here
    with pytest.raises(ConfigError, match="checkpoints/baselines/hrl-2obj"):
        evaluate(EvalArgs(method="hrl", objects=2, episodes=1, seeds=1), library=LIB, progress=False)
    missing = str(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="nowhere"):
        evaluate(EvalArgs(method="rl-scratch", objects=1, episodes=1, seeds=1, checkpoint=missing), progress=False)
    assert checkpoint_dir("rl-scratch", 1).as_posix() == "checkpoints/baselines/rl-scratch-1obj"


def test_rl_scratch_budget_is_the_skill_library_total():
    steps = library_env_steps(Path(__file__).parents[1] / "checkpoints" / "skills")
    assert set(steps) == set(SKILLS[1:]) and sum(steps.values()) > 10_000_000


def test_hrl_push_goals_span_the_slots_for_a_slot_library():
    from tandem.baselines.hrl import SLOT_Y, HRLConfig, omega_ranges
    from tandem.config import SceneConfig

    scene = SceneConfig(n_boxes=2)
    push = registry.skill_id("push")
    shared = dict((i, (lo, hi)) for i, lo, hi in omega_ranges(scene, HRLConfig(objects=2))[push])
    slots = dict((i, (lo, hi)) for i, lo, hi in omega_ranges(scene, HRLConfig(objects=2, slot_goals=True))[push])
    assert shared[0] == scene.shared.x  # the shipped checkpoints' ranges
    assert slots[0] == (scene.staging_slots[0][0], scene.staging_slots[-1][0]) and slots[1] == (-SLOT_Y, SLOT_Y)


def test_train_baseline_gives_hrl_slot_goals_only_for_a_slot_library(tmp_path):
    from tandem.baselines.train import _slot_library

    root = Path(__file__).resolve().parents[1] / "checkpoints"
    if not (root / "skills_neighbour" / "push").is_dir():
        pytest.skip("no slot library shipped")
    assert _slot_library(None, str(root / "skills_neighbour"))
    assert not _slot_library(None, str(root / "skills"))
    assert not _slot_library(None, str(tmp_path))  # no push there at all


def test_an_hrl_run_records_the_skill_policies_it_chose_among(tmp_path):
    from tandem.task.library import NOT_FROM_A_CHECKPOINT

    run, _ = _train("hrl", tmp_path, 16)
    cfg = json.loads((run / "config.json").read_text())
    assert set(cfg["skill_checkpoints"]) == set(LIB.skills)  # a stand-in library from memory: no files
    assert set(cfg["skill_checkpoints"].values()) == {NOT_FROM_A_CHECKPOINT}
    weights = tmp_path / "lib" / "push"
    weights.mkdir(parents=True)
    (weights / "policy.safetensors").write_bytes(b"push weights")
    from tandem.baselines.train import _library_hashes

    args = TrainBaselineArgs(name="hrl", skills=str(tmp_path / "lib"))
    hashes = _library_hashes(args, None)["skill_checkpoints"]
    assert hashes["push"] == __import__("hashlib").sha256(b"push weights").hexdigest()
    assert hashes["bi_push"] == NOT_FROM_A_CHECKPOINT
    assert _library_hashes(TrainBaselineArgs(name="rl-scratch"), None) == {}  # it runs no skills


def test_the_shipped_hrl_runs_only_with_the_skill_library_it_was_trained_with():
    """Each shipped hrl records its skills' policy hashes (the slot one's: checkpoints/skills_neighbour,
    Table 1's: checkpoints/skills): it loads with that library and is refused with the other."""
    from tandem.checkpoint import CheckpointError
    from tandem.task.library import SkillLibrary

    root = Path(__file__).resolve().parents[1] / "checkpoints"
    pairs = [(root / "baselines_slots" / "hrl-2obj", "skills_neighbour", "skills")]
    pairs.append((root / "baselines" / "hrl-1obj", "skills", "skills_neighbour"))
    for ckpt, own, other in pairs:
        if not (ckpt / "policy.safetensors").is_file():
            pytest.skip("no shipped hrl")
        scene = SceneConfig(n_boxes=json.loads((ckpt / "config.json").read_text())["objects"])
        hrl.HRLScheduler.load(ckpt, scene, SkillLibrary.load(root / own))
        with pytest.raises(CheckpointError, match="was trained with another"):
            hrl.HRLScheduler.load(ckpt, scene, SkillLibrary.load(root / other))
    # tandem eval's way in hands the library over too
    from tandem.eval.methods import make_scheduler

    with pytest.raises(CheckpointError, match="was trained with another"):
        make_scheduler("hrl", SceneConfig(n_boxes=1), checkpoint=str(ckpt), library=SkillLibrary.load(root / other))


def test_an_hrl_run_resumes_only_on_the_skill_policies_it_started_with(tmp_path):
    from tandem.baselines.train import _check_same_library

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"skill_checkpoints": {"push": "a" * 64, "rotate": "b" * 64}}))
    _check_same_library(run, {"push": "a" * 64, "rotate": "b" * 64})
    _check_same_library(run, None)  # rl-scratch runs no skills
    with pytest.raises(ConfigError, match="was trained with another rotate"):
        _check_same_library(run, {"push": "a" * 64, "rotate": "c" * 64})


def test_hrls_ppo_follows_the_adaptive_learning_rate(tmp_path):
    """lr_schedule adaptive steers hrl's rate by each update's KL, as for the skills
    (DecisionPPO is tandem's PPO; it had kept the first rate throughout)."""
    import dataclasses

    args = TrainBaselineArgs(name="hrl", objects=1, run_dir=str(tmp_path / "hrl"), num_envs=2)
    ppo = dataclasses.replace(PPOConfig(total_steps=48, **TINY), lr_schedule="adaptive")
    run = train_baseline(args, ppo=ppo, library=LIB)
    rates = [float(r["learning_rate"]) for r in csv.DictReader((run / "progress.csv").open())]
    assert rates[0] == ppo.learning_rate and len(set(rates)) > 1  # the updates' KL moved it


def test_hrls_log_holds_the_mean_of_its_decisions_own_rewards(tmp_path, monkeypatch):
    from tandem.baselines import hrl

    seen, real = [], hrl.DecisionCollector.collect

    def spy(self, decide, layouts):
        episodes = real(self, decide, layouts)
        seen.append(np.concatenate([ep.rewards for ep in episodes if len(ep.actions)]))
        return episodes

    monkeypatch.setattr(hrl.DecisionCollector, "collect", spy)
    run, _ = _train("hrl", tmp_path, 32)
    rows = list(csv.DictReader((run / "progress.csv").open()))
    assert len(rows) == len(seen) >= 1
    for row, rewards in zip(rows, seen, strict=True):
        assert float(row["mean_raw_reward"]) == pytest.approx(float(np.mean(rewards)))
