"""``tandem eval-skill``: success rate, time to success and failure breakdown of a skill.

With a neighbour (``--neighbour True``, or a checkpoint trained with one) the JSON also holds
``neighbour``: per mode (absent, standing, moving, waiting) the episodes and their success rate, and
for the episodes with a neighbour the share in which it was displaced (moved more than
``neighbour.displaced`` = 2 cm from where it came to rest) during the episode and up to the
first success (what the executor sees: it ends a skill there); ``neighbour_displaced_share``
repeats the former at the top level. For a bimanual skill ``neighbour.by_start_slot`` splits
them by the staging slot the object started in (0 the near one; "off": at none, ``off_slot``).
The start distribution is the one the checkpoint was trained on (its config.json's neighbour
section, written out as ``neighbour_config``). With ``--start-bank`` a share of the episodes
starts from recorded task states instead, and ``by_start`` splits the figures between those
("bank") and the rest ("own").
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from tqdm import tqdm

from tandem.cli_errors import check_arg
from tandem.config import ConfigError, atomic_write_text, from_dict, to_dict
from tandem.skills import registry
from tandem.skills.neighbour import MODES, NeighbourConfig, neighbour_variant, trained_with_neighbour
from tandem.skills.policy import SkillPolicy
from tandem.skills.task import LEFT, RIGHT


@dataclass
class EvalSkillArgs:
    """Evaluate a trained skill on fresh goals from its documented distribution.

    Every episode starts from the skill's start distribution with the pads at rest: the
    training warm starts are off (``SkillTask(warm_starts=False)``), as in the task."""

    name: Annotated[str, tyro.conf.Positional]
    """Skill name (see tandem.skills.registry)."""
    checkpoint: str | None = None
    """Checkpoint directory (default checkpoints/skills/<name>)."""
    episodes: int = 500
    seed: int = 1000
    """Evaluation seed; training uses small seeds, so the default draws fresh goals."""
    num_envs: int = 100
    arm: str = "both"
    """For single-arm skills: left, right, or both (half the episodes each)."""
    video: str | None = None
    """Write an MP4 of the first episodes of env 0 here."""
    json: str | None = None
    """Write the metrics here."""
    neighbour: bool | None = None
    """Evaluate on the skill's neighbour variant (True) or the one-box task (False); default:
    as the checkpoint was trained (its config.json)."""
    start_bank: str | None = None
    """Start this share of the episodes (--start-bank-prob) from a bank of recorded task
    states (``tandem collect-starts``; use one recorded with another --seed than the training
    bank, for fresh starts); only for skills with a start_bank setting."""
    start_bank_prob: float | None = None
    """With --start-bank: the share of episodes that start from it (default 0.5)."""
    far_slot: float | None = None
    """Neighbour variant, bimanual skills: evaluate with this share of starts at the far
    staging slot instead of the trained one (a part of the start distribution, e.g. 1.0)."""
    standing: float | None = None
    """Neighbour variant: this share of episodes with the neighbour standing in another slot
    instead of the trained one."""
    waiting: float | None = None
    """Neighbour variant: this share with the neighbour waiting in a one-arm region instead of
    the trained one (the episodes left over have no neighbour)."""
    side_targets: float | None = None
    """bi_pick_place: this share of targets at a side of the bin (``BiPickPlaceConfig``)
    instead of the one the checkpoint was trained with (its config.json; 0 before the setting)."""

    def __post_init__(self) -> None:
        check_arg(self.name in registry.names(), "SKILL", self.name, ", ".join(registry.names()))
        check_arg(self.arm in ("left", "right", "both"), "--arm", self.arm, "left, right, both")
        if self.arm != "both":
            bimanual = registry.entry(self.name).bimanual
            check_arg(not bimanual, "--arm", self.arm, f"both ({self.name} is bimanual: it runs on both arms)")
        for flag, v in (("--episodes", self.episodes), ("--num-envs", self.num_envs)):
            check_arg(v >= 1, flag, v, ">= 1")
        if self.start_bank is not None:
            takes = f"with --start-bank, a skill that takes one: {', '.join(registry.banked())}"
            check_arg(self.name in registry.banked(), "SKILL", self.name, takes)
        if self.start_bank_prob is not None:
            check_arg(self.start_bank is not None, "--start-bank-prob", self.start_bank_prob, "only with --start-bank")
            check_arg(0.0 < self.start_bank_prob <= 1.0, "--start-bank-prob", self.start_bank_prob, "in (0, 1]")
        for flag, v in self.overrides().items():
            check_arg(0.0 <= v <= 1.0, "--" + flag.replace("_", "-"), v, "a share in [0, 1]")
        if self.side_targets is not None:
            check_arg(self.name == "bi_pick_place", "--side-targets", self.side_targets, "only for bi_pick_place")

    def overrides(self) -> dict[str, float]:
        """The start-distribution shares set on the command line (flag name: value)."""
        names = ("far_slot", "standing", "waiting", "side_targets")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


def evaluate_skill(args: EvalSkillArgs, progress: bool = True) -> dict:
    """Success rate, time to success and (with a neighbour) the displaced share of a skill
    checkpoint on ``args.episodes`` fresh goals of its own start distribution."""
    ckpt = Path(args.checkpoint or f"checkpoints/skills/{args.name}")
    cfg, neighbour = eval_config(args, ckpt)
    bimanual = registry.spec_class(args.name).bimanual
    arms = [RIGHT] if bimanual or args.arm == "right" else [LEFT] if args.arm == "left" else [LEFT, RIGHT]
    per_arm = [args.episodes // len(arms) + (1 if i < args.episodes % len(arms) else 0) for i in range(len(arms))]
    records: list[dict] = []
    policy = None
    frames: list[np.ndarray] = []
    for arm, n_eps in zip(arms, per_arm, strict=True):
        if n_eps == 0:  # --episodes 1 with both arms: the left arm's alone
            continue
        n_env = min(args.num_envs, n_eps)
        task = registry.make_task(args.name, cfg, seed=args.seed + 97 * arm, arm=arm, num_envs=n_env, warm_starts=False)
        if policy is None:
            policy = SkillPolicy.load(ckpt, skill=args.name, obs_dim=task.obs_dim, action_dim=task.action_dim)
        renderer = None
        if args.video and not frames:
            from tandem.sim.render import SimRenderer

            renderer = SimRenderer(task.env.backend, 0)
        obs = task.reset(seed=args.seed + 97 * arm)
        slots = np.asarray(cfg.env.scene.staging_slots)
        start_radius = cfg.neighbour.start_radius
        start_slot = _start_slots(task, slots, start_radius) if neighbour and bimanual else None
        from_bank = task.from_bank.copy()
        # Each env contributes a fixed quota of episodes, so slow and fast envs weigh alike.
        quota = np.full(n_env, n_eps // n_env) + (np.arange(n_env) < n_eps % n_env)
        count = np.zeros(n_env, dtype=np.int64)
        done_eps = 0
        bar = tqdm(
            total=n_eps,
            desc=f"eval {args.name} ({'left' if arm == LEFT else 'right'})",
            unit="ep",
            disable=not progress,
        )
        while done_eps < n_eps:
            obs, _, term, trunc, ex = task.step(policy.act(obs))
            if renderer is not None and len(frames) < 3 * task.max_episode_steps:
                frames.append(renderer.frame())
            for i in np.flatnonzero(term | trunc):
                if count[i] >= quota[i]:
                    continue
                ok = bool(ex["ever_succeeded"][i])
                rec = {
                    "arm": "left" if arm == LEFT else "right",
                    "success": ok,
                    "time_to_success_s": ex["first_success_step"][i] / task.env.cfg.policy_hz if ok else None,
                    "failure": failure_label(ok, ex["physics_error"][i], ex["off_table"][i], ex["dropped"][i]),
                    "physics_error": bool(ex["physics_error"][i]),
                }
                if "neighbour_mode" in ex:
                    rec["neighbour"] = MODES[int(ex["neighbour_mode"][i])]
                    rec["neighbour_displaced"] = bool(ex["neighbour_displaced"][i])
                    rec["neighbour_displaced_until_success"] = bool(ex["neighbour_displaced_until_success"][i])
                    if start_slot is not None:
                        rec["start_slot"] = int(start_slot[i])
                if args.start_bank is not None:
                    rec["from_bank"] = bool(from_bank[i])
                records.append(rec)
                count[i] += 1
                done_eps += 1
                bar.update(1)
            if start_slot is not None and (term | trunc).any():  # the envs that began new episodes
                start_slot = np.where(term | trunc, _start_slots(task, slots, start_radius), start_slot)
            from_bank = np.where(term | trunc, task.from_bank, from_bank)
        bar.close()
        if renderer is not None:
            renderer.close()
    result = summarise(args.name, records)
    result.update(
        {
            "seed": args.seed,
            "checkpoint": str(ckpt),
            "deterministic": True,
            "neighbour_variant": neighbour,
            "warm_starts": False,
            "start_bank": args.start_bank,
            "start_bank_prob": cfg.start_bank_prob if args.start_bank else None,
            "overrides": args.overrides(),
        }
    )
    if hasattr(cfg, "side_targets"):  # bi_pick_place: the share of its targets at a side of the bin
        result["side_targets"] = cfg.side_targets
    if neighbour:
        result["neighbour_config"] = to_dict(cfg.neighbour)
    if args.video and frames:
        from tandem.sim.render import write_video

        write_video(args.video, frames, fps=cfg.env.policy_hz)
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return result


def eval_config(args: EvalSkillArgs, ckpt: Path):
    """(skill config, neighbour variant?) that ``eval-skill`` evaluates checkpoint ``ckpt``
    on: the start distribution it was trained on (its neighbour section, bi_pick_place's
    ``side_targets``), with the command line's start bank and overrides applied."""
    neighbour = trained_with_neighbour(ckpt) if args.neighbour is None else args.neighbour
    cfg = registry.default_config(args.name)
    cfg = trained_neighbour(neighbour_variant(cfg, args.name), ckpt) if neighbour else cfg
    if args.start_bank is not None:
        share = 0.5 if args.start_bank_prob is None else args.start_bank_prob
        cfg = dataclasses.replace(cfg, start_bank=args.start_bank, start_bank_prob=share)
    shares = {k: v for k, v in args.overrides().items() if k != "side_targets"}
    if shares:
        flags = "/".join("--" + k.replace("_", "-") for k in shares)
        if not neighbour:
            raise ConfigError(
                f"{flags}: the checkpoint {str(ckpt)!r} is evaluated on the one-box task: accepted on the "
                "neighbour variant only (a checkpoint trained with --neighbour, or --neighbour)"
            )
        if "far_slot" in shares and not registry.spec_class(args.name).bimanual:
            raise ConfigError(f"--far-slot: skill {args.name!r} is not bimanual (its object starts in no slot)")
        cfg = dataclasses.replace(cfg, neighbour=dataclasses.replace(cfg.neighbour, **shares))
    side = trained_side_targets(ckpt) if args.side_targets is None else args.side_targets
    if side:
        cfg = dataclasses.replace(cfg, side_targets=side)
    return cfg, neighbour


