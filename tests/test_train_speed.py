"""Training throughput: `tandem bench --train`, the PPO subclass's threads and adaptive rate."""

import json

import numpy as np
import pytest
import torch

from tandem.config import ConfigError, PPOConfig

TINY = {"n_steps": 8, "batch_size": 16, "n_epochs": 1, "net_arch": (16,), "checkpoint_every": 1}


def test_bench_train_reports_rates_ratio_and_parts(tmp_path):
    from tandem.bench import BenchArgs, run_bench
    from tandem.bench_train import PARTS_ENV, PARTS_TRAIN
    from tandem.config import EnvConfig

    out = tmp_path / "bench.json"
    args = BenchArgs(env=EnvConfig(num_envs=4), train="push", rollouts=2, ppo=PPOConfig(**TINY), json=str(out))
    r = run_bench(args, progress=False)
    assert json.loads(out.read_text())["ratio"] == pytest.approx(r["ratio"])
    assert r["env_steps_per_s"] > 0 and r["train_steps_per_s"] > 0
    assert r["ratio"] == pytest.approx(r["train_steps_per_s"] / r["env_steps_per_s"])
    assert r["steps_per_rollout"] == 32 and len(r["per_rollout_env_only_s"]) == 2
    assert r["cpu_cores"] >= 1 and r["cpu_model"]
    for table in ("ms_per_1k_steps", "cpu_ms_per_1k_steps"):
        env, train = r[table]["env_only"], r[table]["train"]
        assert set(env) == {*PARTS_ENV, "other"} and set(train) == {*PARTS_TRAIN, "other"}
        # The parts add up to the whole, and each timed part took time.
        assert sum(env.values()) == pytest.approx(r[f"{table}_total"]["env_only"])
        assert sum(train.values()) == pytest.approx(r[f"{table}_total"]["train"])
    wall = r["ms_per_1k_steps"]
    assert all(wall["env_only"][p] > 0 for p in PARTS_ENV)
    assert all(wall["train"][p] > 0 for p in PARTS_TRAIN)
    # Updates happen only in PPO's phase, simulation in both, at like cost per step.
    assert wall["train"]["gradient_updates"] > 0.0
    sim_e, sim_t = wall["env_only"]["simulation"], wall["train"]["simulation"]
    assert 0.2 < sim_e / sim_t < 5.0


def test_bench_train_refuses_bad_input():
    from tandem.bench_train import bench_train

    with pytest.raises(ConfigError, match="rollouts"):
        bench_train("push", PPOConfig(**TINY), rollouts=0, num_envs=2)
    with pytest.raises(ConfigError, match="takes no start bank"):
        bench_train("rotate", PPOConfig(**TINY), rollouts=1, num_envs=2, start_bank="x.npz")
    with pytest.raises(ConfigError, match="unknown skill"):
        bench_train("jump", PPOConfig(**TINY), rollouts=1, num_envs=2)


def test_adaptive_lr_follows_kl_within_bounds():
    from tandem.skills.ppo import LR_BOUNDS, AdaptiveLR

    lr = AdaptiveLR(1e-3, target_kl=0.01)
    lr.update(0.03)  # above 2 x target: down
    assert lr(1.0) == pytest.approx(1e-3 / 1.5)
    lr.update(0.01)  # within [target / 2, 2 x target]: kept
    assert lr(0.5) == pytest.approx(1e-3 / 1.5)
    lr.update(0.001)  # below half: up
    assert lr(0.0) == pytest.approx(1e-3)
    for _ in range(50):
        lr.update(0.0)
    assert lr.lr == LR_BOUNDS[1]
    for _ in range(50):
        lr.update(1.0)
    assert lr.lr == LR_BOUNDS[0]


def test_ppo_config_refuses_unknown_schedule_and_threads():
    with pytest.raises(ConfigError, match="lr_schedule"):
        PPOConfig(lr_schedule="cosine")
    with pytest.raises(ConfigError, match="update_threads"):
        PPOConfig(update_threads=-1)


def test_adaptive_rate_moves_and_resumes_and_threads_are_restored(tmp_path, monkeypatch):
    import tempfile

    from tandem.skills import registry
    from tandem.skills.ppo import AdaptiveLR, TandemPPO
    from tandem.skills.train import build, train

    scratch = tmp_path / "tempdir"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    torch.set_num_threads(1)
    ppo = PPOConfig(total_steps=64, lr_schedule="adaptive", learning_rate=1e-4, update_threads=2, **TINY)
    model = train(registry.make_task("push", num_envs=4, seed=0), ppo, tmp_path, config_dict={"skill": "push"})
    assert isinstance(model, TandemPPO) and isinstance(model.learning_rate, AdaptiveLR)
    moved = model.learning_rate.lr
    assert moved != pytest.approx(1e-4)  # two updates of a fresh policy: the KL is far from 0.01
    assert torch.get_num_threads() == 1  # rollouts keep one thread after the 2-thread updates
    saved = TandemPPO.load(str(tmp_path / "resume" / "model.zip"), device="cpu")
    assert saved.learning_rate.lr == pytest.approx(moved)
    # --resume continues from the adapted rate, not from the config's start.
    ppo2 = PPOConfig(total_steps=96, lr_schedule="adaptive", learning_rate=1e-4, **TINY)
    resumed, _ = build(registry.make_task("push", num_envs=4, seed=0), ppo2, tmp_path, resume=True)
    assert resumed.learning_rate.lr == pytest.approx(moved)
    assert resumed.lr_schedule(1.0) == pytest.approx(moved)
    model2 = train(registry.make_task("push", num_envs=4, seed=0), ppo2, tmp_path, resume=True)
    assert model2.num_timesteps >= 96
    assert not list(scratch.glob("SB3-*"))  # no SB3-<date> logger folder per learn() call


