"""The path from executor episodes to SR, CP and ED, on real episodes with the shipped skills.

A scripted, privileged scheduler (a hand-written rule: turn the box with ``bi_rotate`` until it
is aligned, then ``bi_pick_place`` it into the bin) runs the executor on hand-built easy
layouts. Every policy step's state is recorded, and the expected SR, CP and ED are worked out
from those states with the pure metric functions, apart from the executor's bookkeeping: ED is
the step at which success first held x dt (not the time limit), CP comes from the highest stage
reached (not the start stage).
"""

from pathlib import Path

import numpy as np
import pytest

from tandem.config import SceneConfig
from tandem.envs.layout import Layout
from tandem.skills import registry as _skills
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.library import SkillLibrary
from tandem.task.metrics import (
    ALIGN_TOL,
    completion_progress,
    in_bin,
    observed_stage_and_success,
    placed_in_bin,
)

OMEGA_DIM, skill_id = _skills.omega_dim(), _skills.skill_id

ROOT = Path(__file__).resolve().parents[1] / "checkpoints" / "skills"
WAIT, BI_ROTATE, BI_PICK = skill_id("wait"), skill_id("bi_rotate"), skill_id("bi_pick_place")
SIZE = (0.24, 0.24, 0.14)


@pytest.fixture(scope="module")
def library():
    if not all((ROOT / s / "policy.safetensors").exists() for s in ("bi_rotate", "bi_pick_place")):
        pytest.skip("the shipped skills are not in checkpoints/skills")
    return SkillLibrary.load(ROOT, names=("bi_rotate", "bi_pick_place"))


def layout(x: float, y: float, yaw: float, size=SIZE) -> Layout:
    """One box resting on the table at (x, y) with ``yaw``."""
    size = np.array([size], dtype=float)
    return Layout(
        pos=np.array([[x, y, size[0, 2] / 2]]),
        yaw=np.array([yaw]),
        size=size,
        mass=np.array([1.0]),
        friction=np.array([1.0]),
        region=["shared"],
    )


class RotateThenPick:
    """Privileged rule for one box in the shared region: wait once it is in the bin; turn it to
    yaw 0 with both arms while it is not aligned; else pick it into the middle of the bin."""

    def __init__(self, scene: SceneConfig):
        self.scene = scene
        self.calls = 0

    def reset(self, env_ids, layouts):
        pass

    def decide(self, req):
        self.calls += 1
        n = req.env_ids.size
        obs = req.obs
        skill = np.full((n, 2), WAIT)
        omega = np.zeros((n, 2, OMEGA_DIM))
        aligned = np.abs(obs["box_yaw"][:, 0]) < ALIGN_TOL / 2
        inside = in_bin(obs["box_pos"], obs["box_size"], self.scene)[:, 0]
        both_free = req.free.all(1)
        rotate = both_free & ~inside & ~aligned
        pick = both_free & ~inside & aligned
        skill[rotate] = BI_ROTATE
        skill[pick] = BI_PICK
        cx, cy = self.scene.bin_center
        z = self.scene.bin_wall_thickness + obs["box_size"][:, 0, 2] / 2  # the box on the bin floor
        target = np.stack([np.full(n, cx), np.full(n, cy), z, np.zeros(n)], -1)  # [n, 4]: x, y, z, yaw
        omega[pick] = target[pick, None]
        return Decision(skill=skill, obj=np.zeros((n, 2), dtype=np.int64), omega=omega)


def run_recorded(library, layouts, time_limit):
    """Run the rule on ``layouts`` (one env each); return the results and per-step [T, N] stages
    [T, N, K] and success [T, N] of every recorded state (the reset state first)."""
    ex = Executor(library, n_objects=1, num_envs=len(layouts), seed=3, time_limit=time_limit)
    stages, successes = [], []

    def record(e):
        s, ok = observed_stage_and_success(e.obs, e.scene)
        stages.append(s)
        successes.append(ok)

    scheduler = RotateThenPick(ex.scene)
    ex.begin(layouts, scheduler)
    record(ex)
    while not ex.finished:
        req = ex.request()
        if req is not None:
            ex.apply(req, scheduler.decide(req))
        ex.step()
        record(ex)
    return ex, ex.finish(), np.array(stages), np.array(successes)


def expected_from_states(stages, successes, dt, time_limit):
    """SR, CP and ED per env from the recorded states (index 0: the reset state)."""
    n = successes.shape[1]
    sr, cp, ed = [], [], []
    for e in range(n):
        hit = np.flatnonzero(successes[1:, e])
        first = hit[0] + 1 if hit.size else None  # states after policy step t are at index t
        last = first if first is not None else len(successes) - 1
        sr.append(first is not None)
        cp.append(float(completion_progress(stages[: last + 1, e].max(0))))
        ed.append(first * dt if first is not None else time_limit)
    return sr, cp, ed


