"""The one interface through which tandem steps physics.

Environments, skills and controllers only see :class:`PhysicsBackend`: numpy arrays with a
leading simulation axis and a handful of calls. :class:`MujocoBatchBackend` implements it on
``mujoco.batch.Batch`` (C threads over CPU cores); a GPU backend on the same MJCF (MuJoCo Warp)
would implement the same protocol without touching the environments, skills and controllers.
The benchmarks (``tandem.bench``, ``tandem.bench_train``) also time and report this backend's
own ``step_raw`` and ``nthread``, outside the protocol: another backend needs those two for
``tandem bench``.
"""

from __future__ import annotations

import os
from typing import Protocol

import mujoco
import mujoco.batch
import numpy as np

# Fields the OSC and the observations read after every step; bound once, updated in place.
OUTPUT_FIELDS = (
    "M",
    "qfrc_bias",
    "xaxis",
    "xanchor",
    "site_xpos",
    "site_xmat",
    "xpos",
    "xquat",
    "xmat",
    "sensordata",
)
STATE_FIELDS = ("qpos", "qvel", "ctrl", "time")
# mj_step resets a simulation whose state goes bad (NaN, huge values) and only counts a
# warning; these counters tell the backend which simulations it must report as failed.
BAD_STATE_WARNINGS = [
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC),
]


class PhysicsBackend(Protocol):
    """N simulations of one model, stepped together.

    Attributes (all numpy, leading axis N = ``nsim``):
        model: the shared ``mujoco.MjModel`` (per-simulation fields via ``expand``).
        qpos [N, nq], qvel [N, nv], ctrl [N, nu], time [N]: state, writable views.
        M [N, nC] (CSR mass matrix, ``model.M_rowadr``/``M_colind``), qfrc_bias [N, nv],
        xaxis / xanchor [N, njnt, 3], site_xpos [N, nsite, 3], site_xmat [N, nsite, 9],
        xpos [N, nbody, 3], xquat [N, nbody, 4], xmat [N, nbody, 9], sensordata [N, nsensor]:
        derived fields, current after every call (read-only).
    """

    model: mujoco.MjModel
    nsim: int

    def reset(self, ids: np.ndarray) -> None:
        """Reset simulations ``ids`` to the model defaults without computing anything."""

    def forward(self, ids: np.ndarray | None = None) -> None:
        """Recompute derived fields from the state of simulations ``ids`` (None: all)."""

    def step(self, nstep: int) -> np.ndarray:
        """Advance every simulation ``nstep`` physics steps; return the ids that failed."""

    def expand(self, name: str) -> np.ndarray:
        """A model field made per-simulation, [N, ...], writable."""

    def set_const(self, ids: np.ndarray) -> None:
        """Recompute model constants of ``ids`` after writing expanded mass or size fields."""

    def get_model(self, sim: int) -> mujoco.MjModel:
        """A copy of simulation ``sim``'s model, with its per-simulation fields, e.g. for rendering."""

    def get_data(self, sim: int) -> mujoco.MjData:
        """A copy of simulation ``sim``'s MjData."""


class MujocoBatchBackend:
    """:class:`PhysicsBackend` on ``mujoco.batch.Batch`` with one persistent MjData per sim."""

    def __init__(self, model: mujoco.MjModel, nsim: int, nthread: int = 0):
        self.model = model
        self.nsim = nsim
        self.nthread = nthread or os.cpu_count() or 1
        self._batch = mujoco.batch.Batch(model, nsim, nthread=self.nthread, persistent=True)
        for name in STATE_FIELDS + OUTPUT_FIELDS:
            setattr(self, name, self._batch.bind(name))

    def reset(self, ids: np.ndarray) -> None:
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)

    def forward(self, ids: np.ndarray | None = None) -> None:
        self._batch.forward(ids)

    def step(self, nstep: int) -> np.ndarray:
        warnings = self._batch.warning
        before = warnings[:, BAD_STATE_WARNINGS, 1].sum(1)
        failed = np.zeros(0, dtype=np.int64)
        # stage=VEL leaves the mass matrix, bias forces and kinematics current at the new
        # state for the controller; a persistent batch reuses them, so it costs nothing extra.
        try:
            self._batch.step(nstep=nstep, stage=mujoco.mjtStage.mjSTAGE_VEL)
        except mujoco.batch.SimulationError as e:
            failed = np.asarray(e.ids, dtype=np.int64)
        reset_inside = np.flatnonzero(self._batch.warning[:, BAD_STATE_WARNINGS, 1].sum(1) > before)
        return np.union1d(failed, reset_inside).astype(np.int64)

    def step_raw(self, nstep: int) -> None:
        """Plain ``mj_step`` x nstep on every simulation: the benchmark's reference."""
        self._batch.step(nstep=nstep)

    def expand(self, name: str) -> np.ndarray:
        return self._batch.expand(name)

    def set_const(self, ids: np.ndarray) -> None:
        self._batch.set_const(ids)

    def get_model(self, sim: int) -> mujoco.MjModel:
        return self._batch.get_model(sim)

    def get_data(self, sim: int) -> mujoco.MjData:
        return self._batch.get_data(sim)

    def error(self, sim: int) -> str:
        return self._batch.error(sim)
