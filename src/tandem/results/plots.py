"""Table 1 as grouped bar charts: SR, CP and ED per method, one and two objects as the groups.

One PNG, three panels; error bars are the standard deviation over seeds. With ``paper=True``
each method with a paper row gets a hatched bar of the paper's number beside its own.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tandem.results.table import METRIC_LABELS, METRICS, OBJECTS, PERCENT, method_key  # noqa: E402

METHOD_COLOURS = {
    "expert": "#7f7f7f",
    "expert-sequential": "#bab0ac",
    "ours": "#54a24b",
    "sequential": "#4c78a8",
    "single-arm": "#f58518",
    "hrl": "#b279a2",
    "rl-scratch": "#e45756",
}
"""Fixed colours, so a method looks the same in every chart; others cycle through tab10."""


def _colour(method: str, i: int) -> str:
    return METHOD_COLOURS.get(method, plt.get_cmap("tab10")(i % 10))


def plot_bars(rows: list[dict], out: str | Path, paper: bool = False, title: str = "") -> Path:
    """Draw the eval ``rows`` (with their ``"paper"`` entries when ``paper``) to a PNG at ``out``."""
    if not rows:
        raise ValueError("no eval rows to plot")
    methods = sorted({r["method"] for r in rows}, key=method_key)
    by_key = {(r["method"], r["objects"]): r for r in rows}
    # bars per group: each method, plus its paper bar when asked and the paper has the row
    slots: list[tuple[str, bool]] = []
    for m in methods:
        slots.append((m, False))
        if paper and any((by_key.get((m, k)) or {}).get("paper") for k in OBJECTS):
            slots.append((m, True))
    width = 0.8 / len(slots)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 3.8))
    for ax, metric in zip(axes, METRICS, strict=True):
        scale = 100.0 if PERCENT[metric] else 1.0
        for j, (m, is_paper) in enumerate(slots):
            xs, means, stds = [], [], []
            for g, k in enumerate(OBJECTS):
                r = by_key.get((m, k))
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
        ax.set_xticks(np.arange(len(OBJECTS)), [f"{k} object{'s' if k > 1 else ''}" for k in OBJECTS])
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
