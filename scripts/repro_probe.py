"""Where do runs of the same seeded `tandem eval` differ between machines? (docs/reproducibility.md)

``run``: one short evaluation, as `tandem eval` runs it (same layouts, seeds and executor),
recording every episode's outcome and schedule and the state (qpos, qvel, ctrl) of every env
after every policy step. Run it under settings that emulate another CPU (environment variables
such as ATEN_CPU_CAPABILITY, NUMBA_CPU_NAME, NPY_DISABLE_CPU_FEATURES, MKL_ENABLE_INSTRUCTIONS,
OPENBLAS_CORETYPE, GLIBC_TUNABLES, or --nthread / --torch-threads), then ``compare`` two runs:
episodes whose outcome differs, and the first policy step at which the states differ at all.

    python scripts/repro_probe.py run --method expert --out runs/repro/expert_default.npz
    ATEN_CPU_CAPABILITY=default python scripts/repro_probe.py run --method expert --out runs/repro/expert_aten.npz
    python scripts/repro_probe.py compare runs/repro/expert_default.npz runs/repro/expert_aten.npz

``kernels``: the same inputs through each numeric kernel tandem uses (skill MLP in torch,
numpy's transcendental functions, a batch of MuJoCo steps, the numba OSC); prints a hash of
each output, so two settings can be compared kernel by kernel without a whole evaluation.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import resource
import time
from pathlib import Path

import tandem  # noqa: F401  (first: it pins numpy's and torch's kernels before they load)

# isort: split
import numpy as np

ENV_VARS = (
    "TANDEM_NATIVE_NUMERICS",
    "ATEN_CPU_CAPABILITY",
    "NUMBA_CPU_NAME",
    "NUMBA_CPU_FEATURES",
    "NPY_DISABLE_CPU_FEATURES",
    "MKL_ENABLE_INSTRUCTIONS",
    "MKL_CBWR",
    "OPENBLAS_CORETYPE",
    "GLIBC_TUNABLES",
    "OMP_NUM_THREADS",
)


def _settings(args) -> dict:
    import torch

    from tandem.numerics import in_effect

    return {
        "env": {k: os.environ[k] for k in ENV_VARS if k in os.environ},
        "numerics": in_effect(),
        "torch_threads": torch.get_num_threads(),
        "nthread": args.nthread,
    }


def run(args) -> None:
    import torch

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    from tandem.config import EnvConfig
    from tandem.eval.methods import make_scheduler
    from tandem.task.executor import Executor
    from tandem.task.layouts import task_layouts
    from tandem.task.library import SkillLibrary

    library = SkillLibrary.load(args.skills)
    seed = args.seed
    env_cfg = dataclasses.replace(EnvConfig(), nthread=args.nthread)
    ex = Executor(library, n_objects=args.objects, num_envs=args.episodes, seed=1000 + seed, env_cfg=env_cfg)
    layouts = task_layouts(ex.scene, "eval", seed, 0, args.episodes)
    scheduler = make_scheduler(args.method, ex.scene, seed=1000 + seed)
    if args.torch_threads:  # a learned scheduler sets 1 thread when it is built
        torch.set_num_threads(args.torch_threads)
    states = []

    def record(e):
        b = e.env.backend
        states.append(np.concatenate([b.qpos, b.qvel, b.ctrl], axis=1).copy())

    t0, c0 = time.time(), resource.getrusage(resource.RUSAGE_SELF)
    results = ex.run(scheduler, layouts, on_step=record)
    wall, c1 = time.time() - t0, resource.getrusage(resource.RUSAGE_SELF)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    outcomes = [
        {
            "success": bool(r.success),
            "cp": float(r.cp),
            "ed": float(r.ed),
            "schedule": [[[s.skill, s.start, s.end] for s in lane] for lane in r.schedule],
        }
        for r in results
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "method": args.method,
        "objects": args.objects,
        "episodes": args.episodes,
        "seed": seed,
        "wall_s": wall,
        "cpu_s": cpu,
    }
    meta.update(_settings(args))
    np.savez_compressed(out, states=np.stack(states), outcomes=json.dumps(outcomes), meta=json.dumps(meta))
    sr = np.mean([o["success"] for o in outcomes])
    print(f"{out}: SR {sr:.2f} over {args.episodes} episodes, {len(states)} steps, {wall:.0f} s, {meta}")


def compare(args) -> None:
    a, b = np.load(args.a), np.load(args.b)
    oa, ob = json.loads(str(a["outcomes"])), json.loads(str(b["outcomes"]))
    sa, sb = a["states"], b["states"]
    t = min(len(sa), len(sb))
    diff = np.abs(sa[:t] - sb[:t]).max(axis=2)  # [T, N]
    differs = diff > 0
    first = [int(np.argmax(differs[:, e])) if differs[:, e].any() else None for e in range(diff.shape[1])]
    outcome = [
        i for i, (x, y) in enumerate(zip(oa, ob, strict=True)) if (x["success"], x["cp"]) != (y["success"], y["cp"])
    ]
    sched = [i for i, (x, y) in enumerate(zip(oa, ob, strict=True)) if x["schedule"] != y["schedule"]]
    report = {
        "a": args.a,
        "b": args.b,
        "episodes": len(oa),
        "sr": [float(np.mean([o["success"] for o in oa])), float(np.mean([o["success"] for o in ob]))],
        "episodes_state_differs": int(sum(f is not None for f in first)),
        "first_differing_step": min((f for f in first if f is not None), default=None),
        "max_state_diff_at_first_step": float(diff[min(f for f in first if f is not None)].max())
        if any(f is not None for f in first)
        else 0.0,
        "episodes_schedule_differs": len(sched),
        "episodes_outcome_differs": outcome,
    }
    print(json.dumps(report))


def kernels(args) -> None:
    """Hash each numeric kernel's output on fixed inputs."""
    import torch

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    from tandem.config import EnvConfig
    from tandem.envs.batched import BimanualEnv
    from tandem.envs.scripted import sweep_targets
    from tandem.skills.policy import SkillPolicy

    def h(x) -> str:
        return hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()[:12]

    rng = np.random.default_rng(0)
    out = {}
    pol = SkillPolicy.load(Path(args.skills) / "push")
    obs = rng.normal(size=(100, pol.obs_dim)) * 2
    out["torch skill MLP [100, 46]"] = h(pol.act(obs))
    from tandem.scheduler.policy import LearnedScheduler

    sched = LearnedScheduler.load(Path(args.skills).parent / "scheduler" / "ours")
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    hist = torch.from_numpy(rng.normal(size=(64, sched.model.cfg.window, sched.mean.shape[0])).astype(np.float32))
    with torch.no_grad():
        tables = sched.model.decision_tables(hist)
    out["torch scheduler Transformer [64, 10, 77]"] = h(np.concatenate([v.numpy().ravel() for v in tables.values()]))
    x = rng.uniform(-3, 3, size=100_000)
    for name in ("sin", "cos", "exp", "arctan2", "tanh", "log"):
        f = getattr(np, name)
        out[f"numpy {name}"] = h(f(x, x[::-1]) if name == "arctan2" else f(np.abs(x) if name == "log" else x))
    import mujoco

    from tandem.control.osc_kernel import _rot_error

    model = BimanualEnv(dataclasses.replace(EnvConfig(), num_envs=1), seed=0).model
    data = mujoco.MjData(model)
    data.ctrl[:] = rng.uniform(-5, 5, size=model.nu)
    for _ in range(400):
        mujoco.mj_step(model, data)
    out["MuJoCo alone: 400 mj_step, qpos"] = h(data.qpos)
    rot = np.empty(3)
    errs = []
    for _ in range(2000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = np.empty(9)
        mujoco.mju_quat2Mat(r, q)
        _rot_error(np.eye(3), r, rot)
        errs.append(rot.copy())
    out["numba alone: orientation error (sqrt, arctan2)"] = h(np.array(errs))
    env = BimanualEnv(dataclasses.replace(EnvConfig(), num_envs=16, nthread=args.nthread), seed=0)
    env.reset()
    for t in range(40):
        pos, yaw = sweep_targets(env, t * env.dt)
        env.set_targets(pos, yaw)
        env.step()
    b = env.backend
    out["env: 40 policy steps (MuJoCo + numba OSC), qpos"] = h(b.qpos)
    out["env: ctrl (numba OSC torques)"] = h(b.ctrl)
    print(json.dumps({"settings": _settings(args), "hashes": out}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--method", default="expert")
    r.add_argument("--objects", type=int, default=2)
    r.add_argument("--episodes", type=int, default=20)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", required=True)
    k = sub.add_parser("kernels")
    for q in (r, k):
        q.add_argument("--skills", default="checkpoints/skills")
        q.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (0: one per CPU)")
        q.add_argument("--torch-threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = p.parse_args()
    {"run": run, "compare": compare, "kernels": kernels}[args.cmd](args)


if __name__ == "__main__":
    main()
