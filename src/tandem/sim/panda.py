"""A 7-DoF Franka Panda arm with a sideways paddle end-effector, built with ``mujoco.MjSpec``.

Kinematics, joint and torque limits and link inertias are the Panda's published figures
(Franka's datasheet; the identified inertias as in MuJoCo Menagerie's ``panda.xml``).
Collision geometry is capsules, which collide fast. There is no gripper: each arm ends in a
paddle (a 0.10 m stick along the flange and a 0.02 x 0.12 x 0.10 m pad 0.15 m below it whose
faces point along the flange's x axis), so lifting a box takes a squeeze by both arms.

The left arm is the exact mirror image of the right one about the plane y = 0: its link
frames are the same, its inertias and geoms are reflected, and its joint angles relate by
``constants.MIRROR_SIGNS``. A skill learned on one arm therefore serves the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tandem.sim import constants as C


@dataclass(frozen=True)
class LinkSpec:
    pos: tuple[float, float, float]
    """Origin in the parent link frame, m."""
    quat: tuple[float, float, float, float]
    """Orientation in the parent link frame (w, x, y, z), unnormalised."""
    mass: float
    com: tuple[float, float, float]
    fullinertia: tuple[float, float, float, float, float, float]
    """(ixx, iyy, izz, ixy, ixz, iyz) about the centre of mass, kg m^2."""
    capsules: tuple[tuple[tuple[float, ...], float], ...]
    """Collision capsules as (fromto, radius) in the link frame."""


_RX_NEG = (1.0, -1.0, 0.0, 0.0)  # -90 deg about x
_RX_POS = (1.0, 1.0, 0.0, 0.0)  # +90 deg about x
_ID = (1.0, 0.0, 0.0, 0.0)

LINKS: tuple[LinkSpec, ...] = (
    LinkSpec(
        (0, 0, 0),
        _ID,
        0.629769,
        (-0.041018, -0.00014, 0.049974),
        (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6),
        (((0, 0, 0.03, 0, 0, 0.12), 0.07),),
    ),
    LinkSpec(
        (0, 0, 0.333),
        _ID,
        4.970684,
        (0.003875, 0.002081, -0.04762),
        (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169),
        (((0, 0, -0.18, 0, 0, -0.02), 0.065),),
    ),
    LinkSpec(
        (0, 0, 0),
        _RX_NEG,
        0.646926,
        (-0.003141, -0.02872, 0.003495),
        (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704),
        (((0, 0, -0.05, 0, 0, 0.05), 0.065), ((0, -0.02, 0, 0, -0.14, 0), 0.06)),
    ),
    LinkSpec(
        (0, -0.316, 0),
        _RX_POS,
        3.228604,
        (0.027518, 0.039252, -0.066502),
        (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805),
        (((0, 0, -0.14, 0, 0, -0.02), 0.06), ((0.0, 0, 0, 0.0825, 0, 0), 0.055)),
    ),
    LinkSpec(
        (0.0825, 0, 0),
        _RX_POS,
        3.587895,
        (-0.05317, 0.104419, 0.027454),
        (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641),
        (((0, 0, -0.05, 0, 0, 0.05), 0.06), ((-0.0825, 0.07, 0, -0.0825, 0.16, 0), 0.055)),
    ),
    LinkSpec(
        (-0.0825, 0.384, 0),
        _RX_NEG,
        1.225946,
        (-0.011953, 0.041065, -0.038437),
        (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229),
        (((0, 0, -0.20, 0, 0, -0.03), 0.05), ((0, 0.08, -0.22, 0, 0.08, -0.12), 0.03)),
    ),
    LinkSpec(
        (0, 0, 0),
        _RX_POS,
        1.666555,
        (0.060149, -0.014117, -0.010517),
        (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341),
        (((0, 0, -0.04, 0, 0, 0.03), 0.055), ((0.02, 0, 0, 0.088, 0, 0), 0.045)),
    ),
    LinkSpec(
        (0.088, 0, 0),
        _RX_POS,
        0.735522,
        (0.010517, -0.004252, 0.061597),
        (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741),
        (((0, 0, 0.0, 0, 0, 0.08), 0.045),),
    ),
)

FLANGE_OFFSET = 0.107
"""Distance from the link-7 origin to the flange along its z axis, m."""
STICK_LENGTH = 0.10
STICK_HALF = (0.007, 0.02, STICK_LENGTH / 2)
"""Half sizes of the flat bar from flange to pad: thinner along the face normal than the pad."""
PAD_DEPTH_BELOW_FLANGE = 0.15
PAD_HALF = (0.01, 0.06, 0.05)
"""Pad half sizes: thickness along the face normal (flange x), width, height; m."""
PADDLE_MASS = 0.35
"""Mass of stick and pad together, kg (the Panda hand it replaces weighs 0.73 kg)."""
ARMATURE = 0.1
JOINT_DAMPING = 1.0


def _quat_to_mat(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def link_reflections() -> list[np.ndarray]:
    """Per link, the reflection about world y = 0 written in that link's frame at q = 0.

    Because every link frame at q = 0 is a rotation about x by a multiple of 90 degrees, each
    of these is a diagonal matrix of +-1: reflecting a link's inertia and geoms by it gives the
    mirror-image arm with the same kinematic tree.
    """
    s = np.diag([1.0, -1.0, 1.0])
    r = np.eye(3)
    out = []
    for spec in LINKS:
        r = r @ _quat_to_mat(spec.quat)
        out.append(np.round(r.T @ s @ r, 12))
    return out


def _reflect_inertia(fi, d) -> tuple[float, ...]:
    ixx, iyy, izz, ixy, ixz, iyz = fi
    return (ixx, iyy, izz, d[0] * d[1] * ixy, d[0] * d[2] * ixz, d[1] * d[2] * iyz)


def add_panda(
    spec: mujoco.MjSpec,
    arm: str,
    base_pos,
    base_yaw: float,
    friction: float = 1.0,
    rgba=(0.92, 0.92, 0.95, 1.0),
) -> None:
    """Add arm ``arm`` ('left' mirrored, 'right' as published) at ``base_pos``, turned ``base_yaw``.

    Adds 7 hinge joints, 7 torque motors limited to the Panda's torque limits, the paddle with
    its end-effector site at the pad centre, and a touch sensor on the pad.
    """
    if arm not in C.ARMS:
        raise ValueError(f"arm {arm!r} is not one of {C.ARMS}")
    mirrored = arm == "left"
    bit = C.BIT_LEFT if arm == "left" else C.BIT_RIGHT
    other = C.BIT_RIGHT if arm == "left" else C.BIT_LEFT
    affinity = C.BIT_STATIC | C.BIT_BOX | other
    reflections = link_reflections()
    parent = spec.worldbody
    for i, link in enumerate(LINKS):
        d = np.diag(reflections[i]) if mirrored else np.ones(3)
        pos = tuple(base_pos) if i == 0 else link.pos
        quat = (np.cos(base_yaw / 2), 0.0, 0.0, np.sin(base_yaw / 2)) if i == 0 else link.quat
        body = parent.add_body(name=C.link(arm, i), pos=pos, quat=quat)
        body.explicitinertial = True
        body.mass = link.mass
        body.ipos = tuple(d * np.asarray(link.com))
        body.fullinertia = _reflect_inertia(link.fullinertia, d)
        if i > 0:
            body.add_joint(
                name=C.joint(arm, i),
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=(0, 0, 1),
                range=(C.JOINT_LOWER[i - 1], C.JOINT_UPPER[i - 1]),
                armature=ARMATURE,
                damping=JOINT_DAMPING,
            )
        for j, (fromto, radius) in enumerate(link.capsules):
            ft = np.asarray(fromto, dtype=float).reshape(2, 3) * d
            # Links 0-2 never reach the work space; giving them no contacts saves collision work.
            collide = i >= 3
            body.add_geom(
                name=f"{arm}/link{i}_c{j}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=tuple(ft.ravel()),
                size=(radius, 0, 0),
                rgba=rgba,
                contype=bit if collide else 0,
                conaffinity=affinity if collide else 0,
                friction=(friction, 0.005, 0.0001),
                mass=0,
                group=0,
            )
        parent = body
    _add_paddle(spec, parent, arm, bit, affinity, friction)
    for i in range(1, 8):
        spec.add_actuator(
            name=C.actuator(arm, i),
            target=C.joint(arm, i),
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gainprm=[1.0] + [0.0] * 9,
            ctrlrange=(-C.TORQUE_LIMIT[i - 1], C.TORQUE_LIMIT[i - 1]),
            ctrllimited=True,
        )
    spec.add_sensor(
        name=C.pad_touch(arm),
        type=mujoco.mjtSensor.mjSENS_TOUCH,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=f"{arm}/pad_zone",
    )


def _add_paddle(spec, link7, arm: str, bit: int, affinity: int, friction: float) -> None:
    flange = FLANGE_OFFSET
    pad_z = flange + PAD_DEPTH_BELOW_FLANGE
    paddle = link7.add_body(name=C.paddle_body(arm), pos=(0, 0, 0))
    paddle.explicitinertial = True
    paddle.mass = PADDLE_MASS
    paddle.ipos = (0, 0, flange + 0.1)
    paddle.inertia = (1.2e-3, 1.2e-3, 2e-4)
    # A flat bar, thinner than the pad: a round stick wider than the pad would catch the top
    # edge of a box taller than the pad while the pad squeezes its side.
    paddle.add_geom(
        name=f"{arm}/stick",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, flange + STICK_LENGTH / 2),
        size=STICK_HALF,
        rgba=(0.25, 0.25, 0.28, 1),
        contype=bit,
        conaffinity=affinity,
        friction=(friction, 0.005, 0.0001),
        mass=0,
    )
    paddle.add_geom(
        name=C.pad_geom(arm),
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, pad_z),
        size=PAD_HALF,
        rgba=(0.15, 0.45, 0.85, 1) if arm == "left" else (0.85, 0.35, 0.15, 1),
        contype=bit,
        conaffinity=affinity,
        friction=(friction, 0.005, 0.0001),
        mass=0,
    )
    paddle.add_site(name=C.ee_site(arm), pos=(0, 0, pad_z), size=(0.01, 0, 0), rgba=(0, 0, 0, 0))
    # The touch sensor sums normal forces of contacts inside this site's volume: the pad's faces.
    paddle.add_site(
        name=f"{arm}/pad_zone",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, pad_z),
        size=(PAD_HALF[0] + 0.004, PAD_HALF[1] + 0.004, PAD_HALF[2] + 0.004),
        rgba=(0, 0, 0, 0),
    )
