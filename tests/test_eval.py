"""``tandem eval``: the seed aggregation against hand-computed numbers, and each method's wiring."""

from pathlib import Path

import numpy as np
import pytest
import torch
from stand_ins import zero_library

from tandem.config import ConfigError, SceneConfig
from tandem.eval.methods import make_scheduler
from tandem.eval.run import EvalArgs, evaluate, summarise
from tandem.skills import registry as _skills
from tandem.task.contracts import DecisionRequest
from tandem.task.layouts import task_layouts
from tandem.task.metrics import completion_progress, object_stage
from tandem.task.observation import ARM_DIM, task_obs_dim

BIMANUAL, SKILLS, WAIT, skill_id = _skills.bimanual_mask(), _skills.skills(), _skills.wait_id(), _skills.skill_id
BIMANUAL_NAMES = _skills.bimanual()
TASK_OBS_DIM = task_obs_dim()

ROOT = Path(__file__).resolve().parents[1]
PUSH, ROTATE, BI_ROTATE = skill_id("push"), skill_id("rotate"), skill_id("bi_rotate")


LIB = zero_library()


def test_summarise_gives_the_mean_and_the_population_std_over_seeds():
    per_seed = [
        {"seed": 0, "sr": 1.0, "cp": 1.0, "ed": 4.0, "two_at_once": 0.3},
        {"seed": 1, "sr": 0.5, "cp": 0.75, "ed": 7.0, "two_at_once": 0.0},
        {"seed": 2, "sr": 0.0, "cp": 0.5, "ed": 10.0, "two_at_once": 0.0},
    ]
    r = summarise(EvalArgs(method="do-nothing", objects=1, episodes=2, seeds=3), per_seed)
    # sr: mean 0.5; deviations 0.5, 0, -0.5: population variance 0.5 / 3
    assert r["sr"] == {"mean": pytest.approx(0.5), "std": pytest.approx(np.sqrt(0.5 / 3))}
    assert r["cp"] == {"mean": pytest.approx(0.75), "std": pytest.approx(np.sqrt(0.125 / 3))}
    assert r["ed"] == {"mean": pytest.approx(7.0), "std": pytest.approx(np.sqrt(18 / 3))}
    assert r["two_at_once"] == {"mean": pytest.approx(0.1), "std": pytest.approx(np.sqrt(0.06 / 3))}
    assert r["std"] == "population"
    assert r["per_seed"] == per_seed and (r["method"], r["objects"], r["episodes"], r["seeds"]) == (
        "do-nothing",
        1,
        2,
        3,
    )


def test_eval_averages_episodes_per_seed_then_seeds(tmp_path):
    """do-nothing: SR 0, ED the time limit, and CP the start stages, known from the layouts."""
    import json

    rec = tmp_path / "r.jsonl"
    args = EvalArgs(method="do-nothing", objects=1, episodes=6, seeds=2, num_envs=3, records=str(rec))
    r = evaluate(args, library=LIB, progress=False)
    scene = SceneConfig(n_boxes=1)
    cp = []
    for seed in range(2):
        lays = task_layouts(scene, "eval", seed, 0, 6)
        start = [object_stage(lay.pos, lay.yaw, np.zeros(1, bool), scene) for lay in lays]
        cp.append(float(np.mean(completion_progress(np.array(start)))))
    assert cp[0] != cp[1]  # the seeds differ, so a mean that took one seed's value would show
    assert [p["cp"] for p in r["per_seed"]] == pytest.approx(cp)
    assert [p["sr"] for p in r["per_seed"]] == [0.0, 0.0] and [p["ed"] for p in r["per_seed"]] == [10.0, 10.0]
    assert r["cp"]["mean"] == pytest.approx(np.mean(cp)) and r["cp"]["std"] == pytest.approx(np.std(cp))
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    assert [(x["seed"], x["layout"]) for x in lines] == [(s, i) for s in range(2) for i in range(6)]
    for seed in range(2):
        assert np.mean([x["cp"] for x in lines if x["seed"] == seed]) == pytest.approx(cp[seed])


def _interrupted_at(n, real, calls):
    """A ``run_unit`` stand-in that records each batch in ``calls`` and raises
    KeyboardInterrupt at the n-th, as Ctrl-C would."""

    def run_unit(*a, **k):
        calls.append(a[2:])
        if len(calls) == n:
            raise KeyboardInterrupt
        return real(*a, **k)

    return run_unit


