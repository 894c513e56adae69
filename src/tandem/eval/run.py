"""``tandem eval``: a method through the executor on held-out (or validation) layouts: SR, CP, ED."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from tandem import numerics
from tandem.cli_errors import check_arg
from tandem.config import ConfigError, EnvConfig, atomic_write_text
from tandem.envs.perturb import PerturbConfig, check_boxes
from tandem.eval.methods import checkpoint_for, is_flat, make_flat, make_scheduler, names
from tandem.scheduler.configuration import SCHEDULER_DEMOS
from tandem.scheduler.policy import check_bin_inset
from tandem.skills import registry
from tandem.task.contracts import schedule_to_json
from tandem.task.executor import Executor
from tandem.task.layouts import resolve_layouts, task_layouts
from tandem.task.library import SkillLibrary
from tandem.task.metrics import pooled_outcomes, two_at_once
from tandem.task.spec import check_objects


@dataclass
class EvalArgs:
    """Evaluate a method on the bin task over several seeds of held-out layouts."""

    method: str = "expert"
    """Scheduler: see tandem.eval.methods (expert, expert-sequential, expert-single-arm, ...)."""
    objects: int = 1
    """Objects to put in the bin: 1 or 2."""
    layouts: str | None = None
    """Layout distribution (tandem.task.layouts.LAYOUTS): 1 object: default; 2 objects: mixed
    (the default: each box in any region) or sides (one box in each one-arm region)."""
    episodes: int = 100
    """Episodes (layouts) per seed."""
    seeds: int = 3
    """Seeds: first_seed, first_seed + 1, ...; each gives its own layouts and executor noise."""
    first_seed: int = 0
    """The first seed. Splits never share layouts, so validation seed 0 is not eval seed 0."""
    split: Literal["eval", "validation"] = "eval"
    """Layout stream: eval (held out: final numbers only) or validation (to iterate on)."""
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    """Box mass and friction scales, box-pose observation noise and a mid-episode shove
    (tandem.envs.perturb); the defaults perturb nothing."""
    num_envs: int = 100
    """Episodes simulated at once (each seed's layouts run in chunks of this many); the results
    do not depend on it: every episode's random streams are keyed by its layout's index."""
    skills: str = "checkpoints/skills"
    """Directory of the shipped skill checkpoints."""
    checkpoint: str | None = None
    """Checkpoint folder of a learned method: an RL baseline (hrl, rl-scratch; default
    checkpoints/baselines/<method>-<objects>obj) or a scheduler (ours, sequential, single-arm;
    default checkpoints/scheduler/<method>). A skill library whose library.json names its own
    checkpoint folders changes the default (checkpoints/skills_neighbour: scheduler_slots,
    baselines_slots)."""
    video: str | None = None
    """Directory: an MP4 and a schedule chart of the first episode of each seed go here."""
    records: str | None = None
    """Write every episode's schedule record (JSON lines) here."""
    json: str | None = None
    """Write the metrics here."""
    resume: bool = False
    """Go on from an interrupted run with the same settings: with --json or --records, each
    finished batch is kept in <that path>.parts/ until the run ends, and a resumed run reuses
    those instead of simulating them again (the results are the same: each episode depends only
    on its seed and layout index). Refused if the batches were made with other settings, skill
    or checkpoint files, code or machine; a batch filmed with --video runs again. Without
    --resume a run starts afresh."""
    bin_inset: float | None = None
    """A learned scheduler's bin targets on a slot library, m in from the outermost place a pad
    fits (``scheduler.policy.bin_goals``); None: as shipped, ``BIN_INSET`` (1 cm). 0 gives the
    decoding until session 41 (docs/results.md, *The bin target*). Recorded in the metrics when
    given."""
    jobs: int = 1
    """Worker processes, each running whole batches (``--num-envs`` episodes of a seed at a
    time), so that one batch's Python keeps a core busy while another's physics runs. The
    results are the same for any value. On 2 cores, 3 seeds of 100 episodes: --jobs 2 took
    0.85 of the time, 0.80 with --num-envs 50 (more batches to share)."""

    def __post_init__(self) -> None:
        if not isinstance(self.first_seed, int) or self.first_seed < 0:
            raise ConfigError(f"--first-seed {self.first_seed!r}: accepted an integer >= 0")
        check_arg(self.method in names(), "--method", self.method, ", ".join(names()))
        check_objects(self.objects, "--objects")
        resolve_layouts(self.layouts, self.objects)  # an unknown distribution is a bad value (exit 2)
        for flag, v in (
            ("--episodes", self.episodes),
            ("--seeds", self.seeds),
            ("--num-envs", self.num_envs),
            ("--jobs", self.jobs),
        ):
            check_arg(v >= 1, flag, v, ">= 1")
        check_bin_inset(self.bin_inset)
        if self.bin_inset is not None:
            check_arg(
                self.method in SCHEDULER_DEMOS,
                "--method",
                self.method,
                f"{', '.join(SCHEDULER_DEMOS)} with --bin-inset",
            )
        if self.resume and not (self.json or self.records):
            raise ConfigError("--resume: accepted with --json or --records (the batches are kept beside them)")


def evaluate(
    args: EvalArgs,
    library: SkillLibrary | None = None,
    progress: bool = True,
    progress_fn: Callable[[int], None] | None = None,
) -> dict:
    """SR, CP and ED over ``args.seeds`` seeds (the JSON of :func:`summarise`); a progress bar
    unless ``progress`` is False; ``progress_fn(n)``, if given, after every ``n`` episodes.

    With ``args.jobs`` > 1 the batches run in worker processes (:func:`_run_parallel`), which
    load ``args.skills`` themselves: ``library`` then only checks the method."""
    resolve_layouts(args.layouts, args.objects)  # checks --objects and --layouts
    if args.split not in ("eval", "validation"):
        raise ConfigError(f"--split {args.split!r}: accepted eval, validation")
    check_boxes(args.perturb, args.objects)
    if args.checkpoint is not None and not Path(args.checkpoint).is_dir():
        raise ConfigError(f"--checkpoint {args.checkpoint!r} is not a directory: accepted a checkpoint folder")
    flat = is_flat(args.method)
    if not flat:
        library = library or SkillLibrary.load(args.skills)
    _check_method(args, library)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    units = [(seed, start, n) for seed in seeds for start, n in chunks(args.episodes, args.num_envs)]
    checkpoint = checkpoint_for(args.method, args.objects, args.checkpoint, library)
    kept = BatchStore.open(args, checkpoint)
    bar = tqdm(
        total=args.episodes * args.seeds, desc=f"{args.method}, {args.objects} obj", unit="ep", disable=not progress
    )
    by_seed: dict[int, list] = {seed: [] for seed in seeds}

    def done(unit, results) -> None:
        by_seed[unit[0]].append((unit[1], results))
        bar.update(unit[2])
        if progress_fn is not None:
            progress_fn(unit[2])

    def finished(unit, results) -> None:
        if kept is not None:
            kept.save(unit, results)
        done(unit, results)

    todo = []
    for unit in units:
        # A seed's first batch is filmed (--video) as it runs: with a video asked for, it runs again.
        again = kept.load(unit) if kept is not None and not (args.video and unit[1] == 0) else None
        if again is None:
            todo.append(unit)
        else:
            done(unit, again)
    if args.jobs == 1:
        for unit in todo:
            finished(unit, run_unit(args, library, *unit))
    else:
        _run_parallel(args, todo, finished)
    bar.close()
    per_seed = []
    records = []
    for seed in seeds:
        results = [r for _, part in sorted(by_seed[seed], key=lambda x: x[0]) for r in part]
        per_seed.append({"seed": seed, **episode_metrics(results)})
        for i, r in enumerate(results):
            records.append(
                {
                    "seed": seed,
                    "layout": i,
                    "success": r.success,
                    "cp": r.cp,
                    "ed": r.ed,
                    "fault": r.fault,
                    "schedule": schedule_to_json(r.schedule),
                }
            )
    result = summarise(args, per_seed, checkpoint)
    result["skill_outcomes"] = record_outcomes(records)
    if args.records:
        Path(args.records).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.records, "".join(json.dumps(r) + "\n" for r in records))
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    if kept is not None:
        kept.clear()
    return result


