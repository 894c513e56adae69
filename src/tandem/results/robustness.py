"""``tandem robustness``: ours, sequential and the expert under each perturbation, beside nominal.

Each (method, objects, condition) is one ``tandem eval`` with that condition's
:class:`~tandem.envs.perturb.PerturbConfig` (:data:`PERTURBATIONS`, the one place the
conditions are defined), written to ``<out>/robustness/<method>_<K>obj_<condition>.json``. A
rerun keeps every JSON whose settings (method, objects, episodes, seeds, first seed,
perturbation) match and that the same code produced (its ``commit``, written beside the
metrics) and evaluates the rest, so an interrupted run resumes, and a run at another commit
(or on a changed tree) evaluates everything again: the table names one commit. The table,
``<out>/robustness.md`` and ``.json``, is rebuilt from those JSONs here and by ``tandem report``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from tandem.config import ConfigError, atomic_write_text
from tandem.envs.perturb import PerturbConfig
from tandem.results.table import METRIC_LABELS, METRICS, OBJECTS, PERCENT, format_stat, method_key, runs_summary

PERTURBATIONS: dict[str, PerturbConfig] = {
    "nominal": PerturbConfig(),
    "mass": PerturbConfig(mass_scale=1.5),
    "friction": PerturbConfig(friction_scale=0.7),
    "pose-noise": PerturbConfig(pose_noise_pos=0.01, pose_noise_yaw=0.05),
    "shove": PerturbConfig(shove_speed=1.0, shove_time=2.0),
}
"""Condition name -> perturbation. Boxes 50 % heavier (0.75-2.25 kg); every contact's friction
x0.7; observed box poses off by 1 cm per axis and 0.05 rad (std, fresh every policy step); box 0
set sliding at 1 m/s in a random horizontal direction 2 s into the episode (a resting box slides
4-7 cm; 0.3 m/s moves it 5 mm)."""
METHODS = ("expert", "ours", "sequential")
"""Methods evaluated under each perturbation."""


@dataclass
class RobustnessArgs:
    """Evaluate ours, sequential and the expert under each perturbation -> <out>/robustness/, robustness.md."""

    methods: tuple[str, ...] = METHODS
    """Methods to evaluate (any of tandem eval's)."""
    conditions: tuple[str, ...] = tuple(PERTURBATIONS)
    """Conditions to evaluate: nominal, mass (x1.5), friction (x0.7), pose-noise (1 cm, 0.05 rad),
    shove (1 m/s at 2 s)."""
    objects: tuple[int, ...] = OBJECTS
    """Object counts."""
    episodes: int = 100
    """Episodes (layouts) per seed."""
    seeds: int = 3
    """Seeds of the held-out evaluation split, from --first-seed."""
    first_seed: int = 0
    """First seed (0: the layouts of Table 1)."""
    num_envs: int = 100
    skills: str = "checkpoints/skills"
    """Directory of the shipped skill checkpoints."""
    out: str = "results"
    """Results directory: writes robustness/*.json, robustness.md and robustness.json."""
    json: str | None = None
    """Also write the table's rows (robustness.json) here."""
    jobs: int = 1
    """Evaluations run at once, in worker processes (``tandem.eval.run.evaluate_many``). The
    results do not depend on it."""

    def __post_init__(self) -> None:
        bad = [c for c in self.conditions if c not in PERTURBATIONS]
        if bad or not self.conditions:
            raise ConfigError(
                f"--conditions {list(self.conditions)!r}: accepted a non-empty subset of {list(PERTURBATIONS)}"
            )
        from tandem.eval.methods import names

        if not self.methods or any(m not in names() for m in self.methods):
            raise ConfigError(f"--methods {list(self.methods)!r}: accepted one or more of {names()}")
        bad_k = [k for k in self.objects if k not in OBJECTS]
        if bad_k or not self.objects:
            raise ConfigError(f"--objects {list(self.objects)!r}: accepted a non-empty subset of {list(OBJECTS)}")
        for flag, v, lo in (
            ("--episodes", self.episodes, 1),
            ("--seeds", self.seeds, 1),
            ("--num-envs", self.num_envs, 1),
            ("--jobs", self.jobs, 1),
        ):
            if v < lo:
                raise ConfigError(f"{flag} {v}: accepted an integer >= {lo}")
        if self.first_seed < 0:
            raise ConfigError(f"--first-seed {self.first_seed}: accepted an integer >= 0")


def result_path(out: str | Path, method: str, objects: int, condition: str) -> Path:
    return Path(out) / "robustness" / f"{method}_{objects}obj_{condition}.json"


def _matches(path: Path, args: RobustnessArgs, method: str, objects: int, condition: str, commit: str) -> bool:
    """Whether ``path`` holds this evaluation already (same method, objects, layouts,
    perturbation and skill library, produced at ``commit``; a tree with uncommitted changes
    never matches). The library also sets which checkpoint a learned method loads (its
    ``library.json``), so a result made with another library is evaluated again."""
    try:
        row = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    want = {
        "method": method,
        "objects": objects,
        "episodes": args.episodes,
        "seeds": args.seeds,
        "first_seed": args.first_seed,
        "perturb": PERTURBATIONS[condition].to_dict(),
        "skills": args.skills,
        "commit": commit,
    }
    return not commit.endswith("+dirty") and all(row.get(k) == v for k, v in want.items())


def _eval_args(args: RobustnessArgs, method: str, objects: int, condition: str):
    from tandem.eval.run import EvalArgs

    return EvalArgs(
        method=method,
        objects=objects,
        episodes=args.episodes,
        seeds=args.seeds,
        first_seed=args.first_seed,
        perturb=PERTURBATIONS[condition],
        num_envs=args.num_envs,
        skills=args.skills,
    )


def run_robustness(args: RobustnessArgs, command: str, commit: str | None = None, progress: bool = True) -> Path:
    """Evaluate every (method, objects, condition) not done yet (``args.jobs`` at a time); write
    the table; return its .md path."""
    from tandem.eval import run
    from tandem.eval.methods import is_flat
    from tandem.task.library import SkillLibrary
    from tandem.util import git_commit

    commit = commit or git_commit()
    jobs = [(m, k, c) for m in args.methods for k in args.objects for c in args.conditions]
    todo = [j for j in jobs if not _matches(result_path(args.out, *j), args, *j, commit)]
    # Episode-objects as the unit, so the bar's ETA weighs a 20 s two-object episode twice.
    bar = tqdm(total=sum(args.episodes * args.seeds * k for _, k, _ in todo), unit="ep-obj", disable=not progress)

    def save(job: tuple[str, int, str], row: dict) -> None:
        atomic_write_text(result_path(args.out, *job), json.dumps(row | {"commit": commit}, indent=2) + "\n")

    if args.jobs == 1:
        library = None
        for i, (method, k, condition) in enumerate(todo, 1):
            bar.set_description(f"robustness [{i}/{len(todo)}] {method} {k} obj {condition}")
            if library is None and not is_flat(method):
                library = SkillLibrary.load(args.skills)
            ev = _eval_args(args, method, k, condition)
            save((method, k, condition), run.evaluate(ev, library, False, lambda n, k=k: bar.update(n * k)))
    else:
        bar.set_description(f"robustness, {args.jobs} at a time")
        units = {job: _eval_args(args, *job) for job in todo}
        for job, row in run.evaluate_many(units, args.jobs):
            bar.update(args.episodes * args.seeds * job[1])
            save(job, row)
    bar.close()
    done = [result_path(args.out, *j) for j in jobs]
    rows = [json.loads(p.read_text()) for p in done]
    return write_robustness(rows, args.out, command, commit)["md"]


# ---------------------------------------------------------------------------------------------
# The table
# ---------------------------------------------------------------------------------------------


def condition_of(row: dict) -> str:
    """The :data:`PERTURBATIONS` name of an eval row's perturbation, else its own label."""
    for name, cfg in PERTURBATIONS.items():
        if row.get("perturb") == cfg.to_dict():
            return name
    return row.get("perturbation") or PerturbConfig(**row.get("perturb", {})).describe()


def _condition_key(name: str) -> tuple[int, str]:
    names = list(PERTURBATIONS)
    return (names.index(name), "") if name in names else (len(names), name)


def load_robustness_dir(path: str | Path) -> list[dict]:
    """The eval rows in ``path`` (``tandem eval --json`` files with ``perturb``), each with
    ``condition`` added, sorted by method, condition and objects."""
    rows, seen = [], {}
    for p in sorted(Path(path).glob("*.json")):
        try:
            row = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{p}: not JSON ({e})") from None
        missing = [k for k in ("method", "objects", "perturb", *METRICS) if k not in row]
        if missing:
            raise ValueError(f"{p}: not a `tandem eval --json` row with a perturbation, it lacks {missing}")
        row["condition"] = condition_of(row)
        key = (row["method"], row["objects"], row["condition"])
        if key in seen:
            raise ValueError(f"{p} and {seen[key]} both hold {key[0]}, {key[1]} object(s), {key[2]}")
        seen[key] = p
        rows.append(row)
    return _in_table_order(rows)


def _in_table_order(rows: list[dict]) -> list[dict]:
    """``rows`` sorted by method (Table 1's order), condition (``PERTURBATIONS``'), then objects."""
    return sorted(rows, key=lambda r: (method_key(r["method"]), _condition_key(r["condition"]), r["objects"]))


def _label(condition: str) -> str:
    if condition not in PERTURBATIONS or condition == "nominal":
        return condition
    return f"{condition} ({PERTURBATIONS[condition].describe()})"


def _objects(rows: list[dict]) -> list[int]:
    return [k for k in OBJECTS if any(r["objects"] == k for r in rows)]


def robustness_grid(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Header and cells: a line per (method, condition), SR, CP and ED for 1 and 2 objects."""
    header = ["method", "condition"]
    for k in _objects(rows):
        header += [f"{k} obj {METRIC_LABELS[m]}" for m in METRICS]
    cells: dict[tuple[str, str], dict[int, dict]] = {}
    for r in rows:
        cells.setdefault((r["method"], r["condition"]), {})[r["objects"]] = r
    body = []
    for (method, condition), by_k in sorted(
        cells.items(), key=lambda kv: (method_key(kv[0][0]), _condition_key(kv[0][1]))
    ):
        line = [method, _label(condition)]
        for k in _objects(rows):
            r = by_k.get(k)
            line += [format_stat(r[m] if r else None, PERCENT[m]) for m in METRICS]
        body.append(line)
    return header, body


def sr_grid(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The short table: a line per condition, SR (%) of each method for 1 and 2 objects."""
    methods = sorted({r["method"] for r in rows}, key=method_key)
    conditions = sorted({r["condition"] for r in rows}, key=_condition_key)
    by = {(r["method"], r["objects"], r["condition"]): r for r in rows}
    header = ["condition"] + [f"{m} {k} obj" for k in _objects(rows) for m in methods]
    body = []
    for c in conditions:
        line = [_label(c)]
        for k in _objects(rows):
            for m in methods:
                r = by.get((m, k, c))
                line.append(format_stat(r["sr"] if r else None, True))
        body.append(line)
    return header, body


def _md(header: list[str], body: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(c) + " |" for c in body),
    ]


def render_markdown(rows: list[dict], command: str, commit: str) -> str:
    lines = [
        "# Robustness: ours, sequential and the expert under perturbations",
        "",
        f"Produced by `{command}` at commit `{commit}`; {runs_summary(rows)} of the held-out "
        "evaluation layouts (the same layouts under every condition), mean ± std over seeds. "
        "Physics perturbations change the simulation; pose noise changes only what the methods "
        "observe, the metrics read the true state (`tandem.envs.perturb`).",
        "",
        "Success rate (%):",
        "",
        *_md(*sr_grid(rows)),
        "",
        "SR and CP in percent, ED in seconds:",
        "",
        *_md(*robustness_grid(rows)),
        "",
    ]
    return "\n".join(lines)


def write_robustness(rows: list[dict], out_dir: str | Path, command: str, commit: str) -> dict[str, Path]:
    """``robustness.md`` and ``robustness.json`` (command, commit, rows) in ``out_dir``, atomically."""
    out = Path(out_dir)
    for r in rows:
        r.setdefault("condition", condition_of(r))
    rows = _in_table_order(rows)  # one order, whether a run or the report's rebuild wrote them
    paths = {"md": out / "robustness.md", "json": out / "robustness.json"}
    atomic_write_text(paths["md"], render_markdown(rows, command, commit))
    record = {"command": command, "git_commit": commit, "rows": rows}
    atomic_write_text(paths["json"], json.dumps(record, indent=2) + "\n")
    return paths


def rebuild(out_dir: str | Path) -> dict[str, Path] | None:
    """Rebuild the table from ``out_dir/robustness/*.json`` under the command and commit that
    ``robustness.json`` recorded (None when there are no robustness results)."""
    out = Path(out_dir)
    rows = load_robustness_dir(out / "robustness") if (out / "robustness").is_dir() else []
    if not rows:
        return None
    recorded = {}
    if (out / "robustness.json").is_file():
        try:
            recorded = json.loads((out / "robustness.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            recorded = {}
        if not isinstance(recorded, dict):  # only its command and commit are read: rebuilt below
            recorded = {}
    from tandem.util import git_commit

    command = recorded.get("command") or " ".join(["tandem", *sys.argv[1:]])
    return write_robustness(rows, out, command, recorded.get("git_commit") or git_commit())
