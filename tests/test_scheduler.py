"""The scheduler's loss, decoding, overfitting a few demos, and checkpoint handling."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tandem.config import MAX_BOXES as MAX_OBJECTS
from tandem.expert.planner import ExpertConfig
from tandem.scheduler.configuration import SchedulerConfig
from tandem.scheduler.modeling import bc_loss, decode
from tandem.skills import registry
from tandem.skills.policy import CheckpointError

N_SKILLS, OMEGA_DIM, BIMANUAL = registry.count(), registry.omega_dim(), registry.bimanual_mask()
WAIT, SKILLS, skill_id = registry.wait_id(), registry.skills(), registry.skill_id

CFG = SchedulerConfig(window=3, d_model=32, n_layers=1, n_heads=2, d_ff=64, dropout=0.0, lambda_omega=2.0)


def test_loss_matches_hand_computed_values():
    b = 1
    out = {
        "skill": torch.zeros(b, 2, N_SKILLS),
        "object": torch.zeros(b, 2, MAX_OBJECTS),
        "omega": torch.zeros(b, 2, N_SKILLS, OMEGA_DIM),
    }
    push = skill_id("push")
    skill = torch.tensor([[push, push]])
    # dims 2-3 unused by push; the busy right arm's label is not learned from
    omega = torch.tensor([[[0.3, 0.1, 9.0, 9.0], [0.5, 0.5, 0.0, 0.0]]])
    free = torch.tensor([[True, False]])  # only the left arm chose
    loss, terms = bc_loss(CFG, out, skill, torch.tensor([[1, 0]]), omega, free, torch.tensor([2]))
    ce = np.log(N_SKILLS)
    mse = (0.3**2 + 0.1**2) / 2
    ce_obj = np.log(2)
    assert terms["ce_skill"] == pytest.approx(ce, rel=1e-5)
    assert terms["mse_omega"] == pytest.approx(mse, rel=1e-5)
    assert terms["ce_object"] == pytest.approx(ce_obj, rel=1e-5)
    assert float(loss) == pytest.approx(ce + 2.0 * mse + ce_obj, rel=1e-5)
    # With one object there is no object choice to learn, whatever the label says.
    _, t1 = bc_loss(CFG, out, skill, torch.tensor([[1, 0]]), omega, free, torch.tensor([1]))
    assert t1["ce_object"] == 0.0
    # Both arms chose: each term is the mean over the two choices, and a one-dimensional omega
    # (rotate's yaw) is its own squared error, not shared with the dimensions it does not use.
    rotate = skill_id("rotate")
    omega2 = torch.tensor([[[0.3, 0.1, 9.0, 9.0], [0.4, 9.0, 9.0, 9.0]]])
    both = torch.tensor([[True, True]])
    _, t2 = bc_loss(CFG, out, torch.tensor([[push, rotate]]), torch.tensor([[1, 0]]), omega2, both, torch.tensor([2]))
    assert t2["ce_skill"] == pytest.approx(ce, rel=1e-5) and t2["ce_object"] == pytest.approx(ce_obj, rel=1e-5)
    assert t2["mse_omega"] == pytest.approx((mse + 0.4**2) / 2, rel=1e-5)


def test_decoding_never_splits_a_bimanual_skill():
    rng = np.random.default_rng(0)
    n = 500
    out = {
        "skill": rng.normal(0, 3, (n, 2, N_SKILLS)),
        "object": rng.normal(0, 1, (n, 2, MAX_OBJECTS)),
        "omega": rng.normal(0, 1, (n, 2, N_SKILLS, OMEGA_DIM)),
    }
    free = rng.random((n, 2)) < 0.7
    skill, obj, omega = decode(out, free, 2, BIMANUAL)
    bim = BIMANUAL[skill]
    # Any bimanual choice is on both arms, the same skill and object, and both arms were free.
    assert (bim[:, 0] == bim[:, 1]).all()
    both = bim[:, 0]
    assert (skill[both, 0] == skill[both, 1]).all() and (obj[both, 0] == obj[both, 1]).all()
    assert free[both].all()
    np.testing.assert_allclose(omega[both, 0], omega[both, 1])
    assert both.any() and (~both).any()


def test_decoding_starts_no_skill_on_an_object_out_of_reach():
    push, bi_push = skill_id("push"), skill_id("bi_push")
    n = 3
    skill = np.full((n, 2, N_SKILLS), -5.0)
    skill[0, :, bi_push] = 3.0  # row 0: both arms' best is a bimanual push
    skill[1:, :, push] = 3.0  # rows 1-2: each arm pushes
    obj = np.zeros((n, 2, MAX_OBJECTS))
    obj[:, :, 0] = 4.0  # every head prefers object 0
    out = {"skill": skill, "object": obj, "omega": np.zeros((n, 2, N_SKILLS, OMEGA_DIM))}
    free = np.ones((n, 2), bool)
    assert (decode(out, free, 2, BIMANUAL)[1] == 0).all()
    ok = np.array([[False, True], [False, True], [False, False]])  # object 0 in the bin; row 2: both
    sk, ob, _ = decode(out, free, 2, BIMANUAL, objects_ok=ok)
    assert sk[0].tolist() == [bi_push, bi_push] and ob[0].tolist() == [1, 1]  # the other box, still one
    assert sk[1].tolist() == [push, push] and ob[1].tolist() == [1, 1]
    assert sk[2].tolist() == [WAIT, WAIT]  # nothing left to work on


def test_decoding_reads_each_arms_own_object_and_omega_and_a_bimanual_skills_mean():
    push, rotate, bi_push = skill_id("push"), skill_id("rotate"), skill_id("bi_push")
    skill = np.full((2, 2, N_SKILLS), -5.0)
    skill[0, 0, push], skill[0, 1, rotate] = 3.0, 3.0  # row 0: left push, right rotate
    skill[1, :, bi_push] = 3.0  # row 1: one bimanual push
    obj = np.zeros((2, 2, MAX_OBJECTS))
    obj[:, 0, 1], obj[:, 1, 0] = 2.0, 1.0  # the left head prefers object 1, the right head object 0
    omega = np.arange(2 * 2 * N_SKILLS * OMEGA_DIM, dtype=float).reshape(2, 2, N_SKILLS, OMEGA_DIM) / 100
    out = {"skill": skill, "object": obj, "omega": omega}
    sk, ob, om = decode(out, np.ones((2, 2), bool), 2, BIMANUAL)
    assert sk[0].tolist() == [push, rotate] and ob[0].tolist() == [1, 0]
    np.testing.assert_array_equal(om[0], [omega[0, 0, push], omega[0, 1, rotate]])
    # The bimanual push: one object (the best joint one) and, on both arms, the mean omega.
    assert sk[1].tolist() == [bi_push, bi_push] and ob[1].tolist() == [1, 1]
    np.testing.assert_allclose(om[1], [(omega[1, 0, bi_push] + omega[1, 1, bi_push]) / 2] * 2)


def test_sequential_decoding_scores_the_right_arms_wait_and_nothing_for_a_busy_arm():
    push, rotate = skill_id("push"), skill_id("rotate")
    n = 3
    skill = np.full((n, 2, N_SKILLS), -5.0)
    skill[:, 0, push], skill[:, 0, WAIT] = 0.5, 0.0  # the left arm: push a little likelier
    skill[2, 0, push] = -0.5  # row 2: wait a little likelier
    given = np.full((n, N_SKILLS + 1, N_SKILLS), -5.0)
    given[:, push, push], given[:, push, WAIT] = 3.0, -5.0  # after a left push the right arm would push
    given[:, WAIT, rotate] = 5.0  # after a left wait it rotates, surely
    zeros = {"object": np.zeros((n, 2, MAX_OBJECTS)), "omega": np.zeros((n, 2, N_SKILLS, OMEGA_DIM))}
    tables = {
        "skill": skill,
        **zeros,
        "skill_given": given,
        "object_given": np.zeros((n, N_SKILLS + 1, MAX_OBJECTS)),
        "omega_given": np.zeros((n, N_SKILLS + 1, N_SKILLS, OMEGA_DIM)),
    }
    # Both free: (push, wait) pays for the right arm's unlikely wait, so (wait, rotate) wins.
    sk = decode(tables, np.ones((n, 2), bool), 2, BIMANUAL, one_skill=True)[0]
    assert sk[0].tolist() == [WAIT, rotate]
    # The right arm busy: the left arm's own probabilities alone decide.
    busy = np.array([[True, False]] * n)
    sk = decode(tables, busy, 2, BIMANUAL, one_skill=True)[0]
    assert sk[1, 0] == push and sk[2, 0] == WAIT


def test_decoding_reads_the_right_arm_given_the_left_arms_choice():

    push = skill_id("push")
    n, k = 3, MAX_OBJECTS
    skill = np.full((n, 2, N_SKILLS), -5.0)
    skill[:, :, push], skill[:, :, WAIT] = 0.2, 0.0  # each arm alone: push a little likelier
    out = {"skill": skill, "object": np.zeros((n, 2, k)), "omega": np.zeros((n, 2, N_SKILLS, OMEGA_DIM))}
    free = np.ones((n, 2), bool)
    # Independent heads: both arms push at once.
    assert decode(out, free, 2, BIMANUAL)[0].tolist() == [[push, push]] * n
    # Given the left arm pushes, the right arm waits; given it waits, the right arm pushes.
    given = np.full((n, N_SKILLS + 1, N_SKILLS), -5.0)
    given[:, :, WAIT] = 0.0
    given[:, push, WAIT], given[:, push, push] = 3.0, -3.0
    given[:, WAIT, push] = 3.0
    given[2, push, WAIT] = given[2, push, push] = 0.0  # row 2: after a left push, the right arm is unsure,
    # so (wait, push) is the likelier pair though the left arm's own push is likelier than its wait
    omega_given = np.zeros((n, N_SKILLS + 1, N_SKILLS, OMEGA_DIM))
    omega_given[:, WAIT, push, 0] = 0.25  # the right arm's push target, given the left arm waits
    tables = {**out, "skill_given": given, "object_given": np.zeros((n, N_SKILLS + 1, k)), "omega_given": omega_given}
    sk, _, om = decode(tables, free, 2, BIMANUAL)
    assert sk[0].tolist() == [push, WAIT] and sk[2].tolist() == [WAIT, push]
    assert om[2, 1, 0] == 0.25
    # A busy left arm: the right arm answers "no choice" (the table's last row).
    given[:, N_SKILLS, rotate := skill_id("rotate")] = 9.0
    sk, _, _ = decode(tables, np.array([[False, True]] * n), 2, BIMANUAL)
    assert (sk[:, 1] == rotate).all()


def test_decision_tables_are_the_right_arm_given_each_left_choice():
    from tandem.scheduler.modeling import SchedulerModel, not_chosen

    torch.manual_seed(0)
    model = SchedulerModel(CFG, 9).eval()
    x = torch.randn(5, CFG.window, 9)
    with torch.no_grad():
        tables = model.decision_tables(x)
        for c in range(N_SKILLS + 1):
            ref = model(x, torch.full((5,), c))
            for k in ("skill", "object", "omega"):
                torch.testing.assert_close(tables[f"{k}_given"][:, c], ref[k][:, 1])
                if c == not_chosen():
                    torch.testing.assert_close(tables[k], ref[k])
    # The conditioning matters: the right arm's skill logits differ with the left arm's choice.
    assert (tables["skill_given"][:, 0] - tables["skill_given"][:, 1]).abs().max() > 1e-3


def test_sequential_planner_starts_one_skill_at_a_time():
    from tandem.scheduler.policy import wait_beside_a_running_skill

    push, rotate, bi_rot = skill_id("push"), skill_id("rotate"), skill_id("bi_rotate")
    n = 3
    logits = np.full((n, 2, N_SKILLS), -5.0)
    logits[:, 0, push], logits[:, 0, WAIT] = 2.0, 0.0  # the left arm: push likelier than wait
    logits[:, 1, rotate], logits[:, 1, WAIT] = 1.0, 0.0  # the right arm: rotate likelier than wait
    logits[2, :, bi_rot] = 4.0  # row 2: both arms' best is one bimanual turn
    out = {"skill": logits, "object": np.zeros((n, 2, MAX_OBJECTS)), "omega": np.zeros((n, 2, N_SKILLS, OMEGA_DIM))}
    free = np.ones((n, 2), bool)
    assert decode(out, free, 2, BIMANUAL)[0][0].tolist() == [push, rotate]  # in parallel
    sk = decode(out, free, 2, BIMANUAL, one_skill=True)[0]
    # (push, wait) is likelier than (wait, rotate): it starts, and the right arm waits.
    assert sk[0].tolist() == [push, WAIT] and sk[1].tolist() == [push, WAIT]
    assert sk[2].tolist() == [bi_rot, bi_rot]  # a bimanual skill is one skill
    # A free arm waits while the other arm runs a skill, but not beside a running wait.
    skill = np.array([[push, rotate], [push, rotate]])
    free = np.array([[True, False], [True, False]])
    running = np.array([[-1, push], [-1, WAIT]])
    assert wait_beside_a_running_skill(skill, free, running).tolist() == [[WAIT, rotate], [push, rotate]]
    # and the same for the right arm beside the left arm's skill
    free, running = free[:, ::-1].copy(), np.array([[push, -1], [WAIT, -1]])
    assert wait_beside_a_running_skill(skill, free, running).tolist() == [[push, WAIT], [push, rotate]]


def _fake_demo_file(path, n_demos=4, n_objects=1):
    from tandem.data.demos import DemoWriter
    from tandem.task.contracts import EpisodeResult, Segment
    from tandem.task.observation import task_obs_dim

    TASK_OBS_DIM = task_obs_dim()

    meta = {
        "env_config": {},
        "skill_checkpoints": {"push": "0"},
        "mode": "parallel",
        "n_objects": n_objects,
        "seed": 0,
        "code_version": "test",
        "window": 3,
        "task_obs_dim": TASK_OBS_DIM,
        "omega_dim": OMEGA_DIM,
        "skills": list(SKILLS),
        "low_level_hz": 0.0,
    }
    rng = np.random.default_rng(1)
    results = []
    for _ in range(n_demos):
        decisions = []
        for k, s in enumerate((skill_id("push"), skill_id("bi_rotate"), skill_id("bi_pick_place"))):
            h = rng.normal(0, 1, (3, TASK_OBS_DIM)).astype(np.float32)
            h[:, 0] = k  # a feature that tells the stage apart
            om = np.zeros((2, OMEGA_DIM))
            om[:, 0] = 0.1 * (k + 1)
            decisions.append(
                {
                    "step": 10 * k,
                    "history": h,
                    "free": np.array([True, True]),
                    "skill": np.array([s, s if s != skill_id("push") else 0]),
                    "obj": np.full(2, n_objects - 1),
                    "omega": om,
                }
            )
        seg = [[Segment("push", 0, [0.1, 0.0], 0.0, 1.0, "success")], [Segment("wait", 0, [], 0.0, 1.0, "timeout")]]
        results.append(EpisodeResult(True, 1.0, 5.0, seg, decisions, None))
    w = DemoWriter(path, meta)
    w.append(results, list(range(n_demos)), attempts=n_demos)
    return path


def test_tiny_model_overfits_a_handful_of_demos_and_round_trips(tmp_path):
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    args = TrainSchedulerArgs(
        data=(str(data),),
        out=str(tmp_path / "s"),
        model=CFG,
        train=TrainConfig(epochs=150, batch_size=16, lr=3e-3, val_fraction=0.0),
    )
    out = train_scheduler(args, progress=False)
    rows = (out / "metrics.csv").read_text().splitlines()
    last = dict(zip(rows[0].split(","), rows[-1].split(","), strict=True))
    assert float(last["train_skill_acc_left"]) == 1.0 and float(last["train_skill_acc_right"]) == 1.0
    assert float(last["train_omega_mae"]) < 0.02
    # The loaded checkpoint reproduces the demonstrated choices.
    from tandem.data.demos import DemoDataset
    from tandem.task.contracts import DecisionRequest

    d = DemoDataset(data).decisions()
    n = len(d["skill"])
    pol = LearnedScheduler.load(out)
    dec = pol.decide(
        DecisionRequest(
            np.arange(n), d["free"], d["history"], {}, np.zeros(n), np.full((n, 2), -1), np.zeros((n, 2), int)
        )
    )
    np.testing.assert_array_equal(dec.skill, d["skill"])
    # The skill weights its demos were made with are kept, and checked against a library's.
    assert json.loads((out / "config.json").read_text())["data"][0]["skill_checkpoints"] == {"push": "0"}
    lib = SimpleNamespace(root=tmp_path / "lib", skills={"push": None})
    (tmp_path / "lib" / "push").mkdir(parents=True)
    (tmp_path / "lib" / "push" / "policy.safetensors").write_bytes(b"other weights")
    with pytest.raises(CheckpointError, match="demos made with another push .*accepted --skills"):
        LearnedScheduler.load(out, library=lib)
    # Refusals: missing file, corrupt weights, config that does not fit the weights.
    with pytest.raises(CheckpointError, match="has no model.safetensors"):
        LearnedScheduler.load(tmp_path / "nothing")
    cfg = json.loads((out / "config.json").read_text())
    cfg["model"]["d_model"] = 64
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="config_hash"):  # not the config the weights were trained with
        LearnedScheduler.load(out)
    (out / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError):
        LearnedScheduler.load(out)


def test_bench_times_the_shipped_scheduler(tmp_path):
    from tandem.bench import BenchArgs, run_bench
    from tandem.config import EnvConfig

    out = tmp_path / "bench.json"
    r = run_bench(
        BenchArgs(env=EnvConfig(num_envs=4), scheduler="checkpoints/scheduler/ours", decisions=10, json=str(out)),
        progress=False,
    )
    assert r["ms_per_decision_one_env"] > 0 and r["batch_envs"] == 4
    data = json.loads(out.read_text())
    assert data["ms_per_batch"] == r["ms_per_batch"]
    assert data["machine"]["cpu_count"] >= 1 and data["machine"]["cpu_model"]
    ref = data["reference"]
    assert ref["torch_small_op_us"] > 0 and ref["python_loop_ms"] > 0
    assert data["decision_in_small_ops"] == pytest.approx(r["ms_per_decision_one_env"] * 1e3 / ref["torch_small_op_us"])


# ------------------------------------------------------------------ goals decoded as places
def _ids(*names):
    return [registry.skill_id(n) for n in names]


def test_push_goals_decode_as_staging_slots_and_never_share_one():
    from tandem.config import SceneConfig
    from tandem.scheduler.policy import SLOT_GOAL_RADIUS, slot_goals

    slots = np.asarray(SceneConfig().staging_slots)
    push, wait, bi_push = _ids("push", "wait", "bi_push")
    box = np.array([[[0.40, 0.30, 0.07], [0.36, -0.30, 0.07]]])  # box 1 nearer the bin
    none = np.full((1, 2), -1)
    # two pushes regressed between the slots: each to its nearest, then apart in x order
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, :, :2] = [[0.34, 0.0], [0.33, 0.01]]
    out, chosen = slot_goals(np.array([[push, push]]), np.array([[0, 1]]), omega, box, slots, none)
    assert chosen.tolist() == [[1, 0]]  # the left arm's box (x 0.40) to the far slot
    assert np.linalg.norm(out[0, 0, :2] - slots[1]) <= SLOT_GOAL_RADIUS + 1e-9
    assert np.linalg.norm(out[0, 1, :2] - slots[0]) <= SLOT_GOAL_RADIUS + 1e-9
    # a push beside one already running to the near slot takes the far one
    out, chosen = slot_goals(np.array([[push, wait]]), np.array([[0, 0]]), omega, box, slots, np.array([[-1, 0]]))
    assert chosen.tolist() == [[1, -1]]
    near = omega.copy()
    near[0, 0, :2] = [0.16, 0.0]  # regressed right at the near slot, which the running push holds
    out, chosen = slot_goals(np.array([[push, wait]]), np.array([[0, 0]]), near, box, slots, np.array([[-1, 0]]))
    assert chosen.tolist() == [[1, -1]]
    out, chosen = slot_goals(np.array([[push, wait]]), np.array([[0, 0]]), near, box, slots, none)
    assert chosen.tolist() == [[0, -1]]
    # a goal near a slot keeps its offset; bi_push gives both arms one slot goal
    omega[0, :, :2] = [[0.155, 0.01], [0.9, 0.9]]
    out, chosen = slot_goals(np.array([[bi_push, bi_push]]), np.array([[0, 0]]), omega, box, slots, none)
    np.testing.assert_allclose(out[0, 0, :2], [0.155, 0.01])
    np.testing.assert_allclose(out[0, 1, :2], out[0, 0, :2])
    assert chosen.tolist() == [[-1, -1]]  # only one-arm pushes hold a slot


def test_bin_targets_decode_as_a_bin_side():
    from tandem.config import SceneConfig
    from tandem.scheduler.policy import bin_goals

    scene = SceneConfig(n_boxes=2)
    pick = registry.skill_id("bi_pick_place")
    size = np.full((1, 2, 3), 0.24)
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, :, :] = [-0.3, -0.02, 0.1, 0.0]  # regressed near the middle, leaning to -y
    y_max = float(scene.bin_slot_y(0.12))
    inset = ExpertConfig.bin_jitter / 2  # the middle of the expert's band, 1 cm in
    assert inset == pytest.approx(0.01)
    # the bin empty: the side the regression leans to, 1 cm in from the outermost place
    box = np.array([[[0.15, 0.0, 0.07], [0.51, 0.0, 0.07]]])
    out = bin_goals(np.array([[pick, pick]]), np.array([[0, 0]]), omega, box, size, np.zeros((1, 2)), scene)
    np.testing.assert_allclose(out[0, :, 1], -(y_max - inset))
    np.testing.assert_allclose(out[0, :, [0, 2, 3]], omega[0, :, [0, 2, 3]])  # x, z, yaw as regressed
    # one box in the bin on the -y side: the next goes beside it, on +y
    box[0, 1] = [-0.30, -0.2, 0.13]
    out = bin_goals(np.array([[pick, pick]]), np.array([[0, 0]]), omega, box, size, np.zeros((1, 2)), scene)
    np.testing.assert_allclose(out[0, :, 1], y_max - inset)
    # inset 0: the outermost place (the decoding until session 41, which the shipped DAgger round used)
    edge = bin_goals(np.array([[pick, pick]]), np.array([[0, 0]]), omega, box, size, np.zeros((1, 2)), scene, 0.0)
    np.testing.assert_allclose(edge[0, :, 1], y_max)


def test_train_metrics_are_measured_across_every_data_file(tmp_path, monkeypatch):
    """The train_* columns come from decisions spread over all training files, not from the
    first file alone (the one-object demos of every shipped scheduler)."""
    from tandem.scheduler import training
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    one = _fake_demo_file(tmp_path / "one.hdf5", n_demos=8)  # 24 one-object decisions first
    two = _fake_demo_file(tmp_path / "two.hdf5", n_demos=8, n_objects=2)
    monkeypatch.setattr(training, "TRAIN_METRIC_DECISIONS", 24)
    assert training.metric_rows(48).tolist()[:2] == [0, 2] and training.metric_rows(48)[-1] == 47
    assert training.metric_rows(5).tolist() == [0, 1, 2, 3, 4]
    args = TrainSchedulerArgs(
        data=(str(one), str(two)), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1, val_fraction=0.0)
    )
    rows = (train_scheduler(args, progress=False) / "metrics.csv").read_text().splitlines()
    last = dict(zip(rows[0].split(","), rows[-1].split(","), strict=True))
    assert 0.0 <= float(last["train_object_acc"]) <= 1.0  # nan if only one-object decisions were measured
    assert float(last["train_ce_object"]) > 0.0


def test_training_refuses_a_diverged_loss_and_resumes_only_what_it_made(tmp_path, monkeypatch):
    """A NaN loss stops training with the last epoch's files intact; a resume with other model
    settings, or from corrupt files, is refused naming them; a NaN in normalization.json is
    refused at load."""
    import dataclasses

    from tandem.scheduler import training
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.scheduler.training import TrainingError, TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    args = TrainSchedulerArgs(
        data=(str(data),),
        out=str(tmp_path / "s"),
        model=CFG,
        train=TrainConfig(epochs=2, batch_size=16, val_fraction=0.0),
    )
    out = train_scheduler(args, progress=False)
    weights = (out / "model.safetensors").read_bytes()
    real = training.bc_loss

    def nan_loss(*a, **k):
        loss, terms = real(*a, **k)
        return loss * float("nan"), terms

    monkeypatch.setattr(training, "bc_loss", nan_loss)
    longer = dataclasses.replace(args, train=dataclasses.replace(args.train, epochs=3), resume=True)
    with pytest.raises(TrainingError, match=r"loss became nan in epoch 3 .* keeps epoch 2's weights"):
        train_scheduler(longer, progress=False)
    with pytest.raises(TrainingError, match="in epoch 1 .* nothing was saved"):
        train_scheduler(dataclasses.replace(args, out=str(tmp_path / "fresh")), progress=False)
    assert not [p.name for p in (tmp_path / "fresh").rglob("*") if p.is_file()]  # as it says
    monkeypatch.setattr(training, "bc_loss", real)
    assert (out / "model.safetensors").read_bytes() == weights
    # a resume trains at this command's --train.lr, not the one saved with the optimiser state
    from tandem.scheduler.modeling import SchedulerModel

    model = SchedulerModel(CFG, int(json.loads((out / "config.json").read_text())["obs_dim"]))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-5, weight_decay=0.0)
    data_desc = json.loads((out / "config.json").read_text())["data"]
    rng = np.random.default_rng(99)
    epoch, _, _, streams = training._load_resume(out, model, opt, CFG, model_obs_dim(out), args.train, data_desc, rng)
    assert epoch == 2 and opt.param_groups[0]["lr"] == 1e-5 and opt.param_groups[0]["weight_decay"] == 0.0
    saved = torch.load(out / "resume" / "state.pt", weights_only=True)
    assert streams is True and rng.bit_generator.state == saved["numpy_rng"]  # the run's stream, not seed 99's
    assert len((out / "metrics.csv").read_text().splitlines()) == 3  # header + 2 epochs
    with pytest.raises(CheckpointError, match=r"--model.d-ff 32 \(the run: 64\)"):
        train_scheduler(dataclasses.replace(longer, model=dataclasses.replace(CFG, d_ff=32)), progress=False)
    (out / "resume" / "state.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="resume/state.pt is corrupt"):
        train_scheduler(longer, progress=False)
    norm = json.loads((out / "normalization.json").read_text())
    norm["std"][0] = float("nan")
    (out / "normalization.json").write_text(json.dumps(norm))
    with pytest.raises(CheckpointError, match="normalization.json holds a non-finite"):
        LearnedScheduler.load(out)


def test_a_resume_keeps_the_runs_split_and_data_and_one_with_nothing_to_train_writes_nothing(tmp_path):
    """--resume may train more epochs at another learning rate, but another --train.seed,
    --train.val-fraction or other demo files are refused by name; a resume already at its
    --train.epochs leaves every file as it was (the checkpoint still loads)."""
    import dataclasses

    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    other = _fake_demo_file(tmp_path / "e.hdf5", n_demos=3)
    args = TrainSchedulerArgs(
        data=(str(data),), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1, batch_size=16)
    )
    out = train_scheduler(args, progress=False)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    again = dataclasses.replace(args, resume=True, train=dataclasses.replace(args.train, lr=1e-5))
    assert train_scheduler(again, progress=False) == out  # nothing to train: lr changed, no file touched
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    LearnedScheduler.load(out)
    for change, match in [
        ({"train": dataclasses.replace(args.train, epochs=2, seed=3)}, r"--train.seed 3 \(the run: 0\)"),
        ({"train": dataclasses.replace(args.train, epochs=2, val_fraction=0.5)}, r"--train.val-fraction 0.5"),
        ({"data": (str(data), str(other)), "train": dataclasses.replace(args.train, epochs=2)}, r"--data .*e.hdf5"),
    ]:
        with pytest.raises(CheckpointError, match=match):
            train_scheduler(dataclasses.replace(args, resume=True, **change), progress=False)
    longer = dataclasses.replace(again, train=dataclasses.replace(again.train, epochs=2))
    norm = (out / "normalization.json").read_text()
    stale = json.loads(norm)
    stale["mean"][0] += 0.5
    (out / "normalization.json").write_text(json.dumps(stale))
    with pytest.raises(CheckpointError, match="model.safetensors"):  # not the weights' normalisation
        train_scheduler(longer, progress=False)
    (out / "normalization.json").write_text(norm)
    train_scheduler(longer, progress=False)
    assert json.loads((out / "config.json").read_text())["train"]["lr"] == 1e-5  # beside the weights it trained
    LearnedScheduler.load(out)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: SchedulerConfig(d_model=0), "--model.d-model"),
        (lambda: SchedulerConfig(n_layers=0), "--model.n-layers"),
        (lambda: SchedulerConfig(d_ff=0), "--model.d-ff"),
        (lambda: SchedulerConfig(dropout=2.0), "--model.dropout"),
        (lambda: _train_cfg(lr=-1.0), "--train.lr"),
        (lambda: _train_cfg(lr=float("nan")), "--train.lr"),
        (lambda: _train_cfg(weight_decay=-1.0), "--train.weight-decay"),
        (lambda: _train_cfg(epochs=0), "--train.epochs = 0"),
        (lambda: _train_cfg(batch_size=0), "--train.batch-size = 0"),
    ],
)
def test_scheduler_settings_out_of_range_are_refused(make, field):
    from tandem.config import ConfigError

    with pytest.raises(ConfigError, match=field):
        make()


def _train_cfg(**kw):
    from tandem.scheduler.configuration import TrainConfig

    return TrainConfig(**kw)


def model_obs_dim(out) -> int:
    return int(json.loads((out / "config.json").read_text())["obs_dim"])


def test_skill_weights_are_checked_only_where_both_sides_know_them(tmp_path):
    import hashlib

    from tandem.scheduler.policy import check_skill_weights

    (tmp_path / "push").mkdir()
    (tmp_path / "push" / "policy.safetensors").write_bytes(b"weights")
    sha = hashlib.sha256(b"weights").hexdigest()
    lib = SimpleNamespace(root=tmp_path, skills={"push": None})
    check_skill_weights({"data": [{"skill_checkpoints": {"push": sha}}]}, lib, "s")  # the same weights
    check_skill_weights({"data": [{"file": "old.hdf5"}]}, lib, "s")  # a checkpoint from before: unchecked
    check_skill_weights({"data": [{"skill_checkpoints": {"push": "0"}}]}, SimpleNamespace(root=None), "s")
    check_skill_weights({"data": [{"skill_checkpoints": {"push": "not-from-a-checkpoint"}}]}, lib, "s")
    with pytest.raises(CheckpointError, match="s was trained on demos made with another push"):
        check_skill_weights({"data": [{"skill_checkpoints": {"push": "0" * 64}}]}, lib, "s")


def test_the_shipped_slot_ours_runs_only_with_the_skill_weights_of_its_demos():
    """The slot task's ours (session 30) keeps its demos' skill hashes: it loads with the slot
    library and is refused with the session-19 library, which has the same six skills but other
    bi_push, bi_pick_place and push weights."""
    from pathlib import Path

    from tandem.scheduler.policy import LearnedScheduler
    from tandem.task.library import SkillLibrary

    root = Path(__file__).resolve().parents[1] / "checkpoints"
    ours = root / "scheduler_slots" / "ours"
    if not (ours / "model.safetensors").is_file():
        pytest.skip("no shipped slot scheduler")
    assert any(d.get("skill_checkpoints") for d in json.loads((ours / "config.json").read_text())["data"])
    LearnedScheduler.load(ours, library=SkillLibrary.load(root / "skills_neighbour"))
    with pytest.raises(CheckpointError, match="trained on demos made with another"):
        LearnedScheduler.load(ours, library=SkillLibrary.load(root / "candidates" / "skills_neighbour_s19"))


def test_a_resumed_run_ends_with_the_weights_of_an_uninterrupted_one(tmp_path):
    """The epochs' shuffles and dropout continue across --resume: 1 epoch then a resume to 3
    gives the weights of 3 epochs in one run (both streams are saved in resume/state.pt)."""
    import dataclasses

    from safetensors.torch import load_file

    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    cfg = dataclasses.replace(CFG, dropout=0.3)  # so that torch's stream matters too
    run = TrainSchedulerArgs(data=(str(data),), model=cfg, train=TrainConfig(epochs=3, batch_size=8))
    whole = train_scheduler(dataclasses.replace(run, out=str(tmp_path / "whole")), progress=False)
    part = dataclasses.replace(run, out=str(tmp_path / "part"), train=dataclasses.replace(run.train, epochs=1))
    train_scheduler(part, progress=False)
    torch.manual_seed(123)  # what ran in between moves the global stream; the resume restores it
    resumed = train_scheduler(dataclasses.replace(part, train=run.train, resume=True), progress=False)
    a, b = load_file(whole / "model.safetensors"), load_file(resumed / "model.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_slot_decoding_snaps_each_arms_push_and_leaves_other_skills_goals_alone():
    """A lone push of either arm goes to the slot nearest its regressed goal (the far one too),
    two pushes regressed to different slots keep them, a push beside one holding the far slot
    takes the near one, and the goals of skills that are not pushes are left as regressed."""
    from tandem.config import SceneConfig
    from tandem.scheduler.policy import SLOT_GOAL_RADIUS, slot_goals

    slots = np.asarray(SceneConfig().staging_slots)
    push, wait, rotate, pick = _ids("push", "wait", "rotate", "bi_pick_place")
    # box 0 nearer the bin in x, but further along y: the x order decides, not y
    box = np.array([[[0.36, 0.30, 0.07], [0.40, -0.30, 0.07]]])
    none = np.full((1, 2), -1)
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, :, :2] = [[0.9, 0.9], [0.47, 0.02]]  # the right arm's regressed near the far slot
    out, chosen = slot_goals(np.array([[wait, push]]), np.array([[0, 1]]), omega, box, slots, none)
    assert chosen.tolist() == [[-1, 1]]
    np.testing.assert_allclose(out[0, 0], omega[0, 0])  # the waiting arm's omega untouched
    off = np.array([0.47, 0.02]) - slots[1]
    np.testing.assert_allclose(out[0, 1, :2], slots[1] + off * SLOT_GOAL_RADIUS / np.linalg.norm(off))
    # two pushes regressed to different slots keep them, whatever the boxes' order
    omega[0, :, :2] = [[0.50, 0.0], [0.15, 0.0]]
    _, chosen = slot_goals(np.array([[push, push]]), np.array([[0, 1]]), omega, box, slots, none)
    assert chosen.tolist() == [[1, 0]]
    # two on one slot: the box nearer the bin in x (box 0, x 0.36) to the near slot
    omega[0, :, :2] = [[0.30, 0.0], [0.31, 0.0]]
    _, chosen = slot_goals(np.array([[push, push]]), np.array([[0, 1]]), omega, box, slots, none)
    assert chosen.tolist() == [[0, 1]]
    # a push regressed at the far slot while the other arm's push holds it: the near one
    omega[0, 0, :2] = [0.51, 0.0]
    _, chosen = slot_goals(np.array([[push, wait]]), np.array([[0, 0]]), omega, box, slots, np.array([[-1, 1]]))
    assert chosen.tolist() == [[0, -1]]
    # turns and lifts keep their regressed omegas (a lift's x, y are its bin target)
    omega = np.random.default_rng(0).normal(size=(2, 2, registry.omega_dim()))
    skill = np.array([[rotate, wait], [pick, pick]])
    out, chosen = slot_goals(skill, np.zeros((2, 2), int), omega, np.repeat(box, 2, 0), slots, np.full((2, 2), -1))
    np.testing.assert_array_equal(out, omega)
    assert (chosen == -1).all()


def test_bin_side_decoding_reads_the_left_arms_goal_and_the_boxs_width_across_the_bin():
    """The bimanual lift's target is the left arm's (both arms get it); its outermost place
    depends on the box's extent along y at the regressed yaw; a regressed y of exactly 0 goes
    to +y; one object keeps its regressed target."""
    from tandem.config import SceneConfig
    from tandem.envs.box_pose import box_extent_along
    from tandem.scheduler.policy import bin_goals

    scene = SceneConfig(n_boxes=2)
    pick = registry.skill_id("bi_pick_place")
    size = np.array([[[0.30, 0.20, 0.2], [0.24, 0.24, 0.2]]])  # box 0 longer in x than y
    box = np.array([[[0.15, 0.0, 0.07], [0.51, 0.0, 0.07]]])
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, 0] = [-0.3, 0.0, 0.1, 0.0]  # the left arm: y exactly 0, yaw 0
    omega[0, 1] = [-0.2, -0.1, 0.2, 0.5]  # the right arm's own regression is not read
    out = bin_goals(np.array([[pick, pick]]), np.array([[0, 1]]), omega, box, size, np.zeros((1, 2)), scene)
    y_max = float(scene.bin_slot_y(box_extent_along(size[0, 0][None], np.array([0.0]), np.pi / 2)[0]))
    assert y_max != pytest.approx(float(scene.bin_slot_y(0.15)))  # its half width across y (0.10), not along x
    np.testing.assert_allclose(out[0, :, 1], y_max - ExpertConfig.bin_jitter / 2)
    # one object: the target stays as regressed
    one = bin_goals(
        np.array([[pick, pick]]), np.zeros((1, 2), int), omega, box[:, :1], size[:, :1], np.zeros((1, 1)), scene
    )
    np.testing.assert_array_equal(one, omega)


def test_a_normalisation_with_a_zero_std_or_a_non_finite_mean_is_refused():
    from tandem.scheduler.policy import check_normalization

    check_normalization(np.zeros(3), np.ones(3), "x")  # finite, std > 0: accepted
    for mean, std in [(np.zeros(3), np.array([1.0, 0.0, 1.0])), (np.array([0.0, np.nan, 0.0]), np.ones(3))]:
        with pytest.raises(CheckpointError, match="x: normalization.json holds a non-finite mean or a std <= 0"):
            check_normalization(mean, std, "x")


def test_an_episodes_reset_frees_the_slots_its_pushes_held(tmp_path):
    """A push's slot is held until its episode ends: the next episode in that env starts with
    both slots free (else its first push would avoid a slot nothing holds)."""
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    out = train_scheduler(
        TrainSchedulerArgs(data=(str(data),), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1)),
        progress=False,
    )
    sched = LearnedScheduler.load(out)
    sched.push_slot[3] = np.array([1, 0])
    sched.push_slot[4] = np.array([0, -1])
    sched.reset([3], layouts=None)
    assert sched.push_slot[3].tolist() == [-1, -1] and sched.push_slot[4].tolist() == [0, -1]


def test_a_slot_scheduler_decides_slot_goals_and_holds_them_while_its_pushes_run(tmp_path, monkeypatch):
    """LearnedScheduler with ``places`` (a slot library's scene) runs its regressed goals through
    the slot decoding: two pushes started together between the slots go one to each slot, and a
    push decided while the other arm's push runs takes the slot that push does not hold;
    a busy arm's row starts nothing. Without ``places`` the goals stay as regressed."""
    from tandem.config import SceneConfig
    from tandem.scheduler import policy
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler
    from tandem.task.contracts import DecisionRequest
    from tandem.task.observation import task_obs_dim

    data = _fake_demo_file(tmp_path / "d.hdf5")
    out = train_scheduler(
        TrainSchedulerArgs(data=(str(data),), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1)),
        progress=False,
    )
    push, wait = _ids("push", "wait")
    regressed = np.zeros((1, 2, registry.omega_dim()))
    regressed[0, :, :2] = [[0.33, 0.0], [0.32, 0.0]]  # both between the slots, nearer the near one
    monkeypatch.setattr(
        policy,
        "decode",
        lambda out, free, n_obj, bim, one_skill=False, objects_ok=None: (
            np.array([[push, push]]),
            np.array([[0, 1]]),
            regressed,
        ),
    )
    scene = SceneConfig(n_boxes=2)
    slots = np.asarray(scene.staging_slots)
    box = np.array([[[0.40, 0.30, 0.07], [0.36, -0.30, 0.07]]])  # box 1 nearer the bin: the near slot
    obs = {"box_pos": box, "box_size": np.full((1, 2, 3), 0.24), "box_yaw": np.zeros((1, 2))}

    def request(free, running):
        return DecisionRequest(
            env_ids=np.array([0]),
            free=np.array([free]),
            history=np.zeros((1, CFG.window, task_obs_dim()), np.float32),
            obs=obs,
            time=np.zeros(1),
            running=np.array([running]),
            running_obj=np.array([[0, 1]]),
        )

    plain = policy.LearnedScheduler.load(out)
    np.testing.assert_array_equal(plain.decide(request([True, True], [-1, -1])).omega, regressed)
    sched = policy.LearnedScheduler.load(out, places=scene)
    sched.reset([0], None)
    d = sched.decide(request([True, True], [-1, -1]))
    assert np.linalg.norm(d.omega[0, 0, :2] - slots[1]) < 0.2 and np.linalg.norm(d.omega[0, 1, :2] - slots[0]) < 0.2
    assert sched.push_slot[0].tolist() == [1, 0]
    # the right arm's push has run to the near slot and ended; the left arm's still runs to the far one
    d = sched.decide(request([False, True], [push, -1]))
    assert np.linalg.norm(d.omega[0, 1, :2] - slots[0]) < 0.2  # the near one: the far one is held
    assert sched.push_slot[0].tolist() == [1, 0]  # the busy left arm started nothing
    regressed[0, 1, :2] = [0.50, 0.0]  # regressed right at the held far slot
    d = sched.decide(request([False, True], [push, -1]))
    assert np.linalg.norm(d.omega[0, 1, :2] - slots[0]) < 0.2
    d = sched.decide(request([False, True], [wait, -1]))  # beside a wait nothing is held
    assert np.linalg.norm(d.omega[0, 1, :2] - slots[1]) < 0.2