def test_an_interrupted_eval_resumes_to_the_files_of_an_uninterrupted_one(tmp_path, monkeypatch):
    """Each finished batch is kept beside --json until the run ends; --resume simulates only the
    batches that are not there, and the metrics and records come out byte for byte the same."""
    import dataclasses

    from tandem.eval import run as run_mod

    base = EvalArgs(method="do-nothing", objects=1, episodes=4, seeds=2, num_envs=2)

    def args(name, **kw):
        return dataclasses.replace(
            base, json=str(tmp_path / f"{name}.json"), records=str(tmp_path / f"{name}.jsonl"), **kw
        )

    evaluate(args("whole"), library=LIB, progress=False)
    real, calls = run_mod.run_unit, []
    monkeypatch.setattr(run_mod, "run_unit", _interrupted_at(3, real, calls))
    with pytest.raises(KeyboardInterrupt):
        evaluate(args("cut"), library=LIB, progress=False)
    parts = tmp_path / "cut.json.parts"
    assert sorted(f.name for f in parts.glob("seed*.json")) == ["seed0_from0_n2.json", "seed0_from2_n2.json"]
    with pytest.raises(ConfigError, match=r"changed: episodes\)"):
        evaluate(args("cut", resume=True, episodes=6), library=LIB, progress=False)
    calls.clear()
    monkeypatch.setattr(run_mod, "run_unit", lambda *a, **k: (calls.append(a[2:]), real(*a, **k))[1])
    evaluate(args("cut", resume=True), library=LIB, progress=False)
    assert calls == [(1, 0, 2), (1, 2, 2)]  # seed 1's two batches only
    for suffix in (".json", ".jsonl"):
        whole, cut = (tmp_path / f"whole{suffix}").read_text(), (tmp_path / f"cut{suffix}").read_text()
        assert cut.replace("cut", "whole") == whole if suffix == ".json" else cut == whole
    assert not parts.exists()  # the run ended: its batches are in the files


def test_a_resume_names_each_input_that_changed(tmp_path, monkeypatch):
    """The checkpoint's files, the code and the machine each decide a batch: a resume after any
    of them changed is refused, naming it; with all the same it goes on."""
    import dataclasses
    import json

    from tandem.eval import run as run_mod

    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "config.json").write_text("{}")
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "library.json").write_text("{}")
    args = EvalArgs(method="ours", objects=1, episodes=2, seeds=1, skills=str(lib), json=str(tmp_path / "m.json"))
    run_mod.BatchStore.open(args, str(ckpt))
    again = dataclasses.replace(args, resume=True)
    assert run_mod.BatchStore.open(again, str(ckpt)).settings["inputs"]["checkpoint"] is not None

    def refused(what):
        with pytest.raises(ConfigError, match=rf"\(changed: {what}\)"):
            run_mod.BatchStore.open(again, str(ckpt))

    (ckpt / "config.json").write_text('{"other": 1}')
    refused("the checkpoint's files")
    (ckpt / "config.json").write_text("{}")
    with monkeypatch.context() as m:
        m.setattr("tandem.util.code_version", lambda: "another commit")
        refused(r"the code \(its commit or uncommitted changes\)")
    with monkeypatch.context() as m:
        m.setattr(run_mod.numerics, "environment", lambda: {"cpu": "another"})
        refused("the machine or packages")
    run_mod.BatchStore.open(again, str(ckpt))  # all as made: resumes
    # A settings.json from before inputs were recorded cannot vouch for its batches either.
    kept = tmp_path / "m.json.parts" / "settings.json"
    kept.write_text(json.dumps({k: v for k, v in json.loads(kept.read_text()).items() if k != "inputs"}))
    refused(r"the inputs, which its settings.json \(an older one\) does not record")


def test_a_run_without_resume_starts_afresh_over_kept_batches(tmp_path, monkeypatch):
    from tandem.eval import run as run_mod

    args = EvalArgs(method="do-nothing", objects=1, episodes=4, seeds=1, num_envs=2, json=str(tmp_path / "m.json"))
    real, calls = run_mod.run_unit, []
    monkeypatch.setattr(run_mod, "run_unit", _interrupted_at(2, real, calls))
    with pytest.raises(KeyboardInterrupt):
        evaluate(args, library=LIB, progress=False)
    assert (tmp_path / "m.json.parts" / "seed0_from0_n2.json").is_file()  # one batch kept
    calls.clear()
    monkeypatch.setattr(run_mod, "run_unit", lambda *a, **k: (calls.append(a[2:]), real(*a, **k))[1])
    evaluate(args, library=LIB, progress=False)  # the same settings, but no --resume
    assert calls == [(0, 0, 2), (0, 2, 2)]


