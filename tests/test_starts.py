"""Start-state banks: snapshot/restore round trip, file checks, skill episodes from a bank."""

from __future__ import annotations

import dataclasses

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
    good = _write_bank(tmp_path / "good.npz")
    bank = load_start_bank(tmp_path / "good.npz")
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
    from tandem.cli import TrainSkillCmd

    with pytest.raises((SystemExit, ValueError), match="start-bank-prob"):
        TrainSkillCmd(name="bi_rotate", start_bank_prob=0.5)
    with pytest.raises((SystemExit, ValueError), match="start-bank-prob"):
        TrainSkillCmd(name="bi_rotate", start_bank="b.npz", start_bank_prob=1.5)
    assert TrainSkillCmd(name="bi_rotate", start_bank="b.npz", start_bank_prob=0.6).start_bank_prob == 0.6


def test_keep_place_sets_the_skill_config_or_is_refused():
    from tandem.cli import TrainSkillCmd, skill_config

    assert skill_config(TrainSkillCmd(name="bi_rotate", neighbour=True, keep_place=2.0)).keep_place == 2.0
    assert skill_config(TrainSkillCmd(name="bi_rotate")).keep_place == 0.5  # the skill's default
    with pytest.raises(ConfigError, match="--keep-place: skill 'push' has no keep_place"):
        TrainSkillCmd(name="push", keep_place=1.0)  # refused while parsing
    with pytest.raises((SystemExit, ValueError), match="keep-place"):
        TrainSkillCmd(name="bi_rotate", keep_place=-1.0)


def test_collect_starts_splits_the_episodes_over_object_counts_and_layouts():
    from tandem.expert.starts import episode_runs

    assert episode_runs((1, 2), ("sides", "mixed"), 1200) == [(1, None, 600), (2, "sides", 300), (2, "mixed", 300)]
    assert episode_runs((1, 2), (), 400) == [(1, None, 200), (2, None, 200)]
    assert episode_runs((1,), ("sides",), 50) == [(1, None, 50)]  # layouts name two-object distributions


def test_keep_radius_narrows_where_bi_rotate_keeps_its_box():
    import dataclasses

    from tandem.cli import TrainSkillCmd, skill_config
    from tandem.skills import registry

    cfg = skill_config(TrainSkillCmd(name="bi_rotate", neighbour=True, keep_place=2.0, keep_radius=0.02))
    assert cfg.keep_radius == 0.02
    with pytest.raises(
        ConfigError, match=r"--keep-radius: skill .push. has no keep_radius setting \(skills with one: bi_rotate\)"
    ):
        TrainSkillCmd(name="push", keep_radius=0.02)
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

    from tandem.cli import TrainSkillCmd, skill_config
    from tandem.skills import registry

    cfg = skill_config(TrainSkillCmd(name="bi_rotate", neighbour=True, place_radius=0.03))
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
    assert [p.name for p in sorted((tmp_path / "b.parts").glob("*obj_*.npz"))] == ["1obj_default_0.npz"]
    with pytest.raises(ConfigError, match="seed differ"):
        st.collect_starts(st.CollectStartsArgs(**{**vars(cut), "seed": 1, "resume": True}))
    calls.clear()
    again = np.load(st.collect_starts(st.CollectStartsArgs(**{**vars(cut), "resume": True})))
    assert len(calls) == 1  # only the chunk that was cut off ran again
    for key in st.BANK_KEYS:
        np.testing.assert_array_equal(again[key], whole[key])
