"""Demo datasets: write/read round trip, resume after an interrupted write, refusal of bad files, inspect."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import h5py
import numpy as np
import pytest

from tandem.data import DatasetError, DemoDataset, DemoWriter, inspect, policy_sha256
from tandem.skills import registry
from tandem.task.contracts import EpisodeResult, Segment
from tandem.task.observation import task_obs_dim

OMEGA_DIM, SKILLS, TASK_OBS_DIM = registry.omega_dim(), registry.skills(), task_obs_dim()

W = 3
D = TASK_OBS_DIM


def _meta(**over) -> dict:
    meta = {
        "env_config": {"num_envs": 2, "scene": {"n_boxes": 1}},
        "skill_checkpoints": {"push": "ab" * 32},
        "mode": "parallel",
        "n_objects": 1,
        "seed": 7,
        "code_version": "test",
        "window": W,
        "task_obs_dim": D,
        "omega_dim": OMEGA_DIM,
        "skills": list(SKILLS),
        "low_level_hz": 5.0,
    }
    meta.update(over)
    return meta


def _seg(skill: str, start: float, end: float, obj: int = 0, outcome: str = "success") -> Segment:
    return Segment(
        skill=skill, obj=obj, omega=[0.1, 0.2] if skill != "wait" else [], start=start, end=end, outcome=outcome
    )


def _result(seed: int, n_dec: int = 2, low: int = 4, schedule=None, ed: float = 4.0) -> EpisodeResult:
    rng = np.random.default_rng(seed)
    decisions = [
        {
            "step": 10 * t,
            "history": rng.standard_normal((W, D)).astype(np.float32),
            "free": np.array([True, t % 2 == 0]),
            "skill": np.array([1, 2 * (t % 2)]),
            "obj": np.array([0, 0]),
            "omega": rng.standard_normal((2, OMEGA_DIM)),
        }
        for t in range(n_dec)
    ]
    if schedule is None:
        schedule = [[_seg("push", 0.0, 2.0), _seg("push", 2.0, ed)], [_seg("push", 0.0, 1.0), _seg("wait", 1.0, ed)]]
    return EpisodeResult(
        success=True,
        cp=1.0,
        ed=ed,
        schedule=schedule,
        decisions=decisions,
        low_level=rng.standard_normal((low, D)).astype(np.float32) if low else None,
    )


def _raises_naming(fn, *parts: str) -> str:
    with pytest.raises(DatasetError) as info:
        fn()
    msg = str(info.value)
    for p in parts:
        assert p in msg, msg
    return msg


def test_round_trip(tmp_path):
    path = tmp_path / "demos.hdf5"
    results = [_result(0), _result(1, n_dec=3, low=0)]
    w = DemoWriter(path, _meta())
    assert (w.total, w.attempts, w.next_layout_index) == (0, 0, 0)
    assert w.append(results, [4, 9], attempts=5) == 2
    assert (w.total, w.attempts, w.next_layout_index) == (2, 5, 10)

    ds = DemoDataset(path, expect={"window": W, "task_obs_dim": D, "mode": "parallel"})
    assert ds.total == 2 and ds.attempts == 5 and ds.n_decisions == [2, 3]
    meta = ds.meta
    assert meta["format"] == "tandem-demos" and meta["version"] == 1
    for k, v in _meta().items():
        assert meta[k] == v, k
    for i, (r, layout) in enumerate(zip(results, [4, 9], strict=True)):
        ep = ds.episode(i)
        np.testing.assert_array_equal(ep["history"], np.stack([d["history"] for d in r.decisions]))
        np.testing.assert_array_equal(ep["free"], np.stack([d["free"] for d in r.decisions]))
        np.testing.assert_array_equal(ep["skill"], np.stack([d["skill"] for d in r.decisions]))
        np.testing.assert_array_equal(ep["obj"], np.stack([d["obj"] for d in r.decisions]))
        np.testing.assert_allclose(ep["omega"], np.stack([d["omega"] for d in r.decisions]).astype(np.float32))
        np.testing.assert_array_equal(ep["step"], [d["step"] for d in r.decisions])
        expected_low = r.low_level if r.low_level is not None else np.zeros((0, D), np.float32)
        np.testing.assert_array_equal(ep["low_level"], expected_low)
        assert (ep["success"], ep["cp"], ep["ed"], ep["layout_index"]) == (r.success, r.cp, r.ed, layout)
        assert ep["schedule"] == r.schedule
    with h5py.File(path, "r") as f:
        g = f["data/demo_0"]
        assert g["obs_history"].dtype == np.float32 and g["skill"].dtype == np.int16
        assert g["free"].dtype == np.bool_ and g["decision_step"].dtype == np.int32
        assert json.loads(g.attrs["schedule"]) == [
            [dataclasses.asdict(s) for s in lane] for lane in results[0].schedule
        ]

    dec = ds.decisions()
    assert dec["history"].shape == (5, W, D) and dec["omega"].shape == (5, 2, OMEGA_DIM)
    assert dec["free"].dtype == np.bool_ and dec["skill"].shape == (5, 2)
    np.testing.assert_array_equal(dec["demo"], [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(dec["history"][2], results[1].decisions[0]["history"])
    assert ds.decisions([1])["history"].shape == (3, W, D)
    with pytest.raises(IndexError):
        ds.episode(2)


def test_resume_after_interrupt(tmp_path):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0), _result(1)], [0, 1], attempts=3)
    with h5py.File(path, "r+") as f:  # what a write cut off mid-group leaves behind
        g = f["data"].create_group("demo_2")
        g.create_dataset("obs_history", data=np.zeros((1, W, D), np.float32))
    with pytest.raises(DatasetError, match="demo_2"):
        with h5py.File(path, "r+") as f:
            f["data"].attrs["total"] = 3
        DemoDataset(path)
    for changed in ({"seed": 8}, {"low_level_hz": 1.0}):  # a resume draws the file's own stream
        with pytest.raises(DatasetError, match=f"attribute '{next(iter(changed))}'"):
            DemoWriter(path, _meta(**changed))
    w = DemoWriter(path, _meta())
    assert (w.total, w.attempts, w.next_layout_index) == (2, 3, 2)
    with h5py.File(path, "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
    assert w.append([_result(2)], [w.next_layout_index], attempts=2) == 3
    ds = DemoDataset(path)
    assert ds.total == 3 and ds.attempts == 5 and ds.episode(2)["layout_index"] == 2


def test_reopen_closes_gaps(tmp_path):
    path = tmp_path / "demos.hdf5"
    results = [_result(0), _result(1), _result(2)]
    DemoWriter(path, _meta()).append(results, [0, 1, 2], attempts=3)
    with h5py.File(path, "r+") as f:
        del f["data/demo_0"]
    w = DemoWriter(path, _meta())
    assert w.total == 2
    ds = DemoDataset(path)
    assert [ds.episode(i)["layout_index"] for i in range(2)] == [1, 2]
    np.testing.assert_array_equal(ds.episode(0)["history"][0], results[1].decisions[0]["history"])


def test_rejects_text_file(tmp_path):
    path = tmp_path / "notes.hdf5"
    path.write_text("not hdf5 at all\n")
    _raises_naming(lambda: DemoDataset(path), "notes.hdf5", "not an HDF5 file")
    _raises_naming(lambda: DemoWriter(path, _meta()), "not an HDF5 file")
    _raises_naming(lambda: DemoDataset(tmp_path / "missing.hdf5"), "missing.hdf5", "does not exist")


def test_rejects_wrong_format(tmp_path):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0)], [0], attempts=1)
    with h5py.File(path, "r+") as f:
        f.attrs["format"] = "robomimic"
    _raises_naming(lambda: DemoDataset(path), "format", "robomimic", "tandem-demos")
    _raises_naming(lambda: DemoWriter(path, _meta()), "format", "robomimic")


@pytest.mark.parametrize("name", ["omega", "low_level_obs"])
def test_rejects_missing_dataset(tmp_path, name):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0), _result(1)], [0, 1], attempts=2)
    with h5py.File(path, "r+") as f:
        del f[f"data/demo_1/{name}"]
    _raises_naming(lambda: DemoDataset(path), "demo_1", name)


def test_rejects_bad_shape(tmp_path):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0)], [0], attempts=1)
    with h5py.File(path, "r+") as f:
        del f["data/demo_0/omega"]
        f["data/demo_0"].create_dataset("omega", data=np.zeros((2, 2, OMEGA_DIM + 1), np.float32))
    _raises_naming(lambda: DemoDataset(path), "omega", str(OMEGA_DIM + 1))


@pytest.mark.parametrize(
    ("dataset", "index", "value", "accepted"),
    [
        ("skill", (1, 1), len(SKILLS), f"accepted 0..{len(SKILLS) - 1}"),
        ("obj", (0, 0), 7, "accepted 0..0"),
        ("obj", (1, 0), -1, "accepted 0..0"),
        ("obs_history", (1, 0, 2), np.nan, "finite"),
        ("omega", (0, 1, 0), np.inf, "finite"),
    ],
)
def test_labels_out_of_range_and_non_finite_values_are_refused_by_name(tmp_path, dataset, index, value, accepted):
    """A label beyond the file's vocabulary or object count, or a NaN / inf, is named with its
    demo, dataset and decision when the decisions are read, and by inspect."""
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0), _result(1)], [0, 1], attempts=2)
    assert DemoDataset(path).decisions()["skill"].max() < len(SKILLS)  # the clean file reads
    with h5py.File(path, "r+") as f:
        ds = f[f"data/demo_1/{dataset}"]
        a = ds[()]
        a[index] = value
        ds[...] = a
    where = f"decision {index[0]}"
    _raises_naming(lambda: DemoDataset(path).decisions(), "demo_1", repr(dataset), where, accepted)
    _raises_naming(lambda: inspect(path), "demo_1", repr(dataset))


@pytest.mark.parametrize(("key", "value"), [("mode", "sequential"), ("window", 10)])
def test_writer_rejects_different_meta(tmp_path, key, value):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0)], [0], attempts=1)
    old = str(_meta()[key])
    _raises_naming(lambda: DemoWriter(path, _meta(**{key: value})), key, old, str(value))
    assert DemoDataset(path).total == 1


def test_writer_rejects_bad_input(tmp_path):
    path = tmp_path / "demos.hdf5"
    _raises_naming(lambda: DemoWriter(path, _meta(mode="both")), "mode", "both", "single-arm")
    w = DemoWriter(path, _meta())
    bad = _result(0)
    bad.decisions[1]["history"] = np.zeros((W + 1, D), np.float32)
    _raises_naming(lambda: w.append([_result(1), bad], [0, 1], attempts=2), "history", str((W + 1, D)))
    _raises_naming(lambda: w.append([_result(1)], [0], attempts=0), "attempts")
    assert w.total == 0 and DemoDataset(path).total == 0


def test_expect_mismatch(tmp_path):
    path = tmp_path / "demos.hdf5"
    DemoWriter(path, _meta()).append([_result(0)], [0], attempts=1)
    _raises_naming(lambda: DemoDataset(path, expect={"window": 10}), "window", str(W), "10")
    _raises_naming(lambda: DemoDataset(path, expect={"task_obs_dim": D + 1}), "task_obs_dim", str(D), str(D + 1))


def test_inspect_division_of_labour(tmp_path):
    path = tmp_path / "demos.hdf5"
    # Demo A (ED 4): both push 0-1 (parallel), then left pushes while right waits 1-4 (sequential).
    a = _result(0, ed=4.0)
    # Demo B (ED 2): bi_push 0-1 (bimanual), left push + right wait 1-1.5 (sequential), push + rotate 1.5-2 (parallel).
    b_sched = [
        [_seg("bi_push", 0.0, 1.0), _seg("push", 1.0, 2.0)],
        [_seg("bi_push", 0.0, 1.0), _seg("wait", 1.0, 1.5), _seg("rotate", 1.5, 2.0)],
    ]
    b = _result(1, n_dec=3, schedule=b_sched, ed=2.0)
    DemoWriter(path, _meta()).append([a, b], [0, 1], attempts=4)
    info = inspect(path)
    json.dumps(info)
    assert info["demos"] == 2 and info["attempts"] == 4 and info["success_rate"] == 0.5
    assert info["decisions"] == 5
    frac = info["time_fraction"]
    assert frac["parallel"] == pytest.approx(1.5 / 6)
    assert frac["sequential"] == pytest.approx(3.5 / 6)
    assert frac["bimanual"] == pytest.approx(1.0 / 6)
    assert frac["idle"] == pytest.approx(0.0)
    assert info["push_by_arm"] == {"left": 3, "right": 1}
    assert info["skill_usage"]["left"]["push"] == 3 and info["skill_usage"]["right"]["wait"] == 2
    assert info["skill_usage"]["right"]["bi_push"] == 1 and info["skill_usage"]["right"]["rotate"] == 1
    assert info["mean_ed"] == pytest.approx(3.0)
    assert info["mean_segments"] == pytest.approx(3.0)  # A: 3 pushes; B: bi_push (once), push, rotate


def test_policy_sha256(tmp_path):
    skill = tmp_path / "push"
    skill.mkdir()
    (skill / "policy.safetensors").write_bytes(b"weights" * 1000)
    want = hashlib.sha256(b"weights" * 1000).hexdigest()
    assert policy_sha256(skill / "policy.safetensors") == want == policy_sha256(skill)
    _raises_naming(lambda: policy_sha256(tmp_path / "nope"), "nope")
