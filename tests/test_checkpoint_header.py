"""Checkpoints that know what they are: headers written, checked on load, stamped by migration."""

import hashlib
import json
import shutil
import struct
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from tandem import checkpoint
from tandem.checkpoint import CheckpointError, Header, config_hash
from tandem.scheduler.policy import LearnedScheduler
from tandem.skills.policy import SkillPolicy
from tandem.stamp_checkpoints import StampCheckpointsArgs, checkpoint_folders, stamp_checkpoints

ROOT = Path(__file__).resolve().parents[1] / "checkpoints"
SHIPPED = checkpoint_folders(ROOT)


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


def _weights(folder: Path) -> Path:
    return folder / ("model.safetensors" if (folder / "model.safetensors").is_file() else "policy.safetensors")


def _data_bytes(path: Path) -> bytes:
    """The tensor data of a safetensors file (after its 8-byte length and JSON header)."""
    raw = path.read_bytes()
    return raw[8 + struct.unpack("<Q", raw[:8])[0] :]


def test_config_hash_is_sha256_of_canonical_json_without_provenance():
    cfg = {"b": [1.5, 2], "a": {"y": True, "x": None}, "command": "tandem ...", "git_commit": "abc", "note": "n"}
    want = hashlib.sha256(b'{"a":{"x":null,"y":true},"b":[1.5,2]}').hexdigest()[:16]
    assert config_hash(cfg) == want
    assert config_hash({**cfg, "note": "other"}) == want
    assert config_hash({**cfg, "b": [1.5, 3]}) != want


def test_every_shipped_checkpoint_is_stamped_and_loads():
    assert len(SHIPPED) == 12, [str(f) for f in SHIPPED]
    # Already stamped: the migration leaves every file as it is.
    assert set(stamp_checkpoints(StampCheckpointsArgs(root=str(ROOT))).values()) == {"already stamped"}
    for folder in SHIPPED:
        with safe_open(str(_weights(folder)), framework="pt") as f:
            meta = f.metadata()
        cfg = json.loads((folder / "config.json").read_text())
        assert meta["tandem.config_hash"] == config_hash(cfg), folder
        if folder.parent.name == "scheduler":
            assert meta["tandem.kind"] == "scheduler" and meta["tandem.name"] == folder.name
            LearnedScheduler.load(folder, name=folder.name)
        else:
            kind = "skill" if folder.parent.name == "skills" else "baseline"
            name = cfg[kind if kind == "skill" else "baseline"]
            assert meta["tandem.kind"] == kind and meta["tandem.name"] == name
            pol = SkillPolicy.load(folder, skill=name)
            assert (pol.obs_dim, pol.action_dim) == (int(meta["tandem.obs_dim"]), int(meta["tandem.action_dim"]))


def test_rotate_weights_in_a_copy_of_push_are_refused_naming_both(tmp_path):
    push = _copy(ROOT / "skills" / "push", tmp_path)
    SkillPolicy.load(push, skill="push")
    for f in ("policy.safetensors", "obs_norm.json"):
        shutil.copy(ROOT / "skills" / "rotate" / f, push / f)
    with pytest.raises(CheckpointError, match=r"name 'rotate' in its header, 'push' expected") as e:
        SkillPolicy.load(push, skill="push")
    assert "config_hash" in str(e.value)
    with pytest.raises(CheckpointError, match=r"name 'rotate' in its header, 'push' expected"):
        SkillPolicy.load(push)  # no caller expectation: the folder's config.json still says push


def test_a_config_that_is_not_the_training_config_is_refused(tmp_path):
    push = _copy(ROOT / "skills" / "push", tmp_path)
    cfg = json.loads((push / "config.json").read_text())
    cfg["note"] = "a note edited after shipping is provenance, not config"
    (push / "config.json").write_text(json.dumps(cfg))
    SkillPolicy.load(push, skill="push")
    cfg["ppo"]["learning_rate"] *= 2
    (push / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"config_hash '[0-9a-f]{16}' in its header, '[0-9a-f]{16}' expected"):
        SkillPolicy.load(push, skill="push")