class BatchStore:
    """The finished batches of one evaluation, kept in ``<--json or --records>.parts/`` so that
    ``--resume`` can go on from them: one JSON file per batch (its episodes' results, no
    decisions or low-level observations, which evaluation does not keep), and the settings
    that made them (a resume with other settings is refused)."""

    IGNORED = ("json", "records", "resume", "jobs", "video")
    """Settings a batch's results do not depend on."""

    def __init__(self, folder: Path, settings: dict):
        self.folder, self.settings = folder, settings

    @staticmethod
    def settings_of(args: EvalArgs, checkpoint: str | None) -> dict:
        """What a batch's results depend on: the arguments but ``IGNORED``, and ``inputs``: the
        contents of the skill library and of the ``checkpoint`` the method loads
        (:func:`~tandem.util.folder_digest`), the code (:func:`~tandem.util.code_version`) and the machine
        (:func:`~tandem.numerics.environment`), so that batches made by other weights, code or
        floats are never mixed with this run's."""
        from tandem.util import code_version, folder_digest

        settings = {k: v for k, v in dataclasses.asdict(args).items() if k not in BatchStore.IGNORED}
        settings["inputs"] = {
            "skills": None if is_flat(args.method) else folder_digest(args.skills),
            "checkpoint": None if checkpoint is None else folder_digest(checkpoint),
            "code": code_version(),
            "environment": numerics.environment(),
        }
        return json.loads(json.dumps(settings))

    @classmethod
    def open(cls, args: EvalArgs, checkpoint: str | None = None) -> BatchStore | None:
        """The run's store (None without --json and --records): emptied unless --resume, and
        then refused if its batches were made with other settings (:meth:`settings_of`;
        ``checkpoint``: the one the method loads)."""
        import shutil

        target = args.json or args.records
        if not target:
            return None
        folder = Path(target).with_name(Path(target).name + ".parts")
        if folder.exists() and not folder.is_dir():
            raise ConfigError(
                f"{str(folder)!r} is a file: it is where this run keeps its finished batches; accepted "
                "nothing there, or a folder of an earlier run's batches"
            )
        settings = cls.settings_of(args, checkpoint)
        if args.resume and folder.is_dir():
            try:
                made = json.loads((folder / "settings.json").read_text())
            except (OSError, ValueError):
                made = None
            if not isinstance(made, dict):
                raise ConfigError(
                    f"--resume: {str(folder / 'settings.json')!r} is missing or unreadable, so its batches "
                    "cannot be told apart from another run's: run again without --resume"
                )
            if made != settings:
                changed = [k for k in sorted(set(settings) | set(made)) if made.get(k) != settings.get(k)]
                if "inputs" in changed and "inputs" not in made:
                    changed[changed.index("inputs")] = (
                        "the inputs, which its settings.json (an older one) does not record"
                    )
                elif "inputs" in changed:
                    now, then = settings["inputs"], made.get("inputs") or {}
                    what = {"skills": "the skill library's files", "checkpoint": "the checkpoint's files"}
                    what |= {
                        "code": "the code (its commit or uncommitted changes)",
                        "environment": "the machine or packages",
                    }
                    changed.remove("inputs")
                    changed += [what[k] for k in what if now.get(k) != then.get(k)]
                raise ConfigError(
                    f"--resume: {str(folder)!r} holds batches made otherwise (changed: {', '.join(changed)}): "
                    "resume with the same settings, or run again without --resume"
                )
            return cls(folder, settings)
        if args.resume:
            print(f"--resume: no batches kept at {str(folder)!r}: starting afresh", file=sys.stderr)
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        atomic_write_text(folder / "settings.json", json.dumps(settings, indent=1) + "\n")
        return cls(folder, settings)

    def _path(self, unit: tuple[int, int, int]) -> Path:
        seed, start, n = unit
        return self.folder / f"seed{seed}_from{start}_n{n}.json"

    def save(self, unit: tuple[int, int, int], results: list) -> None:
        rows = [
            {
                "success": bool(r.success),
                "cp": float(r.cp),
                "ed": float(r.ed),
                "fault": bool(r.fault),
                "max_stage": [int(s) for s in r.max_stage],
                "start_stage": [int(s) for s in r.start_stage],
                "schedule": schedule_to_json(r.schedule),
            }
            for r in results
        ]
        atomic_write_text(self._path(unit), json.dumps(rows) + "\n")

    def load(self, unit: tuple[int, int, int]) -> list | None:
        """The batch's results, or None if it is not kept (or its file is unreadable or holds
        another number of episodes: run again)."""
        from tandem.task.contracts import EpisodeResult, schedule_from_json

        try:
            rows = json.loads(self._path(unit).read_text())
            if not isinstance(rows, list) or len(rows) != unit[2]:
                return None  # not this batch's episodes: run it again
            return [
                EpisodeResult(
                    success=r["success"],
                    cp=r["cp"],
                    ed=r["ed"],
                    fault=r["fault"],
                    max_stage=tuple(r["max_stage"]),
                    start_stage=tuple(r["start_stage"]),
                    schedule=schedule_from_json(r["schedule"]),
                )
                for r in rows
            ]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def clear(self) -> None:
        import shutil

        shutil.rmtree(self.folder, ignore_errors=True)


