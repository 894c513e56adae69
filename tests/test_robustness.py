"""`tandem robustness`: its evaluations resume, its table, and the report's robustness section."""

from __future__ import annotations

import dataclasses
import json

import pytest

from tandem.cli import main
from tandem.config import ConfigError
from tandem.envs.perturb import PerturbConfig
from tandem.eval import run as eval_run
from tandem.results import robustness as rb


def _row(method, objects, condition, sr, episodes=4, seeds=2, first_seed=0, skills="checkpoints/skills"):
    cfg = rb.PERTURBATIONS[condition]
    stat = {"mean": sr, "std": 0.01}
    return {
        "method": method,
        "objects": objects,
        "episodes": episodes,
        "seeds": seeds,
        "first_seed": first_seed,
        "perturbation": cfg.describe(),
        "perturb": cfg.to_dict(),
        "skills": skills,  # as tandem.eval.run.evaluate records it
        "sr": stat,
        "cp": {"mean": 0.9, "std": 0.0},
        "ed": {"mean": 5.0 * objects, "std": 0.1},
        "per_seed": [],
    }


class _FakeEvaluate:
    """Stands in for tandem.eval.run.evaluate: writes the JSON a real run would, records its calls."""

    def __init__(self):
        self.calls = []

    def __call__(self, args, library=None, progress=True, progress_fn=None):
        self.calls.append((args.method, args.objects, args.perturb))
        name = next(n for n, c in rb.PERTURBATIONS.items() if c == args.perturb)
        row = _row(args.method, args.objects, name, 0.5, args.episodes, args.seeds, args.first_seed, args.skills)
        assert args.json is None  # run_robustness writes the JSON, with its commit
        if progress_fn:
            progress_fn(args.episodes * args.seeds)
        return row


def test_robustness_evaluates_each_condition_once_and_resumes(tmp_path, monkeypatch):
    fake = _FakeEvaluate()
    monkeypatch.setattr(eval_run, "evaluate", fake)
    monkeypatch.setattr("tandem.task.library.SkillLibrary.load", staticmethod(lambda path: None))
    args = rb.RobustnessArgs(methods=("expert", "ours"), episodes=4, seeds=2, out=str(tmp_path))
    md = rb.run_robustness(args, command="tandem robustness", commit="abc", progress=False)
    assert len(fake.calls) == 2 * 2 * len(rb.PERTURBATIONS)
    assert {c[2] for c in fake.calls} == set(rb.PERTURBATIONS.values())
    assert (tmp_path / "robustness" / "ours_2obj_shove.json").is_file()
    text = md.read_text()
    assert "Produced by `tandem robustness` at commit `abc`" in text
    assert "| shove (shove 1 m/s at 2 s) |" in text and "| ours | mass (mass x1.5) |" in text
    # robustness.json lists its rows as the report's rebuild does: method, condition, objects.
    rows = json.loads((tmp_path / "robustness.json").read_text())["rows"]
    keys = [(r["method"], r["condition"], r["objects"]) for r in rows]
    assert keys == [(m, c, k) for m in ("expert", "ours") for c in rb.PERTURBATIONS for k in (1, 2)]
    # A rerun evaluates nothing; a lost or differently-set result is evaluated again.
    rb.run_robustness(args, command="tandem robustness", commit="abc", progress=False)
    assert len(fake.calls) == 20
    (tmp_path / "robustness" / "expert_1obj_mass.json").unlink()
    stale = json.loads((tmp_path / "robustness" / "ours_1obj_friction.json").read_text())
    stale["perturb"]["friction_scale"] = 0.5
    (tmp_path / "robustness" / "ours_1obj_friction.json").write_text(json.dumps(stale))
    rb.run_robustness(args, command="tandem robustness", commit="abc", progress=False)
    assert [c[:2] for c in fake.calls[20:]] == [("expert", 1), ("ours", 1)]
    assert fake.calls[-1][2] == PerturbConfig(friction_scale=0.7)
    assert json.loads((tmp_path / "robustness" / "ours_1obj_friction.json").read_text())["commit"] == "abc"
    # Another commit, or a tree with uncommitted changes, evaluates everything again.
    rb.run_robustness(args, command="tandem robustness", commit="def", progress=False)
    assert len(fake.calls) == 42
    rb.run_robustness(args, command="tandem robustness", commit="def+dirty", progress=False)
    assert len(fake.calls) == 62
    # So does another skill library at the same commit (it also sets the learned checkpoints).
    rb.run_robustness(args, command="tandem robustness", commit="def", progress=False)
    rb.run_robustness(args, command="tandem robustness", commit="def", progress=False)
    assert len(fake.calls) == 82
    other = dataclasses.replace(args, skills="checkpoints/skills_neighbour")
    rb.run_robustness(other, command="tandem robustness", commit="def", progress=False)
    assert len(fake.calls) == 102


