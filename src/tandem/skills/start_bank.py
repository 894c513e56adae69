"""Start-state banks, the file format: task states recorded where a skill begins, to train it from them.

A skill trained only from its own start distribution meets other states in the task: the
arms in the postures earlier skills left, pads still pressing, the box nudged or tipped by
them. ``tandem collect-starts`` (:mod:`tandem.expert.starts`) runs the expert through the
executor with the shipped skills and, each time the expert starts the chosen skill, records
the arms, the target box and the pad targets (:meth:`~tandem.envs.batched.BimanualEnv.snapshot`).
A skill config's ``start_bank`` names such a file; that share of training episodes starts
from one of its states (:class:`~tandem.skills.task.SkillTask`).

The file is an ``.npz`` of plain arrays (loaded with ``allow_pickle=False``) with the keys of
``BANK_KEYS`` and a ``meta`` JSON string (command, commit, skill checkpoints, counts). A bank
of a one-arm skill also holds ``TASK_KEYS``: the goal the expert gave (``omega``) and the
other box of the scene (``other_*``; ``other_present`` 0 where there was none on the table).
Its states are in the frame the skill is trained in, the right arm's: a start on the left arm
is recorded mirrored (:func:`tandem.skills.task.mirror_rows`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

BANK_KEYS = (
    "arm_qpos",
    "arm_qvel",
    "box_qpos",
    "box_qvel",
    "box_size",
    "box_mass",
    "box_friction",
    "target_pos",
    "target_yaw",
)
_SHAPES = {
    "arm_qpos": (14,),
    "arm_qvel": (14,),
    "box_qpos": (7,),
    "box_qvel": (6,),
    "box_size": (3,),
    "box_mass": (),
    "box_friction": (),
    "target_pos": (2, 3),
    "target_yaw": (2,),
}


TASK_KEYS = ("omega", "other_qpos", "other_qvel", "other_size", "other_mass", "other_friction", "other_present")
"""Optional keys, all or none: the recorded goal and the other box (module docstring)."""
_TASK_SHAPES = {
    "other_qpos": (7,),
    "other_qvel": (6,),
    "other_size": (3,),
    "other_mass": (),
    "other_friction": (),
    "other_present": (),
}


class StartBankError(ValueError):
    """A start-state bank file that is missing, corrupt or of the wrong shape."""


def load_start_bank(path: str | Path, skill: str | None = None) -> dict[str, np.ndarray]:
    """Read and check a bank; refuse a missing, corrupt or malformed one by name, and one whose
    ``meta`` says it was recorded for another skill than ``skill`` (if given)."""
    path = Path(path)
    if not path.is_file():
        raise StartBankError(f"start bank {str(path)!r} does not exist (make it with `tandem collect-starts`)")
    try:
        with np.load(path, allow_pickle=False) as f:
            recorded = json.loads(str(f["meta"])).get("skill") if "meta" in f.files else None
            if skill is not None and recorded is not None and recorded != skill:
                raise StartBankError(
                    f"start bank {str(path)!r} holds {recorded} starts, not {skill} ones: record them with "
                    f"`tandem collect-starts --skill {skill}`"
                )
            bank = {k: np.asarray(f[k], dtype=np.float64) for k in BANK_KEYS}
            held = [k for k in TASK_KEYS if k in f.files]
            if held and len(held) != len(TASK_KEYS):
                missing = [k for k in TASK_KEYS if k not in held]
                raise StartBankError(f"start bank {str(path)!r} holds {held} but not {missing}: accepted all or none")
            bank.update({k: np.asarray(f[k], dtype=np.float64) for k in held})
    except (OSError, ValueError, KeyError) as e:
        if isinstance(e, StartBankError):
            raise
        if "allow_pickle" in str(e):  # numpy's hint to load it unsafely: never taken here
            e = "it holds pickled objects, not plain arrays"
        raise StartBankError(f"start bank {str(path)!r} is corrupt or incomplete: {e}") from None
    n = len(bank["box_mass"])
    if n == 0:
        raise StartBankError(f"start bank {str(path)!r} holds no states")
    shapes = dict(_SHAPES)
    if "omega" in bank:
        if bank["omega"].ndim != 2:
            raise StartBankError(f"start bank {str(path)!r}: omega has shape {bank['omega'].shape}, expected (n, O)")
        shapes.update(_TASK_SHAPES, omega=bank["omega"].shape[1:])
    for k, shape in shapes.items():
        if bank[k].shape != (n, *shape):
            raise StartBankError(f"start bank {str(path)!r}: {k} has shape {bank[k].shape}, expected {(n, *shape)}")
        if not np.isfinite(bank[k]).all():
            raise StartBankError(f"start bank {str(path)!r}: {k} holds non-finite values")
    return bank


def has_task_keys(bank: dict[str, np.ndarray]) -> bool:
    """Whether the bank records the goals and the other box (``TASK_KEYS``)."""
    return "omega" in bank
