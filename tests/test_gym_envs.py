"""tandem's gymnasium ids: registered on `import tandem`, both entry points, both checkers, seeded
rollouts; the hierarchical task's batch semantics, episode ends and per-env clocks."""

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tandem  # noqa: F401  (registers the ids)
from tandem.baselines.hrl import HRLConfig
from tandem.baselines.rl_scratch import RLScratchConfig
from tandem.config import ConfigError, EnvConfig
from tandem.gym.bin_skills import BinSkillsTask, load_library
from tandem.registration import ENVS, SKILL_IDS
from tandem.skills import registry
from tandem.task.contracts import Decision
from tandem.task.executor import Executor
from tandem.task.layouts import task_layout
from tandem.task.library import LoadedSkill, SkillLibrary
from tandem.task.observation import task_obs_dim

SKILLS, skill_id, TASK_OBS_DIM = registry.skills(), registry.skill_id, task_obs_dim()

IDS = [e.id for e in ENVS]
SKILL_TASK_IDS = [i for i in IDS if i.startswith("tandem/BinSkills")]
# Both checkers warn that an unbounded Box observation space is unbounded; nothing else may warn.
UNBOUNDED = ("space minimum value is -infinity", "space maximum value is infinity")


def test_the_skill_ids_are_the_skill_registry():
    assert sorted(SKILL_IDS.values()) == registry.names()
    assert len(set(IDS)) == len(IDS) == 1 + len(SKILL_IDS) + 4


def test_every_id_makes_single_and_vector_envs_after_only_import_tandem():
    code = f"""
import json, sys
import gymnasium as gym
import tandem
ids = sorted(i for i in gym.registry if i.startswith("tandem/"))
light = not any(m in sys.modules for m in ("tandem.envs.gym_env", "tandem.gym.entry_points", "mujoco", "torch"))
out = {{"ids": ids, "light": light, "made": {{}}}}
for i in {IDS!r}:
    env = gym.make(i)
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    vec = gym.make_vec(i, num_envs=2)
    vobs, _ = vec.reset(seed=0)
    vec.step(vec.action_space.sample())
    out["made"][i] = [type(env.unwrapped).__name__, type(vec).__name__, list(obs.shape), list(vobs.shape)]
    env.close()
    vec.close()
print(json.dumps(out))
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["ids"] == sorted(IDS)
    assert out["light"], "import tandem imported an env module, mujoco or torch"
    for i, (single, vec, obs, vobs) in out["made"].items():
        assert (single, vec) == ("TandemEnv", "TandemVectorEnv"), i
        assert vobs == [2, *obs], i


def _check_quietly(env_id: str, **kwargs) -> None:
    """gymnasium's and stable-baselines3's env checkers on a ``gym.make`` env; no unexpected warnings."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id, **kwargs)
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
        env.close()
    others = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]
    assert not others, others


@pytest.mark.parametrize("env_id", IDS)
def test_both_env_checkers_pass(env_id):
    _check_quietly(env_id)


