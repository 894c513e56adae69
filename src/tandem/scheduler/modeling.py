"""The Transformer planner & scheduler and its loss.

Input: a window of task observations [B, W, D] (normalised). A linear embedding and learned
positional embeddings feed a Transformer encoder; the last position's output feeds three
heads per arm: skill logits [B, 2, S], target-object logits [B, 2, K], and omega for every
skill [B, 2, S, OMEGA_DIM] (the label skill's entry is trained; decoding reads the chosen
skill's). Loss (the paper's, plus the object term):

    L = sum_arms [ CE(skill) + lambda_omega * MSE(omega | skill, used dims) + lambda_object * CE(object) ]

averaged over the arms that were free to choose (a busy arm's label is not a decision).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tandem.scheduler.configuration import SchedulerConfig
from tandem.task.library import OMEGA_DIM, OMEGA_USED, SKILLS
from tandem.task.observation import MAX_OBJECTS

N_SKILLS = len(SKILLS)
OMEGA_MASK = torch.tensor([[1.0 if d < OMEGA_USED[s] else 0.0 for d in range(OMEGA_DIM)] for s in SKILLS])
"""[S, OMEGA_DIM]: which omega dimensions each skill uses."""
NEEDS_OBJECT = torch.tensor([s != "wait" for s in SKILLS])


class SchedulerModel(nn.Module):
    def __init__(self, cfg: SchedulerConfig, obs_dim: int):
        super().__init__()
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.embed = nn.Linear(obs_dim, cfg.d_model)
        self.pos = nn.Parameter(torch.zeros(cfg.window, cfg.d_model))
        layer = nn.TransformerEncoderLayer(
            cfg.d_model, cfg.n_heads, cfg.d_ff, cfg.dropout, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.d_model)
        self.skill_head = nn.Linear(cfg.d_model, 2 * N_SKILLS)
        self.object_head = nn.Linear(cfg.d_model, 2 * MAX_OBJECTS)
        self.omega_head = nn.Linear(cfg.d_model, 2 * N_SKILLS * OMEGA_DIM)
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """history [B, W, D] (normalised) -> skill [B, 2, S], object [B, 2, K], omega [B, 2, S, O]."""
        b = history.shape[0]
        h = self.embed(history) + self.pos[-history.shape[1] :]
        h = self.norm(self.encoder(h)[:, -1])
        return {
            "skill": self.skill_head(h).view(b, 2, N_SKILLS),
            "object": self.object_head(h).view(b, 2, MAX_OBJECTS),
            "omega": self.omega_head(h).view(b, 2, N_SKILLS, OMEGA_DIM),
        }


def bc_loss(
    cfg: SchedulerConfig,
    out: dict,
    skill: torch.Tensor,
    obj: torch.Tensor,
    omega: torch.Tensor,
    free: torch.Tensor,
    n_objects: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The behaviour-cloning loss on a batch.

    Labels: skill / obj [B, 2] long, omega [B, 2, O], free [B, 2] bool (which arms chose), and
    n_objects [B] long (object logits past it are masked; one object needs no object choice).
    """
    w = free.float()
    denom = w.sum().clamp(min=1.0)
    ce_skill = nn.functional.cross_entropy(out["skill"].reshape(-1, N_SKILLS), skill.reshape(-1), reduction="none")
    pred = torch.gather(out["omega"], 2, skill[..., None, None].expand(-1, -1, 1, OMEGA_DIM))[:, :, 0]
    mask = OMEGA_MASK.to(pred.device)[skill]
    mse = (((pred - omega) ** 2) * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
    k = torch.arange(MAX_OBJECTS, device=skill.device)
    logits = out["object"].masked_fill((k[None, None] >= n_objects[:, None, None]), -1e9)
    ce_obj = nn.functional.cross_entropy(logits.reshape(-1, MAX_OBJECTS), obj.reshape(-1), reduction="none")
    needs = NEEDS_OBJECT.to(skill.device)[skill] & (n_objects[:, None] > 1)
    ce_obj = ce_obj.view_as(w) * needs.float()
    l_skill = (ce_skill.view_as(w) * w).sum() / denom
    l_omega = (mse * w).sum() / denom
    l_obj = (ce_obj * w).sum() / denom
    loss = l_skill + cfg.lambda_omega * l_omega + cfg.lambda_object * l_obj
    terms = {"loss": loss, "ce_skill": l_skill, "mse_omega": l_omega, "ce_object": l_obj}
    return loss, {k: float(v.detach()) for k, v in terms.items()}


def decode(out: dict[str, np.ndarray], free: np.ndarray, n_objects: int, bimanual: np.ndarray):
    """Consistent choices from the heads (numpy, [n, ...]): skills [n, 2], objects [n, 2], omega [n, 2, O].

    A bimanual skill is chosen only for both arms together, on one object, when both are free:
    the best joint bimanual option (sum of both arms' log-probabilities) is compared with the
    best pair of single-arm choices. A lone free arm picks among single-arm skills only.
    """
    logp = log_softmax(out["skill"])  # [n, 2, S]
    obj_lp = log_softmax(out["object"][..., :n_objects])  # [n, 2, K]
    n = logp.shape[0]
    single = np.where(bimanual[None, None], -np.inf, logp)
    skill = single.argmax(-1)
    pair_score = np.take_along_axis(single, skill[..., None], -1)[..., 0].sum(-1)
    bi_scores = np.where(bimanual[None], logp.sum(1), -np.inf)  # [n, S]
    best_bi = bi_scores.argmax(-1)
    take_bi = free.all(1) & (bi_scores.max(-1) > pair_score)
    skill[take_bi] = best_bi[take_bi, None]
    obj = obj_lp.argmax(-1)
    joint_obj = obj_lp.sum(1).argmax(-1)
    obj[take_bi] = joint_obj[take_bi, None]
    omega = np.take_along_axis(out["omega"], skill[..., None, None], 2)[:, :, 0]
    # Both arms of a bimanual skill act on one omega: their mean.
    omega[take_bi] = omega[take_bi].mean(1, keepdims=True)
    assert skill.shape == (n, 2)
    return skill, obj, omega


def log_softmax(x: np.ndarray) -> np.ndarray:
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))