def test_a_kept_batch_loads_as_the_episodes_it_saved(tmp_path):
    from tandem.eval.run import BatchStore
    from tandem.task.contracts import EpisodeResult, Segment

    seg = Segment("push", 1, [0.1, 0.2], 0.0, 2.5, "success", 0.01)
    episodes = [
        EpisodeResult(True, 1.0, 7.5, [[seg], []], max_stage=(3, 3), start_stage=(1, 0)),
        EpisodeResult(False, 0.5, 20.0, [[], [seg]], max_stage=(2, 1), start_stage=(0, 0), fault=True),
    ]
    store = BatchStore(tmp_path, {})
    store.save((0, 4, 2), episodes)
    assert store.load((0, 4, 2)) == episodes
    assert store.load((0, 6, 2)) is None  # not kept


def test_a_resume_never_mixes_in_batches_it_cannot_vouch_for(tmp_path, monkeypatch):
    """Kept batches are reused only if made by the same skill files, and only if whole; a
    missing settings file, or a file where the batches go, is refused by name."""
    import dataclasses
    import json

    from tandem.eval import run as run_mod

    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "library.json").write_text("{}")
    args = EvalArgs(
        method="do-nothing", objects=1, episodes=4, seeds=1, num_envs=2, skills=str(lib), json=str(tmp_path / "m.json")
    )
    real, calls = run_mod.run_unit, []
    monkeypatch.setattr(run_mod, "run_unit", _interrupted_at(2, real, calls))
    with pytest.raises(KeyboardInterrupt):
        evaluate(args, library=LIB, progress=False)
    parts = tmp_path / "m.json.parts"
    kept = parts / "seed0_from0_n2.json"
    assert kept.is_file()
    again = dataclasses.replace(args, resume=True)
    (lib / "library.json").write_text('{"changed": 1}')  # same path, other contents
    with pytest.raises(ConfigError, match="changed: the skill library's files"):
        evaluate(again, library=LIB, progress=False)
    (lib / "library.json").write_text("{}")
    (lib / "eval.json").write_text("{}")  # an evaluation's results decide nothing
    (lib / "eval.json.parts").mkdir()  # nor the batches another evaluation keeps in the folder
    (lib / "eval.json.parts" / "settings.json").write_text("{}")
    kept.write_text(json.dumps(json.loads(kept.read_text())[:1]))  # a batch cut short: run again
    calls.clear()
    monkeypatch.setattr(run_mod, "run_unit", lambda *a, **k: (calls.append(a[2:]), real(*a, **k))[1])
    evaluate(again, library=LIB, progress=False)
    assert calls == [(0, 0, 2), (0, 2, 2)]
    assert json.loads((tmp_path / "m.json").read_text())["per_seed"][0]["ed"] == 10.0
    calls.clear()
    monkeypatch.setattr(run_mod, "run_unit", _interrupted_at(2, real, calls))
    with pytest.raises(KeyboardInterrupt):
        evaluate(args, library=LIB, progress=False)
    (parts / "settings.json").unlink()
    with pytest.raises(ConfigError, match="settings.json' is missing or unreadable"):
        evaluate(again, library=LIB, progress=False)
    import shutil

    shutil.rmtree(parts)
    parts.write_text("")
    with pytest.raises(ConfigError, match="m.json.parts' is a file"):
        evaluate(args, library=LIB, progress=False)


# ------------------------------------------------------------------------------ method wiring
def test_expert_methods_run_their_modes_and_do_nothing_waits():
    from tandem.expert.planner import Mode

    scene = SceneConfig(n_boxes=1)
    assert make_scheduler("expert", scene).cfg.mode == Mode.PARALLEL
    assert make_scheduler("expert-sequential", scene).cfg.mode == Mode.SEQUENTIAL
    assert make_scheduler("expert-single-arm", scene).cfg.mode == Mode.SINGLE_ARM
    dec = make_scheduler("do-nothing", scene).decide(_request(np.ones((2, 2), bool)))
    assert (dec.skill == WAIT).all()


