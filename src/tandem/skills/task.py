"""One batched task class for every learned skill: a skill is a small spec plugged into it.

A :class:`SkillSpec` says how to sample a start layout and a goal omega, how to read the
state (features), how its action becomes pad pose targets, and how to score a step (reward
terms, success, failure). :class:`SkillTask` runs any spec on a
:class:`~tandem.envs.batched.BimanualEnv` as a :class:`~tandem.envs.vec_task.VecTask`,
including the bookkeeping that every skill shares: episode resets, mirroring for single-arm
skills on the left arm, first-success times and failure flags.

Single-arm specs are written for the right arm (index 1). For the left arm the task samples
the mirror image of the spec's distributions and shows the spec the mirrored state, so one
policy serves both arms.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tandem.config import ConfigError, EnvConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.layout import Layout, half_diagonal
from tandem.sim import constants as C
from tandem.skills.base import mirror_free_joint, mirror_observation
from tandem.skills.neighbour import (
    ABSENT,
    NEIGHBOUR,
    STANDING,
    WAITING,
    NeighbourPlan,
    NeighbourTracker,
    draw_neighbour,
    neighbour_beside,
    set_box_pose,
    yaw_quat,
)
from tandem.skills.start_bank import StartBankError, has_task_keys, load_start_bank
from tandem.util import SKILL_START_STREAM, random_stream

LEFT, RIGHT = 0, 1


@dataclass
class View:
    """What a spec sees: the observation dict (mirrored for a left-arm single skill) and omega."""

    obs: dict[str, np.ndarray]
    omega: np.ndarray
    """[N, omega_dim], in the spec's (right-arm) frame."""
    targets_pos: np.ndarray
    """Current pad targets [N, 2, 3], same frame."""
    targets_yaw: np.ndarray
    """[N, 2]."""


@dataclass
class StepScore:
    terms: dict[str, np.ndarray]
    """Named, scaled reward terms [N] each; the reward is their sum."""
    success: np.ndarray
    """[N] bool: object within tolerance of omega on the dimensions omega sets."""
    dropped: np.ndarray
    """[N] bool: failure: the object fell or was dropped."""
    off_table: np.ndarray
    """[N] bool: failure: the object left the table."""


