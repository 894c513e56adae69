"""Dataclass configs for the scene, physics, controller, batched environment and PPO.

Every field has a docstring (tyro shows it as CLI help), every config validates itself in
``__post_init__`` with an error that names the field, the value and what is accepted, and a
resolved config is saved as JSON beside every output with :func:`save_config`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from tandem.util import atomic_write


class ConfigError(ValueError):
    """A config value is out of its accepted range."""


def _check(ok: bool, name: str, value: Any, accepted: str) -> None:
    if not ok:
        raise ConfigError(f"config field {name!r} = {value!r} is invalid: accepted {accepted}")


def _check_range(name: str, lo_hi: tuple[float, float], lo: float, hi: float) -> None:
    a, b = lo_hi
    _check(
        lo <= a <= b <= hi,
        name,
        lo_hi,
        f"a pair (min, max) with {lo} <= min <= max <= {hi}",
    )


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle on the table top, in metres (world frame)."""

    x: tuple[float, float]
    """Extent along x (away from the arm bases), (min, max) in m."""
    y: tuple[float, float]
    """Extent along y (towards the left arm), (min, max) in m."""

    def contains(self, xy) -> Any:
        """Whether points ``xy`` [..., 2] lie inside; returns a bool array [...]."""
        import numpy as np

        xy = np.asarray(xy)
        return (
            (xy[..., 0] >= self.x[0])
            & (xy[..., 0] <= self.x[1])
            & (xy[..., 1] >= self.y[0])
            & (xy[..., 1] <= self.y[1])
        )

    def mirrored(self) -> Rect:
        """This rectangle reflected about the plane y = 0 between the arms."""
        return Rect(x=self.x, y=(-self.y[1], -self.y[0]))


BIN_PAD_CLEARANCE = 0.06
"""Room kept between a box set into the bin and the bin wall across y, m: a pad (0.02 m)
squeezes that face while the box goes down."""


MAX_BOXES = 2
"""Boxes a scene holds at most: the bin takes two of the largest side by side."""


