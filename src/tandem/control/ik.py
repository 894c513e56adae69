"""Inverse kinematics of one arm's pad pose: reachability checks for regions and grasp poses.

Damped least squares on the hinge-chain Jacobian, from the arm's home posture, within the
joint limits. Used by the tests (regions, staging slots) and by anyone who needs to know
whether a pad pose can be reached; nothing in the control loop depends on it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from tandem.control.osc import hinge_jacobian, orientation_error, yaw_down_rotation
from tandem.sim import constants as C

LO, HI = np.asarray(C.JOINT_LOWER), np.asarray(C.JOINT_UPPER)
MIRROR = np.asarray(C.MIRROR_SIGNS)
POS_TOL = 0.005
"""A pose counts as reached within this position error, m."""
ROT_TOL = 0.05
"""... and this orientation error, rad."""


def arm_ids(model: mujoco.MjModel, arm: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint ids, qpos addresses and dof addresses [7] of ``arm``'s hinges."""
    jid = np.array([model.joint(C.joint(arm, i)).id for i in range(1, 8)])
    return jid, model.jnt_qposadr[jid], model.jnt_dofadr[jid]


def home_q(arm: str) -> np.ndarray:
    """The home posture [7] of ``arm``, rad."""
    return np.asarray(C.HOME_RIGHT) * (MIRROR if arm == "left" else 1.0)


def solve_pad_pose(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    arm: str,
    pos: np.ndarray,
    yaw: float,
    iters: int = 150,
    damping: float = 0.05,
) -> bool:
    """Move ``arm``'s joints in ``data`` towards the pad pose (``pos`` [3] m, flange down, pad
    yaw ``yaw`` rad); True when it converged within ``POS_TOL`` and ``ROT_TOL``.

    On return ``data.qpos`` holds the last iterate (the solution when True) and the
    kinematics in ``data`` are those of the iterate before it.
    """
    jid, qadr, _ = arm_ids(model, arm)
    site = model.site(C.ee_site(arm)).id
    data.qpos[qadr] = home_q(arm)
    rot_t = yaw_down_rotation(np.asarray(yaw))
    for _ in range(iters):
        mujoco.mj_kinematics(model, data)
        p = data.site_xpos[site]
        r = data.site_xmat[site].reshape(3, 3)
        e = np.concatenate([pos - p, orientation_error(rot_t, r)])
        if np.linalg.norm(e[:3]) < POS_TOL and np.linalg.norm(e[3:]) < ROT_TOL:
            return True
        jac = hinge_jacobian(data.xaxis[jid], data.xanchor[jid], p)
        e = e * min(1.0, 0.2 / np.linalg.norm(e))  # bounded steps
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), e)
        data.qpos[qadr] = np.clip(data.qpos[qadr] + dq, LO, HI)
    return False
