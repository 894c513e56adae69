"""Every shipped skill checkpoint loads without unpickling and succeeds on seeded episodes."""

import json
from pathlib import Path

import pytest

from tandem.skills import registry
from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill

ROOT = Path(__file__).resolve().parents[1] / "checkpoints" / "skills"


@pytest.mark.parametrize("name", registry.names())
def test_shipped_skill_succeeds_on_16_of_20_seeded_episodes(name):
    ckpt = ROOT / name
    if not (ckpt / "policy.safetensors").exists():
        pytest.skip(f"skill {name!r} is not shipped yet (no {ckpt}/policy.safetensors)")
    for f in ("config.json", "obs_norm.json", "eval.json", "training_curve.png", "progress.csv"):
        assert (ckpt / f).is_file(), f"{ckpt} lacks {f}"
    assert json.loads((ckpt / "eval.json").read_text())["episodes"] >= 500
    r = evaluate_skill(
        EvalSkillArgs(name=name, checkpoint=str(ckpt), episodes=20, seed=4242, num_envs=20), progress=False
    )
    assert r["episodes"] == 20
    assert r["success_rate"] >= 16 / 20, r
