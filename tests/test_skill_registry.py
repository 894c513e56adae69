"""The skill registry is the one source of truth: a skill registered there (and nowhere else)
is accepted by the executor, the task observation, the Gantt chart, the scheduler model and
hrl's action space."""

import numpy as np
import pytest
import torch

from tandem.baselines import hrl
from tandem.config import ConfigError, SceneConfig
from tandem.envs.layout import sample_layout
from tandem.scheduler.configuration import SchedulerConfig
from tandem.scheduler.modeling import SchedulerModel, bc_loss, decode
from tandem.skills import registry
from tandem.skills.push import PushConfig, PushSpec
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.library import LoadedSkill, SkillLibrary
from tandem.task.observation import obs_layout, task_obs_dim, task_observation
from tandem.viz.gantt import plot_schedule


class NudgeSpec(PushSpec):
    """A throwaway one-arm skill: push's spec under another name."""

    name = "nudge"


NUDGE = registry.Skill("nudge", ("x", "y"), "shared_xy", "#123456", PushConfig, NudgeSpec)


class _Zero:
    def __init__(self, dim):
        self.dim = dim

    def act(self, feats):
        return np.zeros((feats.shape[0], self.dim))


class _Choose:
    """Right arm: the given skill on object 0 at the first decision, then wait."""

    def __init__(self, skill):
        self.skill, self.calls = skill, 0

    def reset(self, env_ids, layouts):
        pass

    def decide(self, req):
        n = req.env_ids.size
        skill = np.full((n, 2), registry.wait_id())
        if self.calls == 0:
            skill[:, 1] = self.skill
        self.calls += 1
        omega = np.zeros((n, 2, registry.omega_dim()))
        omega[..., :2] = [0.25, -0.05]
        return Decision(skill=skill, obj=np.zeros((n, 2), dtype=np.int64), omega=omega)


def test_a_registered_skill_runs_everywhere_with_no_other_edit(tmp_path):
    before = registry.count()
    names_before = registry.skills()
    dim_before = task_obs_dim()
    with registry.registered(NUDGE):
        k = registry.skill_id("nudge")
        assert k == before and registry.count() == before + 1
        assert registry.skills()[:before] == names_before  # earlier ids unchanged
        assert not registry.bimanual_mask()[k] and registry.omega_used_mask()[k].tolist() == [True, True, False, False]
        # task observation: one more skill one-hot per arm
        assert task_obs_dim() == dim_before + 2
        # executor: runs it on the right arm, records it, shows it in the observation
        lib = SkillLibrary({"nudge": LoadedSkill("nudge", NudgeSpec(PushConfig()), _Zero(4), 0.5)})
        ex = Executor(lib, n_objects=1, num_envs=1, seed=0, time_limit=1.0)
        lay = sample_layout(np.random.default_rng(0), SceneConfig(n_boxes=1), regions=("right_only",))
        (res,) = ex.run(_Choose(k), [lay])
        right = [s.skill for s in res.schedule[1]]
        assert right[0] == "nudge" and res.schedule[1][0].omega == [0.25, -0.05]
        running = np.array([[-1, k]])
        frame = task_observation(ex.env.observe(), running, ex.scene)
        assert frame.shape == (1, task_obs_dim())
        onehot = obs_layout().part(frame, "running").reshape(2, -1)
        assert onehot[1, k] == 1.0 and onehot.sum() == 1.0
        # Gantt chart: drawn in its registry colour
        assert registry.colours()["nudge"] == "#123456"
        png = plot_schedule(res.schedule, tmp_path / "gantt.png", time_limit=1.0)
        assert png.is_file()
        # scheduler model: heads for every registered skill, loss and decoding accept it
        model = SchedulerModel(SchedulerConfig(d_model=16, n_heads=2, d_ff=32, n_layers=1), task_obs_dim())
        out = model(torch.zeros(3, 10, task_obs_dim()))
        assert out["skill"].shape == (3, 2, before + 1)
        labels = torch.full((3, 2), k)
        loss, _ = bc_loss(
            model.cfg,
            out,
            labels,
            torch.zeros(3, 2, dtype=torch.long),
            torch.zeros(3, 2, 4),
            torch.ones(3, 2, dtype=torch.bool),
            torch.ones(3, dtype=torch.long),
        )
        assert torch.isfinite(loss)
        tables = {kk: v.detach().numpy() for kk, v in model.decision_tables(torch.zeros(2, 10, task_obs_dim())).items()}
        skill, _, _ = decode(tables, np.ones((2, 2), bool), 1, registry.bimanual_mask())
        assert skill.max() <= k
        # hrl: one more skill choice per arm, with the goal kind's ranges
        cfg = hrl.HRLConfig()
        assert hrl.action_nvec(cfg)[0] == before + 1
        assert len(hrl.omega_ranges(SceneConfig(), cfg)[k]) == 2
    assert registry.count() == before and task_obs_dim() == dim_before
    with pytest.raises(ConfigError, match="unknown skill 'nudge'"):
        registry.skill_id("nudge")


def test_registry_entries_are_checked():
    with pytest.raises(ConfigError, match="omega_dim = 2"):
        registry.Skill("bad", ("x",), "shared_xy", "#000000", PushConfig, PushSpec)
    with pytest.raises(ConfigError, match="goal 'moon'"):
        registry.Skill("bad", ("x", "y"), "moon", "#000000", PushConfig, PushSpec)
    with pytest.raises(ConfigError, match="registered already"):
        registry.register(registry.entry("push"))


def test_entries_carry_what_the_rest_reads():
    rotate = registry.entry("rotate")
    assert rotate.hidden == ("box_x", "box_y") and rotate.slot_dim == 3  # (yaw, start x, start y)
    assert registry.entry("bi_pick_place").success_tolerance == {"position": 0.05, "yaw": 0.1}
    assert registry.entry("wait").timeout_s == 0.5 and not registry.entry("wait").learned
    assert registry.skills() == ("wait", "push", "rotate", "bi_push", "bi_rotate", "bi_pick_place")
    assert registry.bimanual_mask().tolist() == [False, False, False, True, True, True]
    assert registry.omega_dim() == 4 and registry.slot_dim() == 4


def test_a_spec_without_right_omega_kinds_is_refused():
    """A spec that does not say what its omega entries are would run its left-arm omegas
    unmirrored: the task refuses it by name."""
    from tandem.skills.push import PushConfig
    from tandem.skills.task import SkillTask

    class NoKinds(PushSpec):
        omega_kinds = None

    class Short(PushSpec):
        omega_kinds = ("x",)

    class Unknown(PushSpec):
        omega_kinds = ("x", "roll")

    cfg = PushConfig()
    for spec in (NoKinds, Short, Unknown):
        with pytest.raises(ConfigError, match=f"skill spec {spec.__name__}: omega_kinds"):
            SkillTask(spec(cfg), 1, cfg.env)
