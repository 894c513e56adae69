"""``tandem bench``: batched-env speed against raw MuJoCo stepping on the same threads; with
``--scheduler``, a scheduler's decision latency; with ``--train``, PPO training throughput
(:mod:`tandem.bench_train`)."""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
import timeit
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import EnvConfig, PPOConfig, atomic_write_text
from tandem.envs.batched import BimanualEnv
from tandem.envs.scripted import sweep_targets
from tandem.numerics import cpu_model


@dataclass
class BenchArgs:
    """Measure env-policy-steps/s (OSC, observations, both arms pushing a box) and raw mj_step/s."""

    env: EnvConfig = field(default_factory=EnvConfig)
    steps: int = 200
    """Timed policy steps (each is env.substeps_per_policy physics steps in every simulation)."""
    warmup: int = 40
    """Untimed policy steps first: compiles the OSC kernel and brings the pads into contact."""
    seed: int = 0
    json: str | None = None
    """Write the metrics to this JSON file."""
    scheduler: str | None = None
    """Instead: time a scheduler checkpoint's decisions (ms per decision for one env, and
    per env in batches of ``env.num_envs``) on observation histories of real layouts."""
    decisions: int = 300
    """Timed decisions for --scheduler."""
    train: str | None = None
    """Instead: PPO training throughput of this skill (see :mod:`tandem.bench_train`): env-only
    steps/s with the policy's forward pass, PPO's env-steps/s with updates, their ratio, and
    where the time goes. The skill's own config is used with ``env.num_envs`` envs (128, as
    `tandem train-skill`; the other env.* flags do not apply)."""
    rollouts: int = 20
    """Timed PPO rollouts for --train (as many env-only rollouts interleaved with them)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings for --train (as in `tandem train-skill`)."""
    start_bank: str | None = None
    """For --train bi_pick_place: start this share of episodes from recorded task states, as
    `tandem train-skill --start-bank` does."""

    def __post_init__(self) -> None:
        for flag, v, lo in (
            ("--steps", self.steps, 1),
            ("--warmup", self.warmup, 0),
            ("--decisions", self.decisions, 1),
        ):
            check_arg(v >= lo, flag, v, f">= {lo}")
        check_arg(
            self.train is None or self.scheduler is None, "--train", self.train, "without --scheduler (one at a time)"
        )
        if self.train is not None:
            from tandem.skills import registry

            check_arg(self.train in registry.learned(), "--train", self.train, ", ".join(registry.learned()))


