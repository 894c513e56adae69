"""The ``tandem`` command line: one tyro CLI, one subcommand per job."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from typing import Annotated, NoReturn, Union

import tyro

from tandem import numerics
from tandem.cli_errors import (
    UsageError,
    check_arg,
    check_fresh_run,
    one_line_parse_errors,
)
from tandem.config import ConfigError, PhysicsConfig, SceneConfig
from tandem.util import command_line, set_invocation


@dataclass
class SceneCmd:
    """Describe the scene; with --plot, draw its top view (regions, bin, arm bases) to a PNG."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    plot: str | None = None
    """Write the top-view PNG here."""
    xml: str | None = None
    """Write the compiled scene's MJCF here."""


@dataclass
class ViewCmd:
    """Open MuJoCo's interactive viewer on the scene (needs a display)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    seed: int = 0


def _scene(cmd: SceneCmd) -> None:
    from tandem.sim.scene import build_model, build_spec

    model = build_model(cmd.scene, cmd.physics)
    print(
        f"tandem scene: nq={model.nq} nv={model.nv} nu={model.nu} ngeom={model.ngeom} "
        f"boxes={cmd.scene.n_boxes} dt={model.opt.timestep}s"
    )
    for name in ("left_only", "right_only", "shared"):
        r = cmd.scene.region(name)
        print(f"  region {name:10s} x={r.x} y={r.y}")
    for i, xy in enumerate(cmd.scene.staging_slots):
        print(f"  staging slot {i} at (x, y) = {xy}")
    if cmd.plot:
        from tandem.viz.scene_plot import plot_scene

        print(f"wrote {plot_scene(cmd.scene, cmd.plot)}")
    if cmd.xml:
        from pathlib import Path

        from tandem.config import atomic_write_text

        spec = build_spec(cmd.scene, cmd.physics)
        spec.compile()
        atomic_write_text(cmd.xml, spec.to_xml())
        print(f"wrote {Path(cmd.xml)}")


def _view(cmd: ViewCmd) -> None:
    import os
    import sys

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("tandem view needs a display (DISPLAY is not set): `tandem demo` renders a video headless")
    os.environ["MUJOCO_GL"] = os.environ.get("TANDEM_VIEW_GL", "glfw")
    import mujoco
    import mujoco.viewer
    import numpy as np

    from tandem.envs.batched import HOME
    from tandem.envs.layout import sample_layout
    from tandem.sim import constants as C
    from tandem.sim.scene import build_model

    model = build_model(cmd.scene, cmd.physics)
    data = mujoco.MjData(model)
    lay = sample_layout(np.random.default_rng(cmd.seed), cmd.scene)
    for a, arm in enumerate(C.ARMS):
        for i in range(7):
            data.qpos[model.jnt_qposadr[model.joint(C.joint(arm, i + 1)).id]] = HOME[a, i]
    for k in range(cmd.scene.n_boxes):
        adr = model.jnt_qposadr[model.joint(C.box_joint(k)).id]
        data.qpos[adr : adr + 3] = lay.pos[k]
        data.qpos[adr + 3 : adr + 7] = [np.cos(lay.yaw[k] / 2), 0, 0, np.sin(lay.yaw[k] / 2)]
    try:
        mujoco.viewer.launch(model, data)
    except Exception as e:  # no display
        raise SystemExit(f"tandem view needs a display ({e}); use `tandem demo` for a video") from None


def _bench(cmd) -> None:
    from tandem.bench import run_bench

    r = run_bench(cmd)
    print(json.dumps({k: v for k, v in r.items() if k not in ("config", "machine", "ppo")}, indent=2))
    if "machine" in r:  # the env and scheduler benches; --train records the machine at top level
        m = r["machine"]
        print(f"on {m['cpu_model']} ({m['cpu_count']} logical cores, load {m['load_average']})")
    if cmd.scheduler:
        ref = r["reference"]
        print(
            f"{r['ms_per_decision_one_env']:.2f} ms per decision (one env) = "
            f"{r['decision_in_small_ops']:.0f} small torch ops of {ref['torch_small_op_us']:.1f} us here "
            f"(a Python loop of 100k additions: {ref['python_loop_ms']:.1f} ms)"
        )
        return
    if cmd.train:
        print(
            f"env-only steps/s {r['env_steps_per_s']:.0f}   PPO env-steps/s {r['train_steps_per_s']:.0f}   "
            f"ratio {r['ratio']:.2f}   (load {r['load_avg_1_5_15_before'][0]:.2f}, {r['cpu_cores']} x {r['cpu_model']})"
        )
        return
    print(
        f"env-policy-steps/s {r['env_policy_steps_per_s']:.0f}   raw mj_step/s "
        f"{r['physics_steps_per_s']:.0f}   ratio {r['ratio']:.2f}"
    )


def _demo(cmd) -> None:
    from tandem.demo import run_demo

    path = run_demo(cmd)
    print(f"wrote {path}")


def _eval_skill(cmd) -> None:
    from tandem.skills.evaluate import evaluate_skill

    r = evaluate_skill(cmd)
    print(json.dumps(r, indent=2))


def _ship_skill(cmd) -> None:
    from tandem.skills.ship import ship_skill

    _print_json(ship_skill(cmd), cmd.json)


@dataclass
class PlotCurvesCmd:
    """Training success of several runs against env steps in one chart (their progress.csv)."""

    csv: tuple[str, ...]
    """progress.csv files (a run directory stands for its progress.csv)."""
    labels: tuple[str, ...] = ()
    """One label per file (default: the run directory's name)."""
    out: str = "runs/curves.png"
    title: str = ""
    window: int = 20
    """Success over the episodes that ended in the last this many rollouts."""

    def __post_init__(self) -> None:
        check_arg(len(self.csv) >= 1, "--csv", self.csv, "one or more progress.csv files")
        check_arg(not self.labels or len(self.labels) == len(self.csv), "--labels", self.labels, "one per --csv file")
        check_arg(self.window >= 1, "--window", self.window, ">= 1")


def _plot_curves(cmd: PlotCurvesCmd) -> None:
    from pathlib import Path

    from tandem.viz.curves import compare_training_curves

    paths = [Path(p) / "progress.csv" if Path(p).is_dir() else Path(p) for p in cmd.csv]
    for p in paths:
        check_arg(p.is_file(), "--csv", str(p), "an existing progress.csv (or its run directory)")
    labels = cmd.labels or tuple(p.parent.name for p in paths)
    print(f"wrote {compare_training_curves(dict(zip(labels, paths, strict=True)), cmd.out, cmd.title, cmd.window)}")


@dataclass
class PlotScheduleCmd:
    """Draw episode schedule records (from `tandem eval --records`) as two-lane Gantt charts."""

    records: Annotated[str, tyro.conf.Positional]
    """A JSON-lines file of episode records."""
    out: str = "runs/schedules"
    """Directory for the PNGs."""
    first: int = 4
    """Draw this many episodes."""
    time_limit: float | None = None
    """The time axis' end, s (e.g. the episode limit: 10 for one object, 20 for two), so that
    charts compare; default: each episode's own end."""

    def __post_init__(self) -> None:
        check_arg(self.first >= 1, "--first", self.first, ">= 1")
        check_arg(self.time_limit is None or self.time_limit > 0, "--time-limit", self.time_limit, "> 0 s")


def _plot_schedule(cmd: PlotScheduleCmd) -> None:
    from pathlib import Path

    from tandem.eval.run import read_records
    from tandem.viz.gantt import plot_schedule

    for r in read_records(cmd.records, ("success", "cp", "ed", "schedule"))[: cmd.first]:
        name = f"seed{r.get('seed', 0)}_layout{r.get('layout', 0)}.png"
        title = f"{'success' if r['success'] else 'failure'}, CP {r['cp']:.2f}, ED {r['ed']:.1f} s"
        print(f"wrote {plot_schedule(r['schedule'], Path(cmd.out) / name, title, cmd.time_limit)}")


def _eval(cmd) -> None:
    from tandem.eval.run import evaluate

    r = evaluate(cmd)
    print(json.dumps({k: v for k, v in r.items() if k != "per_seed"}, indent=2))


@dataclass
class InspectDemosCmd:
    """Counts, skill and division-of-labour statistics and mean durations of a demo file."""

    file: Annotated[str, tyro.conf.Positional]
    """A demo file (HDF5, from `tandem gen-demos`)."""
    json: str | None = None
    """Also write the statistics here."""


def _inspect_demos(cmd: InspectDemosCmd) -> None:
    from tandem.config import atomic_write_text
    from tandem.data.demos import inspect

    stats = inspect(cmd.file)
    text = json.dumps(stats, indent=2)
    print(text)
    if cmd.json:
        atomic_write_text(cmd.json, text + "\n")


def _gen_demos(cmd) -> None:
    from tandem.data.demos import no_empty_file_left
    from tandem.expert.generate import generate

    with no_empty_file_left(cmd.out):
        summary = generate(cmd)
    _print_json(summary, cmd.json)


def _dagger(cmd) -> None:
    from tandem.data.demos import no_empty_file_left
    from tandem.eval.methods import make_scheduler
    from tandem.scheduler.dagger import dagger

    with no_empty_file_left(cmd.out):
        summary = dagger(cmd, make_scheduler)
    _print_json(summary, cmd.json)


def _print_json(summary: dict, path: str | None) -> None:
    """Print a command's summary; with ``--json PATH`` also write it there (atomically)."""
    from tandem.config import atomic_write_text

    text = json.dumps(summary, indent=2)
    print(text)
    if path:
        atomic_write_text(path, text + "\n")


def _train_scheduler(cmd) -> None:

    from tandem.scheduler.training import train_scheduler
    from tandem.util import git_commit

    check_fresh_run(
        cmd.out, ("model.safetensors", "metrics.csv"), cmd.resume, cmd.overwrite, ("resume", "normalization.json")
    )
    meta = {"command": command_line(), "git_commit": git_commit(), "seed": cmd.train.seed}
    print(f"trained scheduler: {train_scheduler(cmd, meta=meta)}")


def _reproduce(cmd) -> None:

    from tandem.results.reproduce import reproduce

    r = reproduce(cmd, command=command_line(quoted=True))
    if r["problems"] and not cmd.dry_run:
        raise SystemExit("tandem reproduce finished with problems:\n  " + "\n  ".join(r["problems"]))


def _report(cmd) -> None:
    from tandem.results.report import build_all

    try:
        print(f"wrote {build_all(cmd)}")
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None


def _robustness(cmd) -> None:

    from pathlib import Path

    from tandem.config import atomic_write_text
    from tandem.results.robustness import run_robustness

    md = run_robustness(cmd, command=command_line(quoted=True))
    if cmd.json:
        atomic_write_text(cmd.json, Path(md).with_suffix(".json").read_text())
    print(f"wrote {md}")


def _train_baseline(cmd) -> None:
    from tandem.baselines.train import train_baseline

    print(f"trained {cmd.name} ({cmd.objects} object(s)): {train_baseline(cmd)}")


def _ship_baseline(cmd) -> None:
    from tandem.baselines.ship import ship_baseline
    from tandem.eval.run import EvalArgs, evaluate

    def score(checkpoint: str) -> dict:
        ev = EvalArgs(
            method=cmd.name,
            objects=cmd.objects,
            episodes=cmd.episodes,
            seeds=cmd.seeds,
            skills=cmd.skills,
            checkpoint=checkpoint,
        )
        return evaluate(ev, progress=True)

    try:
        r = ship_baseline(cmd, evaluate=score)
    except FileNotFoundError as e:
        raise SystemExit(f"error: {e}") from None
    _print_json({k: v for k, v in r.items() if k != "per_seed"}, cmd.json)


def _collect_starts(cmd) -> None:

    from tandem.expert.starts import collect_starts

    print(f"wrote {collect_starts(cmd, command=command_line(quoted=True))}")


def _slot_summary(cmd) -> None:
    from tandem.results.slots import summarise

    summarise(cmd.folder)


def _stamp_checkpoints(cmd) -> None:
    from tandem.stamp_checkpoints import stamp_checkpoints

    for folder, what in stamp_checkpoints(cmd).items():
        print(f"{what}: {folder}")


TRAINING_COMMANDS = ("train-skill", "train-baseline", "train-scheduler")
"""Commands that run with torch's native kernels (tandem.numerics.release_torch); so does
``bench --train``, which times the training path as ``train-skill`` runs it."""


def native_torch(argv: list[str]) -> bool:
    """Whether the command line runs with torch's native kernels: a training command, or
    ``bench --train`` (which times the training path as ``train-skill`` runs it)."""
    sub = argv[0] if argv else ""
    train_bench = sub == "bench" and any(a == "--train" or a.startswith("--train=") for a in argv)
    return sub in TRAINING_COMMANDS or train_bench


def main(argv: list[str] | None = None) -> None:
    from tandem.baselines.ship import ShipBaselineArgs
    from tandem.baselines.train import TrainBaselineArgs
    from tandem.bench import BenchArgs
    from tandem.demo import DemoArgs
    from tandem.eval.run import EvalArgs
    from tandem.expert.generate import GenDemosArgs
    from tandem.expert.starts import CollectStartsArgs
    from tandem.results.report import ReportArgs
    from tandem.results.reproduce import ReproduceArgs
    from tandem.results.robustness import RobustnessArgs
    from tandem.results.slots import SlotSummaryArgs
    from tandem.scheduler.dagger import DaggerArgs
    from tandem.scheduler.training import TrainSchedulerArgs
    from tandem.skills.evaluate import EvalSkillArgs
    from tandem.skills.ship import ShipSkillArgs
    from tandem.skills.train_command import TrainSkillArgs, train_skill
    from tandem.stamp_checkpoints import StampCheckpointsArgs

    commands = {
        "scene": (SceneCmd, _scene),
        "view": (ViewCmd, _view),
        "bench": (BenchArgs, _bench),
        "demo": (DemoArgs, _demo),
        "train-skill": (TrainSkillArgs, train_skill),
        "eval-skill": (EvalSkillArgs, _eval_skill),
        "ship-skill": (ShipSkillArgs, _ship_skill),
        "gen-demos": (GenDemosArgs, _gen_demos),
        "inspect-demos": (InspectDemosCmd, _inspect_demos),
        "train-scheduler": (TrainSchedulerArgs, _train_scheduler),
        "dagger": (DaggerArgs, _dagger),
        "collect-starts": (CollectStartsArgs, _collect_starts),
        "eval": (EvalArgs, _eval),
        "plot-schedule": (PlotScheduleCmd, _plot_schedule),
        "plot-curves": (PlotCurvesCmd, _plot_curves),
        "robustness": (RobustnessArgs, _robustness),
        "reproduce": (ReproduceArgs, _reproduce),
        "report": (ReportArgs, _report),
        "slot-summary": (SlotSummaryArgs, _slot_summary),
        "train-baseline": (TrainBaselineArgs, _train_baseline),
        "ship-baseline": (ShipBaselineArgs, _ship_baseline),
        "stamp-checkpoints": (StampCheckpointsArgs, _stamp_checkpoints),
    }
    union = tyro.conf.OmitSubcommandPrefixes[
        Union[tuple(Annotated[cls, tyro.conf.subcommand(name)] for name, (cls, _) in commands.items())]  # noqa: UP007
    ]
    argv = sys.argv[1:] if argv is None else list(argv)
    set_invocation(argv)
    if argv and not argv[0].startswith("-") and argv[0] not in commands:
        _fail(f"unknown command {argv[0]!r}: accepted {', '.join(commands)}", 2)
    sub = argv[0] if argv and argv[0] in commands else ""
    if native_torch(argv):
        numerics.release_torch()  # native torch kernels for training (tandem.numerics)
    try:
        with one_line_parse_errors(f"tandem {sub}".strip()):
            cmd = tyro.cli(union, args=argv, prog="tandem")
    except UsageError as e:
        _fail(str(e), 2)
    _check_output_files(cmd, sub)
    _check_seeds(cmd)
    try:
        for cls, fn in commands.values():
            if isinstance(cmd, cls):
                fn(cmd)
                return
    except KeyboardInterrupt:
        _fail(
            f"tandem {sub} interrupted: what it wrote is kept (files are written whole); {GO_ON.get(sub, GO_ON[''])}",
            130,
        )
    except Exception as e:
        if isinstance(e, _user_errors()):
            _fail(str(e), 1)
        raise


FILE_OUT = ("gen-demos", "dagger", "collect-starts")
"""Commands whose --out is a data file (the training and shipping commands' is a folder,
``FOLDER_OUT``; demo's and the plots' a video or image file, ``VIDEO_OUT`` and ``IMAGE_OUT``)."""
RECORDS_IN = ("plot-schedule",)
"""Commands whose ``records`` is an input, not an output."""
VIDEO_OUT = {("demo", "out"), ("eval-skill", "video")}
"""Outputs that are an MP4 file (imageio-ffmpeg picks the format by the suffix)."""
IMAGE_OUT = {("plot-curves", "out"), ("scene", "plot")}
"""Outputs that are an image file (matplotlib picks the format by the suffix)."""
FOLDER_OUT = {
    ("eval", "video"),
    ("plot-schedule", "out"),
    ("robustness", "out"),
    ("report", "out"),
    ("reproduce", "root"),
    ("train-scheduler", "out"),
    ("ship-skill", "out"),
    ("ship-baseline", "out"),
    ("train-skill", "run_dir"),
    ("train-baseline", "run_dir"),
}
"""Outputs that are a folder."""


def _output_paths(cmd, sub: str) -> list[tuple[str, str, str]]:
    """(flag, path, kind) of each output the command was given: kind ``file``, ``video``,
    ``image`` or ``folder``."""
    names = ("json", "out") if sub in FILE_OUT else ("json",)
    names += () if sub in RECORDS_IN else ("records",)
    names += ("xml",) if sub == "scene" else ()
    found = [(n, "file") for n in names]
    found += [
        (n, kind)
        for kinds, kind in ((VIDEO_OUT, "video"), (IMAGE_OUT, "image"), (FOLDER_OUT, "folder"))
        for s, n in kinds
        if s == sub
    ]
    out = []
    for name, kind in found:
        value = getattr(cmd, name, None)
        if isinstance(value, str) and value:
            out.append((f"--{name.replace('_', '-')}", value, kind))
    return out


def _check_output_files(cmd, sub: str) -> None:
    """Refuse, before the command runs, an output it could write only after its work and then
    fail to: a file path that names a folder, a folder path that names a file, a path under a
    file or in a folder this user cannot write, a video or image with a suffix its writer does
    not know."""
    import os
    from pathlib import Path

    for flag, value, kind in _output_paths(cmd, sub):
        path = Path(value)
        if kind != "folder" and path.is_dir():
            _fail(f"{flag} {value!r} is a folder: accepted a file path", 2)
        if kind == "folder" and path.exists() and not path.is_dir():
            _fail(f"{flag} {value!r} is a file: accepted a folder path", 2)
        if kind == "video" and path.suffix.lower() != ".mp4":
            _fail(f"{flag} {value!r}: accepted a path ending in .mp4", 2)
        if kind == "image":
            from matplotlib.backend_bases import FigureCanvasBase

            known = sorted(FigureCanvasBase.get_supported_filetypes())
            if path.suffix.lower().lstrip(".") not in known:
                _fail(f"{flag} {value!r}: accepted a path ending in one of {', '.join('.' + k for k in known)}", 2)
        ancestor = (path if kind == "folder" else path.parent).absolute()
        while not ancestor.exists():
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            _fail(f"{flag} {value!r}: {str(ancestor)!r} is a file, not a folder: accepted a path in a folder", 2)
        if not os.access(ancestor, os.W_OK | os.X_OK):
            _fail(
                f"{flag} {value!r}: folder {str(ancestor)!r} is not writable: accepted a path in a writable folder", 2
            )


GO_ON = {
    **dict.fromkeys(
        ("train-skill", "train-scheduler", "train-baseline", "collect-starts"),
        "the same command with --resume goes on from its last checkpoint",
    ),
    **dict.fromkeys(("gen-demos", "dagger"), "the same command goes on from the episodes in its file"),
    "eval": "the same command with --resume goes on from its finished batches (kept with --json or --records)",
    "reproduce": "the same command goes on from its finished steps",
    "robustness": "the same command reuses the evaluations it finished",
    "": "run it again",
}
"""What to do after Ctrl-C, by command (``main``)."""


def _check_seeds(cmd, prefix: str = "--") -> None:
    """Refuse a seed outside 0 .. 2**32 - 1 anywhere in the command's arguments (``--seed``,
    ``--ppo.seed``, ``--train.seed``, ...): numpy's generators take no negative one and
    stable-baselines3's global seeding no larger one, and each would say so only as a traceback
    once the command had set up its work."""
    import dataclasses

    for f in dataclasses.fields(cmd):
        value = getattr(cmd, f.name, None)
        flag = prefix + f.name.replace("_", "-")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            _check_seeds(value, flag + ".")
        elif f.name.endswith("seed") and isinstance(value, int) and not isinstance(value, bool):
            if not 0 <= value < 2**32:
                _fail(f"{flag} = {value} is invalid: accepted an integer in 0 .. {2**32 - 1}", 2)


def _user_errors() -> tuple[type[Exception], ...]:
    """Errors that report bad input (a value, a file, a checkpoint), not a bug: one line each."""
    from tandem.checkpoint import CheckpointError
    from tandem.data.demos import DatasetError
    from tandem.expert.starts import NoStartsError
    from tandem.scheduler.training import TrainingError
    from tandem.skills.start_bank import StartBankError

    return (ConfigError, CheckpointError, DatasetError, StartBankError, TrainingError, NoStartsError, OSError)


def _fail(message: str, code: int) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


if __name__ == "__main__":
    main()