class SkillSpec(Protocol):
    """A skill. Optional: ``warm_start_targets(view, rng) -> (pos, yaw)`` and ``warm_start_prob``:
    in that share of training episodes the pads' first targets are where the spec says (e.g.
    beside the box), so exploration starts from a useful pose; the arms still move there
    under the policy's control and the episode clock. Optional too: a ``cfg.start_bank`` path
    (see :mod:`tandem.skills.start_bank`), ``start_bank_prob`` and ``goal(rng, box_size) ->
    omega``: that share of training episodes starts from a recorded state, with a goal drawn
    for its box. A spec whose ``cfg.neighbour.enabled`` (:mod:`tandem.skills.neighbour`) runs
    in a two-box scene and samples with ``sample_with_neighbour(rng) -> (layout, omega,
    plan)`` instead of ``sample``."""

    name: str
    bimanual: bool
    omega_dim: int
    omega_kinds: tuple[str, ...]
    """What each omega entry is, [omega_dim]: ``"x"``, ``"y"``, ``"z"`` (m) or ``"yaw"`` (rad);
    a one-arm skill's left-arm omega is its mirror image (y and yaw negated, :func:`mirror_omega`)."""
    action_dim: int
    timeout_s: float

    def sample(self, rng: np.random.Generator) -> tuple[Layout, np.ndarray]:
        """A start layout and omega [omega_dim] for the right arm (or both arms)."""

    def features(self, view: View) -> np.ndarray:
        """Policy input [N, obs_dim] float32."""

    def targets(self, view: View, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pad targets [N, 2, 3] and yaws [N, 2] from actions [N, action_dim] in [-1, 1].

        For a single-arm spec only the right arm's entries are used.
        """

    def score(self, view: View, power: np.ndarray) -> StepScore:
        """Reward terms and outcome of the step that led to ``view``; power [N] in W."""


OMEGA_KINDS = ("x", "y", "z", "yaw")
"""The accepted ``SkillSpec.omega_kinds`` entries."""


def check_omega_kinds(spec: SkillSpec) -> None:
    """Refuse a spec whose ``omega_kinds`` is missing, of another length than its omega, or
    names an unknown kind: its left-arm omegas would not be mirrored right."""
    kinds = getattr(spec, "omega_kinds", None)
    if kinds is None or len(kinds) != spec.omega_dim or not set(kinds) <= set(OMEGA_KINDS):
        raise ConfigError(
            f"skill spec {type(spec).__name__}: omega_kinds = {kinds!r} is invalid: accepted a tuple of "
            f"{spec.omega_dim} (its omega_dim) of {OMEGA_KINDS}"
        )


def mirror_omega(spec: SkillSpec, omega: np.ndarray) -> np.ndarray:
    """Reflect omega about y = 0: (x, y) -> (x, -y); a yaw -> -yaw."""
    out = omega.copy()
    for i, kind in enumerate(spec.omega_kinds):
        if kind in ("y", "yaw"):
            out[..., i] = -out[..., i]
    return out


def mirror_targets(pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pad targets [N, 2, 3] and yaws [N, 2] of the mirror scene: arms swap, y and yaw flip."""
    return pos[:, ::-1] * np.array([1.0, -1.0, 1.0]), -yaw[:, ::-1]


def mirror_rows(rows: dict[str, np.ndarray], spec: SkillSpec) -> dict[str, np.ndarray]:
    """Start-bank rows (:mod:`tandem.skills.start_bank`) of the mirror-image scene: the arms
    swap (joints times ``MIRROR_SIGNS``), the boxes' states, the pad targets and the goal flip
    as :func:`mirror_observation`, :func:`mirror_targets` and :func:`mirror_omega` flip them. A
    left-arm start of a one-arm skill so becomes the right-arm start it is trained as."""
    signs = np.asarray(C.MIRROR_SIGNS)
    out = dict(rows)
    for key in ("arm_qpos", "arm_qvel"):
        out[key] = (rows[key].reshape(-1, 2, 7)[:, ::-1] * signs).reshape(-1, 14)
    for prefix in ("box_", "other_"):
        if prefix + "qpos" in rows:
            out[prefix + "qpos"], out[prefix + "qvel"] = mirror_free_joint(rows[prefix + "qpos"], rows[prefix + "qvel"])
    out["target_pos"], out["target_yaw"] = mirror_targets(rows["target_pos"], rows["target_yaw"])
    if "omega" in rows:
        out["omega"] = mirror_omega(spec, rows["omega"])
    return out


def make_view(
    spec: SkillSpec, obs: dict, omega: np.ndarray, targets_pos: np.ndarray, targets_yaw: np.ndarray, mirrored: bool
) -> View:
    """What ``spec`` sees of a state: mirrored (arms swapped, y flipped) for a left-arm skill."""
    if mirrored:
        obs = mirror_observation(obs)
        omega = mirror_omega(spec, omega)
        targets_pos, targets_yaw = mirror_targets(targets_pos, targets_yaw)
    return View(obs=obs, omega=omega, targets_pos=targets_pos.copy(), targets_yaw=targets_yaw.copy())


def check_bank_goals(bank: dict[str, np.ndarray], spec: SkillSpec, path: str) -> None:
    """Refuse a bank whose episodes would have no goal: a skill without a goal of its own to
    draw (``spec.goal``) needs the recorded ones, of its omega's size."""
    if has_task_keys(bank):
        if bank["omega"].shape[1] != spec.omega_dim:
            raise StartBankError(
                f"start bank {path!r} records goals of size {bank['omega'].shape[1]}, "
                f"skill {spec.name!r} takes {spec.omega_dim}"
            )
    elif not hasattr(spec, "goal"):
        raise StartBankError(
            f"start bank {path!r} records no goals, and skill {spec.name!r} draws none for a recorded start: "
            f"collect it again (`tandem collect-starts --skill {spec.name}` records them)"
        )


class SkillTask:
    """A :class:`~tandem.envs.vec_task.VecTask` running ``spec`` on N simulations.

    extras per step (arrays [N]): ``success`` (this step), ``ever_succeeded`` and
    ``first_success_step`` (this episode, -1 if none), ``dropped``, ``off_table``,
    ``physics_error``, every reward term, and ``final_obs`` [N, obs_dim]; with a neighbour,
    also the ``neighbour_*`` keys of :mod:`tandem.skills.neighbour` (``self.neighbour`` is its
    :class:`~tandem.skills.neighbour.NeighbourTracker`, None without one).

    ``warm_starts``: whether the spec's warm starts (``warm_start_targets``, in a
    ``warm_start_prob`` share of episodes) apply. They are a training device: ``tandem
    eval-skill`` turns them off, so every evaluated episode starts from the spec's start
    distribution with the pads at rest, as the executor starts a skill in the task.
    """

    def __init__(
        self,
        spec: SkillSpec,
        num_envs: int,
        env_cfg: EnvConfig,
        seed: int = 0,
        arm: int = RIGHT,
        warm_starts: bool = True,
    ):
        if arm not in (LEFT, RIGHT):
            raise ValueError(f"arm must be 0 (left) or 1 (right), got {arm!r}")
        check_omega_kinds(spec)
        self.spec = spec
        self.arm = arm
        self.warm_starts = warm_starts
        self.mirrored = (not spec.bimanual) and arm == LEFT
        cfg = dataclasses.replace(env_cfg, num_envs=num_envs, episode_seconds=spec.timeout_s)
        nb_cfg = getattr(getattr(spec, "cfg", None), "neighbour", None)
        self.neighbour = None
        if nb_cfg is not None and nb_cfg.enabled:
            # The skill's object is box 0, its neighbour box 1.
            cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, n_boxes=2))
            self.neighbour = NeighbourTracker(nb_cfg, num_envs, 1.0 / cfg.policy_hz)
        self.env = BimanualEnv(cfg, seed=seed)
        self.num_envs = num_envs
        self.action_dim = spec.action_dim
        self.max_episode_steps = cfg.max_episode_steps
        self.omega = np.zeros((num_envs, spec.omega_dim))
        self.ever_succeeded = np.zeros(num_envs, dtype=bool)
        self.first_success_step = np.full(num_envs, -1)
        self.from_bank = np.zeros(num_envs, dtype=bool)
        """Per env: whether its episode started from ``start_bank``."""
        path = getattr(getattr(spec, "cfg", None), "start_bank", "")
        self.start_bank = load_start_bank(path, spec.name) if path else None
        if self.start_bank is not None:
            check_bank_goals(self.start_bank, spec, path)
        self._seed_rngs(seed)
        self._sample(np.arange(num_envs))
        self.obs_dim = self.spec.features(self.view()).shape[1]

    def _seed_rngs(self, seed: int) -> None:
        self._rngs = [random_stream(seed, SKILL_START_STREAM, i) for i in range(self.num_envs)]

    def _sample(self, ids: np.ndarray) -> None:
        layouts, plans = [], {}
        for i in ids:
            if self.neighbour is None:
                lay, omega = self.spec.sample(self._rngs[i])
            else:
                lay, omega, plans[i] = self.spec.sample_with_neighbour(self._rngs[i])
            if self.mirrored:
                lay.pos[:, 1] *= -1
                lay.yaw *= -1
                omega = mirror_omega(self.spec, omega)
                if i in plans:
                    plans[i] = plans[i].mirrored()
            layouts.append(lay)
            self.omega[i] = omega
        self.env.reset(ids, layouts)
        warm = getattr(self.spec, "warm_start_targets", None) if self.warm_starts else None
        if warm is not None and not self.mirrored:
            view = make_view(
                self.spec,
                _rows(self.env.observe(), ids),
                self.omega[ids],
                self.env.target_pos[ids],
                self.env.target_yaw[ids],
                False,
            )
            pick = np.array([self._rngs[i].random() for i in ids]) < self.spec.warm_start_prob
            if pick.any():
                pos, yaw = warm(view, self._rngs[ids[0]])  # drawn from the task's seed
                self.env.set_targets(pos[pick], yaw[pick], ids[pick])
        bank = self.start_bank
        self.from_bank[ids] = False
        if bank is not None and (not self.mirrored or has_task_keys(bank)):
            # Episodes from recorded task states: where the skills before left arms and box.
            use = ids[np.array([self._rngs[i].random() for i in ids]) < self.spec.start_bank_prob]
            if use.size:
                rows = np.array([self._rngs[i].integers(len(bank["box_mass"])) for i in use])
                state = {k: v[rows] for k, v in bank.items()}
                if self.mirrored:  # a one-arm bank is in the right arm's frame
                    state = mirror_rows(state, self.spec)
                self.env.restore(use, state)
                self.from_bank[use] = True
                if has_task_keys(bank):
                    # A one-arm skill's bank: the goal the expert gave, the other box as it stood.
                    self.omega[use] = state["omega"]
                    if self.neighbour is not None:
                        plans.update(self._recorded_neighbours(use, state["other_present"] > 0))
                else:
                    # The goal fits the box as the policy sees it: sides along the wrapped yaw.
                    sizes = self.env.observe()["box_size"][use, 0]
                    for i, size in zip(use, sizes, strict=True):
                        self.omega[i] = self.spec.goal(self._rngs[i], size)
                    if self.neighbour is not None:
                        plans.update(self._place_neighbours(use))
        if self.neighbour is not None:
            self.neighbour.begin(self.env, ids, [plans[i] for i in ids])
        self.ever_succeeded[ids] = False
        self.first_success_step[ids] = -1

    def _place_neighbours(self, ids: np.ndarray) -> dict:
        """Beside recorded starts (restored with a stray box 1): the neighbour in the slot
        farthest from the object, or parked; returns their plans by env id."""
        obs, plans = self.env.observe(), {}
        scene = self.spec.cfg.env.scene
        for i in ids:
            xy, radius = obs["box_pos"][i, 0, :2], float(half_diagonal(obs["box_size"][i, 0]))
            size = self.env.layouts[i].size[NEIGHBOUR]
            nb = neighbour_beside(self._rngs[i], scene, self.neighbour.cfg, xy, radius, size)
            plans[i] = self._put_neighbour(i, nb)
        return plans

    def _put_neighbour(self, i: int, nb) -> NeighbourPlan:
        """Move env ``i``'s box 1 to the drawn neighbour ``nb`` (layout too); returns its plan."""
        set_box_pose(self.env, np.array([i]), NEIGHBOUR, nb.pos[None], yaw_quat(np.array([nb.yaw])))
        self.env.layouts[i].pos[NEIGHBOUR], self.env.layouts[i].yaw[NEIGHBOUR] = nb.pos, nb.yaw
        return nb.plan

    def _recorded_neighbours(self, ids: np.ndarray, present: np.ndarray) -> dict:
        """Beside starts restored with their other box (``present`` [n]): a neighbour standing
        where it was recorded (standing at a staging slot, else waiting), or, where none was
        on the table, parked; returns their plans by env id."""
        obs, plans = self.env.observe(), {}
        scene = self.spec.cfg.env.scene
        slots = np.asarray(scene.staging_slots)
        for i, here in zip(ids, present, strict=True):
            if here:
                xy = obs["box_pos"][i, NEIGHBOUR, :2].copy()
                at_slot = np.linalg.norm(slots - xy, axis=1).min() <= self.neighbour.cfg.start_radius
                plans[i] = NeighbourPlan(STANDING if at_slot else WAITING, xy)
                continue
            xy, radius = obs["box_pos"][i, 0, :2], float(half_diagonal(obs["box_size"][i, 0]))
            size = self.env.layouts[i].size[NEIGHBOUR]
            nb = draw_neighbour(self._rngs[i], scene, self.neighbour.cfg, ABSENT, [], (xy, radius), size=size)
            plans[i] = self._put_neighbour(i, nb)
        return plans

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.env.seed(seed)
            self._seed_rngs(seed)
        self._sample(np.arange(self.num_envs))
        return self.spec.features(self.view())

    def view(self, world: dict | None = None) -> View:
        """The state as the spec sees it (mirrored for a left-arm single skill), from the world
        observation ``world`` (default: observed now)."""
        world = self.env.observe() if world is None else world
        return make_view(self.spec, world, self.omega, self.env.target_pos, self.env.target_yaw, self.mirrored)

    def step(self, actions: np.ndarray):
        act = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.action_dim), -1, 1)
        before = self.env.observe()
        pos, yaw = self.spec.targets(self.view(before), act)
        if not self.spec.bimanual:
            # The idle arm waits: its targets stay where they are.
            if self.mirrored:
                pos, yaw = mirror_targets(pos, yaw)
            idle = 1 - self.arm
            pos[:, idle] = self.env.target_pos[:, idle]
            yaw[:, idle] = self.env.target_yaw[:, idle]
            nb = self.neighbour
            if nb is not None and nb.cfg.escort:
                nb.escort(before, pos, idle)
        self.env.set_targets(pos, yaw)
        if self.neighbour is not None:
            self.neighbour.drive(self.env)
        power, physics_error = self.env.step()
        arm_power = power.sum(1) if self.spec.bimanual else power[:, self.arm]
        world = self.env.observe()
        view = make_view(self.spec, world, self.omega, self.env.target_pos, self.env.target_yaw, self.mirrored)
        score = self.spec.score(view, arm_power)
        success = score.success & ~physics_error
        first = success & ~self.ever_succeeded
        nb_extras = {}
        if self.neighbour is not None:
            nb_terms, nb_extras = self.neighbour.after_step(world, physics_error, ~self.ever_succeeded)
            score.terms.update(nb_terms)
        reward = sum(score.terms.values())
        self.first_success_step[first] = self.env.step_count[first]
        self.ever_succeeded |= success
        terminated = (score.dropped | score.off_table) & ~physics_error
        truncated = (self.env.step_count >= self.max_episode_steps) | physics_error
        feats = self.spec.features(view)
        extras = {
            "final_obs": feats.copy(),
            "physics_error": physics_error,
            "success": success,
            "ever_succeeded": self.ever_succeeded.copy(),
            "first_success_step": self.first_success_step.copy(),
            "dropped": score.dropped & ~physics_error,
            "off_table": score.off_table & ~physics_error,
            **score.terms,
            **nb_extras,
        }
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            self._sample(done)
            feats[done] = self.spec.features(self.view())[done]
        reward = np.where(physics_error, 0.0, reward)
        return feats, reward.astype(np.float32), terminated, truncated, extras

    def close(self) -> None:
        pass


def _rows(obs: dict, ids: np.ndarray) -> dict:
    return {k: v[ids] for k, v in obs.items()}


def off_table_mask(box_pos: np.ndarray, table_x: tuple[float, float], half_width: float) -> np.ndarray:
    """[N] bool: box centres [N, 3] below the table top or beyond its edges."""
    return (
        (box_pos[:, 2] < 0.02)
        | (box_pos[:, 0] < table_x[0])
        | (box_pos[:, 0] > table_x[1])
        | (np.abs(box_pos[:, 1]) > half_width)
    )


TILT_LIMIT = 0.35
"""A box rolled or pitched beyond this (rad) was knocked onto an edge: a skill that did it
failed (``dropped``), and the expert leaves such a box alone (no skill was trained for it)."""


def is_tilted(box_quat: np.ndarray) -> np.ndarray:
    """[...] bool: box orientations [..., 4] (w, x, y, z) rolled or pitched beyond ``TILT_LIMIT``
    (read as the largest of |x|, |y|, which is sin(angle / 2) for a tilt about one axis)."""
    return np.abs(box_quat[..., 1:3]).max(-1) > np.sin(TILT_LIMIT / 2)
