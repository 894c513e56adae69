"""Skill reward terms, mirroring and the push task / training plumbing."""

import json

import numpy as np
import pytest
from safetensors.torch import load_file

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.batched import HOME, BimanualEnv
from tandem.envs.layout import sample_layout
from tandem.skills.base import RewardScales, angle_diff, mirror_observation, reward_terms


def test_reward_terms_match_hand_computed_values():
    s = RewardScales(contact=0.5, pos=1.0, pos_coarse=0.0, rot=0.3, sigma_rot=0.5, success=2.0, energy=1e-3)
    t = reward_terms(
        s,
        d_c=np.array([0.2]),
        d_p=np.array([0.05]),
        d_r=np.array([0.25]),
        success=np.array([True]),
        power=np.array([40.0]),
    )
    assert t["r_contact"][0] == pytest.approx(0.5 * (1 - np.tanh(1.0)))
    assert t["r_pos"][0] == pytest.approx(1 - np.tanh(1.0))
    assert t["r_pos_coarse"][0] == 0.0
    assert t["r_rot"][0] == pytest.approx(0.3 * (1 - np.tanh(0.5)))
    assert t["r_suc"][0] == 2.0
    assert t["c_energy"][0] == pytest.approx(-0.04)


def test_angle_diff_wraps():
    assert angle_diff(np.pi - 0.1, -np.pi + 0.1) == pytest.approx(0.2)
    assert angle_diff(0.7, -0.7, period=np.pi / 2) == pytest.approx(np.pi / 2 - 1.4)


def _env_with(q_left, q_right, box_xy, box_yaw):
    cfg = EnvConfig(num_envs=1, scene=SceneConfig(n_boxes=1))
    env = BimanualEnv(cfg, seed=0)
    lay = sample_layout(np.random.default_rng(0), cfg.scene, regions=("shared",))
    lay.pos[0, :2] = box_xy
    lay.yaw[0] = box_yaw
    lay.size[0] = (0.24, 0.26, 0.14)
    lay.pos[0, 2] = 0.07
    env.reset(layouts=[lay])
    b, ix = env.backend, env.idx
    b.qpos[0, ix.qpos[0]] = q_left
    b.qpos[0, ix.qpos[1]] = q_right
    b.forward()
    return env


