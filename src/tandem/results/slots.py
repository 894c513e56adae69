"""``tandem slot-summary``: the staging-slot task's held-out table (issue 15) from the eval
JSONs and records in a folder.

    tandem slot-summary results/issue15

writes <folder>/summary.md and summary.json: per task (1 object; 2 objects, sides; 2 objects,
mixed) and method, SR / CP / ED / two skills at once (mean +- population std over seeds),
the ED ratios on the same layouts (those of the acceptance, each parallel method against its
sequential counterpart, and as a reference the parallel expert against the learned sequential
planner: ``PAIRS``), the ED ratio over the layouts both solved, and, for every method, how
often two pushes ran at once with both goals at one staging slot (issue 15, item 6); then
where each method's episode time goes (:func:`tandem.task.metrics.time_budget`), how much
of a sequential schedule's time pairing could save at most (:func:`pairable`), and how often
each skill moved an idle box by more than 2 cm (:func:`idle_box_moves`, records that have
``Segment.others_moved``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from tandem.config import ConfigError, SceneConfig, atomic_write_text
from tandem.eval.run import read_records, record_outcomes
from tandem.skills import registry
from tandem.task.metrics import ACTIVITIES, time_budget

TASKS = [("2obj_sides", "2 objects, sides"), ("2obj_mixed", "2 objects, mixed"), ("1obj", "1 object")]
METHODS = ["expert", "expert-sequential", "ours", "sequential", "single-arm", "hrl"]
PAIRS = [("expert", "expert-sequential"), ("ours", "sequential"), ("expert", "sequential")]
"""Ratios reported: each parallel schedule against its sequential counterpart, and the parallel
expert against the learned sequential planner (what ours would read if it imitated its expert
exactly: the learned planners can beat their experts, and the sequential one does by more)."""
SEQUENTIAL = {s for _, s in PAIRS}
SLOTS = SceneConfig().staging_slots


def _slot(omega: list[float]) -> int:
    d = [(omega[0] - x) ** 2 + (omega[1] - y) ** 2 for x, y in SLOTS]
    return d.index(min(d))


def same_slot_pushes(records: list[dict]) -> tuple[int, int]:
    """(push pairs that overlapped in time on the two arms, those with both goals at one slot)."""
    pairs = same = 0
    for r in records:
        left, right = r["schedule"]
        for a in left:
            for b in right:
                if a["skill"] == b["skill"] == "push" and a["start"] < b["end"] and b["start"] < a["end"]:
                    pairs += 1
                    same += _slot(a["omega"]) == _slot(b["omega"])
    return pairs, same


DISPLACED = 0.02
"""An idle box moved more than this (m) during a skill's run was displaced (item 3)."""


def idle_box_moves(records: list[dict]) -> dict[str, dict[str, float | int]]:
    """Per learned skill: its runs with an idle box on the table (``Segment.others_moved`` not
    None; a bimanual run counted once, on the left lane) and the share of them that moved it
    more than ``DISPLACED``; ``all`` over every skill. Empty for records made before the field."""
    runs: dict[str, list[float]] = {}
    for r in records:
        for lane, segments in enumerate(r["schedule"]):
            for s in segments:
                moved = s.get("others_moved")
                if moved is None or (lane == 1 and registry.entry(s["skill"]).bimanual):
                    continue
                runs.setdefault(s["skill"], []).append(moved)
                runs.setdefault("all", []).append(moved)
    return {k: {"runs": len(v), "displaced_share": float(np.mean(np.asarray(v) > DISPLACED))} for k, v in runs.items()}


def both_solved_ratio(par: list[dict], seq: list[dict]) -> tuple[int, float | None]:
    by = {(r["seed"], r["layout"]): r for r in seq}
    both = [
        (r["ed"], by[(r["seed"], r["layout"])]["ed"])
        for r in par
        if r["success"] and by.get((r["seed"], r["layout"]), {}).get("success")
    ]
    if not both:
        return 0, None
    return len(both), sum(a for a, _ in both) / sum(b for _, b in both)


BOOTSTRAP = 2000
"""Resamples of the layouts for an ED ratio's confidence interval (:func:`ratio_interval`)."""


