"""Every shipped skill checkpoint loads without unpickling and succeeds on seeded episodes as
often as its evaluated rate says it should.

The bar follows from ``eval.json`` (500 fresh goals, no warm starts): with evaluated rate p and
n test episodes, the test needs at least the lower end of the 95 % binomial interval, the
smallest k with P(X < k) > 2.5 % for X ~ Binomial(n, p). n is the smallest multiple of 20 (at
least 40) for which a skill ten points worse (p - 0.10) would still pass with at most 10 %
probability, so a regression of ten points fails the test (push, the weakest, needs 160).
"""

import json
from math import comb
from pathlib import Path

import pytest

from tandem.skills import registry
from tandem.skills.evaluate import EvalSkillArgs, evaluate_skill

ROOT = Path(__file__).resolve().parents[1] / "checkpoints" / "skills"
ALPHA = 0.025
"""One-sided: the lower end of a two-sided 95 % interval."""
REGRESSION = 0.10
"""A drop in success rate of this much must fail the test ..."""
MISS = 0.10
"""... with at least 1 - MISS probability."""


def binomial_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k) for X ~ Binomial(n, p)."""
    return sum(comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k + 1))


def bar(n: int, p: float) -> int:
    """The fewest successes of n that a skill of rate p reaches with probability >= 1 - ALPHA."""
    k = 0
    while binomial_cdf(k, n, p) <= ALPHA:
        k += 1
    return k


def episodes_for(p: float) -> int:
    """Test episodes for rate p: a skill at p - REGRESSION passes with probability <= MISS."""
    n = 40
    while 1 - binomial_cdf(bar(n, p) - 1, n, max(p - REGRESSION, 0.0)) > MISS:
        n += 20
    return n


def test_the_bar_rejects_a_ten_point_regression():
    assert bar(40, 0.5) == 14  # P(X <= 13) = 0.019, P(X <= 14) = 0.040 for Binomial(40, 0.5)
    for p in (0.89, 0.94, 0.99):
        n = episodes_for(p)
        assert 1 - binomial_cdf(bar(n, p) - 1, n, p) >= 1 - ALPHA
        assert 1 - binomial_cdf(bar(n, p) - 1, n, p - REGRESSION) <= MISS
    assert episodes_for(0.89) == 160 and episodes_for(0.996) == 40


@pytest.mark.parametrize("name", registry.names())
def test_shipped_skill_succeeds_as_often_as_its_evaluation_says(name):
    ckpt = ROOT / name
    if not (ckpt / "policy.safetensors").exists():
        pytest.skip(f"skill {name!r} is not shipped yet (no {ckpt}/policy.safetensors)")
    for f in ("config.json", "obs_norm.json", "eval.json", "training_curve.png", "progress.csv"):
        assert (ckpt / f).is_file(), f"{ckpt} lacks {f}"
    shipped = json.loads((ckpt / "eval.json").read_text())
    assert shipped["episodes"] >= 500 and shipped["warm_starts"] is False
    p = shipped["success_rate"]
    n = episodes_for(p)
    r = evaluate_skill(
        EvalSkillArgs(name=name, checkpoint=str(ckpt), episodes=n, seed=4242, num_envs=80), progress=False
    )
    assert r["episodes"] == n
    successes = round(r["success_rate"] * n)
    assert successes >= bar(n, p), f"{successes}/{n} below the bar {bar(n, p)}/{n} from eval.json's {p}: {r}"


def test_one_episode_of_a_one_arm_skill_runs_on_one_arm():
    """--episodes 1 with both arms (the default) gives the one episode to the left arm."""
    r = evaluate_skill(
        EvalSkillArgs(name="push", checkpoint=str(ROOT / "push"), episodes=1, num_envs=2), progress=False
    )
    assert r["episodes"] == 1 and set(r["success_rate_by_arm"]) == {"left"}
