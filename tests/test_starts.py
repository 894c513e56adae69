"""Start-state banks: snapshot/restore round trip, file checks, skill episodes from a bank."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from tandem.config import ConfigError, EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.scripted import sweep_targets
from tandem.skills import registry
from tandem.skills.start_bank import BANK_KEYS, StartBankError, load_start_bank


def _moved_env(n_boxes: int) -> BimanualEnv:
    env = BimanualEnv(EnvConfig(num_envs=3, scene=SceneConfig(n_boxes=n_boxes)), seed=3)
    env.reset()
    for k in range(15):
        env.set_targets(*sweep_targets(env, k * env.dt))
        env.step()
    return env


def test_snapshot_restore_round_trip_into_a_one_box_scene():
    src = _moved_env(n_boxes=2)
    snap = src.snapshot(np.array([0, 2]), np.array([1, 0]))
    dst = BimanualEnv(EnvConfig(num_envs=2), seed=0)
    dst.reset()
    dst.restore(np.array([1, 0]), snap)
    a, b = src.observe(), dst.observe()
    # dst env 1 holds src env 0 (its box 1), dst env 0 holds src env 2 (its box 0)
    for d, s, k in ((1, 0, 1), (0, 2, 0)):
        np.testing.assert_allclose(b["q"][d], a["q"][s], atol=1e-12)
        np.testing.assert_allclose(b["box_pos"][d, 0], a["box_pos"][s, k], atol=1e-12)
        np.testing.assert_allclose(b["box_size"][d, 0], a["box_size"][s, k], atol=1e-12)
        np.testing.assert_allclose(dst.target_pos[d], src.target_pos[s])
    assert dst.layouts[1].mass[0] == pytest.approx(src.layouts[0].mass[1])


def _write_bank(path, n=4, **override):
    env = _moved_env(n_boxes=1)
    snap = env.snapshot(np.arange(3) % 3, np.zeros(3, dtype=int))
    bank = {k: np.concatenate([v] * 2)[:n] for k, v in snap.items()}
    bank.update(override)
    np.savez(path, **bank)
    return bank


def test_bank_file_checks(tmp_path):
    with pytest.raises(StartBankError, match="does not exist"):
        load_start_bank(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(StartBankError, match="corrupt"):
        load_start_bank(tmp_path / "junk.npz")
    _write_bank(tmp_path / "bad.npz", box_size=np.zeros((4, 2)))
    with pytest.raises(StartBankError, match="box_size has shape"):
        load_start_bank(tmp_path / "bad.npz")
    _write_bank(tmp_path / "pickled.npz", box_mass=np.array([{"a": 1}] * 4, dtype=object))
    with pytest.raises(StartBankError, match="pickled objects, not plain arrays") as e:
        load_start_bank(tmp_path / "pickled.npz")
    assert "allow_pickle" not in str(e.value)  # no hint to load it unsafely
    _write_bank(tmp_path / "rotate.npz", meta=np.array(json.dumps({"skill": "bi_rotate"})))
    assert set(load_start_bank(tmp_path / "rotate.npz", "bi_rotate")) == set(BANK_KEYS)
    with pytest.raises(StartBankError, match="holds bi_rotate starts, not bi_pick_place ones"):
        load_start_bank(tmp_path / "rotate.npz", "bi_pick_place")
    good = _write_bank(tmp_path / "good.npz")
    bank = load_start_bank(tmp_path / "good.npz", "push")  # no meta: nothing to check it against
    assert set(bank) == set(BANK_KEYS)
    np.testing.assert_allclose(bank["arm_qpos"], good["arm_qpos"])


def test_skill_episodes_start_from_the_bank(tmp_path):
    bank = _write_bank(tmp_path / "bank.npz")
    cfg = registry.default_config("bi_pick_place")
    cfg = dataclasses.replace(cfg, start_bank=str(tmp_path / "bank.npz"), start_bank_prob=1.0)
    task = registry.make_task("bi_pick_place", cfg, seed=0, num_envs=4)
    q = task.env.observe()["q"].reshape(4, -1)
    # every episode starts in one of the recorded arm states, with a goal for its box
    d = np.abs(q[:, None] - bank["arm_qpos"][None]).max(-1).min(1)
    assert (d < 1e-9).all()
    sizes = task.env.observe()["box_size"][:, 0]
    np.testing.assert_allclose(task.omega[:, 2], cfg.env.scene.bin_wall_thickness + sizes[:, 2] / 2)
    task.step(np.zeros((4, task.action_dim)))


def test_recorder_keeps_only_starts_away_from_rest_when_asked():
    """collect-starts --min-rest-distance: a start with both pad targets at rest is dropped, one
    with a pad target away from its rest pose (right after a push) is kept."""
    from types import SimpleNamespace

    from tandem.expert.starts import _Recorder
    from tandem.task.contracts import Decision

    env = BimanualEnv(EnvConfig(num_envs=2, scene=SceneConfig(n_boxes=1)), seed=0)
    env.reset()
    rest = env.target_pos.copy()
    targets = rest.copy()
    targets[1, 0] += [0.0, -0.1, -0.15]  # env 1: the left pad behind a box, low
    env.set_targets(targets, env.target_yaw.copy())
    turn = registry.skill_id("bi_rotate")

    class Always:
        def decide(self, req):
            return Decision(np.full((2, 2), turn), np.zeros((2, 2), int), np.zeros((2, 2, registry.omega_dim())))

    req = SimpleNamespace(env_ids=np.arange(2), free=np.ones((2, 2), bool))
    for min_rest, kept in ((0.0, 2), (0.06, 1)):
        rec = _Recorder(Always(), SimpleNamespace(env=env, rest_pos=rest), turn, min_rest)
        rec.decide(req)
        assert sum(len(r["box_mass"]) for r in rec.rows) == kept
    np.testing.assert_allclose(rec.rows[0]["target_pos"][0], targets[1])


def test_start_bank_prob_needs_a_bank_and_a_share():
    from tandem.skills.train_command import TrainSkillArgs

    with pytest.raises((SystemExit, ValueError), match="start-bank-prob"):
        TrainSkillArgs(name="bi_rotate", start_bank_prob=0.5)
    with pytest.raises((SystemExit, ValueError), match="start-bank-prob"):
        TrainSkillArgs(name="bi_rotate", start_bank="b.npz", start_bank_prob=1.5)
    assert TrainSkillArgs(name="bi_rotate", start_bank="b.npz", start_bank_prob=0.6).start_bank_prob == 0.6


def test_keep_place_sets_the_skill_config_or_is_refused():
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    assert skill_config(TrainSkillArgs(name="bi_rotate", neighbour=True, keep_place=2.0)).keep_place == 2.0
    assert skill_config(TrainSkillArgs(name="bi_rotate")).keep_place == 0.5  # the skill's default
    with pytest.raises(ConfigError, match="--keep-place: skill 'push' has no keep_place"):
        TrainSkillArgs(name="push", keep_place=1.0)  # refused while parsing
    with pytest.raises((SystemExit, ValueError), match="keep-place"):
        TrainSkillArgs(name="bi_rotate", keep_place=-1.0)


def test_collect_starts_splits_the_episodes_over_object_counts_and_layouts():
    from tandem.expert.starts import episode_runs

    assert episode_runs((1, 2), ("sides", "mixed"), 1200) == [
        (1, None, "parallel", 600),
        (2, "sides", "parallel", 300),
        (2, "mixed", "parallel", 300),
    ]
    assert episode_runs((1, 2), (), 400) == [(1, None, "parallel", 200), (2, None, "parallel", 200)]
    assert episode_runs((1,), ("sides",), 50) == [(1, None, "parallel", 50)]  # layouts name two-object ones
    assert episode_runs((1, 2), ("sides",), 400, ("parallel", "sequential")) == [
        (1, None, "parallel", 100),
        (1, None, "sequential", 100),
        (2, "sides", "parallel", 100),
        (2, "sides", "sequential", 100),
    ]


def test_collect_starts_records_with_each_expert_mode_on_the_same_layouts(tmp_path, monkeypatch):
    """--modes parallel sequential: half the episodes with each expert, on the same layouts, and
    the bank's metadata names the modes. An unknown mode is refused, naming what is accepted."""
    import json

    from tandem.config import ConfigError
    from tandem.expert import starts as st

    seen, rows = [], []
    real_run = st.Executor.run

    def spy_run(self, scheduler, layouts, *a, **k):
        seen.append((str(scheduler.inner.cfg.mode), [lay.pos.tolist() for lay in layouts]))
        out = real_run(self, scheduler, layouts, *a, **k)
        rows.append(sum(len(r["box_mass"]) for r in scheduler.rows))
        return out

    monkeypatch.setattr(st.Executor, "run", spy_run)
    args = st.CollectStartsArgs(
        skill="bi_rotate",
        objects=(1,),
        episodes=4,
        num_envs=2,
        modes=("parallel", "sequential"),
        out=str(tmp_path / "b.npz"),
    )
    with np.load(st.collect_starts(args)) as bank:
        meta = json.loads(str(bank["meta"]))
        assert meta["modes"] == ["parallel", "sequential"] and meta["episodes"] == 4
        assert len(bank["box_mass"]) == sum(rows) and min(rows) > 0  # both experts' starts are in it
    assert [m for m, _ in seen] == ["parallel", "sequential"]
    assert seen[0][1] == seen[1][1]  # the same layouts for both experts
    with pytest.raises(ConfigError, match="--modes.*single-arm.*accepted one or more of parallel, sequential"):
        st.CollectStartsArgs(skill="bi_rotate", modes=("single-arm",))
    with pytest.raises(ConfigError, match="--modes.*accepted each mode once"):
        st.CollectStartsArgs(skill="bi_rotate", modes=("parallel", "parallel"))