def test_mirrored_state_gives_mirrored_observation_and_is_an_involution():
    rng = np.random.default_rng(3)
    q_l = HOME[0] + rng.uniform(-0.3, 0.3, 7)
    q_r = HOME[1] + rng.uniform(-0.3, 0.3, 7)
    signs = np.array([-1.0, 1, -1, 1, -1, 1, -1])
    a = _env_with(q_l, q_r, (0.25, 0.06), 0.3)
    # The mirror scene: arms swap (mirrored joint angles), box reflected about y = 0.
    b = _env_with(q_r * signs, q_l * signs, (0.25, -0.06), -0.3)
    oa, ob = a.observe(), b.observe()
    ma = mirror_observation(oa)
    for key in ("q", "ee_pos", "ee_yaw", "box_pos", "box_yaw", "box_size"):
        np.testing.assert_allclose(ma[key], ob[key], atol=1e-9, err_msg=key)
    # quaternions are equal up to sign
    dots = np.abs(np.sum(ma["ee_quat"] * ob["ee_quat"], -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    back = mirror_observation(ma)
    for key in oa:
        np.testing.assert_allclose(back[key], oa[key], atol=1e-12, err_msg=key)


def test_push_task_goals_rewards_and_mirrored_arm():
    from tandem.skills import registry
    from tandem.skills.push import PushConfig

    cfg = PushConfig(num_envs=4)
    for arm in (1, 0):
        task = registry.make_task("push", cfg, seed=1, arm=arm)
        obs = task.reset(seed=1)
        assert obs.shape == (4, task.obs_dim) and np.isfinite(obs).all()
        shared = cfg.env.scene.shared
        assert shared.contains(task.omega).all()
        side = task.env.observe()["box_pos"][:, 0, 1]
        # Right-arm boxes start in right_only or shared (y <= shared max); left is the mirror.
        assert ((side <= shared.y[1] + 1e-9) if arm == 1 else (side >= shared.y[0] - 1e-9)).all()
        obs2, rew, term, trunc, extras = task.step(np.zeros((4, 4)))
        assert rew.shape == (4,) and np.isfinite(rew).all()
        assert {"r_contact", "r_pos", "r_suc", "c_energy", "success"} <= set(extras)


def test_tiny_training_run_changes_weights_and_exports(tmp_path):
    from tandem.config import PPOConfig
    from tandem.skills import registry
    from tandem.skills.push import PushConfig
    from tandem.skills.train import train

    task = registry.make_task("push", PushConfig(num_envs=4), seed=0)
    ppo = PPOConfig(total_steps=64, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
    model = train(task, ppo, tmp_path, config_dict={"skill": "push"})
    weights = load_file(str(tmp_path / "policy.safetensors"))
    assert any(k.startswith("mlp_extractor") for k in weights)
    from tandem.checkpoint import config_hash, read

    header = read(tmp_path / "policy.safetensors")[1]  # the export names the weights
    assert (header.kind, header.name, header.obs_dim, header.action_dim) == ("skill", "push", task.obs_dim, 4)
    assert header.config_hash == config_hash({"skill": "push"})
    norm = json.loads((tmp_path / "obs_norm.json").read_text())
    assert len(norm["mean"]) == task.obs_dim
    assert (tmp_path / "progress.csv").read_text().count("\n") >= 2
    first = model.policy.state_dict()["action_net.weight"].clone()
    # Resuming continues from the checkpoint rather than starting over.
    ppo2 = PPOConfig(total_steps=128, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
    model2 = train(registry.make_task("push", PushConfig(num_envs=4), seed=0), ppo2, tmp_path, resume=True)
    assert model2.num_timesteps >= 128
    assert not np.allclose(first.numpy(), model2.policy.state_dict()["action_net.weight"].numpy())
    # Resuming files made for another task, or corrupt ones, is refused naming the file.
    from tandem.checkpoint import CheckpointError
    from tandem.skills import registry

    ppo3 = PPOConfig(total_steps=192, n_steps=8, batch_size=16, n_epochs=1, net_arch=(16,), checkpoint_every=1)
    with pytest.raises(CheckpointError, match=r"vecnormalize.pkl.*made for another"):
        train(registry.make_task("bi_push", num_envs=4, seed=0), ppo3, tmp_path, resume=True)
    zipped = tmp_path / "resume" / "model.zip"
    zipped.write_bytes(zipped.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"model.zip.*corrupt"):
        train(registry.make_task("push", PushConfig(num_envs=4), seed=0), ppo3, tmp_path, resume=True)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("total_steps", -5),
        ("gamma", 2.0),
        ("gae_lambda", 1.5),
        ("clip_range", -1.0),
        ("ent_coef", float("nan")),
        ("learning_rate", float("inf")),
        ("net_arch", (0,)),
        ("net_arch", ()),
        ("checkpoint_every", 0),
    ],
)
def test_ppo_settings_out_of_range_are_refused(field, value):
    from tandem.config import ConfigError, PPOConfig

    with pytest.raises(ConfigError, match=f"ppo.{field}"):
        PPOConfig(**{field: value})


@pytest.mark.parametrize("name", ["push", "bi_pick_place"])
def test_warm_starts_are_a_training_switch_and_off_in_eval_skill(name, monkeypatch):
    """Warm-started episodes begin with pad targets away from the pads; eval-skill has none."""
    from tandem.skills import evaluate, registry

    def warm_envs(task):
        obs = task.env.observe()
        return np.flatnonzero(np.abs(task.env.target_pos - obs["ee_pos"]).max((1, 2)) > 1e-6)

    on = registry.make_task(name, seed=5, num_envs=24)
    off = registry.make_task(name, seed=5, num_envs=24, warm_starts=False)
    assert 0 < warm_envs(on).size < 24  # a share of training episodes start warm ...
    assert warm_envs(off).size == 0  # ... and none without them
    off.reset(seed=6)
    assert warm_envs(off).size == 0

    made = []
    real = registry.make_task

    def spy(*args, **kwargs):
        made.append(real(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(evaluate.registry, "make_task", spy)

    class Still:
        def act(self, obs):
            return np.zeros((obs.shape[0], made[-1].action_dim))

    monkeypatch.setattr(evaluate.SkillPolicy, "load", lambda *a, **k: Still())
    r = evaluate.evaluate_skill(
        evaluate.EvalSkillArgs(
            name=name, episodes=2, num_envs=2, arm="both" if registry.entry(name).bimanual else "right"
        ),
        progress=False,
    )
    assert made and all(not t.warm_starts for t in made) and r["warm_starts"] is False


def test_a_run_killed_after_a_checkpoint_resumes_with_every_update_it_made(tmp_path, monkeypatch):
    """A checkpoint is written after the update of the rollout it closes: killed right after
    one, the resumed run ends with as many PPO updates as an uninterrupted one (written
    before the update, each resume lost one)."""
    from tandem.cli import main
    from tandem.skills import train as train_mod

    argv = ["train-skill", "push", "--num-envs", "4", "--ppo.n-steps", "8", "--ppo.batch-size", "16"]
    argv += ["--ppo.checkpoint-every", "1", "--ppo.n-epochs", "1", "--ppo.total-steps", "128"]
    main([*argv, "--run-dir", str(tmp_path / "whole")])
    real, calls = train_mod.save_checkpoint, []

    def killed_after_the_second(*a, **k):
        real(*a, **k)
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "save_checkpoint", killed_after_the_second)
    with pytest.raises(SystemExit) as stopped:  # Ctrl-C: main's one line, exit status 130
        main([*argv, "--run-dir", str(tmp_path / "cut")])
    assert stopped.value.code == 130
    monkeypatch.setattr(train_mod, "save_checkpoint", real)
    main([*argv, "--run-dir", str(tmp_path / "cut"), "--resume"])
    runs = [
        train_mod.TandemPPO.load(str(tmp_path / r / "resume" / "model.zip"), device="cpu") for r in ("whole", "cut")
    ]
    assert [m.num_timesteps for m in runs] == [128, 128]
    assert runs[1]._n_updates == runs[0]._n_updates