class _Tables:
    """A stand-in scheduler model whose decision tables are fixed logits, independent arms: a
    row whose history is marked (feature 0 set, :func:`_request`) prefers one bimanual turn on
    both arms, every other row a left push beside a right rotate."""

    def __init__(self, mean, std):
        self.mark = (0.5 - mean[0]) / std[0]  # halfway to a marked row's normalised feature 0

    def decision_tables(self, x):
        n, s = x.shape[0], len(SKILLS)
        skill = np.full((n, 2, s), -5.0)
        skill[:, 0, PUSH], skill[:, 1, ROTATE] = 2.0, 2.0
        skill[x[:, -1, 0].numpy() > self.mark, :, BI_ROTATE] = 3.0
        skill[:, :, WAIT] = 0.0
        out = {
            "skill": skill,
            "object": np.zeros((n, 2, 2)),
            "omega": np.zeros((n, 2, s, 4)),
        }
        for k in ("skill", "object", "omega"):
            out[f"{k}_given"] = np.repeat(out[k][:, 1:2], s + 1, 1)
        return {k: torch.from_numpy(v) for k, v in out.items()}


def _request(free, running=None):
    n = free.shape[0]
    history = np.zeros((n, 10, TASK_OBS_DIM), dtype=np.float32)
    history[:, :, 2 * ARM_DIM] = 1.0  # object 0 present
    history[0, :, 0] = 1.0  # row 0 marked (_Tables)
    running = np.where(free, -1, PUSH) if running is None else running
    obs = {"box_pos": np.tile([0.25, 0.0, 0.07], (n, 1, 1)), "box_size": np.full((n, 1, 3), 0.2)}  # on the table
    return DecisionRequest(np.arange(n), free, history, obs, np.zeros(n), running, np.zeros((n, 2), dtype=np.int64))


def _learned(method):
    if not (ROOT / "checkpoints" / "scheduler" / method / "model.safetensors").exists():
        pytest.skip(f"no shipped scheduler {method!r}")
    sched = make_scheduler(method, SceneConfig(n_boxes=1))
    sched.model = _Tables(sched.mean, sched.std)
    return sched


def test_ours_may_choose_bimanual_and_parallel_skills():
    dec = _learned("ours").decide(_request(np.ones((2, 2), bool)))
    assert dec.skill.tolist() == [[BI_ROTATE, BI_ROTATE], [PUSH, ROTATE]]
    req = _request(np.array([[True, False]]))
    req.running_obj[:] = [0, 1]  # the right arm pushes another box
    assert _learned("ours").decide(req).skill[0, 0] == PUSH  # beside the right arm's running push
    req.running_obj[:] = [0, 0]  # the right arm pushes the box the left arm would choose
    assert _learned("ours").decide(req).skill[0, 0] == WAIT


def test_sequential_starts_one_skill_at_a_time():
    sched = _learned("sequential")
    dec = sched.decide(_request(np.ones((2, 2), bool)))
    assert dec.skill[0].tolist() == [BI_ROTATE, BI_ROTATE]  # one bimanual skill is one skill
    assert sorted(dec.skill[1].tolist()) in ([WAIT, PUSH], [WAIT, ROTATE])  # never both in parallel
    dec = sched.decide(_request(np.array([[True, False]])))
    assert dec.skill[0, 0] == WAIT  # a free arm waits while the other runs a skill


def test_single_arm_never_chooses_a_bimanual_skill():
    dec = _learned("single-arm").decide(_request(np.ones((2, 2), bool)))
    assert not BIMANUAL[dec.skill].any()
    assert set(dec.skill.ravel().tolist()) <= {WAIT, PUSH, ROTATE}


# ------------------------------------------------------------------------------ evaluate's wiring
def test_eval_refuses_a_task_it_does_not_have():
    with pytest.raises(ValueError, match=r"--objects = 3 is invalid: accepted 1 or 2"):
        evaluate(EvalArgs(method="do-nothing", objects=3), library=LIB, progress=False)


def _result(cp, ed, success=False):
    from tandem.task.contracts import EpisodeResult, Segment

    return EpisodeResult(success, cp, ed, [[Segment("wait", 0, [], 0.0, ed, "unfinished")], []])


