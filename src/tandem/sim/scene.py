"""Compose the table-top scene from parts (table, bin, two arms, boxes) with ``mujoco.MjSpec``.

World frame: the table surface is the plane z = 0; the two arms stand on opposite long edges of
the table, facing each other, the left arm at +y and the right arm at -y. The scene is
mirror-symmetric about y = 0.
"""

from __future__ import annotations

import mujoco
import numpy as np

from tandem.config import PhysicsConfig, SceneConfig
from tandem.sim import constants as C
from tandem.sim.panda import add_panda

TABLE_THICKNESS = 0.05
BOX_RGBA = ((0.80, 0.62, 0.35, 1.0), (0.35, 0.65, 0.45, 1.0))
PARK_X = 3.0
"""Boxes are created at x = PARK_X + k until a reset places them; never seen by a policy."""
FLOOR_Z = -0.75
"""Height of the floor plane under the table, m (a box parked there is out of every reach)."""


def build_spec(scene: SceneConfig, physics: PhysicsConfig) -> mujoco.MjSpec:
    """The scene as an MjSpec: edit it further, or compile it with :func:`build_model`."""
    spec = mujoco.MjSpec()
    spec.modelname = "tandem"
    spec.compiler.degree = False  # every angle in tandem is in radians
    _set_physics(spec, physics)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.stat.center = (0.0, 0.0, 0.2)
    spec.stat.extent = 1.2
    static = dict(contype=C.BIT_STATIC, conaffinity=C.BIT_BOX | C.BIT_LEFT | C.BIT_RIGHT)
    fr = (physics.friction, 0.005, 0.0001)
    wb = spec.worldbody
    wb.add_light(pos=(0.3, 0, 2.5), dir=(0, 0, -1), diffuse=(0.7, 0.7, 0.7), castshadow=True)
    wb.add_light(pos=(-1.0, 1.0, 2.0), dir=(1, -0.5, -1), diffuse=(0.3, 0.3, 0.3))
    wb.add_geom(
        name=C.FLOOR,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=(0, 0, FLOOR_Z),
        size=(4, 4, 0.1),
        rgba=(0.82, 0.84, 0.86, 1),
        **static,
    )
    tx0, tx1 = scene.table_x
    wb.add_geom(
        name=C.TABLE,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=((tx0 + tx1) / 2, 0, -TABLE_THICKNESS / 2),
        size=((tx1 - tx0) / 2, scene.table_half_width, TABLE_THICKNESS / 2),
        rgba=(0.55, 0.42, 0.30, 1),
        friction=fr,
        **static,
    )
    _add_bin(wb, scene, fr, static)
    for arm, sign in zip(C.ARMS, (1.0, -1.0), strict=False):
        add_panda(spec, arm, (scene.arm_base_x, sign * scene.arm_base_y, 0.0), -sign * np.pi / 2, physics.friction)
    for k in range(scene.n_boxes):
        _add_box(wb, scene, k)
    _add_paddle_box_sensors(spec, scene.n_boxes)
    wb.add_camera(name="front", pos=(1.75, 0.0, 1.2), xyaxes=(0, 1, 0, -0.55, 0, 0.84), fovy=50)
    wb.add_camera(name="top", pos=(0.05, 0.0, 2.5), xyaxes=(0, 1, 0, -1, 0, 0), fovy=45)
    return spec


def build_model(scene: SceneConfig, physics: PhysicsConfig) -> mujoco.MjModel:
    """Compile the scene into an MjModel."""
    return build_spec(scene, physics).compile()


def _set_physics(spec: mujoco.MjSpec, physics: PhysicsConfig) -> None:
    opt = spec.option
    opt.timestep = physics.timestep
    # implicitfast integrates joint damping implicitly: stable at 5 ms with stiff OSC gains.
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.solver = {
        "newton": mujoco.mjtSolver.mjSOL_NEWTON,
        "cg": mujoco.mjtSolver.mjSOL_CG,
        "pgs": mujoco.mjtSolver.mjSOL_PGS,
    }[physics.solver]
    opt.cone = {
        "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC,
        "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
    }[physics.cone]
    opt.impratio = physics.impratio
    opt.iterations = physics.iterations
    opt.ls_iterations = physics.ls_iterations


def _add_bin(wb, scene: SceneConfig, friction, static: dict) -> None:
    cx, cy = scene.bin_center
    hx, hy = scene.bin_half
    t = scene.bin_wall_thickness
    h = scene.bin_wall_height
    grey = (0.5, 0.5, 0.52, 1)
    body = wb.add_body(name=C.BIN, pos=(cx, cy, 0))
    body.add_geom(
        name=C.BIN_GEOMS[0],
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(0, 0, t / 2),
        size=(hx + t, hy + t, t / 2),
        rgba=grey,
        friction=friction,
        **static,
    )
    walls = (
        ((-hx - t / 2, 0), (t / 2, hy + t)),
        ((hx + t / 2, 0), (t / 2, hy + t)),
        ((0, -hy - t / 2), (hx, t / 2)),
        ((0, hy + t / 2), (hx, t / 2)),
    )
    for name, ((px, py), (sx, sy)) in zip(C.BIN_GEOMS[1:], walls, strict=False):
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(px, py, h / 2),
            size=(sx, sy, h / 2),
            rgba=grey,
            friction=friction,
            **static,
        )


def _add_box(wb, scene: SceneConfig, k: int) -> None:
    """A box with nominal (mid-range) size and mass; resets resample them per simulation."""
    side = float(np.mean(scene.box_footprint))
    height = float(np.mean(scene.box_height))
    mass = float(np.mean(scene.box_mass))
    body = wb.add_body(name=C.box_body(k), pos=(PARK_X + k, 0, height / 2))
    body.add_freejoint(name=C.box_joint(k))
    body.add_geom(
        name=C.box_geom(k),
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=(side / 2, side / 2, height / 2),
        mass=mass,
        rgba=BOX_RGBA[k % 2],
        friction=(float(np.mean(scene.box_friction)), 0.005, 0.0001),
        contype=C.BIT_BOX,
        conaffinity=C.BIT_STATIC | C.BIT_BOX | C.BIT_LEFT | C.BIT_RIGHT,
    )


def _add_paddle_box_sensors(spec: mujoco.MjSpec, n_boxes: int) -> None:
    """A contact sensor per (arm, box): the number of contacts between the arm's paddle and the
    box, so the task can tell a box let go of from one a pad still touches (read only; the
    physics is unchanged)."""
    found = 1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)
    for arm in C.ARMS:
        for k in range(n_boxes):
            sensor = spec.add_sensor(
                name=C.paddle_box_contact(arm, k),
                type=mujoco.mjtSensor.mjSENS_CONTACT,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                objname=C.paddle_body(arm),
                reftype=mujoco.mjtObj.mjOBJ_GEOM,
                refname=C.box_geom(k),
            )
            sensor.intprm[0] = found  # data: the count of matching contacts
            sensor.intprm[1] = 0  # no reduction
            sensor.intprm[2] = 1  # one slot


def box_inertia(mass, size) -> np.ndarray:
    """Principal inertia of solid boxes: mass [...], full side lengths size [..., 3] -> [..., 3]."""
    size = np.asarray(size, dtype=float)
    sq = size**2
    m = np.asarray(mass, dtype=float)[..., None] / 12.0
    return m * np.stack([sq[..., 1] + sq[..., 2], sq[..., 0] + sq[..., 2], sq[..., 0] + sq[..., 1]], -1)
