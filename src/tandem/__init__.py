"""tandem: learning to plan and schedule reinforcement-learned bimanual skills."""

import os

# Offscreen rendering must pick its GL backend before mujoco is first imported; EGL works
# headless. A caller's own MUJOCO_GL (e.g. glfw for the viewer, osmesa) wins.
os.environ.setdefault("MUJOCO_GL", "egl")

# Kernel choices that would make results depend on the CPU model, pinned before numpy and
# torch read them (tandem.numerics; TANDEM_NATIVE_NUMERICS=1 keeps the native ones).
from tandem import numerics  # noqa: E402

numerics.pin()

from tandem.registration import register_envs  # noqa: E402  (after MUJOCO_GL; imports gymnasium only)

register_envs()

__version__ = "0.1.0"
