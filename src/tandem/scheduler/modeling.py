"""The Transformer planner & scheduler and its loss.

Input: a window of task observations [B, W, D] (normalised). A linear embedding and learned
positional embeddings feed a Transformer encoder; the last position's output feeds three
heads per arm: skill logits [B, 2, S], target-object logits [B, 2, K], and omega for every
skill [B, 2, S, O] (the label skill's entry is trained; decoding reads the chosen
skill's).

The right arm's heads are conditioned on the left arm's choice (``condition_arms``): they
read the encoding plus an MLP of it and the left arm's skill (one-hot; an extra token when
the left arm is busy and chooses nothing), so the two arms' skills are
p(left) p(right | left) rather than two independent marginals. The expert's schedules are
multimodal: with a box in each one-arm region, either arm may push first while the other
waits. Each arm's marginal is then near half push, half wait, and two independent argmaxes
pushed both boxes at once into the one shared region, which the expert never does: 23 of 300
two-object evaluation episodes, 2 of them successful (independent heads; Table 1 run at ``7911f8b``).
Training feeds the left arm's label (teacher forcing); decoding scores every left choice.

Loss (the paper's, plus the object term):

    L = sum_arms [ CE(skill) + lambda_omega * MSE(omega | skill, used dims) + lambda_object * CE(object) ]

averaged over the arms that were free to choose (a busy arm's label is not a decision).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tandem.config import MAX_BOXES
from tandem.scheduler.configuration import SchedulerConfig
from tandem.skills import registry


def omega_mask() -> torch.Tensor:
    """[S, O] float: which omega dimensions each skill uses (the skill registry's)."""
    return torch.as_tensor(registry.omega_used_mask(), dtype=torch.float32)


def needs_object() -> torch.Tensor:
    """[S] bool: the skill acts on an object (every skill but ``wait``)."""
    return torch.tensor([s != registry.WAIT for s in registry.skills()])


def not_chosen() -> int:
    """The left-arm token the right arm's heads see when the left arm is busy (makes no choice):
    one past the last skill id."""
    return registry.count()


class SchedulerModel(nn.Module):
    def __init__(self, cfg: SchedulerConfig, obs_dim: int):
        super().__init__()
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.n_skills = registry.count()
        self.max_objects = MAX_BOXES
        self.omega_dim = registry.omega_dim()
        s_n, k_n, o_n = self.n_skills, self.max_objects, self.omega_dim
        self.embed = nn.Linear(obs_dim, cfg.d_model)
        self.pos = nn.Parameter(torch.zeros(cfg.window, cfg.d_model))
        layer = nn.TransformerEncoderLayer(
            cfg.d_model, cfg.n_heads, cfg.d_ff, cfg.dropout, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.d_model)
        self.skill_head = nn.Linear(cfg.d_model, 2 * s_n)
        self.object_head = nn.Linear(cfg.d_model, 2 * k_n)
        self.omega_head = nn.Linear(cfg.d_model, 2 * s_n * o_n)
        if cfg.condition_arms:
            self.arm_cond = nn.Sequential(
                nn.Linear(cfg.d_model + s_n + 1, cfg.d_ff), nn.GELU(), nn.Linear(cfg.d_ff, cfg.d_model)
            )
        nn.init.normal_(self.pos, std=0.02)

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        """history [B, W, D] (normalised) -> the last position's encoding [B, d_model]."""
        h = self.embed(history) + self.pos[-history.shape[1] :]
        return self.norm(self.encoder(h)[:, -1])

    def arm_heads(self, h: torch.Tensor, arm: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One arm's skill [B, S], object [B, K] and omega [B, S, O] from an encoding [B, d_model]."""
        b = h.shape[0]
        return (
            self.skill_head(h).view(b, 2, self.n_skills)[:, arm],
            self.object_head(h).view(b, 2, self.max_objects)[:, arm],
            self.omega_head(h).view(b, 2, self.n_skills, self.omega_dim)[:, arm],
        )

    def right_encoding(self, h: torch.Tensor, left_skill: torch.Tensor) -> torch.Tensor:
        """The right arm's input given the left arm's skill [B] (``n_skills``: busy, no choice)."""
        if not self.cfg.condition_arms:
            return h
        onehot = nn.functional.one_hot(left_skill, self.n_skills + 1).to(h.dtype)
        return h + self.arm_cond(torch.cat([h, onehot], -1))

    def forward(self, history: torch.Tensor, left_skill: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """history [B, W, D] (normalised), the left arm's skill [B] (its label in training;
        ``None``: not chosen) -> skill [B, 2, S], object [B, 2, K], omega [B, 2, S, O]."""
        h = self.encode(history)
        if left_skill is None:
            left_skill = torch.full((h.shape[0],), self.n_skills, dtype=torch.long, device=h.device)
        return self.forward_from(h, left_skill)

    def forward_from(self, h: torch.Tensor, left_skill: torch.Tensor) -> dict[str, torch.Tensor]:
        """:meth:`forward` from an encoding [B, d_model]."""
        left = self.arm_heads(h, 0)
        right = self.arm_heads(self.right_encoding(h, left_skill), 1)
        return {k: torch.stack([a, b], 1) for k, a, b in zip(("skill", "object", "omega"), left, right, strict=True)}

    def decision_tables(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """What decoding needs: both arms' heads ("skill" [B, 2, S] etc.; the right arm's given
        no left choice) and the right arm's heads given each left choice c in 0..S, S = not
        chosen ("skill_given" [B, S + 1, S], "object_given" [B, S + 1, K], "omega_given"
        [B, S + 1, S, O]), all S + 1 in one pass."""
        h = self.encode(history)
        b, c = h.shape[0], self.n_skills + 1
        tokens = torch.arange(c, device=h.device).repeat(b)
        given = self.arm_heads(self.right_encoding(h.repeat_interleave(c, 0), tokens), 1)
        given = [g.view(b, c, *g.shape[1:]) for g in given]
        left = self.arm_heads(h, 0)
        out = {}
        for k, lt, g in zip(("skill", "object", "omega"), left, given, strict=True):
            out[k] = torch.stack([lt, g[:, self.n_skills]], 1)
            out[f"{k}_given"] = g
        return out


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
    s_n, k_n, o_n = out["skill"].shape[-1], out["object"].shape[-1], out["omega"].shape[-1]
    ce_skill = nn.functional.cross_entropy(out["skill"].reshape(-1, s_n), skill.reshape(-1), reduction="none")
    pred = torch.gather(out["omega"], 2, skill[..., None, None].expand(-1, -1, 1, o_n))[:, :, 0]
    mask = omega_mask().to(pred.device)[skill]
    mse = (((pred - omega) ** 2) * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
    k = torch.arange(k_n, device=skill.device)
    logits = out["object"].masked_fill((k[None, None] >= n_objects[:, None, None]), -1e9)
    ce_obj = nn.functional.cross_entropy(logits.reshape(-1, k_n), obj.reshape(-1), reduction="none")
    needs = needs_object().to(skill.device)[skill] & (n_objects[:, None] > 1)
    ce_obj = ce_obj.view_as(w) * needs.float()
    l_skill = (ce_skill.view_as(w) * w).sum() / denom
    l_omega = (mse * w).sum() / denom
    l_obj = (ce_obj * w).sum() / denom
    loss = l_skill + cfg.lambda_omega * l_omega + cfg.lambda_object * l_obj
    terms = {"loss": loss, "ce_skill": l_skill, "mse_omega": l_omega, "ce_object": l_obj}
    return loss, {k: float(v.detach()) for k, v in terms.items()}


def decode(
    out: dict[str, np.ndarray],
    free: np.ndarray,
    n_objects: int,
    bimanual: np.ndarray,
    one_skill: bool = False,
    objects_ok: np.ndarray | None = None,
):
    """Consistent choices from the heads (numpy, [n, ...]): skills [n, 2], objects [n, 2], omega [n, 2, O].

    ``out`` holds the heads of both arms ("skill" [n, 2, S], "object" [n, 2, K], "omega"
    [n, 2, S, O]) and, from a model whose right arm is conditioned on the left arm's choice
    (:meth:`SchedulerModel.decision_tables`), the right arm's heads given each left choice
    ("skill_given" [n, S + 1, S], ...; the last row: the left arm chooses nothing). Without
    them the arms are independent. Every left choice is scored with the right arm's best
    answer to it, log p(left) + log p(right | left), and the best pair is taken:

    - a bimanual skill only on both arms together, on one object, when both are free (both
      arms' log-probabilities of it; the object: the best joint one);
    - otherwise single-arm skills; a lone free arm picks among single-arm skills only;
    - ``one_skill`` (the sequential-only planner): at most one skill per decision, so after a
      left one-arm skill the right arm's answer is ``wait``;
    - ``objects_ok`` [n, >= n_objects] bool: the objects a skill may be started on (None: all);
      each arm's object is the likeliest of those, and where there is none both arms wait.
    """
    n, s_n = out["skill"].shape[0], out["skill"].shape[-1]
    wait = registry.wait_id()
    if "skill_given" in out:
        given = {k: out[f"{k}_given"] for k in ("skill", "object", "omega")}
    else:  # independent arms: the right arm's heads, whatever the left arm chose
        given = {k: np.repeat(out[k][:, 1:2], s_n + 1, 1) for k in ("skill", "object", "omega")}
    lp_left = log_softmax(out["skill"][:, 0])  # [n, S]
    lp_right = log_softmax(given["skill"])  # [n, S + 1, S]
    single_right = np.where(bimanual[None, None], -np.inf, lp_right)
    best_right = single_right.argmax(-1)  # [n, S + 1]: the right arm's best single-arm answer
    best_right_lp = np.take_along_axis(single_right, best_right[..., None], -1)[..., 0]
    rows = np.arange(n)
    # Score of each left choice c (S + 1 of them, the last "no choice") with the right arm's answer.
    score = np.full((n, s_n + 1), -np.inf)
    right_of = np.full((n, s_n + 1), -1)
    lf, rf = free[:, 0], free[:, 1]
    for c in range(s_n):
        if bimanual[c]:
            ok = lf & rf
            score[ok, c] = lp_left[ok, c] + lp_right[ok, c, c]
            right_of[:, c] = c
        elif one_skill and c != wait:
            score[lf, c] = lp_left[lf, c] + np.where(rf[lf], lp_right[lf, c, wait], 0.0)
            right_of[:, c] = wait
        else:
            score[lf, c] = lp_left[lf, c] + np.where(rf[lf], best_right_lp[lf, c], 0.0)
            right_of[:, c] = best_right[:, c]
    score[~lf, s_n] = 0.0  # a busy left arm: the right arm answers "no choice"
    right_of[:, s_n] = best_right[:, s_n]
    c = score.argmax(-1)
    # A busy arm's entry is not read by the executor (skill 0 for a busy left arm).
    skill = np.stack([np.where(c < s_n, c, 0), right_of[rows, c]], -1)
    # Objects and omega: the left arm's heads, and the right arm's given the left arm's choice.
    obj_left = log_softmax(out["object"][:, 0, :n_objects])
    obj_right = log_softmax(given["object"][rows, c, :n_objects])
    if objects_ok is not None:
        ok = np.asarray(objects_ok, dtype=bool)[:, :n_objects]
        obj_left, obj_right = np.where(ok, obj_left, -np.inf), np.where(ok, obj_right, -np.inf)
    obj = np.stack([obj_left.argmax(-1), obj_right.argmax(-1)], -1)
    take_bi = bimanual[skill[:, 0]] & (c < s_n) & lf & rf
    obj[take_bi] = (obj_left + obj_right).argmax(-1)[take_bi, None]
    omega = np.stack([out["omega"][rows, 0, skill[:, 0]], given["omega"][rows, c, skill[:, 1]]], 1)
    # Both arms of a bimanual skill act on one omega: their mean.
    omega[take_bi] = omega[take_bi].mean(1, keepdims=True)
    if objects_ok is not None:
        skill[~ok.any(1)] = wait
    assert skill.shape == (n, 2)
    return skill, obj, omega


def log_softmax(x: np.ndarray) -> np.ndarray:
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))
