"""Reproducible task layouts, with evaluation layouts disjoint from the ones used for data.

Layout ``i`` of a split comes from the random stream (SPLIT_SEEDS[split], seed, i): the same
(split, seed, i) always gives the same layout, and no two splits share a stream: ``train``
for demonstrations and training, ``validation`` for iterating on methods and settings,
``eval`` (held out) for the final numbers only.

Each object count has its layout distributions (:data:`LAYOUTS`, the first the default):

- one object, ``default``: the box starts in the left-only, right-only or shared region, with
  any yaw (most need turning before a lift);
- two objects, ``mixed`` (the default; every two-object result before the distributions
  were named): each box in a region drawn from all three, so the two often compete for the
  shared region;
- two objects, ``sides``: one box in each one-arm region (which box where drawn per layout),
  the paper's example where both arms can push at once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tandem.config import ConfigError, SceneConfig
from tandem.envs.layout import Layout, sample_layout
from tandem.task.spec import check_objects

SPLIT_SEEDS = {"train": 11, "eval": 29, "validation": 47}
"""Split -> the first word of its random streams."""


def _any_region(rng: np.random.Generator, scene: SceneConfig) -> Layout:
    return sample_layout(rng, scene)


def _sides(rng: np.random.Generator, scene: SceneConfig) -> Layout:
    lay = sample_layout(rng, scene, regions=("left_only", "right_only"))
    if rng.random() < 0.5:  # which box starts on which side
        lay = Layout(
            pos=lay.pos[::-1].copy(),
            yaw=lay.yaw[::-1].copy(),
            size=lay.size[::-1].copy(),
            mass=lay.mass[::-1].copy(),
            friction=lay.friction[::-1].copy(),
            region=lay.region[::-1],
        )
    return lay


SAMPLERS: dict[int, dict[str, Callable[[np.random.Generator, SceneConfig], Layout]]] = {
    1: {"default": _any_region},
    2: {"mixed": _any_region, "sides": _sides},
}
"""Object count -> layout distribution name -> sampler(rng, scene); the first name is the default."""
LAYOUTS: dict[int, tuple[str, ...]] = {k: tuple(v) for k, v in SAMPLERS.items()}
"""Object count -> the names of its layout distributions, the default first."""


def default_layouts(objects: int) -> str:
    """The default layout distribution for ``objects`` boxes."""
    return LAYOUTS[objects][0]


def resolve_layouts(layouts: str | None, objects: int, flag: str = "--layouts") -> str:
    """``layouts``, or the default for ``objects`` when None; a clear error when not accepted."""
    check_objects(objects, "--objects")
    if objects not in LAYOUTS:
        raise ConfigError(f"--objects {objects!r}: no layout distribution for it yet (accepted {sorted(LAYOUTS)})")
    if layouts is None:
        return default_layouts(objects)
    if layouts not in LAYOUTS[objects]:
        raise ConfigError(
            f"{flag} {layouts!r} for {objects} object(s): accepted {', '.join(LAYOUTS[objects])}"
            + "".join(f"; with {k} object(s): {', '.join(v)}" for k, v in LAYOUTS.items() if k != objects)
        )
    return layouts


def task_layout(scene: SceneConfig, split: str, seed: int, index: int, layouts: str | None = None) -> Layout:
    """Layout ``index`` of ``split`` ("train", "validation" or "eval"), drawn from the
    distribution ``layouts`` for ``scene.n_boxes`` boxes (None: the default).

    The random stream is keyed by (split, seed, index), not by the distribution. So index i of
    ``sides`` and of ``mixed`` draws the same boxes (sizes, masses, frictions, yaws) and places
    them differently: the two mixes' results are paired by layout, not independent samples,
    and a scheduler's validation decisions from a ``mixed`` demo have a ``sides`` twin with the
    same boxes among its training demos. Keying by the distribution too would change every
    layout, and with it every shipped result (found in session 39; left as it is)."""
    if split not in SPLIT_SEEDS:
        raise ValueError(f"split {split!r}: accepted {sorted(SPLIT_SEEDS)}")
    name = resolve_layouts(layouts, scene.n_boxes)
    rng = np.random.default_rng([SPLIT_SEEDS[split], int(seed), int(index)])
    return SAMPLERS[scene.n_boxes][name](rng, scene)


def task_layouts(
    scene: SceneConfig, split: str, seed: int, start: int, count: int, layouts: str | None = None
) -> list[Layout]:
    """Layouts ``start`` to ``start + count - 1`` of ``split`` (see :func:`task_layout`)."""
    return [task_layout(scene, split, seed, i, layouts) for i in range(start, start + count)]