def test_swapped_normalisation_is_refused(tmp_path):
    push = _copy(ROOT / "skills" / "push", tmp_path)
    norm = json.loads((push / "obs_norm.json").read_text())
    norm["mean"][0] += 1.0
    (push / "obs_norm.json").write_text(json.dumps(norm))
    with pytest.raises(CheckpointError, match="norm_hash"):
        SkillPolicy.load(push, skill="push")


def test_scheduler_weights_from_another_scheduler_are_refused(tmp_path):
    ours = _copy(ROOT / "scheduler" / "ours", tmp_path)
    shutil.copy(ROOT / "scheduler" / "sequential" / "model.safetensors", ours / "model.safetensors")
    with pytest.raises(CheckpointError, match=r"name 'sequential' in its header, 'ours' expected"):
        LearnedScheduler.load(ours, name="ours")
    with pytest.raises(CheckpointError, match="is for scheduler 'sequential'.*not 'ours'"):
        LearnedScheduler.load(ROOT / "scheduler" / "sequential", name="ours")


def test_unstamped_files_are_refused_until_the_migration_stamps_them(tmp_path):
    folders = [_copy(ROOT / "skills" / "push", tmp_path), _copy(ROOT / "scheduler" / "ours", tmp_path)]
    shipped = {f: load_file(str(_weights(f))) for f in folders}
    for f in folders:  # what the files were before headers: same tensors, no metadata
        save_file(shipped[f], str(_weights(f)))
    with pytest.raises(CheckpointError, match="no tandem header.*tandem stamp-checkpoints"):
        SkillPolicy.load(folders[0], skill="push")
    with pytest.raises(CheckpointError, match="no tandem header"):
        LearnedScheduler.load(folders[1])
    args = StampCheckpointsArgs(folders=tuple(str(f) for f in folders))
    assert set(stamp_checkpoints(args).values()) == {"stamped"}
    assert set(stamp_checkpoints(args).values()) == {"already stamped"}
    for f in folders:
        again = load_file(str(_weights(f)))
        assert again.keys() == shipped[f].keys() and all(torch.equal(again[k], v) for k, v in shipped[f].items())
        # The same tensor bytes and header as the shipped file (the header's key order may differ).
        ship = _weights(ROOT / ("skills" if f.name == "push" else "scheduler") / f.name)
        assert _data_bytes(_weights(f)) == _data_bytes(ship)
        assert checkpoint.read(_weights(f))[1] == checkpoint.read(ship)[1]
    SkillPolicy.load(folders[0], skill="push")
    LearnedScheduler.load(folders[1], name="ours")


def test_stamping_does_not_overwrite_a_header_that_disagrees(tmp_path):
    push = _copy(ROOT / "skills" / "push", tmp_path)
    shutil.copy(ROOT / "skills" / "rotate" / "policy.safetensors", push / "policy.safetensors")
    before = (push / "policy.safetensors").read_bytes()
    with pytest.raises(CheckpointError, match="name 'rotate' in its header, 'push' expected"):
        stamp_checkpoints(StampCheckpointsArgs(folders=(str(push),)))
    assert (push / "policy.safetensors").read_bytes() == before


def test_header_round_trips_and_refuses_unknown_kinds(tmp_path):
    h = Header("skill", "push", 46, 4, "0" * 16, "1" * 16)
    path = tmp_path / "w.safetensors"
    checkpoint.write(path, {"w": torch.ones(2, 3)}, h)
    tensors, got = checkpoint.read(path)
    assert got == h and torch.equal(tensors["w"], torch.ones(2, 3))
    with pytest.raises(CheckpointError, match="kind 'policy' is invalid"):
        Header("policy", "push", 46, 4, "0" * 16, "1" * 16)
    path.write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match="corrupt"):
        checkpoint.read(path)