def trained_neighbour(cfg, ckpt: Path):
    """``cfg`` with the neighbour section the checkpoint was trained with (its config.json), so
    that it is evaluated on the start distribution it learned (e.g. ``far_slot``); penalty
    scales do not change the metrics. A checkpoint without one keeps ``cfg``'s."""
    try:
        section = json.loads((ckpt / "config.json").read_text())["skill_config"]["neighbour"]
    except (OSError, ValueError, KeyError, TypeError):
        return cfg  # the policy loader names what is wrong with the checkpoint
    return dataclasses.replace(cfg, neighbour=from_dict(NeighbourConfig, {**section, "enabled": True}))


def trained_side_targets(ckpt: Path) -> float:
    """bi_pick_place's ``side_targets`` the checkpoint was trained with (its config.json; 0
    for other skills and for checkpoints from before the setting). A value that is no share
    in [0, 1] is refused, naming the file."""
    try:
        value = json.loads((ckpt / "config.json").read_text())["skill_config"].get("side_targets", 0.0)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return 0.0  # the policy loader names what is wrong with the checkpoint
    ok = isinstance(value, int | float) and not isinstance(value, bool) and 0.0 <= value <= 1.0
    if not ok:
        raise ConfigError(
            f"{str(ckpt / 'config.json')!r}: skill_config.side_targets = {value!r} is invalid: "
            "accepted a share in [0, 1]"
        )
    return float(value)