def test_robustness_table_has_each_method_and_condition_beside_nominal(tmp_path):
    rows = [
        _row(m, k, c, sr)
        for m, sr in (("sequential", 0.7), ("ours", 0.8), ("expert", 0.9))
        for k in (1, 2)
        for c in ("shove", "nominal", "mass")
    ]
    for r in rows:
        r["condition"] = rb.condition_of(r)
    header, body = rb.robustness_grid(rows)
    assert header[:3] == ["method", "condition", "1 obj SR (%)"] and len(header) == 8
    assert [b[0] for b in body] == ["expert"] * 3 + ["ours"] * 3 + ["sequential"] * 3
    assert [b[1].split()[0] for b in body[:3]] == ["nominal", "mass", "shove"]  # PERTURBATIONS order
    assert body[3][2:5] == ["80.0 ± 1.0", "90.0 ± 0.0", "5.0 ± 0.1"]
    header, body = rb.sr_grid(rows)
    assert header == ["condition"] + [f"{m} {k} obj" for k in (1, 2) for m in ("expert", "ours", "sequential")]
    assert body[0] == ["nominal"] + ["90.0 ± 1.0", "80.0 ± 1.0", "70.0 ± 1.0"] * 2


def test_robustness_refuses_unknown_conditions_and_methods():
    with pytest.raises(ConfigError, match="--conditions \\['wind'\\]: accepted a non-empty subset of"):
        rb.RobustnessArgs(conditions=("wind",))
    with pytest.raises(ConfigError, match="--methods \\['bogus'\\]: accepted one or more of"):
        rb.RobustnessArgs(methods=("bogus",))


def test_report_rebuilds_the_robustness_table_and_shows_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    results = tmp_path / "results"
    (results / "eval").mkdir(parents=True)
    (results / "robustness").mkdir()
    nominal = _row("ours", 1, "nominal", 0.8)
    (results / "eval" / "ours_1obj.json").write_text(json.dumps(nominal))
    for c, sr in (("nominal", 0.8), ("mass", 0.6)):
        (results / "robustness" / f"ours_1obj_{c}.json").write_text(json.dumps(_row("ours", 1, c, sr)))
    (results / "robustness.json").write_text(json.dumps({"command": "tandem robustness --x", "git_commit": "f00"}))
    main(["report", "--out", "results", "--command", "tandem reproduce", "--commit", "abc"])
    md = (results / "robustness.md").read_text()
    assert "Produced by `tandem robustness --x` at commit `f00`" in md and "| mass (mass x1.5) | 60.0 ± 1.0 |" in md
    page = (results / "index.html").read_text()
    assert '<table id="robustness">' in page and '<table id="robustness_sr">' in page
    assert "<td>mass (mass x1.5)</td><td>60.0 ± 1.0</td>" in page
    # Table 1 still reads only eval/: the robustness rows are not its rows.
    assert len(json.loads((results / "table1.json").read_text())) == 1


def test_robustness_jobs_hand_every_evaluation_to_the_workers_and_save_each(tmp_path, monkeypatch):
    """--jobs 2: the evaluations not done yet go to ``evaluate_many`` with --jobs, and each
    result it yields, in whatever order, is saved as its own JSON with the commit."""
    seen = {}

    def fake_many(runs, jobs):
        seen["jobs"], seen["keys"] = jobs, list(runs)
        for key in reversed(list(runs)):
            args = runs[key]
            name = next(n for n, c in rb.PERTURBATIONS.items() if c == args.perturb)
            yield key, _row(args.method, args.objects, name, 0.25, args.episodes, args.seeds)

    monkeypatch.setattr(eval_run, "evaluate_many", fake_many)
    args = rb.RobustnessArgs(methods=("expert",), objects=(1,), episodes=4, seeds=2, out=str(tmp_path), jobs=2)
    (tmp_path / "robustness").mkdir()
    done = rb.result_path(tmp_path, "expert", 1, "mass")
    done.write_text(json.dumps(_row("expert", 1, "mass", 0.5) | {"commit": "abc"}))
    rb.run_robustness(args, command="tandem robustness --jobs 2", commit="abc", progress=False)
    assert seen["jobs"] == 2 and ("expert", 1, "mass") not in seen["keys"] and len(seen["keys"]) == 4
    for c in rb.PERTURBATIONS:
        row = json.loads(rb.result_path(tmp_path, "expert", 1, c).read_text())
        assert row["commit"] == "abc" and row["sr"]["mean"] == (0.5 if c == "mass" else 0.25)
    with pytest.raises(ConfigError, match="--jobs 0"):
        rb.RobustnessArgs(jobs=0)
