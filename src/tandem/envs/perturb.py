"""Perturbations of the bin task for robustness evaluation (``tandem eval --perturb.*``).

Two kinds, applied in different places:

- **Physics** (:class:`tandem.envs.batched.BimanualEnv`): box mass and friction scales, set
  with the box parameters at every reset, and a mid-episode shove of one box (its free joint's
  horizontal velocity is set once per episode, at ``shove_time``).
- **Perception** (:class:`ObservationNoise`, applied by the executor where it reads the
  observation): Gaussian noise on each box's observed position and yaw. The scheduler, the
  expert and the skills see the noisy pose; the simulation and the task's metrics (stages, CP,
  success, ED) use the true one.

The defaults perturb nothing, and an unperturbed run draws no extra random numbers, so it is
bit-identical to a run without this module.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tandem.config import ConfigError
from tandem.envs.box_pose import box_yaw_and_size, quat_yaw, wrap_box_yaw
from tandem.util import random_stream

MAX_MASS_SCALE = 10.0
MAX_FRICTION_SCALE = 3.0
MAX_POS_NOISE = 0.1
"""m"""
MAX_YAW_NOISE = 0.5
"""rad"""
MAX_SHOVE_SPEED = 3.0
"""m/s (a physics blow-up is declared above ``batched.MAX_QVEL``)"""
NOISE_STREAM = 7919
"""(seed, NOISE_STREAM, episode): each episode's observation noise has its own random stream."""
SHOVE_STREAM = 7907
"""(seed, episode, SHOVE_STREAM): each episode's shove directions have their own random stream."""


def _bad(flag: str, value: object, accepted: str) -> ConfigError:
    return ConfigError(f"--perturb.{flag} {value!r}: accepted {accepted}")


@dataclass(frozen=True)
class PerturbConfig:
    """Perturbations of the physics and of the observed box poses; the defaults perturb nothing."""

    mass_scale: float = 1.0
    """Multiplies every box's mass and inertia (the layout's mass, 0.5-1.5 kg, stays what was drawn)."""
    friction_scale: float = 1.0
    """Multiplies the sliding friction of every geom, so of every contact: MuJoCo takes the larger
    of the two geoms' coefficients, and the table, bin and pads have 1.0, so scaling the boxes
    alone would leave their contacts with those unchanged below 1."""
    pose_noise_pos: float = 0.0
    """Standard deviation (m) of Gaussian noise added to each observed box position, per axis,
    drawn afresh at every policy step (20 Hz). Only what the scheduler, expert and skills see."""
    pose_noise_yaw: float = 0.0
    """Standard deviation (rad) of Gaussian noise on each observed box yaw (a turn of its observed
    orientation about world z), drawn afresh at every policy step."""
    shove_speed: float = 0.0
    """Horizontal speed (m/s) set on one box's free joint once per episode, at the shove time
    (its vertical and angular velocity are kept); 0: no shove. 1 m/s slides a resting box 4-7 cm."""
    shove_time: float = 2.0
    """When the shove happens, s after the episode's start (rounded to a policy step, 0.05 s)."""
    shove_box: int = 0
    """Which box is shoved (0 or, with two objects, 1)."""
    shove_direction: float | None = None
    """Direction of the shove, rad about world z (0: +x, away from the bin; pi/2: towards the
    left arm); None: drawn uniformly per episode."""

    def __post_init__(self) -> None:
        def finite(v) -> bool:
            return isinstance(v, (int, float)) and math.isfinite(v)

        if not (finite(self.mass_scale) and 0 < self.mass_scale <= MAX_MASS_SCALE):
            raise _bad("mass-scale", self.mass_scale, f"a number > 0 and <= {MAX_MASS_SCALE}")
        if not (finite(self.friction_scale) and 0 < self.friction_scale <= MAX_FRICTION_SCALE):
            raise _bad("friction-scale", self.friction_scale, f"a number > 0 and <= {MAX_FRICTION_SCALE}")
        if not (finite(self.pose_noise_pos) and 0 <= self.pose_noise_pos <= MAX_POS_NOISE):
            raise _bad("pose-noise-pos", self.pose_noise_pos, f"a standard deviation in [0, {MAX_POS_NOISE}] m")
        if not (finite(self.pose_noise_yaw) and 0 <= self.pose_noise_yaw <= MAX_YAW_NOISE):
            raise _bad("pose-noise-yaw", self.pose_noise_yaw, f"a standard deviation in [0, {MAX_YAW_NOISE}] rad")
        if not (finite(self.shove_speed) and 0 <= self.shove_speed <= MAX_SHOVE_SPEED):
            raise _bad("shove-speed", self.shove_speed, f"a speed in [0, {MAX_SHOVE_SPEED}] m/s")
        if not (finite(self.shove_time) and self.shove_time >= 0):
            raise _bad("shove-time", self.shove_time, "a time >= 0 s")
        if not isinstance(self.shove_box, int) or self.shove_box not in (0, 1):
            raise _bad("shove-box", self.shove_box, "0 or 1 (a box of the task)")
        if self.shove_direction is not None and not finite(self.shove_direction):
            raise _bad("shove-direction", self.shove_direction, "an angle in rad, or None (drawn per episode)")

    @property
    def physics_nominal(self) -> bool:
        """No change to the simulation."""
        return self.mass_scale == 1.0 and self.friction_scale == 1.0 and self.shove_speed == 0.0

    @property
    def observation_nominal(self) -> bool:
        """No noise on what the methods observe."""
        return self.pose_noise_pos == 0.0 and self.pose_noise_yaw == 0.0

    @property
    def nominal(self) -> bool:
        return self.physics_nominal and self.observation_nominal

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        """A short label, e.g. ``mass x1.5, shove 1.0 m/s at 2.0 s``; ``nominal`` when nothing changes."""
        parts = []
        if self.mass_scale != 1.0:
            parts.append(f"mass x{self.mass_scale:g}")
        if self.friction_scale != 1.0:
            parts.append(f"friction x{self.friction_scale:g}")
        if not self.observation_nominal:
            parts.append(f"pose noise {self.pose_noise_pos * 100:g} cm / {self.pose_noise_yaw:g} rad")
        if self.shove_speed != 0.0:
            where = "" if self.shove_box == 0 else f" (box {self.shove_box})"
            parts.append(f"shove {self.shove_speed:g} m/s at {self.shove_time:g} s{where}")
        return ", ".join(parts) or "nominal"


