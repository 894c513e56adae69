"""tandem: learning to plan and schedule reinforcement-learned bimanual skills."""

import os

# Offscreen rendering must pick its GL backend before mujoco is first imported; EGL works
# headless. A caller's own MUJOCO_GL (e.g. glfw for the viewer, osmesa) wins.
os.environ.setdefault("MUJOCO_GL", "egl")

from tandem.registration import register_envs  # noqa: E402  (after MUJOCO_GL; imports gymnasium only)

register_envs()

__version__ = "0.1.0"
