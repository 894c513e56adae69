"""The trained scheduler as an executor :class:`~tandem.task.contracts.Scheduler`.

Its checkpoint (``model.safetensors``, ``normalization.json``, ``config.json``) carries the
header of :mod:`tandem.checkpoint` (:func:`scheduler_header`); loading refuses weights whose
header does not match the folder or the scheduler asked for.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from tandem import checkpoint
from tandem.checkpoint import CheckpointError, Header
from tandem.config import from_dict
from tandem.scheduler.configuration import SCHEDULER_DEMOS, SchedulerConfig
from tandem.scheduler.modeling import SchedulerModel, decode
from tandem.skills import registry
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.observation import obs_layout


def scheduler_name(cfg: dict) -> str:
    """A scheduler's name from its config.json: the method whose demos' expert mode
    (``SCHEDULER_DEMOS``) all its training files share; otherwise ``mixed:<modes>``."""
    modes = sorted({d.get("mode") for d in cfg.get("data", [])} - {None})
    names = [m for m, mode in SCHEDULER_DEMOS.items() if modes == [mode]]
    return names[0] if names else "mixed:" + ",".join(modes)


def scheduler_header(cfg: dict, norm: dict, tensors: dict[str, torch.Tensor], where: str = "checkpoint") -> Header:
    """The header of a scheduler checkpoint. obs_dim: features per frame (the embedding's
    input); action_dim: one arm's head outputs, skill logits S + object logits K + omega
    S x OMEGA_DIM (32 for 6 skills, 2 objects and 4 omega dimensions)."""
    try:
        obs_dim = int(tensors["embed.weight"].shape[1])
        action_dim = sum(int(tensors[f"{h}_head.weight"].shape[0]) // 2 for h in ("skill", "object", "omega"))
    except KeyError as e:
        raise CheckpointError(f"{where}: missing tensor {e}") from None
    return Header(
        kind="scheduler",
        name=scheduler_name(cfg),
        obs_dim=obs_dim,
        action_dim=action_dim,
        config_hash=checkpoint.config_hash(cfg),
        norm_hash=checkpoint.json_hash(norm),
    )


def stamp_folder(path: str | Path) -> bool:
    """Write the header into a scheduler checkpoint from its own ``config.json`` and
    ``normalization.json`` (for files written before headers); same tensors. Returns whether
    the file changed; a file whose header disagrees with its folder is refused."""
    path = Path(path)
    try:
        cfg = json.loads((path / "config.json").read_text())
        norm = json.loads((path / "normalization.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"scheduler checkpoint {str(path)!r}: unreadable config or normalisation ({e})") from None
    tensors, _ = checkpoint.read(path / "model.safetensors")
    return checkpoint.stamp(path / "model.safetensors", scheduler_header(cfg, norm, tensors, str(path)))


class LearnedScheduler:
    """Batched decisions from a trained checkpoint; bimanual choices are always consistent.

    ``allowed``: the skill ids it may choose (the single-arm ablation: wait, push, rotate).
    ``one_at_a_time``: the sequential-only planner of the paper, which "can only select one
    skill at each decision step, thus enforcing sequential, non-parallel execution": a free
    arm waits while the other runs a skill, and a decision for two free arms is the likeliest
    pair with at most one skill in it (``decode(one_skill=True)``). A model trained on sequential demos alone still
    chose a second skill beside a running one now and then (1.6 % of episode time).
    """

    def __init__(
        self,
        model: SchedulerModel,
        mean: np.ndarray,
        std: np.ndarray,
        allowed: np.ndarray | None = None,
        one_at_a_time: bool = False,
    ):
        torch.set_num_threads(1)  # one small batch per decision: threads cost more than they give
        self.model = model.eval()
        self.mean = mean.astype(np.float32)
        self.std = std.astype(np.float32)
        self.allowed = allowed
        self.one_at_a_time = one_at_a_time

    @classmethod
    def load(
        cls,
        path: str | Path,
        allowed_skills: list[int] | None = None,
        one_at_a_time: bool = False,
        name: str | None = None,
    ) -> LearnedScheduler:
        """From a checkpoint of ``tandem train-scheduler``; ``name``: the scheduler it must be
        (ours, sequential, single-arm; None: any)."""
        path = Path(path)
        for file in ("model.safetensors", "normalization.json", "config.json"):
            if not (path / file).is_file():
                raise CheckpointError(f"scheduler checkpoint {str(path)!r} has no {file}")
        where = f"scheduler checkpoint {str(path)!r}"
        try:
            cfg_all = json.loads((path / "config.json").read_text())
            cfg = from_dict(SchedulerConfig, cfg_all["model"])
            norm = json.loads((path / "normalization.json").read_text())
            mean, std = np.asarray(norm["mean"], float), np.asarray(norm["std"], float)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{where}: unreadable config ({e})") from None
        found = scheduler_name(cfg_all)
        if name is not None and found != name:
            raise CheckpointError(f"{where} is for scheduler {found!r} (from its config.json), not {name!r}")
        state, header = checkpoint.read(path / "model.safetensors")
        expected = scheduler_header(cfg_all, norm, state, where)
        checkpoint.check(path / "model.safetensors", header, expected)
        model = SchedulerModel(cfg, int(mean.shape[0]))
        try:
            model.load_state_dict(state)
        except RuntimeError as e:
            raise CheckpointError(f"{where}: weights do not load ({e})") from None
        allowed = None if allowed_skills is None else np.asarray(allowed_skills)
        return cls(model, mean, std, allowed, one_at_a_time)

    def reset(self, env_ids, layouts) -> None:
        pass

    @torch.no_grad()
    def decide(self, req: DecisionRequest) -> Decision:
        x = torch.from_numpy(((req.history - self.mean) / self.std).astype(np.float32))
        out = {k: v.numpy().astype(np.float64) for k, v in self.model.decision_tables(x).items()}
        if self.allowed is not None:
            keep = np.zeros(out["skill"].shape[-1], dtype=bool)
            keep[self.allowed] = True
            for k in ("skill", "skill_given"):
                out[k] = np.where(keep, out[k], -1e9)
        # Objects present now: the last frame's "present" flags.
        present = obs_layout().present(req.history[:, -1])
        n_obj = int(present.sum(1).max()) if present.size else 1
        bimanual = registry.bimanual_mask()
        skill, obj, omega = decode(out, req.free, max(n_obj, 1), bimanual, one_skill=self.one_at_a_time)
        if self.one_at_a_time:
            skill = wait_beside_a_running_skill(skill, req.free, req.running)
        return Decision(skill=skill, obj=obj, omega=omega)


def wait_beside_a_running_skill(skill: np.ndarray, free: np.ndarray, running: np.ndarray) -> np.ndarray:
    """[n, 2] skills with a free arm set to ``wait`` while the other arm runs a skill (a
    running ``wait`` does not count): the sequential-only planner's other half."""
    skill, wait = skill.copy(), registry.wait_id()
    skill[free & (~free & (running != wait))[:, ::-1]] = wait
    return skill
