"""Top view of the table: regions, staging slots, bin, arm bases and reach circles, to PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

from tandem.config import REGIONS, SceneConfig  # noqa: E402

REGION_COLOURS = {"left_only": "#4c78a8", "right_only": "#f58518", "shared": "#54a24b"}
SLOT_COLOUR = "#b22222"


def plot_scene(scene: SceneConfig, path: str | Path) -> Path:
    """Draw the table top seen from above (x up, y to the left, as from the bases' side)."""
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    tx0, tx1 = scene.table_x
    w = scene.table_half_width
    # Plot axes: horizontal = -y (so the left arm is on the left), vertical = x.
    ax.add_patch(mpatches.Rectangle((-w, tx0), 2 * w, tx1 - tx0, color="#d8c3a5", label="table"))
    for name in REGIONS:
        r = scene.region(name)
        ax.add_patch(
            mpatches.Rectangle(
                (-r.y[1], r.x[0]),
                r.y[1] - r.y[0],
                r.x[1] - r.x[0],
                alpha=0.6,
                color=REGION_COLOURS[name],
                label=name,
            )
        )
    # Staging slots: the largest footprint aligned (solid) and at any yaw (dotted circle).
    side = scene.box_footprint[1]
    for i, (sx, sy) in enumerate(scene.staging_slots):
        ax.add_patch(
            mpatches.Rectangle(
                (-sy - side / 2, sx - side / 2),
                side,
                side,
                fill=False,
                lw=1.8,
                ec=SLOT_COLOUR,
                label="staging slots (largest box)" if i == 0 else None,
            )
        )
        ax.add_patch(mpatches.Circle((-sy, sx), scene.box_radius_max, fill=False, ls=":", lw=1.2, ec=SLOT_COLOUR))
        ax.annotate(f"slot {i}", (-sy, sx), ha="center", va="center", fontsize=8, color=SLOT_COLOUR)
    hx, hy = scene.bin_half + scene.bin_wall_thickness
    bx, by = scene.bin_center
    ax.add_patch(mpatches.Rectangle((-by - hy, bx - hx), 2 * hy, 2 * hx, fill=False, lw=3, ec="#666666", label="bin"))
    for arm, sign, c in (("left", 1, "#4c78a8"), ("right", -1, "#f58518")):
        y = sign * scene.arm_base_y
        ax.plot([-y], [scene.arm_base_x], "s", ms=14, color=c, mec="k")
        ax.annotate(f"{arm} arm", (-y, scene.arm_base_x), textcoords="offset points", xytext=(0, -18), ha="center")
        ax.add_patch(mpatches.Circle((-y, scene.arm_base_x), scene.reach_radius, fill=False, ls="--", ec=c, lw=1.2))
    ax.set_xlim(-w - 0.1, w + 0.1)
    ax.set_ylim(tx0 - 0.1, tx1 + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("-y (m): left arm on the left")
    ax.set_ylabel("x (m)")
    ax.set_title("tandem scene, top view (dashed: pad reach; dotted: a slot's box at any yaw)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