@dataclass(frozen=True)
class SceneConfig:
    """Geometry of the table-top scene. The scene is mirror-symmetric about y = 0."""

    arm_base_x: float = 0.0
    """x of both arm bases on the table edges, m."""
    arm_base_y: float = 0.60
    """|y| of the arm bases. The left arm stands at +y facing -y, the right arm at -y facing +y."""
    table_x: tuple[float, float] = (-0.65, 0.75)
    """Extent of the table top along x, m. Its surface is the plane z = 0."""
    table_half_width: float = 0.75
    """Half extent of the table top along y, m."""
    bin_center: tuple[float, float] = (-0.30, 0.0)
    """Centre (x, y) of the bin on the table, m. y must be 0 to keep the scene symmetric."""
    bin_inner: float = 0.40
    """Inside length of the bin along x, m."""
    bin_inner_y: float = 0.84
    """Inside length of the bin along y (between the arms), m: room for two of the largest
    boxes side by side along the grasp axis, with space for a pad beside each face."""
    bin_wall_height: float = 0.10
    """Height of the bin walls above the table, m."""
    bin_wall_thickness: float = 0.02
    """Thickness of the bin walls and floor, m."""
    box_footprint: tuple[float, float] = (0.20, 0.30)
    """Range of each box's side lengths in x and y, sampled per episode, m."""
    box_height: tuple[float, float] = (0.12, 0.16)
    """Range of each box's height, sampled per episode, m."""
    box_mass: tuple[float, float] = (0.5, 1.5)
    """Range of each box's mass, sampled per episode, kg."""
    box_friction: tuple[float, float] = (0.8, 1.2)
    """Range of each box's sliding friction coefficient, sampled per episode."""
    n_boxes: int = 1
    """Number of boxes in the model (1 or 2)."""
    left_only: Rect = field(default_factory=lambda: Rect(x=(0.32, 0.48), y=(0.22, 0.40)))
    """Table region reachable by the left arm only; the right-only region is its mirror."""
    shared: Rect = field(default_factory=lambda: Rect(x=(0.12, 0.40), y=(-0.10, 0.10)))
    """Table region reachable by both arms, where bimanual skills start."""
    reach_radius: float = 0.78
    """Horizontal reach of an end-effector at pushing height from its arm's base, m."""
    staging_slots: tuple[tuple[float, float], ...] = ((0.14, 0.0), (0.51, 0.0))
    """Centres (x, y) of the staging slots, m, in order of x (slot 0 nearest the bin): places
    where two boxes of the full ``box_footprint`` range stand at once, each graspable by the
    bimanual skills with the other still there. They lie on y = 0, packed along x, so that no
    pad squeezes between them (pads grasp the y faces). Slot 1 lies outside ``shared``, whose
    0.28 m of x cannot hold two 0.30 m boxes. Validated here: slots at least ``slot_spacing``
    apart (a box at any yaw beside an aligned one), the first clear of the bin and the last on
    the table for a box at any yaw. Checked by inverse kinematics on the grasp poses (pad at the
    middle of each y face, at grasp height, touching and opened) with the other slot's box in
    place, in tests/test_slots.py. Scanned with the same IK, both arms reach those poses for
    every corner of the size range at any yaw up to x = 0.52 (one at 0.53 fails, as the test
    shows). Two boxes both turned far from a lifting yaw may not fit side by side (two of the
    largest at 45 deg need 0.43 m)."""
    staging_gap: float = 0.005
    """Least free space, m, left by the staging-slot rules: between a box at any yaw in one
    slot and an aligned box in the next, and between a box at any yaw and the bin wall."""

    def __post_init__(self) -> None:
        _check(self.arm_base_y > 0.1, "scene.arm_base_y", self.arm_base_y, "> 0.1 m")
        _check_range("scene.box_footprint", self.box_footprint, 0.05, 0.5)
        _check_range("scene.box_height", self.box_height, 0.05, 0.4)
        _check_range("scene.box_mass", self.box_mass, 0.05, 10.0)
        _check_range("scene.box_friction", self.box_friction, 0.05, 3.0)
        _check(1 <= self.n_boxes <= MAX_BOXES, "scene.n_boxes", self.n_boxes, f"1 to {MAX_BOXES}")
        _check(self.bin_inner > 0.05, "scene.bin_inner", self.bin_inner, "> 0.05 m")
        _check(self.bin_inner_y > 0.05, "scene.bin_inner_y", self.bin_inner_y, "> 0.05 m")
        _check(
            self.box_footprint[1] < min(self.bin_inner, self.bin_inner_y),
            "scene.box_footprint",
            self.box_footprint,
            f"boxes smaller than the bin inside (scene.bin_inner = {self.bin_inner} m, "
            f"scene.bin_inner_y = {self.bin_inner_y} m)",
        )
        _check(self.bin_center[1] == 0.0, "scene.bin_center", self.bin_center, "y = 0 (symmetry)")
        _check(
            self.table_x[0] < self.arm_base_x < self.table_x[1],
            "scene.arm_base_x",
            self.arm_base_x,
            f"inside the table extent {self.table_x}",
        )
        for name in ("left_only", "shared"):
            r = getattr(self, name)
            _check(
                r.x[0] < r.x[1] and r.y[0] < r.y[1],
                f"scene.{name}",
                r,
                "a rectangle with min < max on both axes",
            )
        _check(
            self.shared.y[0] == -self.shared.y[1],
            "scene.shared",
            self.shared,
            "a region symmetric about y = 0",
        )
        self._check_slots()

    def _check_slots(self) -> None:
        slots = self.staging_slots
        _check(
            len(slots) >= 2 and all(len(s) == 2 for s in slots),
            "scene.staging_slots",
            slots,
            "at least two (x, y) pairs",
        )
        # JSON gives lists: keep a hashable tuple of float pairs.
        object.__setattr__(self, "staging_slots", tuple((float(x), float(y)) for x, y in slots))
        slots = self.staging_slots
        _check(self.staging_gap >= 0, "scene.staging_gap", self.staging_gap, ">= 0 m")
        xs = [float(s[0]) for s in slots]
        _check(
            all(float(s[1]) == 0.0 for s in slots),
            "scene.staging_slots",
            slots,
            "slots on y = 0 (mirror symmetry; packed along x, so no pad squeezes between two boxes)",
        )
        spacing = self.slot_spacing
        _check(
            all(b - a >= spacing - 1e-12 for a, b in zip(xs[:-1], xs[1:], strict=True)),
            "scene.staging_slots",
            slots,
            f"slots in order of x, each at least {spacing:.4f} m beyond the last (a box of the largest "
            f"footprint at any yaw beside an aligned one, scene.staging_gap = {self.staging_gap} m apart)",
        )
        r = self.box_radius_max
        near = self.bin_center[0] + self.bin_inner / 2 + self.bin_wall_thickness + self.staging_gap + r
        _check(
            xs[0] >= near - 1e-12,
            "scene.staging_slots",
            slots,
            f"slot x >= {near:.4f} m: a box of the largest footprint at any yaw clear of the bin by "
            f"scene.staging_gap = {self.staging_gap} m",
        )
        far = self.table_x[1] - r
        _check(xs[-1] <= far, "scene.staging_slots", slots, f"slot x <= {far:.4f} m (boxes on the table)")

    def bin_slot_y(self, half_extent_y: np.ndarray | float) -> np.ndarray:
        """Largest |y| of a box centre in the bin that leaves a pad room beside the box's
        outer face (``BIN_PAD_CLEARANCE``), for boxes of this half extent along y, m."""
        return self.bin_inner_y / 2 - BIN_PAD_CLEARANCE - np.asarray(half_extent_y, dtype=float)

    @property
    def box_radius_max(self) -> float:
        """Half diagonal of the largest box footprint: its half extent along x at 45 deg, m."""
        return 0.5 * math.hypot(self.box_footprint[1], self.box_footprint[1])

    @property
    def slot_spacing(self) -> float:
        """Least x distance between neighbouring staging slots, m: a box of the largest
        footprint at any yaw beside an aligned one, ``staging_gap`` apart."""
        return self.box_radius_max + self.box_footprint[1] / 2 + self.staging_gap

    @property
    def bin_half(self) -> np.ndarray:
        """Half inside lengths of the bin (x, y), m."""
        return np.array([self.bin_inner / 2, self.bin_inner_y / 2])

    @property
    def right_only(self) -> Rect:
        """Table region reachable by the right arm only (mirror of ``left_only``)."""
        return self.left_only.mirrored()

    def region(self, name: str) -> Rect:
        """The region called ``name``: one of REGIONS."""
        if name == "left_only":
            return self.left_only
        if name == "right_only":
            return self.right_only
        if name == "shared":
            return self.shared
        raise ConfigError(f"unknown region {name!r}: accepted {REGIONS}")


