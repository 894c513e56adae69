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
from tandem.cli_errors import check_arg
from tandem.config import SceneConfig, from_dict
from tandem.envs.box_pose import box_extent_along
from tandem.expert.planner import ExpertConfig
from tandem.scheduler.configuration import SCHEDULER_DEMOS, SchedulerConfig
from tandem.scheduler.modeling import SchedulerModel, decode
from tandem.skills import registry
from tandem.skills.policy import row_by_row
from tandem.task.contracts import Decision, DecisionRequest
from tandem.task.library import check_skill_hashes
from tandem.task.metrics import in_bin, out_of_reach
from tandem.task.observation import obs_layout

BIN_INSET = ExpertConfig.bin_jitter / 2
"""How far in from the outermost place a pad still fits a learned planner sets a box in the
bin, m: the middle of the expert's band (it draws ``y_max - U(0, bin_jitter)``, with the
default ``bin_jitter``, which no shipped library manifest overrides). With the targets at the
band's outer edge, as until session 41, both learned planners solved fewer fresh validation
layouts (``docs/results.md``, *The bin target*)."""


def check_bin_inset(value: float | None) -> None:
    """Refuse a ``--bin-inset`` outside 0 <= m < 0.1 (None: the default, ``BIN_INSET``)."""
    if value is not None:
        check_arg(0 <= value < 0.1, "--bin-inset", value, "0 <= m < 0.1")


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


def check_normalization(mean: np.ndarray, std: np.ndarray, where: str) -> None:
    """Refuse a scheduler's observation normalisation that would poison every input: a
    :class:`CheckpointError` (``where``: the checkpoint) unless the mean is finite and the std
    finite and > 0."""
    if not (np.isfinite(mean).all() and np.isfinite(std).all() and (std > 0).all()):
        raise CheckpointError(f"{where}: normalization.json holds a non-finite mean or a std <= 0")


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
        places: SceneConfig | None = None,
        scene: SceneConfig | None = None,
        bin_inset: float = BIN_INSET,
    ):
        torch.set_num_threads(1)  # one small batch per decision: threads cost more than they give
        self.model = model.eval()
        self.mean = mean.astype(np.float32)
        self.std = std.astype(np.float32)
        self.allowed = allowed
        self.one_at_a_time = one_at_a_time
        self.places = places
        """The scene, when it runs a slot library: push goals decoded as staging slots
        (:func:`slot_goals`) and bin targets as bin sides (:func:`bin_goals`); None: as regressed."""
        self.bin_inset = bin_inset
        """With ``places``: how far in from the outermost place a pad fits the bin targets go, m
        (:func:`bin_goals`)."""
        self.scene = scene if scene is not None else places
        """The scene, when boxes out of reach (:func:`~tandem.task.metrics.out_of_reach`: in the
        bin, off the table) are not offered to the object heads; None: every present box is."""
        self.push_slot: dict[int, np.ndarray] = {}
        """Per env and arm: the slot of the push it started last (-1: none)."""

    @classmethod
    def load(
        cls,
        path: str | Path,
        allowed_skills: list[int] | None = None,
        one_at_a_time: bool = False,
        name: str | None = None,
        places: SceneConfig | None = None,
        library=None,
        scene: SceneConfig | None = None,
        bin_inset: float = BIN_INSET,
    ) -> LearnedScheduler:
        """From a checkpoint of ``tandem train-scheduler``; ``name``: the scheduler it must be
        (ours, sequential, single-arm; None: any); ``places``: the scene, when it runs a slot
        library (goals decoded as places: :func:`slot_goals`, :func:`bin_goals`); ``library``:
        the skill library it will run, refused when its weights are not those the demos were
        made with (:func:`check_skill_weights`); ``scene``: the task's scene, so that no skill is
        started on a box out of reach (in the bin, off the table); ``bin_inset``: see
        :func:`bin_goals`."""
        path = Path(path)
        for file in ("model.safetensors", "normalization.json", "config.json"):
            if not (path / file).is_file():
                raise CheckpointError(f"scheduler checkpoint {str(path)!r} has no {file}")
        where = f"scheduler checkpoint {str(path)!r}"
        cfg_all = checkpoint.read_json_object(path / "config.json", where)
        checkpoint.require_keys(cfg_all, ("model",), "config.json", where)
        norm = checkpoint.read_json_object(path / "normalization.json", where)
        checkpoint.require_keys(norm, ("mean", "std"), "normalization.json", where)
        try:
            cfg = from_dict(SchedulerConfig, cfg_all["model"])
        except (TypeError, ValueError, KeyError) as e:
            raise CheckpointError(f"{where}: config.json's 'model' is not a scheduler config ({e})") from None
        try:
            mean, std = np.asarray(norm["mean"], float), np.asarray(norm["std"], float)
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{where}: normalization.json holds a value that is not a number ({e})") from None
        check_normalization(mean, std, where)
        registry.check_vocabulary(cfg_all.get("skills"), where)
        check_skill_weights(cfg_all, library, where)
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
        return cls(model, mean, std, allowed, one_at_a_time, places, scene, bin_inset)

    def reset(self, env_ids, layouts) -> None:
        for e in env_ids:
            self.push_slot[int(e)] = np.full(2, -1)

    @torch.no_grad()
    def decide(self, req: DecisionRequest) -> Decision:
        x = torch.from_numpy(((req.history - self.mean) / self.std).astype(np.float32))
        tables = row_by_row(self.model.decision_tables, x)  # a decision never depends on its batch
        out = {k: v.numpy().astype(np.float64) for k, v in tables.items()}
        if self.allowed is not None:
            keep = np.zeros(out["skill"].shape[-1], dtype=bool)
            keep[self.allowed] = True
            for k in ("skill", "skill_given"):
                out[k] = np.where(keep, out[k], -1e9)
        # Objects present now: the last frame's "present" flags.
        present = obs_layout().present(req.history[:, -1])
        n_obj = int(present.sum(1).max()) if present.size else 1
        bimanual = registry.bimanual_mask()
        ok = None
        if self.scene is not None:  # no skill on a box in the bin or off the table
            ok = ~out_of_reach(req.obs["box_pos"], req.obs["box_size"], self.scene)
        skill, obj, omega = decode(out, req.free, max(n_obj, 1), bimanual, one_skill=self.one_at_a_time, objects_ok=ok)
        skill = wait_beside_work_on_its_box(skill, obj, req.free, req.running, req.running_obj)
        if self.one_at_a_time:
            skill = wait_beside_a_running_skill(skill, req.free, req.running)
        if self.places is not None:
            held = np.stack([self.push_slot.setdefault(int(e), np.full(2, -1)) for e in req.env_ids])
            held = np.where(~req.free & (req.running == registry.skill_id("push")), held, -1)
            slots = np.asarray(self.places.staging_slots, dtype=np.float64)
            starts = np.where(req.free, skill, registry.wait_id())  # a busy arm starts nothing
            omega, chosen = slot_goals(starts, obj, omega, req.obs["box_pos"], slots, held)
            omega = bin_goals(
                starts,
                obj,
                omega,
                req.obs["box_pos"],
                req.obs["box_size"],
                req.obs["box_yaw"],
                self.places,
                self.bin_inset,
            )
            for j, e in enumerate(req.env_ids):
                started = chosen[j] >= 0
                self.push_slot[int(e)][started] = chosen[j][started]
        return Decision(skill=skill, obj=obj, omega=omega)


