"""Layout distributions and splits: mixed stays as it was, sides puts a box on each side, the
three splits never share a stream, and eval / gen-demos take, check and record ``--layouts``."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from tandem.cli import main
from tandem.config import ConfigError, EnvConfig, SceneConfig
from tandem.data.demos import DatasetError, DemoDataset
from tandem.task.contracts import EpisodeResult
from tandem.task.layouts import LAYOUTS, SPLIT_SEEDS, resolve_layouts, task_layout, task_layouts

ONE, TWO = SceneConfig(n_boxes=1), SceneConfig(n_boxes=2)

TODAY = {
    ("train", 1): "a539c3a749701f9ac9ab5a772c771fa9aace4d8dc391e5fc691204901f8453ac",
    ("train", 2): "a4f57991099e4d70bc836e248b6deaa7007ffe3bdc9fb39c0ba1eead9262996e",
    ("eval", 1): "70a47817effca950cdcf2d8eb52b2bae8406e1aac80b989cf33b4b7eb3841b4a",
    ("eval", 2): "43e34ff462adb887bbc8a9947dd3d36fafceaa2cbe768bfe794b5af3f6949600",
}
"""SHA-256 of layouts 0-99 of seeds 0-2 (see ``_digest``), computed with the code at 2fbcf76,
before the distributions were named: every demo, checkpoint and result so far used these."""


def _digest(layouts) -> str:
    h = hashlib.sha256()
    for lay in layouts:
        for a in (lay.pos, lay.yaw, lay.size, lay.mass, lay.friction):
            h.update(np.asarray(a, dtype="<f8").tobytes())
        h.update(",".join(lay.region).encode())
    return h.hexdigest()


@pytest.mark.parametrize("split, objects", sorted(TODAY))
def test_default_layouts_are_todays_byte_for_byte(split, objects):
    scene = SceneConfig(n_boxes=objects)
    name = LAYOUTS[objects][0]
    assert name == ("default" if objects == 1 else "mixed")
    for layouts in (None, name):
        got = [lay for seed in range(3) for lay in task_layouts(scene, split, seed, 0, 100, layouts)]
        assert _digest(got) == TODAY[(split, objects)], layouts


SIDES = {
    "train": "61e18f68d050c2c8080e93b9b9cfe7eb9688a99daa30b4adb1cbe0dca65db23a",
    "validation": "9dd6c8ab5ffc59a4bebc350d91088d48647a6389e6c4f9faa490c664d82629d2",
    "eval": "a7e11f0e4b8c1819f5ad78307923d7f3655f87324c53a30a7c5b9f6dd4503f1c",
}
"""SHA-256 of the ``sides`` layouts 0-99 of seeds 0-2 (``_digest``): the same with the code of
14b4f47, which introduced them, and of 75186ce; every slot-task demo, checkpoint and result
used these."""


@pytest.mark.parametrize("split", sorted(SIDES))
def test_sides_layouts_are_the_slot_tasks_byte_for_byte(split):
    got = [lay for seed in range(3) for lay in task_layouts(TWO, split, seed, 0, 100, "sides")]
    assert _digest(got) == SIDES[split]
    # a run from layout 50 draws layouts 50-99, not 0-49 again
    assert _digest(task_layouts(TWO, split, 0, 50, 50, "sides")) == _digest(got[50:100])


def test_sides_puts_one_box_in_each_one_arm_region_either_way_round():
    lays = task_layouts(TWO, "validation", 0, 0, 200, "sides")
    left_first = 0
    for lay in lays:
        assert sorted(lay.region) == ["left_only", "right_only"]
        for k, name in enumerate(lay.region):
            assert TWO.region(name).contains(lay.pos[k, :2])
        left_first += lay.region[0] == "left_only"
        np.testing.assert_allclose(lay.pos[:, 2], lay.size[:, 2] / 2)  # the sizes followed their boxes
    assert 70 < left_first < 130  # which box starts on which side is drawn per layout
    # mixed layouts put both boxes on the sides far less often
    mixed = task_layouts(TWO, "validation", 0, 0, 200, "mixed")
    assert sum(sorted(lay.region) == ["left_only", "right_only"] for lay in mixed) < 80


def test_splits_never_share_a_stream_and_repeat_exactly():
    assert len(set(SPLIT_SEEDS.values())) == len(SPLIT_SEEDS) and "validation" in SPLIT_SEEDS
    for layouts in LAYOUTS[2]:
        by_split = {s: task_layout(TWO, s, 0, 7, layouts) for s in SPLIT_SEEDS}
        for a in SPLIT_SEEDS:
            for b in SPLIT_SEEDS:
                assert (a == b) == np.allclose(by_split[a].pos, by_split[b].pos), (layouts, a, b)
        again = task_layout(TWO, "validation", 0, 7, layouts)
        np.testing.assert_array_equal(again.pos, by_split["validation"].pos)


def test_unknown_or_mismatched_layouts_are_refused_with_the_accepted_names():
    assert resolve_layouts(None, 1) == "default" and resolve_layouts(None, 2) == "mixed"
    with pytest.raises(ConfigError, match=r"--layouts 'sides' for 1 object\(s\): accepted default"):
        task_layout(ONE, "eval", 0, 0, "sides")
    with pytest.raises(ConfigError, match=r"--layouts 'bogus' for 2 object\(s\): accepted mixed, sides"):
        resolve_layouts("bogus", 2)


@pytest.mark.parametrize("cmd", ["eval", "gen-demos"])
def test_cli_gives_a_one_line_error_for_bad_layouts(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--objects", "2", "--layouts", "diagonal"])
    msg = capsys.readouterr().err.strip()
    assert e.value.code in (1, 2)
    assert "\n" not in msg and msg.startswith("error: --layouts 'diagonal'") and "accepted mixed, sides" in msg


class _FakeExecutor:
    """Stands in for the executor: records the layouts it is given, every episode fails."""

    seen: list = []

    def __init__(self, library, n_objects, num_envs, seed=0, **kw):
        self.cfg = EnvConfig(scene=dataclasses.replace(EnvConfig().scene, n_boxes=n_objects))
        self.scene = self.cfg.scene

    def run(self, scheduler, layouts, **kw):
        _FakeExecutor.seen.append(layouts)
        k = self.scene.n_boxes
        return [EpisodeResult(False, 0.0, 20.0, [[], []], max_stage=(0,) * k, start_stage=(0,) * k) for _ in layouts]


def test_eval_runs_the_asked_layouts_and_split_and_says_so(tmp_path, monkeypatch):
    from tandem.eval import run

    monkeypatch.setattr(run, "Executor", _FakeExecutor)
    _FakeExecutor.seen = []
    args = run.EvalArgs(
        method="expert", objects=2, layouts="sides", episodes=3, seeds=2, first_seed=5, split="validation"
    )
    args.json = str(tmp_path / "e.json")
    r = run.evaluate(args, library=_Lib(), progress=False)
    assert json.loads((tmp_path / "e.json").read_text()) == r
    assert (r["layouts"], r["split"], r["first_seed"]) == ("sides", "validation", 5)
    assert [p["seed"] for p in r["per_seed"]] == [5, 6]
    want = task_layouts(TWO, "validation", 5, 0, 3, "sides") + task_layouts(TWO, "validation", 6, 0, 3, "sides")
    got = [lay for batch in _FakeExecutor.seen for lay in batch]
    assert _digest(got) == _digest(want)
    # the default: mixed held-out layouts from seed 0, as before
    _FakeExecutor.seen = []
    r = run.evaluate(run.EvalArgs(method="expert", objects=2, episodes=2, seeds=1), library=_Lib(), progress=False)
    assert (r["layouts"], r["split"]) == ("mixed", "eval")
    assert _digest(_FakeExecutor.seen[0]) == _digest(task_layouts(TWO, "eval", 0, 0, 2))


def test_gen_demos_draws_records_and_keeps_to_its_layouts(tmp_path, monkeypatch):
    from tandem.expert import generate as gen

    monkeypatch.setattr(gen, "Executor", _FakeExecutor)
    _FakeExecutor.seen = []
    out = str(tmp_path / "d.hdf5")
    args = gen.GenDemosArgs(objects=2, layouts="sides", n=1, num_envs=2, out=out, max_attempts=2)
    r = gen.generate(args, library=_Lib(), progress=False)
    assert r["layouts"] == "sides" and r["attempts"] == 2
    assert _digest(_FakeExecutor.seen[0]) == _digest(task_layouts(TWO, "train", 0, 0, 2, "sides"))
    assert DemoDataset(out).meta["layouts"] == "sides"
    # appending to the file with another distribution is refused, by name
    with pytest.raises(DatasetError, match="'layouts' = 'sides' in the file, but 'mixed' was requested"):
        gen.generate(dataclasses.replace(args, layouts=None), library=_Lib(), progress=False)


class _Lib:
    skills = {"push": None}
