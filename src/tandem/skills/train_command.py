"""``tandem train-skill``: its arguments and their checks, and what they start: a fresh run,
``--resume``, ``--init-from`` or ``--replay`` of a shipped stage (:mod:`tandem.skills.stages`).
The PPO run itself is :func:`tandem.skills.train.train`. Heavy imports (torch,
stable-baselines3) wait inside the functions, so that the CLI parses its arguments fast."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Annotated

import tyro

from tandem.cli_errors import PPO_RUN_FILES, PPO_RUN_MARKERS, check_arg, check_fresh_run
from tandem.config import ConfigError, PPOConfig
from tandem.util import command_line


@dataclass
class TrainSkillArgs:
    """Train a skill with PPO (stable-baselines3); resumable with --resume."""

    name: Annotated[str, tyro.conf.Positional]
    """Skill to train (see tandem.skills.registry)."""
    run_dir: str | None = None
    """Output directory (default runs/skills/<name>; with --replay, runs/skills/<name>-replay)."""
    resume: bool = False
    """Continue from run_dir/resume/ after an interruption."""
    overwrite: bool = False
    """Train from scratch into a run_dir that holds a run (without it, that is refused)."""
    num_envs: int = 128
    """Training envs simulated at once (PPO's rollout batch)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    note: str = ""
    """Free text kept in the run's config.json (e.g. why a run was resumed with changed code)."""
    init_from: str | None = None
    """Start from this skill checkpoint's weights and observation normalisation (a fine-tune
    of a shipped skill, whose resume files are not shipped); not with --resume or --replay."""
    start_bank: str | None = None
    """Start this share of episodes (the skill's start_bank_prob) from recorded task states
    (`tandem collect-starts`); only for skills with a start_bank setting."""
    start_bank_prob: float | None = None
    """With --start-bank: the share of episodes that start from it (default: the skill's)."""
    keep_place: float | None = None
    """The weight of the stay-in-place shaping term (default: the skill's); only for skills
    with a keep_place setting (rotate, bi_rotate)."""
    keep_radius: float | None = None
    """bi_rotate with --neighbour: keep the box within this of a staging slot's centre, m
    (default: the neighbour config's start_radius)."""
    side_targets: float | None = None
    """bi_pick_place: the share of episodes whose target lies at one side of the bin, where
    the two-object task sets its boxes (default: the skill's, 0)."""
    place_radius: float | None = None
    """bi_rotate with --neighbour: its success also needs the box within this of a staging
    slot's centre, m (default: the turn alone)."""
    shift_penalty: float | None = None
    """With --neighbour: the penalty per m the neighbour has moved (default: the neighbour
    config's ``shift_penalty``)."""
    shift_cap: float | None = None
    """With --neighbour: the shift penalty stops growing beyond this shift, m (default: the
    neighbour config's ``shift_cap``)."""
    speed_penalty: float | None = None
    """With --neighbour: the penalty per m/s of the neighbour's speed (default: the neighbour
    config's ``speed_penalty``)."""
    far_slot: float | None = None
    """With --neighbour, bimanual skills: the share of episodes whose object starts at the far
    staging slot (default: the neighbour config's ``far_slot``, None: every slot alike)."""
    standing: float | None = None
    """With --neighbour: the share of episodes with the neighbour standing in another slot
    (default: the neighbour config's ``standing``)."""
    moving: float | None = None
    """With --neighbour, one-arm skills: the share with the neighbour pushed into another slot
    meanwhile (default: the neighbour config's ``moving``)."""
    waiting: float | None = None
    """With --neighbour: the share with the neighbour waiting in a one-arm region (default: the
    neighbour config's ``waiting``); the rest of the episodes have none."""
    off_slot: float | None = None
    """With --neighbour, bimanual skills: the share of episodes whose object starts anywhere in
    the shared region, not at a slot, beside a neighbour waiting in a one-arm region (the
    `mixed` task's start; default: the neighbour config's ``off_slot``, 0)."""
    neighbour: bool = False
    """Train the skill's neighbour variant (its config's neighbour section, enabled: a second
    box beside the object, in the observation, moving it penalised; tandem.skills.neighbour).
    The default run directory is then runs/skills/<name>-neighbour."""
    replay: str | None = None
    """Run a stage of a chain again (tandem.skills.stages): its skill config, PPO config (seed
    included) and env count come from this stages.json (the --ppo, --num-envs, --neighbour,
    --start-bank, --resume and skill-setting flags are then not used); a stage after the first
    resumes the replay of the stage before it in --run-dir (a fine-tune stage, one recorded
    with init_from, starts afresh from its weights), and one already replayed there is not rerun."""
    stage: int = 1
    """With --replay: the stage to run (1 from scratch)."""

    def __post_init__(self) -> None:
        from tandem.skills import registry

        check_arg(self.name in registry.names(), "SKILL", self.name, ", ".join(registry.names()))
        check_arg(self.num_envs >= 1, "--num-envs", self.num_envs, ">= 1")
        check_arg(self.stage >= 1, "--stage", self.stage, ">= 1")
        if self.init_from is not None:
            alone = not self.resume and self.replay is None
            check_arg(alone, "--init-from", self.init_from, "not with --resume or --replay")
        if self.start_bank_prob is not None:
            check_arg(self.start_bank is not None, "--start-bank-prob", self.start_bank_prob, "only with --start-bank")
            check_arg(0.0 < self.start_bank_prob <= 1.0, "--start-bank-prob", self.start_bank_prob, "in (0, 1]")
        if self.keep_place is not None:
            check_arg(self.keep_place >= 0.0, "--keep-place", self.keep_place, ">= 0")
        if self.side_targets is not None:
            check_arg(0.0 <= self.side_targets <= 1.0, "--side-targets", self.side_targets, "a share in [0, 1]")
        for flag, v in (("--keep-radius", self.keep_radius), ("--place-radius", self.place_radius)):
            if v is not None:
                check_arg(v > 0.0, flag, v, "> 0")
        for field_name in NEIGHBOUR_FLAGS:
            if getattr(self, field_name) is not None:
                flag = "--" + field_name.replace("_", "-")
                check_arg(self.neighbour, flag, getattr(self, field_name), "only with --neighbour")
        skill_config(self)  # a flag the skill has no setting for is a bad value too (exit 2)


def train_skill(cmd: TrainSkillArgs) -> None:
    from tandem.skills import registry

    if cmd.replay is not None:
        replay_stage(cmd, registry.default_config(cmd.name))
        return
    run_dir = cmd.run_dir or f"runs/skills/{cmd.name}{'-neighbour' if cmd.neighbour else ''}"
    check_fresh_run(run_dir, PPO_RUN_MARKERS, cmd.resume, cmd.overwrite, PPO_RUN_FILES)
    run_training(cmd.name, skill_config(cmd), cmd.ppo, cmd.num_envs, run_dir, cmd.resume, cmd.note, cmd.init_from)
    print(f"trained {cmd.name}: {run_dir}")


SHAPING_FLAGS = {
    "keep_place": "rotate, bi_rotate",
    "keep_radius": "bi_rotate",
    "place_radius": "bi_rotate",
    "side_targets": "bi_pick_place",
}
"""train-skill's flags that set a field of the skill config, and the skills that have it."""
NEIGHBOUR_FLAGS = (
    "shift_penalty",
    "shift_cap",
    "speed_penalty",
    "standing",
    "moving",
    "waiting",
    "far_slot",
    "off_slot",
)
"""train-skill's flags that set a field of the neighbour config (``NeighbourConfig``)."""


def skill_config(cmd: TrainSkillArgs):
    """The skill config ``train-skill`` trains with: the skill's default, its neighbour variant
    with --neighbour (and its flags, ``NEIGHBOUR_FLAGS``), and the shaping flags
    (``SHAPING_FLAGS``), --start-bank and --start-bank-prob applied."""
    import dataclasses

    from tandem.skills import registry
    from tandem.skills.neighbour import neighbour_variant

    skill_cfg = registry.default_config(cmd.name)
    if cmd.neighbour:
        skill_cfg = neighbour_variant(skill_cfg, cmd.name)
        changes = {f: getattr(cmd, f) for f in NEIGHBOUR_FLAGS if getattr(cmd, f) is not None}
        for name in ("far_slot", "off_slot"):
            if name in changes and not registry.spec_class(cmd.name).bimanual:
                flag = "--" + name.replace("_", "-")
                raise ConfigError(f"{flag}: skill {cmd.name!r} is not bimanual (its object starts in no slot)")
        if changes:  # NeighbourConfig checks the values
            skill_cfg = dataclasses.replace(skill_cfg, neighbour=dataclasses.replace(skill_cfg.neighbour, **changes))
    for field_name, owners in SHAPING_FLAGS.items():
        value = getattr(cmd, field_name)
        if value is not None:
            flag = "--" + field_name.replace("_", "-")
            if not hasattr(skill_cfg, field_name):
                raise ConfigError(f"{flag}: skill {cmd.name!r} has no {field_name} setting (skills with one: {owners})")
            skill_cfg = dataclasses.replace(skill_cfg, **{field_name: value})
    if cmd.start_bank is not None:
        if cmd.name not in registry.banked():
            banked = ", ".join(registry.banked())
            raise ConfigError(f"--start-bank: skill {cmd.name!r} takes no start bank: accepted for {banked}")
        skill_cfg = dataclasses.replace(skill_cfg, start_bank=cmd.start_bank)
        if cmd.start_bank_prob is not None:
            skill_cfg = dataclasses.replace(skill_cfg, start_bank_prob=cmd.start_bank_prob)
    return skill_cfg


def run_training(
    name: str,
    skill_cfg,
    ppo: PPOConfig,
    num_envs: int,
    run_dir: str,
    resume: bool,
    note: str,
    init_from: str | None = None,
):
    """Train skill ``name`` into ``run_dir``, its config.json naming this command and commit
    (and the checkpoint it started from, with its weights' sha256); returns (command, commit)."""
    from pathlib import Path

    from tandem.checkpoint import CheckpointError
    from tandem.config import to_dict
    from tandem.skills import registry
    from tandem.skills.train import train
    from tandem.util import file_sha256, git_commit

    command, commit = command_line(), git_commit()
    meta = {
        "command": command,
        "seed": ppo.seed,
        "git_commit": commit,
        "skill": name,
        "num_envs": num_envs,
        "skill_config": to_dict(skill_cfg),
        "ppo": to_dict(ppo),
        "note": note,
    }
    before = Path(run_dir) / "config.json"
    saved = None
    if resume and before.is_file():
        try:
            saved = json.loads(before.read_text())
            if not isinstance(saved, dict):
                raise ValueError(f"a JSON {type(saved).__name__}, not an object")
        except (ValueError, UnicodeDecodeError) as e:
            raise CheckpointError(
                f"--resume: {str(before)!r} is corrupt ({e}): it records the run's settings; restore it, or start "
                "again with --overwrite"
            ) from None
    if resume and (Path(run_dir) / "resume" / "model.zip").is_file() and saved is not None:
        # A stage may change the task and the PPO settings of stages.RESUME_FIELDS; the others
        # (the seed, the learning rate, rollout and batch sizes, ...) and the number of envs the
        # run keeps from its checkpoint, so a command that changes them is refused, not recorded.
        from tandem.skills.stages import RESUME_FIELDS, fixed_changes

        if isinstance(saved.get("ppo"), dict) and "num_envs" in saved:
            now = {"ppo": json.loads(json.dumps(to_dict(ppo), default=str)), "num_envs": num_envs}  # as saved
            fixed = fixed_changes({"ppo": saved["ppo"], "num_envs": saved["num_envs"]}, now)
            if fixed:
                said = [
                    f"--ppo.{k.replace('_', '-')} {now['ppo'][k]} (the run: {saved['ppo'][k]})"
                    for k in fixed
                    if k != "num_envs"
                ]
                said += [f"--num-envs {num_envs} (the run: {saved['num_envs']})"] if "num_envs" in fixed else []
                said = ", ".join(said)
                raise CheckpointError(
                    f"--resume: {said}: {str(run_dir)!r} keeps these from its checkpoint; a resume may change "
                    f"the task and --ppo.{{{', '.join(f.replace('_', '-') for f in RESUME_FIELDS)}}} only "
                    "(or train into a new --run-dir)"
                )
    if resume and init_from is None and saved is not None:
        # A resumed fine-tune still started from that checkpoint: keep the record. Cut off
        # before its first checkpoint, it starts again from that checkpoint's weights.
        started = saved.get("init_from")
        if started is not None:
            meta["init_from"] = started
            if not (Path(run_dir) / "resume" / "model.zip").is_file():
                init_from = started["checkpoint"]
                if file_sha256(Path(init_from) / "policy.safetensors") != started["sha256"]:
                    raise CheckpointError(
                        f"--resume: {str(run_dir)!r} was started from {init_from!r}, whose weights have changed "
                        "since (sha256 differs): start again with --overwrite"
                    )
    if init_from is not None:
        weights = Path(init_from) / "policy.safetensors"
        if not weights.is_file():
            raise CheckpointError(f"--init-from {init_from!r}: no skill checkpoint there (no policy.safetensors)")
        meta["init_from"] = {"checkpoint": init_from, "sha256": file_sha256(weights)}
    task = registry.make_task(name, skill_cfg, seed=ppo.seed, num_envs=num_envs)
    train(task, ppo, run_dir, resume=resume, config_dict=meta, init_from=init_from)
    return command, commit


def replay_stage(cmd: TrainSkillArgs, default_cfg) -> None:
    """``train-skill NAME --replay stages.json --stage N``: stage N of a shipped chain, again."""
    from tandem.skills import stages

    data = stages.load(cmd.replay)
    if data["skill"] != cmd.name:
        raise ConfigError(
            f"--replay {cmd.replay!r} holds the stages of {data['skill']!r}, not {cmd.name!r}: accepted "
            f"tandem train-skill {data['skill']} --replay {cmd.replay}"
        )
    stage = stages.stage(data, cmd.stage, cmd.replay)
    skill_cfg, ppo, num_envs = stages.configs(data, cmd.stage, default_cfg)
    stages.check_resumable(data, cmd.stage)
    run_dir = cmd.run_dir or f"runs/skills/{cmd.name}-replay"
    if not stages.check_replay(run_dir, data, cmd.stage, cmd.replay):
        print(f"stage {cmd.stage} of {cmd.name} is replayed in {run_dir} already: nothing to do")
        return
    note = cmd.note or f"replay of stage {cmd.stage} of {cmd.replay}: {stage.get('note', '')}"
    # Stage 1 starts from scratch in a fresh directory; a later stage resumes the one before,
    # or, recorded with init_from (a fine-tune), starts afresh from its weights; a stage cut
    # short and run again resumes its own last checkpoint (check_replay).
    stages.mark_replaying(run_dir, data, cmd.stage)
    if cmd.stage > 1 and stage.get("init_from") is not None:
        command, commit = replay_fine_tune(cmd.name, skill_cfg, ppo, num_envs, run_dir, note, cmd.stage)
    else:
        command, commit = run_training(cmd.name, skill_cfg, ppo, num_envs, run_dir, True, note)
    stages.record_replay(run_dir, data, cmd.stage, command, commit)
    print(f"replayed stage {cmd.stage} of {cmd.name}: {run_dir}")


def replay_fine_tune(name: str, skill_cfg, ppo: PPOConfig, num_envs: int, run_dir: str, note: str, n: int):
    """Replay stage ``n`` of a chain that was a fine-tune (``--init-from`` the checkpoint stage
    ``n - 1`` shipped, since that stage's resume files were not kept): it starts afresh from
    the weights and normalisation the replay of stage ``n - 1`` left in ``run_dir``, copied
    first to ``run_dir/stage<n-1>/`` (with that stage's progress.csv), and counts its steps
    from 0 as the shipped stage did. Cut short, it resumes its own last checkpoint.

    Crash-safe by order: stage ``n - 1``'s files are copied to a temporary folder, its resume
    files removed, and only then the copy renamed to ``stage<n-1>/``. So once that folder
    exists, any resume files in ``run_dir`` are stage ``n``'s own."""
    import shutil
    from pathlib import Path

    run = Path(run_dir)
    snap = run / f"stage{n - 1}"
    if not snap.is_dir():
        tmp = run / f".stage{n - 1}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        for f in ("policy.safetensors", "obs_norm.json", "config.json", "progress.csv"):
            shutil.copy2(run / f, tmp / f)
        for f in ("model.zip", "vecnormalize.pkl"):  # else resumed, after a cut, as this stage's
            (run / "resume" / f).unlink(missing_ok=True)
        tmp.rename(snap)
    if (run / "resume" / "model.zip").is_file():  # this stage's own checkpoint: go on from it
        return run_training(name, skill_cfg, ppo, num_envs, run_dir, True, note)
    return run_training(name, skill_cfg, ppo, num_envs, run_dir, False, note, init_from=str(snap))
