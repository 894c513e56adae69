"""The scripted ``wait`` skill: an arm holds its pad where it is (not learned).

It occupies one arm, takes no omega, never fails, and ends when the executor says so (or at
its time limit). Its "policy" keeps the arm's current pose target unchanged.
"""

from __future__ import annotations

import numpy as np

NAME = "wait"
TIMEOUT_S = 1.0
"""A wait re-plans after this long unless the executor ends it sooner, s."""


def wait_targets(target_pos: np.ndarray, target_yaw: np.ndarray, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """The waiting arm's targets [N, 3] and yaw [N]: the ones it already has."""
    return target_pos[:, arm].copy(), target_yaw[:, arm].copy()
