"""The main job: the paper's Q3 on the slot task, rendered.

The shipped planner (ours) and the sequential-only planner run the same held-out layouts with
the shipped slot skills: the first ``--episodes`` of evaluation seed ``--seed`` (exactly the
episodes `tandem eval` runs first, so their results match its records). Each method's first
episode is filmed; the video shows them side by side, the chart their per-arm schedules one
above the other, and both methods' SR, CP, ED and share of time with two skills at once are
printed (and written with ``--json``).

With no shipped scheduler checkpoints, it falls back to a scripted bimanual pick-and-place of
one box, so `make demo` always shows the scene working.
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
from tandem.task.spec import check_objects

DEFAULT_CHECKPOINTS = "checkpoints/scheduler_slots"
DEMO_METHODS = ("ours", "sequential", "single-arm")
"""The learned schedulers the demo can run (a checkpoint folder of each lies in ``--checkpoints``)."""


@dataclass
class DemoArgs:
    """Run the shipped planners on the same layouts (or a scripted pick-place) and render them."""

    out: str = "runs/demo/rollout.mp4"
    """Where the video goes; the schedule chart goes beside it as schedule.png."""
    methods: tuple[str, ...] = ("ours", "sequential")
    """The learned schedulers to run on the same layouts, filmed side by side: ours, sequential, single-arm."""
    checkpoints: str = DEFAULT_CHECKPOINTS
    """The folder holding a scheduler checkpoint per method (``CHECKPOINTS/METHOD``); without the
    shipped ones a scripted pick-and-place is rendered."""
    skills: str = "checkpoints/skills_neighbour"
    """The skill library the schedulers run (the one they were trained with)."""
    episodes: int = 16
    """Layouts each method runs (the video films the first). Per episode the ED of ours and of
    the sequential planner spreads by about 2.3 s (sd, held-out ``sides``): over 4 layouts
    their means are about 1.6 s apart by chance alone, as far as their whole difference; over
    16, about 0.8 s."""
    objects: int = 2
    layouts: str | None = None
    """Layout distribution (``tandem eval --layouts``); None: ``sides`` with two objects (each
    box starts in a different arm's region, where parallel schedules pay), the default with one."""
    seed: int = 0
    """The evaluation seed: its layouts and executor noise are `tandem eval --first-seed SEED`'s."""
    seconds: float = 8.5
    """Length of the scripted fallback."""
    camera: str = "front"
    """MJCF camera name: front or top."""
    width: int = 480
    """Width of each method's picture (px)."""
    height: int = 360
    json: str | None = None
    """Write each method's SR, CP, ED and two-skills-at-once share here (with the schedulers)."""

    def __post_init__(self) -> None:
        check_objects(self.objects, "--objects")
        check_arg(self.camera in ("front", "top"), "--camera", self.camera, "front, top")
        check_arg(self.seconds > 0, "--seconds", self.seconds, "> 0")
        check_arg(self.seed >= 0, "--seed", self.seed, ">= 0")
        check_arg(len(self.methods) >= 1, "--methods", self.methods, "one or more of " + ", ".join(DEMO_METHODS))
        for m in self.methods:
            check_arg(m in DEMO_METHODS, "--methods", m, ", ".join(DEMO_METHODS))
        check_arg(len(set(self.methods)) == len(self.methods), "--methods", self.methods, "each method once")
        for flag, v in (("--episodes", self.episodes), ("--width", self.width), ("--height", self.height)):
            check_arg(v >= 1, flag, v, ">= 1")
        self.resolved_layouts()  # refuses a distribution the object count has not

    def resolved_layouts(self) -> str:
        """The layout distribution: ``--layouts``, else ``sides`` with two objects, the default with one."""
        from tandem.task.layouts import resolve_layouts

        return resolve_layouts(self.layouts or ("sides" if self.objects == 2 else None), self.objects)


def run_demo(args: DemoArgs) -> Path:
    """Film the methods of ``args`` on the same held-out layouts side by side, with their
    Gantt charts and metrics (module docstring); without the default scheduler checkpoints, a
    scripted pick-and-place. Returns the video's path."""
    missing = [m for m in args.methods if not (Path(args.checkpoints) / m / "model.safetensors").exists()]
    if not missing:
        if not Path(args.skills).exists():
            raise ConfigError(f"--skills {args.skills!r} does not exist (a skill library folder)")
        return run_scheduler_demo(args)
    if args.checkpoints != DEFAULT_CHECKPOINTS:
        raise ConfigError(
            f"--checkpoints {args.checkpoints!r} has no {missing[0]}/model.safetensors "
            "(a folder of train-scheduler checkpoints, one per method)"
        )
    print(f"no scheduler checkpoints in {args.checkpoints}: rendering a scripted pick-and-place instead")
    return run_scripted_demo(args)


def run_scheduler_demo(args: DemoArgs) -> Path:
    """Each method of ``args.methods`` on the same ``args.episodes`` held-out layouts; env 0 of
    each is filmed. Returns the video's path."""
    from tandem.eval.methods import make_scheduler
    from tandem.eval.run import episode_metrics
    from tandem.task.executor import Executor
    from tandem.task.layouts import task_layouts
    from tandem.task.library import SkillLibrary
    from tandem.viz.gantt import plot_schedules

    layouts = args.resolved_layouts()
    library = SkillLibrary.load(args.skills)
    films, charts, metrics = [], [], {}
    for method in args.methods:
        # As `tandem eval --first-seed SEED` runs its first chunk: the same layouts and noise.
        ex = Executor(library, args.objects, num_envs=args.episodes, seed=1000 + args.seed)
        lays = task_layouts(ex.scene, "eval", args.seed, 0, args.episodes, layouts)
        scheduler = make_scheduler(
            method, ex.scene, seed=1000 + args.seed, checkpoint=str(Path(args.checkpoints) / method), library=library
        )
        print(f"{method}: {args.episodes} episodes, {args.objects} object(s), {layouts} layouts")
        film = Film(SimRenderer(ex.env.backend, 0, camera=args.camera, height=args.height, width=args.width))
        results = ex.run(scheduler, lays, progress=True, on_begin=film.begin, on_step=film)
        film.renderer.close()
        first = results[0]
        films.append((method, film.frames, first))
        charts.append((first.schedule, f"{method}: {'success' if first.success else 'failure'}, {first.ed:.1f} s"))
        metrics[method] = episode_metrics(results)
    path = write_video(args.out, side_by_side(films, ex.cfg.policy_hz), fps=ex.cfg.policy_hz)
    chart = plot_schedules(
        charts,
        Path(args.out).with_name("schedule.png"),
        title=f"{args.objects} object(s), {layouts} layouts, eval seed {args.seed}, layout 0",
        time_limit=ex.time_limit,
    )
    for method, m in metrics.items():
        print(
            f"{method:>10}: SR {m['sr']:.2f}  CP {m['cp']:.2f}  ED {m['ed']:.2f} s  "
            f"two skills at once {100 * m['two_at_once']:.1f} % of the time"
        )
    if len(metrics) > 1:
        base = args.methods[-1]
        for method in args.methods[:-1]:
            ratio = metrics[method]["ed"] / metrics[base]["ed"]
            print(f"ED ratio {method} / {base}: {ratio:.3f} (these {args.episodes} episodes)")
    if args.json:
        out = {"checkpoints": args.checkpoints, "skills": args.skills, "objects": args.objects, "layouts": layouts}
        out |= {"seed": args.seed, "episodes": args.episodes, "methods": metrics}
        atomic_write_text(args.json, json.dumps(out, indent=2) + "\n")
    print(f"schedule chart: {chart}")
    return path


class Film:
    """An executor's ``on_begin`` / ``on_step`` hooks: frames of env 0 from its reset to the step
    its episode ends."""

    def __init__(self, renderer: SimRenderer):
        self.renderer = renderer
        self.frames: list[np.ndarray] = []
        self.filming = True

    def begin(self, ex) -> None:
        self.frames = [self.renderer.frame()]
        self.filming = True

    def __call__(self, ex) -> None:
        if self.filming:
            self.frames.append(self.renderer.frame())
            self.filming = not ex.done[0]


def side_by_side(films: list[tuple[str, list[np.ndarray], object]], fps: float) -> list[np.ndarray]:
    """One frame list from several (label, frames, result) films, each filmed to the end of its
    episode: each labelled with its method and clock (at the end: its ED and how it ended),
    shorter ones held on their last frame."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=max(10, films[0][1][0].shape[0] // 20))
    n = max(len(frames) for _, frames, _ in films)
    out = []
    for i in range(n):
        tiles = []
        for label, frames, result in films:
            last = i >= len(frames) - 1
            img = Image.fromarray(frames[min(i, len(frames) - 1)])
            # A physics fault ends the film where it struck; its ED is the time limit.
            clock = result.ed if last and not result.fault else min(i, len(frames) - 1) / fps
            end = "  done" if result.success else ("  physics fault" if result.fault else "  failed")
            text = f"{label}  {clock:4.1f} s" + (end if last else "")
            ImageDraw.Draw(img).text((8, 6), text, fill=(255, 255, 255), font=font)
            tiles.append(np.asarray(img))
        out.append(np.concatenate(tiles, axis=1))
    return out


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
