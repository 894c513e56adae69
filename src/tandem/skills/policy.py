"""Load a trained skill for use: safetensors weights + JSON normalisation, never a pickle.

A skill checkpoint directory holds ``policy.safetensors`` (the SB3 actor's tensors, with the
header of :mod:`tandem.checkpoint`: kind, name, sizes, config and normalisation hashes),
``obs_norm.json`` (observation mean, variance, clip, epsilon) and ``config.json`` (the
resolved training config, naming the skill). :class:`SkillPolicy` rebuilds the actor
(tanh MLP, then the action head) and returns deterministic actions in [-1, 1]. The RL
baselines' checkpoints have the same files (``config.json`` names the baseline).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import torch

from tandem import checkpoint, numerics
from tandem.checkpoint import CheckpointError, Header

__all__ = ["CheckpointError", "SkillPolicy", "actor_tensors", "row_by_row", "skill_header", "stamp_folder"]


def row_by_row(fn, x: torch.Tensor):
    """``fn`` of each row of ``x`` alone (a batch of one), concatenated (a dict of tensors:
    key by key).

    What a row gets then depends on that row only. A batched matmul's kernel, and with it the
    last bits of every row, changes with the batch's size; contact physics grows those bits
    into a different episode. An evaluation runs its layouts in chunks of ``--num-envs`` and
    asks for the actions and decisions of whichever envs need them at that step, so batched
    inference would tie its results to ``--num-envs``. A skill's MLP costs about 7 times the
    batched call this way (2.9 against 0.4 ms per 100 rows here); an evaluation takes about
    12 % longer (ours, 100 two-object episodes: 11.75 against 10.53 s).

    oneDNN is off meanwhile where MKL is pinned (:func:`tandem.numerics.no_onednn`): a row's own
    small batches (the scheduler's heads for each left-arm choice) would otherwise run oneDNN's
    kernels, which pick their instruction set by the CPU."""
    with numerics.no_onednn():
        if x.shape[0] <= 1:
            return fn(x)
        outs = [fn(x[i : i + 1]) for i in range(x.shape[0])]
    if isinstance(outs[0], dict):
        return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}
    return torch.cat(outs)


def actor_tensors(
    tensors: dict[str, torch.Tensor], where: str
) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], tuple[torch.Tensor, torch.Tensor]]:
    """The SB3 actor's hidden layers [(W [out, in], b [out]), ...] and action head (W, b)."""
    idx = sorted({int(m.group(1)) for k in tensors if (m := re.match(r"mlp_extractor\.policy_net\.(\d+)\.weight", k))})
    try:
        layers = [
            (tensors[f"mlp_extractor.policy_net.{i}.weight"], tensors[f"mlp_extractor.policy_net.{i}.bias"])
            for i in idx
        ]
        head = (tensors["action_net.weight"], tensors["action_net.bias"])
    except KeyError as e:
        raise CheckpointError(f"{where}: missing tensor {e}") from None
    return layers, head


def skill_header(cfg: dict, norm: dict, tensors: dict[str, torch.Tensor], where: str = "checkpoint") -> Header:
    """The header a skill or baseline actor has: name from ``cfg`` (its config.json; a
    ``baseline`` key makes it a baseline), sizes from the actor's tensors."""
    kind = "baseline" if "baseline" in cfg else "skill"
    name = cfg.get(kind)
    if not isinstance(name, str):
        raise CheckpointError(f"{where}: config.json names no skill or baseline (a 'skill' or 'baseline' key)")
    layers, head = actor_tensors(tensors, where)
    return Header(
        kind=kind,
        name=name,
        obs_dim=int((layers[0][0] if layers else head[0]).shape[1]),
        action_dim=int(head[0].shape[0]),
        config_hash=checkpoint.config_hash(cfg),
        norm_hash=checkpoint.json_hash(norm),
    )


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{str(path)!r} does not exist") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{str(path)!r} is not valid JSON ({e})") from None


def stamp_folder(path: str | Path) -> bool:
    """Write the header into a skill or baseline checkpoint from its own ``config.json`` and
    ``obs_norm.json`` (for files written before headers); same tensors. Returns whether the
    file changed; a file whose header disagrees with its folder is refused, not re-stamped."""
    path = Path(path)
    weights = path / "policy.safetensors"
    cfg, norm = _read_json(path / "config.json"), _read_json(path / "obs_norm.json")
    tensors, _ = checkpoint.read(weights)
    return checkpoint.stamp(weights, skill_header(cfg, norm, tensors, str(path)))