def ratio_interval(par: list[dict], seq: list[dict], level: float = 0.95) -> tuple[float, float]:
    """A paired bootstrap interval of mean ED(par) / mean ED(seq): the (seed, layout) episodes
    both ran are resampled with replacement, :data:`BOOTSTRAP` times (a fixed seed, so the
    summary is reproducible), and the central ``level`` of the ratios is returned: how far the
    ratio moves with the layouts drawn."""
    by = {(r["seed"], r["layout"]): r["ed"] for r in seq}
    pairs = np.array([(r["ed"], by[(r["seed"], r["layout"])]) for r in par if (r["seed"], r["layout"]) in by])
    if not len(pairs):
        return float("nan"), float("nan")
    pick = np.random.default_rng(0).integers(0, len(pairs), (BOOTSTRAP, len(pairs)))
    ratios = pairs[pick, 0].mean(1) / pairs[pick, 1].mean(1)
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(ratios, [tail, 100 - tail])
    return float(lo), float(hi)


def pairable(record: dict) -> float:
    """Seconds of a schedule's one-arm skills that could at most have run beside each other:
    the left arm's one-arm time on an object can overlap only the right arm's on another, so
    the sum over pairs of objects a != b of min(left's time on a, right's on b), capped by
    either arm's total. Running them at once would shorten the episode by at most this (if the
    skills ran as fast side by side); a one-arm skill with no partner on another object adds
    nothing, which is all a one-object episode, or a two-object one with a single push, has."""
    time: list[dict[int, float]] = [{}, {}]
    one_arm = registry.one_arm()
    for arm, lane in enumerate(record["schedule"]):
        for seg in lane:
            if seg["skill"] in one_arm:
                t = max(0.0, min(seg["end"], record["ed"]) - seg["start"])
                time[arm][seg["obj"]] = time[arm].get(seg["obj"], 0.0) + t
    pairs = sum(min(ta, tb) for a, ta in time[0].items() for b, tb in time[1].items() if a != b)
    return min(pairs, sum(time[0].values()), sum(time[1].values()))


def budget(records: list[dict]) -> dict[str, float]:
    """Mean seconds per episode in each of :data:`~tandem.task.metrics.ACTIVITIES` (they sum
    to the mean ED) and of :func:`pairable` time."""
    out = dict.fromkeys((*ACTIVITIES, "pairable"), 0.0)
    bimanual = registry.bimanual()
    for r in records:
        lanes = [[(s["skill"], s["start"], s["end"]) for s in lane] for lane in r["schedule"]]
        for k, v in time_budget(lanes, r["ed"], bimanual, registry.scripted()).items():
            out[k] += v / len(records)
        out["pairable"] += pairable(r) / len(records)
    return out


def budget_cells(title: str, method: str, row: dict) -> list[str]:
    """One row of the time-budget table (summary.md and the report): task, method, ED, the
    seconds of each activity, pairable, and for a sequential method the pairing bound."""
    b, ed = row["time_budget_s"], row["ed"]["mean"]
    bound = f"{1 - b['pairable'] / ed:.3f}" if method in SEQUENTIAL else "-"
    return [title, method, f"{ed:.2f}", *(f"{b[a]:.2f}" for a in ACTIVITIES), f"{b['pairable']:.2f}", bound]


BUDGET_HEADER = ["task", "method", "ED", *ACTIVITIES, "pairable", "1 - pairable / ED"]


def interval_cell(ratio: dict) -> str:
    """An ED ratio's bootstrap interval as text ('-' for a summary written without one)."""
    return "{:.3f}-{:.3f}".format(*ratio["ed_ratio_95"]) if "ed_ratio_95" in ratio else "-"


def _pct(stat: dict) -> str:
    return f"{100 * stat['mean']:.1f} ± {100 * stat['std']:.1f}"


@dataclass
class SlotSummaryArgs:
    """Summarise the slot task's evaluations in a folder into summary.md and summary.json."""

    folder: Annotated[str, tyro.conf.Positional] = "results/issue15"
    """Holds <method>_<task>.json and <method>_<task>_records.jsonl (tandem eval --json, --records)."""


def _eval_json(f: Path) -> dict:
    """An eval JSON (``tandem eval --json``); a :class:`ConfigError` names it if it is not one."""
    try:
        d = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"slot summary: {str(f)!r} is not JSON ({e})") from None
    missing = [
        k for k in ("sr", "cp", "ed", "two_at_once") if not isinstance(d, dict) or not isinstance(d.get(k), dict)
    ]
    if missing:
        raise ConfigError(f"slot summary: {str(f)!r} is not an eval JSON of `tandem eval --json` (no {missing})")
    return d


