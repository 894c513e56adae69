"""Table 1 as grouped bar charts: SR, CP and ED per method; the groups are the table's column
groups (one object; two objects, per layout distribution that has rows).

One PNG, three panels; error bars are the standard deviation over seeds. With ``paper=True``
each method with a paper row gets a hatched bar of the paper's number beside its own.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tandem.eval import methods as method_registry  # noqa: E402
from tandem.results.table import (  # noqa: E402
    METRIC_LABELS,
    METRICS,
    PERCENT,
    column_groups,
    method_key,
    row_key,
)
from tandem.task.layouts import default_layouts  # noqa: E402

METHOD_COLOURS = {m: method_registry.get(m).colour for m in method_registry.order()}
"""Fixed colours, so a method looks the same in every chart; others cycle through tab10."""


def _colour(method: str, i: int) -> str:
    return METHOD_COLOURS.get(method, plt.get_cmap("tab10")(i % 10))


def plot_bars(rows: list[dict], out: str | Path, paper: bool = False, title: str = "") -> Path:
    """Draw the eval ``rows`` (with their ``"paper"`` entries when ``paper``) to a PNG at ``out``."""
    if not rows:
        raise ValueError("no eval rows to plot")
    methods = sorted({r["method"] for r in rows}, key=method_key)
    by_key = {row_key(r): r for r in rows}
    groups = [(k, name) for k, name in column_groups(rows) if name is not None]
    # bars per group: each method, plus its paper bar when asked and the paper has the row;
    # the paper's bar stands in the default distribution's group
    slots: list[tuple[str, bool]] = []
    for m in methods:
        slots.append((m, False))
        if paper and any((by_key.get((m, k, name)) or {}).get("paper") for k, name in groups):
            slots.append((m, True))
    width = 0.8 / len(slots)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 3.8))
    for ax, metric in zip(axes, METRICS, strict=True):
        scale = 100.0 if PERCENT[metric] else 1.0
        for j, (m, is_paper) in enumerate(slots):
            xs, means, stds = [], [], []
            for g, (k, name) in enumerate(groups):
                r = by_key.get((m, k, name))
                if is_paper and name != default_layouts(k):
                    continue
                stat = (r.get("paper") or {}).get(metric) if (r and is_paper) else (r[metric] if r else None)
                if stat is None:
                    continue
                xs.append(g - 0.4 + width * (j + 0.5))
                means.append(stat["mean"] * scale)
                stds.append(stat["std"] * scale)
            colour = _colour(m, methods.index(m))
            ax.bar(
                xs,
                means,
                width,
                yerr=stds,
                capsize=2,
                color=colour,
                alpha=0.45 if is_paper else 1.0,
                hatch="//" if is_paper else None,
                edgecolor="k",
                linewidth=0.5,
                label=f"{m} (paper)" if is_paper else m,
            )
        ticks = [
            f"{k} object{'s' if k > 1 else ''}" + ("" if name == default_layouts(k) else f"\n({name})")
            for k, name in groups
        ]
        ax.set_xticks(np.arange(len(groups)), ticks)
        ax.set_ylabel(METRIC_LABELS[metric])
        if PERCENT[metric]:
            ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=min(len(labels), 6), fontsize=8, loc="lower center", bbox_to_anchor=(0.5, -0.02))
    fig.suptitle(title or ("tandem vs the paper (hatched)" if paper else "tandem, mean ± population std over seeds"))
    fig.tight_layout(rect=(0, 0.1 if len(labels) <= 6 else 0.16, 1, 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