def test_pick_from_an_aligned_start_succeeds_with_ed_at_the_first_success(library):
    # Box 0 starts aligned in the shared region (2 of 3 stages at the start); box 1 needs a turn
    # first; both envs run in one batch, so box 0's record is frozen while box 1's goes on.
    lays = [layout(0.25, 0.0, 0.0), layout(0.26, 0.02, 0.35)]
    ex, results, stages, successes = run_recorded(library, lays, time_limit=6.0)
    sr, cp, ed = expected_from_states(stages, successes, ex.env.dt, 6.0)
    assert sr == [True, True], [r.schedule for r in results]
    assert [r.success for r in results] == sr
    assert [r.start_stage for r in results] == [(2,), (1,)]
    # CP from the highest stage reached, not the start stage; 1 exactly for a finished box.
    assert [r.max_stage for r in results] == [(3,), (3,)]
    assert [r.cp for r in results] == cp == [1.0, 1.0]
    # ED: the first step at which success held x dt, well inside the time limit.
    assert [r.ed for r in results] == pytest.approx(ed)
    assert results[0].ed < results[1].ed < 6.0
    assert results[1].schedule[0][0].skill == "bi_rotate"
    # The success state: the box inside, at rest and released (no paddle touching it).
    pick = [s for s in results[0].schedule[0] if s.skill == "bi_pick_place"]
    assert pick and pick[0].outcome == "success" and pick[0].end <= results[0].ed


def test_a_failed_episode_scores_its_highest_stage_and_the_time_limit(library):
    # The box needs a turn and the episode ends before it can be lifted: SR 0, ED the limit, CP
    # the aligned stage reached by bi_rotate (2/3), above its start stage (1/3).
    lays = [layout(0.26, 0.0, 0.4)]
    ex, results, stages, successes = run_recorded(library, lays, time_limit=1.5)
    sr, cp, ed = expected_from_states(stages, successes, ex.env.dt, 1.5)
    r = results[0]
    assert sr == [False] and not r.success
    assert r.ed == ed[0] == 1.5
    assert r.start_stage == (1,) and r.max_stage == (2,)
    assert r.cp == cp[0] == pytest.approx(2 / 3)


def test_a_box_held_in_the_bin_is_not_placed_until_the_paddles_let_go():
    """The contact sensors behind 'released': a scripted squeeze-carry-place into the bin."""
    from tandem.config import EnvConfig
    from tandem.envs.batched import BimanualEnv
    from tandem.envs.scripted import pick_place_targets

    cfg = EnvConfig(num_envs=1, scene=SceneConfig(n_boxes=1))
    env = BimanualEnv(cfg, seed=0)
    env.reset(np.array([0]), [layout(0.25, 0.0, 0.0)])
    obs = env.observe()
    xy, size = obs["box_pos"][:, 0, :2].copy(), obs["box_size"][:, 0]
    states = []
    for i in range(int(7.0 / env.dt)):
        env.set_targets(*pick_place_targets(i * env.dt, xy, size, cfg.scene.bin_center))
        env.step()
        o = env.observe()
        inside = in_bin(o["box_pos"], o["box_size"], cfg.scene)[0, 0]
        placed = placed_in_bin(o["box_pos"], o["box_linvel"], o["box_size"], o["pad_box_contact"], cfg.scene)[0, 0]
        states.append((o["pad_box_contact"][0, :, 0].all(), o["pad_force"][0].min() > 5.0, inside, placed))
    states = np.array(states)
    squeezing = states[:, 1]
    assert (states[squeezing, 0]).all()  # a squeezing pad is a paddle touching the box
    held_inside = states[:, 2] & states[:, 0]
    assert held_inside.any() and not states[held_inside, 3].any()  # inside but held: not placed
    assert states[-1, 3] and not states[-1, 0]  # let go and at rest: placed


def test_two_at_once_counts_only_time_with_a_one_arm_skill_on_each_arm():
    from tandem.task.metrics import two_at_once

    one_arm = {"push", "rotate"}
    lanes = [
        [("push", 0.0, 2.0), ("bi_rotate", 2.0, 3.0), ("wait", 3.0, 4.0), ("rotate", 4.0, 6.0)],
        [("push", 1.0, 2.0), ("bi_rotate", 2.0, 3.0), ("push", 3.0, 5.0), ("wait", 5.0, 8.0)],
    ]
    # both push in [1, 2]; the bimanual skill is one skill; wait is none; rotate beside push in [4, 5]
    assert two_at_once(lanes, 8.0, one_arm) == pytest.approx(2.0 / 8.0)
    # a segment past the end of the episode counts up to ED only
    assert two_at_once([[("push", 0.0, 10.0)], [("rotate", 0.0, 10.0)]], 4.0, one_arm) == pytest.approx(1.0)
    assert two_at_once([[], []], 5.0, one_arm) == 0.0 and two_at_once(lanes, 0.0, one_arm) == 0.0


def test_the_report_shows_two_at_once_where_the_eval_measured_it():
    from tandem.results.report import parallel_html

    rows = [
        {"method": "expert", "objects": 2, "layouts": "sides", "two_at_once": {"mean": 0.25, "std": 0.01}},
        {"method": "hrl", "objects": 2, "layouts": "mixed"},  # an eval from before the measure
    ]
    html = parallel_html(rows)
    assert "<td>expert</td><td>2</td><td>sides</td><td>25.0 ± 1.0</td>" in html and "hrl" not in html
    assert parallel_html(rows[1:]) == ""
