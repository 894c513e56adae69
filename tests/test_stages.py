"""A skill's chain of training stages (stages.json): replayed stage by stage, and by
``tandem reproduce --task slots`` into a tree of its own."""

import json
from pathlib import Path

import pytest

from tandem.cli import main
from tandem.config import ConfigError, PPOConfig, to_dict
from tandem.results import reproduce as rp
from tandem.results import reproduce_slots as rs
from tandem.skills import registry, stages
from tandem.skills.neighbour import neighbour_variant

REPO = Path(__file__).resolve().parents[1]


def _chain(tmp_path: Path) -> Path:
    """Two tiny bi_push stages: the second resumes the first with other neighbour shares."""
    cfg = to_dict(neighbour_variant(registry.default_config("bi_push"), "bi_push"))
    tiny = {"n_steps": 8, "batch_size": 16, "n_epochs": 1, "net_arch": [16], "checkpoint_every": 1, "min_steps": 0}
    one = json.loads(json.dumps(cfg))
    one["neighbour"].update(standing=0.7, waiting=0.0)
    two = json.loads(json.dumps(cfg))
    two["neighbour"].update(standing=0.5, waiting=0.25)
    data = {
        "skill": "bi_push",
        "stages": [
            {"stage": 1, "skill_config": one, "ppo": to_dict(PPOConfig(total_steps=64, **tiny)), "num_envs": 4},
            {"stage": 2, "skill_config": two, "ppo": to_dict(PPOConfig(total_steps=128, **tiny)), "num_envs": 4},
        ],
    }
    for s in data["stages"]:
        s["ppo"]["net_arch"] = [16]
    path = tmp_path / "stages.json"
    path.write_text(json.dumps(data))
    return path


def test_a_chain_replays_stage_by_stage_resuming_the_one_before(tmp_path, capsys):
    chain = _chain(tmp_path)
    run = tmp_path / "run"
    argv = ["train-skill", "bi_push", "--replay", str(chain), "--run-dir", str(run)]
    with pytest.raises(SystemExit):
        main([*argv, "--stage", "2"])
    assert "replay it first" in capsys.readouterr().err
    main([*argv, "--stage", "1"])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["skill_config"]["neighbour"]["standing"] == 0.7 and cfg["ppo"]["total_steps"] == 64
    assert cfg["num_envs"] == 4 and "--stage 1" in cfg["command"]
    after_one = stages.last_progress(run)[0]
    assert after_one >= 64 and stages.replayed(run) == [1]
    # A stage replayed already is not trained again (a rerun after a lost state directory).
    main([*argv, "--stage", "1"])
    assert "replayed in" in capsys.readouterr().out and stages.last_progress(run)[0] == after_one
    main([*argv, "--stage", "2"])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["skill_config"]["neighbour"]["waiting"] == 0.25
    rows = (run / "progress.csv").read_text().splitlines()[1:]
    assert int(float(rows[0].split(",")[0])) < after_one  # the first stage's rows continue ...
    assert stages.last_progress(run)[0] >= 128  # ... into the second's
    record = json.loads((run / "stages.json").read_text())
    assert [r["stage"] for r in record["replays"]] == [1, 2] and record["replaying"] is None
    assert record["stages"] == json.loads(chain.read_text())["stages"]
    assert record["replays"][1]["env_steps_at_end"] == stages.last_progress(run)[0]
    # ship-skill ships the chain beside the policy
    ship = ["ship-skill", "bi_push", "--run-dir", str(run), "--out", str(tmp_path / "shipped"), "--episodes", "2"]
    main(ship)
    assert json.loads((tmp_path / "shipped" / "stages.json").read_text())["replays"] == record["replays"]
    # a second ship into a folder that holds a checkpoint is refused, before anything is copied ...
    (tmp_path / "shipped" / "eval.json").write_text("{}")
    with pytest.raises(SystemExit):
        main(ship)
    assert "is not empty: accepted --overwrite" in capsys.readouterr().err
    assert (tmp_path / "shipped" / "eval.json").read_text() == "{}"
    main([*ship, "--overwrite"])  # ... unless asked to replace it
    assert json.loads((tmp_path / "shipped" / "eval.json").read_text())["episodes"] == 2


