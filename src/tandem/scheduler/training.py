"""``tandem train-scheduler``: behaviour cloning of the Transformer scheduler on demo files.

Run directory (files written atomically):
    model.safetensors     weights (no pickle), with a header naming them (tandem.checkpoint)
    normalization.json    per-feature mean / std of the observation history
    config.json           scheduler and training config, data description, command, commit
    metrics.csv           per epoch: losses, skill accuracy per arm, object accuracy, omega error
    resume/state.pt       optimiser, epoch and random-stream states, loaded with weights_only=True
                          (--resume: a resumed run continues the epochs' shuffles and dropout)
"""

from __future__ import annotations

import csv
import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tandem import checkpoint
from tandem.checkpoint import CheckpointError
from tandem.cli_errors import check_arg
from tandem.config import atomic_write_text, to_dict
from tandem.data.demos import DemoDataset
from tandem.scheduler.configuration import SchedulerConfig, TrainConfig
from tandem.scheduler.modeling import SchedulerModel, bc_loss, not_chosen, omega_mask
from tandem.scheduler.policy import check_normalization, scheduler_header
from tandem.skills import registry
from tandem.task.observation import task_obs_dim
from tandem.util import atomic_write


@dataclass
class TrainSchedulerArgs:
    """Train the Transformer planner & scheduler by behaviour cloning."""

    data: tuple[str, ...] = ("runs/demos/parallel_1obj.hdf5",)
    """Demo files (HDF5 from gen-demos); all must share the window and observation size."""
    out: str = "runs/scheduler/ours"
    resume: bool = False
    overwrite: bool = False
    """Train from scratch into an --out that holds a run (without it, that is refused)."""
    model: SchedulerConfig = field(default_factory=SchedulerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        check_arg(len(self.data) >= 1, "--data", self.data, "one or more demo files")


def load_arrays(paths: tuple[str, ...], window: int) -> dict[str, np.ndarray]:
    """Stack the decision points of several demo files; ``episode`` ids are unique across files."""
    parts, offset, desc = [], 0, []
    # The first file's skills set the vocabulary (and so the observation size); all must share it.
    registry.use_vocabulary(DemoDataset(paths[0]).meta["skills"], f"demo file {str(paths[0])!r}")
    for p in paths:
        ds = DemoDataset(p, expect={"window": window, "task_obs_dim": task_obs_dim()})
        registry.check_vocabulary(ds.meta["skills"], f"demo file {str(p)!r}")
        d = ds.decisions()
        d["episode"] = d.pop("demo") + offset
        d["n_objects"] = np.full(len(d["skill"]), int(ds.meta["n_objects"]))
        offset += ds.total
        parts.append(d)
        desc.append(
            {
                "file": str(p),
                "demos": ds.total,
                "decisions": int(len(d["skill"])),
                "mode": ds.meta["mode"],
                "n_objects": ds.meta["n_objects"],
                "layouts": ds.meta.get("layouts"),
                "seed": ds.meta.get("seed"),
                "skill_checkpoints": ds.meta["skill_checkpoints"],  # the library's weights: checked at load
                **({"dagger": ds.meta["dagger"]} if "dagger" in ds.meta else {}),
            }
        )
    out = {k: np.concatenate([d[k] for d in parts]) for k in parts[0]}
    out["description"] = desc
    return out


def _tensors(d: dict, idx: np.ndarray, mean: np.ndarray, std: np.ndarray) -> list[torch.Tensor]:
    return [
        torch.from_numpy(((d["history"][idx] - mean) / std).astype(np.float32)),
        torch.from_numpy(d["skill"][idx].astype(np.int64)),
        torch.from_numpy(d["obj"][idx].astype(np.int64)),
        torch.from_numpy(d["omega"][idx].astype(np.float32)),
        torch.from_numpy(d["free"][idx].astype(bool)),
        torch.from_numpy(d["n_objects"][idx].astype(np.int64)),
    ]


TRAIN_METRIC_DECISIONS = 4096
"""The per-epoch ``train_*`` metrics of metrics.csv are measured on this many training
decisions, evenly spaced over the whole training set (every data file, in order). Until session
39 they were its first 4,096, which for every shipped scheduler (its first file: the one-object
demos) were one-object decisions only: ``train_ce_object`` 0, ``train_object_acc`` nan, and the
skill and omega terms of one task. Which decisions are measured does not change training."""


def metric_rows(n: int) -> torch.Tensor:
    """Indices of the ``TRAIN_METRIC_DECISIONS`` (at most ``n``) training decisions the
    ``train_*`` metrics are measured on, evenly spaced over 0..n-1."""
    return torch.from_numpy(np.linspace(0, n - 1, min(TRAIN_METRIC_DECISIONS, n)).round().astype(np.int64))


def left_choice(skill: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    """The left arm's label [B] the right arm's heads are conditioned on (teacher forcing):
    its skill where it chose, ``not_chosen()`` where it was busy."""
    return torch.where(free[:, 0], skill[:, 0], torch.full_like(skill[:, 0], not_chosen()))


@torch.no_grad()
def _metrics(model, cfg, batch) -> dict[str, float]:
    hist, skill, obj, omega, free, nobj = batch
    out = model(hist, left_choice(skill, free))
    _, terms = bc_loss(cfg, out, skill, obj, omega, free, nobj)
    pred = out["skill"].argmax(-1)
    acc = {}
    for a, name in enumerate(("left", "right")):
        m = free[:, a]
        acc[f"skill_acc_{name}"] = float((pred[m, a] == skill[m, a]).float().mean()) if m.any() else float("nan")
    om = torch.gather(out["omega"], 2, skill[..., None, None].expand(-1, -1, 1, omega.shape[-1]))[:, :, 0]
    mask = omega_mask()[skill] * free[..., None]
    acc["omega_mae"] = float(((om - omega).abs() * mask).sum() / mask.sum().clamp(min=1))
    two = (nobj[:, None] > 1) & free & (skill != registry.wait_id())
    objp = out["object"].argmax(-1)
    acc["object_acc"] = float((objp[two] == obj[two]).float().mean()) if two.any() else float("nan")
    return {**terms, **acc}


def train_scheduler(args: TrainSchedulerArgs, progress: bool = True, meta: dict | None = None) -> Path:
    """Behaviour-clone the scheduler on ``args.data`` into ``args.out`` (``model.safetensors``,
    ``normalization.json``, ``config.json``, ``metrics.csv``, the curve; ``resume/`` for
    ``--resume``); returns the folder. ``meta`` adds to its config.json (DAgger's rounds)."""
    out = Path(args.out)
    cfg, tc = args.model, args.train
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    d = load_arrays(args.data, cfg.window)  # the data is read before anything is written
    (out / "resume").mkdir(parents=True, exist_ok=True)
    episodes = np.unique(d["episode"])
    val_eps = rng.choice(episodes, size=int(round(tc.val_fraction * len(episodes))), replace=False)
    is_val = np.isin(d["episode"], val_eps)
    tr_idx, va_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if tr_idx.size == 0:
        raise ValueError(f"no training decisions in {args.data}")
    flat = d["history"][tr_idx].reshape(-1, d["history"].shape[-1])
    mean, std = flat.mean(0), np.maximum(flat.std(0), 1e-3)
    model = SchedulerModel(cfg, d["history"].shape[-1])
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    start_epoch = 0
    state_path = out / "resume" / "state.pt"
    if args.resume and state_path.exists() and (out / "model.safetensors").exists():
        start_epoch, mean, std, streams = _load_resume(
            out, model, opt, cfg, d["history"].shape[-1], tc, d["description"], rng
        )
        if start_epoch >= tc.epochs:
            print(
                f"--resume: {str(out)!r} has trained {start_epoch} epochs (--train.epochs {tc.epochs}): nothing to do"
            )
            return out
        if not streams:
            print(
                f"--resume: {state_path} predates saved random streams: the epochs' shuffles and dropout start again",
                flush=True,
            )
    else:
        if args.resume:
            print(f"--resume: no {state_path} and model.safetensors to resume from: starting fresh", flush=True)
        (out / "metrics.csv").unlink(missing_ok=True)
    norm_text = json.dumps({"mean": mean.tolist(), "std": std.tolist()})
    config = {
        "model": to_dict(cfg),
        "train": to_dict(tc),
        "data": d["description"],
        "obs_dim": int(mean.shape[0]),
        "skills": list(registry.skills()),
        "train_decisions": int(tr_idx.size),
        "val_decisions": int(va_idx.size),
        **(meta or {}),
    }
    # Written with each epoch's weights (_save), never before: a run that saved no epoch
    # leaves no files, and a resume's new --train settings are described only beside
    # weights trained with them.
    files = {"config.json": json.dumps(config, indent=2) + "\n", "normalization.json": norm_text + "\n"}
    train_t = _tensors(d, tr_idx, mean, std)
    val_t = _tensors(d, va_idx, mean, std) if va_idx.size else None
    bar = tqdm(range(start_epoch, tc.epochs), desc="train-scheduler", unit="epoch", disable=not progress)
    for epoch in bar:
        model.train()
        perm = torch.from_numpy(rng.permutation(tr_idx.size))
        for i in range(0, tr_idx.size, tc.batch_size):
            b = [t[perm[i : i + tc.batch_size]] for t in train_t]
            loss, _ = bc_loss(cfg, model(b[0], left_choice(b[1], b[4])), *b[1:])
            if not torch.isfinite(loss):
                kept = (
                    f"{str(out)!r} keeps epoch {epoch}'s weights: --resume from them with a smaller --train.lr"
                    if epoch > 0
                    else "nothing was saved: start again with a smaller --train.lr"
                )
                raise TrainingError(
                    f"train-scheduler: the loss became {loss.item()} in epoch {epoch + 1} (--train.lr {tc.lr}); {kept}"
                )
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
        model.eval()
        row = {"epoch": epoch + 1}
        probe = metric_rows(tr_idx.size)
        row.update({f"train_{k}": v for k, v in _metrics(model, cfg, [t[probe] for t in train_t]).items()})
        if val_t is not None:
            row.update({f"val_{k}": v for k, v in _metrics(model, cfg, val_t).items()})
        _save(model, opt, epoch + 1, out, row, files, rng)
        bar.set_postfix(loss=f"{row['train_loss']:.3f}", val_acc=f"{row.get('val_skill_acc_right', float('nan')):.2f}")
    from tandem.viz.curves import plot_scheduler_curve

    plot_scheduler_curve(
        out / "metrics.csv", out / "training_curve.png", title=f"scheduler {out.name}: behaviour cloning"
    )
    return out


class TrainingError(ValueError):
    """Training cannot go on from these settings (the loss diverged): what was saved stays."""


RESUME_FIXED = ("seed", "val_fraction")
"""``--train`` settings a resume must keep: they draw the split into training and validation
decisions. The others (epochs, learning rate, weight decay, batch size) may change."""


def _load_resume(
    out: Path,
    model: SchedulerModel,
    opt,
    cfg: SchedulerConfig,
    obs_dim: int,
    tc: TrainConfig,
    data: list[dict],
    rng: np.random.Generator,
):
    """Load a run's weights, optimiser state and random streams into ``model`` / ``opt`` /
    ``rng`` and torch's for ``--resume``; returns (the epoch it reached, obs mean, obs std,
    whether the streams were restored: False for a run saved before they were). A
    :class:`CheckpointError` names the file that is corrupt, or the settings that differ from
    the run's own: the model's, ``RESUME_FIXED`` of ``tc``, and the demo files (``data``: their
    descriptions, in order)."""

    lr, weight_decay = opt.param_groups[0]["lr"], opt.param_groups[0]["weight_decay"]

    where = f"cannot resume {str(out)!r}"
    try:
        saved = json.loads((out / "config.json").read_text())
        norm = json.loads((out / "normalization.json").read_text())
        mean, std = np.asarray(norm["mean"], np.float32), np.asarray(norm["std"], np.float32)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{where}: its config.json or normalization.json is unreadable ({e})") from None
    changed = {k: (v, getattr(cfg, k)) for k, v in saved.get("model", {}).items() if getattr(cfg, k, v) != v}
    said = [f"--model.{k.replace('_', '-')} {new} (the run: {old})" for k, (old, new) in changed.items()]
    run_train = saved.get("train", {})
    said += [
        f"--train.{k.replace('_', '-')} {getattr(tc, k)} (the run: {run_train[k]})"
        for k in RESUME_FIXED
        if k in run_train and run_train[k] != getattr(tc, k)
    ]

    def content(desc: list[dict], keys: set[str]) -> list[dict]:  # a file's path may be spelt another way
        return [{k: v for k, v in f.items() if k in keys} for f in desc]

    now_data = json.loads(json.dumps(data))
    # the keys both record (a run made before a key was described has none of it)
    keys = {k for f in now_data for k in f} & {k for f in saved.get("data", []) if isinstance(f, dict) for k in f}
    keys.discard("file")
    if "data" in saved and (
        len(now_data) != len(saved["data"]) or content(now_data, keys) != content(saved["data"], keys)
    ):
        now = [(f["file"], f["demos"]) for f in data]
        run = [(f.get("file"), f.get("demos")) for f in saved["data"]]
        said.append(f"--data (files, demos) {now} (the run: {run})")
    if said:
        raise CheckpointError(f"{where}: {'; '.join(said)}; resume with the run's settings or train into a new --out")
    if mean.shape != (obs_dim,) or std.shape != (obs_dim,):
        raise CheckpointError(f"{where}: normalization.json has {mean.size} observation entries, the demos {obs_dim}")
    check_normalization(mean, std, where)
    # The weights' header must describe the files beside them, as for a load: a resume from a
    # stale or edited normalization.json would otherwise train on it and re-stamp it.
    tensors, header = checkpoint.read(out / "model.safetensors")
    checkpoint.check(out / "model.safetensors", header, scheduler_header(saved, norm, tensors, where))
    try:
        model.load_state_dict(tensors)
    except RuntimeError as e:
        raise CheckpointError(f"{where}: model.safetensors is corrupt or of another model ({e})") from None
    try:
        state = torch.load(out / "resume" / "state.pt", weights_only=True)
        opt.load_state_dict(state["optimizer"])
        epoch = int(state["epoch"])
        streams = "numpy_rng" in state
        if streams:  # where the run's next epoch would have drawn from
            rng.bit_generator.state = state["numpy_rng"]
            torch.set_rng_state(state["torch_rng"])
    except (OSError, RuntimeError, ValueError, TypeError, KeyError, EOFError, pickle.UnpicklingError) as e:
        raise CheckpointError(f"{where}: resume/state.pt is corrupt ({type(e).__name__})") from None
    for group in opt.param_groups:  # this command's --train.lr and --train.weight-decay, not the saved ones
        group["lr"], group["weight_decay"] = lr, weight_decay
    return epoch, mean, std, streams


def _save(model, opt, epoch: int, out: Path, row: dict, files: dict[str, str], rng: np.random.Generator) -> None:
    """The run's ``files`` (config.json and normalization.json, as text), the weights with the
    header that describes them (it hashes what a loader reads back: the files' parsed JSON),
    optimiser state with the random streams (numpy's shuffles, torch's dropout) where the next
    epoch starts, and the epoch's metrics row."""
    for name, text in files.items():
        atomic_write_text(out / name, text)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    described = (json.loads(files["config.json"]), json.loads(files["normalization.json"]))
    checkpoint.write(out / "model.safetensors", state, scheduler_header(*described, state, str(out)))
    resume = {
        "optimizer": opt.state_dict(),
        "epoch": epoch,
        "numpy_rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
    }
    atomic_write(out / "resume" / "state.pt", lambda p: torch.save(resume, p))
    path = out / "metrics.csv"
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