def test_keep_radius_narrows_where_bi_rotate_keeps_its_box():
    import dataclasses

    from tandem.skills import registry
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    cfg = skill_config(TrainSkillArgs(name="bi_rotate", neighbour=True, keep_place=2.0, keep_radius=0.02))
    assert cfg.keep_radius == 0.02
    with pytest.raises(
        ConfigError, match=r"--keep-radius: skill .push. has no keep_radius setting \(skills with one: bi_rotate\)"
    ):
        TrainSkillArgs(name="push", keep_radius=0.02)
    task = registry.make_task("bi_rotate", dataclasses.replace(cfg, num_envs=2), seed=0, num_envs=2)
    task.reset(seed=0)
    view = task.view()
    slot = np.asarray(cfg.env.scene.staging_slots[0])
    view.obs["box_pos"][:, 0, :2] = slot + [[0.0, 0.0], [-0.03, 0.0]]  # at the slot; 3 cm nearer the bin
    keep = task.spec.score(view, np.zeros(2)).terms["r_keep"]
    assert keep[0] == pytest.approx(2.0) and keep[1] == pytest.approx(2.0 * (1 - np.tanh(0.01 / 0.1)))
    wide = registry.make_task("bi_rotate", dataclasses.replace(cfg, num_envs=2, keep_radius=None), seed=0, num_envs=2)
    wide.reset(seed=0)
    assert wide.spec.score(view, np.zeros(2)).terms["r_keep"][1] == pytest.approx(2.0)  # within start_radius 0.05


