"""Reproducible task layouts, with evaluation layouts disjoint from the ones used for data.

Layout ``i`` of a split comes from the random stream (SPLIT_SEEDS[split], seed, i): the same
(split, seed, i) always gives the same layout, and the two splits never share a stream.
Objects start in the left-only, right-only or shared region, with any yaw (most need turning
before a lift), and two objects compete for the arms.
"""

from __future__ import annotations

import numpy as np

from tandem.config import SceneConfig
from tandem.envs.layout import Layout, sample_layout

SPLIT_SEEDS = {"train": 11, "eval": 29}


def task_layout(scene: SceneConfig, split: str, seed: int, index: int) -> Layout:
    """Layout ``index`` of ``split`` ("train" for demonstrations, "eval" for evaluation)."""
    if split not in SPLIT_SEEDS:
        raise ValueError(f"split {split!r}: accepted {sorted(SPLIT_SEEDS)}")
    rng = np.random.default_rng([SPLIT_SEEDS[split], int(seed), int(index)])
    return sample_layout(rng, scene)


def task_layouts(scene: SceneConfig, split: str, seed: int, start: int, count: int) -> list[Layout]:
    return [task_layout(scene, split, seed, i) for i in range(start, start + count)]