REGIONS = ("left_only", "right_only", "shared")


@dataclass(frozen=True)
class PhysicsConfig:
    """MuJoCo solver settings, chosen by measurement.

    Measured with 32 scripted squeeze-lift-holds of random boxes (0.5-1.5 kg) at dt 5 ms,
    Newton solver, friction 1.0: pyramidal cone with impratio 10 had no blow-ups, at most
    0.55 mm interpenetration and 7 mm mean slip over a 3 s hold; the elliptic cone at impratio
    10 blew up (box spun > 50 rad/s) in 9 of 32 squeezes and in ~1.5% of env steps of the
    contact benchmark; pyramidal at impratio 1 slipped 24 mm and penetrated 2.9 mm. Boxes at
    rest on the table stay put (tests/test_env.py). dt 5 ms is the largest step in the
    accepted range and halves the physics cost against 2.5 ms.
    """

    timestep: float = 0.005
    """Physics step, s. Accepted 0.002 to 0.005."""
    solver: str = "newton"
    """Constraint solver: newton, cg or pgs. Newton converges in few iterations on squeezes."""
    cone: str = "pyramidal"
    """Friction cone: pyramidal (stable and cheap here) or elliptic."""
    impratio: float = 10.0
    """Ratio of frictional to normal constraint impedance; > 1 stops squeezed boxes sliding."""
    iterations: int = 20
    """Maximum solver iterations per step."""
    ls_iterations: int = 10
    """Maximum line-search iterations per solver iteration."""
    friction: float = 1.0
    """Sliding friction of the arms' pads, the table and the bin."""

    def __post_init__(self) -> None:
        _check(
            0.002 <= self.timestep <= 0.005,
            "physics.timestep",
            self.timestep,
            "0.002 <= timestep <= 0.005 s",
        )
        _check(self.solver in ("newton", "cg", "pgs"), "physics.solver", self.solver, "newton, cg, pgs")
        _check(self.cone in ("elliptic", "pyramidal"), "physics.cone", self.cone, "elliptic, pyramidal")
        _check(self.impratio >= 1.0, "physics.impratio", self.impratio, ">= 1")
        _check(self.iterations >= 1, "physics.iterations", self.iterations, ">= 1")
        _check(self.ls_iterations >= 1, "physics.ls_iterations", self.ls_iterations, ">= 1")
        _check(0.0 < self.friction <= 3.0, "physics.friction", self.friction, "0 < friction <= 3")