def check_skill_weights(config: dict, library, where: str) -> None:
    """Refuse a scheduler whose demos were made with other skill weights than ``library``'s:
    every demo file records each skill's policy sha256 (``tandem gen-demos``), which
    ``train-scheduler`` keeps in its config.json's ``data``. The shipped libraries have the
    same six skills (Table 1's and the slot one), so the vocabulary alone does not tell them apart. Checkpoints trained
    before the hashes were kept have none and are not checked, nor is a library made from
    policies in memory (:func:`~tandem.task.library.check_skill_hashes`)."""
    recorded = [entry.get("skill_checkpoints") for entry in config.get("data", [])]
    check_skill_hashes(recorded, library, where, "was trained on demos made with")


SLOT_GOAL_RADIUS = 0.03
"""A decoded slot goal keeps the regressed offset from the slot's centre up to this, m (the
expert's ``slot_radius``)."""


def slot_goals(
    skill: np.ndarray,
    obj: np.ndarray,
    omega: np.ndarray,
    box_pos: np.ndarray,
    slots: np.ndarray,
    held: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Push and bi_push goals as a discrete slot choice (issue 15, item 6): each regressed goal
    goes to its nearest staging slot (its offset from the centre kept up to
    ``SLOT_GOAL_RADIUS``), and two pushes never share a slot: one already running (``held``,
    [n, 2] slot ids, -1 none) keeps it and a new one takes another; two started together on
    one slot go in x order, the box nearer the bin to the nearer slot (the expert's rule).
    Without it the squared-error head averaged the two goals of a decision that could go
    either way: on 100 validation ``sides`` layouts, 136 of ours' 395 push goals lay 0.1 m or
    more from both slots, and SR was 0.59.

    skill, obj [n, 2]; omega [n, 2, O]; box_pos [n, K, 3] m; slots [S, 2] m in order of x.
    Returns (omega, the slot of each push started [n, 2], -1 for other arms)."""
    omega = omega.copy()
    push, bi_push = registry.skill_id("push"), registry.skill_id("bi_push")
    chosen = np.full(skill.shape, -1)
    for j in range(skill.shape[0]):
        for a in (0, 1):
            if skill[j, a] not in (push, bi_push):
                continue
            d = np.linalg.norm(slots - omega[j, a, :2], axis=1)
            chosen[j, a] = int(np.argmin(d))
            if skill[j, a] == bi_push:
                break  # one goal for both arms
        pushes = [a for a in (0, 1) if skill[j, a] == push]
        if len(pushes) == 2 and chosen[j, 0] == chosen[j, 1]:
            by_x = sorted(pushes, key=lambda a: box_pos[j, obj[j, a], 0])
            chosen[j, by_x[0]], chosen[j, by_x[1]] = 0, len(slots) - 1
        for a in pushes:
            other = held[j, 1 - a]
            if other >= 0 and chosen[j, a] == other:
                chosen[j, a] = len(slots) - 1 if other == 0 else 0
        for a in (0, 1):
            if chosen[j, a] < 0:
                continue
            k = chosen[j, a]
            off = omega[j, a, :2] - slots[k]
            off *= min(1.0, SLOT_GOAL_RADIUS / max(float(np.linalg.norm(off)), 1e-9))
            omega[j, a, :2] = slots[k] + off
        if skill[j, 0] == bi_push:
            omega[j, 1, :2] = omega[j, 0, :2]
            chosen[j, 1] = chosen[j, 0]
    chosen = np.where(skill == push, chosen, -1)
    return omega, chosen


def bin_goals(
    skill: np.ndarray,
    obj: np.ndarray,
    omega: np.ndarray,
    box_pos: np.ndarray,
    box_size: np.ndarray,
    box_yaw: np.ndarray,
    scene: SceneConfig,
    inset: float = BIN_INSET,
) -> np.ndarray:
    """bi_pick_place targets of the two-object task as a discrete bin side: the bin holds two
    boxes side by side along y, so the first goes to the side its regressed y leans to (+y if
    none), the second beside the one already in, each ``inset`` in from the outermost place a
    pad still fits (``SceneConfig.bin_slot_y``; by default ``BIN_INSET``, the middle of the
    expert's targets). The expert draws the first box's side per episode, so the
    squared-error head averaged the two: on 100 validation ``sides`` layouts ours set the first
    box at a median |y| of 0.048 m (the expert's: 0.222) and spent 5.1 s per episode in
    bi_pick_place against the expert's 2.9 s, the second box then not fitting beside it. x, z
    and yaw stay as regressed. box_pos, box_size [n, K, 3], box_yaw [n, K]."""
    omega = omega.copy()
    pick = registry.skill_id("bi_pick_place")
    if box_pos.shape[1] < 2:
        return omega
    inside = in_bin(box_pos, box_size, scene)
    for j in np.flatnonzero(skill[:, 0] == pick):
        k = int(obj[j, 0])
        yaw = np.array([omega[j, 0, 3]])
        y_max = float(scene.bin_slot_y(box_extent_along(box_size[j, k][None], yaw, np.pi / 2)[0]))
        others = [o for o in range(box_pos.shape[1]) if o != k and inside[j, o]]
        side = -np.sign(box_pos[j, others[0], 1]) if others else np.sign(omega[j, 0, 1])
        omega[j, :, 1] = (side or 1.0) * (y_max - inset)
    return omega


def wait_beside_work_on_its_box(
    skill: np.ndarray, obj: np.ndarray, free: np.ndarray, running: np.ndarray, running_obj: np.ndarray
) -> np.ndarray:
    """[n, 2] skills with a free arm's learned skill set to ``wait`` where the other arm runs a
    learned skill on the same box (a scripted one, ``approach``, may stand beside it), as the
    expert gives a box worked on no other step (``running_work``). None of 800 validation
    episodes of ours and the sequential planner had one (session 37); the out-of-reach mask of
    :func:`~tandem.scheduler.modeling.decode` could otherwise move a free arm's choice from a
    box in the bin onto the box the other arm pushes."""
    skill, scripted = skill.copy(), registry.scripted_mask()
    other = running[:, ::-1]  # -1: nothing runs
    other_works = ~free[:, ::-1] & (other >= 0) & ~scripted[np.maximum(other, 0)]
    skill[free & ~scripted[skill] & other_works & (obj == running_obj[:, ::-1])] = registry.wait_id()
    return skill


def wait_beside_a_running_skill(skill: np.ndarray, free: np.ndarray, running: np.ndarray) -> np.ndarray:
    """[n, 2] skills with a free arm set to ``wait`` while the other arm runs a skill (a
    running ``wait`` does not count): the sequential-only planner's other half."""
    skill, wait = skill.copy(), registry.wait_id()
    skill[free & (~free & (running != wait))[:, ::-1]] = wait
    return skill
