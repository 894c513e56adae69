"""Operational space control (Khatib 1987) as pure, batched numpy functions.

Every function takes arrays with any leading batch shape ``[...]`` (environments x arms) and
never loops in Python. The controller maps an end-effector pose target to joint torques:

    Lambda = (J M^-1 J^T + lambda I)^-1                   task-space inertia [..., 6, 6]
    F      = Lambda [kp_p e_p - kd_p v ; kp_r e_r - kd_r w] task-space wrench  [..., 6]
    tau    = J^T F + N^T M (kp_n (q_home - q) - kd_n qd) + h(q, qd)
    N^T    = I - J^T Jbar^T,  Jbar = M^-1 J^T Lambda      null-space projector [..., 7, 7]

with h the gravity and Coriolis forces (MuJoCo's ``qfrc_bias``), clipped to the torque limits.
"""

from __future__ import annotations

import numpy as np

from tandem.config import OSCConfig


def hinge_jacobian(axes: np.ndarray, anchors: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of ``point`` on a serial chain of hinges.

    Args:
        axes: world-frame unit joint axes [..., n, 3].
        anchors: world-frame points on the joint axes [..., n, 3], m.
        point: world-frame point driven by the chain [..., 3], m.

    Returns:
        [..., 6, n]: rows 0-2 the linear part (m/rad), rows 3-5 the angular part.
    """
    lin = np.cross(axes, point[..., None, :] - anchors)
    return np.concatenate([np.swapaxes(lin, -1, -2), np.swapaxes(axes, -1, -2)], axis=-2)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] to unit quaternions (w, x, y, z) [..., 4], w >= 0."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Shepperd's method: pick the largest of the four squared components for stability.
    t = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(t, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(t, k[..., None], -1)[..., 0], 1e-12)) * 2
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    cand = np.stack(
        [
            np.stack([s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s], -1),
            np.stack([(r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s], -1),
            np.stack([(r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s], -1),
            np.stack([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4], -1),
        ],
        -2,
    )
    q = np.take_along_axis(cand, k[..., None, None], -2)[..., 0, :]
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def orientation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, world frame, rad) that turns ``R`` into ``R_target``.

    Args:
        R_target, R: rotation matrices [..., 3, 3].

    Returns:
        [..., 3], with angle in [0, pi].
    """
    q = mat_to_quat(R_target @ np.swapaxes(R, -1, -2))
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(sin_half, q[..., :1])
    return np.where(sin_half > 1e-9, v / np.maximum(sin_half, 1e-12) * angle, 2 * v)


def clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale vectors [..., k] down to at most ``max_norm`` in length."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, max_norm / np.maximum(n, 1e-12))


def osc_torques(
    cfg: OSCConfig,
    jac: np.ndarray,
    mass: np.ndarray,
    bias: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    pos: np.ndarray,
    rot: np.ndarray,
    pos_target: np.ndarray,
    rot_target: np.ndarray,
    q_home: np.ndarray,
    torque_limit: np.ndarray,
) -> np.ndarray:
    """Joint torques that drive the end-effector to a pose target.

    Args:
        cfg: gains.
        jac: end-effector Jacobian [..., 6, n] (linear rows first).
        mass: joint-space inertia of the arm [..., n, n], kg m^2.
        bias: gravity + Coriolis joint forces [..., n], N m.
        q, qd: joint positions [..., n] (rad) and velocities [..., n] (rad/s).
        pos, rot: end-effector position [..., 3] (m) and rotation matrix [..., 3, 3].
        pos_target, rot_target: the pose target, same shapes.
        q_home: posture the null space is pulled towards [..., n] or [n], rad.
        torque_limit: symmetric limits [n], N m.

    Returns:
        Torques [..., n], N m, within the limits.
    """
    n = jac.shape[-1]
    minv = np.linalg.inv(mass)
    jt = np.swapaxes(jac, -1, -2)
    twist = (jac @ qd[..., None])[..., 0]
    e_pos = clip_norm(pos_target - pos, cfg.max_pos_error)
    e_rot = clip_norm(orientation_error(rot_target, rot), cfg.max_ori_error)
    kd_pos = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_pos)
    kd_rot = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_ori)
    acc = np.concatenate(
        [cfg.kp_pos * e_pos - kd_pos * twist[..., :3], cfg.kp_ori * e_rot - kd_rot * twist[..., 3:]], -1
    )
    lam_inv = jac @ minv @ jt + cfg.lambda_reg * np.eye(6)
    lam = np.linalg.inv(lam_inv)
    wrench = (lam @ acc[..., None])[..., 0]
    tau = (jt @ wrench[..., None])[..., 0]
    if cfg.kp_null > 0:
        kd_null = 2 * np.sqrt(cfg.kp_null)
        acc_null = cfg.kp_null * (q_home - q) - kd_null * qd
        tau_null = (mass @ acc_null[..., None])[..., 0]
        jbar = minv @ jt @ lam
        null_t = np.eye(n) - jt @ np.swapaxes(jbar, -1, -2)
        tau = tau + (null_t @ tau_null[..., None])[..., 0]
    tau = tau + bias
    return np.clip(tau, -torque_limit, torque_limit)


def yaw_down_rotation(yaw: np.ndarray) -> np.ndarray:
    """End-effector rotation with the flange pointing down and its x axis at ``yaw`` (rad).

    Args:
        yaw: [...], rad, measured in the world xy-plane from +x.

    Returns:
        [..., 3, 3]; columns are the end-effector's x, y, z axes in the world frame.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.zeros_like(c)
    o = np.ones_like(c)
    return np.stack([np.stack([c, s, z], -1), np.stack([s, -c, z], -1), np.stack([z, z, -o], -1)], -1)
