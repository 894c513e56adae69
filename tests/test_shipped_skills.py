"""Every shipped skill checkpoint loads without unpickling and succeeds on seeded episodes."""

import json
from pathlib import Path

import pytest

from tandem.skills import registry
from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill

ROOT = Path(__file__).resolve().parents[1] / "checkpoints" / "skills"


@pytest.mark.parametrize("name", registry.names())
def test_shipped_skill_succeeds_on_28_of_40_seeded_episodes(name):
    ckpt = ROOT / name
    if not (ckpt / "policy.safetensors").exists():
        pytest.skip(f"skill {name!r} is not shipped yet (no {ckpt}/policy.safetensors)")
    for f in ("config.json", "obs_norm.json", "eval.json", "training_curve.png", "progress.csv"):
        assert (ckpt / f).is_file(), f"{ckpt} lacks {f}"
    assert json.loads((ckpt / "eval.json").read_text())["episodes"] >= 500
    r = evaluate_skill(
        EvalSkillArgs(name=name, checkpoint=str(ckpt), episodes=40, seed=4242, num_envs=40), progress=False
    )
    assert r["episodes"] == 40
    assert r["success_rate"] >= 28 / 40, r  # the 500-episode figures are in eval.json