def test_a_fine_tune_stage_replays_from_the_weights_the_stage_before_it_left(tmp_path):
    """A stage recorded with init_from (a fine-tune of the checkpoint the stage before shipped)
    starts afresh from the replay of that stage, copied aside, and counts its steps from 0."""
    import numpy as np

    from tandem import checkpoint
    from tandem.util import file_sha256

    chain = _chain(tmp_path)
    data = json.loads(chain.read_text())
    data["stages"][1]["init_from"] = {"checkpoint": "checkpoints/x/bi_push", "sha256": "0" * 64}
    data["stages"][1]["ppo"]["total_steps"] = 48
    data["stages"][1]["ppo"]["learning_rate"] = 1e-4  # a fine-tune may change what a resume may not
    chain.write_text(json.dumps(data))
    run = tmp_path / "run"
    argv = ["train-skill", "bi_push", "--replay", str(chain), "--run-dir", str(run)]
    main([*argv, "--stage", "1"])
    after_one = stages.last_progress(run)[0]
    weights_one = file_sha256(run / "policy.safetensors")
    main([*argv, "--stage", "2"])
    snap = run / "stage1"
    assert file_sha256(snap / "policy.safetensors") == weights_one
    assert stages.last_progress(snap)[0] == after_one
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["init_from"] == {"checkpoint": str(snap), "sha256": weights_one}
    assert cfg["ppo"]["learning_rate"] == 1e-4
    # Counted from 0: a resume of stage 1's 64 steps would have nothing left to train at 48.
    assert 48 <= stages.last_progress(run)[0] <= after_one
    before, _ = checkpoint.read(snap / "policy.safetensors")
    after, _ = checkpoint.read(run / "policy.safetensors")
    assert any(not np.array_equal(before[k].numpy(), after[k].numpy()) for k in before)
    assert stages.replayed(run) == [1, 2]


def test_a_fine_tune_replay_cut_short_starts_again_from_the_snapshot(tmp_path, monkeypatch):
    """Cut after the snapshot and before its first checkpoint, a fine-tune stage's replay
    starts again from the snapshot, never from the resume files stage 1 left."""
    from tandem.skills import train as train_module
    from tandem.util import file_sha256

    chain = _chain(tmp_path)
    data = json.loads(chain.read_text())
    data["stages"][1]["init_from"] = {"checkpoint": "checkpoints/x/bi_push", "sha256": "0" * 64}
    chain.write_text(json.dumps(data))
    run = tmp_path / "run"
    argv = ["train-skill", "bi_push", "--replay", str(chain), "--run-dir", str(run)]
    main([*argv, "--stage", "1"])
    real = train_module.train

    def cut(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "train", cut)
    with pytest.raises(SystemExit):  # the CLI reports the interruption and exits
        main([*argv, "--stage", "2"])
    assert (run / "stage1" / "policy.safetensors").is_file()
    assert not (run / "resume" / "model.zip").exists()  # stage 1's: never resumed as stage 2's
    seen = []
    monkeypatch.setattr(train_module, "train", lambda *a, **k: (seen.append(k.get("init_from")), real(*a, **k)))
    main([*argv, "--stage", "2"])
    assert seen == [str(run / "stage1")] and stages.replayed(run) == [1, 2]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["init_from"]["sha256"] == file_sha256(run / "stage1" / "policy.safetensors")


def test_reproduce_times_a_fine_tune_stage_by_its_own_clock(tmp_path, monkeypatch):
    chain = {"skill": "bi_push", "stages": [
        {"stage": 1, "wall_minutes_at_end": 90.0},
        {"stage": 2, "wall_minutes_at_end": 20.0, "init_from": {"checkpoint": "c", "sha256": "0"}},
    ]}  # fmt: skip
    lib = tmp_path / "checkpoints" / "lib" / "bi_push"
    lib.mkdir(parents=True)
    (lib / "stages.json").write_text(json.dumps(chain))
    monkeypatch.setattr(rs, "SHIPPED", tmp_path / "checkpoints")
    recipe = rs.Recipe(name="x", library="lib", schedulers=None, hrl=None, results=None, runs="runs/x")
    train, _ = rs.skill_steps(rp.Step, ("bi_push",), recipe)
    assert [round(t.estimate_s / 60) for t in train] == [90, 20]


