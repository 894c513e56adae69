"""``tandem report``: Table 1, its bar charts and a static ``results/index.html`` from the eval JSONs.

The page needs no server and no script: one HTML file with relative links to what lies under
the results directory, so the directory can be opened, copied or zipped as it is::

    results/
      index.html            the report
      table1.md .csv .json  Table 1 (tandem beside the paper)
      eval/*.json           `tandem eval --json` rows (the inputs) and their _records.jsonl
      robustness.md .json   ours, sequential and the expert under perturbations (`tandem robustness`)
      robustness/*.json     its `tandem eval --json` rows, one per method, object count and condition
      plots/*.png           SR / CP / ED bar charts (tandem; tandem vs the paper)
      gantt/**/*.png        schedule charts (ours and sequential on the same layouts)
      videos/*.mp4          rollout videos, each with its schedule chart (same name, .png)
      curves/*.png          training curves of the RL baselines
      reproduce.json        stages, wall times, command and commit of `tandem reproduce`
"""

from __future__ import annotations

import html
import json
import shutil
import sys
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import quote

from tandem.config import atomic_write_text
from tandem.results import robustness
from tandem.results.reproduce import BASELINE_RUNS
from tandem.results.slots import BUDGET_HEADER, OUTCOMES_NOTE, budget_cells, interval_cell, outcome_table
from tandem.results.table import (
    METRIC_LABELS,
    METRICS,
    column_groups,
    format_stat,
    load_eval_dir,
    table_grid,
    write_table,
)
from tandem.task.layouts import default_layouts

PAPER_CLASS = ' class="paper"'
BAR_CHARTS = {
    "table1_bars.png": "tandem: mean ± population std over seeds",
    "table1_vs_paper.png": "tandem beside the paper",
}


@dataclass
class ReportArgs:
    """Rebuild Table 1 (md, csv, json), its bar charts and index.html from <out>/eval/*.json."""

    out: str = "results"
    """Results directory (reads eval/, writes table1.*, plots/, curves/, index.html)."""
    command: str | None = None
    """The command that produced the results, named in the table (default: reproduce.json's, else this one)."""
    commit: str | None = None
    """Its git commit (default: reproduce.json's, else this checkout's)."""


def _provenance(args: ReportArgs) -> tuple[str, str]:
    """The command and commit to name: given ones, else those reproduce.json recorded, else this run's."""
    from tandem.util import git_commit

    recorded = {}
    path = Path(args.out) / "reproduce.json"
    if path.is_file():
        try:
            recorded = json.loads(path.read_text())
        except json.JSONDecodeError:
            recorded = {}
    command = args.command or recorded.get("command") or " ".join(["tandem", *sys.argv[1:]])
    commit = args.commit or recorded.get("git_commit") or git_commit()
    return command, commit


def collect_curves(results_dir: str | Path) -> list[Path]:
    """Copy (or draw from progress.csv) each RL baseline's training curve into ``results_dir/curves``."""
    from tandem.baselines.registry import plot_curve

    out = Path(results_dir) / "curves"
    written = []
    for b in BASELINE_RUNS:
        src = Path(b.checkpoint)
        dst = out / f"{b.method}_{b.objects}obj.png"
        if (src / "training_curve.png").is_file():
            out.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / "training_curve.png", dst)
        elif (src / "progress.csv").is_file():
            try:
                plot_curve(b.method, b.objects, src / "progress.csv", dst)
            except (ValueError, KeyError) as e:  # a log in another format: say so, keep the report
                print(f"report: no curve for {b.method} ({src / 'progress.csv'}: {e!r})", file=sys.stderr)
                continue
        else:
            continue
        written.append(dst)
    return written


def build_all(args: ReportArgs) -> Path:
    """Table 1 files, bar charts, baseline curves and index.html; returns the page's path."""
    from tandem.results.plots import plot_bars

    out = Path(args.out)
    command, commit = _provenance(args)
    rows = load_eval_dir(out / "eval")
    if not rows:
        raise FileNotFoundError(f"no eval results in {out / 'eval'}: run `tandem eval --json {out}/eval/M_Kobj.json`")
    if (out / "robustness").is_dir():  # read (and refuse) the robustness rows before a file is rewritten
        robustness.load_robustness_dir(out / "robustness")
    write_table(rows, out, command, commit)
    plot_bars(rows, out / "plots" / "table1_bars.png")
    plot_bars(rows, out / "plots" / "table1_vs_paper.png", paper=True)
    robustness.rebuild(out)
    collect_curves(out)
    return build_report(out, command, commit)


