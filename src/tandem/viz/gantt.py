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


def _draw_lanes(ax, schedule, colours: dict[str, str]) -> float:
    """Draw one episode's two lanes on ``ax``; returns the end of its last segment (s)."""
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
    return end


def plot_schedule(schedule, path: str | Path, title: str = "", time_limit: float | None = None) -> Path:
    """Draw ``schedule`` (per arm [left, right], a list of segments or their dicts) to PNG."""
    return plot_schedules([(schedule, title)], path, time_limit=time_limit)


def plot_schedules(
    schedules: list[tuple[object, str]], path: str | Path, title: str = "", time_limit: float | None = None
) -> Path:
    """Draw several episodes' schedules, each ``(schedule, its title)``, one above the other on a
    shared time axis (the same layout run by several methods, say), to PNG."""
    if not schedules:
        raise ValueError("plot_schedules needs at least one schedule")
    colours = registry.colours()  # the skill registry's, in id order
    n = len(schedules)
    fig, axes = plt.subplots(n, 1, figsize=(10, 0.4 + 2.2 * n), sharex=True, squeeze=False)
    end = 0.0
    for ax, (schedule, sub) in zip(axes[:, 0], schedules, strict=True):
        end = max(end, _draw_lanes(ax, schedule, colours))
        ax.set_title(sub, fontsize=9)
    last = axes[-1, 0]
    last.set_xlabel("time (s)")
    last.set_xlim(0, max(time_limit or 0.0, end))
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    last.legend(handles, colours.keys(), ncol=len(colours), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