@dataclass(frozen=True)
class OSCConfig:
    """Operational space controller gains, per arm."""

    kp_pos: float = 600.0
    """Position stiffness, 1/s^2 (task-space acceleration per metre of error)."""
    kp_ori: float = 1000.0
    """Orientation stiffness, 1/s^2 per radian of error. Stiff orientation keeps pads square."""
    damping_ratio: float = 1.0
    """Damping ratio of the task-space PD; 1 is critical damping."""
    kp_null: float = 20.0
    """Null-space posture stiffness towards the home posture, 1/s^2."""
    lambda_reg: float = 1e-3
    """Damping added to J M^-1 J^T before inverting it, for near-singular poses."""
    max_pos_error: float = 0.08
    """Position error is clipped to this length, m, so far targets do not saturate torques."""
    max_ori_error: float = 0.5
    """Orientation error is clipped to this angle, rad."""

    def __post_init__(self) -> None:
        for name in ("kp_pos", "kp_ori", "damping_ratio", "max_pos_error", "max_ori_error"):
            v = getattr(self, name)
            _check(v > 0, f"osc.{name}", v, "> 0")
        _check(self.kp_null >= 0, "osc.kp_null", self.kp_null, ">= 0")
        _check(self.lambda_reg >= 0, "osc.lambda_reg", self.lambda_reg, ">= 0")


