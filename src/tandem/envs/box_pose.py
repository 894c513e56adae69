"""A box's yaw from its orientation, wrapped to its footprint's symmetry, and its footprint's
extent along a direction: pure functions that the batched env's observations, the
perturbations' pose noise, the bimanual skills' grasps, the expert and the scheduler's slot
decoding share."""

from __future__ import annotations

import numpy as np


def wrap_box_yaw(yaw: np.ndarray) -> np.ndarray:
    """Wrap yaws to [-pi/4, pi/4): a box's footprint repeats every pi/2 (up to its aspect)."""
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


def quat_yaw(quat: np.ndarray) -> np.ndarray:
    """Yaw (rotation about world z) of quaternions [..., 4] (w, x, y, z), rad."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def box_yaw_and_size(box_quat: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wrapped yaws [N, K] of boxes of orientations [N, K, 4] and full sizes [N, K, 3], and the
    sizes along the wrapped yaw's axes [N, K, 3] (x and y swap after an odd number of quarter turns)."""
    raw_yaw = quat_yaw(box_quat)
    box_yaw = wrap_box_yaw(raw_yaw)
    quarter_turns = np.rint((raw_yaw - box_yaw) / (np.pi / 2)).astype(np.int64)
    odd = (quarter_turns % 2 == 1)[..., None]
    return box_yaw, np.where(odd, size[..., [1, 0, 2]], size)


def box_extent_along(size: np.ndarray, box_yaw: np.ndarray, axis_yaw: np.ndarray) -> np.ndarray:
    """Half extent of box footprints [N, 3] (full sides) along a world direction at axis_yaw, m."""
    d = axis_yaw - box_yaw
    return 0.5 * (np.abs(np.cos(d)) * size[:, 0] + np.abs(np.sin(d)) * size[:, 1])