def test_a_replay_builds_on_nothing_but_the_stage_before_it_of_its_chain(tmp_path):
    data = stages.load(_chain(tmp_path))
    run = tmp_path / "run"
    (run / "resume").mkdir(parents=True)
    (run / "resume" / "model.zip").write_bytes(b"")
    with pytest.raises(ConfigError, match="holds a training run that is no replay"):
        stages.check_replay(run, data, 1)  # somebody's run, not stage 1 of this chain
    (run / "resume" / "model.zip").unlink()
    assert stages.check_replay(run, data, 1)
    stages.mark_replaying(run, data, 1)
    assert stages.check_replay(run, data, 1)  # cut short: stage 1 again resumes itself ...
    with pytest.raises(ConfigError, match="stage 1 was cut short"):
        stages.check_replay(run, data, 2)  # ... but stage 2 may not build on it
    other = json.loads(json.dumps(data))
    other["stages"][0]["ppo"]["total_steps"] = 99
    with pytest.raises(ConfigError, match="another chain"):
        stages.check_replay(run, other, 1)
    faster = json.loads(json.dumps(data))
    faster["stages"][1]["ppo"]["learning_rate"] = 1e-3
    with pytest.raises(ConfigError, match=r"stage 2 changes \['learning_rate'\] from stage 1"):
        stages.check_resumable(faster, 2)
    stages.check_resumable(data, 2)  # the chain changes only its budget
    (run / "stages.json").write_text("{not json")
    with pytest.raises(ConfigError, match="is not a replay record"):
        stages.check_replay(run, data, 1)