STREAM_KEYS = ("split", "first_seed", "seeds", "episodes", "perturbation")
"""What every eval JSON of a summary must share: the layouts, paired by (seed, layout)."""


def _check_names(f: Path, d: dict, method: str, task: str) -> None:
    """The eval JSON ``f`` is of the method and task its name says (where it records them)."""
    objects, layouts = (1, None) if task == "1obj" else (2, task.removeprefix("2obj_"))
    said = {"method": method, "objects": objects} | ({"layouts": layouts} if layouts else {})
    wrong = {k: d[k] for k, v in said.items() if k in d and d[k] != v}
    if wrong:
        raise ConfigError(f"slot summary: {str(f)!r} holds {wrong}, but its name says {said}")


def _check_same_run(f: Path, d: dict, recs: list[dict]) -> None:
    """The records are those of the eval JSON ``d`` (file ``f``): as many episodes, the same
    mean ED. A summary mixing the JSON's means with other records' ratios is refused."""
    expected = (
        d["episodes"] * d["seeds"] if isinstance(d.get("episodes"), int) and isinstance(d.get("seeds"), int) else None
    )
    ed = float(np.mean([r["ed"] for r in recs])) if recs else float("nan")
    if (expected is not None and len(recs) != expected) or not abs(ed - d["ed"]["mean"]) < 1e-6:
        raise ConfigError(
            f"slot summary: {str(f.with_name(f.stem + '_records.jsonl'))!r} holds {len(recs)} episodes of mean ED "
            f"{ed:.4f} s, but {str(f)!r} says {expected if expected is not None else '?'} of {d['ed']['mean']:.4f} s: "
            "accepted the records of the same `tandem eval` run"
        )


def outcome_table(out: dict) -> tuple[list[str], list[list[str]]]:
    """The header and rows of how each method's skill runs ended, per task (``out``: the
    summary's content): per learned skill, timed out / dropped or off the table / runs."""
    rows = [
        (title, m, c["skill_outcomes"])
        for task, title in TASKS
        for m, c in out.get(task, {}).get("methods", {}).items()
        if c.get("skill_outcomes")
    ]
    names = [n for n in registry.learned() if any(n in o for _, _, o in rows)]
    body = []
    for title, m, o in rows:
        cells = []
        for n in names:
            c = o.get(n, {})
            lost = c.get("dropped", 0) + c.get("off_table", 0)
            cells.append(f"{c.get('timeout', 0)} / {lost} / {sum(c.values())}" if c else "-")
        body.append([title, m, *cells])
    return ["task", "method", *names], body


OUTCOMES_NOTE = (
    "How the skill runs ended (all episodes; a bimanual run once): timed out / dropped or off the "
    "table / runs. A failed run is planned again; an episode fails when its time runs out or a box "
    "is lost (`skill_outcomes`, `tandem.task.metrics`)."
)