OFF_SLOT = -1
"""``start_slot`` of an object that started at no slot (``NeighbourConfig.off_slot``)."""


def _start_slots(task, slots: np.ndarray, radius: float) -> np.ndarray:
    """The staging slot [N] nearest each env's object now (a bimanual skill starts in one), or
    ``OFF_SLOT`` where it is farther than ``radius`` (m) from every slot."""
    xy = task.env.observe()["box_pos"][:, 0, :2]
    d = np.linalg.norm(xy[:, None] - slots[None], axis=-1)
    return np.where(d.min(1) <= radius + 1e-6, d.argmin(1), OFF_SLOT)


def failure_label(ok: bool, physics_error: bool, off_table: bool, dropped: bool) -> str | None:
    """How an episode failed: None if it succeeded (an episode runs on after its first success,
    where a skill run in the task would have ended; a box dropped or a fault after it does not
    make it a failure), else the first of physics_error, off_table, dropped, timeout. Until
    session 39 a success that later dropped its box was also counted as a failure: the failure
    counts of a few shipped ``eval.json`` files exceed their failed episodes by 1-2
    (``docs/results_log.md``, *Skill evaluations: failure counts*)."""
    if ok:
        return None
    if physics_error:
        return "physics_error"
    if off_table:
        return "off_table"
    return "dropped" if dropped else "timeout"