@dataclass(frozen=True)
class EnvConfig:
    """The batched environment: rates, episode length, threads."""

    num_envs: int = 128
    """Number of simulations stepped together."""
    policy_hz: float = 20.0
    """Rate at which a policy sets end-effector targets, Hz."""
    control_hz: float = 100.0
    """Rate at which the OSC recomputes torques, Hz. Must divide the physics rate."""
    episode_seconds: float = 10.0
    """Episode length before truncation, s."""
    nthread: int = 0
    """C threads for the batch; 0 means one per CPU core."""
    start_q_noise: float = 0.02
    """Each episode starts both arms at the home posture +- this per joint (uniform), rad."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    osc: OSCConfig = field(default_factory=OSCConfig)

    def __post_init__(self) -> None:
        _check(self.num_envs >= 1, "env.num_envs", self.num_envs, ">= 1")
        _check(self.nthread >= 0, "env.nthread", self.nthread, ">= 0")
        _check(self.episode_seconds > 0, "env.episode_seconds", self.episode_seconds, "> 0 s")
        physics_hz = 1.0 / self.physics.timestep
        _check(
            0 < self.control_hz <= physics_hz and _divides(self.control_hz, physics_hz),
            "env.control_hz",
            self.control_hz,
            f"a divisor of the physics rate {physics_hz:g} Hz, at least 100 Hz recommended",
        )
        _check(
            0 < self.policy_hz <= self.control_hz and _divides(self.policy_hz, self.control_hz),
            "env.policy_hz",
            self.policy_hz,
            f"a divisor of env.control_hz = {self.control_hz:g} Hz",
        )

    @property
    def substeps_per_control(self) -> int:
        """Physics steps per OSC update."""
        return round(1.0 / (self.physics.timestep * self.control_hz))

    @property
    def controls_per_policy(self) -> int:
        """OSC updates per policy step."""
        return round(self.control_hz / self.policy_hz)

    @property
    def substeps_per_policy(self) -> int:
        """Physics steps per policy step."""
        return self.substeps_per_control * self.controls_per_policy

    @property
    def max_episode_steps(self) -> int:
        """Policy steps per episode."""
        return int(math.ceil(self.episode_seconds * self.policy_hz))


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters for skill training (stable-baselines3 names)."""

    total_steps: int = 5_000_000
    """Environment steps to train for (over all envs)."""
    n_steps: int = 32
    """Steps per env per rollout."""
    batch_size: int = 2048
    """Minibatch size: 2 minibatches of a 128 x 32 rollout, 8 gradient steps per rollout with
    n_epochs = 4. Against the earlier 4 x 1024 and 5 epochs (20 steps) push from scratch
    succeeded in 44 % of training episodes at 0.75-1.0 M steps against 28 % (0.61 against 0.46
    on 200 fresh goals at 1 M), with 0.8 x the update work; 3 epochs fell to 7 % (measured
    in the training-throughput round, before the (128, 128) nets). (A single full-rollout
    minibatch, 5 steps per rollout, had not learned push at 1.35 M steps.)"""
    n_epochs: int = 4
    learning_rate: float = 3e-4
    """The rate, or with the adaptive schedule the rate it starts from."""
    gamma: float = 0.97
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (128, 128)
    """Hidden layers of the actor and of the critic (separate networks). On this 2-core
    machine, idle, ``tandem bench --train``: (256, 256) spent 47 ms of every 1,000 env steps in
    gradient updates (each a minibatch forward and backward near the core's peak rate), with
    PPO at 0.70 of the env-only rate on push and 0.72 on bi_pick_place; (128, 128) gives 0.85
    and 0.88 (``results/bench/train_*.json``; two update threads on (256, 256): 0.73).
    Learning kept pace: push from scratch succeeded in 42 % of training episodes at 0.75-1.0 M
    steps against 44 % (docs/speed.md)."""
    log_std_init: float = -0.5
    checkpoint_every: int = 20
    """Rollouts between checkpoints."""
    stop_success: float = 0.97
    """Stop early once the training success rate (episodes ending in the last 3 rollouts that
    ended any, stochastic actions) reaches this; above 1 never stops early."""
    min_steps: int = 1_000_000
    """No early stop before this many env steps."""
    seed: int = 0
    lr_schedule: str = "constant"
    """"constant" (``learning_rate`` throughout) or "adaptive": after each update the rate is
    divided by 1.5 if the update's mean approximate KL exceeded 2 x ``target_kl`` and multiplied
    by 1.5 if it stayed under half of it, within [1e-5, 1e-2] (``learning_rate`` is the start)."""
    target_kl: float = 0.01
    """The KL the adaptive schedule steers to. On push at 0.01 the rate stayed near 3e-4; at 0.02
    it rose to 6.75e-4 and push learned slower (30 % at 0.75-1.0 M steps against 44 %); on
    bi_pick_place at 0.01 it fell to 1.3e-4 by 0.5 M steps and 6e-5 by 5.4 M, and no episode
    succeeded in 6 M steps. Hence the constant default."""
    posture_ramp_steps: int = 0
    """A curriculum of arm postures: over the first this many env steps the start-posture noise
    grows linearly from ``posture_ramp_from`` to the skill's ``env.start_q_noise``; 0: none.
    The shipped push learned from home +- 0.02 rad for 5 M steps, then +- 0.15 (89.0 % on 500
    goals); from scratch at +- 0.15 throughout it stalled near 77 % training success from 4 M
    steps on and scored 78.4 % at 6 M; ramped over 4 M steps, 85.6 % at 7.5 M (docs/speed.md)."""
    posture_ramp_from: float = 0.02
    """The start-posture noise the curriculum begins with, rad (the task's home +- 0.02)."""
    update_threads: int = 1
    """torch threads for gradient updates; 0 means one per CPU core (MuJoCo's batch threads are
    idle then). Rollouts use 1 (the batch has the cores). On the 2-core machine 2 threads were
    no faster (0.200 against 0.194 s per push update, nothing else running), so 1. tandem makes
    waiting OpenMP threads sleep (``OMP_WAIT_POLICY=PASSIVE``, set when tandem is imported
    before torch): spinning, 2 threads took 5-10 x longer than 1 under load."""

    def __post_init__(self) -> None:
        _check(self.lr_schedule in PPO_LR_SCHEDULES, "ppo.lr_schedule", self.lr_schedule, str(PPO_LR_SCHEDULES))
        _check(self.target_kl > 0, "ppo.target_kl", self.target_kl, "> 0")
        _check(self.update_threads >= 0, "ppo.update_threads", self.update_threads, ">= 0 (0: one per core)")
        _check(self.n_steps >= 1, "ppo.n_steps", self.n_steps, ">= 1")
        _check(self.posture_ramp_steps >= 0, "ppo.posture_ramp_steps", self.posture_ramp_steps, ">= 0 (0: none)")
        _check(self.posture_ramp_from >= 0, "ppo.posture_ramp_from", self.posture_ramp_from, ">= 0 rad")
        _check(self.batch_size >= 1, "ppo.batch_size", self.batch_size, ">= 1")
        _check(self.n_epochs >= 1, "ppo.n_epochs", self.n_epochs, ">= 1")
        _check(0 < self.learning_rate < math.inf, "ppo.learning_rate", self.learning_rate, "a finite number > 0")
        _check(self.total_steps >= 1, "ppo.total_steps", self.total_steps, ">= 1")
        _check(self.min_steps >= 0, "ppo.min_steps", self.min_steps, ">= 0")
        _check(self.checkpoint_every >= 1, "ppo.checkpoint_every", self.checkpoint_every, ">= 1 rollouts")
        _check(0 < self.gamma <= 1, "ppo.gamma", self.gamma, "0 < gamma <= 1")
        _check(0 <= self.gae_lambda <= 1, "ppo.gae_lambda", self.gae_lambda, "0 <= gae_lambda <= 1")
        _check(0 < self.clip_range < math.inf, "ppo.clip_range", self.clip_range, "a finite number > 0")
        _check(0 <= self.ent_coef < math.inf, "ppo.ent_coef", self.ent_coef, "a finite number >= 0")
        _check(math.isfinite(self.log_std_init), "ppo.log_std_init", self.log_std_init, "a finite number")
        _check(math.isfinite(self.stop_success), "ppo.stop_success", self.stop_success, "a number (above 1: never)")
        _check(
            len(self.net_arch) >= 1 and all(w >= 1 for w in self.net_arch),
            "ppo.net_arch",
            self.net_arch,
            "one or more layer widths, each >= 1",
        )


