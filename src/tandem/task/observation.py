"""The scheduler's observation: one flat vector per step, and the rolling window of them.

Per step, [D] float32 (units m, rad; ``MAX_BOXES`` object slots, those past the task's objects
zero and masked out), laid out by :class:`ObsLayout`:

==================  =====  =============================================================
part                size   content
==================  =====  =============================================================
arms                2x20   per arm: q (7), 0.1 qd (7), pad position (3), sin/cos pad yaw
                           (2), normalised pad force (1)
objects             Kx11   per object slot: present (1), position (3), sin/cos 4 yaw (2),
                           size (3), in bin (1), speed (1)
goal                2      bin centre (x, y)
running             2xS    per arm: one-hot of the skill it runs now (all zero when free);
                           S skills of the registry
time                1      seconds since the episode began / ``spec.TIME_SCALE_S``
==================  =====  =============================================================

Read parts by name (``layout.part(frame, "objects")``, ``layout.objects(frame)``), never by
offset arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tandem.config import MAX_BOXES, SceneConfig
from tandem.envs.batched import PAD_FORCE_SCALE
from tandem.skills import registry
from tandem.task.metrics import in_bin
from tandem.task.spec import TIME_SCALE_S

ARM_DIM = 20
OBJ_DIM = 11
OBJ_FIELDS = {
    "present": slice(0, 1),
    "pos": slice(1, 4),
    "yaw4": slice(4, 6),
    "size": slice(6, 9),
    "in_bin": slice(9, 10),
    "speed": slice(10, 11),
}
"""The entries of one object slot."""


@dataclass(frozen=True)
class ObsLayout:
    """Where each part of a task-observation frame lies ([..., dim] arrays)."""

    n_skills: int
    max_objects: int = MAX_BOXES

    @property
    def sizes(self) -> dict[str, int]:
        return {
            "arms": 2 * ARM_DIM,
            "objects": self.max_objects * OBJ_DIM,
            "goal": 2,
            "running": 2 * self.n_skills,
            "time": 1,
        }

    @property
    def dim(self) -> int:
        return sum(self.sizes.values())

    def slice(self, part: str) -> slice:
        start = 0
        for name, size in self.sizes.items():
            if name == part:
                return slice(start, start + size)
            start += size
        raise KeyError(f"no observation part {part!r}: accepted {list(self.sizes)}")

    def part(self, frame: np.ndarray, part: str) -> np.ndarray:
        return frame[..., self.slice(part)]

    def objects(self, frame: np.ndarray) -> np.ndarray:
        """[..., max_objects, OBJ_DIM] the object slots."""
        return self.part(frame, "objects").reshape(*frame.shape[:-1], self.max_objects, OBJ_DIM)

    def object_field(self, frame: np.ndarray, field: str) -> np.ndarray:
        """[..., max_objects, n] one entry of every object slot (``OBJ_FIELDS``)."""
        return self.objects(frame)[..., OBJ_FIELDS[field]]

    def present(self, frame: np.ndarray) -> np.ndarray:
        """[..., max_objects] bool: the slot holds an object of this task."""
        return self.object_field(frame, "present")[..., 0] > 0.5


def obs_layout() -> ObsLayout:
    """The layout for the skills registered now."""
    return ObsLayout(n_skills=registry.count())


def task_obs_dim() -> int:
    return obs_layout().dim


def task_observation(obs: dict[str, np.ndarray], running: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[N, D] from the env's observation dict and the running skill ids [N, 2] (-1 free)."""
    layout = obs_layout()
    n = obs["q"].shape[0]
    k = obs["box_pos"].shape[1]
    yaw = obs["ee_yaw"]
    arms = np.concatenate(
        [
            obs["q"],
            0.1 * obs["qd"],
            obs["ee_pos"],
            np.sin(yaw)[..., None],
            np.cos(yaw)[..., None],
            obs["pad_force"][..., None] / PAD_FORCE_SCALE,
        ],
        -1,
    ).reshape(n, -1)
    objs = np.zeros((n, layout.max_objects, OBJ_DIM))
    byaw = obs["box_yaw"]
    objs[:, :k] = np.concatenate(
        [
            np.ones((n, k, 1)),
            obs["box_pos"],
            np.sin(4 * byaw)[..., None],
            np.cos(4 * byaw)[..., None],
            obs["box_size"],
            in_bin(obs["box_pos"], obs["box_size"], scene)[..., None],
            np.linalg.norm(obs["box_linvel"], axis=-1, keepdims=True),
        ],
        -1,
    )
    goal = np.broadcast_to(np.asarray(scene.bin_center), (n, 2))
    onehot = np.zeros((n, 2, layout.n_skills))
    on = running >= 0
    onehot[np.nonzero(on)[0], np.nonzero(on)[1], running[on]] = 1.0
    return np.concatenate(
        [arms, objs.reshape(n, -1), goal, onehot.reshape(n, -1), obs["time"][:, None] / TIME_SCALE_S], 1
    ).astype(np.float32)


class History:
    """The last ``window`` task observations of every env, [N, window, D]; older first.

    At an episode's start the window is filled with its first observation.
    """

    def __init__(self, num_envs: int, window: int, dim: int | None = None):
        self.buf = np.zeros((num_envs, window, dim or task_obs_dim()), dtype=np.float32)
        self.window = window

    def reset(self, ids: np.ndarray, first: np.ndarray) -> None:
        self.buf[ids] = first[:, None]

    def push(self, x: np.ndarray) -> None:
        self.buf[:, :-1] = self.buf[:, 1:]
        self.buf[:, -1] = x

    def get(self, ids: np.ndarray) -> np.ndarray:
        return self.buf[ids].copy()