def summarise(name: str, records: list[dict]) -> dict:
    """Success rate, mean time to success, failure counts of the failed episodes (they sum to
    the episodes that did not succeed) and physics faults in any episode (records written
    before the field have none)."""
    n = len(records)
    succ = [r for r in records if r["success"]]
    times = [r["time_to_success_s"] for r in succ]
    failures = {
        k: sum(r["failure"] == k for r in records) for k in ("timeout", "dropped", "off_table", "physics_error")
    }
    by_arm = {}
    for arm in sorted({r["arm"] for r in records}):
        rs = [r for r in records if r["arm"] == arm]
        by_arm[arm] = sum(r["success"] for r in rs) / len(rs)
    out = {
        "skill": name,
        "episodes": n,
        "success_rate": len(succ) / n if n else 0.0,
        "mean_time_to_success_s": float(np.mean(times)) if times else None,
        "failures": failures,
        "physics_errors": sum(bool(r.get("physics_error")) for r in records),
        "success_rate_by_arm": by_arm,
    }
    if any("neighbour" in r for r in records):
        out["neighbour"] = summarise_neighbour(records)
        out["neighbour_displaced_share"] = out["neighbour"]["displaced_share"]
    if any("from_bank" in r for r in records):  # --start-bank: the bank's starts and the skill's own
        out["by_start"] = {}
        for key, flag in (("bank", True), ("own", False)):
            rs = [r for r in records if r["from_bank"] == flag]
            part = {"episodes": len(rs), "success_rate": sum(r["success"] for r in rs) / len(rs) if rs else None}
            if any("neighbour" in r for r in rs):
                part["neighbour"] = summarise_neighbour(rs)
            out["by_start"][key] = part
    return out


def summarise_neighbour(records: list[dict]) -> dict:
    """Per neighbour mode: episodes and success rate; over episodes with a neighbour: the
    share in which it was displaced (during the episode, and up to the first success)."""

    def share(rs: list[dict], key: str) -> float | None:
        return sum(r[key] for r in rs) / len(rs) if rs else None

    with_one = [r for r in records if r["neighbour"] != "absent"]
    by_mode = {}
    for mode in MODES:
        rs = [r for r in records if r["neighbour"] == mode]
        by_mode[mode] = {"episodes": len(rs), "success_rate": share(rs, "success")}
        if mode != "absent":
            by_mode[mode]["displaced_share"] = share(rs, "neighbour_displaced")
    out = {
        "episodes_with_neighbour": len(with_one),
        "displaced_share": share(with_one, "neighbour_displaced"),
        "displaced_share_until_success": share(with_one, "neighbour_displaced_until_success"),
        "by_mode": by_mode,
    }
    if any("start_slot" in r for r in records):  # bimanual skills: where the object started
        out["by_start_slot"] = {
            ("off" if k == OFF_SLOT else str(k)): {
                "episodes": sum(r["start_slot"] == k for r in records),
                "episodes_with_neighbour": len(rs),
                "displaced_share": share(rs, "neighbour_displaced"),
                "displaced_share_until_success": share(rs, "neighbour_displaced_until_success"),
            }
            for k in sorted({r["start_slot"] for r in records})
            for rs in [[r for r in with_one if r["start_slot"] == k]]
        }
    return out
