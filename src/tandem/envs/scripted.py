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


def squeeze_lift_targets(
    env: BimanualEnv, t: float, box_xy: np.ndarray, depth: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """A slow bimanual squeeze of box 0: approach (0-1 s), squeeze (1-2 s), lift (2-4 s), hold.

    Pads face the two y faces of a box that started at ``box_xy`` [N, 2] with yaw 0; ``depth``
    (m) is how far past each face the targets go, which sets the squeeze force through the OSC
    stiffness (capped so the force stays ~20 N). Returns [N, 2, 3] and [N, 2].
    """
    obs = env.observe()
    n = env.num_envs
    box = box_xy
    half_w = obs["box_size"][:, 0, 1] / 2
    side = np.array([1.0, -1.0])
    gap = np.where(t < 1.0, 0.06, -depth)
    lift = np.clip((t - 2.0) / 2.0, 0.0, 1.0) * 0.15
    pos = np.empty((n, 2, 3))
    pos[..., 0] = box[:, None, 0]
    pos[..., 1] = box[:, None, 1] + side * (half_w[:, None] + 0.01 + gap)
    pos[..., 2] = obs["box_size"][:, None, 0, 2] / 2 + lift
    yaw = np.broadcast_to(side * -np.pi / 2, (n, 2)).copy()
    return pos, yaw