def test_eval_gives_each_seed_its_layouts_seed_and_batches(monkeypatch, tmp_path):
    """A flat method (its own rollout) and a scheduler, seen through stand-ins: the layouts of
    split eval for (seed, index), batches of num_envs, seed 1000 + s, results kept in order."""
    import json

    from tandem.eval import run

    calls = []

    class FlatRunner:
        def __init__(self, scene, n, seed, first_episode):
            self.scene, self.n, self.seed, self.first = scene, n, seed, first_episode

        def run(self, layouts, on_step=None):
            calls.append(
                ("flat", self.scene.n_boxes, self.n, self.seed, self.first, [lay.pos.tolist() for lay in layouts])
            )
            return [_result(0.1 * len(calls), 5.0 + i, success=i == 0) for i in range(self.n)]

    monkeypatch.setattr(run, "is_flat", lambda name: name == "rl-scratch")
    monkeypatch.setattr(
        run,
        "make_flat",
        lambda name, scene, n, seed, checkpoint, perturb, first_episode: FlatRunner(scene, n, seed, first_episode),
    )
    out, rec = tmp_path / "m.json", tmp_path / "r.jsonl"
    args = EvalArgs(method="rl-scratch", objects=2, episodes=5, seeds=2, num_envs=3, json=str(out), records=str(rec))
    r = evaluate(args, progress=False)
    scene = SceneConfig(n_boxes=2)
    for (kind, k, n, seed, first, pos), (s, start, count) in zip(
        calls, [(0, 0, 3), (0, 3, 2), (1, 0, 3), (1, 3, 2)], strict=True
    ):
        assert (kind, k, n, seed, first) == ("flat", 2, count, 1000 + s, start)
        assert pos == [lay.pos.tolist() for lay in task_layouts(scene, "eval", s, start, count)]
    # seed 0: cp 0.1 x3 and 0.2 x2, ed 5, 6, 7, 5, 6, one success in each batch
    assert r["per_seed"][0] == {
        "seed": 0,
        "sr": pytest.approx(0.4),
        "cp": pytest.approx(0.14),
        "ed": pytest.approx(5.8),
        "two_at_once": 0.0,
        "faults": 0,
    }
    assert r["two_at_once"] == {"mean": 0.0, "std": 0.0}
    assert r["skill_outcomes"] == {}  # a flat method runs no skills
    assert r["per_seed"][1]["cp"] == pytest.approx(0.34)
    assert json.loads(out.read_text()) == r
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    assert [x["layout"] for x in lines] == [0, 1, 2, 3, 4] * 2 and lines[0]["success"] and not lines[1]["success"]
    assert lines[3]["cp"] == pytest.approx(0.2) and lines[4]["ed"] == 6.0
    assert lines[0]["schedule"] == [
        [
            {
                "skill": "wait",
                "obj": 0,
                "omega": [],
                "start": 0.0,
                "end": 5.0,
                "outcome": "unfinished",
                "others_moved": None,
            }
        ],
        [],
    ]

    seen = []
    real = run.make_scheduler

    def spy(name, scene, seed=0, checkpoint=None, library=None, first_episode=0, bin_inset=None):
        seen.append((name, scene.n_boxes, seed, checkpoint, first_episode))
        assert library is LIB  # the library it will run, for the methods that plan for it
        assert bin_inset is None  # none given: the method's own decoding
        return real(name, scene, seed=seed, checkpoint=checkpoint, library=library, first_episode=first_episode)

    monkeypatch.setattr(run, "make_scheduler", spy)
    evaluate(EvalArgs(method="do-nothing", objects=1, episodes=3, seeds=2, num_envs=2), library=LIB, progress=False)
    # each batch's scheduler is told where in the seed's stream of episodes its batch starts
    # (after one made to check the method before any episode runs)
    assert seen[0] == ("do-nothing", 1, 1000, None, 0)
    assert seen[1:] == [("do-nothing", 1, 1000 + s, None, first) for s in (0, 1) for first in (0, 2)]


def test_eval_writes_a_video_and_a_schedule_chart_of_each_seeds_first_episode(monkeypatch, tmp_path):
    import tandem.sim.render as render
    import tandem.viz.gantt as gantt

    frames_of, charts = [], []

    class Renderer:
        def __init__(self, backend, sim):
            assert sim == 0

        def frame(self):
            return np.zeros((4, 4, 3), np.uint8)

    monkeypatch.setattr(render, "SimRenderer", Renderer)
    monkeypatch.setattr(
        render, "write_video", lambda path, frames, fps: frames_of.append((Path(path), len(frames), fps))
    )
    monkeypatch.setattr(
        gantt, "plot_schedule", lambda sched, path, title, time_limit: charts.append((Path(path), title))
    )
    args = EvalArgs(method="do-nothing", objects=1, episodes=3, seeds=1, num_envs=2, video=str(tmp_path))
    evaluate(args, library=LIB, progress=False)
    steps = 200  # 10 s at 20 Hz: one frame at the reset, then one per policy step of the first batch only
    assert frames_of == [(tmp_path / "do-nothing_obj1_seed0.mp4", steps + 1, 20)]
    assert [c[0] for c in charts] == [tmp_path / "do-nothing_obj1_seed0.png"]
    assert charts[0][1] == "do-nothing, 1 object(s) (default layouts), seed 0: failure, 10.0 s"


