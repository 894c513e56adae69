"""The scheduler's observation: one flat vector per step, and the rolling window of them.

Per step, [TASK_OBS_DIM] float32 (units m, rad; two object slots, the second zero and masked
out in one-object tasks):

==================  =====  =============================================================
part                size   content
==================  =====  =============================================================
arms                2x20   per arm: q (7), 0.1 qd (7), pad position (3), sin/cos pad yaw
                           (2), normalised pad force (1)
objects             2x11   per object: present (1), position (3), sin/cos 4 yaw (2), size
                           (3), in bin (1), speed (1)
goal                2      bin centre (x, y)
running skills      2x6    per arm: one-hot of the skill it runs now (all zero when free)
time                1      seconds since the episode began / TIME_SCALE (20)
==================  =====  =============================================================
"""

from __future__ import annotations

import numpy as np

from tandem.config import SceneConfig
from tandem.envs.batched import PAD_FORCE_SCALE
from tandem.task.library import SKILLS
from tandem.task.metrics import in_bin

MAX_OBJECTS = 2
ARM_DIM = 20
OBJ_DIM = 11
TASK_OBS_DIM = 2 * ARM_DIM + MAX_OBJECTS * OBJ_DIM + 2 + 2 * len(SKILLS) + 1
TIME_SCALE = 20.0
"""Seconds per unit of the time feature (the two-object time limit), one scale for every
task so that one scheduler reads them all; shipped schedulers were trained with it."""


def task_observation(obs: dict[str, np.ndarray], running: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """[N, TASK_OBS_DIM] from the env's observation dict and the running skill ids [N, 2] (-1 free)."""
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
    objs = np.zeros((n, MAX_OBJECTS, OBJ_DIM))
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
    onehot = np.zeros((n, 2, len(SKILLS)))
    on = running >= 0
    onehot[np.nonzero(on)[0], np.nonzero(on)[1], running[on]] = 1.0
    return np.concatenate(
        [arms, objs.reshape(n, -1), goal, onehot.reshape(n, -1), obs["time"][:, None] / TIME_SCALE], 1
    ).astype(np.float32)


class History:
    """The last ``window`` task observations of every env, [N, window, D]; older first.

    At an episode's start the window is filled with its first observation.
    """

    def __init__(self, num_envs: int, window: int, dim: int = TASK_OBS_DIM):
        self.buf = np.zeros((num_envs, window, dim), dtype=np.float32)
        self.window = window

    def reset(self, ids: np.ndarray, first: np.ndarray) -> None:
        self.buf[ids] = first[:, None]

    def push(self, x: np.ndarray) -> None:
        self.buf[:, :-1] = self.buf[:, 1:]
        self.buf[:, -1] = x

    def get(self, ids: np.ndarray) -> np.ndarray:
        return self.buf[ids].copy()
