"""The gymnasium and stable-baselines3 adapters over the free-play task."""

import gymnasium as gym
import numpy as np

import tandem  # noqa: F401  (registers the ids)
from tandem.config import EnvConfig
from tandem.envs.sb3 import SB3VecEnv
from tandem.envs.vec_task import FreePlayTask


def test_make_vec_steps_and_autoresets_same_step():
    env = gym.make_vec(
        "tandem/Bimanual-v0",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        config=EnvConfig(num_envs=3, episode_seconds=0.25),
    )
    obs, _ = env.reset(seed=4)
    assert obs.shape == (3, env.single_observation_space.shape[0])
    assert env.action_space.shape == (3, 8)
    for t in range(5):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all()
        assert obs.shape[0] == 3 and rew.shape == (3,)
        if t < 4:
            assert not trunc.any()
    # 0.25 s at 20 Hz = 5 steps: every env truncates on the fifth and starts afresh at once.
    assert trunc.all()
    assert not np.allclose(info["final_obs"], obs)
    env.close()


def test_delta_action_moves_the_pads():
    task = FreePlayTask(EnvConfig(num_envs=2), seed=0)
    task.reset()
    before = task.env.observe()["ee_pos"].copy()
    action = np.zeros((2, 8))
    action[:, 2] = 1.0  # left pad up
    action[:, 6] = -1.0  # right pad down
    for _ in range(10):
        task.step(action)
    after = task.env.observe()["ee_pos"]
    assert (after[:, 0, 2] - before[:, 0, 2] > 0.05).all()
    assert (before[:, 1, 2] - after[:, 1, 2] > 0.05).all()


def test_sb3_vecenv_gives_terminal_observation_and_trains():
    from stable_baselines3 import PPO

    venv = SB3VecEnv(FreePlayTask(EnvConfig(num_envs=2, episode_seconds=0.2)))
    obs = venv.reset()
    assert obs.shape == (2, venv.observation_space.shape[0])
    venv.step_async(np.zeros((2, 8), dtype=np.float32))
    for _ in range(4):
        obs, rew, done, infos = venv.step(np.zeros((2, 8), dtype=np.float32))
    assert done.all()
    assert all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=8,
        batch_size=16,
        n_epochs=1,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        device="cpu",
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(16)
    after = list(model.policy.parameters())
    assert any(not np.allclose(a.numpy(), b.detach().numpy()) for a, b in zip(before, after, strict=True))