def chunks(episodes: int, num_envs: int) -> list[tuple[int, int]]:
    """(first episode, count) of each batch a seed's ``episodes`` run in, ``num_envs`` at a time."""
    return [(start, min(num_envs, episodes - start)) for start in range(0, episodes, num_envs)]


def _check_method(args: EvalArgs, library: SkillLibrary | None) -> None:
    """Make the method once, so that a bad checkpoint (or one given to a method that takes
    none) is refused before any episode runs and before the progress bar."""
    scene = dataclasses.replace(EnvConfig().scene, n_boxes=args.objects)
    if is_flat(args.method):
        make_flat(
            args.method,
            scene,
            1,
            seed=1000 + args.first_seed,
            checkpoint=args.checkpoint,
            perturb=args.perturb,
            first_episode=0,
        )
    else:
        make_scheduler(args.method, scene, seed=1000 + args.first_seed, checkpoint=args.checkpoint, library=library)


def run_unit(args: EvalArgs, library: SkillLibrary | None, seed: int, start: int, n: int) -> list:
    """Episodes ``start`` .. ``start + n - 1`` of ``seed``'s stream, simulated at once (the
    first one filmed with ``--video`` when ``start`` is 0); their :class:`EpisodeResult` s."""
    layouts = resolve_layouts(args.layouts, args.objects)
    if is_flat(args.method):
        # Not hierarchical: the method's own rollout on the same layouts (no schedule).
        scene = dataclasses.replace(EnvConfig().scene, n_boxes=args.objects)
        ex = make_flat(
            args.method,
            scene,
            n,
            seed=1000 + seed,
            checkpoint=args.checkpoint,
            perturb=args.perturb,
            first_episode=start,
        )
        lays = task_layouts(ex.scene, args.split, seed, start, n, layouts)
        hook, frames = _video_hook(args, ex) if start == 0 else (None, None)
        results = ex.run(lays, on_step=hook)
    else:
        ex = Executor(library, args.objects, num_envs=n, seed=1000 + seed, perturb=args.perturb, first_episode=start)
        lays = task_layouts(ex.scene, args.split, seed, start, n, layouts)
        scheduler = make_scheduler(
            args.method,
            ex.scene,
            seed=1000 + seed,
            checkpoint=args.checkpoint,
            library=library,
            first_episode=start,
            bin_inset=args.bin_inset,
        )
        hook, frames = _video_hook(args, ex) if start == 0 else (None, None)
        results = ex.run(scheduler, lays, on_step=hook, on_begin=hook)
    if frames:
        _write_video(args, seed, frames, results[0], ex)
    return results