class SkillPolicy:
    """A deterministic skill policy: observations [N, obs_dim] -> actions [N, action_dim]."""

    def __init__(
        self,
        layers: list[tuple[torch.Tensor, torch.Tensor]],
        head: tuple[torch.Tensor, torch.Tensor],
        mean: np.ndarray,
        var: np.ndarray,
        clip: float,
        eps: float,
        skill: str,
    ):
        self.layers = layers
        self.head = head
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(var + eps).astype(np.float32)
        self.clip = float(clip)
        self.skill = skill
        self.obs_dim = int(mean.shape[0])
        self.action_dim = int(head[0].shape[0])

    @classmethod
    def load(
        cls,
        path: str | Path,
        skill: str | None = None,
        obs_dim: int | None = None,
        action_dim: int | None = None,
    ) -> SkillPolicy:
        """Load from a checkpoint directory; refuse a corrupt one or one for another skill/shape."""
        path = Path(path)
        files = {n: path / n for n in ("policy.safetensors", "obs_norm.json", "config.json")}
        for name, f in files.items():
            if not f.is_file():
                raise CheckpointError(f"skill checkpoint {str(path)!r} has no {name}")
        where = f"skill checkpoint {str(path)!r}"
        cfg = checkpoint.read_json_object(files["config.json"], where)
        norm = checkpoint.read_json_object(files["obs_norm.json"], where)
        checkpoint.require_keys(norm, ("mean", "var", "clip_obs", "epsilon"), "obs_norm.json", where)
        try:
            mean, var = np.asarray(norm["mean"], float), np.asarray(norm["var"], float)
            clip, eps = float(norm["clip_obs"]), float(norm["epsilon"])
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{where}: obs_norm.json holds a value that is not a number ({e})") from None
        finite = np.isfinite(mean).all() and np.isfinite(var).all() and np.isfinite([clip, eps]).all()
        if not (finite and (var >= 0).all()):
            raise CheckpointError(f"{where}: obs_norm.json holds a non-finite value or a negative variance")
        tensors, found_header = checkpoint.read(files["policy.safetensors"])
        found = cfg.get("skill")
        if skill is not None and found != skill:
            raise CheckpointError(f"checkpoint {str(path)!r} is for skill {found!r}, not {skill!r}")
        expected = skill_header(cfg, norm, tensors, where)
        checkpoint.check(files["policy.safetensors"], found_header, expected)
        layers, head = actor_tensors(tensors, where)
        first_in = layers[0][0].shape[1] if layers else head[0].shape[1]
        if first_in != mean.shape[0]:
            raise CheckpointError(
                f"skill checkpoint {str(path)!r}: network input {first_in} != normalisation size {mean.shape[0]}"
            )
        if obs_dim is not None and first_in != obs_dim:
            raise CheckpointError(
                f"checkpoint {str(path)!r} expects observations of size {first_in}, the skill gives {obs_dim}"
            )
        if action_dim is not None and head[0].shape[0] != action_dim:
            raise CheckpointError(
                f"checkpoint {str(path)!r} outputs {head[0].shape[0]} actions, the skill takes {action_dim}"
            )
        return cls(layers, head, mean, var, clip, eps, str(found))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (the Gaussian's mean, clipped to [-1, 1]) for [N, obs_dim]."""
        return np.clip(self.outputs(obs), -1.0, 1.0)

    @torch.no_grad()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """The actor's raw outputs [N, out] for [N, obs_dim] (for a MultiDiscrete policy: the
        concatenated logits), each row computed alone (:func:`row_by_row`)."""
        x = np.clip((np.asarray(obs, np.float32) - self.mean) / self.std, -self.clip, self.clip)
        return row_by_row(self._forward, torch.from_numpy(x)).numpy()

    def _forward(self, h: torch.Tensor) -> torch.Tensor:
        for w, b in self.layers:
            h = torch.tanh(torch.nn.functional.linear(h, w, b))
        return torch.nn.functional.linear(h, *self.head)
