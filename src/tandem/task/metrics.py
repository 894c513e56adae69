"""Task metrics as pure functions: success (SR), completion progress (CP), duration (ED).

Stages of one object, in their optimal order (the order the task has to achieve them):

1. ``reachable``: the object's centre is in the shared region (both arms reach it);
2. ``aligned``: its yaw is within 0.1 rad of a lifting yaw (0 modulo pi/2);
3. ``in_bin``: it rests inside the bin (on its floor, or on the other box).

An object reaches stage k when stages 1..k all hold at once; an object in the bin has all
three (it was necessarily lifted from the shared region). A stage that already holds at the
start of an episode counts as completed: an object that starts in the shared region and
aligned has 2 of its 3 stages done before any skill runs. CP of an episode is the mean over
objects of (highest stage reached during the episode) / 3, so CP is 1 exactly when every
object reached the bin. Success is all objects in the bin, at rest, by the time limit. ED is
the time of success, or the time limit on failure.
"""

from __future__ import annotations

import numpy as np

from tandem.config import SceneConfig

STAGES = ("reachable", "aligned", "in_bin")
ALIGN_TOL = 0.1
"""Aligned: |yaw| modulo pi/2 within this, rad (the success tolerance of the paper)."""
REST_SPEED = 0.05
"""At rest: linear speed below this, m/s."""


STACK_CLEARANCE = 0.20
"""A box counts as set down in the bin while its bottom is below this height, m: on the bin
floor, or on a box already in the bin (the expert sets two boxes side by side; a box set down
on the other still counts)."""


def in_bin(box_pos: np.ndarray, box_size: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[..., K] bool: box centres [..., K, 3] inside the bin's walls, set down (see STACK_CLEARANCE)."""
    half = scene.bin_half
    d = np.abs(box_pos[..., :2] - np.asarray(scene.bin_center))
    low = box_pos[..., 2] - box_size[..., 2] / 2 < STACK_CLEARANCE
    return (d < half).all(-1) & low


def object_stage(box_pos: np.ndarray, box_yaw: np.ndarray, box_size: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """Highest stage each object holds now, [..., K] int in 0..3 (0: not even reachable)."""
    shared = scene.shared.contains(box_pos[..., :2])
    aligned = np.abs(box_yaw) < ALIGN_TOL  # box_yaw is already wrapped to [-pi/4, pi/4)
    inside = in_bin(box_pos, box_size, scene)
    stage = np.where(shared, 1, 0) + np.where(shared & aligned, 1, 0)
    return np.where(inside, 3, stage)


def completion_progress(max_stage: np.ndarray) -> np.ndarray:
    """CP [...] in [0, 1] from the highest stage each object reached, [..., K]."""
    return np.asarray(max_stage, dtype=float).mean(-1) / len(STAGES)


def task_success(box_pos: np.ndarray, box_linvel: np.ndarray, box_size: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[...] bool: every object in the bin and at rest."""
    rest = np.linalg.norm(box_linvel, axis=-1) < REST_SPEED
    return (in_bin(box_pos, box_size, scene) & rest).all(-1)


def episode_duration(success_time: np.ndarray, time_limit: float) -> np.ndarray:
    """ED [...] in s: the time of success, or the time limit where success_time is NaN."""
    t = np.asarray(success_time, dtype=float)
    return np.where(np.isnan(t), time_limit, np.minimum(t, time_limit))