_libraries: dict[str, SkillLibrary] = {}
"""A worker process's skill libraries, each loaded once."""


def _library(args: EvalArgs) -> SkillLibrary | None:
    if is_flat(args.method):
        return None
    if args.skills not in _libraries:
        _libraries[args.skills] = SkillLibrary.load(args.skills)
    library = _libraries[args.skills]
    registry.set_optional(library.optional)  # the vocabulary is the library's, as its load set it
    return library


def _worker_unit(task: tuple) -> tuple[tuple[int, int, int], list]:
    args, seed, start, n = task
    return (seed, start, n), run_unit(args, _library(args), seed, start, n)


def _worker_evaluate(task: tuple) -> tuple[object, dict]:
    key, args = task
    return key, evaluate(dataclasses.replace(args, jobs=1), _library(args), progress=False)


@contextmanager
def _workers(jobs: int) -> Iterator:
    """A pool of ``jobs`` worker processes, spawned: each imports tandem, so it runs with its
    numeric pins. On an error or Ctrl-C the workers are terminated, so queued work does not
    run on. Each steps its physics on a thread per core, as one process does: on 2 cores, two
    workers with two threads each ran 3 seeds of ``sides`` (ours) in 59.6 s, with one thread
    each in 75.3 s, and one process in 70.2 s (the thread count does not change a result)."""
    pool = multiprocessing.get_context("spawn").Pool(jobs)
    try:
        yield pool
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def _run_parallel(args: EvalArgs, units: list[tuple[int, int, int]], done: Callable) -> None:
    """:func:`run_unit` of every (seed, first episode, count) unit in ``args.jobs`` workers
    (:func:`_workers`; each loads the skill library once); ``done(unit, results)`` as each ends."""
    with _workers(args.jobs) as pool:
        for unit, results in pool.imap_unordered(_worker_unit, [(args, *unit) for unit in units]):
            done(unit, results)


