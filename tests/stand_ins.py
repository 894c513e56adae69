"""Stand-ins shared by the tests: policies that act without checkpoints."""

import numpy as np

from tandem.skills import registry
from tandem.task.library import SkillLibrary


class ZeroPolicy:
    """A skill policy that always outputs zero actions (pads hold their targets)."""

    def __init__(self, dim: int):
        self.dim = dim

    def act(self, feats: np.ndarray) -> np.ndarray:
        return np.zeros((feats.shape[0], self.dim))


def zero_library() -> SkillLibrary:
    """Every learned skill with a zero policy of its action size (4 one-arm, 6 bimanual)."""
    return SkillLibrary.with_policies(
        {name: ZeroPolicy(6 if registry.entry(name).bimanual else 4) for name in registry.learned()}
    )