def test_place_radius_makes_a_turn_succeed_only_at_a_slot():
    import dataclasses

    from tandem.skills import registry
    from tandem.skills.train_command import TrainSkillArgs, skill_config

    cfg = skill_config(TrainSkillArgs(name="bi_rotate", neighbour=True, place_radius=0.03))
    assert cfg.place_radius == 0.03
    for place_radius, expected in ((0.03, [True, False]), (None, [True, True])):
        c = dataclasses.replace(cfg, num_envs=2, place_radius=place_radius)
        task = registry.make_task("bi_rotate", c, seed=0, num_envs=2)
        task.reset(seed=0)
        view = task.view()
        slot = np.asarray(c.env.scene.staging_slots[0])
        view.obs["box_pos"][:, 0, :2] = slot + [[0.02, 0.0], [-0.05, 0.0]]  # 2 cm off the slot; 5 cm
        view.obs["box_yaw"][:, 0] = view.omega[:, 0]  # turned
        assert task.spec.score(view, np.zeros(2)).success.tolist() == expected


def test_collect_starts_resumes_an_interrupted_run_to_the_same_bank(tmp_path, monkeypatch):
    """Each chunk of episodes is kept as it ends; a resumed run skips those and writes the bank
    an uninterrupted run writes. Resuming with other settings is refused."""
    from tandem.config import ConfigError
    from tandem.expert import starts as st

    args = st.CollectStartsArgs(skill="bi_rotate", objects=(1,), episodes=4, num_envs=2, out=str(tmp_path / "a.npz"))
    whole = np.load(st.collect_starts(args))
    assert not (tmp_path / "a.parts").exists()  # the chunks go once the bank is written
    real, calls = st.Executor.run, []

    def run_then_stop(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(st.Executor, "run", run_then_stop)
    cut = st.CollectStartsArgs(**{**vars(args), "out": str(tmp_path / "b.npz")})
    with pytest.raises(KeyboardInterrupt):
        st.collect_starts(cut)
    assert [p.name for p in sorted((tmp_path / "b.parts").glob("*obj_*.npz"))] == ["parallel_1obj_default_0.npz"]
    with pytest.raises(ConfigError, match="seed differ"):
        st.collect_starts(st.CollectStartsArgs(**{**vars(cut), "seed": 1, "resume": True}))
    with pytest.raises(ConfigError, match="holds 1 chunk"):  # started again without --resume: kept, refused
        st.collect_starts(cut)
    assert (tmp_path / "b.parts" / "parallel_1obj_default_0.npz").is_file()
    calls.clear()
    again = np.load(st.collect_starts(st.CollectStartsArgs(**{**vars(cut), "resume": True})))
    assert len(calls) == 1  # only the chunk that was cut off ran again
    for key in st.BANK_KEYS:
        np.testing.assert_array_equal(again[key], whole[key])


# ------------------------------------------------------------------ one-arm skills' banks
def _two_box_snapshot(env: BimanualEnv, ids: np.ndarray, others: np.ndarray) -> dict[str, np.ndarray]:
    snap = env.snapshot(ids, np.zeros(len(ids), dtype=int), others=others)
    snap["omega"] = np.array([[0.16, 0.02 * (i + 1)] for i in range(len(ids))])
    return snap


def test_mirrored_rows_restore_the_mirror_image_state():
    """A snapshot mirrored (mirror_rows) and restored gives the mirror image of the observed
    state: arms swapped, joints and boxes reflected, pad targets and goal flipped."""
    from tandem.skills.base import mirror_observation
    from tandem.skills.task import mirror_rows

    src = _moved_env(n_boxes=2)
    for k in (0, 1):  # boxes sliding and spinning, so that a wrong velocity sign shows
        d = src.idx.box_dof[k]
        src.backend.qvel[:, d : d + 6] = [[0.1, 0.2, -0.05, 0.3, -0.4, 0.5]] * 3
    src.target_yaw[:] = [[0.3, -0.7]] * 3
    src.backend.forward(np.arange(3))
    snap = _two_box_snapshot(src, np.arange(3), np.array([1, -1, 1]))
    dst = BimanualEnv(EnvConfig(num_envs=3, scene=SceneConfig(n_boxes=2)), seed=5)
    dst.reset()
    dst.restore(np.arange(3), mirror_rows(snap, registry.spec_class("push")))
    want, got = mirror_observation(src.observe()), dst.observe()
    for key in ("q", "qd", "ee_pos", "ee_yaw"):
        np.testing.assert_allclose(got[key], want[key], atol=1e-9, err_msg=key)
    # The boxes against the reflection written out here, not the mirroring code's own signs.
    a = src.observe()
    flip = {"box_pos": [1, -1, 1], "box_linvel": [1, -1, 1], "box_angvel": [-1, 1, -1], "box_quat": [1, -1, 1, -1]}
    for key, sign in flip.items():
        np.testing.assert_allclose(got[key][:, 0], a[key][:, 0] * sign, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(got["box_yaw"][:, 0], -a["box_yaw"][:, 0], atol=1e-9)
    np.testing.assert_allclose(got["box_angvel"][0, 1], a["box_angvel"][0, 1] * [-1, 1, -1], atol=1e-9)
    np.testing.assert_allclose(dst.target_yaw, -src.target_yaw[:, ::-1])
    for e in (0, 2):  # the recorded other box came along, mirrored; env 1 had none
        np.testing.assert_allclose(got["box_pos"][e, 1], want["box_pos"][e, 1], atol=1e-9)
        np.testing.assert_allclose(got["box_size"][e, 1], src.observe()["box_size"][e, 1])
    assert not np.allclose(got["box_pos"][1, 1], want["box_pos"][1, 1])
    np.testing.assert_allclose(dst.target_pos, src.target_pos[:, ::-1] * [1.0, -1.0, 1.0])
    np.testing.assert_allclose(mirror_rows(snap, registry.spec_class("push"))["omega"], snap["omega"] * [1.0, -1.0])


def test_recorder_keeps_one_arm_starts_with_goal_and_other_box_in_the_right_arms_frame():
    from types import SimpleNamespace

    from tandem.expert.starts import _Recorder
    from tandem.skills.task import mirror_rows
    from tandem.task.contracts import Decision

    env = BimanualEnv(EnvConfig(num_envs=2, scene=SceneConfig(n_boxes=2)), seed=0)
    env.reset()
    push = registry.skill_id("push")
    omega = np.zeros((2, 2, registry.omega_dim()))
    omega[:, 0, :2], omega[:, 1, :2] = [0.16, 0.03], [0.52, -0.01]

    class Pushes:
        def decide(self, req):
            e = req.env_ids
            return Decision(np.full((len(e), 2), push), np.array([[0, 1], [1, 0]])[e], omega[e])

    free = np.array([[True, True], [False, True]])  # env 1's left arm is busy
    req = SimpleNamespace(env_ids=np.arange(2), free=free)
    executor = SimpleNamespace(env=env, rest_pos=env.target_pos.copy(), scene=SceneConfig(n_boxes=2))
    rec = _Recorder(Pushes(), executor, push)
    rec.decide(req)
    left, right = rec.rows  # the left arm's starts first
    assert len(left["box_mass"]) == 1 and len(right["box_mass"]) == 2
    np.testing.assert_allclose(right["omega"], [[0.52, -0.01], [0.52, -0.01]])
    np.testing.assert_allclose(left["omega"], [[0.16, -0.03]])  # mirrored
    want = mirror_rows(env.snapshot(np.array([0]), np.array([0]), others=np.array([1])), registry.spec_class("push"))
    np.testing.assert_allclose(left["box_qpos"], want["box_qpos"])
    np.testing.assert_allclose(left["arm_qpos"], want["arm_qpos"])
    np.testing.assert_allclose(right["other_qpos"][1], env.snapshot(np.array([1]), np.array([1]))["box_qpos"][0])
    assert right["other_present"].tolist() == [1.0, 1.0]
    # a box in the bin is no neighbour (env 0's right arm pushes box 1: box 0 is the other)
    b, scene = env.backend, SceneConfig()
    a = env.idx.box_qpos[0]
    b.qpos[0, a : a + 3] = [*scene.bin_center, scene.bin_wall_thickness + env.layouts[0].size[0, 2] / 2]
    b.forward(np.array([0]))
    rec.rows.clear()
    rec.decide(SimpleNamespace(env_ids=np.arange(1), free=np.array([[False, True]])))
    assert rec.rows[0]["other_present"].tolist() == [0.0]
    # nor is one being carried, or one sliding (the other arm works on it)
    for z, speed in ((0.2, 0.0), (None, 0.1)):
        env.reset()
        if z is not None:
            b.qpos[0, a + 2] = z
        b.qvel[0, env.idx.box_dof[0]] = speed
        b.forward(np.array([0]))
        rec.rows.clear()
        rec.decide(SimpleNamespace(env_ids=np.arange(1), free=np.array([[False, True]])))
        assert rec.rows[0]["other_present"].tolist() == [0.0], (z, speed)
    env.reset()
    rec.rows.clear()
    rec.decide(SimpleNamespace(env_ids=np.arange(1), free=np.array([[False, True]])))
    assert rec.rows[0]["other_present"].tolist() == [1.0]


def test_push_episodes_start_from_a_task_bank(tmp_path):
    """A push bank's episodes get the recorded goal, box and other box (as a standing or
    waiting neighbour), or a parked neighbour where none was recorded."""
    from tandem.skills.neighbour import ABSENT, PARK_X, neighbour_variant
    from tandem.skills.start_bank import StartBankError

    src = _moved_env(n_boxes=2)
    snap = _two_box_snapshot(src, np.arange(2), np.array([1, -1]))
    np.savez(tmp_path / "bank.npz", **snap)
    cfg = neighbour_variant(registry.default_config("push"), "push")
    cfg = dataclasses.replace(cfg, start_bank=str(tmp_path / "bank.npz"), start_bank_prob=1.0)
    task = registry.make_task("push", cfg, seed=0, num_envs=6)
    obs = task.env.observe()
    for e in range(6):
        r = int(np.argmin(np.abs(obs["box_pos"][e, 0] - src.observe()["box_pos"][:2, 0]).sum(1)))
        np.testing.assert_allclose(obs["box_pos"][e, 0], src.observe()["box_pos"][r, 0], atol=1e-9)
        np.testing.assert_allclose(task.omega[e], snap["omega"][r])
        if r == 0:
            np.testing.assert_allclose(obs["box_pos"][e, 1], src.observe()["box_pos"][0, 1], atol=1e-9)
            assert task.neighbour.mode[e] != ABSENT
        else:
            assert obs["box_pos"][e, 1, 0] > PARK_X - 1 and task.neighbour.mode[e] == ABSENT
    task.step(np.zeros((6, task.action_dim)))
    # a bank without goals cannot start a push: it has no goal of its own to draw
    np.savez(tmp_path / "old.npz", **{k: snap[k] for k in BANK_KEYS})
    with pytest.raises(StartBankError, match="records no goals"):
        registry.make_task("push", dataclasses.replace(cfg, start_bank=str(tmp_path / "old.npz")), seed=0, num_envs=2)
    np.savez(tmp_path / "half.npz", **{k: v for k, v in snap.items() if k != "other_mass"})
    with pytest.raises(StartBankError, match="accepted all or none"):
        load_start_bank(tmp_path / "half.npz")


def test_init_from_starts_the_run_from_the_checkpoints_policy(tmp_path):
    """train-skill --init-from: the fresh model acts as the shipped policy does (same weights
    and observation normalisation); another skill's checkpoint and --resume are refused."""
    import torch

    from tandem.checkpoint import CheckpointError
    from tandem.config import PPOConfig
    from tandem.skills.neighbour import neighbour_variant
    from tandem.skills.policy import SkillPolicy
    from tandem.skills.train import build
    from tandem.skills.train_command import TrainSkillArgs

    ckpt = "checkpoints/skills_neighbour/push"
    cfg = neighbour_variant(registry.default_config("push"), "push")
    task = registry.make_task("push", cfg, seed=0, num_envs=4)
    model, venv = build(task, PPOConfig(net_arch=(128, 128), n_steps=8, batch_size=32), init_from=ckpt)
    obs = task.reset(seed=0)
    with torch.no_grad():
        got, _, _ = model.policy(torch.as_tensor(venv.normalize_obs(obs)).float(), deterministic=True)
    want = SkillPolicy.load(ckpt).outputs(obs)
    np.testing.assert_allclose(got.numpy(), want, atol=1e-4)
    with pytest.raises(CheckpointError, match="not 'push'"):
        build(task, PPOConfig(net_arch=(128, 128)), init_from="checkpoints/skills_neighbour/bi_push")
    with pytest.raises((SystemExit, ValueError), match="init-from"):
        TrainSkillArgs(name="push", init_from=ckpt, resume=True)


def test_a_fine_tune_resumed_before_its_first_checkpoint_starts_again_from_its_checkpoint(tmp_path, monkeypatch):
    """--resume of an --init-from run cut off before any checkpoint: from the same weights
    again (recorded in config.json), not from scratch; refused if those weights changed."""
    import json

    import tandem.skills.train as tr
    from tandem.checkpoint import CheckpointError
    from tandem.config import PPOConfig
    from tandem.skills.train_command import run_training

    seen = []

    def train(*a, init_from=None, config_dict=None, **k):
        seen.append((init_from, config_dict))

    monkeypatch.setattr(tr, "train", train)
    ckpt = tmp_path / "push"
    ckpt.mkdir()
    (ckpt / "policy.safetensors").write_bytes(b"weights")
    run = tmp_path / "run"
    run.mkdir()
    cfg = registry.default_config("push")
    run_training("push", cfg, PPOConfig(), 2, str(run), False, "", init_from=str(ckpt))
    (run / "config.json").write_text(json.dumps(seen[-1][1]))
    run_training("push", cfg, PPOConfig(), 2, str(run), True, "")
    assert seen[-1][0] == str(ckpt) and seen[-1][1]["init_from"]["checkpoint"] == str(ckpt)
    (ckpt / "policy.safetensors").write_bytes(b"other weights")
    with pytest.raises(CheckpointError, match="sha256 differs"):
        run_training("push", cfg, PPOConfig(), 2, str(run), True, "")


def test_left_arm_push_starts_from_the_bank_mirrored(tmp_path):
    """The bank is in the right arm's frame; a left-arm task restores its mirror image."""
    src = _moved_env(n_boxes=2)
    snap = _two_box_snapshot(src, np.arange(1), np.array([1]))
    np.savez(tmp_path / "bank.npz", **snap)
    from tandem.skills.neighbour import neighbour_variant
    from tandem.skills.task import LEFT

    cfg = neighbour_variant(registry.default_config("push"), "push")
    cfg = dataclasses.replace(cfg, start_bank=str(tmp_path / "bank.npz"), start_bank_prob=1.0)
    task = registry.make_task("push", cfg, seed=0, num_envs=2, arm=LEFT)
    assert task.from_bank.all()
    flip = np.array([1.0, -1.0, 1.0])
    want = src.observe()["box_pos"][[0, 0], 0] * flip
    np.testing.assert_allclose(task.env.observe()["box_pos"][:, 0], want, atol=1e-9)
    np.testing.assert_allclose(task.omega, snap["omega"][[0, 0]] * [1.0, -1.0])
    np.testing.assert_allclose(task.view().omega, snap["omega"][[0, 0]])  # what the policy sees


def test_eval_skill_splits_bank_starts_from_its_own(tmp_path):
    from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill

    src = _moved_env(n_boxes=2)
    np.savez(tmp_path / "bank.npz", **_two_box_snapshot(src, np.arange(2), np.array([1, -1])))
    args = EvalSkillArgs(
        "push",
        checkpoint="checkpoints/skills_neighbour/push",
        episodes=8,
        num_envs=2,
        start_bank=str(tmp_path / "bank.npz"),
        start_bank_prob=0.5,
    )
    r = evaluate_skill(args, progress=False)
    parts = r["by_start"]
    assert parts["bank"]["episodes"] + parts["own"]["episodes"] == 8
    assert parts["bank"]["episodes"] > 0 and parts["own"]["episodes"] > 0
    assert r["start_bank"] == str(tmp_path / "bank.npz")
    with pytest.raises((SystemExit, ValueError), match="a skill that takes one"):
        EvalSkillArgs("rotate", start_bank="b.npz")
    with pytest.raises((SystemExit, ValueError), match="only with --start-bank"):
        EvalSkillArgs("push", start_bank_prob=0.5)


def test_eval_skill_attributes_each_episode_to_the_start_it_had(monkeypatch):
    """An episode that ends is counted by how it began, not by the episode the env began next."""
    import tandem.skills.evaluate as ev

    class Task:  # env 0's episodes alternate bank, own, bank, ...; each lasts one step
        obs_dim, action_dim, max_episode_steps, num_envs = 3, 4, 1, 1

        def __init__(self):
            self.from_bank, self.n = np.array([True]), 0
            self.env = type("E", (), {"cfg": EnvConfig()})()

        def reset(self, seed=None):
            return np.zeros((1, 3))

        def step(self, act):
            self.n += 1
            ok = self.n % 2 == 1  # the bank episodes succeed
            self.from_bank = np.array([not self.from_bank[0]])  # the next episode's start
            ex = {k: np.zeros(1, bool) for k in ("physics_error", "off_table", "dropped")}
            ex.update(ever_succeeded=np.array([ok]), first_success_step=np.array([1]))
            return np.zeros((1, 3)), None, np.array([True]), np.array([False]), ex

    class Policy:
        def act(self, obs):
            return np.zeros((1, 4))

    monkeypatch.setattr(ev.registry, "make_task", lambda *a, **k: Task())
    monkeypatch.setattr(ev.SkillPolicy, "load", staticmethod(lambda *a, **k: Policy()))
    args = ev.EvalSkillArgs(
        "push",
        checkpoint="checkpoints/skills/push",
        episodes=6,
        num_envs=1,
        arm="right",
        start_bank="b.npz",
        neighbour=False,
    )
    r = ev.evaluate_skill(args, progress=False)
    assert r["by_start"]["bank"] == {"episodes": 3, "success_rate": 1.0}
    assert r["by_start"]["own"] == {"episodes": 3, "success_rate": 0.0}


def test_bimanual_starts_keep_goal_and_other_box_with_goals_only():
    """collect-starts --with-goals: a bimanual start keeps the expert's goal and the other box
    (not mirrored: both arms act); without it, the bank is as the shipped ones were made."""
    from types import SimpleNamespace

    from tandem.expert.starts import _Recorder
    from tandem.skills.start_bank import TASK_KEYS
    from tandem.task.contracts import Decision

    env = BimanualEnv(EnvConfig(num_envs=1, scene=SceneConfig(n_boxes=2)), seed=0)
    env.reset()
    turn = registry.skill_id("bi_rotate")
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, :, 0] = 0.7

    class Turn:
        def decide(self, req):
            return Decision(np.full((1, 2), turn), np.array([[1, 1]]), omega)

    executor = SimpleNamespace(env=env, rest_pos=env.target_pos.copy(), scene=SceneConfig(n_boxes=2))
    req = SimpleNamespace(env_ids=np.arange(1), free=np.ones((1, 2), bool))
    plain, goals = _Recorder(Turn(), executor, turn), _Recorder(Turn(), executor, turn, with_goals=True)
    plain.decide(req), goals.decide(req)
    assert not set(TASK_KEYS) & set(plain.rows[0])
    row = goals.rows[0]
    np.testing.assert_allclose(row["omega"], [[0.7]])
    np.testing.assert_allclose(row["box_qpos"], plain.rows[0]["box_qpos"])  # box 1, as recorded, not mirrored
    np.testing.assert_allclose(row["other_qpos"][0, :3], env.observe()["box_pos"][0, 0])