def test_progress_log_has_the_learning_rate_and_an_old_log_keeps_its_columns(tmp_path):
    import csv

    from tandem.skills import registry
    from tandem.skills.train import train

    ppo = PPOConfig(total_steps=64, lr_schedule="adaptive", learning_rate=1e-4, **TINY)
    train(registry.make_task("push", num_envs=4, seed=0), ppo, tmp_path, config_dict={"skill": "push"})
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert float(rows[0]["learning_rate"]) == pytest.approx(1e-4)  # before the first update
    assert float(rows[-1]["learning_rate"]) != pytest.approx(1e-4)
    # A log written before the column existed: resumed rows keep its header, aligned.
    old = tmp_path / "progress.csv"
    lines = old.read_text().splitlines()
    old.write_text("\n".join(",".join(ln.split(",")[:-1]) for ln in lines) + "\n")
    ppo2 = PPOConfig(total_steps=96, lr_schedule="adaptive", learning_rate=1e-4, **TINY)
    train(registry.make_task("push", num_envs=4, seed=0), ppo2, tmp_path, resume=True)
    rows = list(csv.DictReader(old.open()))
    assert "learning_rate" not in rows[0] and None not in rows[-1]
    assert int(rows[-1]["env_steps"]) >= 96


def test_bench_train_from_the_command_line_runs_the_training_kernels(tmp_path, capsys, monkeypatch):
    from tandem import cli
    from tandem.cli import main, native_torch

    released = []
    monkeypatch.setattr(cli.numerics, "release_torch", lambda: released.append(True))  # keep this process's pins

    # bench --train times training as train-skill runs it: with torch's native kernels
    assert native_torch(["bench", "--train", "push"]) and native_torch(["bench", "--train=push"])
    assert native_torch(["train-skill", "push"]) and not native_torch(["bench"])
    assert not native_torch(["eval", "--method", "expert"])
    out = tmp_path / "b.json"
    main(
        ["bench", "--train", "push", "--rollouts", "1", "--env.num-envs", "4", "--ppo.n-steps", "8"]
        + ["--ppo.batch-size", "16", "--ppo.n-epochs", "1", "--ppo.net-arch", "16", "--json", str(out)]
    )
    assert released == [True]
    line = capsys.readouterr().out.strip().splitlines()[-1]
    r = json.loads(out.read_text())
    assert line.startswith("env-only steps/s") and f"ratio {r['ratio']:.2f}" in line
    assert r["git_commit"] and r["versions"]["torch"] == torch.__version__


def test_posture_curriculum_ramps_the_start_noise_the_resets_use():
    import numpy as np

    from tandem.envs.batched import HOME
    from tandem.skills import registry
    from tandem.skills.train import posture_curriculum

    task = registry.make_task("push", num_envs=8, seed=0)
    assert posture_curriculum(task, PPOConfig()) is None  # off by default
    ramp = posture_curriculum(task, PPOConfig(posture_ramp_steps=1000, posture_ramp_from=0.0))
    final = task.env.cfg.start_q_noise
    for t, want in ((0, 0.0), (500, final / 2), (1000, final), (5000, final)):
        ramp(t)
        assert task.env.start_q_noise == pytest.approx(want)
    ramp(0)
    task.reset(seed=1)
    assert np.abs(task.env.observe()["q"] - HOME[None]).max() < 1e-6  # home exactly, noise 0
    ramp(1000)
    task.reset(seed=1)
    dev = np.abs(task.env.observe()["q"] - HOME[None]).max()
    assert 0.05 < dev <= final + 1e-9
    with pytest.raises(ConfigError, match="posture_ramp_steps"):
        PPOConfig(posture_ramp_steps=-1)


def test_training_runs_the_posture_curriculum(tmp_path):
    from tandem.skills import registry
    from tandem.skills.train import train

    task = registry.make_task("push", num_envs=4, seed=0)
    final = task.env.cfg.start_q_noise
    ppo = PPOConfig(**{**TINY, "total_steps": 64, "posture_ramp_steps": 64, "posture_ramp_from": 0.0})
    train(task, ppo, tmp_path, config_dict={"skill": "push"})
    # two rollouts of 4 x 8 steps: the second began at step 32, half way up the ramp
    assert task.env.start_q_noise == pytest.approx(final / 2)