def check_boxes(cfg: PerturbConfig, n_boxes: int) -> None:
    """Refuse a shove of a box the task does not have."""
    if cfg.shove_speed > 0 and cfg.shove_box >= n_boxes:
        raise _bad("shove-box", cfg.shove_box, f"0..{n_boxes - 1}: the task has {n_boxes} box(es)")


def turn_about_z(quat: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions [..., 4] (w, x, y, z) turned by ``angle`` [...] (rad) about world z."""
    c, s = np.cos(angle / 2), np.sin(angle / 2)
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    # (c, 0, 0, s) * (w, x, y, z): a rotation about world z applied after the box's own.
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], -1)


class ObservationNoise:
    """Gaussian noise on the observed box poses (``box_pos``, ``box_quat``, ``box_yaw``,
    ``box_size``), from a seeded stream per observation row; velocities and the arms' state are
    untouched. A row's stream runs on across the episodes that row holds: a caller that
    restarts rows (:meth:`tandem.task.executor.Executor.restart`) makes every row draw at
    each restart, so only an evaluation's rows (one episode each) are keyed by episode. The
    callers that restart rows (the gymnasium env, hrl training) run without noise.

    ``box_yaw`` and ``box_size`` are recomputed from the noisy orientation exactly as
    :meth:`BimanualEnv.observe` computes them, so a yaw pushed across the +-pi/4 wrap swaps the
    box's x and y sizes as a true turn would.
    """

    def __init__(self, cfg: PerturbConfig, seed: int, first_episode: int = 0):
        self.cfg = cfg
        self.seed = int(seed)
        self.first_episode = int(first_episode)
        self.rngs: list[np.random.Generator] = []
        """Row i of the observations draws from (seed, NOISE_STREAM, first_episode + i): an
        episode's noise does not depend on the batch it runs in (as the env's own streams)."""

    def _rng(self, n: int) -> list[np.random.Generator]:
        while len(self.rngs) < n:
            self.rngs.append(random_stream(self.seed, NOISE_STREAM, self.first_episode + len(self.rngs)))
        return self.rngs[:n]

    def __call__(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """A noisy copy of ``obs`` (``obs`` itself, no numbers drawn, when there is no noise)."""

        cfg = self.cfg
        if cfg.observation_nominal:
            return obs
        pos, quat = obs["box_pos"], obs["box_quat"]
        n, k = pos.shape[:2]
        rngs = self._rng(n)
        d_pos = np.stack([r.normal(0.0, cfg.pose_noise_pos, (k, 3)) for r in rngs])
        d_yaw = np.stack([r.normal(0.0, cfg.pose_noise_yaw, k) for r in rngs])
        # The boxes' unswapped sizes: undo the swap observe() made for the true orientation.
        raw = quat_yaw(quat)
        odd = (np.rint((raw - wrap_box_yaw(raw)) / (np.pi / 2)).astype(np.int64) % 2 == 1)[..., None]
        size = np.where(odd, obs["box_size"][..., [1, 0, 2]], obs["box_size"])
        noisy_quat = turn_about_z(quat, d_yaw)
        yaw, noisy_size = box_yaw_and_size(noisy_quat, size)
        return {**obs, "box_pos": pos + d_pos, "box_quat": noisy_quat, "box_yaw": yaw, "box_size": noisy_size}
