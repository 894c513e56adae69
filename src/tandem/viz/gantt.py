"""Per-arm schedule charts: a two-lane Gantt chart of one episode's skills, to PNG."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from tandem.skills import registry  # noqa: E402

OUTCOME_MARK = {
    "success": "",
    "timeout": " (t/o)",
    "dropped": " (drop)",
    "off_table": " (off)",
    "preempted": "",
    "unfinished": "",
}


def _as_dict(seg) -> dict:
    return seg if isinstance(seg, dict) else dataclasses.asdict(seg)


def plot_schedule(schedule, path: str | Path, title: str = "", time_limit: float | None = None) -> Path:
    """Draw ``schedule`` (per arm [left, right], a list of segments or their dicts) to PNG."""
    colours = registry.colours()  # the skill registry's, in id order
    fig, ax = plt.subplots(figsize=(10, 2.6))
    end = 0.0
    for lane, segs in enumerate(schedule):
        y = 1 - lane
        for seg in map(_as_dict, segs):
            w = seg["end"] - seg["start"]
            end = max(end, seg["end"])
            ax.barh(
                y,
                w,
                left=seg["start"],
                height=0.6,
                color=colours.get(seg["skill"], "#999999"),
                edgecolor="k",
                linewidth=0.5,
            )
            if seg["skill"] != registry.WAIT and w > 0.25:
                ax.text(
                    seg["start"] + w / 2,
                    y,
                    f"{seg['skill']} o{seg['obj']}{OUTCOME_MARK.get(seg['outcome'], '')}",
                    ha="center",
                    va="center",
                    fontsize=7,
                )
    ax.set_yticks([1, 0], ["left arm", "right arm"])
    ax.set_xlabel("time (s)")
    ax.set_xlim(0, max(time_limit or 0.0, end))
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    ax.legend(handles, colours.keys(), ncol=len(colours), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