def machine_info() -> dict:
    """Where a benchmark ran: CPU model, logical cores, load, library versions, commit, time.

    ``load_average`` (1, 5, 15 min, before the timed part) says how busy the machine was: other
    work on the cores slows every figure."""
    import mujoco
    import torch

    from tandem.util import git_commit

    return {
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "mujoco": mujoco.__version__,
        "torch": torch.__version__,
        "git_commit": git_commit(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


REFERENCE_REPEATS = 5
"""Each reference workload is timed this many times; the median is kept."""


def reference_timings() -> dict:
    """How fast this machine runs the kind of work a lone decision is made of, timed just
    before the decisions: a pure-Python loop of 100,000 additions (ms) and one small torch op, a
    [10, 128] x [128, 128] linear on one thread (us; the scheduler's layers are of this size).
    Each is the median of ``REFERENCE_REPEATS`` timings.

    A lone decision costs about 100 such ops (104 in session 39), all overhead-bound, so its
    latency moves with the machine's speed per op: the same code read 1.63 ms (session 35) and
    2.27 ms (session 38) on the 2-core AMD EPYC. Divided by ``torch_small_op_us`` it gives a
    figure that compares across machines and sessions (``decision_in_small_ops``)."""
    import torch

    def python_loop() -> None:
        s = 0
        for i in range(100_000):
            s += i

    def median_s(fn, number: int) -> float:
        return float(np.median(timeit.repeat(fn, number=number, repeat=REFERENCE_REPEATS))) / number

    x, w, b = torch.ones(10, 128), torch.ones(128, 128), torch.ones(128)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            small_op = median_s(lambda: torch.nn.functional.linear(x, w, b), 1000)
    finally:
        torch.set_num_threads(threads)
    return {"python_loop_ms": median_s(python_loop, 3) * 1e3, "torch_small_op_us": small_op * 1e6}


def run_bench(args: BenchArgs, progress: bool = True) -> dict:
    """Run the benchmark; returns the metrics dict (also written to ``args.json``)."""
    if args.scheduler:
        return _bench_scheduler(args, progress)
    if args.train:
        from tandem.bench_train import bench_train

        result = bench_train(
            args.train, args.ppo, args.rollouts, seed=args.seed, start_bank=args.start_bank, num_envs=args.env.num_envs
        )
        if args.json:
            atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
        return result
    machine = machine_info()
    env = BimanualEnv(args.env, seed=args.seed)
    env.reset()
    for i in range(args.warmup):
        env.set_targets(*sweep_targets(env, i * env.dt))
        env.step()
    contacts = []
    t0 = time.perf_counter()
    for i in tqdm(range(args.steps), desc="env steps", unit="step", disable=not progress):
        env.set_targets(*sweep_targets(env, (args.warmup + i) * env.dt))
        env.step()
        if i % 20 == 0:
            contacts.append(np.mean([env.backend.get_data(j).ncon for j in range(0, env.num_envs, 16)]))
    env_time = time.perf_counter() - t0
    env_rate = env.num_envs * args.steps / env_time
    # Raw stepping from the state the env left (pads still pressing the boxes), same threads,
    # with the last torques held: MuJoCo's own cost for the same contact-rich scenes.
    n_sub = args.env.substeps_per_policy
    t0 = time.perf_counter()
    for _ in tqdm(range(args.steps), desc="raw mj_step", unit=f"x{n_sub}", disable=not progress):
        env.backend.step_raw(n_sub)
    raw_time = time.perf_counter() - t0
    raw_rate = env.num_envs * args.steps * n_sub / raw_time
    result = {
        "env_policy_steps_per_s": env_rate,
        "physics_steps_per_s": raw_rate,
        "ratio": env_rate * n_sub / raw_rate,
        "num_envs": env.num_envs,
        "nthread": env.backend.nthread,
        "policy_hz": args.env.policy_hz,
        "control_hz": args.env.control_hz,
        "timestep": args.env.physics.timestep,
        "physics_steps_per_policy_step": n_sub,
        "mean_contacts_per_env": float(np.mean(contacts)) if contacts else 0.0,
        "physics_errors": int(env.physics_error_count),
        "machine": machine,
        "config": dataclasses.asdict(args.env),
    }
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return result


def _bench_scheduler(args: BenchArgs, progress: bool) -> dict:
    """Decision latency of a learned scheduler on histories from the reset states of real
    two-object layouts (what the model sees does not change its cost)."""
    import torch

    from tandem.scheduler.policy import LearnedScheduler
    from tandem.task.contracts import DecisionRequest
    from tandem.task.observation import History, task_observation

    machine = machine_info()
    n = args.env.num_envs
    cfg = dataclasses.replace(args.env, scene=dataclasses.replace(args.env.scene, n_boxes=2))
    sched = LearnedScheduler.load(args.scheduler, scene=cfg.scene)  # as evaluated: boxes out of reach masked
    env = BimanualEnv(cfg, seed=args.seed)
    env.reset()
    obs = env.observe()
    hist = History(n, sched.model.cfg.window)
    hist.reset(np.arange(n), task_observation(obs, np.full((n, 2), -1), cfg.scene))

    def request(ids):
        return DecisionRequest(
            ids,
            np.ones((ids.size, 2), bool),
            hist.get(ids),
            {k: v[ids] for k, v in obs.items()},
            np.zeros(ids.size),
            np.full((ids.size, 2), -1),
            np.zeros((ids.size, 2), dtype=np.int64),
        )

    one, batch = request(np.arange(1)), request(np.arange(n))
    for _ in range(20):
        sched.decide(one)
    reference = reference_timings()
    t0 = time.perf_counter()
    for _ in tqdm(range(args.decisions), desc="decisions (1 env)", unit="dec", disable=not progress):
        sched.decide(one)
    single_ms = (time.perf_counter() - t0) / args.decisions * 1e3
    reps = max(1, args.decisions // 10)
    t0 = time.perf_counter()
    for _ in tqdm(range(reps), desc=f"decisions ({n} envs)", unit="batch", disable=not progress):
        sched.decide(batch)
    batch_ms = (time.perf_counter() - t0) / reps * 1e3
    result = {
        "scheduler": args.scheduler,
        "ms_per_decision_one_env": single_ms,
        "batch_envs": n,
        "ms_per_batch": batch_ms,
        "ms_per_env_in_batch": batch_ms / n,
        "torch_threads": torch.get_num_threads(),
        "reference": reference,
        "decision_in_small_ops": single_ms * 1e3 / reference["torch_small_op_us"],
        "machine": machine,
    }
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return result
