"""The asynchronous bimanual executor that runs every hierarchical method.

At each decision point it asks a :class:`Scheduler` for each free arm's next (skill, object,
omega), runs the chosen skills' policies batched across environments, and calls the
scheduler again when any arm's skill ends. Single-arm skills on the two arms run in parallel
and end independently; a bimanual skill occupies both arms; an arm may ``wait``.

Rules for invalid choices (never a crash):

1. Only free arms take new choices; entries for a busy arm are ignored.
2. A bimanual skill starts only when both arms are free and both chose it on the same object;
   otherwise each arm that chose a bimanual skill waits instead.
3. A skill on an object that is already in the bin (``metrics.in_bin``: inside and set down,
   held or not), or on an object id that does not exist, or an unknown skill id, becomes
   ``wait``.
4. ``wait`` brings the arm's pad back to its rest pose above the table (where every skill
   was trained to start; from low down it first rises and backs out sideways, clear of the
   box it worked on) and holds it there, for ``WAIT_S`` or until the other arm's skill
   ends, whichever is first, and then asks again.
5. ``approach`` brings the arm's pad to its pre-grasp pose beside the chosen object (beside
   where the other arm pushes it, while it does) and holds it (:mod:`tandem.skills.approach`,
   which gives its ending rules).

A skill ends on success (its own criterion, on the dimensions omega sets), on its timeout, or
on failure (object dropped or off the table); the outcome is recorded in the schedule.

A physics fault (the simulation diverged; the batched env resets that simulation and flags it)
ends that env's episode at once as a failure: its running segments end with outcome
``physics_error``, its stages stay those reached before the fault, and its result says
``fault=True``. The other envs go on untouched.

With a ``perturb`` config, the env perturbs the physics, and the scheduler, the expert, the
skills and these rules see noisy box poses (``obs``); the task's stages, CP, success and ED
are always measured on the true state (``true_obs``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from tqdm import tqdm

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.layout import Layout
from tandem.envs.perturb import ObservationNoise, PerturbConfig
from tandem.skills import approach, registry, wait
from tandem.skills.neighbour import has_neighbour
from tandem.skills.task import LEFT, RIGHT, make_view, mirror_targets
from tandem.task.contracts import Decision, DecisionRequest, EpisodeResult, Scheduler, Segment
from tandem.task.library import SkillLibrary
from tandem.task.metrics import (
    completion_progress,
    episode_duration,
    in_bin,
    object_stage,
    placed_in_bin,
    task_success,
)
from tandem.task.observation import History, task_observation
from tandem.task.spec import TaskSpec

WAIT_S = wait.TIMEOUT_S
WAIT_CLEARANCE = 0.06
"""A waiting pad lower than this under its rest pose (m) first rises and backs out sideways."""
WAIT_OUT_STEP = 0.03
"""How far out (towards its own arm, along y) a rising waiting pad's target leads it, m."""
FAULT = "physics_error"
"""The outcome of segments that a physics fault cut short."""
HIDDEN_AXIS = {"box_x": 0, "box_y": 1}
"""Which coordinate of the object's position fills each kind of hidden omega entry."""