def outcome_lines(out: dict) -> list[str]:
    """The summary's table of how each method's skill runs ended (:func:`outcome_table`)."""
    header, body = outcome_table(out)
    if not body:
        return []
    lines = ["", OUTCOMES_NOTE, "", "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in body]


def summarise(folder: str | Path) -> dict:
    """Write ``folder/summary.{md,json}``; returns the JSON's content."""
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"slot summary: {str(root)!r} is not a folder of eval JSONs")
    if not any((root / f"{m}_{task}.json").exists() for task, _ in TASKS for m in METHODS):
        raise ConfigError(
            f"slot summary: {str(root)!r} holds no <method>_<task>.json (write them with `tandem eval --json`)"
        )
    out: dict = {}
    first: tuple[Path, dict] | None = None  # the first eval JSON that records its layouts, and them
    lines = [
        "| task | method | SR (%) | CP (%) | ED (s) | two skills at once (% of time) | pushes at once, one slot |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for task, title in TASKS:
        rows = {}
        for m in METHODS:
            f = root / f"{m}_{task}.json"
            if not f.exists():
                continue
            d = _eval_json(f)
            recs = read_records(root / f"{m}_{task}_records.jsonl", ("seed", "layout", "success", "ed", "schedule"))
            _check_same_run(f, d, recs)
            _check_names(f, d, m, task)
            stream = {k: d[k] for k in STREAM_KEYS if k in d}
            first = first or ((f, stream) if stream else None)
            if stream and stream != first[1]:
                raise ConfigError(
                    f"slot summary: {str(f)!r} was evaluated on {stream}, {str(first[0])!r} on {first[1]}: "
                    "accepted eval JSONs of the same layouts (split, seeds, episodes, perturbation)"
                )
            pairs, same = same_slot_pushes(recs)
            rows[m] = {k: d[k] for k in ("sr", "cp", "ed", "two_at_once")} | {
                "skill_outcomes": record_outcomes(recs),
                "push_pairs": pairs,
                "same_slot": same,
                "idle_box_moves": idle_box_moves(recs),
                "time_budget_s": budget(recs),
                "records": recs,
            }
            c = rows[m]
            cells = [title, m, _pct(c["sr"]), _pct(c["cp"]), f"{c['ed']['mean']:.2f} ± {c['ed']['std']:.2f}"]
            cells += [_pct(c["two_at_once"]), f"{same} of {pairs}"]
            lines.append("| " + " | ".join(cells) + " |")
        ratios = {}
        for p, s in PAIRS:
            if p in rows and s in rows:
                n, r = both_solved_ratio(rows[p]["records"], rows[s]["records"])
                lo, hi = ratio_interval(rows[p]["records"], rows[s]["records"])
                ratios[f"{p}/{s}"] = {
                    "ed_ratio": rows[p]["ed"]["mean"] / rows[s]["ed"]["mean"],
                    "ed_ratio_95": [lo, hi],
                    "sr_difference": rows[p]["sr"]["mean"] - rows[s]["sr"]["mean"],
                    "both_solved": n,
                    "ed_ratio_both_solved": r,
                }
        out[task] = {
            "methods": {m: {k: v for k, v in c.items() if k != "records"} for m, c in rows.items()},
            "ratios": ratios,
        }
    lines.append("")
    lines.append(
        "| task | pair | ED ratio | 95 % interval (paired bootstrap over layouts) | SR difference (points) "
        "| layouts both solved | ED ratio there |"
    )
    lines.append("| --- | --- | --- | --- | --- | --- | --- |")
    for task, title in TASKS:
        for pair, r in out.get(task, {}).get("ratios", {}).items():
            there = "-" if r["ed_ratio_both_solved"] is None else f"{r['ed_ratio_both_solved']:.3f}"
            ratio, dsr = f"{r['ed_ratio']:.3f}", f"{100 * r['sr_difference']:+.1f}"
            cells = [title, pair, ratio, interval_cell(r), dsr, str(r["both_solved"]), there]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Where the time goes (s per episode, all episodes; the four activities sum to ED). "
        "Pairable: of a schedule's one-arm skills, the time that could have run beside a one-arm "
        "skill on the other object (`tandem.results.slots.pairable`); for the sequential methods, "
        "1 - pairable / ED bounds the ED ratio that running their one-arm skills in pairs could "
        "reach (if paired skills ran as fast).",
        "",
        "| " + " | ".join(BUDGET_HEADER) + " |",
        "|" + " --- |" * len(BUDGET_HEADER),
    ]
    for task, title in TASKS:
        for m, c in out.get(task, {}).get("methods", {}).items():
            lines.append("| " + " | ".join(budget_cells(title, m, c)) + " |")
    moves = [
        (title, m, c["idle_box_moves"])
        for task, title in TASKS
        for m, c in out.get(task, {}).get("methods", {}).items()
    ]
    moves = [row for row in moves if row[2]]
    if moves:
        names = [n for n in registry.learned() if any(n in mv for _, _, mv in moves)]
        header = ["task", "method", *names, "all"]
        lines += [
            "",
            "Idle boxes moved: of each skill's runs with another box standing on the table, not "
            "worked on by the other arm (`Segment.others_moved`), the share that moved it more "
            f"than {100 * DISPLACED:.0f} cm (runs in brackets).",
            "",
            "| " + " | ".join(header) + " |",
            "|" + " --- |" * len(header),
        ]
        for title, m, mv in moves:
            cells = [f"{100 * mv[n]['displaced_share']:.1f} % ({mv[n]['runs']})" if n in mv else "-" for n in names]
            lines.append(
                "| "
                + " | ".join([title, m, *cells, f"{100 * mv['all']['displaced_share']:.1f} % ({mv['all']['runs']})"])
                + " |"
            )
    lines += outcome_lines(out)
    atomic_write_text(root / "summary.md", "\n".join(lines) + "\n")
    atomic_write_text(root / "summary.json", json.dumps(out, indent=2) + "\n")
    print("\n".join(lines))
    return out
