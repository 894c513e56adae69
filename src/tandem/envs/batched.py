"""The batched bimanual environment: N scenes, two OSC-controlled arms each, numpy in and out.

This layer knows the robot and the scene, not a task: callers set end-effector pose targets,
step, and read :meth:`BimanualEnv.observe`. Skills and the long-horizon task add rewards,
goals and terminations on top. All arrays carry the environment axis first.

Observation (``observe()``), units m, rad, s, N; A = 2 arms (0 left, 1 right), K boxes:

=============  ==============  ================================================================
key            shape           meaning
=============  ==============  ================================================================
q              [N, A, 7]       joint positions
qd             [N, A, 7]       joint velocities
ee_pos         [N, A, 3]       pad-centre position
ee_quat        [N, A, 4]       pad orientation (w, x, y, z)
ee_yaw         [N, A]          yaw of the pad's face normal (the end-effector x axis)
ee_linvel      [N, A, 3]       pad-centre linear velocity
pad_force      [N, A]          normal contact force on the pad's faces
pad_box_contact [N, A, K]      bool: arm A's paddle (pad or bar) touches box K
box_pos        [N, K, 3]       box centre
box_quat       [N, K, 4]       box orientation (w, x, y, z)
box_yaw        [N, K]          box yaw, wrapped to [-pi/4, pi/4) (square symmetry)
box_linvel     [N, K, 3]       box linear velocity, world frame
box_angvel     [N, K, 3]       box angular velocity, world frame
box_size       [N, K, 3]       box full side lengths along the axes of the wrapped yaw (x and y
                               swap when the wrap turned the frame by an odd multiple of pi/2)
time           [N]             seconds since the episode began
=============  ==============  ================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tandem.config import EnvConfig
from tandem.control.osc import hinge_jacobian, mat_to_quat, osc_torques, yaw_down_rotation
from tandem.control.osc_kernel import FusedOSC
from tandem.envs.box_pose import box_yaw_and_size
from tandem.envs.layout import Layout, sample_layout
from tandem.envs.perturb import SHOVE_STREAM, PerturbConfig, check_boxes
from tandem.sim import constants as C
from tandem.sim.backend import MujocoBatchBackend, PhysicsBackend
from tandem.sim.scene import box_inertia, build_model

HOME = np.stack([np.array(C.MIRROR_SIGNS) * C.HOME_RIGHT, np.array(C.HOME_RIGHT)])
"""Home joint postures [A, 7], left arm first."""
TARGET_LOW = np.array([-0.65, -0.75, 0.055])
TARGET_HIGH = np.array([0.75, 0.75, 0.60])
"""Pose targets are clipped into this box, m: pads stay over the table and above its surface."""
MAX_QVEL = 50.0
"""A joint or box speed above this (rad/s or m/s) counts as a physics blow-up."""
PAD_FORCE_SCALE = 20.0
"""Policy and scheduler features read ``pad_force`` in units of this (N): about the squeeze of a
full-depth grasp."""


@dataclass
class Indices:
    """Model addresses resolved once from ``constants`` names."""

    qpos: np.ndarray  # [A, 7] arm joint qpos addresses
    dof: np.ndarray  # [A, 7] arm dof addresses
    jnt: np.ndarray  # [A, 7] arm joint ids
    act: np.ndarray  # [A, 7] actuator ids
    ee: np.ndarray  # [A] end-effector site ids
    touch: np.ndarray  # [A] sensordata addresses of the pad touch sensors
    paddle_box: np.ndarray  # [A, K] sensordata addresses of the paddle-box contact sensors
    mass_csr: np.ndarray  # [A, 7, 7] positions in the CSR mass matrix of each arm's block
    box_body: np.ndarray  # [K]
    box_qpos: np.ndarray  # [K] first qpos address of each box's free joint
    box_dof: np.ndarray  # [K]
    box_geom: np.ndarray  # [K]

    @staticmethod
    def resolve(model: mujoco.MjModel, n_boxes: int) -> Indices:
        jnt = np.array([[model.joint(C.joint(a, i)).id for i in range(1, 8)] for a in C.ARMS])
        dof = model.jnt_dofadr[jnt]
        mass_csr = np.zeros((len(C.ARMS), 7, 7), dtype=np.int64)
        for a in range(len(C.ARMS)):
            for i in range(7):
                for j in range(7):
                    r, c = max(dof[a, i], dof[a, j]), min(dof[a, i], dof[a, j])
                    adr, nnz = model.M_rowadr[r], model.M_rownnz[r]
                    cols = model.M_colind[adr : adr + nnz]
                    mass_csr[a, i, j] = adr + int(np.flatnonzero(cols == c)[0])
        box_jnt = np.array([model.joint(C.box_joint(k)).id for k in range(n_boxes)], dtype=np.int64)
        return Indices(
            qpos=model.jnt_qposadr[jnt],
            dof=dof,
            jnt=jnt,
            act=np.array([[model.actuator(C.actuator(a, i)).id for i in range(1, 8)] for a in C.ARMS]),
            ee=np.array([model.site(C.ee_site(a)).id for a in C.ARMS]),
            touch=np.array([model.sensor_adr[model.sensor(C.pad_touch(a)).id] for a in C.ARMS]),
            paddle_box=np.array(
                [
                    [model.sensor_adr[model.sensor(C.paddle_box_contact(a, k)).id] for k in range(n_boxes)]
                    for a in C.ARMS
                ],
                dtype=np.int64,
            ).reshape(len(C.ARMS), n_boxes),
            mass_csr=mass_csr,
            box_body=np.array([model.body(C.box_body(k)).id for k in range(n_boxes)], dtype=np.int64),
            box_qpos=model.jnt_qposadr[box_jnt],
            box_dof=model.jnt_dofadr[box_jnt],
            box_geom=np.array([model.geom(C.box_geom(k)).id for k in range(n_boxes)], dtype=np.int64),
        )


class BimanualEnv:
    """N bimanual scenes on one physics backend, driven by end-effector pose targets.

    Each arm's target is a pad-centre position [3] and a yaw [1]; the flange always points
    down. ``step()`` runs ``cfg.controls_per_policy`` OSC updates of
    ``cfg.substeps_per_control`` physics steps each.

    A simulation that diverges (MuJoCo error, non-finite or runaway state) is reset to a fresh
    layout, flagged in the ``physics_error`` array that ``step()`` returns and counted in
    ``physics_error_count``; the other simulations are unaffected.

    ``perturb`` (default: none) scales the boxes' mass and every contact's friction at each
    reset and shoves a box once per episode (:mod:`tandem.envs.perturb`).
    """

    def __init__(
        self,
        cfg: EnvConfig,
        seed: int = 0,
        backend: PhysicsBackend | None = None,
        perturb: PerturbConfig | None = None,
        first_episode: int = 0,
    ):
        self.cfg = cfg
        self.start_q_noise = cfg.start_q_noise
        """The arm-posture noise of the next resets, rad (``cfg.start_q_noise``; a training
        curriculum may change it, ``PPOConfig.posture_ramp_steps``)."""
        self.num_envs = cfg.num_envs
        self.n_boxes = cfg.scene.n_boxes
        self.model = build_model(cfg.scene, cfg.physics) if backend is None else backend.model
        self.backend = backend or MujocoBatchBackend(self.model, cfg.num_envs, cfg.nthread)
        self.idx = Indices.resolve(self.model, self.n_boxes)
        self.torque_limit = np.asarray(C.TORQUE_LIMIT)
        self.target_pos = np.zeros((self.num_envs, 2, 3))
        self.target_yaw = np.zeros((self.num_envs, 2))
        self.last_torque = np.zeros((self.num_envs, 2, 7))
        self.step_count = np.zeros(self.num_envs, dtype=np.int64)
        self.episode_count = np.zeros(self.num_envs, dtype=np.int64)
        self.physics_error_count = 0
        self.layouts: list[Layout | None] = [None] * self.num_envs
        self.dt = 1.0 / cfg.policy_hz
        self.perturb = perturb or PerturbConfig()
        check_boxes(self.perturb, self.n_boxes)
        self._shove_step = int(round(self.perturb.shove_time / self.dt))
        ix = self.idx
        self._osc = FusedOSC(
            cfg.osc, self.num_envs, ix.qpos, ix.dof, ix.jnt, ix.mass_csr, ix.ee, HOME, self.torque_limit
        )
        # Per-simulation model fields for domain randomisation of the boxes.
        b = self.backend
        self._geom_size = b.expand("geom_size")
        self._geom_rbound = b.expand("geom_rbound")
        self._geom_aabb = b.expand("geom_aabb")
        self._geom_friction = b.expand("geom_friction")
        self._body_mass = b.expand("body_mass")
        self._body_inertia = b.expand("body_inertia")
        if self.perturb.friction_scale != 1.0:  # the boxes' own are set (scaled) at each reset
            self._geom_friction[..., 0] *= self.perturb.friction_scale
        self.seed(seed, first_episode)

    # ------------------------------------------------------------------ seeding and resets
    def seed(self, seed: int, first_episode: int = 0) -> None:
        """Give every environment its own random stream: env i draws from (seed, first_episode + i).

        An evaluation that runs episodes ``start .. start + n - 1`` of a stream in a batch of n
        envs passes ``first_episode=start``, so each episode's draws depend on its index in the
        stream, not on how the stream is cut into batches."""
        self._seed = int(seed)
        first = int(first_episode)
        self.rngs = [np.random.default_rng([self._seed, first + i]) for i in range(self.num_envs)]
        self._shove_rngs = [np.random.default_rng([self._seed, first + i, SHOVE_STREAM]) for i in range(self.num_envs)]

    def reset(self, ids: np.ndarray | None = None, layouts: list[Layout] | None = None) -> None:
        """Start new episodes in ``ids`` (None: all) with sampled or given layouts."""
        ids = np.arange(self.num_envs) if ids is None else np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            return
        if layouts is None:
            layouts = [sample_layout(self.rngs[i], self.cfg.scene) for i in ids]
        if len(layouts) != len(ids):
            raise ValueError(f"got {len(layouts)} layouts for {len(ids)} environments")
        b, ix = self.backend, self.idx
        mass_scale, friction_scale = self.perturb.mass_scale, self.perturb.friction_scale
        for i, lay in zip(ids, layouts, strict=False):
            self.layouts[i] = lay
            self._geom_size[i, ix.box_geom] = lay.size / 2
            self._geom_rbound[i, ix.box_geom] = np.linalg.norm(lay.size / 2, axis=-1)
            self._geom_aabb[i, ix.box_geom, 3:] = lay.size / 2
            self._geom_friction[i, ix.box_geom, 0] = lay.friction * friction_scale
            self._body_mass[i, ix.box_body] = lay.mass * mass_scale
            self._body_inertia[i, ix.box_body] = box_inertia(lay.mass * mass_scale, lay.size)
        b.set_const(ids)
        b.reset(ids)
        qn = self.start_q_noise
        noise = np.stack([self.rngs[i].uniform(-qn, qn, (2, 7)) for i in ids])
        q = HOME[None] + noise
        qpos = b.qpos
        qpos[ids[:, None, None], ix.qpos[None]] = q
        for k in range(self.n_boxes):
            pos = np.stack([layouts[j].pos[k] for j in range(len(ids))])
            yaw = np.array([layouts[j].yaw[k] for j in range(len(ids))])
            a = ix.box_qpos[k]
            qpos[ids, a : a + 3] = pos
            qpos[ids, a + 3 : a + 7] = np.stack(
                [np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], -1
            )
        b.qvel[ids] = 0.0
        b.ctrl[ids] = 0.0
        b.forward(ids)
        ee_pos, ee_rot = self._ee_pose()
        self.target_pos[ids] = ee_pos[ids]
        self.target_yaw[ids] = np.arctan2(ee_rot[ids, :, 1, 0], ee_rot[ids, :, 0, 0])
        self.last_torque[ids] = 0.0
        self.step_count[ids] = 0
        self.episode_count[ids] += 1

    # ------------------------------------------------------------------ state snapshots
    def snapshot(self, ids: np.ndarray, boxes: np.ndarray, others: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The arms' and one box's state in envs ``ids`` (box ``boxes[i]`` of env ``ids[i]``),
        with that box's parameters and the pad targets: what :meth:`restore` takes. With
        ``others`` (a box index per env, -1 for none), that second box too, under the
        ``other_*`` keys (``other_present`` 0 where there is none)."""
        b, ix = self.backend, self.idx
        ids, boxes = np.asarray(ids), np.asarray(boxes)
        out = {
            "arm_qpos": b.qpos[ids[:, None], ix.qpos.reshape(-1)[None]].copy(),
            "arm_qvel": b.qvel[ids[:, None], ix.dof.reshape(-1)[None]].copy(),
            **self._box_state(ids, boxes, "box_"),
            "target_pos": self.target_pos[ids].copy(),
            "target_yaw": self.target_yaw[ids].copy(),
        }
        if others is not None:
            others = np.asarray(others)
            present = others >= 0
            state = self._box_state(ids, np.where(present, others, 0), "other_")
            for v in state.values():
                v[~present] = 0.0
            out.update(state, other_present=present.astype(np.float64))
        return out

    def _box_state(self, ids: np.ndarray, boxes: np.ndarray, prefix: str) -> dict[str, np.ndarray]:
        """Box ``boxes[i]`` of env ``ids[i]``: qpos, qvel, size, mass, friction (keys ``prefix`` + name)."""
        b, ix = self.backend, self.idx
        qa = ix.box_qpos[boxes][:, None] + np.arange(7)
        va = ix.box_dof[boxes][:, None] + np.arange(6)
        pairs = list(zip(ids, boxes, strict=True))
        return {
            prefix + "qpos": b.qpos[ids[:, None], qa].copy(),
            prefix + "qvel": b.qvel[ids[:, None], va].copy(),
            prefix + "size": np.stack([self.layouts[i].size[k] for i, k in pairs]).astype(np.float64),
            prefix + "mass": np.array([self.layouts[i].mass[k] for i, k in pairs], dtype=np.float64),
            prefix + "friction": np.array([self.layouts[i].friction[k] for i, k in pairs], dtype=np.float64),
        }

    def restore(self, ids: np.ndarray, state: dict[str, np.ndarray]) -> None:
        """Start episodes in ``ids`` from snapshots (rows of ``state``) of a one-box scene:
        the box's size, mass and friction, the arms' and box's positions and velocities, and
        the pad targets. Envs with more boxes keep their others where :meth:`reset` put them,
        except box 1 where ``state`` has ``other_*`` keys (:meth:`snapshot` with ``others``) and
        ``other_present`` is set: it gets the recorded box."""
        ids = np.asarray(ids, dtype=np.int64)
        order = np.argsort(ids)  # the batch takes sorted ids
        ids, state = ids[order], {k: np.asarray(v)[order] for k, v in state.items()}
        boxes = [("box_", 0)]
        if "other_present" in state and self.cfg.scene.n_boxes > 1:
            boxes.append(("other_", 1))
        layouts = []
        for r, i in enumerate(ids):
            lay = sample_layout(self.rngs[i], self.cfg.scene)
            for prefix, k in boxes:
                if prefix == "box_" or state["other_present"][r]:
                    lay.size[k] = state[prefix + "size"][r]
                    lay.mass[k] = state[prefix + "mass"][r]
                    lay.friction[k] = state[prefix + "friction"][r]
            layouts.append(lay)
        self.reset(ids, layouts)
        b, ix = self.backend, self.idx
        qpos, qvel = b.qpos, b.qvel
        qpos[ids[:, None], ix.qpos.reshape(-1)[None]] = state["arm_qpos"]
        qvel[ids[:, None], ix.dof.reshape(-1)[None]] = state["arm_qvel"]
        for prefix, k in boxes:
            rows = np.flatnonzero(state["other_present"] > 0) if prefix == "other_" else np.arange(len(ids))
            a, d = ix.box_qpos[k], ix.box_dof[k]
            qpos[ids[rows], a : a + 7] = state[prefix + "qpos"][rows]
            qvel[ids[rows], d : d + 6] = state[prefix + "qvel"][rows]
        b.forward(ids)
        self.target_pos[ids] = state["target_pos"]
        self.target_yaw[ids] = state["target_yaw"]

    # ------------------------------------------------------------------ control
    def set_targets(self, pos: np.ndarray, yaw: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Set pad pose targets: positions [n, A, 3] (m) and yaws [n, A] (rad)."""
        sel = slice(None) if ids is None else ids
        self.target_pos[sel] = np.clip(pos, TARGET_LOW, TARGET_HIGH)
        self.target_yaw[sel] = yaw

    def _ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        b, ix = self.backend, self.idx
        return b.site_xpos[:, ix.ee], b.site_xmat[:, ix.ee].reshape(self.num_envs, 2, 3, 3)

    def control_torques(self, rot_target: np.ndarray | None = None) -> np.ndarray:
        """OSC torques [N, A, 7] for the current targets and state (compiled kernel).

        ``rot_target`` [N, A, 3, 3], if given, is the target rotation already built from the
        target yaws (``step`` builds it once per policy step).
        """
        b = self.backend
        rot_t = yaw_down_rotation(self.target_yaw) if rot_target is None else rot_target
        return self._osc(
            b.qpos, b.qvel, b.M, b.qfrc_bias, b.xaxis, b.xanchor, b.site_xpos, b.site_xmat, self.target_pos, rot_t
        )

    def control_torques_reference(self) -> np.ndarray:
        """The same torques from the plain numpy OSC (:func:`osc_torques`), for tests."""
        b, ix = self.backend, self.idx
        q = b.qpos[:, ix.qpos]
        qd = b.qvel[:, ix.dof]
        pos, rot = self._ee_pose()
        anchors = b.xanchor[:, ix.jnt]
        axes = b.xaxis[:, ix.jnt]
        jac = hinge_jacobian(axes, anchors, pos)
        mass = b.M[:, ix.mass_csr]
        bias = b.qfrc_bias[:, ix.dof]
        rot_t = yaw_down_rotation(self.target_yaw)
        return osc_torques(
            self.cfg.osc, jac, mass, bias, q, qd, pos, rot, self.target_pos, rot_t, HOME, self.torque_limit
        )

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one policy step towards the current targets.

        Returns:
            energy [N, A]: mean mechanical power sum_i |tau_i qd_i| over the step, W.
            physics_error [N] bool: simulations that diverged and were reset.
        """
        b, ix = self.backend, self.idx
        n_sub = self.cfg.substeps_per_control
        energy = np.zeros((self.num_envs, 2))
        failed = np.zeros(self.num_envs, dtype=bool)
        if self.perturb.shove_speed > 0:
            self._shove(np.flatnonzero(self.step_count == self._shove_step))
        rot_t = yaw_down_rotation(self.target_yaw)
        for _ in range(self.cfg.controls_per_policy):
            tau = self.control_torques(rot_t)
            b.ctrl[:, ix.act] = tau
            self.last_torque[:] = tau
            bad = b.step(n_sub)
            if bad.size:
                failed[bad] = True
            energy += np.abs(tau * b.qvel[:, ix.dof]).sum(-1)
        energy /= self.cfg.controls_per_policy
        failed |= ~np.isfinite(b.qpos).all(1) | ~np.isfinite(b.qvel).all(1)
        failed |= (np.abs(b.qvel) > MAX_QVEL).any(1)
        self.step_count += 1
        if failed.any():
            ids = np.flatnonzero(failed)
            self.physics_error_count += len(ids)
            energy[ids] = 0.0
            self.reset(ids)
        return energy, failed

    def _shove(self, ids: np.ndarray) -> None:
        """Set the horizontal velocity of box ``perturb.shove_box`` in envs ``ids`` to
        ``perturb.shove_speed`` (m/s), in ``perturb.shove_direction`` or a direction drawn per env."""
        if ids.size == 0:
            return
        p = self.perturb
        if p.shove_direction is None:
            angle = np.array([self._shove_rngs[i].uniform(-np.pi, np.pi) for i in ids])
        else:
            angle = np.full(ids.size, p.shove_direction)
        d = self.idx.box_dof[p.shove_box]
        qvel = self.backend.qvel
        qvel[ids, d] = p.shove_speed * np.cos(angle)
        qvel[ids, d + 1] = p.shove_speed * np.sin(angle)
        self.backend.forward(ids)  # the velocity-dependent fields, as a step from this state sees them

    # ------------------------------------------------------------------ observations
    def observe(self) -> dict[str, np.ndarray]:
        """The observation dict documented in the module docstring (fresh arrays)."""
        b, ix = self.backend, self.idx
        pos, rot = self._ee_pose()
        n, k = self.num_envs, self.n_boxes
        jac = hinge_jacobian(b.xaxis[:, ix.jnt], b.xanchor[:, ix.jnt], pos)
        qd = b.qvel[:, ix.dof]
        box_rot = b.xmat[:, ix.box_body].reshape(n, k, 3, 3)
        box_quat = b.xquat[:, ix.box_body]
        dof = ix.box_dof[:, None] + np.arange(6)
        bv = b.qvel[:, dof]
        box_yaw, size = box_yaw_and_size(box_quat, 2 * self._geom_size[:, ix.box_geom])
        return {
            "q": b.qpos[:, ix.qpos],
            "qd": qd,
            "ee_pos": pos.copy(),
            "ee_quat": mat_to_quat(rot),
            "ee_yaw": np.arctan2(rot[..., 1, 0], rot[..., 0, 0]),
            "ee_linvel": (jac[..., :3, :] @ qd[..., None])[..., 0],
            "pad_force": b.sensordata[:, ix.touch],
            "pad_box_contact": b.sensordata[:, ix.paddle_box] > 0,
            "box_pos": b.xpos[:, ix.box_body].copy(),
            "box_quat": box_quat.copy(),
            "box_yaw": box_yaw,
            "box_linvel": bv[..., :3],
            # A free joint's angular velocity is in the body frame; report it in the world frame.
            "box_angvel": (box_rot @ bv[..., 3:, None])[..., 0],
            "box_size": size,
            "time": self.step_count * self.dt,
        }