# ---------------------------------------------------------------------------------------------
# The page
# ---------------------------------------------------------------------------------------------

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; padding: 0 1em; color: #222; }
table { border-collapse: collapse; font-size: 0.9em; margin: 1em 0; }
th, td { border: 1px solid #bbb; padding: 0.3em 0.6em; text-align: right; white-space: nowrap; }
th { background: #f0f0f0; }
td:first-child, td:nth-child(2) { text-align: left; }
td.paper, th.paper { background: #f7f3ea; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figure img, figure video { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _href(path: Path, root: Path) -> str:
    """A relative, URL-quoted link from the page in ``root`` to ``path``."""
    return _e(quote(path.relative_to(root).as_posix()))


def _figure(path: Path, root: Path, caption: str, width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (
        f'<figure><img src="{_href(path, root)}" alt="{_e(caption)}"{w}><figcaption>{_e(caption)}</figcaption></figure>'
    )


def table_html(rows: list[dict]) -> str:
    """Table 1 as an HTML table (the cells of :func:`tandem.results.table.table_grid`)."""
    _, body = table_grid(rows)
    groups = column_groups(rows)
    n = len(METRICS)
    top = '<tr><th rowspan="2">method</th><th rowspan="2">paper row</th>'
    sub = "<tr>"
    for k, layouts in groups:
        label = f"{k} object{'s' if k > 1 else ''}"
        if layouts is None:
            top += f'<th colspan="{n}" class="paper">{_e(label)}: paper</th>'
        else:
            extra = "" if layouts == default_layouts(k) else f", {layouts} layouts"
            top += f'<th colspan="{n}">{_e(label + extra)}: tandem</th>'
        cls = PAPER_CLASS if layouts is None else ""
        sub += "".join(f"<th{cls}>{_e(METRIC_LABELS[m])}</th>" for m in METRICS)
    lines = [f'<table id="table1"><thead>{top}</tr>{sub}</tr></thead><tbody>']
    for cells in body:
        # cells: method, paper row, then n per column group (tandem's or the paper's)
        paper = [i >= 2 and groups[(i - 2) // n][1] is None for i in range(len(cells))]
        tds = [f"<td{PAPER_CLASS if p else ''}>{_e(c)}</td>" for c, p in zip(cells, paper, strict=True)]
        lines.append(f'<tr data-method="{_e(cells[0])}">{"".join(tds)}</tr>')
    lines.append("</tbody></table>")
    return "\n".join(lines)


def faults_html(rows: list[dict]) -> str:
    """Physics faults per method and task: episodes that ended because the simulation diverged
    (counted as failures in SR, never replaced by a new layout)."""
    if not rows:
        return ""
    cells = []
    for r in rows:
        n = int(r.get("episodes", 0)) * int(r.get("seeds", 0))
        faults = r.get("faults")
        shown = "not counted (older eval)" if faults is None else f"{int(faults)} of {n}"
        cells.append(f"<tr><td>{_e(r['method'])}</td><td>{_e(r['objects'])}</td><td>{_e(shown)}</td></tr>")
    total = sum(int(r.get("faults") or 0) for r in rows)
    return (
        "<h2>Physics faults</h2><p>Episodes that ended because the simulation diverged; each counts as "
        f"a failure ({total} in all).</p>"
        '<table id="faults"><thead><tr><th>method</th><th>objects</th><th>faulted episodes</th></tr></thead>'
        f"<tbody>{''.join(cells)}</tbody></table>"
    )


def parallel_html(rows: list[dict]) -> str:
    """The share of episode time with two skills at once (a one-arm skill on each arm: the
    paper's Q3, ``two_at_once`` of the eval JSON), per method and task."""
    shown = [r for r in rows if isinstance(r.get("two_at_once"), dict)]
    if not shown:
        return ""
    cells = "".join(
        f"<tr><td>{_e(r['method'])}</td><td>{_e(r['objects'])}</td><td>{_e(r.get('layouts', ''))}</td>"
        f"<td>{_e(format_stat(r['two_at_once'], True))}</td></tr>"
        for r in shown
    )
    return (
        "<h2>Two skills at once</h2><p>Share of episode time (to success, or the time limit) in which "
        "each arm runs a one-arm skill, in percent, mean ± population std over seeds; a bimanual "
        "skill is one skill on both arms.</p>"
        '<table id="two-at-once"><thead><tr><th>method</th><th>objects</th><th>layouts</th>'
        f"<th>two at once (%)</th></tr></thead><tbody>{cells}</tbody></table>"
    )


def _read_json(path: Path) -> dict | None:
    """The JSON object at ``path``; None if it is missing or unreadable (its section is left out)."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


def _grid_html(table_id: str, header: list[str], body: list[list[str]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    lines = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in cells) + "</tr>" for cells in body)
    return f'<table id="{_e(table_id)}"><thead><tr>{head}</tr></thead><tbody>{lines}</tbody></table>'


def robustness_html(root: Path) -> str:
    """The robustness tables from ``robustness.json`` (written by ``tandem robustness`` / the report)."""
    r = _read_json(root / "robustness.json")
    rows = r.get("rows", []) if r else []
    if not rows:
        return ""
    return "\n".join(
        [
            "<h2>Robustness</h2>",
            f"<p>Produced by <code>{_e(r.get('command', ''))}</code> at commit "
            f"<code>{_e(r.get('git_commit', ''))}</code>; "
            "the same held-out layouts under every condition, mean ± std over seeds. Pose noise changes only what "
            'the methods observe; the metrics read the true state. <a href="robustness.md">robustness.md</a></p>',
            "<p>Success rate (%):</p>",
            _grid_html("robustness_sr", *robustness.sr_grid(rows)),
            "<p>SR and CP in percent, ED in seconds:</p>",
            _grid_html("robustness", *robustness.robustness_grid(rows)),
        ]
    )


def _timing_html(root: Path) -> str:
    r = _read_json(root / "reproduce.json")
    if r is None:
        return ""
    rows = "".join(
        f"<tr><td>{_e(s.get('name', ''))}</td><td>{_e(s.get('title', ''))}</td>"
        f"<td>{_e(s.get('status', ''))}</td><td>{float(s.get('wall_s', 0.0)) / 60:.1f}</td></tr>"
        for s in r.get("stages", [])
    )
    problems = "".join(f"<li>{_e(p)}</li>" for p in r.get("problems", []))
    return (
        f"<h2>Reproduction</h2><p><code>{_e(r.get('command', ''))}</code> at commit "
        f"<code>{_e(r.get('git_commit', ''))}</code>, {float(r.get('wall_s', 0.0)) / 60:.1f} min in this run.</p>"
        f'<table id="stages"><thead><tr><th>stage</th><th>what</th><th>status</th><th>wall (min)</th></tr>'
        f"</thead><tbody>{rows}</tbody></table>" + (f"<p>Problems:</p><ul>{problems}</ul>" if problems else "")
    )


def _gantt_html(root: Path, sub: str = "gantt", title: str = "Schedules") -> str:
    """Schedule charts: each subfolder of ``sub`` a column, charts of the same file name side by side."""
    gantt = root / sub
    if not gantt.is_dir():
        return ""
    loose = sorted(gantt.glob("*.png"))
    folders = sorted(d for d in gantt.iterdir() if d.is_dir() and any(d.glob("*.png")))
    parts = [f"<h2>{_e(title)}</h2>", "<p>Per-arm skill schedules; charts in one row share their eval layout.</p>"]
    parts += [_figure(p, root, p.stem, 560) for p in loose]
    # group folders by object count (ours_2obj, sequential_2obj, ...), so the same layouts line up
    groups: dict[str, list[Path]] = {}
    for d in folders:
        groups.setdefault(d.name.rsplit("_", 1)[-1], []).append(d)
    for suffix, dirs in groups.items():
        k = suffix.removesuffix("obj")
        parts.append(f"<h3>{_e(f'{k} object' + ('s' if k != '1' else '') if k.isdigit() else suffix)}</h3>")
        for name in sorted({p.name for d in dirs for p in d.glob("*.png")}):
            cells = [_figure(d / name, root, f"{d.name}: {Path(name).stem}", 560) for d in dirs if (d / name).is_file()]
            parts.append(f"<div>{''.join(cells)}</div>")
    return "\n".join(parts)


SLOT_TASKS = {"2obj_sides": "2 objects, sides", "2obj_mixed": "2 objects, mixed", "1obj": "1 object"}
"""The staging-slot task's rows in ``issue15/summary.json`` (``tandem slot-summary``)."""


SLOT_SECTIONS = (
    (
        "issue15",
        "Staging slots: parallel against sequential schedules (issue 15)",
        "The skill library of <code>checkpoints/skills_neighbour</code> (its experts set the first of two "
        "boxes down on the +y side of the bin; bi_push and bi_pick_place resumed in session 25 to keep their "
        "neighbour still), schedulers of <code>checkpoints/scheduler_slots</code>",
    ),
    (
        "issue15/approach",
        "Staging slots with the approach library",
        "The candidate library <code>checkpoints/candidates/skills_approach</code> (bi_rotate trained to start "
        "right after pushes, the scripted <code>approach</code> in the vocabulary, the sequential expert without "
        "rests, the parallel one without its rest after two pushes at once), schedulers of "
        "<code>checkpoints/candidates/scheduler_approach</code>",
    ),
)
"""Slot-task result folders the report shows: (folder under the results root, heading, what ran)."""


def slots_html(
    root: Path, sub: str = "issue15", heading: str = SLOT_SECTIONS[0][1], what: str = SLOT_SECTIONS[0][2]
) -> str:
    """A staging-slot result folder (issue 15): ``<sub>/summary.json`` as a table (SR, CP, ED,
    the share of time with two skills at once, the ED ratios, the time budget), then its
    schedule charts."""
    summary = _read_json(root / sub / "summary.json")
    if not summary:
        return ""
    body, ratios, budget = [], [], []
    for task, title in SLOT_TASKS.items():
        for m, r in summary.get(task, {}).get("methods", {}).items():
            if "time_budget_s" in r:
                budget.append(budget_cells(title, m, r))
            body.append(
                [
                    title,
                    m,
                    format_stat(r["sr"], True),
                    format_stat(r["cp"], True),
                    format_stat(r["ed"], False),
                    format_stat(r["two_at_once"], True),
                    f"{r['same_slot']} of {r['push_pairs']}",
                    _idle_moved_cell(r.get("idle_box_moves", {})),
                ]
            )
        for pair, r in summary.get(task, {}).get("ratios", {}).items():
            both = "-" if r.get("ed_ratio_both_solved") is None else f"{r['ed_ratio_both_solved']:.3f}"
            ratios.append(
                [
                    title,
                    pair,
                    f"{r['ed_ratio']:.3f}",
                    interval_cell(r),
                    f"{100 * r['sr_difference']:+.1f}",
                    str(r["both_solved"]),
                    both,
                ]
            )
    header = [
        "task",
        "method",
        "SR (%)",
        "CP (%)",
        "ED (s)",
        "two skills at once (%)",
        "pushes at once, one slot",
        "idle box moved > 2 cm (runs)",
    ]
    key = sub.replace("/", "_")
    record = (
        f' · <a href="{sub}/reproduce.json">reproduce.json</a> (the command that ran them)'
        if (root / sub / "reproduce.json").is_file()
        else ""
    )
    parts = [
        f"<h2>{_e(heading)}</h2>",
        f"<p>{what}; 100 held-out layouts x 3 seeds, mean ± population std "
        f'over seeds. <a href="{sub}/summary.md">summary.md</a>{record}</p>',
        _grid_html(key, header, body),
        "<p>ED of each parallel method over its sequential counterpart on the same layouts"
        + (
            ", and, as a reference, of the parallel expert over the learned sequential planner"
            if any(r[1] == "expert/sequential" for r in ratios)
            else ""
        )
        + ":</p>",
        _grid_html(
            f"{key}_ratios",
            [
                "task",
                "pair",
                "ED ratio",
                "95 % interval (paired bootstrap)",
                "SR difference (points)",
                "layouts both solved",
                "ED ratio there",
            ],
            ratios,
        ),
    ]
    if budget:
        parts += [
            "<p>Where the time goes, s per episode (the four activities sum to ED). Pairable: of a "
            "schedule's one-arm skills, the time that could have run beside one on the other object; "
            "for a sequential method, 1 - pairable / ED bounds the ED ratio that pairing its one-arm "
            "skills could reach:</p>",
            _grid_html(f"{key}_budget", BUDGET_HEADER, budget),
        ]
    outcome_header, outcomes = outcome_table(summary)
    if outcomes:
        parts += [
            f"<p>{_e(OUTCOMES_NOTE.replace('`', ''))}</p>",
            _grid_html(f"{key}_outcomes", outcome_header, outcomes),
        ]
    return "\n".join([*parts, _gantt_html(root, f"{sub}/gantt", heading.split(":")[0] + ": schedules")])


def _idle_moved_cell(moves: dict) -> str:
    """The share of skill runs that moved an idle box by more than 2 cm (``slots.idle_box_moves``'
    ``all``), or - for records made before ``Segment.others_moved``."""
    a = moves.get("all")
    return "-" if not a else f"{100 * a['displaced_share']:.1f} % ({a['runs']})"


def _videos_html(root: Path) -> str:
    videos = sorted((root / "videos").glob("*.mp4")) if (root / "videos").is_dir() else []
    if not videos:
        return ""
    parts = ["<h2>Rollouts</h2>"]
    for v in videos:
        chart = v.with_suffix(".png")
        parts.append(
            f'<figure><video controls preload="metadata" width="480" src="{_href(v, root)}"></video>'
            f"<figcaption>{_e(v.stem)}</figcaption></figure>"
        )
        if chart.is_file():
            parts.append(_figure(chart, root, f"{v.stem}: schedule", 560))
    return "\n".join(parts)


def _images_html(root: Path, sub: str, title: str, width: int) -> str:
    images = sorted((root / sub).glob("*.png")) if (root / sub).is_dir() else []
    if not images:
        return ""
    return "\n".join([f"<h2>{_e(title)}</h2>", *(_figure(p, root, p.stem, width) for p in images)])


def build_report(results_dir: str | Path, command: str | None = None, commit: str | None = None) -> Path:
    """Write ``results_dir/index.html`` from what lies there (table1.json, plots, charts, videos)."""
    root = Path(results_dir)
    if command is None or commit is None:
        c, g = _provenance(ReportArgs(out=str(root)))
        command, commit = command or c, commit or g
    table_json = root / "table1.json"
    rows = json.loads(table_json.read_text()) if table_json.is_file() else []
    links = " · ".join(
        f'<a href="{_href(root / n, root)}">{_e(n)}</a>'
        for n in ("table1.md", "table1.csv", "table1.json", "reproduce.json")
        if (root / n).is_file()
    )
    bars = [
        _figure(root / "plots" / n, root, cap, 900) for n, cap in BAR_CHARTS.items() if (root / "plots" / n).is_file()
    ]
    now = datetime.now(UTC).isoformat(timespec="seconds")
    body = [
        "<h1>tandem: Table 1 and results</h1>",
        f"<p>Produced by <code>{_e(command)}</code> at commit <code>{_e(commit)}</code>; page built {_e(now)}.</p>",
        "<h2>Table 1</h2>",
        "<p>SR and CP in percent, ED in seconds; tandem: mean ± population std (ddof 0) over seeds; "
        "paper: Wan et al., Table 1 (mean ± std over 100 rollouts).</p>",
        table_html(rows) if rows else "<p>No eval results yet.</p>",
        f"<p>{links}</p>" if links else "",
        faults_html(rows),
        parallel_html(rows),
        ("<h2>Bar charts</h2>" + "".join(bars)) if bars else "",
        robustness_html(root),
        _gantt_html(root),
        *(slots_html(root, *section) for section in SLOT_SECTIONS),
        _videos_html(root),
        _images_html(root, "curves", "Training curves of the RL baselines", 560),
        _timing_html(root),
    ]
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>tandem results</title><style>{CSS}</style></head>\n<body>\n"
        + "\n".join(b for b in body if b)
        + "\n</body></html>\n"
    )
    path = root / "index.html"
    atomic_write_text(path, page)
    return path