def evaluate_many(runs: dict, jobs: int) -> Iterator[tuple[object, dict]]:
    """:func:`evaluate` of each ``EvalArgs`` of ``runs`` (key -> args), ``jobs`` at a time in
    worker processes (:func:`_workers`); yields (key, result) as each one ends."""
    with _workers(jobs) as pool:
        yield from pool.imap_unordered(_worker_evaluate, list(runs.items()))


def episode_metrics(results: list) -> dict:
    """SR, CP and ED (means over the episodes), the share of time with two skills at once
    (:func:`_two_at_once`, mean) and the count of physics faults of a list of episode results."""
    one_arm = registry.one_arm()
    return {
        "sr": float(np.mean([r.success for r in results])),
        "cp": float(np.mean([r.cp for r in results])),
        "ed": float(np.mean([r.ed for r in results])),
        "two_at_once": float(np.mean([_two_at_once(r, one_arm) for r in results])) if results else 0.0,
        "faults": int(sum(r.fault for r in results)),
    }


def record_outcomes(records: list[dict]) -> dict[str, dict[str, int]]:
    """How every learned skill run of episode ``records`` (``--records`` lines) ended:
    {skill: {outcome: runs}} (:func:`~tandem.task.metrics.pooled_outcomes`, a bimanual run
    once; empty for a flat method: no schedule)."""
    lanes = (
        [[(s["skill"], s["start"], s.get("outcome", "unrecorded")) for s in lane] for lane in r["schedule"] or [[], []]]
        for r in records
    )
    return pooled_outcomes(lanes, registry.bimanual(), registry.scripted())


def _two_at_once(r, one_arm: set[str]) -> float:
    """:func:`~tandem.task.metrics.two_at_once` of an episode (0 for a flat method: no schedule)."""
    lanes = [[(s.skill, s.start, s.end) for s in lane] for lane in (r.schedule or [[], []])]
    return two_at_once(lanes, r.ed, one_arm)


STD = "population"
"""The spread reported beside each mean: the population standard deviation over seeds
(numpy's default, ddof = 0; with 3 seeds it is sqrt(2/3) of the sample std, ddof = 1)."""


