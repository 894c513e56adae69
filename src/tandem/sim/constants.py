"""Every MJCF name tandem uses, in one place: task code never spells a name twice."""

from __future__ import annotations

ARMS = ("left", "right")
"""Arm names. The left arm stands at +y, the right arm at -y; index 0 is left."""

N_ARM_JOINTS = 7

# Panda limits (Franka datasheet; as in MuJoCo Menagerie's panda.xml).
JOINT_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
JOINT_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
TORQUE_LIMIT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
VELOCITY_LIMIT = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)

# Joint-space map of a reflection about the plane y = 0 between the arms: a configuration q of
# one arm and MIRROR_SIGNS * q of the other are mirror images (hinges about axes in the
# mirror plane keep their angle, the others flip).
MIRROR_SIGNS = (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)

# Home posture of the right arm: pad 0.46 m in front of its base, 0.28 m up, flange down. The left arm's is
# MIRROR_SIGNS * HOME_RIGHT.
HOME_RIGHT = (0.0, -0.25, 0.0, -2.35, 0.0, 2.1, 0.0)

TABLE = "table"
BIN = "bin"
BIN_GEOMS = ("bin/floor", "bin/wall_xn", "bin/wall_xp", "bin/wall_yn", "bin/wall_yp")
FLOOR = "floor"

# Collision bits. Two geoms collide when (contype1 & conaffinity2) or (contype2 & conaffinity1).
BIT_STATIC, BIT_BOX, BIT_LEFT, BIT_RIGHT = 1, 2, 4, 8


def joint(arm: str, i: int) -> str:
    """Name of joint ``i`` (1..7) of ``arm``."""
    return f"{arm}/joint{i}"


def actuator(arm: str, i: int) -> str:
    """Name of the torque motor on joint ``i`` (1..7) of ``arm``."""
    return f"{arm}/motor{i}"


def link(arm: str, i: int) -> str:
    """Name of link body ``i`` (0..7) of ``arm``."""
    return f"{arm}/link{i}"


def ee_site(arm: str) -> str:
    """Site at the centre of ``arm``'s pad: the end-effector frame the OSC controls."""
    return f"{arm}/ee"


def pad_geom(arm: str) -> str:
    return f"{arm}/pad"


def paddle_body(arm: str) -> str:
    """The body of ``arm``'s paddle: the bar from the flange and the pad at its end."""
    return f"{arm}/paddle"


def paddle_box_contact(arm: str, k: int) -> str:
    """Contact sensor: how many contacts ``arm``'s paddle (bar or pad) has with box ``k``."""
    return f"{arm}/paddle_box{k}"


def pad_touch(arm: str) -> str:
    """Touch sensor of ``arm``'s pad: summed normal contact force, N."""
    return f"{arm}/pad_touch"


def box_body(k: int) -> str:
    return f"box{k}"


def box_geom(k: int) -> str:
    return f"box{k}/geom"


def box_joint(k: int) -> str:
    return f"box{k}/free"