def test_plot_curves_compares_runs_and_refuses_missing_logs(tmp_path, capsys):
    from tandem.cli import main
    from tandem.viz.curves import _success_curve

    log = tmp_path / "run" / "progress.csv"
    log.parent.mkdir()
    log.write_text(
        "env_steps,wall_minutes,success_rate,episodes,mean_time_to_success_s,mean_reward\n"
        "100,0.1,0.0,0,nan,0.1\n200,0.2,0.5,4,1.0,0.2\n300,0.3,1.0,2,1.0,0.3\n"
    )
    steps, sr = _success_curve(log, window=2)
    assert steps.tolist() == [100, 200, 300]
    assert np.isnan(sr[0]) and sr[1] == 0.5 and sr[2] == pytest.approx(4 / 6)  # weighted by episodes
    out = tmp_path / "c.png"
    main(["plot-curves", "--csv", str(log.parent), str(log), "--labels", "a", "b", "--out", str(out)])
    assert out.stat().st_size > 0
    for argv, says in (
        (["--csv", str(log), "--labels", "a", "b"], "--labels"),
        (["--csv", str(tmp_path / "nothing.csv")], "an existing progress.csv"),
    ):
        with pytest.raises(SystemExit):
            main(["plot-curves", *argv])
        assert says in capsys.readouterr().err


def test_progress_logs_the_envs_own_step_reward_beside_ppos_normalised_one(tmp_path):
    import csv

    from tandem.skills import registry
    from tandem.skills.train import train

    task = registry.make_task("push", num_envs=4, seed=0)
    seen, real = [], task.step

    def spy(actions):
        out = real(actions)
        seen.append(np.asarray(out[1], np.float64).copy())
        return out

    task.step = spy
    train(task, PPOConfig(**{**TINY, "total_steps": 64}), tmp_path, config_dict={"skill": "push"})
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert len(rows) == 2  # two rollouts of 8 steps x 4 envs
    for k, row in enumerate(rows):
        raw = np.mean(seen[8 * k : 8 * (k + 1)])
        assert float(row["mean_raw_reward"]) == pytest.approx(raw)
        assert float(row["mean_reward"]) != pytest.approx(raw)  # VecNormalize's scale, not the env's


def test_the_reward_curve_is_the_envs_own_reward_where_the_log_has_it(tmp_path, monkeypatch):
    from tandem.viz import curves

    labels = []
    real = curves._save
    monkeypatch.setattr(
        curves, "_save", lambda fig, out, title: labels.append(fig.axes[2].get_ylabel()) or real(fig, out, title)
    )
    head = "env_steps,wall_minutes,success_rate,episodes,mean_time_to_success_s,mean_reward"
    old = tmp_path / "old.csv"
    old.write_text(head + "\n100,0.1,0.0,1,nan,0.1\n200,0.2,0.5,4,1.0,0.2\n")
    new = tmp_path / "new.csv"
    new.write_text(head + ",mean_raw_reward\n100,0.1,0.0,1,nan,0.1,3.0\n200,0.2,0.5,4,1.0,0.2,4.0\n")
    curves.plot_training_curve(old, tmp_path / "old.png")
    curves.plot_training_curve(new, tmp_path / "new.png")
    assert labels == ["mean step reward (normalised)", "mean step reward"]


def test_a_resume_drops_log_rows_past_its_checkpoint_and_a_row_cut_off_mid_line(tmp_path):
    from tandem.skills.ppo import truncate_log

    log = tmp_path / "progress.csv"
    log.write_text("env_steps,success_rate\n100,0.1\n200,0.2\n300,0.3\n40")  # cut off mid-row
    truncate_log(log, 200)
    assert log.read_text() == "env_steps,success_rate\n100,0.1\n200,0.2\n"
    log.write_text("env_steps,success_rate\n100,0.1\n200,0.")  # a short row that would parse
    truncate_log(log, 10_000)
    assert log.read_text() == "env_steps,success_rate\n100,0.1\n200,0.\n"  # whole fields: kept, line ended
    log.write_text("env_steps,success_rate\n100,0.1\n2")
    truncate_log(log, 10_000)
    assert log.read_text() == "env_steps,success_rate\n100,0.1\n"


def test_resume_files_pickled_before_the_ppo_module_still_find_the_adaptive_rate():
    """SB3's model.zip pickles the learning-rate object by its module path; runs written before
    skills/ppo.py existed name tandem.skills.train.AdaptiveLR."""
    import pickle

    from tandem.skills.ppo import AdaptiveLR

    assert pickle.loads(b"ctandem.skills.train\nAdaptiveLR\n.") is AdaptiveLR
