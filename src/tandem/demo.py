"""The main job: the shipped scheduler and skills on the two-object task, rendered.

With no shipped scheduler checkpoint yet, it falls back to a scripted bimanual
pick-and-place of one box, so `make demo` always shows the scene working.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import ConfigError, EnvConfig, SceneConfig, atomic_write_text
from tandem.envs.batched import BimanualEnv
from tandem.envs.layout import sample_layout
from tandem.envs.scripted import pick_place_targets
from tandem.sim.render import SimRenderer, write_video

DEFAULT_SCHEDULER = "checkpoints/scheduler/ours"


@dataclass
class DemoArgs:
    """Run the shipped scheduler on the two-object task (or a scripted pick-place) and render it."""

    out: str = "runs/demo/rollout.mp4"
    """Where the video goes; the schedule chart goes beside it as schedule.png."""
    scheduler: str = DEFAULT_SCHEDULER
    """The scheduler checkpoint; without the shipped one a scripted pick-and-place is rendered."""
    skills: str = "checkpoints/skills"
    episodes: int = 4
    objects: int = 2
    seconds: float = 8.5
    seed: int = 0
    camera: str = "front"
    """MJCF camera name: front or top."""
    width: int = 640
    height: int = 480
    json: str | None = None
    """Write the episodes' SR, CP and ED here (with the scheduler)."""

    def __post_init__(self) -> None:
        check_arg(self.objects in (1, 2), "--objects", self.objects, "1 or 2")
        check_arg(self.camera in ("front", "top"), "--camera", self.camera, "front, top")
        check_arg(self.seconds > 0, "--seconds", self.seconds, "> 0")
        for flag, v in (("--episodes", self.episodes), ("--width", self.width), ("--height", self.height)):
            check_arg(v >= 1, flag, v, ">= 1")


def run_demo(args: DemoArgs) -> Path:
    if (Path(args.scheduler) / "model.safetensors").exists() and Path(args.skills).exists():
        return run_scheduler_demo(args)
    if args.scheduler != DEFAULT_SCHEDULER:
        if not (Path(args.scheduler) / "model.safetensors").exists():
            raise ConfigError(f"--scheduler {args.scheduler!r} has no model.safetensors (a train-scheduler folder)")
        raise ConfigError(f"--skills {args.skills!r} does not exist (a skill library folder)")
    print(f"no scheduler checkpoint at {args.scheduler}: rendering a scripted pick-and-place instead")
    return run_scripted_demo(args)


def run_scheduler_demo(args: DemoArgs) -> Path:
    """The shipped scheduler on ``args.episodes`` held-out layouts; env 0 is filmed."""
    from tandem.scheduler.policy import LearnedScheduler
    from tandem.task.executor import Executor
    from tandem.task.layouts import task_layouts
    from tandem.task.library import SkillLibrary
    from tandem.viz.gantt import plot_schedule

    library = SkillLibrary.load(args.skills)
    ex = Executor(library, n_objects=args.objects, num_envs=args.episodes, seed=args.seed)
    layouts = task_layouts(ex.scene, "eval", 100 + args.seed, 0, args.episodes)
    renderer = SimRenderer(ex.env.backend, 0, camera=args.camera, height=args.height, width=args.width)
    frames = [renderer.frame()]
    results = ex.run(
        LearnedScheduler.load(args.scheduler),
        layouts,
        progress=True,
        on_step=lambda _ex: frames.append(renderer.frame()),
    )
    renderer.close()
    path = write_video(args.out, frames, fps=ex.cfg.policy_hz)
    chart = plot_schedule(
        results[0].schedule,
        Path(args.out).with_name("schedule.png"),
        title=f"ours, {args.objects} objects: {'success' if results[0].success else 'failure'}, {results[0].ed:.1f} s",
        time_limit=ex.time_limit,
    )
    sr = np.mean([r.success for r in results])
    cp = np.mean([r.cp for r in results])
    ed = np.mean([r.ed for r in results])
    print(f"{args.episodes} episodes, {args.objects} objects: SR {sr:.2f}  CP {cp:.2f}  ED {ed:.1f} s")
    if args.json:
        metrics = {"scheduler": args.scheduler, "skills": args.skills, "objects": args.objects, "seed": args.seed}
        metrics |= {"episodes": args.episodes, "sr": float(sr), "cp": float(cp), "ed": float(ed)}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(metrics, indent=2) + "\n")
    print(f"schedule chart: {chart}")
    return path


def run_scripted_demo(args: DemoArgs) -> Path:
    cfg = EnvConfig(num_envs=1, scene=SceneConfig(n_boxes=1))
    env = BimanualEnv(cfg, seed=args.seed)
    layout = sample_layout(np.random.default_rng(args.seed), cfg.scene, regions=("shared",))
    layout.yaw[:] = 0.0
    env.reset(layouts=[layout])
    renderer = SimRenderer(env.backend, 0, camera=args.camera, height=args.height, width=args.width)
    box_xy, size = layout.pos[None, 0, :2], layout.size[None, 0]
    frames = [renderer.frame()]
    for i in tqdm(range(int(args.seconds * cfg.policy_hz)), desc="demo", unit="step"):
        env.set_targets(*pick_place_targets(i * env.dt, box_xy, size, cfg.scene.bin_center))
        env.step()
        frames.append(renderer.frame())
    renderer.close()
    path = write_video(args.out, frames, fps=cfg.policy_hz)
    box = env.observe()["box_pos"][0, 0]
    print(f"box ended at x={box[0]:.3f} y={box[1]:.3f} z={box[2]:.3f} m; bin centre {cfg.scene.bin_center}")
    return path