def test_the_decision_action_passes_gymnasiums_checker():
    """The executor's own (skill, object, omega) as a Dict action (not an SB3 space)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make("tandem/BinSkills-2obj-v0", action="decision")
        check_env(env.unwrapped)
    assert not [w for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]
    space = env.action_space
    assert set(space.spaces) == {"skill", "object", "omega"} and space["object"].nvec.tolist() == [2, 2]


def _rollout(env_id: str, steps: int, seed: int = 3, num_envs: int = 2) -> list:
    vec = gym.make_vec(env_id, num_envs=num_envs)
    vec.action_space.seed(seed)
    out = [vec.reset(seed=seed)[0]]
    for _ in range(steps):
        obs, rew, term, trunc, info = vec.step(vec.action_space.sample())
        out += [obs, rew, term, trunc, {k: np.asarray(v).copy() for k, v in info.items()}]
    vec.close()
    return out


def _identical(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_identical(a[k], b[k]) for k in a)
    return np.asarray(a).dtype == np.asarray(b).dtype and np.array_equal(a, b)


@pytest.mark.parametrize("env_id", IDS)
def test_a_seeded_rollout_is_bit_identical_twice(env_id):
    steps = 4 if env_id in SKILL_TASK_IDS else 10
    a, b = _rollout(env_id, steps), _rollout(env_id, steps)
    assert all(_identical(x, y) for x, y in zip(a, b, strict=True))
    other = _rollout(env_id, 1, seed=4)
    assert not np.array_equal(a[0], other[0])  # the seed matters


def test_the_two_object_task_takes_a_layout_mix():
    """``layouts="sides"``: every episode starts with one box in each one-arm region."""
    task = BinSkillsTask(HRLConfig(objects=2), ZERO, 4, seed=0, layouts="sides")
    assert all(sorted(lay.region) == ["left_only", "right_only"] for lay in task._layouts(np.arange(4)))
    mixed = BinSkillsTask(HRLConfig(objects=2), ZERO, 4, seed=0)
    assert mixed.layouts == "mixed"
    assert gym.make("tandem/BinSkills-2obj-v0", layouts="sides").unwrapped.task.layouts == "sides"
    with pytest.raises(ConfigError, match="layouts 'sides' for 1 object"):
        gym.make("tandem/BinSkills-1obj-v0", layouts="sides")


def test_bad_options_are_refused_with_the_value():
    with pytest.raises(ConfigError, match="'joint'.*accepted"):
        gym.make("tandem/BinSkills-1obj-v0", action="joint")
    with pytest.raises(ConfigError, match="config.objects = 2"):
        gym.make("tandem/BinFlat-1obj-v0", config=RLScratchConfig(objects=2))
    with pytest.raises(ValueError, match=r"seed \[1, 2\] is invalid"):
        gym.make_vec("tandem/Push-v0", num_envs=2).reset(seed=[1, 2])
    with pytest.raises(ConfigError, match="does not exist"):
        gym.make("tandem/BinSkills-1obj-v0", skills="/nonexistent/skills")


# ------------------------------------------------------------------ the hierarchical task's semantics
class _Zero:
    """A skill policy that holds still: skills then run to their timeouts (4 s) exactly."""

    def __init__(self, dim):
        self.dim = dim

    def act(self, feats):
        return np.zeros((feats.shape[0], self.dim))


ZERO = SkillLibrary(
    {
        name: LoadedSkill(
            name,
            registry.spec_class(name)(registry.default_config(name)),
            _Zero(6 if registry.spec_class(name).bimanual else 4),
            registry.default_config(name).timeout_s,
        )
        for name in SKILLS[1:]
    }
)
PUSH, WAIT, BI_PUSH = skill_id("push"), skill_id("wait"), skill_id("bi_push")


def _act(skills):
    """A decision-mode batch: per env (left, right) skill ids on object 0, pushes to an unreachable goal."""
    skills = np.asarray(skills)
    omega = np.zeros((len(skills), 2, 4))
    omega[..., :2] = [-0.3, 0.35]
    return {"skill": skills, "object": np.zeros_like(skills), "omega": omega}


def _zero_task(num_envs=2, seed=0):
    return BinSkillsTask(HRLConfig(objects=1), ZERO, num_envs, seed=seed, action="decision")


def _free(obs):
    return obs[:, -2:].astype(bool)


def test_the_batch_runs_to_the_next_decision_of_any_env_and_busy_envs_ignore_their_action():
    runs = []
    for ignored in ([BI_PUSH, BI_PUSH], [WAIT, WAIT]):
        task = _zero_task()
        obs = task.reset(seed=1)
        assert _free(obs).all()
        # env 0 pushes with both arms (4 s, to the timeout); env 1 waits (0.5 s).
        obs, rew, term, trunc, ex = task.step(_act([[PUSH, PUSH], [WAIT, WAIT]]))
        assert ex["decided"].tolist() == [True, True] and ex["seconds"].tolist() == [0.5, 0.5]
        assert _free(obs).tolist() == [[False, False], [True, True]]
        rows = [task.step(_act([ignored, [WAIT, WAIT]]))]
        assert rows[0][4]["decided"].tolist() == [False, True]  # env 0 is busy: its action is ignored
        for _ in range(6):
            rows.append(task.step(_act([ignored, [WAIT, WAIT]])))
        # at 4.0 s env 0's pushes time out: both envs decide at the next step
        assert [r[4]["seconds"][0] for r in rows] == [0.5] * 7
        assert _free(rows[-1][0]).all()
        assert not any(r[2].any() or r[3].any() for r in rows)
        runs.append(rows)
    for ra, rb in zip(*runs, strict=True):
        assert all(_identical(x, y) for x, y in zip(ra, rb, strict=True))


def test_an_episode_truncates_at_its_time_limit_with_sr_cp_ed_and_restarts_at_once():
    task = _zero_task(num_envs=1)
    obs = task.reset(seed=2)
    cp0 = float(task.cp[0])
    total, steps = 0.0, 0
    while True:
        obs, rew, term, trunc, ex = task.step(_act([[WAIT, WAIT]]))
        total += float(rew[0])
        steps += 1
        if term[0] or trunc[0]:
            break
    assert steps == 20 and trunc[0] and not term[0]  # 10 s of 0.5 s waits
    assert not ex["success"][0] and ex["ed"][0] == 10.0 and ex["cp"][0] == pytest.approx(cp0)
    assert total == pytest.approx(-HRLConfig().time_cost * 10.0)
    assert ex["final_obs"][0, TASK_OBS_DIM - 1] == pytest.approx(10.0 / 20)  # the time feature
    assert obs[0, TASK_OBS_DIM - 1] == 0.0 and _free(obs).all()  # the next episode has begun


def test_the_expert_through_the_env_matches_the_executor_and_the_next_episode_has_its_own_clock():
    from tandem.expert.planner import Expert

    library = load_library()
    seed = 5
    task = BinSkillsTask(HRLConfig(objects=1), library, 1, seed=seed, action="decision")
    task.reset()
    layout = task.ex.env.layouts[0]
    expert = Expert(task.scene, seed=0)
    expert.reset(np.array([0]), [layout])
    total = 0.0
    for _ in range(100):
        d = expert.decide(task.request)
        obs, rew, term, trunc, ex = task.step({"skill": d.skill, "object": d.obj, "omega": d.omega})
        total += float(rew[0])
        if term[0] or trunc[0]:
            break
    reference = Executor(library, 1, num_envs=1, seed=seed).run(Expert(task.scene, seed=0), [layout])[0]
    assert reference.success and term[0]
    assert (bool(ex["success"][0]), ex["cp"][0], ex["ed"][0]) == (True, reference.cp, reference.ed)
    cfg = HRLConfig()
    start_cp = (np.array(reference.start_stage) / 3).mean()
    expected = cfg.progress * (reference.cp - start_cp) + cfg.success - cfg.time_cost * reference.ed
    assert total == pytest.approx(expected)
    # The next episode began at the batch's time reference.ed; its time limit counts from there.
    seconds = 0.0
    while True:
        obs, rew, term, trunc, ex = task.step(_act([[WAIT, WAIT]]))
        seconds += ex["seconds"][0]
        if term[0] or trunc[0]:
            break
    assert trunc[0] and seconds == pytest.approx(10.0) and ex["ed"][0] == 10.0


def test_executor_restart_gives_the_rows_that_begin_gives():
    """Restarted env rows equal a fresh begin()'s, every per-env array included, and run on alike."""
    cfg = EnvConfig(start_q_noise=0.0)  # resets then depend on the layout only
    scene = cfg.scene.__class__(n_boxes=1)
    lay = [task_layout(scene, "train", 0, i) for i in range(3)]
    a = Executor(ZERO, 1, num_envs=2, env_cfg=cfg)
    a.begin([lay[0], lay[1]])
    for _ in range(3):  # env 1 runs a push for a while
        req = a.request()
        if req is not None:
            n = req.env_ids.size
            a.apply(req, Decision(np.full((n, 2), PUSH), np.zeros((n, 2), int), np.zeros((n, 2, 4))))
        a.step()
    a.restart(np.array([1]), [lay[2]])
    b = Executor(ZERO, 1, num_envs=2, env_cfg=cfg)
    b.begin([lay[0], lay[2]])
    rows = {k: v for k, v in vars(b).items() if isinstance(v, np.ndarray) and v.shape[:1] == (2,)}
    assert {"skill", "max_stage", "rest_pos", "done"} <= rows.keys()
    for k, v in rows.items():
        if k == "start":
            assert a.start[1].tolist() == [a.step_index] * 2
        else:
            np.testing.assert_array_equal(getattr(a, k)[1], v[1], err_msg=k)
    np.testing.assert_array_equal(a.history.buf[1], b.history.buf[1])
    for k in b.obs:
        np.testing.assert_array_equal(a.obs[k][1], b.obs[k][1], err_msg=k)
    assert a.segments[1] == [[], []] and a.request().env_ids.tolist() == [1]  # env 0 still pushes
    for ex in (a, b):
        req = ex.request()
        n = req.env_ids.size
        ex.apply(req, Decision(np.full((n, 2), PUSH), np.zeros((n, 2), int), np.zeros((n, 2, 4))))
        for _ in range(5):
            ex.step()
    np.testing.assert_array_equal(a.obs["q"][1], b.obs["q"][1])
    np.testing.assert_array_equal(a.history.buf[1], b.history.buf[1])
    with pytest.raises(ValueError, match="one layout per restarted env"):
        a.restart(np.array([0, 1]), [lay[0]])
