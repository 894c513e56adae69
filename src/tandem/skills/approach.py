"""The scripted ``approach`` skill (not learned): a pad goes to its pre-grasp pose beside a
box and holds it there, so that the arm is ready when a bimanual skill on that box starts.

The pose is the bimanual skills' own warm start (:func:`tandem.skills.bimanual.pregrasp_targets`):
the pad ``GAP`` outside the box face across y on its arm's side (the left arm's at +y), at mid
height, its face turned to the box. Beside a box that the other arm is still pushing, the
pose is taken at the push's goal with the box's yaw now, ``GAP_MOVING`` out, clear of the
box's arrival. A pad away from its target flies ``CLEARANCE`` above the box's top and comes
down once over it.

It occupies one arm, takes no omega and never fails. It ends (executor rules) with
``success`` once its pad is within ``TOLERANCE`` of the pose while the other arm holds its own
pose beside the same box or waits; ``preempted`` when the other arm's learned skill ends
(the expert then plans again: the box has arrived); ``timeout`` after ``TIMEOUT_S`` beside a
push, ``SETTLE_S`` otherwise.
"""

from __future__ import annotations

import numpy as np

from tandem.envs.box_pose import box_extent_along
from tandem.skills.bimanual import PAD_YAW_OFFSET, SIDE, GraspConfig

NAME = "approach"
GAP = 0.03
"""The pad's distance outside the face once the box stands still, m (bimanual warm starts
draw -0.02 to 0.04)."""
GAP_MOVING = 0.04
"""... while the other arm still pushes the box there, m. On 200 one-object validation layouts
(parallel expert, the approach library's bi_rotate at 5.8 M steps) 0.04 gave SR 0.98 and ED
4.79 s, 0.06 gave 0.955 and 4.93 s; the s20 prototype's 0.10 left more to close after the push."""
CLEARANCE = 0.05
"""A pad farther than ``OVER`` (xy) from its pose flies this far above the box's top, m."""
OVER = 0.04
TOLERANCE = 0.03
"""Ready within this of the pose, m."""
TIMEOUT_S = 4.0
"""Long enough to hold beside a whole push (about 2.4 s, issue 15)."""
SETTLE_S = 1.0
"""Without a push beside it, an approach ends after this even if not ready (a pad that cannot
get to its pose: the bimanual skill then starts from where it is), s."""


def targets(
    pad: np.ndarray,
    box_pos: np.ndarray,
    box_yaw: np.ndarray,
    box_size: np.ndarray,
    arm: np.ndarray,
    goal_xy: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pad targets of approaching arms: (pos [N, 3], yaw [N], ready [N] bool).

    pad [N, 3]: the pad now; box_pos [N, 3], box_yaw [N], box_size [N, 3]: its box;
    arm [N]: 0 left, 1 right; goal_xy [N, 2] with NaN rows where the box is not being pushed:
    where it is being pushed to.
    """
    n = pad.shape[0]
    centre = box_pos.copy()
    gap = np.full(n, GAP)
    if goal_xy is not None:
        moving = ~np.isnan(goal_xy[:, 0])
        centre[moving, :2] = goal_xy[moving]
        gap[moving] = GAP_MOVING
    centre[:, 2] = np.maximum(centre[:, 2], GraspConfig().min_height)
    half = box_extent_along(box_size, box_yaw, box_yaw + np.pi / 2)
    axis = np.stack([-np.sin(box_yaw), np.cos(box_yaw), np.zeros(n)], -1)
    pos = centre + (SIDE[arm] * (half + 0.01 + gap))[:, None] * axis
    ready = np.linalg.norm(pad - pos, axis=1) < TOLERANCE
    away = np.linalg.norm(pad[:, :2] - pos[:, :2], axis=1) > OVER
    top = box_pos[:, 2] + box_size[:, 2] / 2 + CLEARANCE
    pos[away, 2] = np.maximum(pos[away, 2], top[away])
    return pos, box_yaw + PAD_YAW_OFFSET[arm], ready