class Executor:
    """Runs a scheduler over a batch of episodes (one per env) to their end."""

    def __init__(
        self,
        library: SkillLibrary,
        n_objects: int,
        num_envs: int,
        seed: int = 0,
        window: int = 10,
        env_cfg: EnvConfig | None = None,
        time_limit: float | None = None,
        low_level_every: int = 0,
        perturb: PerturbConfig | None = None,
        first_episode: int = 0,
    ):
        """``first_episode``: the index, in its seed's stream of episodes, of the episode env 0
        runs (env i runs episode ``first_episode + i``); the env's and the observation noise's
        random streams are keyed by it, so a batch of n envs starting at episode s draws what
        one big batch draws for those episodes."""
        self.task = TaskSpec(n_objects, time_limit or None)
        base = env_cfg or EnvConfig()
        scene = dataclasses.replace(base.scene, n_boxes=n_objects)
        self.time_limit = self.task.seconds
        self.cfg = dataclasses.replace(base, num_envs=num_envs, scene=scene, episode_seconds=self.time_limit)
        self.scene: SceneConfig = scene
        self.perturb = perturb or PerturbConfig()
        self.env = BimanualEnv(self.cfg, seed=seed, perturb=self.perturb, first_episode=first_episode)
        self.perceive = ObservationNoise(self.perturb, seed, first_episode)
        """The true observation -> what the methods see (itself when there is no noise)."""
        self.library = library
        push = library.skills.get("push")
        self.slot_stages = push is not None and has_neighbour(push.spec)
        """CP counts a box at a staging slot as reachable: the library's push is slot-trained (:meth:`_stages`)."""
        self.n_objects = n_objects
        self.num_envs = num_envs
        self.window = window
        self.low_level_every = low_level_every
        self.specs = {name: s.spec for name, s in library.skills.items()}

    # ----------------------------------------------------------------- the episode loop
    def run(
        self,
        scheduler: Scheduler,
        layouts: list[Layout],
        progress: bool = False,
        record_decisions: bool = False,
        on_step=None,
        on_begin=None,
    ) -> list[EpisodeResult]:
        """Run one episode per env to success or the time limit.

        ``on_begin(executor)``, if given, is called once the envs are reset to their layouts,
        ``on_step(executor)`` after every policy step (e.g. to film the episodes).
        The loop is :meth:`begin`, then :meth:`request` / :meth:`apply` / :meth:`step` until
        :attr:`finished`, then :meth:`finish`; callers that make the decisions themselves (the
        hrl baseline's training env) drive those steps directly.
        """
        self.begin(layouts, scheduler)
        if on_begin is not None:
            on_begin(self)
        bar = tqdm(
            total=self.max_steps, desc="policy steps, to the time limit", unit="step", disable=not progress, leave=False
        )
        while not self.finished:
            req = self.request()
            if req is not None:
                self.apply(req, scheduler.decide(req), record_decisions)
            self.step()
            bar.update(1)
            if on_step is not None:
                on_step(self)
        bar.close()
        return self.finish()

    def begin(self, layouts: list[Layout], scheduler: Scheduler | None = None) -> None:
        """Reset every env to its layout and start the episodes (the scheduler, if given, too)."""
        n = self.num_envs
        if len(layouts) != n:
            raise ValueError(f"need one layout per env: got {len(layouts)} for {n} envs")
        env = self.env
        ids = np.arange(n)
        env.reset(ids, layouts)
        if scheduler is not None:
            scheduler.reset(ids, layouts)
        self.rest_pos = env.target_pos.copy()
        self.rest_yaw = env.target_yaw.copy()
        self.max_steps = int(round(self.time_limit / env.dt))
        self.step_index = 0  # policy steps since begin(): the episodes' common clock
        self.skill = np.full((n, 2), -1)
        self.obj = np.zeros((n, 2), dtype=np.int64)
        self.omega = np.zeros((n, 2, registry.slot_dim()))  # chosen, then hidden entries
        self.start = np.zeros((n, 2), dtype=np.int64)
        self.ready = np.zeros((n, 2), dtype=bool)
        """Per env and arm: an approaching pad holds its pre-grasp pose (set as it acts)."""
        self._push_id = registry.skill_id("push")
        self._approach_id = registry.active_id(approach.NAME)
        """-2 while the vocabulary (the library's, loaded before) has no ``approach``."""
        self.segments: list[list[list[Segment]]] = [[[], []] for _ in range(n)]
        self._from = np.zeros((n, 2, self.n_objects, 2))
        """Per env and arm: where each box stood (xy) as the arm's skill started."""
        self._watch = np.zeros((n, 2, self.n_objects), dtype=bool)
        """Per env and arm: the boxes its skill's ``Segment.others_moved`` counts."""
        self.decisions: list[list[dict]] = [[] for _ in range(n)]
        self.low: list[list[np.ndarray]] = [[] for _ in range(n)]
        self.done = np.zeros(n, dtype=bool)
        self.success = np.zeros(n, dtype=bool)
        self.success_time = np.full(n, np.nan)
        self.physics_error = np.zeros(n, dtype=bool)  # [N]: blew up (and was reset) in the last step
        self.fault = np.zeros(n, dtype=bool)  # [N]: the episode ended on a physics fault
        true = self.true_obs = env.observe()
        self.obs = self.perceive(true)
        # [N, K]: the highest stage each object reached so far (frozen once its episode is done).
        self.max_stage, self.cp_stage, _ = self._stages(true)
        self.start_stage = self.max_stage.copy()
        self.history = History(n, self.window)
        self.history.reset(ids, task_observation(self.obs, self.skill, self.scene))

    def restart(self, env_ids: np.ndarray, layouts: list[Layout]) -> None:
        """Start new episodes in ``env_ids`` while the other envs' episodes run on.

        For callers that drive :meth:`request` / :meth:`apply` / :meth:`step` themselves and
        end episodes one env at a time (the gymnasium env, :mod:`tandem.gym.bin_skills`): the
        rows of ``env_ids`` become what :meth:`begin` makes them. The batch clock does not
        restart: :attr:`step_index`, ``DecisionRequest.time``, ``success_time`` and segment
        times still count from :meth:`begin`, and :attr:`finished` reads that clock, so such a
        caller keeps each episode's start step and time limit itself (an episode's own clock is
        the env's ``obs["time"]``, which the task observation carries).
        """
        ids = np.asarray(env_ids, dtype=np.int64)
        if len(layouts) != ids.size:
            raise ValueError(f"need one layout per restarted env: got {len(layouts)} for {ids.size} envs")
        if not ids.size:
            return
        order = np.argsort(ids)  # the batch takes sorted ids
        ids, layouts = ids[order], [layouts[i] for i in order]
        env = self.env
        env.reset(ids, layouts)
        self.rest_pos[ids] = env.target_pos[ids]
        self.rest_yaw[ids] = env.target_yaw[ids]
        self.skill[ids] = -1
        self.obj[ids] = 0
        self.omega[ids] = 0.0
        self._watch[ids] = False
        self._from[ids] = 0.0
        self.start[ids] = self.step_index
        for e in ids:
            self.segments[e] = [[], []]
            self.decisions[e] = []
            self.low[e] = []
        self.done[ids] = False
        self.success[ids] = False
        self.success_time[ids] = np.nan
        self.physics_error[ids] = False
        self.fault[ids] = False
        true = self.true_obs = env.observe()
        obs = self.obs = self.perceive(true)
        stage, cp_stage, _ = self._stages(_subset(true, ids))
        self.max_stage[ids] = stage
        self.start_stage[ids] = stage
        self.cp_stage[ids] = cp_stage
        self.history.reset(ids, task_observation(_subset(obs, ids), self.skill[ids], self.scene))

    @property
    def finished(self) -> bool:
        """Every episode succeeded, or the time limit is reached."""
        return bool(self.done.all()) or self.step_index >= self.max_steps

    def request(self) -> DecisionRequest | None:
        """The envs with a free arm now (None if there are none)."""
        free = (self.skill < 0) & ~self.done[:, None]
        ask = np.flatnonzero(free.any(1))
        if not ask.size:
            return None
        return DecisionRequest(
            ask,
            free[ask],
            self.history.get(ask),
            _subset(self.obs, ask),
            np.full(ask.size, self.step_index * self.env.dt),
            self.skill[ask].copy(),
            self.obj[ask].copy(),
        )

    def apply(self, req: DecisionRequest, dec: Decision, record: bool = False) -> None:
        """Start the skills ``dec`` chooses for the free arms of ``req`` (the rules above)."""
        step = self.step_index
        self._assign(req.env_ids, req.free, dec, self.obs, step)
        if record:
            for j, e in enumerate(req.env_ids):
                self.decisions[e].append(
                    {
                        "step": step,
                        "history": req.history[j],
                        "free": req.free[j].copy(),
                        "skill": self.skill[e].copy(),
                        "obj": self.obj[e].copy(),
                        "omega": self.omega[e, :, : registry.omega_dim()].copy(),
                    }
                )

    def step(self) -> None:
        """One policy step of every env: act, simulate, end skills, update stages and success."""
        env, dt, step = self.env, self.env.dt, self.step_index
        self._act(self.obs)
        _, self.physics_error = env.step()
        true = self.true_obs = env.observe()
        obs = self.obs = self.perceive(true)
        fault = self.physics_error & ~self.done
        if fault.any():  # the env was reset to a fresh layout: this episode ends here, failed
            self._close_all(np.flatnonzero(fault), (step + 1) * dt, self.segments, FAULT)
            self.fault |= fault
            self.done |= fault
        self._unwatch_worked_on()
        self.history.push(task_observation(obs, self.skill, self.scene))
        if self.low_level_every and step % self.low_level_every == 0:
            flat = task_observation(obs, self.skill, self.scene)
            for e in np.flatnonzero(~self.done):
                self.low[e].append(flat[e])
        self._end_skills(obs, step + 1, self.segments, self.done)
        stage, cp_stage, success = self._stages(true)
        self.max_stage = np.where(self.done[:, None], self.max_stage, np.maximum(self.max_stage, stage))
        self.cp_stage = np.where(self.done[:, None], self.cp_stage, np.maximum(self.cp_stage, cp_stage))
        now_ok = success & ~self.done
        self.success |= now_ok
        self.success_time[now_ok] = (step + 1) * dt
        if now_ok.any():
            self._close_all(np.flatnonzero(now_ok), (step + 1) * dt, self.segments, "unfinished")
            self.done |= now_ok
        self.step_index = step + 1

    def _stages(self, true: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The objects' stages [N, K] of a true state, twice, and task success [N]. The first
        reads the shared region only: the single-arm demos' filter and hrl's reward are made of
        it (``max_stage``). The second, what CP reports (``cp_stage``), also counts a box at a
        staging slot as reachable where the library's skills work at the slots
        (:func:`~tandem.task.metrics.object_stage`); else it is the first."""
        placed = placed_in_bin(
            true["box_pos"], true["box_linvel"], true["box_size"], true["pad_box_contact"], self.scene
        )
        stage = object_stage(true["box_pos"], true["box_yaw"], placed, self.scene)
        cp_stage = (
            object_stage(true["box_pos"], true["box_yaw"], placed, self.scene, slots=True)
            if self.slot_stages
            else stage
        )
        return stage, cp_stage, task_success(placed)

    def finish(self) -> list[EpisodeResult]:
        """Close the episodes still running at the time limit; one result per env."""
        self._close_all(np.flatnonzero(~self.done), self.time_limit, self.segments, "unfinished")
        cp = completion_progress(self.cp_stage)
        ed = episode_duration(self.success_time, self.time_limit)
        return [
            EpisodeResult(
                success=bool(self.success[e]),
                cp=float(cp[e]),
                ed=float(ed[e]),
                schedule=self.segments[e],
                decisions=self.decisions[e],
                low_level=np.stack(self.low[e]) if self.low[e] else None,
                max_stage=tuple(int(m) for m in self.max_stage[e]),
                start_stage=tuple(int(m) for m in self.start_stage[e]),
                fault=bool(self.fault[e]),
            )
            for e in range(self.num_envs)
        ]

    # ----------------------------------------------------------------- decisions
    def _assign(self, ask: np.ndarray, free: np.ndarray, dec: Decision, obs: dict, step: int) -> None:
        skill = np.asarray(dec.skill, dtype=np.int64).copy()
        obj = np.asarray(dec.obj, dtype=np.int64).copy()
        omega = np.asarray(dec.omega, dtype=np.float64)
        names, wait_id = registry.skills(), registry.wait_id()
        valid_id = (skill >= 0) & (skill < len(names))
        skill = np.where(valid_id, skill, wait_id)
        # Rule 3: objects that don't exist or are in the bin, and unloaded skills, become wait.
        obj_ok = (obj >= 0) & (obj < self.n_objects)
        obj_c = np.clip(obj, 0, self.n_objects - 1)
        inside = in_bin(obs["box_pos"][ask], obs["box_size"][ask], self.scene)
        target_in_bin = np.take_along_axis(inside, obj_c, 1)
        scripted = (wait_id, self._approach_id)
        loaded = np.array([[names[s] in self.specs or s in scripted for s in row] for row in skill])
        skill = np.where((skill != wait_id) & (~obj_ok | target_in_bin | ~loaded), wait_id, skill)
        # Rule 2: a bimanual skill needs both arms free and agreeing.
        bim = registry.bimanual_mask()[skill]
        agree = free.all(1) & (skill[:, 0] == skill[:, 1]) & (obj_c[:, 0] == obj_c[:, 1]) & bim.all(1)
        skill = np.where(bim & ~agree[:, None], wait_id, skill)
        width, chosen = registry.slot_dim(), registry.omega_dim()
        for j, e in enumerate(ask):
            for a in (LEFT, RIGHT):
                if not free[j, a]:
                    continue
                self.skill[e, a] = skill[j, a]
                self.obj[e, a] = obj_c[j, a]
                self.start[e, a] = step
                om = np.zeros(width)
                om[:chosen] = omega[j, a] if skill[j, a] != wait_id else 0.0
                self.omega[e, a] = om
            if agree[j]:  # both arms share the left arm's omega for a bimanual skill
                self.omega[e, RIGHT] = self.omega[e, LEFT]
            for a in (LEFT, RIGHT):
                if free[j, a]:
                    self._fill_hidden(e, a, obs)
        self._watch_others(ask, free)

    def _watch_others(self, ask: np.ndarray, free: np.ndarray) -> None:
        """As skills start on the free arms of ``ask``: the boxes each learned one will be
        checked for having moved (``Segment.others_moved``): the others, on the table outside
        the bin, from where they stand now (true poses)."""
        true = self.true_obs
        inside = in_bin(true["box_pos"][ask], true["box_size"][ask], self.scene)
        scripted = (registry.wait_id(), self._approach_id)
        for j, e in enumerate(ask):
            for a in (LEFT, RIGHT):
                if not free[j, a]:
                    continue
                learned = self.skill[e, a] not in scripted
                others = np.arange(self.n_objects) != self.obj[e, a]
                self._watch[e, a] = learned & others & ~inside[j]
                self._from[e, a] = true["box_pos"][e, :, :2]

    def _unwatch_worked_on(self) -> None:
        """A box a learned skill on the other arm works on is not the arm's to keep still."""
        scripted = (registry.wait_id(), self._approach_id)
        for a in (LEFT, RIGHT):
            other = 1 - a
            busy = (self.skill[:, other] >= 0) & ~np.isin(self.skill[:, other], scripted)
            e = np.flatnonzero(busy)
            self._watch[e, a, self.obj[e, other]] = False

    def _fill_hidden(self, e: int, a: int, obs: dict) -> None:
        """The omega entries the scheduler does not choose, filled as the skill starts (its
        registry entry's ``hidden``): e.g. rotate anchors its stay-in-place term at where the
        box is now."""
        skill = registry.entry(registry.skills()[self.skill[e, a]])
        box = obs["box_pos"][e, self.obj[e, a]]
        for i, kind in enumerate(skill.hidden):
            self.omega[e, a, skill.omega_dim + i] = box[HIDDEN_AXIS[kind]]

    # ----------------------------------------------------------------- acting
    def _groups(self):
        """(skill name, arm or None for bimanual, env ids) of every running learned skill."""
        bimanual = registry.bimanual_mask()
        for k, name in enumerate(registry.skills()):
            if name not in self.specs:
                continue
            if bimanual[k]:
                e = np.flatnonzero(self.skill[:, LEFT] == k)
                if e.size:
                    yield name, None, e
            else:
                for a in (LEFT, RIGHT):
                    e = np.flatnonzero(self.skill[:, a] == k)
                    if e.size:
                        yield name, a, e

    def _view(self, name: str, arm: int | None, e: np.ndarray, obs: dict):
        spec = self.specs[name]
        a = LEFT if arm is None else arm
        sub = _subset(obs, e, first_object=self.obj[e, a])
        om = self.omega[e, a, : spec.omega_dim]
        return make_view(spec, sub, om, self.env.target_pos[e], self.env.target_yaw[e], arm == LEFT)

    def _neighbour_view(self, spec, view):
        """What a skill trained with a neighbour sees: the other box as its neighbour while that
        stands on the table, absent (as in its training's ``absent`` mode, below the table top)
        once it is in the bin, which no skill was trained beside."""
        pos = view.obs["box_pos"]
        if not has_neighbour(spec) or pos.shape[1] < 2:
            return view
        done = in_bin(pos[:, 1], view.obs["box_size"][:, 1], self.scene)
        if not done.any():
            return view
        pos = pos.copy()
        pos[done, 1, 2] = -1.0
        return dataclasses.replace(view, obs={**view.obs, "box_pos": pos})

    def _wait_targets(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """Pad targets [N, 2, 3] of a waiting arm: its rest pose; from below it, first up and
        out towards its own side (a pad sent straight back dragged the box it had pressed
        along with it, and the two pads lifted it between them)."""
        pad = obs["ee_pos"]
        rest = self.rest_pos
        low = pad[..., 2] < rest[..., 2] - WAIT_CLEARANCE
        retreat = pad.copy()
        retreat[..., 1] += np.array([1.0, -1.0]) * WAIT_OUT_STEP  # the left arm stands at +y
        retreat[..., 2] = rest[..., 2]
        return np.where(low[..., None], retreat, rest), self.rest_yaw

    def _approach_targets(self, obs: dict, e: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pad targets, yaws and readiness of arm ``a`` approaching its object in envs ``e``."""
        k = self.obj[e, a]
        pushed = (self.skill[e, 1 - a] == self._push_id) & (self.obj[e, 1 - a] == k)
        goal = np.where(pushed[:, None], self.omega[e, 1 - a, :2], np.nan)
        return approach.targets(
            obs["ee_pos"][e, a],
            obs["box_pos"][e, k],
            obs["box_yaw"][e, k],
            obs["box_size"][e, k],
            np.full(e.size, a),
            goal,
        )

    def _act(self, obs: dict) -> None:
        pos = self.env.target_pos.copy()
        yaw = self.env.target_yaw.copy()
        waiting = self.skill == registry.wait_id()
        pos[waiting], yaw[waiting] = self._wait_targets(obs)[0][waiting], self.rest_yaw[waiting]
        self.ready[:] = False
        for a in (LEFT, RIGHT):
            e = np.flatnonzero(self.skill[:, a] == self._approach_id)
            if e.size:
                pos[e, a], yaw[e, a], self.ready[e, a] = self._approach_targets(obs, e, a)
        for name, arm, e in self._groups():
            spec = self.specs[name]
            view = self._view(name, arm, e, obs)
            action = self.library.skills[name].policy.act(spec.features(self._neighbour_view(spec, view)))
            p, y = spec.targets(view, np.clip(action, -1, 1))
            if arm is None:
                pos[e], yaw[e] = p, y
            else:
                if arm == LEFT:
                    p, y = mirror_targets(p, y)
                pos[e, arm], yaw[e, arm] = p[:, arm], y[:, arm]
        self.env.set_targets(pos, yaw)

    # ----------------------------------------------------------------- ending skills
    def _end_skills(self, obs: dict, step: int, segments, done: np.ndarray) -> None:
        dt = self.env.dt
        ended = np.zeros((self.num_envs, 2), dtype=bool)
        outcome = np.empty((self.num_envs, 2), dtype=object)
        for name, arm, e in self._groups():
            spec = self.specs[name]
            score = spec.score(self._view(name, arm, e, obs), np.zeros(e.size))
            elapsed = (step - self.start[e, LEFT if arm is None else arm]) * dt
            out = np.where(
                score.success,
                "success",
                np.where(
                    score.dropped,
                    "dropped",
                    np.where(
                        score.off_table,
                        "off_table",
                        np.where(elapsed >= self.library.skills[name].timeout_s, "timeout", ""),
                    ),
                ),
            )
            arms = [LEFT, RIGHT] if arm is None else [arm]
            for a in arms:
                fin = out != ""
                ended[e[fin], a] = True
                outcome[e[fin], a] = out[fin]
        wait_id, approach_id = registry.wait_id(), self._approach_id
        learned_ended = ended.copy()
        steps_out = approach.TIMEOUT_S / dt
        for a in (LEFT, RIGHT):
            on = self.skill[:, a] == approach_id
            other = self.skill[:, 1 - a]
            partner = (other == wait_id) | ((other == approach_id) & self.ready[:, 1 - a])
            done_ = on & self.ready[:, a] & partner
            pre = on & learned_ended[:, 1 - a]
            limit = np.where(other == self._push_id, steps_out, approach.SETTLE_S / dt)
            timed = on & (step - self.start[:, a] >= limit)
            fin = done_ | pre | timed
            ended[fin, a] = True
            outcome[fin, a] = np.where(pre[fin], "preempted", np.where(done_[fin], "success", "timeout"))
        for a in (LEFT, RIGHT):
            waiting = self.skill[:, a] == wait_id
            other_ended = ended[:, 1 - a] & (self.skill[:, 1 - a] != wait_id)
            timed = (step - self.start[:, a]) * dt >= WAIT_S
            fin = waiting & (timed | other_ended)
            ended[fin, a] = True
            outcome[fin, a] = np.where(other_ended[fin], "preempted", "timeout")
        ended &= ~done[:, None]
        for e, a in zip(*np.nonzero(ended), strict=True):
            _append(segments[e][a], self._segment(e, a, step * dt, str(outcome[e, a])))
            self.skill[e, a] = -1

    def _segment(self, e: int, a: int, end: float, outcome: str) -> Segment:
        skill = registry.entry(registry.skills()[int(self.skill[e, a])])
        watched = self._watch[e, a]
        moved = None
        if watched.any() and outcome != FAULT:  # after a fault the env holds a fresh layout
            shift = np.linalg.norm(self.true_obs["box_pos"][e, :, :2] - self._from[e, a], axis=1)
            moved = float(shift[watched].max())
        self._watch[e, a] = False
        return Segment(
            skill=skill.name,
            obj=int(self.obj[e, a]),
            omega=[float(x) for x in self.omega[e, a, : skill.omega_dim]],
            start=float(self.start[e, a] * self.env.dt),
            end=float(end),
            outcome=outcome,
            others_moved=moved,
        )

    def _close_all(self, envs: np.ndarray, t: float, segments, outcome: str) -> None:
        for e in envs:
            for a in (LEFT, RIGHT):
                if self.skill[e, a] >= 0:
                    _append(segments[e][a], self._segment(e, a, t, outcome))
                    self.skill[e, a] = -1


def _append(lane: list[Segment], seg: Segment) -> None:
    """Add a segment to an arm's lane; back-to-back waits merge into one."""
    last = lane[-1] if lane else None
    if (
        last is not None
        and seg.skill == registry.WAIT
        and last.skill == registry.WAIT
        and abs(last.end - seg.start) < 1e-9
    ):
        last.end, last.outcome = seg.end, seg.outcome
    else:
        lane.append(seg)


def _subset(obs: dict, e: np.ndarray, first_object: np.ndarray | None = None) -> dict:
    """Rows ``e`` of an observation dict; with ``first_object``, that object moved to slot 0."""
    out = {}
    order = None
    for k, v in obs.items():
        if first_object is not None and k.startswith("box_") and v.shape[1] == 2:
            if order is None:
                order = np.stack([first_object, 1 - first_object], 1)
            out[k] = v[e[:, None], order]
        else:
            out[k] = v[e]
    return out