def test_a_bad_stages_file_is_refused_by_name(tmp_path, capsys):
    chain = _chain(tmp_path)
    data = json.loads(chain.read_text())
    del data["stages"][1]["ppo"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"stage 2 lacks \['ppo'\]"):
        stages.load(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        stages.load(tmp_path / "nope.json")
    bad.write_text(json.dumps({"skill": "bi_push", "stages": [5]}))
    with pytest.raises(ConfigError, match="stage 1 lacks .* or is numbered 5"):
        stages.load(bad)
    with pytest.raises(ConfigError, match="has stages 1..2"):
        stages.stage(stages.load(chain), 3)
    with pytest.raises(SystemExit) as e:
        main(["train-skill", "bi_rotate", "--replay", str(chain), "--run-dir", str(tmp_path / "r")])
    assert e.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("error: --replay") and "holds the stages of 'bi_push', not 'bi_rotate'" in err


@pytest.mark.parametrize("name", ["push", "bi_push", "bi_rotate", "bi_pick_place"])
def test_every_shipped_chain_holds_configs_this_code_accepts(name):
    data = stages.load(REPO / f"checkpoints/skills_neighbour/{name}/stages.json")
    ends = [s["env_steps_at_end"] for s in data["stages"]]
    assert ends == sorted(ends) and data["skill"] == name
    for n in range(1, len(data["stages"]) + 1):
        cfg, ppo, envs = stages.configs(data, n, registry.default_config(name))
        stages.check_resumable(data, n)
        assert cfg.neighbour.enabled and ppo.total_steps >= data["stages"][n - 1]["env_steps_at_end"] - 10_000
    # the last stage is what was shipped
    shipped = json.loads((REPO / f"checkpoints/skills_neighbour/{name}/config.json").read_text())
    assert data["stages"][-1]["ppo"] == shipped["ppo"]


class _Runner:
    def __init__(self):
        self.calls, self.cwds = [], []

    def __call__(self, argv, log, cwd=Path(".")):
        self.calls.append(tuple(argv))
        self.cwds.append(Path(cwd))
        if argv[0] in ("train-skill", "ship-skill"):
            flag = "--run-dir" if argv[0] == "train-skill" else "--out"
            out = Path(cwd) / argv[argv.index(flag) + 1]
            out.mkdir(parents=True, exist_ok=True)
            (out / "policy.safetensors").write_bytes(b"")
        return 0


def test_reproduce_slots_replays_one_chain_into_its_own_tree(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = rp.ReproduceArgs(task="slots", skills=("bi_push",), stages=("skills", "ship"))
    runner = _Runner()
    r = rp.reproduce(args, "tandem reproduce --task slots", "abc", runner, False)
    assert r["ok"], r["problems"]
    tree = Path("runs/reproduce/slots")
    shipped = REPO / "checkpoints/skills_neighbour/bi_push/stages.json"
    copy = rs.stages_copy(shipped)
    assert copy.startswith("stages/bi_push-") and copy.endswith(".json")  # named by its content's hash
    n_stages = len(json.loads(shipped.read_text())["stages"])
    assert n_stages >= 2
    assert [c[:6] for c in runner.calls] == [
        *(("train-skill", "bi_push", "--replay", copy, "--stage", str(n)) for n in range(1, n_stages + 1)),
        ("ship-skill", "bi_push", "--run-dir", "runs/skills_neighbour/bi_push", "--out", rs.LIBRARY + "/bi_push"),
    ]
    assert set(runner.cwds) == {tree}  # every command runs in the tree ...
    assert (tree / copy).read_bytes() == shipped.read_bytes()
    assert (tree / "runs/reproduce/state-slots-scratch/skills.done").is_file()  # its markers too
    assert (tree / rs.LIBRARY / "bi_push/policy.safetensors").exists()  # ... and ships into it
    # the library's expert settings (the bin side) come with it: demos made there match the shipped ones
    shipped_manifest = (REPO / rs.LIBRARY / "library.json").read_text()
    assert (tree / rs.LIBRARY / "library.json").read_text() == shipped_manifest
    assert not Path("checkpoints").exists()
    assert not (tree / "results/reproduce.json").exists()  # Table 1's record is not the slot task's
    saved = json.loads((tree / "results/issue15/reproduce.json").read_text())
    assert saved["task"] == "slots" and saved["root"] == str(tree)
    assert all("cpu_s" in s for st in saved["stages"] for s in st["steps"]) and "cpu_s" in saved
    with pytest.raises(ConfigError, match="--stages \\['nope'\\]: accepted a subset of"):
        rp.build_stages(rp.ReproduceArgs(task="slots", stages=("nope",)), "c", "abc")
    with pytest.raises(ConfigError, match="--skills \\['fly'\\]"):
        rp.ReproduceArgs(skills=("fly",))
    with pytest.raises(ConfigError, match="with --reuse: accepted without --reuse"):
        rp.ReproduceArgs(skills=("push",), reuse=True)
    monkeypatch.chdir(REPO)
    with pytest.raises(ConfigError, match="would write over the shipped checkpoints"):
        rp.ReproduceArgs(root=".")
    with pytest.raises(ConfigError, match="with --reuse: accepted without --reuse"):
        rp.ReproduceArgs(skills=("push",), reuse=True)
    monkeypatch.chdir(REPO)
    with pytest.raises(ConfigError, match="would write over the shipped checkpoints"):
        rp.ReproduceArgs(root=".")


def test_a_demo_files_layouts_are_read_from_its_name():
    assert rs._layouts_of("parallel_2obj_sides_1600") == "sides" and rs._layouts_of("parallel_2obj_mixed") == "mixed"
    assert rs._layouts_of("parallel_1obj") is None


def test_reproduce_slots_reads_its_recipe_from_the_shipped_checkpoints():
    stages_ = {s.name: s for s in rp.build_stages(rp.ReproduceArgs(task="slots"), "c", "abc")}
    assert list(stages_) == [
        "skills",
        "ship",
        "demos",
        "schedulers",
        "baselines",
        "ship-baselines",
        "eval",
        "gantt",
        "summary",
    ]
    demos = [s.command for s in stages_["demos"].steps]
    # as many demos as the shipped slot schedulers were trained on
    ours = json.loads((REPO / "checkpoints/scheduler_slots/ours/config.json").read_text())["data"]
    rounds = rs.dagger_rounds(ours)
    for d in rounds[0]:
        layouts = "" if d["n_objects"] == 1 else f" --layouts {rs._layouts_of(Path(d['file']).stem)}"
        assert any(f"--mode parallel --objects {d['n_objects']}{layouts} --n {d['demos']} " in c for c in demos)
    # ... and its DAgger rounds, each driven by a scheduler trained on the rounds before
    daggers = [s.argv for s in stages_["schedulers"].steps if s.argv[0] == "dagger" and s.argv[4] == "ours"]
    assert len(daggers) == sum(len(r) for r in rounds[1:])  # none for a BC-only scheduler
    if len(rounds) > 1:
        assert all(a[2] == "runs/schedulers_slots/ours_round0" for a in daggers[: len(rounds[1])])
    hrl = {s.argv[3]: s.argv for s in stages_["baselines"].steps}
    assert set(hrl) == {"1", "2"}  # one run per shipped object count, as shipped
    assert all(a[:5] == ("train-baseline", "hrl", "--objects", k, "--skills") for k, a in hrl.items())
    assert all("--joint-bimanual" in a and a[a.index("--skills") + 1] == rs.LIBRARY for a in hrl.values())
    evals = [s.argv for s in stages_["eval"].steps]
    assert any(a[2] == "single-arm" for a in evals) and any(a[2] == "hrl" and a[4] == "1" for a in evals)
    rotate = [s for s in stages_["skills"].steps if s.argv[1] == "rotate"]
    assert rotate and "--replay" not in rotate[0].argv  # rotate has no chain: its shipped command
    assert stages_["summary"].steps[0].argv == ("slot-summary", "results/issue15")


def test_a_command_runs_in_the_tree_it_is_given(tmp_path):
    """run_subprocess starts a real ``tandem`` in ``cwd``: relative paths land in the tree."""
    tree = tmp_path / "tree"
    (tree / "issue15").mkdir(parents=True)
    stat = {"mean": 1.0, "std": 0.0}
    evaluation = dict.fromkeys(("sr", "cp", "two_at_once"), stat) | {"ed": {"mean": 5.0, "std": 0.0}}
    (tree / "issue15" / "ours_1obj.json").write_text(json.dumps(evaluation))
    rec = {"seed": 0, "layout": 0, "success": True, "ed": 5.0, "schedule": [[], []]}
    (tree / "issue15" / "ours_1obj_records.jsonl").write_text(json.dumps(rec) + "\n")
    log = tmp_path / "log.txt"
    assert rp.run_subprocess(("slot-summary", "issue15"), log, cwd=tree)[0] == 0
    assert (tree / "issue15" / "summary.md").is_file()
    assert f"(cd {tree} && tandem slot-summary issue15)" in log.read_text()


def test_reproduce_approach_replays_bi_rotate_and_takes_the_rest_from_the_slot_recipe(tmp_path, monkeypatch):
    """Its other skills come from the slot library it was built on (session 19's chains, kept
    as ``candidates/skills_neighbour_s19``), not from the slot library shipped now."""
    monkeypatch.chdir(tmp_path)
    recipe = rs.APPROACH
    shipped = REPO / recipe.library / "bi_rotate" / "stages.json"
    assert recipe.base is rs.SLOTS_S19 and (REPO / recipe.base.library / "push" / "stages.json").is_file()
    chain = json.loads(shipped.read_text())["stages"]
    stages_ = {s.name: s for s in rp.build_stages(rp.ReproduceArgs(task="approach"), "c", "abc")}
    train = [s.argv for s in stages_["skills"].steps]
    own = [a for a in train if a[1] == "bi_rotate"]
    assert [a[5] for a in own] == [str(s["stage"]) for s in chain]  # every stage of its own chain
    assert all(a[a.index("--run-dir") + 1] == "runs/skills_approach/bi_rotate" for a in own)
    assert {a[1] for a in train} == set(registry.learned())  # the others by the slot recipe's commands
    push = next(a for a in train if a[1] == "push")
    assert push[push.index("--run-dir") + 1] == f"{recipe.base.runs}/push"  # the chain it was shipped with
    ships = {s.argv[1]: s.argv[s.argv.index("--out") + 1] for s in stages_["ship"].steps}
    assert ships["bi_rotate"] == recipe.library + "/bi_rotate" and ships["push"] == recipe.base.library + "/push"
    demos = [s.argv for s in stages_["demos"].steps]
    assert demos and all(a[a.index("--skills") + 1] == recipe.library for a in demos)
    evals = [s.argv for s in stages_["eval"].steps]
    assert all(a[a.index("--json") + 1].startswith("results/issue15/approach/") for a in evals)
    assert stages_["summary"].steps[0].argv == ("slot-summary", "results/issue15/approach")
    # The tree: stages copies, the banks where the stages read them, the manifest, links to the slot library.
    tree = tmp_path / "tree"
    rs.copy_stages(tree, recipe)
    assert (tree / rs.stages_copy(shipped)).read_bytes() == shipped.read_bytes()
    banks = {s["skill_config"]["start_bank"] for s in chain if s["skill_config"].get("start_bank")}
    assert banks and all((tree / b).read_bytes() == (REPO / b).read_bytes() for b in banks)
    assert all((tree / "runs/skills_approach/bi_rotate" / Path(b).name).is_file() for b in banks)
    lib = tree / recipe.library
    manifest = (REPO / recipe.library / "library.json").read_text()
    assert json.loads((lib / "library.json").read_text()) == json.loads(manifest)
    assert (lib / "push").is_symlink() and (lib / "push").resolve() == (tree / recipe.base.library / "push").resolve()
    assert not (lib / "bi_rotate").is_symlink()
    rs.copy_stages(tree, recipe)  # a second setup (a resumed run) changes nothing
    # An evaluation needs the linked skills where the slot recipe ships them.
    needs = next(s.needs for s in stages_["eval"].steps)
    assert f"{recipe.base.library}/push/policy.safetensors" in needs
    assert f"{recipe.library}/bi_rotate/policy.safetensors" in needs


def test_a_scheduler_trained_with_dagger_data_replays_its_rounds(tmp_path, monkeypatch):
    # Round 0: demos; round r: the files the r-th scheduler drove (trained on the rounds before).
    def demo(mode, k, n, layouts=None, driver=None, seed=0):
        d = {"file": f"x/{mode}_{k}obj.hdf5", "demos": n, "mode": mode, "n_objects": k, "layouts": layouts}
        return {**d, "seed": seed, **({"dagger": {"method": "ours", "checkpoint": driver}} if driver else {})}

    data = [demo("parallel", 1, 600), demo("parallel", 2, 1600, "sides")]
    data += [demo("parallel", 2, 800, "sides", "r/a", 1), demo("parallel", 1, 300, None, "r/a", 1)]
    data += [demo("parallel", 2, 800, "mixed", "r/b", 2)]
    data[-1]["dagger"]["bin_inset"] = 0.01  # a round driven with the inset records it
    assert [len(r) for r in rs.dagger_rounds(data)] == [2, 2, 1]
    folder = tmp_path / rs.SCHEDULERS / "ours"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"data": data}))
    monkeypatch.setattr(rs, "SHIPPED", tmp_path)
    demos, steps = rs.demo_and_scheduler_steps(rp.Step, ["ours"])
    assert [s.argv[:4] for s in demos] == [("gen-demos", "--mode", "parallel", "--objects")] * 2
    d0 = [s.outputs[0] for s in demos]
    r0, r1 = "runs/schedulers_slots/ours_round0", "runs/schedulers_slots/ours_round1"
    assert [s.argv[0] for s in steps] == [
        "train-scheduler",
        "dagger",
        "dagger",
        "train-scheduler",
        "dagger",
        "train-scheduler",
    ]
    assert steps[0].argv == ("train-scheduler", "--data", *d0, "--out", r0, "--resume")
    first = steps[1].argv
    assert first[:9] == ("dagger", "--checkpoint", r0, "--method", "ours", "--objects", "2", "--layouts", "sides")
    assert first[first.index("--n") + 1] == "800" and first[first.index("--seed") + 1] == "1"
    assert "--layouts" not in steps[2].argv and steps[2].needs == (f"{r0}/model.safetensors",)
    round1 = [steps[1].outputs[0], steps[2].outputs[0]]
    assert steps[3].argv == ("train-scheduler", "--data", *d0, *round1, "--out", r1, "--resume")
    assert steps[4].argv[2] == r1 and steps[4].argv[steps[4].argv.index("--seed") + 1] == "2"
    # Each round replays its driver's bin targets: 0 where the file records none (before session 41).
    assert [a.argv[a.argv.index("--bin-inset") + 1] for a in (steps[1], steps[2], steps[4])] == ["0.0", "0.0", "0.01"]
    final = steps[5].argv
    assert final[final.index("--out") + 1] == f"{rs.SCHEDULERS}/ours"
    assert final[2:-3] == (*d0, *round1, steps[4].outputs[0])