def summarise(args: EvalArgs, per_seed: list[dict], checkpoint: str | None = None) -> dict:
    """Mean and population standard deviation (:data:`STD`) over seeds of each seed's SR and CP
    (fractions) and ED (s), which are means over that seed's episodes, and the share of episode
    time with two skills at once (``two_at_once``, :func:`~tandem.task.metrics.two_at_once`;
    0 for a method without a schedule); with the first seed, the
    perturbation (all fields; ``perturbation`` its short label), the physics faults, the skill
    library and ``checkpoint``, the one the method loaded (:func:`~tandem.eval.methods.checkpoint_for`).
    (:func:`evaluate` adds ``skill_outcomes``, :func:`record_outcomes`: how the skill runs of
    all seeds ended.)"""

    def stat(key):
        v = np.array([p[key] for p in per_seed])
        return {"mean": float(v.mean()), "std": float(v.std(ddof=0))}

    decoding = {} if args.bin_inset is None else {"bin_inset": args.bin_inset}
    return {
        "method": args.method,
        "objects": args.objects,
        "layouts": resolve_layouts(args.layouts, args.objects),
        "split": args.split,
        "episodes": args.episodes,
        "seeds": args.seeds,
        "first_seed": args.first_seed,
        "perturbation": args.perturb.describe(),
        "perturb": args.perturb.to_dict(),
        "skills": None if is_flat(args.method) else args.skills,
        "checkpoint": checkpoint,
        **decoding,
        "sr": stat("sr"),
        "cp": stat("cp"),
        "ed": stat("ed"),
        "two_at_once": stat("two_at_once"),
        "faults": int(sum(p.get("faults", 0) for p in per_seed)),
        "std": STD,
        "environment": numerics.environment(),
        "per_seed": per_seed,
    }


def video_stem(args: EvalArgs, seed: int) -> str:
    """File stem of a seed's video and chart: METHOD_objK[_LAYOUTS][_validation]_seedS (the
    default layouts and the eval split add nothing)."""
    stem = f"{args.method}_obj{args.objects}"
    layouts = resolve_layouts(args.layouts, args.objects)
    if layouts != resolve_layouts(None, args.objects):
        stem += f"_{layouts}"
    if args.split != "eval":
        stem += f"_{args.split}"
    return f"{stem}_seed{seed}"


def _video_hook(args: EvalArgs, ex: Executor):
    if not args.video:
        return None, None
    from tandem.sim.render import SimRenderer

    renderer = SimRenderer(ex.env.backend, 0)
    frames: list = []

    def hook(_ex):
        frames.append(renderer.frame())

    return hook, frames  # the hook films after every step (and, as on_begin, the reset state)


def _write_video(args: EvalArgs, seed: int, frames, result, ex: Executor) -> None:
    from tandem.sim.render import write_video
    from tandem.viz.gantt import plot_schedule

    out = Path(args.video)
    stem = video_stem(args, seed)
    write_video(out / f"{stem}.mp4", frames, fps=ex.cfg.policy_hz)
    layouts = resolve_layouts(args.layouts, args.objects)
    plot_schedule(
        result.schedule,
        out / f"{stem}.png",
        title=f"{args.method}, {args.objects} object(s) ({layouts} layouts), seed {seed}: "
        f"{'success' if result.success else 'failure'}, {result.ed:.1f} s",
        time_limit=ex.time_limit,
    )


RECORD_KEYS = ("seed", "layout", "success", "cp", "ed", "schedule")
"""What every episode record of ``tandem eval --records`` holds."""


def read_records(path: str | Path, keys: tuple[str, ...] = RECORD_KEYS) -> list[dict]:
    """The episode records of a ``tandem eval --records`` file; a :class:`ConfigError` names the
    file and line of one that lacks a key of ``keys`` (what the reader uses) or is not JSON."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"records file {str(path)!r} is a folder: accepted a `tandem eval --records FILE` file")
    if not path.is_file():
        raise ConfigError(f"records file {str(path)!r} does not exist: write one with `tandem eval --records FILE`")
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise ConfigError(f"records file {str(path)!r} is not text (JSON lines from `tandem eval --records`)") from None
    out = []
    for i, line in enumerate(lines, 1):
        try:
            r = json.loads(line)
        except json.JSONDecodeError as e:
            raise ConfigError(f"records file {str(path)!r}, line {i}: not JSON ({e.msg})") from None
        missing = [k for k in keys if not isinstance(r, dict) or k not in r]
        if missing:
            raise ConfigError(f"records file {str(path)!r}, line {i}: not an episode record (no {', '.join(missing)})")
        out.append(r)
    return out