def test_a_scheduler_method_loads_the_checkpoint_it_is_given(tmp_path):
    """``--checkpoint`` reaches the learned schedulers (a retrained one is evaluated from its
    own folder, not the shipped one)."""
    from tandem.config import EnvConfig
    from tandem.eval.methods import make_scheduler

    missing = tmp_path / "no_scheduler_here"
    for name in ("ours", "sequential", "single-arm"):
        with pytest.raises(Exception, match="no_scheduler_here"):
            make_scheduler(name, EnvConfig().scene, checkpoint=str(missing))


# ------------------------------------------------------------------ results independent of --num-envs
def test_an_episode_comes_out_the_same_whatever_batch_it_runs_in(tmp_path):
    """The shipped skills under the expert, with box-pose noise and a shove (every per-episode
    stream: the expert's, the env's, the noise's): 3 layouts in one batch of 3 and in batches of
    2 + 1 give the same records, bit for bit."""
    import json

    skills = ROOT / "checkpoints" / "skills"
    if not (skills / "push" / "policy.safetensors").exists():
        pytest.skip("no shipped skills")
    from tandem.envs.perturb import PerturbConfig

    perturb = PerturbConfig(pose_noise_pos=0.01, pose_noise_yaw=0.05, shove_speed=0.3)
    lines = {}
    for n in (3, 2):
        rec = tmp_path / f"r{n}.jsonl"
        args = EvalArgs(method="expert", objects=1, episodes=3, seeds=1, num_envs=n, perturb=perturb, records=str(rec))
        evaluate(args, progress=False)
        lines[n] = [json.loads(x) for x in rec.read_text().splitlines()]
    assert len(lines[3]) == 3 and lines[3] == lines[2]


def test_a_skill_policy_acts_on_each_row_as_if_it_were_alone():
    """A batched matmul's last bits change with the batch size (and so would the episodes):
    each row's action is the one it gets alone, exactly."""
    from tandem.skills.policy import SkillPolicy

    path = ROOT / "checkpoints" / "skills" / "bi_pick_place"
    if not (path / "policy.safetensors").exists():
        pytest.skip("no shipped skills")
    policy = SkillPolicy.load(path)
    x = np.random.default_rng(0).normal(size=(64, policy.obs_dim))
    out = policy.outputs(x)
    assert np.array_equal(out[5:12], policy.outputs(x[5:12]))
    assert all(np.array_equal(out[i], policy.outputs(x[i : i + 1])[0]) for i in (0, 17, 63))


def _random_requests(n, seed=0):
    """n decision requests for two free arms, with noisy arm states in their histories (object
    0 present in all: the number of objects a decision decodes is the batch's)."""
    req = _request(np.ones((n, 2), bool))
    rng = np.random.default_rng(seed)
    arms = req.history[:, :, : 2 * ARM_DIM]
    arms += rng.normal(0, 0.3, arms.shape).astype(np.float32)
    return req


def _rows(req, idx):
    from dataclasses import replace

    idx = np.asarray(idx)
    return replace(
        req,
        env_ids=req.env_ids[idx],
        free=req.free[idx],
        history=req.history[idx],
        obs={k: v[idx] for k, v in req.obs.items()},
        time=req.time[idx],
        running=req.running[idx],
        running_obj=req.running_obj[idx],
    )


@pytest.mark.parametrize("method", ["ours", "hrl"])
def test_a_learned_decision_does_not_depend_on_the_other_rows(method):
    """A scheduler asked for 40 envs at once decides for each what it decides for it alone or
    in a batch of 7: the same skills, objects and omegas, bit for bit."""
    folder = {"ours": "scheduler/ours", "hrl": "baselines/hrl-1obj"}[method]
    if not (ROOT / "checkpoints" / folder).is_dir():
        pytest.skip(f"no shipped {method}")
    sched = make_scheduler(method, SceneConfig(n_boxes=1), checkpoint=str(ROOT / "checkpoints" / folder))
    req = _random_requests(40)
    whole = sched.decide(req)
    for idx in ([3], [10, 11, 12, 13, 14, 15, 16], [39]):
        part = sched.decide(_rows(req, idx))
        for k in ("skill", "obj", "omega"):
            assert np.array_equal(getattr(part, k), getattr(whole, k)[idx]), (k, idx)


