"""The task-level commands end to end on stand-in skill policies: eval JSON, demo generation."""

import json

from stand_ins import zero_library

from tandem.eval.run import EvalArgs, evaluate
from tandem.expert.generate import GenDemosArgs, generate

LIB = zero_library()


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
    assert {"cpu_model", "versions", "pins"} <= set(data["environment"])  # where the floats came from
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


def test_single_arm_demos_keep_rollouts_that_brought_an_object_as_far_as_one_arm_can():
    from tandem.expert.generate import keep
    from tandem.expert.planner import Mode
    from tandem.task.contracts import EpisodeResult

    def result(success, stages, start=None):
        start = start or (0,) * len(stages)
        cp = sum(stages) / (3 * len(stages))
        return EpisodeResult(success, cp, 10.0, [[], []], max_stage=stages, start_stage=start)

    assert keep(result(False, (2, 0)), Mode.SINGLE_ARM)  # one box in the shared region, aligned
    assert not keep(result(False, (1, 1)), Mode.SINGLE_ARM)  # both pushed in, neither aligned
    assert not keep(result(False, (2, 0), start=(2, 0)), Mode.SINGLE_ARM)  # it started there
    assert keep(result(False, (2, 2), start=(2, 0)), Mode.SINGLE_ARM)  # the other one got there
    assert keep(result(True, (3,)), Mode.PARALLEL) and not keep(result(False, (2,)), Mode.PARALLEL)


def test_a_resumed_gen_demos_ends_as_an_uninterrupted_run_and_counts_each_layout_once(tmp_path, monkeypatch):
    """Chunks of --num-envs are seeded by their first layout. Stopped at 1 demo, then resumed
    to 3, the file holds what one run to 3 gives: the same layouts, the same arrays, and
    attempts equal to the layouts tried (the second layout is not counted in the first run,
    which did not take it)."""
    import numpy as np

    from tandem.data.demos import DemoDataset
    from tandem.expert import generate as gen

    monkeypatch.setattr(gen, "keep", lambda r, mode: True)  # the stand-ins never succeed: keep all
    args = dict(objects=1, num_envs=2)
    whole, cut = tmp_path / "whole.hdf5", tmp_path / "cut.hdf5"
    generate(GenDemosArgs(n=3, out=str(whole), **args), library=LIB, progress=False)
    first = generate(GenDemosArgs(n=1, out=str(cut), **args), library=LIB, progress=False)
    assert (first["demos"], first["attempts"]) == (1, 1)
    r = generate(GenDemosArgs(n=3, out=str(cut), **args), library=LIB, progress=False)
    assert (r["demos"], r["attempts"]) == (3, 3)
    a, b = DemoDataset(whole), DemoDataset(cut)
    assert b.attempts == a.attempts == 3
    assert [a.episode(i)["layout_index"] for i in range(3)] == [b.episode(i)["layout_index"] for i in range(3)]
    for k, v in a.decisions().items():
        np.testing.assert_array_equal(v, b.decisions()[k], err_msg=k)


def test_a_resumed_gen_demos_skips_the_layouts_its_file_already_tried(tmp_path, monkeypatch):
    """Kept by a rule of the layout (the stand-ins never succeed), the first run ends on a
    rejected layout; the file stores where it got to (``next_layout``), so the resume neither
    tries that layout again nor counts it twice, and ends as one run to the same count."""
    import numpy as np

    from tandem.data.demos import DemoDataset
    from tandem.expert import generate as gen

    def by_layout(r, mode):  # a fixed function of the episode's first observation
        return int(abs(float(np.asarray(r.decisions[0]["history"])[-1, :8].sum())) * 1e4) % 3 != 0

    monkeypatch.setattr(gen, "keep", by_layout)
    args = dict(objects=1, num_envs=2)
    whole, cut = tmp_path / "whole.hdf5", tmp_path / "cut.hdf5"
    generate(GenDemosArgs(n=5, out=str(whole), **args), library=LIB, progress=False)
    first = generate(GenDemosArgs(n=3, out=str(cut), **args), library=LIB, progress=False)
    generate(GenDemosArgs(n=5, out=str(cut), **args), library=LIB, progress=False)
    a, b = DemoDataset(whole), DemoDataset(cut)
    layouts = [a.episode(i)["layout_index"] for i in range(5)]
    assert layouts == [0, 1, 2, 4, 5]  # layout 3 is rejected, after the first run's last demo
    assert first["attempts"] == 4  # it tried layout 3 and stored that
    assert [b.episode(i)["layout_index"] for i in range(5)] == layouts
    assert b.attempts == a.attempts == 6
