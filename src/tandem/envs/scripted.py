"""Scripted end-effector motions, for the demo video, the benchmark and controller tests."""

from __future__ import annotations

import numpy as np

from tandem.envs.batched import BimanualEnv


def sweep_targets(env: BimanualEnv, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Both pads push and rub the first box from its two y sides at time ``t`` (s).

    Each arm circles a point just outside its face of box 0 at pad height (period 2 s), so the
    pad presses up to 3 cm into the face for part of every circle, and turns its pad face
    towards the box. Contacts keep happening. Returns positions [N, 2, 3] and yaws [N, 2].
    """
    obs = env.observe()
    box = obs["box_pos"][:, 0]
    half_w = obs["box_size"][:, 0, 1] / 2
    n = env.num_envs
    side = np.array([1.0, -1.0])  # left arm works the +y side, right arm the -y side
    phase = 2 * np.pi * t / 2.0 + np.arange(n)[:, None] * 0.37
    pos = np.empty((n, 2, 3))
    pos[..., 0] = box[:, None, 0] + 0.08 * np.cos(phase)
    pos[..., 1] = box[:, None, 1] + side * (half_w[:, None] + 0.04 + 0.07 * np.sin(phase))
    pos[..., 2] = 0.07
    yaw = np.broadcast_to(side * -np.pi / 2, (n, 2)) + 0.3 * np.sin(phase)
    return pos, yaw


def pick_place_targets(
    t: float, box_xy: np.ndarray, box_size: np.ndarray, bin_xy, depth: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """A scripted bimanual squeeze-lift-carry-place of a yaw-0 box into the bin at time ``t`` (s).

    Phases: approach beside the box (0-1 s), squeeze (1-1.5), lift to clear the walls
    (1.5-2.5), carry over the bin (2.5-5), lower (5-6), release (6-6.5), retreat up (6.5-).
    ``depth`` (m) is how far past each face the pad targets go: with the OSC stiffness that
    caps the squeeze force (~20 N at 3 cm). Args: box_xy [N, 2], box_size [N, 3] (full sides).
    Returns pad positions [N, 2, 3] and yaws [N, 2].
    """
    n = box_xy.shape[0]
    side = np.array([1.0, -1.0])  # the left pad works the box's +y face
    half_w, h = box_size[:, 1] / 2, box_size[:, 2]

    def ramp(t0, t1):
        return float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))

    gap = 0.05 * (1 - ramp(1.0, 1.5)) - depth * ramp(1.0, 1.5) + (0.05 + depth) * ramp(6.0, 6.5)
    carry = ramp(2.5, 5.0)
    lift = 0.14 * ramp(1.5, 2.5) - 0.14 * ramp(5.0, 6.0) + 0.2 * ramp(6.5, 7.5)
    bin_xy = np.asarray(bin_xy, dtype=float)
    centre = box_xy * (1 - carry) + bin_xy[None] * carry
    pos = np.empty((n, 2, 3))
    pos[..., 0] = centre[:, None, 0]
    pos[..., 1] = centre[:, None, 1] + side * (half_w[:, None] + 0.01 + gap)
    floor = 0.02 * carry  # the bin floor is 2 cm thick
    pos[..., 2] = np.maximum(h / 2, 0.055)[:, None] + lift + floor
    yaw = np.broadcast_to(side * -np.pi / 2, (n, 2)).copy()
    return pos, yaw
