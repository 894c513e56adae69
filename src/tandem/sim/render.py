"""Offscreen rendering of one simulation of a batch, and MP4 writing.

Headless machines render through EGL (``MUJOCO_GL=egl``, set in ``tandem/__init__`` unless
the caller chose). MuJoCo reads ``MUJOCO_GL`` once, when it is imported, so a process cannot
switch to OSMesa after EGL failed: the error says to rerun with ``MUJOCO_GL=osmesa``.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from tandem.config import ConfigError
from tandem.sim.backend import PhysicsBackend
from tandem.util import atomic_write


def _make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:
        backend = os.environ.get("MUJOCO_GL", "")
        other = "MUJOCO_GL=egl (libegl1)" if backend == "osmesa" else "MUJOCO_GL=osmesa (libosmesa6)"
        raise ConfigError(
            f"offscreen rendering failed with MUJOCO_GL={backend or '(unset)'} ({e}); install its "
            f"library (egl: libegl1, osmesa: libosmesa6) or rerun with {other}"
        ) from e


SHADOW_SIZE = 1024
"""Shadow-map side (px) for offscreen frames. MuJoCo's default, 4096, with 4x multisampling made
a frame take 0.53 s here (software EGL, 480 x 360, 2 cores); 1024 without multisampling takes
0.11 s and looks the same but for slightly harder edges (`tandem demo` films two methods)."""
OFF_SAMPLES = 0
"""Multisampling of offscreen frames (MuJoCo's default: 4; it doubles a frame's cost here)."""


SYNCED_FIELDS = ("geom_size", "geom_rbound", "geom_aabb", "geom_pos", "geom_quat", "geom_rgba")
"""Per-simulation model fields a frame re-reads from its simulation (an env's reset gives each
box its layout's size): without it a renderer made before a reset drew the model's default boxes."""


class SimRenderer:
    """Renders simulation ``sim`` of a backend from a named camera; call :meth:`frame`."""

    def __init__(
        self,
        backend: PhysicsBackend,
        sim: int = 0,
        camera: str = "front",
        height: int = 480,
        width: int = 640,
    ):
        self.backend = backend
        self.sim = sim
        self.camera = camera
        self.height, self.width = height, width
        self.refresh_model()

    def refresh_model(self) -> None:
        """Copy the simulation's model for drawing (its visual settings ours; :meth:`frame` keeps
        its per-simulation fields current)."""
        self.model = self.backend.get_model(self.sim)  # a copy: its visual settings are ours
        self.model.vis.quality.shadowsize = SHADOW_SIZE
        self.model.vis.quality.offsamples = OFF_SAMPLES
        self.data = mujoco.MjData(self.model)
        self.renderer = _make_renderer(self.model, self.height, self.width)

    def frame(self) -> np.ndarray:
        """An RGB image [H, W, 3] uint8 of the simulation's current state."""
        model = self.backend.get_model(self.sim)  # 0.5 ms here, against 110 ms for the frame
        for name in SYNCED_FIELDS:
            getattr(self.model, name)[:] = getattr(model, name)
        src = self.backend.get_data(self.sim)
        self.data.qpos[:] = src.qpos
        self.data.qvel[:] = src.qvel
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def write_video(path: str | os.PathLike, frames: list[np.ndarray], fps: float) -> Path:
    """Encode RGB frames as an H.264 MP4 (imageio-ffmpeg), written atomically."""
    import imageio.v2 as imageio

    def encode(tmp: Path) -> None:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)

    return atomic_write(path, encode)
