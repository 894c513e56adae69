"""``tandem eval``: a method through the executor on fresh evaluation layouts: SR, CP, ED."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tandem.config import EnvConfig, atomic_write_text
from tandem.eval.methods import is_flat, make_flat, make_scheduler
from tandem.task.executor import Executor
from tandem.task.layouts import task_layouts
from tandem.task.library import SkillLibrary


@dataclass
class EvalArgs:
    """Evaluate a method on the bin task over several seeds of held-out layouts."""

    method: str = "expert"
    """Scheduler: see tandem.eval.methods (expert, expert-sequential, expert-single-arm, ...)."""
    objects: int = 1
    """Objects to put in the bin: 1 or 2."""
    episodes: int = 100
    """Episodes (layouts) per seed."""
    seeds: int = 3
    num_envs: int = 100
    skills: str = "checkpoints/skills"
    """Directory of the shipped skill checkpoints."""
    checkpoint: str | None = None
    """Checkpoint of an RL baseline (hrl, rl-scratch): default checkpoints/baselines/<method>-<objects>obj."""
    video: str | None = None
    """Directory: an MP4 and a schedule chart of the first episode of each seed go here."""
    records: str | None = None
    """Write every episode's schedule record (JSON lines) here."""
    json: str | None = None
    """Write the metrics here."""


def evaluate(args: EvalArgs, library: SkillLibrary | None = None, progress: bool = True) -> dict:
    if args.objects not in (1, 2):
        raise ValueError(f"--objects {args.objects!r}: accepted 1 or 2")
    flat = is_flat(args.method)
    if not flat:
        library = library or SkillLibrary.load(args.skills)
    per_seed = []
    records = []
    for seed in range(args.seeds):
        results = []
        start = 0
        bar = tqdm(total=args.episodes, desc=f"{args.method} seed {seed}", unit="ep", disable=not progress)
        while start < args.episodes:
            n = min(args.num_envs, args.episodes - start)
            if flat:
                # Not hierarchical: the method's own rollout on the same layouts (no schedule).
                scene = dataclasses.replace(EnvConfig().scene, n_boxes=args.objects)
                ex = make_flat(args.method, scene, n, seed=1000 + seed, checkpoint=args.checkpoint)
                layouts = task_layouts(ex.scene, "eval", seed, start, n)
                hook, frames = _video_hook(args, ex) if start == 0 else (None, None)
                results += ex.run(layouts, on_step=hook)
            else:
                ex = Executor(library, n_objects=args.objects, num_envs=n, seed=1000 + seed)
                layouts = task_layouts(ex.scene, "eval", seed, start, n)
                scheduler = make_scheduler(args.method, ex.scene, seed=1000 + seed, checkpoint=args.checkpoint)
                hook, frames = _video_hook(args, ex) if start == 0 else (None, None)
                results += ex.run(scheduler, layouts, on_step=hook)
            if frames:
                _write_video(args, seed, frames, results[0], ex)
            start += n
            bar.update(n)
        bar.close()
        sr = float(np.mean([r.success for r in results]))
        cp = float(np.mean([r.cp for r in results]))
        ed = float(np.mean([r.ed for r in results]))
        per_seed.append({"seed": seed, "sr": sr, "cp": cp, "ed": ed})
        for i, r in enumerate(results):
            records.append(
                {
                    "seed": seed,
                    "layout": i,
                    "success": r.success,
                    "cp": r.cp,
                    "ed": r.ed,
                    "schedule": [[dataclasses.asdict(s) for s in lane] for lane in r.schedule],
                }
            )
    result = summarise(args, per_seed)
    if args.records:
        Path(args.records).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.records, "".join(json.dumps(r) + "\n" for r in records))
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return result


STD = "population"
"""The spread reported beside each mean: the population standard deviation over seeds
(numpy's default, ddof = 0; with 3 seeds it is sqrt(2/3) of the sample std, ddof = 1)."""


def summarise(args: EvalArgs, per_seed: list[dict]) -> dict:
    """Mean and population standard deviation (:data:`STD`) over seeds of each seed's SR and CP
    (fractions) and ED (s), which are means over that seed's episodes."""

    def stat(key):
        v = np.array([p[key] for p in per_seed])
        return {"mean": float(v.mean()), "std": float(v.std(ddof=0))}

    return {
        "method": args.method,
        "objects": args.objects,
        "episodes": args.episodes,
        "seeds": args.seeds,
        "sr": stat("sr"),
        "cp": stat("cp"),
        "ed": stat("ed"),
        "std": STD,
        "per_seed": per_seed,
    }


def _video_hook(args: EvalArgs, ex: Executor):
    if not args.video:
        return None, None
    from tandem.sim.render import SimRenderer

    renderer = SimRenderer(ex.env.backend, 0)
    frames: list = []

    def hook(_ex):
        frames.append(renderer.frame())

    return hook, frames


def _write_video(args: EvalArgs, seed: int, frames, result, ex: Executor) -> None:
    from tandem.sim.render import write_video
    from tandem.viz.gantt import plot_schedule

    out = Path(args.video)
    write_video(out / f"{args.method}_obj{args.objects}_seed{seed}.mp4", frames, fps=ex.cfg.policy_hz)
    plot_schedule(
        result.schedule,
        out / f"{args.method}_obj{args.objects}_seed{seed}.png",
        title=f"{args.method}, {args.objects} object(s), seed {seed}: "
        f"{'success' if result.success else 'failure'}, {result.ed:.1f} s",
        time_limit=ex.time_limit,
    )
