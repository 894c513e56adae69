"""DAgger: the expert labels another scheduler's states, its bookkeeping following what ran."""

import json

import numpy as np
import pytest
from stand_ins import zero_library
from test_scheduler import CFG, _fake_demo_file

from tandem.data.demos import DatasetError, DemoDataset
from tandem.eval.methods import DoNothing, make_scheduler
from tandem.expert.planner import Expert, ExpertConfig, Mode
from tandem.scheduler.dagger import DaggerArgs, dagger, relabelled_rollouts
from tandem.scheduler.policy import BIN_INSET
from tandem.skills import registry
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.layouts import task_layouts
from tandem.task.library import SkillLibrary

LIB = zero_library()


def _decisions_equal(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for k in ("step", "free", "skill", "obj", "omega"):
            np.testing.assert_allclose(np.asarray(x[k], float), np.asarray(y[k], float), err_msg=k)


class Drift:
    """A skill policy that always pushes its pads the same way: skills time out with the pads
    away from rest, so the expert retries, switches skill, and waits for its arms to rest."""

    def __init__(self, dim: int):
        self.dim = dim

    def act(self, feats: np.ndarray) -> np.ndarray:
        return np.full((feats.shape[0], self.dim), 0.5)


DRIFT = SkillLibrary.with_policies(
    {name: Drift(6 if registry.entry(name).bimanual else 4) for name in registry.learned()}
)


@pytest.mark.parametrize(
    ("mode", "two_slots"), [(Mode.PARALLEL, False), (Mode.SEQUENTIAL, False), (Mode.PARALLEL, True)]
)
def test_an_expert_labelling_its_own_twin_gives_the_twins_decisions(mode, two_slots):
    # Its labels match the driver's decisions only if follow() books each start as decide()
    # does: tries (a skill switched after RETRIES), last skills (rests before bimanual
    # skills), the slots pushed to, and the rest timers.
    cfg = ExpertConfig(mode=mode, two_slots=two_slots)
    ex = Executor(DRIFT, 2, num_envs=4, seed=4, window=3)
    lays = task_layouts(ex.scene, "train", 4, 0, 4, "mixed")
    driver, labeller = (Expert(ex.scene, cfg, seed=9) for _ in range(2))
    labelled = relabelled_rollouts(ex, driver, labeller, lays)
    ref = Executor(DRIFT, 2, num_envs=4, seed=4, window=3)
    recorded = ref.run(Expert(ref.scene, cfg, seed=9), lays, record_decisions=True)
    assert sum(len(r.decisions) for r in recorded) > 4 * 4
    for r, s in zip(labelled, recorded, strict=True):
        _decisions_equal(r.decisions, s.decisions)
        assert r.schedule == s.schedule


def test_the_expert_books_what_ran_not_what_it_labelled():
    # Driven by a scheduler that never starts anything, the expert's bookkeeping stays empty:
    # it labels the same first step at every decision (booking its own labels, it would switch
    # skill after RETRIES "tries" that never ran).
    ex = Executor(DRIFT, 2, num_envs=4, seed=4, window=3, time_limit=6.0)
    lays = task_layouts(ex.scene, "train", 4, 0, 4, "mixed")
    expert = Expert(ex.scene, ExpertConfig(), seed=9)
    results = relabelled_rollouts(ex, DoNothing(), expert, lays)
    for r in results:
        assert len(r.decisions) >= 10
        first = r.decisions[0]
        assert (first["skill"] != registry.wait_id()).any()
        for d in r.decisions[1:]:
            np.testing.assert_array_equal(d["skill"], first["skill"])
            np.testing.assert_array_equal(d["obj"], first["obj"])
        assert all(seg.skill == registry.WAIT for lane in r.schedule for seg in lane)
    assert all(not tries for tries in expert.tries.values())


def test_follow_books_tries_last_skills_slots_and_rest_timers():
    push, bi_rotate, wait = (registry.skill_id(n) for n in ("push", "bi_rotate", "wait"))
    ex = Executor(DRIFT, 2, num_envs=1, seed=0, window=3)
    lays = task_layouts(ex.scene, "train", 0, 0, 1, "mixed")
    ex.begin(lays)
    expert = Expert(ex.scene, ExpertConfig(two_slots=True), seed=0)
    expert.reset(np.arange(1), lays)
    req = ex.request()
    expert.label(req)
    assert expert.tries[0] == {} and list(expert.last[0]) == [-1, -1]  # labelling books nothing
    expert.resting[0] = np.array([1.0, 1.0])  # both arms waiting to get back to rest since t = 1 s
    omega = np.zeros((1, 2, registry.omega_dim()))
    omega[0, 1, :2] = np.asarray(ex.scene.staging_slots[1]) + 0.01
    expert.follow(req, Decision(np.array([[wait, push]]), np.array([[0, 1]]), omega))
    assert expert.tries[0] == {(1, push): 1}
    assert list(expert.last[0]) == [-1, push] and expert.last_obj[0][1] == 1
    assert expert.pushed[0] == {1: 1}  # the slot nearest the push goal
    np.testing.assert_array_equal(expert.resting[0], [1.0, np.inf])  # a start restarts its timer
    # A bimanual skill is one start on both arms.
    expert.follow(req, Decision(np.array([[bi_rotate, bi_rotate]]), np.array([[0, 0]]), np.zeros_like(omega)))
    assert expert.tries[0] == {(1, push): 1, (0, bi_rotate): 1}
    assert list(expert.last[0]) == [bi_rotate, bi_rotate] and list(expert.last_obj[0]) == [0, 0]


def _tiny_scheduler(tmp_path, epochs=1):
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = _fake_demo_file(tmp_path / "d.hdf5")
    args = TrainSchedulerArgs(
        data=(str(data),), out=str(tmp_path / "ours"), model=CFG, train=TrainConfig(epochs=epochs, val_fraction=0.0)
    )
    return train_scheduler(args, progress=False)


def test_dagger_keeps_the_learners_rollouts_with_the_experts_labels_and_resumes(tmp_path):
    ckpt = _tiny_scheduler(tmp_path)
    out = tmp_path / "dagger.hdf5"
    args = DaggerArgs(checkpoint=str(ckpt), objects=1, n=2, num_envs=2, seed=3, out=str(out))
    r = dagger(args, make_scheduler, library=LIB, progress=False)
    assert r["episodes"] == 2 and r["learner_success_rate"] == 0.0  # failed rollouts are kept too
    ds = DemoDataset(out)
    assert ds.meta["mode"] == "parallel" and ds.meta["dagger"]["method"] == "ours" and ds.meta["window"] == 3
    assert ds.meta["dagger"]["bin_inset"] == BIN_INSET  # the driver's decoding, as evaluated
    # The first decision of each rollout is the expert's choice in that layout's first state.
    ex = Executor(LIB, 1, num_envs=2, seed=3 * 7919, window=3)
    lays = task_layouts(ex.scene, "train", 3, 0, 2, "default")
    expert = Expert(ex.scene, ExpertConfig(), seed=3 * 104729)
    ex.begin(lays, expert)
    first = expert.decide(ex.request())
    got = [ds.episode(i) for i in range(2)]
    for i, g in enumerate(got):
        np.testing.assert_array_equal(g["skill"][0], first.skill[i])
        np.testing.assert_allclose(g["omega"][0], first.omega[i], atol=1e-6)
        assert g["schedule"][0] or g["schedule"][1]  # what the learner ran
    # A scheduler trained on it records where its data came from.
    from tandem.scheduler.configuration import TrainConfig
    from tandem.scheduler.training import TrainSchedulerArgs, train_scheduler

    data = (str(tmp_path / "d.hdf5"), str(out))
    agg = TrainSchedulerArgs(data=data, out=str(tmp_path / "agg"), model=CFG, train=TrainConfig(epochs=1))
    described = json.loads((train_scheduler(agg, progress=False) / "config.json").read_text())["data"]
    assert "dagger" not in described[0] and described[1]["dagger"]["checkpoint"] == str(ckpt)
    assert described[1]["layouts"] == "default" and described[1]["seed"] == 3
    # A rerun appends; a different driver is refused.
    r = dagger(
        DaggerArgs(checkpoint=str(ckpt), objects=1, n=3, num_envs=2, seed=3, out=str(out)),
        make_scheduler,
        library=LIB,
        progress=False,
    )
    assert r["episodes"] == 3 and r["new_episodes"] == 1
    with pytest.raises(DatasetError, match="driven by"):  # the same scheduler, other bin targets
        dagger(
            DaggerArgs(checkpoint=str(ckpt), objects=1, n=4, num_envs=2, seed=3, out=str(out), bin_inset=0.0),
            make_scheduler,
            library=LIB,
            progress=False,
        )
    other = _tiny_scheduler(tmp_path / "b", epochs=2)
    with pytest.raises(DatasetError, match="driven by"):
        dagger(
            DaggerArgs(checkpoint=str(other), objects=1, n=4, num_envs=2, seed=3, out=str(out)),
            make_scheduler,
            library=LIB,
            progress=False,
        )


def test_a_bin_inset_is_for_learned_schedulers_and_under_10_cm():
    from tandem.config import ConfigError, SceneConfig

    with pytest.raises(ConfigError, match="takes no bin inset"):
        make_scheduler("expert", SceneConfig(n_boxes=2), bin_inset=0.0)
    for bad in (-0.01, 0.1):
        with pytest.raises(ConfigError, match="--bin-inset"):
            DaggerArgs(checkpoint="x", bin_inset=bad)


def test_the_driver_runs_with_the_bin_inset_it_records_and_an_older_file_resumes_at_the_edge(tmp_path):
    """The inset is handed to the driving scheduler and recorded; a file from before session 41
    (no ``bin_inset`` in its driver entry) was driven at the edge, so it resumes with 0 only."""
    import h5py

    ckpt = _tiny_scheduler(tmp_path)
    out = tmp_path / "dagger.hdf5"
    seen = []

    def recording(*a, **kw):
        seen.append(kw["bin_inset"])
        return make_scheduler(*a, **kw)

    dagger(
        DaggerArgs(checkpoint=str(ckpt), objects=1, n=2, num_envs=2, seed=3, out=str(out)),
        recording,
        library=LIB,
        progress=False,
    )
    assert seen == [BIN_INSET]
    with h5py.File(out, "r+") as f:  # as written before the inset was recorded
        entry = json.loads(f.attrs["dagger"])
        del entry["bin_inset"]
        f.attrs["dagger"] = json.dumps(entry)
    with pytest.raises(DatasetError, match="--bin-inset"):
        dagger(
            DaggerArgs(checkpoint=str(ckpt), objects=1, n=3, num_envs=2, seed=3, out=str(out)),
            recording,
            library=LIB,
            progress=False,
        )
    edge = DaggerArgs(checkpoint=str(ckpt), objects=1, n=3, num_envs=2, seed=3, out=str(out), bin_inset=0.0)
    assert dagger(edge, recording, library=LIB, progress=False)["new_episodes"] == 1
    assert seen[-1] == 0.0


def test_a_loaded_scheduler_keeps_the_bin_inset_it_was_given(tmp_path):
    from tandem.scheduler.policy import LearnedScheduler

    ckpt = _tiny_scheduler(tmp_path)
    assert LearnedScheduler.load(ckpt).bin_inset == BIN_INSET
    assert LearnedScheduler.load(ckpt, bin_inset=0.02).bin_inset == 0.02


def test_a_scheduler_on_a_slot_scene_decodes_bin_targets_with_its_inset(tmp_path, monkeypatch):
    from tandem.config import SceneConfig
    from tandem.data.demos import DemoDataset
    from tandem.scheduler import policy
    from tandem.task.contracts import DecisionRequest

    ckpt = _tiny_scheduler(tmp_path)
    seen, real = [], policy.bin_goals

    def spy(*a):
        seen.append(a[-1])
        return real(*a)

    monkeypatch.setattr(policy, "bin_goals", spy)
    d, n = DemoDataset(tmp_path / "d.hdf5").decisions(), 2
    obs = {
        "box_pos": np.tile([[0.15, 0.0, 0.07], [0.51, 0.0, 0.07]], (n, 1, 1)),
        "box_size": np.full((n, 2, 3), 0.24),
        "box_yaw": np.zeros((n, 2)),
    }
    pol = policy.LearnedScheduler.load(ckpt, places=SceneConfig(n_boxes=2), bin_inset=0.02)
    req = DecisionRequest(
        np.arange(n), d["free"][:n], d["history"][:n], obs, np.zeros(n), np.full((n, 2), -1), np.zeros((n, 2), int)
    )
    pol.decide(req)
    assert seen == [0.02]