def test_rl_scratch_keys_its_envs_and_noise_by_episode():
    """A runner for episodes 3, 4, ... draws env 0's numbers from (seed, 3) and its noise from
    (seed, NOISE_STREAM, 3): what a runner from episode 0 draws for its env 3."""
    from tandem.baselines.rl_scratch import RLScratchRunner
    from tandem.envs.perturb import NOISE_STREAM, PerturbConfig

    path = ROOT / "checkpoints" / "baselines" / "rl-scratch-1obj"
    if not path.is_dir():
        pytest.skip("no shipped rl-scratch")
    noise = PerturbConfig(pose_noise_pos=0.01)
    runner = RLScratchRunner.load(path, SceneConfig(n_boxes=1), 2, seed=5, perturb=noise, first_episode=3)
    assert runner.env.rngs[0].random() == np.random.default_rng([5, 3]).random()
    assert runner.perceive._rng(1)[0].random() == np.random.default_rng([5, NOISE_STREAM, 3]).random()


def test_eval_in_worker_processes_gives_what_one_process_gives(tmp_path):
    """--jobs 2: the shipped skills under the expert, two seeds in batches of 2 + 1 shared by two
    worker processes, give the same records, in order, and the same metrics as one process."""
    import json

    if not (ROOT / "checkpoints" / "skills" / "push" / "policy.safetensors").exists():
        pytest.skip("no shipped skills")
    out = {}
    for jobs in (1, 2):
        rec = tmp_path / f"r{jobs}.jsonl"
        args = EvalArgs(method="expert", objects=1, episodes=3, seeds=2, num_envs=2, records=str(rec), jobs=jobs)
        r = evaluate(args, progress=False)
        out[jobs] = (r["per_seed"], [json.loads(x) for x in rec.read_text().splitlines()], r["skill_outcomes"])
    # every learned skill run of the records, each bimanual one once, by how it ended
    runs = {
        (x["seed"], x["layout"], s["skill"], s["start"], arm if s["skill"] not in BIMANUAL_NAMES else None)
        for x in out[1][1]
        for arm, lane in enumerate(x["schedule"])
        for s in lane
    }
    learned = [k for k in runs if k[2] not in ("wait", "approach")]
    assert sum(sum(v.values()) for v in out[1][2].values()) == len(learned) > 0
    assert [(x["seed"], x["layout"]) for x in out[2][1]] == [(s, i) for s in range(2) for i in range(3)]
    assert out[2] == out[1]
    assert len({json.dumps(x["schedule"]) for x in out[1][1]}) > 1  # the episodes differ, so order counts
    with pytest.raises(ConfigError, match="--jobs"):
        EvalArgs(jobs=0)


def test_evaluate_many_gives_each_run_its_own_result(monkeypatch):
    from tandem.eval.run import evaluate_many

    if not (ROOT / "checkpoints" / "skills" / "push" / "policy.safetensors").exists():
        pytest.skip("no shipped skills")
    monkeypatch.chdir(ROOT)  # the workers load the default --skills, checkpoints/skills
    runs = {k: EvalArgs(method="do-nothing", objects=k, episodes=2, seeds=1) for k in (1, 2)}
    got = dict(evaluate_many(runs, jobs=2))
    assert set(got) == {1, 2}
    for k, args in runs.items():
        want = evaluate(args, library=LIB, progress=False)
        assert got[k]["objects"] == k and got[k]["per_seed"] == want["per_seed"]
    bad = {"x": EvalArgs(method="hrl", objects=1, episodes=1, seeds=1, checkpoint=str(ROOT / "nope"))}
    with pytest.raises(ConfigError, match="nope"):  # a worker's error reaches the caller
        list(evaluate_many(bad, jobs=2))


def test_a_librarys_manifest_names_the_checkpoints_eval_loads_by_default(tmp_path):
    """`tandem eval --skills checkpoints/skills_neighbour --method ours` loads the slot scheduler
    made for that library, not Table 1's; the eval JSON names the library and checkpoint."""
    from tandem.eval.methods import default_checkpoint
    from tandem.task.library import read_manifest

    slots = read_manifest(ROOT / "checkpoints" / "skills_neighbour")
    assert default_checkpoint("ours", 2, slots) == "checkpoints/scheduler_slots/ours"
    assert default_checkpoint("hrl", 2, slots) == "checkpoints/baselines_slots/hrl-2obj"
    assert default_checkpoint("ours", 2, None) == "checkpoints/scheduler/ours"
    assert default_checkpoint("hrl", 1, {}) == "checkpoints/baselines/hrl-1obj"
    assert default_checkpoint("rl-scratch", 1, slots) == "checkpoints/baselines/rl-scratch-1obj"  # runs no skills
    assert default_checkpoint("expert", 1, slots) is None
    for lib in ("skills_neighbour", "candidates/skills_approach", "candidates/skills_far_lift"):
        for folder in read_manifest(ROOT / "checkpoints" / lib)["checkpoints"].values():
            assert (ROOT / folder).is_dir(), folder
    far_lift = read_manifest(ROOT / "checkpoints" / "candidates" / "skills_far_lift")
    for name in ("ours", "sequential", "single-arm", "hrl"):  # every method it runs has a checkpoint
        assert (ROOT / default_checkpoint(name, 2, far_lift)).is_dir(), name
    assert default_checkpoint("hrl", 2, far_lift) == "checkpoints/baselines_slots/hrl-2obj"
    r = evaluate(
        EvalArgs(method="do-nothing", objects=1, episodes=1, seeds=1, skills="lib"), library=LIB, progress=False
    )
    assert (r["skills"], r["checkpoint"]) == ("lib", None)
    (tmp_path / "library.json").write_text('{"checkpoints": {"policies": "x"}}')
    with pytest.raises(ConfigError, match="'checkpoints' must map some of"):
        read_manifest(tmp_path)


