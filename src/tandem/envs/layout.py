"""Sample where the boxes start: region, position, yaw, size, mass and friction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tandem.config import REGIONS, SceneConfig


@dataclass
class Layout:
    """One episode's boxes (K of them), in the world frame."""

    pos: np.ndarray
    """Box centres [K, 3], m (z = half the height: resting on the table)."""
    yaw: np.ndarray
    """Box yaws [K], rad, in [-pi/4, pi/4) (a box looks the same turned by pi/2)."""
    size: np.ndarray
    """Full side lengths [K, 3], m."""
    mass: np.ndarray
    """[K], kg."""
    friction: np.ndarray
    """Sliding friction coefficients [K]."""
    region: list[str]
    """Region name of each box, one of ``config.REGIONS`` (a skill task's neighbour box also
    ``"slot<k>"`` or ``"parked"``: ``tandem.skills.neighbour``)."""


def half_diagonal(size: np.ndarray) -> np.ndarray:
    """Radius of the footprint's circumscribed circle, [...], m, for sizes [..., 3]."""
    return 0.5 * np.hypot(size[..., 0], size[..., 1])


def sample_layout(
    rng: np.random.Generator,
    scene: SceneConfig,
    regions: tuple[str, ...] | None = None,
    yaw_range: tuple[float, float] = (-np.pi / 4, np.pi / 4),
    max_tries: int = 200,
    max_redraws: int = 20,
) -> Layout:
    """Draw a layout of ``scene.n_boxes`` boxes, each in a region drawn from ``regions``.

    Boxes never overlap each other or the bin (tested on circumscribed circles), so every
    layout is physically valid at rest. ``regions`` defaults to all of ``REGIONS``; a tuple
    of K names pins box k to ``regions[k]`` when its length equals the number of boxes.
    A box that fits in no allowed region beside the earlier ones (two of the largest boxes
    can block every region) makes the whole layout be drawn again from ``rng``, at most
    ``max_redraws`` times; layouts drawn at the first try are unchanged by this.
    """
    choices = REGIONS if regions is None else regions
    for name in choices:
        scene.region(name)  # raises on an unknown name
    for _ in range(max_redraws):
        layout = _draw(rng, scene, choices, regions is not None and len(regions) == scene.n_boxes, yaw_range, max_tries)
        if layout is not None:
            return layout
    raise RuntimeError(
        f"could not place {scene.n_boxes} boxes in regions {list(choices)} clear of the bin and of each "
        f"other in {max_redraws} draws of {max_tries} tries: enlarge the regions or shrink scene.box_footprint "
        f"(now {scene.box_footprint})"
    )


def _draw(rng, scene, choices, pinned, yaw_range, max_tries) -> Layout | None:
    k = scene.n_boxes
    bin_half = scene.bin_half + scene.bin_wall_thickness
    bin_xy = np.asarray(scene.bin_center)
    size = np.stack(
        [
            rng.uniform(*scene.box_footprint, k),
            rng.uniform(*scene.box_footprint, k),
            rng.uniform(*scene.box_height, k),
        ],
        -1,
    )
    mass = rng.uniform(*scene.box_mass, k)
    friction = rng.uniform(*scene.box_friction, k)
    yaw = rng.uniform(*yaw_range, k)
    names = list(choices) if pinned else [str(rng.choice(choices)) for _ in range(k)]
    pos = np.zeros((k, 3))
    pos[:, 2] = size[:, 2] / 2
    r = half_diagonal(size)
    for i in range(k):
        # A box that cannot fit beside the earlier ones in its region moves to another region.
        fallbacks = [] if pinned else [c for c in rng.permutation(choices) if c != names[i]]
        for name in [names[i], *fallbacks]:
            xy = _place(rng, scene.region(name), r[i], pos[:i, :2], r[:i], bin_xy, bin_half, max_tries)
            if xy is not None:
                pos[i, :2], names[i] = xy, str(name)
                break
        else:
            return None
    return Layout(pos=pos, yaw=yaw, size=size, mass=mass, friction=friction, region=names)


def _place(rng, rect, radius, others_xy, others_r, bin_xy, bin_half, max_tries) -> np.ndarray | None:
    for _ in range(max_tries):
        xy = np.array([rng.uniform(*rect.x), rng.uniform(*rect.y)])
        near_bin = np.all(np.abs(xy - bin_xy) < bin_half + radius + 0.01)
        clash = np.any(np.linalg.norm(others_xy - xy, axis=-1) < others_r + radius + 0.01)
        if not near_bin and not clash:
            return xy
    return None
