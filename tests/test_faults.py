"""A physics fault ends that env's episode as a failure with a fault outcome, everywhere an
episode is scored: the executor, the rl-scratch runner, evaluation (JSON, records, report)
and demo generation (never a demonstration)."""

import json

import numpy as np
import pytest

from tandem.config import SceneConfig
from tandem.envs import batched
from tandem.eval.methods import make_flat
from tandem.eval.run import EvalArgs, evaluate
from tandem.expert.generate import keep
from tandem.expert.planner import Mode
from tandem.results.report import faults_html
from tandem.task.contracts import EpisodeResult
from tandem.task.executor import FAULT
from tandem.task.layouts import task_layouts

FAULT_STEP = 15
"""The policy step at which env 0 of every batch diverges."""


@pytest.fixture
def fault_in_env0(monkeypatch):
    """BimanualEnv.step as it contains a real blow-up: env 0 is reset to a fresh layout and flagged."""
    original = batched.BimanualEnv.step

    def step(self):
        energy, failed = original(self)
        if self.num_envs > 1 and self.step_count[0] == FAULT_STEP:
            self.physics_error_count += 1
            self.reset(np.array([0]))  # what the containment does: a new layout in that env
            failed = failed.copy()
            failed[0] = True
        return energy, failed

    monkeypatch.setattr(batched.BimanualEnv, "step", step)


def test_executor_ends_a_faulted_episode_as_a_failure_in_eval_json_records_and_report(fault_in_env0, tmp_path):
    args = EvalArgs(
        method="expert",
        objects=1,
        episodes=2,
        seeds=1,
        num_envs=2,
        json=str(tmp_path / "ev.json"),
        records=str(tmp_path / "rec.jsonl"),
    )
    result = evaluate(args, progress=False)
    assert result["faults"] == 1 and result["per_seed"][0]["faults"] == 1
    assert json.loads((tmp_path / "ev.json").read_text())["faults"] == 1
    recs = [json.loads(line) for line in (tmp_path / "rec.jsonl").read_text().splitlines()]
    faulted, other = recs
    assert faulted["fault"] and not faulted["success"] and faulted["ed"] == 10.0
    t_fault = FAULT_STEP * 0.05
    ends = [seg for lane in faulted["schedule"] for seg in lane if seg["outcome"] == FAULT]
    assert ends and all(abs(seg["end"] - t_fault) < 1e-9 for seg in ends)
    assert max(seg["end"] for lane in faulted["schedule"] for seg in lane) <= t_fault + 1e-9  # nothing after it
    assert not other["fault"]  # the other env is untouched
    html = faults_html([{**result, "method": "expert"}])
    assert "1 of 2" in html and "faulted episodes" in html


def test_rl_scratch_runner_ends_a_faulted_episode(fault_in_env0):
    scene = SceneConfig(n_boxes=1)
    runner = make_flat("rl-scratch", scene, num_envs=2, seed=0)
    res = runner.run(task_layouts(runner.scene, "eval", 0, 0, 2))
    assert res[0].fault and not res[0].success and res[0].ed == runner.time_limit
    assert not res[1].fault


def test_a_faulted_episode_is_never_a_demonstration():
    ok = EpisodeResult(success=True, cp=1.0, ed=4.0, schedule=[[], []], max_stage=(3,), start_stage=(0,))
    bad = EpisodeResult(**{**ok.__dict__, "fault": True})
    assert keep(ok, Mode.PARALLEL) and keep(ok, Mode.SINGLE_ARM)
    assert not keep(bad, Mode.PARALLEL) and not keep(bad, Mode.SINGLE_ARM)