PPO_LR_SCHEDULES = ("constant", "adaptive")


def _divides(a: float, b: float) -> bool:
    r = b / a
    return abs(r - round(r)) < 1e-9


T = TypeVar("T")


def to_dict(cfg: Any) -> dict:
    """A JSON-ready dict of a (nested) config dataclass."""
    return dataclasses.asdict(cfg)


def from_dict(cls: type[T], data: dict) -> T:
    """Rebuild config ``cls`` from :func:`to_dict` output, validating every field."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__} must be a JSON object of fields, got {type(data).__name__}")
    hints = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(hints)
    if unknown:
        raise ConfigError(f"unknown fields {sorted(unknown)} for {cls.__name__}: accepted {sorted(hints)}")
    kwargs = {}
    import typing

    types = typing.get_type_hints(cls)
    for name, value in data.items():
        t = types[name]
        if dataclasses.is_dataclass(t):
            if not isinstance(value, dict):
                raise ConfigError(f"config field {name!r} of {cls.__name__} must be an object, got {value!r}")
            kwargs[name] = from_dict(t, value)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as e:  # a wrongly typed value met a comparison in validation
        raise ConfigError(f"{cls.__name__}: a field has the wrong type ({e})") from None


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically: a reader sees the old file or the new one
    (:func:`tandem.util.atomic_write`)."""
    atomic_write(path, text)


def save_config(cfg: Any, path: str | os.PathLike) -> None:
    """Save a resolved config as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """The JSON in ``path``; a missing or unreadable file is a :class:`ConfigError` naming
    ``what`` it is and the path."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(path)!r} does not exist") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{what} {str(path)!r} is not valid JSON: {e}") from None


def load_config(cls: type[T], path: str | os.PathLike) -> T:
    """Load and validate a config saved by :func:`save_config`."""
    return from_dict(cls, read_json(path, "config file"))
