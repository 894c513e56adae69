"""The scripted ``wait`` skill (not learned): an arm returns to its rest pose and holds it.

It occupies one arm, takes no omega, never fails, and ends when the executor says so (or at
its time limit). The rest pose is where the arm's pad starts an episode; every learned skill
was trained from there, so a wait also readies the arm for its next skill.
"""

from __future__ import annotations

TIMEOUT_S = 0.5
"""A wait re-plans after this long unless the other arm's skill ends first, s."""
