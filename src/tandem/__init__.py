"""tandem: learning to plan and schedule reinforcement-learned bimanual skills."""

import os

# Offscreen rendering must pick its GL backend before mujoco is first imported; EGL works
# headless. A caller's own MUJOCO_GL (e.g. glfw for the viewer, osmesa) wins.
os.environ.setdefault("MUJOCO_GL", "egl")
# OpenMP threads (torch's) that wait sleep instead of spinning: on two cores shared with
# MuJoCo's batch threads and other processes, spinning threads stall the one they wait for
# (PPO updates on 2 threads ran 10x slower than on 1 under load; as fast with this). Read when
# torch loads, so it must be set before; a caller's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# Kernel choices that would make results depend on the CPU model, pinned before numpy and
# torch read them (tandem.numerics; TANDEM_NATIVE_NUMERICS=1 keeps the native ones).
from tandem import numerics  # noqa: E402

numerics.pin()

from tandem.registration import register_envs  # noqa: E402  (after MUJOCO_GL; imports gymnasium only)

register_envs()

__version__ = "0.1.0"
