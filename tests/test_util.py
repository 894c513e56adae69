"""The atomic writer (text, bytes, and writers that take a path) and the random-stream tags."""

import os
import stat

import h5py
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from tandem.config import atomic_write_text
from tandem.util import EXPERT_STREAM, HRL_LAYOUT_STREAM, SKILL_START_STREAM, atomic_write, random_stream


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_write_text_bytes_and_path_writers(tmp_path):
    atomic_write(tmp_path / "a" / "t.json", "é\n")  # parent folders are made
    assert (tmp_path / "a" / "t.json").read_bytes() == "é\n".encode()
    atomic_write_text(tmp_path / "t.txt", "x")
    assert (tmp_path / "t.txt").read_text() == "x"
    atomic_write(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    atomic_write(tmp_path / "w.pt", lambda p: torch.save({"x": 3}, p))
    assert torch.load(tmp_path / "w.pt") == {"x": 3}
    atomic_write(tmp_path / "w.safetensors", lambda p: save_file({"x": torch.ones(2)}, str(p)))
    assert load_file(tmp_path / "w.safetensors")["x"].tolist() == [1.0, 1.0]

    def h5(p):
        with h5py.File(p, "w") as f:
            f.attrs["n"] = 5

    atomic_write(tmp_path / "d.h5", h5)
    with h5py.File(tmp_path / "d.h5") as f:
        assert f.attrs["n"] == 5
    # np.savez appends .npz to a name without it: the temporary name ends in the suffix given
    atomic_write(tmp_path / "bank", lambda p: np.savez(p, a=np.arange(3)), suffix=".npz")
    assert np.load(tmp_path / "bank")["a"].tolist() == [0, 1, 2]
    names = ["a", "b.bin", "bank", "d.h5", "t.txt", "w.pt", "w.safetensors"]
    assert sorted(p.name for p in tmp_path.iterdir()) == names  # no temporary file left behind
    assert all(_mode(p) == 0o644 for p in tmp_path.iterdir() if p.is_file())


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "m.pt"
    atomic_write(path, b"old")

    def broken(p):
        p.write_bytes(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, broken)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temporary file left behind
    with pytest.raises(TypeError, match="must be str, bytes or a writer"):
        atomic_write(path, 3)
    assert path.read_bytes() == b"old"


def test_random_streams_are_the_tagged_seed_sequences():
    assert len({SKILL_START_STREAM, EXPERT_STREAM, HRL_LAYOUT_STREAM}) == 3
    for tag in (SKILL_START_STREAM, EXPERT_STREAM, HRL_LAYOUT_STREAM):
        got = random_stream(np.int64(3), tag, 5).random(4)
        np.testing.assert_array_equal(got, np.random.default_rng([3, tag, 5]).random(4))


def test_a_checkout_is_dirty_for_changed_code_not_for_changed_results(tmp_path):
    """tandem reproduce --reuse rewrites results/ while it runs; its later stages must still
    name a clean commit. A changed tracked file elsewhere makes the commit '+dirty'."""
    import subprocess

    from tandem.util import git_commit

    def git(*a):
        subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "table.md").write_text("a\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    clean = git_commit(tmp_path)
    assert len(clean) == 40 and not clean.endswith("+dirty")
    (tmp_path / "results" / "table.md").write_text("b\n")
    assert git_commit(tmp_path) == clean
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == clean + "+dirty"
