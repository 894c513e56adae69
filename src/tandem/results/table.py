"""Table 1: tandem's ``tandem eval`` results beside the paper's numbers, as Markdown, CSV and JSON.

An eval row is the JSON that ``tandem eval --json`` writes (see ``tandem.eval.run.summarise``):
``{"method", "objects", "layouts", "episodes", "seeds", "sr": {"mean", "std"}, "cp": {...},
"ed": {...}, "per_seed": [...]}``, SR and CP as fractions, ED in seconds. A row without
``"layouts"`` (written before the distributions were named) gets its object count's default
(``tandem.task.layouts.LAYOUTS``); every row of ``table1.json`` carries it. The wide table has
a column group per object count and layout distribution that has rows (the default always).

The paper prints SR and CP in percent; :data:`PAPER_TABLE1` keeps its numbers exactly as
printed and :func:`paper_entry` converts them to tandem's units, so ``table1.json`` holds one
unit system throughout. The Markdown (and the HTML report) show SR and CP in percent for both,
as the paper does.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable
from pathlib import Path

from tandem.config import atomic_write_text
from tandem.eval import methods as method_registry
from tandem.task.layouts import LAYOUTS, default_layouts

METRICS = ("sr", "cp", "ed")
METRIC_LABELS = {"sr": "SR (%)", "cp": "CP (%)", "ed": "ED (s)"}
PERCENT = {"sr": True, "cp": True, "ed": False}
OBJECTS = tuple(sorted(LAYOUTS))

METHOD_ORDER = method_registry.order()
"""Row order of the table (the method registry's); methods not registered follow in name order."""

PAPER_ROWS = {m: method_registry.get(m).paper_row for m in METHOD_ORDER if method_registry.get(m).paper_row}
"""tandem method -> the paper's Table 1 row (``expert`` has none: the paper reports no expert)."""

PAPER_TABLE1: dict[str, dict[int, tuple[tuple[float, float], ...]]] = {
    # row: {objects: ((SR %, std), (CP %, std), (ED s, std))}, as printed in Wan et al., Table 1
    # (mean +- std over 100 rollouts).
    "RL-Scratch": {1: ((0.0, 0.0), (26.4, 2.2), (10.0, 0.0)), 2: ((0.0, 0.0), (12.3, 1.7), (20.0, 0.0))},
    "Hierarchical RL": {1: ((20.0, 5.5), (42.2, 6.1), (9.1, 0.3)), 2: ((7.4, 3.2), (19.8, 2.0), (19.3, 0.3))},
    "Sequential Planning": {1: ((48.2, 3.0), (66.5, 3.7), (7.6, 0.2)), 2: ((32.4, 3.2), (47.9, 3.2), (17.1, 0.2))},
    "Ours (Single Arm)": {1: ((0.0, 0.0), (32.1, 2.5), (10.0, 0.0)), 2: ((0.0, 0.0), (14.0, 1.6), (20.0, 0.0))},
    "Ours": {1: ((51.3, 2.0), (65.2, 3.8), (6.4, 0.2)), 2: ((38.7, 2.4), (56.1, 4.8), (14.3, 0.2))},
}

MISSING = "—"


def paper_entry(method: str, objects: int) -> dict | None:
    """The paper's numbers for ``method`` in tandem's units (SR, CP fractions; ED s), or None."""
    row = PAPER_ROWS.get(method)
    if row is None or objects not in PAPER_TABLE1[row]:
        return None
    entry: dict = {"row": row}
    for key, (mean, std) in zip(METRICS, PAPER_TABLE1[row][objects], strict=True):
        scale = 100.0 if PERCENT[key] else 1.0
        entry[key] = {"mean": round(mean / scale, 6), "std": round(std / scale, 6)}
    return entry


def _check_row(row: dict, source: str) -> None:
    if not isinstance(row, dict):
        raise ValueError(f"{source}: not a `tandem eval --json` row (a JSON object)")
    missing = [k for k in ("method", "objects", *METRICS) if k not in row]
    stats = ("mean", "std")
    missing += [
        f"{k}.{s}" for k in METRICS if k in row for s in stats if not isinstance(row[k], dict) or s not in row[k]
    ]
    if missing:
        raise ValueError(f"{source}: not a `tandem eval --json` row, it lacks {missing}")
    if row["objects"] not in OBJECTS:
        raise ValueError(f"{source}: objects {row['objects']!r}, accepted {list(OBJECTS)}")
    if row.get("split", "eval") != "eval":
        raise ValueError(f"{source}: split {row['split']!r}: Table 1 holds held-out evaluations only (split 'eval')")
    if row_layouts(row) not in LAYOUTS[row["objects"]]:
        raise ValueError(
            f"{source}: layouts {row['layouts']!r} for {row['objects']} object(s), "
            f"accepted {list(LAYOUTS[row['objects']])}"
        )


def row_layouts(row: dict) -> str:
    """A row's layout distribution; rows from before the distributions were named hold the default."""
    return row.get("layouts") or default_layouts(row["objects"])


def row_key(row: dict) -> tuple[str, int, str]:
    """(method, objects, layouts): what one row of the table stands for."""
    return row["method"], row["objects"], row_layouts(row)


def _sort_key(row: dict) -> tuple:
    k = row["objects"]
    return method_key(row["method"]), k, LAYOUTS[k].index(row_layouts(row))


def column_groups(rows: list[dict]) -> list[tuple[int, str | None]]:
    """The wide table's column groups, in order: for each object count, (objects, layouts) for
    its default distribution and every other one that has a row, then (objects, None): the paper's."""
    groups: list[tuple[int, str | None]] = []
    for k in OBJECTS:
        have = {row_layouts(r) for r in rows if r["objects"] == k}
        groups += [(k, name) for name in LAYOUTS[k] if name == default_layouts(k) or name in have]
        groups.append((k, None))
    return groups


def group_label(objects: int, layouts: str | None) -> str:
    """'2 obj' (the default distribution), '2 obj sides' (another), '2 obj paper' (None)."""
    if layouts is None:
        return f"{objects} obj paper"
    return f"{objects} obj" if layouts == default_layouts(objects) else f"{objects} obj {layouts}"


def method_key(method: str) -> tuple[int, str]:
    """Sort key: :data:`METHOD_ORDER` first, then other methods by name."""
    return (METHOD_ORDER.index(method), "") if method in METHOD_ORDER else (len(METHOD_ORDER), method)


def load_eval_rows(paths: Iterable[str | Path]) -> list[dict]:
    """Read eval JSON files, check their shape, add ``"layouts"`` where missing and ``"paper"``
    (or None), sort by method, objects and layouts."""
    rows, seen = [], {}
    for path in paths:
        path = Path(path)
        try:
            row = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON ({e})") from None
        _check_row(row, str(path))
        key = row_key(row)
        if key in seen:
            raise ValueError(f"{path} and {seen[key]} both hold {key[0]} with {key[1]} object(s) ({key[2]} layouts)")
        seen[key] = path
        rows.append({**row, "layouts": key[2], "paper": paper_entry(key[0], key[1])})
    return sorted(rows, key=_sort_key)


def load_eval_dir(eval_dir: str | Path) -> list[dict]:
    """:func:`load_eval_rows` over every ``*.json`` in ``eval_dir`` (the ``_records.jsonl`` files are skipped)."""
    return load_eval_rows(sorted(Path(eval_dir).glob("*.json")))


def format_stat(stat: dict | None, percent: bool) -> str:
    """``mean ± std`` of a ``{"mean", "std"}`` dict; fractions shown in percent when ``percent``."""
    if stat is None:
        return MISSING
    scale = 100.0 if percent else 1.0
    return f"{stat['mean'] * scale:.1f} ± {stat['std'] * scale:.1f}"


def table_grid(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The wide table shared by Markdown and HTML: a header and one line of cells per method.

    Columns: method, paper row, then per :func:`column_groups` SR, CP, ED: for 1 and 2 objects
    tandem's (one group per layout distribution) and the paper's.
    """
    groups = column_groups(rows)
    header = ["method", "paper row"]
    for k, layouts in groups:
        header += [f"{group_label(k, layouts)} {METRIC_LABELS[m]}" for m in METRICS]
    by_method: dict[str, dict[tuple[int, str], dict]] = {}
    for r in rows:
        by_method.setdefault(r["method"], {})[(r["objects"], row_layouts(r))] = r
    body = []
    for method in sorted(by_method, key=method_key):
        cells = [method, PAPER_ROWS.get(method, MISSING)]
        for k, layouts in groups:
            if layouts is None:
                stat = paper_entry(method, k)
            else:
                stat = by_method[method].get((k, layouts))
            cells += [format_stat(stat[m] if stat else None, PERCENT[m]) for m in METRICS]
        body.append(cells)
    return header, body


def runs_summary(rows: list[dict]) -> str:
    """'100 episodes x 3 seeds' when every row agrees, else each distinct setting with its methods."""
    settings: dict[tuple[int, int], list[str]] = {}
    for r in rows:
        name = f"{r['method']} {group_label(r['objects'], row_layouts(r))}"
        settings.setdefault((r.get("episodes"), r.get("seeds")), []).append(name)
    if len(settings) == 1:
        (e, s), _ = next(iter(settings.items()))
        return f"{e} episodes x {s} seeds"
    return "; ".join(f"{e} episodes x {s} seeds ({', '.join(m)})" for (e, s), m in settings.items())


def render_markdown(rows: list[dict], command: str, commit: str) -> str:
    """Table 1 as Markdown, with the command and commit that produced it above and below."""
    header, body = table_grid(rows)
    lines = [
        "# Table 1: tandem beside the paper",
        "",
        f"Produced by `{command}` at commit `{commit}`.",
        "",
        "SR and CP in percent, ED in seconds; tandem: mean ± population std (ddof 0) over seeds "
        f"({runs_summary(rows)}); "
        "paper: Wan et al., Table 1 (mean ± std over 100 rollouts). "
        "`table1.json` holds the same rows with SR and CP as fractions.",
        "",
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(cells) + " |" for cells in body),
        "",
        f"Command: `{command}`; commit: `{commit}`.",
        "",
    ]
    return "\n".join(lines)


CSV_FIELDS = (
    "method",
    "objects",
    "layouts",
    "episodes",
    "seeds",
    *(f"{m}_{s}" for m in METRICS for s in ("mean", "std")),
    "paper_row",
    *(f"paper_{m}_{s}" for m in METRICS for s in ("mean", "std")),
    "command",
    "git_commit",
)


def render_csv(rows: list[dict], command: str, commit: str) -> str:
    """One line per eval row, tandem's units (SR, CP fractions; ED s), the paper's converted to them."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        paper = r.get("paper") or {}
        line = {"method": r["method"], "objects": r["objects"], "layouts": row_layouts(r)}
        line.update(episodes=r.get("episodes"), seeds=r.get("seeds"))
        for m in METRICS:
            for s in ("mean", "std"):
                line[f"{m}_{s}"] = r[m][s]
                line[f"paper_{m}_{s}"] = paper[m][s] if paper else ""
        line.update(paper_row=paper.get("row", ""), command=command, git_commit=commit)
        w.writerow(line)
    return buf.getvalue()


def write_table(rows: list[dict], out_dir: str | Path, command: str, commit: str) -> dict[str, Path]:
    """Write ``table1.md``, ``table1.csv`` and ``table1.json`` (the rows, with ``layouts`` and
    ``paper``) atomically."""
    out = Path(out_dir)
    paths = {"md": out / "table1.md", "csv": out / "table1.csv", "json": out / "table1.json"}
    rows = [{**r, "layouts": row_layouts(r)} for r in rows]
    atomic_write_text(paths["md"], render_markdown(rows, command, commit))
    atomic_write_text(paths["csv"], render_csv(rows, command, commit))
    atomic_write_text(paths["json"], json.dumps(rows, indent=2) + "\n")
    return paths