def test_a_scheduler_of_another_skill_vocabulary_is_refused_by_name(tmp_path):
    """A checkpoint records the skills its heads were trained on; loaded beside a library
    that gives other skills (here the six-skill one against a seven-skill checkpoint), it is
    refused with both lists, before its weights are read."""
    from tandem.config import ConfigError
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    out = train_scheduler(
        TrainSchedulerArgs(data=(str(data),), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1)),
        progress=False,
    )
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["skills"] == list(registry.skills())
    cfg["skills"] = [*cfg["skills"], "approach"]
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ConfigError, match=r"was trained on the skills \[.*'approach'\], but the loaded skill library"):
        LearnedScheduler.load(out)


def test_a_resume_from_a_state_without_streams_says_so_and_a_corrupt_stream_is_refused(tmp_path, capsys):
    import dataclasses

    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    args = TrainSchedulerArgs(data=(str(data),), out=str(tmp_path / "s"), model=CFG, train=TrainConfig(epochs=1))
    out = train_scheduler(args, progress=False)
    state_path = out / "resume" / "state.pt"
    state = torch.load(state_path, weights_only=True)
    longer = dataclasses.replace(args, resume=True, train=dataclasses.replace(args.train, epochs=2))
    torch.save({"optimizer": state["optimizer"], "epoch": 1}, state_path)  # as saved before the streams
    train_scheduler(longer, progress=False)
    assert "predates saved random streams" in capsys.readouterr().out
    for bad in ({**state, "numpy_rng": "PCG64"}, {**state, "torch_rng": torch.zeros(3)}):
        torch.save(bad, state_path)
        with pytest.raises(CheckpointError, match="resume/state.pt is corrupt"):
            train_scheduler(
                dataclasses.replace(longer, train=dataclasses.replace(args.train, epochs=3)), progress=False
            )


