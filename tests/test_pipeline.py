"""The task-level commands end to end on stand-in skill policies: eval JSON, demo generation."""

import json

import numpy as np

from tandem.eval.run import EvalArgs, evaluate
from tandem.expert.generate import GenDemosArgs, generate
from tandem.task.library import SkillLibrary


class _Zero:
    def __init__(self, dim):
        self.dim = dim

    def act(self, feats):
        return np.zeros((feats.shape[0], self.dim))


LIB = SkillLibrary.with_policies(
    {"push": _Zero(4), "rotate": _Zero(4), "bi_push": _Zero(6), "bi_rotate": _Zero(6), "bi_pick_place": _Zero(6)}
)


def test_eval_writes_the_documented_json(tmp_path):
    out = tmp_path / "m.json"
    rec = tmp_path / "r.jsonl"
    r = evaluate(
        EvalArgs(method="expert", objects=2, episodes=3, seeds=2, num_envs=3, json=str(out), records=str(rec)),
        library=LIB,
        progress=False,
    )
    data = json.loads(out.read_text())
    assert data == r
    assert {"method", "objects", "episodes", "seeds", "sr", "cp", "ed"} <= set(data)
    assert data["method"] == "expert" and data["objects"] == 2 and data["seeds"] == 2
    for k in ("sr", "cp", "ed"):
        assert set(data[k]) == {"mean", "std"}
    assert 0 <= data["sr"]["mean"] <= 1 and 0 <= data["cp"]["mean"] <= 1
    assert data["ed"]["mean"] == 20.0  # zero-action skills never finish: every episode times out
    lines = rec.read_text().splitlines()
    assert len(lines) == 6 and len(json.loads(lines[0])["schedule"]) == 2


def test_gen_demos_gives_up_cleanly_when_nothing_succeeds(tmp_path):
    out = tmp_path / "d.hdf5"
    r = generate(GenDemosArgs(objects=1, n=2, num_envs=2, out=str(out), max_attempts=4), library=LIB, progress=False)
    assert r["demos"] == 0 and r["attempts"] == 4
    # Rerunning appends to the same file (resumable), keeping its attempt count.
    r2 = generate(GenDemosArgs(objects=1, n=2, num_envs=2, out=str(out), max_attempts=2), library=LIB, progress=False)
    assert r2["attempts"] == 6
