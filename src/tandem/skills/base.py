"""What every skill shares: reward terms of the paper's template, scales, and arm mirroring.

Reward template (Wan et al., Sec. 3.2), each term a pure function, scaled in config:

    r = r_contact + r_goal + r_suc - c_energy
    r_contact = a_c (1 - tanh(d_c / 0.2))
    r_goal    = a_p (1 - tanh(d_p / 0.05)) + a_r (1 - tanh(d_r / sigma_r))
    r_suc     = a_s 1[success]
    c_energy  = c_e sum_i |tau_i qdot_i|
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tandem.sim import constants as C

SUCCESS_POS = 0.05
"""Success: object within this distance of its target, m (paper)."""
SUCCESS_ROT = 0.1
"""... and within this angle of its target yaw, rad (paper)."""


@dataclass(frozen=True)
class RewardScales:
    """Scales of the reward terms; a term with scale 0 is off but still logged."""

    contact: float = 1.0
    """a_c: end-effector to contact-point closeness, 1 - tanh(d_c / sigma_c)."""
    sigma_contact: float = 0.2
    pos: float = 1.0
    """a_p: object-to-goal position, 1 - tanh(d_p / 0.05)."""
    sigma_pos: float = 0.05
    pos_coarse: float = 1.0
    """Extra shaping: 1 - tanh(d_p / 0.3). The paper's 0.05 m term is flat beyond ~0.15 m,
    and pushes here span up to 0.5 m; this term gives the gradient there."""
    sigma_pos_coarse: float = 0.3
    rot: float = 0.0
    """a_r: object-to-goal yaw, 1 - tanh(d_r / sigma_r)."""
    sigma_rot: float = 0.5
    success: float = 2.0
    """a_s: bonus for every step the object is within tolerance of its target."""
    energy: float = 5e-5
    """c_e: penalty per watt of sum_i |tau_i qd_i| of the skill's arms. At 2e-4 the energy term
    of a scripted push (-0.015 per step) matched the contact reward far from the box (0.018), and
    push had not learned after 1.35 M steps; hence the smaller default."""


def tanh_kernel(d: np.ndarray, sigma: float) -> np.ndarray:
    """1 - tanh(d / sigma): 1 at d = 0, falling to 0 far away."""
    return 1.0 - np.tanh(np.asarray(d) / sigma)


def reward_terms(
    scales: RewardScales,
    d_c: np.ndarray,
    d_p: np.ndarray,
    d_r: np.ndarray,
    success: np.ndarray,
    power: np.ndarray,
) -> dict[str, np.ndarray]:
    """The named, scaled reward terms [N] each; their sum is the reward (energy negative)."""
    return {
        "r_contact": scales.contact * tanh_kernel(d_c, scales.sigma_contact),
        "r_pos": scales.pos * tanh_kernel(d_p, scales.sigma_pos),
        "r_pos_coarse": scales.pos_coarse * tanh_kernel(d_p, scales.sigma_pos_coarse),
        "r_rot": scales.rot * tanh_kernel(d_r, scales.sigma_rot),
        "r_suc": scales.success * success.astype(np.float64),
        "c_energy": -scales.energy * power,
    }


def angle_diff(a: np.ndarray, b: np.ndarray, period: float = 2 * np.pi) -> np.ndarray:
    """Smallest |a - b| for angles that repeat every ``period`` rad."""
    d = (np.asarray(a) - np.asarray(b) + period / 2) % period - period / 2
    return np.abs(d)


# ---------------------------------------------------------------------------- goal sampling
def goal_in_region(rng: np.random.Generator, rect, start_xy: np.ndarray, min_distance: float) -> np.ndarray:
    """A goal (x, y) uniform in ``rect``, redrawn (up to 100 times) until ``min_distance`` from start."""
    for _ in range(100):
        g = np.array([rng.uniform(*rect.x), rng.uniform(*rect.y)])
        if np.linalg.norm(g - start_xy) >= min_distance:
            break
    return g


def start_yaw_needing_turn(rng: np.random.Generator, yaw: float, target: float, min_turn: float) -> float:
    """``yaw``, redrawn (up to 100 times) until it is at least ``min_turn`` from ``target`` mod pi/2."""
    for _ in range(100):
        if angle_diff(yaw, target, np.pi / 2) >= min_turn:
            break
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
    return yaw


# ---------------------------------------------------------------------------- mirroring
_Q_SIGN = np.array([1.0, -1.0, 1.0, -1.0])  # reflection y -> -y acts on (w, x, y, z) so
_Y_SIGN = np.array([1.0, -1.0, 1.0])
_W_SIGN = np.array([-1.0, 1.0, -1.0])  # an angular velocity: a pseudo-vector (world or body frame)


def mirror_observation(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The observation of the mirror-image scene (about y = 0): arms swap, y and yaws flip.

    A single-arm skill trained on the right arm acts with the left arm by reading the
    mirrored observation; its pad targets are mirrored back (``skills.task.mirror_targets``).
    """
    signs = np.asarray(C.MIRROR_SIGNS)
    out = {}
    for key, v in obs.items():
        if key in ("q", "qd"):
            out[key] = v[:, ::-1] * signs
        elif key in ("ee_pos", "ee_linvel"):
            out[key] = v[:, ::-1] * _Y_SIGN
        elif key == "ee_quat":
            out[key] = v[:, ::-1] * _Q_SIGN
        elif key == "ee_yaw":
            out[key] = -v[:, ::-1]
        elif key in ("pad_force", "pad_box_contact"):
            out[key] = v[:, ::-1]
        elif key in ("box_pos", "box_linvel"):
            out[key] = v * _Y_SIGN
        elif key == "box_angvel":
            out[key] = v * _W_SIGN
        elif key == "box_quat":
            out[key] = v * _Q_SIGN
        elif key == "box_yaw":
            out[key] = -v
        else:
            out[key] = v
    return out


def mirror_free_joint(qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box's free-joint state [n, 7] (position, quaternion w x y z) and velocity [n, 6]
    (linear, angular) in the mirror-image scene, as :func:`mirror_observation` mirrors them."""
    return (
        np.concatenate([qpos[:, :3] * _Y_SIGN, qpos[:, 3:] * _Q_SIGN], axis=1),
        np.concatenate([qvel[:, :3] * _Y_SIGN, qvel[:, 3:] * _W_SIGN], axis=1),
    )