def test_a_learned_scheduler_starts_nothing_on_a_box_in_the_bin_or_off_the_table():
    from tandem.config import SceneConfig
    from tandem.scheduler.modeling import SchedulerModel
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.task.contracts import DecisionRequest
    from tandem.task.observation import OBJ_FIELDS, obs_layout

    layout, n = obs_layout(), 64
    torch.manual_seed(0)
    model = SchedulerModel(CFG, layout.dim)
    scene = SceneConfig(n_boxes=2)
    sched = LearnedScheduler(model, np.zeros(layout.dim), np.ones(layout.dim), scene=scene)
    history = np.random.default_rng(0).normal(0, 1, (n, CFG.window, layout.dim)).astype(np.float32)
    objects = history[..., layout.slice("objects")].reshape(n, CFG.window, MAX_OBJECTS, -1)
    objects[..., OBJ_FIELDS["present"]] = 0.0
    objects[..., :2, OBJ_FIELDS["present"]] = 1.0  # two boxes
    history[..., layout.slice("objects")] = objects.reshape(n, CFG.window, -1)
    table, in_bin, floor = [0.25, 0.1, 0.07], [*scene.bin_center, 0.09], [0.25, -0.1, -0.3]

    def request(*pos):
        obs = {"box_pos": np.tile(np.array(pos, float), (n, 1, 1)), "box_size": np.full((n, 2, 3), 0.2)}
        free, none = np.ones((n, 2), bool), np.full((n, 2), -1)
        return DecisionRequest(np.arange(n), free, history, obs, np.zeros(n), none, none)

    dec = sched.decide(request(table, table))
    working = dec.skill != WAIT
    assert (dec.obj[working] == 0).any() and (dec.obj[working] == 1).any()  # both boxes get chosen
    dec = sched.decide(request(in_bin, table))
    working = dec.skill != WAIT
    assert working.any() and (dec.obj[working] == 1).all()
    assert (sched.decide(request(in_bin, floor)).skill == WAIT).all()


