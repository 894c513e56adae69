"""Every bad command-line value: one line naming the value and what is accepted, no traceback."""

import json
import subprocess
import sys

import h5py
import pytest

from tandem.cli import main
from tandem.util import REPO


def _mkdir(path):
    path.mkdir(parents=True, exist_ok=True)
    return path


def _error(capsys, argv: list[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    return e.value.code, err


CASES = [
    # argv, text the line must hold (the value, then what is accepted)
    (["eval", "--objects", "3"], ["--objects = 3", "accepted 1 or 2"]),
    (["eval", "--objects", "abc"], ["'abc'", "accepted an integer"]),
    (["eval", "--episodes", "0"], ["--episodes = 0", ">= 1"]),
    (["eval", "--method", "nope"], ["'nope'", "expert", "ours"]),
    (["train-skill", "nope"], ["'nope'", "push"]),
    (["eval-skill", "push", "--arm", "middle"], ["'middle'", "left, right, both"]),
    (["eval-skill", "bi_push", "--arm", "left"], ["--arm = 'left'", "both (bi_push is bimanual"]),
    (["gen-demos", "--mode", "foo"], ["'foo'", "parallel, sequential, single-arm"]),
    (["gen-demos", "--objects", "0"], ["--objects = 0", "1 or 2"]),
    (["bench", "--env.physics.cone", "foo"], ["'foo'", "elliptic, pyramidal"]),
    (["bench", "--env.num-envs", "0"], ["num_envs", "= 0", ">= 1"]),
    (["train-baseline", "nope"], ["NAME = 'nope'", "hrl, rl-scratch"]),
    (["train-baseline", "hrl", "--objects", "3"], ["--objects = 3", "1 or 2"]),
    (["reproduce", "--methods", "nope"], ["'nope'", "expert"]),
    (["demo", "--camera", "side"], ["'side'", "front, top"]),
    (["eval", "--objects", "2", "--layouts", "weird"], ["--layouts 'weird'", "mixed, sides"]),
    (["gen-demos", "--objects", "1", "--layouts", "sides"], ["--layouts 'sides'", "accepted default"]),
    (["dagger", "--checkpoint", "x", "--objects", "2", "--layouts", "weird"], ["--layouts 'weird'", "mixed, sides"]),
    (["train-skill", "rotate", "--start-bank", "x.npz"], ["--start-bank", "'rotate'", "push", "bi_rotate"]),
    (["train-skill", "push", "--neighbour", "--far-slot", "0.5"], ["--far-slot", "'push' is not bimanual"]),
    (["train-skill", "push", "--keep-radius", "0.02"], ["--keep-radius", "skills with one: bi_rotate"]),
    (["bench", "--train", "foo"], ["--train = 'foo'", "push"]),
    (["eval", "--jobs", "0"], ["--jobs = 0", ">= 1"]),
    (["nosuchcmd"], ["'nosuchcmd'", "eval"]),
    (["eval", "--bogus", "1"], ["--bogus", "tandem eval --help"]),
    (["plot-schedule"], ["missing RECORDS"]),
    (["train-skill", "push", "--ppo.gamma", "2"], ["ppo.gamma", "= 2.0", "0 < gamma <= 1"]),
    (["train-scheduler", "--model.dropout", "2"], ["--model.dropout = 2.0", "0 <= dropout < 1"]),
    (["collect-starts", "--episodes", "1", "--objects", "1", "2"], ["--episodes = 1", ">= 2"]),
    (["collect-starts", "--episodes", "3", "--objects", "1", "2", "--layouts", "mixed", "sides"], [">= 4"]),
    (["demo", "--methods", "hrl"], ["--methods = 'hrl'", "ours, sequential, single-arm"]),
    (["demo", "--methods", "ours", "ours"], ["--methods", "each method once"]),
    (["demo", "--layouts", "sides", "--objects", "1"], ["--layouts 'sides' for 1 object(s)", "accepted default"]),
    # an output file that is a folder, refused before any episode runs
    (["eval", "--method", "expert", "--json", "tests"], ["--json 'tests' is a folder", "accepted a file path"]),
    (["eval", "--method", "expert", "--records", "tests"], ["--records 'tests' is a folder"]),
    (["gen-demos", "--out", "tests"], ["--out 'tests' is a folder"]),
    # an output the command could write only after its work, refused before it
    (["eval", "--json", "README.md/m.json"], ["--json 'README.md/m.json'", "is a file, not a folder"]),
    (["eval", "--video", "README.md/v"], ["--video 'README.md/v'", "is a file, not a folder"]),
    (["robustness", "--out", "README.md"], ["--out 'README.md' is a file", "accepted a folder path"]),
    (["demo", "--out", "runs/demo/rollout.txt"], ["--out 'runs/demo/rollout.txt'", "ending in .mp4"]),
    (["eval-skill", "push", "--video", "runs/vid"], ["--video 'runs/vid'", "ending in .mp4"]),
    (["plot-curves", "--csv", "x", "--out", "runs/c.txt"], ["--out 'runs/c.txt'", ".png"]),
    (["scene", "--plot", "runs/scene"], ["--plot 'runs/scene'", ".png"]),
    (["scene", "--xml", "tests"], ["--xml 'tests' is a folder"]),
    # a negative seed, wherever the command takes one
    (["gen-demos", "--seed", "-1"], ["--seed = -1", "0 .. 4294967295"]),
    (["eval-skill", "push", "--seed", "-1"], ["--seed = -1", "0 .. 4294967295"]),
    (["train-skill", "push", "--ppo.seed", "-1"], ["--ppo.seed = -1", "in 0 .."]),
    (["train-scheduler", "--data", "x", "--train.seed", "-1"], ["--train.seed = -1", "in 0 .."]),
    (["train-baseline", "hrl", "--seed", "-1"], ["--seed = -1", "0 .. 4294967295"]),
    (["dagger", "--checkpoint", "x", "--seed", "-1"], ["--seed = -1", "0 .. 4294967295"]),
    (["train-skill", "push", "--ppo.seed", str(2**32)], ["--ppo.seed = 4294967296", "0 .. 4294967295"]),
    # a setting that would do nothing
    (["collect-starts", "--objects", "1", "--layouts", "sides"], ["--layouts", "with --objects 2 only"]),
    (["reproduce", "--task", "slots", "--layouts", "sides", "--dry-run"], ["with --task table1 only"]),
    (["bench", "--train", "push", "--scheduler", "x"], ["--train = 'push'", "without --scheduler"]),
    (["eval", "--resume"], ["--resume: accepted with --json or --records"]),
    (
        ["reproduce", "--reuse", "--root", "runs/no-such-tree"],
        ["--root 'runs/no-such-tree' with --reuse", "no checkpoints/"],
    ),
]


@pytest.mark.parametrize(("argv", "wants"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_values_give_one_line(capsys, argv, wants):
    code, err = _error(capsys, argv)
    assert code == 2  # a bad value (README: exit status 2; 1 is for a missing or corrupt file)
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    for w in wants:
        assert w in err, (w, err)
    assert "Traceback" not in err and "__tyro" not in err and "╭" not in err


def test_missing_and_corrupt_files_give_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"not an hdf5 file")
    cases = [
        (["eval", "--method", "ours", "--skills", str(tmp_path / "nope")], "is not a folder"),
        (["eval", "--method", "ours", "--skills", str(_mkdir(tmp_path / "empty"))], "has no policy.safetensors"),
        (["eval", "--method", "hrl", "--checkpoint", str(tmp_path / "nope")], "is not a directory"),
        (["bench", "--scheduler", str(tmp_path / "nope")], "has no model.safetensors"),
        (["inspect-demos", str(bad)], "not an HDF5 file or is corrupt"),
        (["inspect-demos", str(tmp_path / "none.hdf5")], "does not exist"),
        (["demo", "--skills", str(tmp_path / "nope"), "--out", str(tmp_path / "v.mp4")], "--skills"),
        (["plot-schedule", str(tmp_path / "none.jsonl")], "does not exist"),
        (["demo", "--checkpoints", str(tmp_path / "no"), "--out", str(tmp_path / "v.mp4")], "ours/model.safetensors"),
    ]
    with h5py.File(tmp_path / "empty.hdf5", "w"):
        pass  # an HDF5 file that is not a demo file
    cases.append((["train-scheduler", "--data", str(tmp_path / "empty.hdf5")], "empty.hdf5"))
    bank = ["--start-bank", str(tmp_path / "none.npz"), "--run-dir", str(tmp_path / "run")]
    cases.append((["train-skill", "bi_pick_place", *bank], "does not exist"))
    # a run from scratch over one already there, without --resume or --overwrite
    for run, marker in (("sched", "metrics.csv"), ("skill", "progress.csv"), ("hrl", "progress.csv")):
        (tmp_path / run).mkdir()
        (tmp_path / run / marker).write_text("epoch\n")
    cases.append((["train-scheduler", "--data", str(bad), "--out", str(tmp_path / "sched")], "already holds a run"))
    cases.append((["train-skill", "push", "--run-dir", str(tmp_path / "skill")], "--overwrite"))
    cases.append((["train-baseline", "hrl", "--run-dir", str(tmp_path / "hrl")], "already holds a run"))
    # inputs of the plotting and summary commands that are not what they read
    (tmp_path / "recs.jsonl").write_text('{"a": 1}\n')
    (tmp_path / "broken.jsonl").write_text("{\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "other.csv").write_text("x,y\n1,2\n")
    (tmp_path / "summary").mkdir()
    (tmp_path / "table").mkdir()
    (tmp_path / "table" / "ours_1obj.json").write_text('{"sr": 1}')
    cases += [
        (["plot-schedule", str(tmp_path / "recs.jsonl")], "line 1: not an episode record"),
        (["plot-schedule", str(tmp_path / "broken.jsonl")], "line 1: not JSON"),
        (["plot-schedule", str(bad)], "line 1: not JSON"),
        (["plot-curves", "--csv", str(tmp_path / "empty.csv")], "has no rows"),
        (["plot-curves", "--csv", str(tmp_path / "other.csv")], "no column env_steps"),
        (["slot-summary", str(tmp_path / "summary")], "holds no <method>_<task>.json"),
    ]
    for skill, name in (("rotate", "other"), ("push", "garbled")):  # a run of another skill; corrupt weights
        run = tmp_path / name
        run.mkdir()
        for f in ("policy.safetensors", "obs_norm.json", "progress.csv"):
            (run / f).write_text("x")
        (run / "config.json").write_text(json.dumps({"skill": skill}))
        cases.append((["ship-skill", "push", "--run-dir", str(run), "--out", str(tmp_path / "shipped")], str(run)))
    cases[-2] = (cases[-2][0], "trained skill 'rotate', not 'push'")
    hrl = ["ship-baseline", "hrl", "--run-dir", str(tmp_path / "garbled"), "--out", str(tmp_path / "shipped")]
    cases.append((hrl, str(tmp_path / "garbled")))
    run = tmp_path / "hrl-run"  # an hrl run shipped as rl-scratch, with no evaluation to notice
    run.mkdir()
    for f in ("policy.safetensors", "obs_norm.json", "progress.csv"):
        (run / f).write_text("x")
    (run / "config.json").write_text(json.dumps({"skill": "hrl", "baseline": "hrl", "objects": 1}))
    scratch = [
        "ship-baseline",
        "rl-scratch",
        "--run-dir",
        str(run),
        "--out",
        str(tmp_path / "shipped"),
        "--episodes",
        "0",
    ]
    cases.append((scratch, "trained hrl on 1 object(s), not rl-scratch on 1"))
    for argv, want in cases:
        code, err = _error(capsys, argv)
        assert code == 1 and len(err.splitlines()) == 1 and err.startswith("error: "), (argv, err)
        assert want in err and str(tmp_path) in err, (argv, err)
    assert not (tmp_path / ".shipped.tmp").exists() and not (tmp_path / "shipped").exists()  # nothing left behind


def test_a_dagger_run_that_fails_on_its_checkpoint_leaves_no_demo_file(tmp_path, capsys):
    """The file's metadata names its driver: an empty one left behind would refuse the run with
    the corrected checkpoint."""
    bad = _mkdir(tmp_path / "ckpt")
    for f in (REPO / "checkpoints/scheduler/ours").iterdir():
        if f.is_file():
            (bad / f.name).write_bytes(f.read_bytes())
    (bad / "model.safetensors").write_bytes((REPO / "checkpoints/scheduler/ours/model.safetensors").read_bytes()[:1000])
    out = tmp_path / "dagger.hdf5"
    code, err = _error(capsys, ["dagger", "--checkpoint", str(bad), "--n", "2", "--num-envs", "2", "--out", str(out)])
    assert code == 1 and "is corrupt" in err
    assert not out.exists()


def test_a_checkpoint_of_another_kind_is_named_so_before_any_episode_runs(capsys):
    code, err = _error(capsys, ["eval", "--method", "hrl", "--checkpoint", str(REPO / "checkpoints/scheduler/ours")])
    assert code == 1 and err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert "is not a baseline checkpoint" in err and "ship-baseline hrl" in err


def test_the_installed_command_prints_no_traceback():
    r = subprocess.run(
        [sys.executable, "-m", "tandem.cli", "eval", "--objects", "3"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == "error: --objects = 3 is invalid: accepted 1 or 2 (objects in the bin task)"


def test_summaries_printed_by_gen_demos_and_dagger_can_go_to_a_json_file(tmp_path, capsys):
    from tandem.cli import _print_json

    _print_json({"demos": 2, "success_rate": 0.5}, str(tmp_path / "out" / "gen.json"))
    assert json.loads((tmp_path / "out" / "gen.json").read_text()) == {"demos": 2, "success_rate": 0.5}
    assert json.loads(capsys.readouterr().out) == {"demos": 2, "success_rate": 0.5}


def test_view_without_a_display_says_so(capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, err = _error(capsys, ["view"])
    assert code == 1 and err == (
        "error: tandem view needs a display (DISPLAY is not set): `tandem demo` renders a video headless"
    )


def test_overwrite_clears_the_old_run_so_a_later_resume_cannot_pick_it_up(tmp_path):
    from tandem.cli_errors import check_fresh_run
    from tandem.config import ConfigError

    run = tmp_path / "run"
    (run / "resume").mkdir(parents=True)
    for f in ("progress.csv", "resume/model.zip", "policy.safetensors", "keep.txt"):
        (run / f).write_text("old")
    with pytest.raises(ConfigError, match="already holds a run"):
        check_fresh_run(run, ("progress.csv", "resume/model.zip"), False, False, ("resume", "policy.safetensors"))
    check_fresh_run(run, ("progress.csv", "resume/model.zip"), True, False, ("resume", "policy.safetensors"))
    assert (run / "resume" / "model.zip").exists()  # --resume keeps it
    check_fresh_run(run, ("progress.csv", "resume/model.zip"), False, True, ("resume", "policy.safetensors"))
    assert sorted(p.name for p in run.iterdir()) == ["keep.txt"]


def _resumable_push_run(tmp_path, num_envs: int):
    """A push run folder that --resume would pick up (a checkpoint never read, and the
    config.json of a run with the default PPO settings and ``num_envs`` envs)."""
    from tandem.config import PPOConfig, to_dict

    run = tmp_path / "push"
    (run / "resume").mkdir(parents=True)
    (run / "resume" / "model.zip").write_bytes(b"not read")
    (run / "progress.csv").write_text("env_steps\n0\n")
    saved = {"seed": 0, "skill": "push", "num_envs": num_envs, "ppo": json.loads(json.dumps(to_dict(PPOConfig())))}
    (run / "config.json").write_text(json.dumps(saved))
    return run


def test_a_skill_resume_with_another_seed_is_refused_before_it_trains(tmp_path, capsys):
    """A stage may change a skill's settings, not the seed its run was drawn with."""
    run = _resumable_push_run(tmp_path, 128)
    code, err = _error(capsys, ["train-skill", "push", "--run-dir", str(run), "--resume", "--ppo.seed", "5"])
    assert code == 1 and "--ppo.seed 5 (the run: 0)" in err and "keeps these from its checkpoint" in err


def test_a_skill_resume_that_changes_what_its_checkpoint_keeps_is_refused(tmp_path, capsys):
    """PPO settings outside stages.RESUME_FIELDS and the number of envs come from the resumed
    checkpoint, so a command that changes them would be recorded but not run: refused."""
    run = _resumable_push_run(tmp_path, 4)
    argv = ["train-skill", "push", "--run-dir", str(run), "--resume", "--num-envs", "4"]
    code, err = _error(capsys, [*argv, "--ppo.learning-rate", "0.001"])
    assert code == 1 and "--ppo.learning-rate 0.001 (the run: 0.0003)" in err and "total-steps" in err
    code, err = _error(capsys, [*argv[:-1], "8"])
    assert code == 1 and "--num-envs 8 (the run: 4)" in err


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"])
def test_a_skill_resume_with_a_corrupt_config_is_refused_by_name(tmp_path, capsys, text):
    run = _resumable_push_run(tmp_path, 128)
    (run / "config.json").write_text(text)
    code, err = _error(capsys, ["train-skill", "push", "--run-dir", str(run), "--resume"])
    assert code == 1 and "config.json' is corrupt" in err and "--overwrite" in err


def test_shipping_into_the_run_folder_itself_is_refused(tmp_path, capsys):
    """It would replace the run, resume files and all, by the shipped copy."""
    run = _resumable_push_run(tmp_path, 128)
    (run / "policy.safetensors").write_bytes(b"x")
    (run / "obs_norm.json").write_text("{}")
    for out in (run, tmp_path, run / "resume"):
        code, err = _error(capsys, ["ship-skill", "push", "--run-dir", str(run), "--out", str(out), "--overwrite"])
        assert code == 1 and "holds the run" in err, err
    assert (run / "resume" / "model.zip").exists()


def test_an_interrupted_command_says_how_to_go_on_in_one_line(capsys, monkeypatch):
    from tandem.expert import generate

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(generate, "generate", interrupted)
    code, err = _error(capsys, ["gen-demos", "--out", "runs/never.hdf5"])
    assert code == 130 and len(err.splitlines()) == 1
    assert err.startswith("error: tandem gen-demos interrupted") and "the same command goes on" in err
    assert "--resume" not in err  # gen-demos takes none: its file is its state


def test_an_input_file_that_is_a_folder_is_named_so(capsys):
    for argv in (["plot-schedule", "tests"], ["inspect-demos", "tests"]):
        code, err = _error(capsys, argv)
        assert code == 1 and "'tests' is a folder" in err, err


def test_every_evaluating_command_takes_json():
    """The project's rule: every command that evaluates can write its metrics with --json PATH."""
    import dataclasses

    from tandem.baselines.ship import ShipBaselineArgs
    from tandem.bench import BenchArgs
    from tandem.demo import DemoArgs
    from tandem.eval.run import EvalArgs
    from tandem.results.robustness import RobustnessArgs
    from tandem.skills.evaluate import EvalSkillArgs
    from tandem.skills.ship import ShipSkillArgs

    for cls in (EvalArgs, EvalSkillArgs, ShipSkillArgs, ShipBaselineArgs, RobustnessArgs, DemoArgs, BenchArgs):
        assert "json" in {f.name for f in dataclasses.fields(cls)}, cls.__name__


def _broken_copy(shipped, to, file, text):
    """A copy of a shipped checkpoint folder's files in ``to``, with ``file`` holding ``text``."""
    bad = _mkdir(to)
    for f in shipped.iterdir():
        if f.is_file():
            (bad / f.name).write_bytes(f.read_bytes())
    (bad / file).write_text(text)
    return bad


@pytest.mark.parametrize(
    ("file", "text", "says"),
    [
        ("config.json", "[1, 2]", "config.json holds a JSON list, not an object"),
        ("config.json", "{}", "config.json lacks 'model'"),
        ("config.json", "{oops", "config.json is not valid JSON"),
        ("normalization.json", '{"mean": [0]}', "normalization.json lacks 'std'"),
    ],
)
def test_a_scheduler_checkpoint_names_the_file_and_what_is_wrong_with_it(tmp_path, file, text, says):
    from tandem.checkpoint import CheckpointError
    from tandem.scheduler.policy import LearnedScheduler

    with pytest.raises(CheckpointError, match=says):
        LearnedScheduler.load(_broken_copy(REPO / "checkpoints/scheduler/ours", tmp_path / "ckpt", file, text))


@pytest.mark.parametrize(
    ("file", "text", "says"),
    [("config.json", "[]", "config.json holds a JSON list"), ("obs_norm.json", '{"mean": []}', "lacks 'var'")],
)
def test_a_skill_checkpoint_names_the_file_and_what_is_wrong_with_it(tmp_path, file, text, says):
    from tandem.checkpoint import CheckpointError
    from tandem.skills.policy import SkillPolicy

    with pytest.raises(CheckpointError, match=says):
        SkillPolicy.load(_broken_copy(REPO / "checkpoints/skills/push", tmp_path / "push", file, text))


def test_robustness_and_ship_skill_write_their_metrics_to_json(tmp_path, capsys):
    out = tmp_path / "results"
    argv = ["robustness", "--methods", "expert", "--objects", "1", "--conditions", "mass", "--episodes", "2"]
    main([*argv, "--seeds", "1", "--num-envs", "2", "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert json.loads((tmp_path / "r.json").read_text()) == json.loads((out / "robustness.json").read_text())
    run = tmp_path / "push"
    train = ["train-skill", "push", "--num-envs", "4", "--ppo.n-steps", "8", "--ppo.batch-size", "16"]
    main([*train, "--ppo.n-epochs", "1", "--ppo.total-steps", "32", "--run-dir", str(run)])
    ship = ["ship-skill", "push", "--run-dir", str(run), "--out", str(tmp_path / "shipped"), "--episodes", "2"]
    main([*ship, "--json", str(tmp_path / "s.json")])
    shipped = json.loads((tmp_path / "shipped" / "eval.json").read_text())
    assert json.loads((tmp_path / "s.json").read_text()) == shipped and shipped["episodes"] == 2