def test_a_scheduler_for_a_slot_library_is_the_one_its_manifest_names(monkeypatch):
    from tandem.eval import methods
    from tandem.task.library import SkillLibrary

    if not (ROOT / "checkpoints" / "skills_neighbour" / "push" / "policy.safetensors").exists():
        pytest.skip("no shipped slot skills")
    loaded = []

    def load(path, **kw):
        loaded.append(str(path))
        raise RuntimeError("stop")

    monkeypatch.setattr(methods.LearnedScheduler, "load", staticmethod(load))
    scene = SceneConfig(n_boxes=2)
    with pytest.raises(RuntimeError, match="stop"):
        methods.make_scheduler("ours", scene, library=SkillLibrary.load(ROOT / "checkpoints" / "skills_neighbour"))
    assert loaded == ["checkpoints/scheduler_slots/ours"]
    s19 = SkillLibrary.load(ROOT / "checkpoints" / "candidates" / "skills_neighbour_s19")  # names no folders
    with pytest.raises(ConfigError, match="slot library whose library.json names no schedulers folder"):
        methods.make_scheduler("sequential", scene, library=s19)
    with pytest.raises(ConfigError, match="names no baselines folder"):
        methods.make_scheduler("hrl", scene, library=s19)
    with pytest.raises(RuntimeError, match="stop"):  # a checkpoint given is used as given
        methods.make_scheduler("ours", scene, checkpoint="mine", library=s19)
    assert loaded[-1] == "mine"


def test_the_code_version_tells_uncommitted_edits_apart(tmp_path):
    import subprocess

    from tandem.util import code_version

    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.py").write_text("x = 1\n")
    (tmp_path / "README.md").write_text("doc\n")
    subprocess.run([*git, "add", "-A"], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    clean = code_version(tmp_path)
    assert "+" not in clean and len(clean) == 40
    (tmp_path / "README.md").write_text("other doc\n")  # not code
    assert code_version(tmp_path) == clean
    (tmp_path / "src" / "a.py").write_text("x = 2\n")
    two = code_version(tmp_path)
    (tmp_path / "src" / "a.py").write_text("x = 3\n")
    assert two.startswith(clean + "+") and code_version(tmp_path) not in (clean, two)
    assert code_version(tmp_path / "src" / "nowhere") == "unknown"


def test_a_bin_inset_reaches_the_learned_schedulers_loader_and_is_recorded_when_given(monkeypatch):
    from tandem.eval import methods
    from tandem.scheduler.policy import BIN_INSET

    seen = []

    def load(path, **kw):
        seen.append(kw["bin_inset"])
        raise RuntimeError("stop")

    monkeypatch.setattr(methods.LearnedScheduler, "load", staticmethod(load))
    for inset in (None, 0.0):
        with pytest.raises(RuntimeError, match="stop"):
            make_scheduler("ours", SceneConfig(n_boxes=2), checkpoint="mine", bin_inset=inset)
    assert seen == [BIN_INSET, 0.0]  # None: the shipped decoding
    with pytest.raises(ConfigError, match="--bin-inset"):
        EvalArgs(method="ours", bin_inset=0.2)
    with pytest.raises(ConfigError, match="--method"):
        EvalArgs(method="expert", bin_inset=0.0)
    per_seed = [{"sr": 1.0, "cp": 1.0, "ed": 5.0, "two_at_once": 0.0}]
    assert "bin_inset" not in summarise(EvalArgs(method="ours"), per_seed)  # the shipped JSONs' keys
    assert summarise(EvalArgs(method="ours", bin_inset=0.0), per_seed)["bin_inset"] == 0.0