def test_a_free_arm_starts_no_learned_skill_on_the_box_the_other_arm_works():
    from tandem.scheduler.policy import wait_beside_work_on_its_box

    push, rotate = skill_id("push"), skill_id("rotate")
    skill = np.array([[WAIT, rotate], [WAIT, rotate], [WAIT, rotate], [push, rotate]])
    obj = np.array([[0, 1], [0, 0], [0, 1], [0, 1]])
    free = np.array([[False, True], [False, True], [False, True], [True, True]])
    running = np.array([[push, -1], [push, -1], [WAIT, -1], [-1, -1]])
    running_obj = np.array([[1, 0], [1, 0], [1, 0], [0, 0]])
    out = wait_beside_work_on_its_box(skill, obj, free, running, running_obj)
    assert out[0].tolist() == [WAIT, WAIT]  # box 1 is being pushed: the right arm waits
    assert out[1].tolist() == [WAIT, rotate]  # another box: it turns it
    assert out[2].tolist() == [WAIT, rotate]  # beside a wait the box is free
    assert out[3].tolist() == [push, rotate]  # two free arms
    # A scripted skill may stand beside the other arm's work: `approach` readies a pad there.
    registry.set_optional(["approach"])
    try:
        approach = skill_id("approach")
        beside = np.array([[WAIT, approach]])
        out = wait_beside_work_on_its_box(beside, np.array([[0, 1]]), free[:1], running[:1], running_obj[:1])
        assert out.tolist() == [[WAIT, approach]]
    finally:
        registry.set_optional(())
