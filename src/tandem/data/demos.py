"""Demonstration datasets: expert episodes in an HDF5 file with a robomimic-like layout.

Layout (``format="tandem-demos"``, ``version=1``)::

    /                       attrs: format, version, json_attrs, and the generation metadata
                            (env_config, skill_checkpoints, mode, n_objects, seed, code_version,
                            window, task_obs_dim, omega_dim, skills, low_level_hz, layouts); dicts
                            and lists are JSON strings, and ``json_attrs`` lists which attrs those
                            are. ``layouts`` (the layout distribution) may be absent from files
                            written before distributions were named: they hold the default one
    /data                   attrs: total (demos), attempts (episodes tried, failures included)
    /data/demo_<i>          i = 0 .. total-1
        obs_history         float32 [n_dec, W, D]   task-observation window at each decision
        free                bool    [n_dec, 2]      arms that took a new choice
        skill               int16   [n_dec, 2]      skill id per arm (``registry.skills()``)
        obj                 int16   [n_dec, 2]      object id per arm
        omega               float32 [n_dec, 2, O]      skill parameters per arm
        decision_step       int32   [n_dec]         policy step of each decision
        low_level_obs       float32 [T, D]          dense task observations (T may be 0)
        attrs: success, cp, ed (s), layout_index, schedule (JSON: per arm, its segments),
               complete (written last: a group without it was cut off mid-write)

:class:`DemoWriter` appends batches (opening and closing the file each time, so an interruption
loses at most the batch in flight), :class:`DemoDataset` validates and reads, :func:`inspect`
summarises a file as a JSON-serialisable dict.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tandem.skills import registry
from tandem.task.contracts import EpisodeResult, Segment, schedule_from_json
from tandem.task.layouts import LAYOUTS
from tandem.util import atomic_write, file_sha256

FORMAT = "tandem-demos"
VERSION = 1
MODES = ("parallel", "sequential", "single-arm")

META_KEYS = (
    "env_config",
    "skill_checkpoints",
    "mode",
    "n_objects",
    "seed",
    "code_version",
    "window",
    "task_obs_dim",
    "omega_dim",
    "skills",
    "low_level_hz",
)
"""Metadata a writer must be given."""
MATCH_KEYS = (
    "format",
    "version",
    "mode",
    "n_objects",
    "window",
    "task_obs_dim",
    "omega_dim",
    "skills",
    "skill_checkpoints",
    "layouts",
    "seed",
    "low_level_hz",
)
"""Attrs that must agree between an existing file and a writer appending to it (a resumed run
with another seed would draw another layout stream under the file's seed)."""


def _default_layouts(meta: dict[str, Any]) -> str:
    """The layout distribution of a file or writer that names none: the default for its object count."""
    n = meta.get("n_objects")
    return LAYOUTS[n][0] if n in LAYOUTS else "default"


DATASETS = {
    # name: (dtype written, accepted dtype kinds, trailing shape from meta: W, D, 2, omega_dim)
    "obs_history": (np.float32, "f", ("window", "task_obs_dim")),
    "free": (np.bool_, "b", (2,)),
    "skill": (np.int16, "iu", (2,)),
    "obj": (np.int16, "iu", (2,)),
    "omega": (np.float32, "f", (2, "omega_dim")),
    "decision_step": (np.int32, "iu", ()),
    "low_level_obs": (np.float32, "f", ("task_obs_dim",)),
}
DEMO_ATTRS = ("success", "cp", "ed", "layout_index", "schedule", "complete")
ARMS = ("left", "right")
_DEMO_RE = re.compile(r"demo_(\d+)$")


class DatasetError(ValueError):
    """A demonstration file is unreadable, malformed, or does not match what was asked for."""


def policy_sha256(path: str | os.PathLike) -> str:
    """sha256 hex digest of a file (a skill directory means its ``policy.safetensors``)."""
    path = Path(path)
    if path.is_dir():
        path = path / "policy.safetensors"
    if not path.is_file():
        raise DatasetError(f"cannot hash {str(path)!r}: not a file")
    return file_sha256(path)


# ----------------------------------------------------------------------------- attrs helpers
def _py(v: Any) -> Any:
    """An h5py attr value as a plain Python value."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _normalise(v: Any) -> Any:
    """A metadata value as it reads back from a file (tuples become lists, numpy becomes Python)."""
    if isinstance(v, np.generic | np.ndarray):
        v = _py(v)
    if isinstance(v, dict | list | tuple):
        return json.loads(json.dumps(v, default=_py))
    return v


def _read_meta(f: h5py.File) -> dict[str, Any]:
    json_keys = set(json.loads(f.attrs["json_attrs"])) if "json_attrs" in f.attrs else set()
    meta = {}
    for k, v in f.attrs.items():
        if k == "json_attrs":
            continue
        v = _py(v)
        meta[k] = json.loads(v) if k in json_keys and isinstance(v, str) else v
    return meta


def _write_meta(f: h5py.File, meta: dict[str, Any]) -> None:
    json_keys = []
    for k, v in meta.items():
        v = _normalise(v)
        if isinstance(v, dict | list) or v is None:
            f.attrs[k] = json.dumps(v, sort_keys=True)
            json_keys.append(k)
        else:
            f.attrs[k] = v
    f.attrs["json_attrs"] = json.dumps(sorted(json_keys))


def _check_meta(meta: dict[str, Any]) -> dict[str, Any]:
    """Validate a writer's metadata; returns it normalised, with format and version added."""

    def bad(key: str, accepted: str) -> DatasetError:
        return DatasetError(f"demo metadata {key!r} = {meta.get(key)!r} is invalid: accepted {accepted}")

    if not isinstance(meta, dict):
        raise DatasetError(f"demo metadata must be a dict, got {type(meta).__name__}")
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise DatasetError(f"demo metadata is missing {missing}: required {list(META_KEYS)}")
    if meta["mode"] not in MODES:
        raise bad("mode", f"one of {list(MODES)}")
    for k in ("n_objects", "window", "task_obs_dim", "omega_dim"):
        if not isinstance(meta[k], int | np.integer) or isinstance(meta[k], bool) or meta[k] < 1:
            raise bad(k, "an int >= 1")
    if not isinstance(meta["seed"], int | np.integer) or isinstance(meta["seed"], bool):
        raise bad("seed", "an int")
    if not isinstance(meta["code_version"], str):
        raise bad("code_version", "a str")
    if not isinstance(meta["low_level_hz"], int | float | np.number) or meta["low_level_hz"] < 0:
        raise bad("low_level_hz", "a float >= 0 (0: no low-level observations)")
    skills = meta["skills"]
    if not isinstance(skills, list | tuple) or not skills or not all(isinstance(s, str) for s in skills):
        raise bad("skills", "a non-empty list of skill names")
    if not isinstance(meta["env_config"], dict):
        raise bad("env_config", "a dict (the resolved EnvConfig as JSON)")
    ckpt = meta["skill_checkpoints"]
    if not isinstance(ckpt, dict) or not all(isinstance(v, str) for v in ckpt.values()):
        raise bad("skill_checkpoints", "a dict of skill name -> sha256 hex of its policy.safetensors")
    if "format" in meta or "version" in meta or "json_attrs" in meta:
        raise DatasetError("demo metadata must not set 'format', 'version' or 'json_attrs' (the writer does)")
    layouts = meta.get("layouts", _default_layouts(meta))
    if meta["n_objects"] in LAYOUTS and layouts not in LAYOUTS[meta["n_objects"]]:
        raise bad("layouts", f"one of {list(LAYOUTS[meta['n_objects']])} for {meta['n_objects']} object(s)")
    out = {"format": FORMAT, "version": VERSION}
    out.update({k: _normalise(v) for k, v in meta.items()})
    out["layouts"] = layouts
    out["low_level_hz"] = float(out["low_level_hz"])
    return out


def _open(path: Path, mode: str) -> h5py.File:
    if not path.exists():
        raise DatasetError(f"demo file {str(path)!r} does not exist")
    if path.is_dir():
        raise DatasetError(f"demo file {str(path)!r} is a folder: accepted an HDF5 file of `tandem gen-demos`")
    if not h5py.is_hdf5(path):
        raise DatasetError(f"demo file {str(path)!r} is not an HDF5 file or is corrupt")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        raise DatasetError(f"demo file {str(path)!r} cannot be opened (corrupt, or locked by a writer?): {e}") from None


def _check_format(path: Path, f: h5py.File) -> None:
    fmt = _py(f.attrs.get("format"))
    if fmt != FORMAT:
        raise DatasetError(f"demo file {str(path)!r}: attribute 'format' = {fmt!r}, expected {FORMAT!r}")
    ver = _py(f.attrs.get("version"))
    if ver != VERSION:
        raise DatasetError(f"demo file {str(path)!r}: attribute 'version' = {ver!r}, accepted {VERSION!r}")
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise DatasetError(f"demo file {str(path)!r}: group 'data' is missing")


def _demo_index(name: str) -> int | None:
    m = _DEMO_RE.match(name)
    return int(m.group(1)) if m else None


# ----------------------------------------------------------------------------- writing
@contextmanager
def no_empty_file_left(path: str | os.PathLike) -> Iterator[None]:
    """Around a command that creates demo file ``path``: if it fails before the file holds an
    episode (a corrupt checkpoint, a bad setting found late), the empty file it made goes
    again, so that its metadata (seed, driver) does not refuse the corrected command. A file
    that was there before, or holds anything, stays."""
    path = Path(path)
    existed = path.exists()
    try:
        yield
    except BaseException:
        if not existed and path.is_file():
            try:
                with h5py.File(path, "r") as f:
                    empty = int(_py(f["data"].attrs.get("attempts", 0))) == 0 and not len(f["data"])
            except (OSError, KeyError):
                empty = False
            if empty:
                path.unlink()
        raise


class DemoWriter:
    """Creates a demo file, or opens one for appending; each :meth:`append` opens, writes, flushes, closes."""

    def __init__(self, path: str | os.PathLike, meta: dict[str, Any]):
        self.path = Path(path)
        self.meta = _check_meta(meta)
        if self.path.exists():
            self._total, self._attempts, self._next_layout = self._reopen()
        else:
            self._create()
            self._total, self._attempts, self._next_layout = 0, 0, 0

    def _create(self) -> None:
        """A new empty file, written beside the target and renamed into place (never half-made)."""

        def create(tmp: Path) -> None:
            with h5py.File(tmp, "w") as f:
                _write_meta(f, self.meta)
                data = f.create_group("data")
                data.attrs["total"] = 0
                data.attrs["attempts"] = 0

        atomic_write(self.path, create)

    def _reopen(self) -> tuple[int, int, int]:
        """Check an existing file matches ``meta``, drop cut-off demos, renumber; (total, attempts, next layout)."""
        with _open(self.path, "r+") as f:
            _check_format(self.path, f)
            have = _read_meta(f)
            have.setdefault("layouts", _default_layouts(have))
            for k in MATCH_KEYS:
                if k not in have:
                    raise DatasetError(f"demo file {str(self.path)!r}: attribute {k!r} is missing")
                if have[k] != self.meta[k]:
                    raise DatasetError(
                        f"demo file {str(self.path)!r}: attribute {k!r} = {have[k]!r} in the file, "
                        f"but {self.meta[k]!r} was requested"
                    )
            data = f["data"]
            complete = []
            for name in list(data.keys()):
                i = _demo_index(name)
                if i is None:
                    continue
                if bool(_py(data[name].attrs.get("complete", False))):
                    complete.append(i)
                else:
                    del data[name]
            complete.sort()
            for k, i in enumerate(complete):
                if k != i:
                    data.move(f"demo_{i}", f"demo_{k}")
            total = len(complete)
            # An append cut off after some demos but before it added its attempts: count them at least.
            attempts = max(int(_py(data.attrs.get("attempts", 0))), total)
            data.attrs["total"] = total
            data.attrs["attempts"] = attempts
            layouts = [int(_py(data[f"demo_{k}"].attrs.get("layout_index", -1))) for k in range(total)]
            # Files written before ``next_layout`` was stored: one past the last layout kept.
            next_layout = max(int(_py(data.attrs.get("next_layout", 0))), max(layouts, default=-1) + 1)
            f.flush()
        return total, attempts, next_layout

    @property
    def total(self) -> int:
        """Demos in the file."""
        return self._total

    @property
    def attempts(self) -> int:
        """Episodes tried so far, failures included."""
        return self._attempts

    @property
    def next_layout_index(self) -> int:
        """One past the last layout whose episode is accounted for (kept, or counted in
        ``attempts``; 0 if none): where a resumed run continues. Files written before it was
        stored (``data.next_layout``) give one past the largest layout index they keep."""
        return self._next_layout

    def append(
        self,
        results: Sequence[EpisodeResult],
        layout_indices: Sequence[int],
        attempts: int,
        next_layout: int | None = None,
    ) -> int:
        """Write (already filtered) episodes and add ``attempts`` tried episodes; ``next_layout``:
        one past the last layout these attempts cover (default: one past the last kept one).
        Returns the new total."""
        if len(results) != len(layout_indices):
            raise DatasetError(f"need one layout index per result: got {len(layout_indices)} for {len(results)}")
        if not isinstance(attempts, int | np.integer) or attempts < len(results):
            raise DatasetError(f"attempts = {attempts!r} is invalid: accepted an int >= {len(results)} (the results)")
        demos = [self._arrays(r, j) for j, r in enumerate(results)]  # validate all before writing any
        with _open(self.path, "r+") as f:
            data = f["data"]
            for (arrays, attrs), layout in zip(demos, layout_indices, strict=True):
                name = f"demo_{self._total}"
                if name in data:  # stale leftover (cannot happen after _reopen unless the file changed)
                    del data[name]
                g = data.create_group(name)
                for k, v in arrays.items():
                    g.create_dataset(k, data=v)
                for k, v in attrs.items():
                    g.attrs[k] = v
                g.attrs["layout_index"] = int(layout)
                g.attrs["complete"] = True  # last: marks the group whole
                self._total += 1
                data.attrs["total"] = self._total
                self._next_layout = max(self._next_layout, int(layout) + 1)
            self._attempts += int(attempts)
            data.attrs["attempts"] = self._attempts
            if next_layout is not None:
                self._next_layout = max(self._next_layout, int(next_layout))
            data.attrs["next_layout"] = self._next_layout
            f.flush()
        return self._total

    def _arrays(self, r: EpisodeResult, j: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """One episode's datasets and attrs, shape-checked against the file's metadata."""
        W, D, O = self.meta["window"], self.meta["task_obs_dim"], self.meta["omega_dim"]
        n = len(r.decisions)
        arrays = {
            "obs_history": np.zeros((n, W, D), np.float32),
            "free": np.zeros((n, 2), np.bool_),
            "skill": np.zeros((n, 2), np.int16),
            "obj": np.zeros((n, 2), np.int16),
            "omega": np.zeros((n, 2, O), np.float32),
            "decision_step": np.zeros(n, np.int32),
        }
        expect = {"history": (W, D), "free": (2,), "skill": (2,), "obj": (2,), "omega": (2, O)}
        for t, d in enumerate(r.decisions):
            for key, shape in expect.items():
                if key not in d:
                    raise DatasetError(f"result {j} decision {t}: key {key!r} is missing")
                got = np.shape(d[key])
                if got != shape:
                    raise DatasetError(f"result {j} decision {t}: {key!r} has shape {got}, expected {shape}")
            arrays["obs_history"][t] = d["history"]
            arrays["free"][t] = d["free"]
            arrays["skill"][t] = d["skill"]
            arrays["obj"][t] = d["obj"]
            arrays["omega"][t] = d["omega"]
            arrays["decision_step"][t] = d["step"]
        low = np.zeros((0, D), np.float32) if r.low_level is None else np.asarray(r.low_level, np.float32)
        if low.ndim != 2 or low.shape[1] != D:
            raise DatasetError(f"result {j}: low_level has shape {low.shape}, expected (T, {D})")
        arrays["low_level_obs"] = low
        if len(r.schedule) != 2:
            raise DatasetError(f"result {j}: schedule has {len(r.schedule)} lanes, expected 2 (left, right)")
        schedule = [
            [dataclasses.asdict(s) if dataclasses.is_dataclass(s) else dict(s) for s in lane] for lane in r.schedule
        ]
        attrs = {
            "success": bool(r.success),
            "cp": float(r.cp),
            "ed": float(r.ed),
            "schedule": json.dumps(schedule),
        }
        return arrays, attrs


# ----------------------------------------------------------------------------- reading
class DemoDataset:
    """A validated, read-only demo file; arrays are read on demand."""

    def __init__(self, path: str | os.PathLike, expect: dict[str, Any] | None = None):
        self.path = Path(path)
        with _open(self.path, "r") as f:
            _check_format(self.path, f)
            self._meta = _read_meta(f)
            missing = [k for k in META_KEYS if k not in self._meta]
            if missing:
                raise DatasetError(f"demo file {str(self.path)!r}: attributes {missing} are missing")
            self._meta.setdefault("layouts", _default_layouts(self._meta))
            data = f["data"]
            for k in ("total", "attempts"):
                if k not in data.attrs:
                    raise DatasetError(f"demo file {str(self.path)!r}: attribute 'data.{k}' is missing")
            self._total = int(_py(data.attrs["total"]))
            self._attempts = int(_py(data.attrs["attempts"]))
            self._n_dec = [self._check_demo(data, i) for i in range(self._total)]
        for k, v in (expect or {}).items():
            if k not in self._meta:
                raise DatasetError(f"demo file {str(self.path)!r}: expected attribute {k!r} = {v!r}, file has none")
            if self._meta[k] != _normalise(v):
                raise DatasetError(
                    f"demo file {str(self.path)!r}: attribute {k!r} = {self._meta[k]!r} in the file, expected {v!r}"
                )

    def _check_demo(self, data: h5py.Group, i: int) -> int:
        """Validate ``demo_i``; returns its number of decisions."""
        where = f"demo file {str(self.path)!r}: demo_{i}"
        name = f"demo_{i}"
        if name not in data:
            raise DatasetError(f"{where} is missing (data.total = {self._total})")
        g = data[name]
        if not bool(_py(g.attrs.get("complete", False))):
            raise DatasetError(f"{where} is incomplete (no 'complete' attr: an interrupted write)")
        for a in DEMO_ATTRS:
            if a not in g.attrs:
                raise DatasetError(f"{where}: attribute {a!r} is missing")
        lengths = {}
        for k, (_, kinds, trailing) in DATASETS.items():
            if k not in g or not isinstance(g[k], h5py.Dataset):
                raise DatasetError(f"{where}: dataset {k!r} is missing")
            ds = g[k]
            if ds.dtype.kind not in kinds:
                raise DatasetError(f"{where}: dataset {k!r} has dtype {ds.dtype}, expected kind {kinds!r}")
            shape = tuple(self._meta[t] if isinstance(t, str) else t for t in trailing)
            if ds.ndim != 1 + len(shape) or tuple(ds.shape[1:]) != shape:
                raise DatasetError(
                    f"{where}: dataset {k!r} has shape {ds.shape}, expected (n, {', '.join(map(str, shape))})"
                )
            lengths[k] = ds.shape[0]
        del lengths["low_level_obs"]
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"{where}: decision datasets disagree on the number of decisions: {lengths}")
        return lengths["obs_history"]

    @property
    def meta(self) -> dict[str, Any]:
        """File attributes with JSON strings decoded (format, version, env_config, skills, ...)."""
        return dict(self._meta)

    @property
    def total(self) -> int:
        """Number of demos."""
        return self._total

    @property
    def attempts(self) -> int:
        """Episodes tried to collect them, failures included."""
        return self._attempts

    def __len__(self) -> int:
        return self._total

    @property
    def n_decisions(self) -> list[int]:
        """Decision points per demo."""
        return list(self._n_dec)

    def decisions(self, demos: Sequence[int] | None = None) -> dict[str, np.ndarray]:
        """All decision points of the given demos (default all), stacked over M decisions.

        history float32 [M, W, D], free bool [M, 2], skill int64 [M, 2], obj int64 [M, 2],
        omega float32 [M, 2, O], step int64 [M], demo int64 [M] (the demo index).
        """
        idx = range(self._total) if demos is None else [self._index(i) for i in demos]
        cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("history", "free", "skill", "obj", "omega", "step", "demo")
        }
        with _open(self.path, "r") as f:
            data = f["data"]
            for i in idx:
                g = data[f"demo_{i}"]
                cols["history"].append(g["obs_history"][()])
                cols["free"].append(g["free"][()])
                cols["skill"].append(g["skill"][()])
                cols["obj"].append(g["obj"][()])
                cols["omega"].append(g["omega"][()])
                cols["step"].append(g["decision_step"][()])
                cols["demo"].append(np.full(self._n_dec[i], i))
        W, D, O = self._meta["window"], self._meta["task_obs_dim"], self._meta["omega_dim"]
        empty = {"history": (0, W, D), "free": (0, 2), "skill": (0, 2), "obj": (0, 2), "omega": (0, 2, O)}
        dtypes = {"history": np.float32, "free": np.bool_, "skill": np.int64, "obj": np.int64, "omega": np.float32}
        out = {}
        for k, parts in cols.items():
            dt = dtypes.get(k, np.int64)
            out[k] = np.concatenate(parts).astype(dt, copy=False) if parts else np.zeros(empty.get(k, (0,)), dt)
        self._check_values(out)
        return out

    def _check_values(self, d: dict[str, np.ndarray]) -> None:
        """Labels within the file's vocabulary and object count, observations and omegas finite:
        a :class:`DatasetError` names the demo, the dataset and the value."""
        n_skills, n_objects = len(self._meta["skills"]), int(self._meta["n_objects"])
        checks = [
            ("skill", (d["skill"] < 0) | (d["skill"] >= n_skills), f"accepted 0..{n_skills - 1} (the file's skills)"),
            ("obj", (d["obj"] < 0) | (d["obj"] >= n_objects), f"accepted 0..{n_objects - 1} (n_objects {n_objects})"),
            ("obs_history", ~np.isfinite(d["history"]), "accepted finite values"),
            ("omega", ~np.isfinite(d["omega"]), "accepted finite values"),
        ]
        for name, bad, accepted in checks:
            if bad.any():
                row = int(np.flatnonzero(bad.reshape(len(bad), -1).any(1))[0])
                key = {"obs_history": "history"}.get(name, name)
                value = d[key][row][bad[row]].flat[0].item()
                raise DatasetError(
                    f"demo file {str(self.path)!r}: demo_{int(d['demo'][row])} dataset {name!r} holds {value!r} "
                    f"at decision {int(row - np.flatnonzero(d['demo'] == d['demo'][row])[0])}: {accepted}"
                )

    def episode(self, i: int) -> dict[str, Any]:
        """One demo: its arrays (history, free, skill, obj, omega, step, low_level) and attrs (schedule as Segments)."""
        i = self._index(i)
        with _open(self.path, "r") as f:
            g = f["data"][f"demo_{i}"]
            out: dict[str, Any] = {
                "history": g["obs_history"][()],
                "free": g["free"][()],
                "skill": g["skill"][()].astype(np.int64),
                "obj": g["obj"][()].astype(np.int64),
                "omega": g["omega"][()],
                "step": g["decision_step"][()].astype(np.int64),
                "low_level": g["low_level_obs"][()],
            }
            out.update(_episode_attrs(g, self.path))
        return out

    def _index(self, i: int) -> int:
        if not 0 <= int(i) < self._total:
            raise IndexError(f"demo index {i!r} out of range: the file has {self._total} demos")
        return int(i)


def _decode_schedule(text: str, where: str, path: Path) -> list[list[Segment]]:
    try:
        lanes = json.loads(text)
        return schedule_from_json(lanes)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"demo file {str(path)!r}: {where} has a malformed schedule ({e})") from None


# ----------------------------------------------------------------------------- summary
def _is_bimanual(name: str) -> bool:
    return registry.entry(name).bimanual if name in registry.skills() else name.startswith("bi_")


def _division(schedule: list[list[Segment]], duration: float) -> dict[str, float]:
    """Seconds of [0, duration] spent parallel, bimanual, sequential and idle (see :func:`inspect`)."""
    times = {0.0, duration}
    for lane in schedule:
        for s in lane:
            times.update(min(max(t, 0.0), duration) for t in (s.start, s.end))
    times = sorted(times)
    out = dict.fromkeys(("parallel", "bimanual", "sequential", "idle"), 0.0)
    for a, b in zip(times[:-1], times[1:], strict=True):
        mid = 0.5 * (a + b)
        names = []
        for lane in schedule:
            running = [s.skill for s in lane if s.start <= mid < s.end]
            names.append(running[0] if running else None)
        if any(n is not None and _is_bimanual(n) for n in names):
            key = "bimanual"
        else:
            active = sum(n is not None and n != "wait" for n in names)
            key = ("idle", "sequential", "parallel")[active]
        out[key] += b - a
    return out


def inspect(path: str | os.PathLike) -> dict[str, Any]:
    """A JSON-serialisable summary of a demo file: counts, skill usage and division of labour.

    Division of labour is pooled over all demos' episode time (each demo from 0 to its ED):
    ``parallel`` both arms run non-wait single-arm skills, ``bimanual`` a bimanual skill runs,
    ``sequential`` exactly one arm runs a single-arm skill while the other waits (or has nothing),
    ``idle`` neither runs one. ``mean_segments`` counts non-wait skill runs (a bimanual run once).
    """
    ds = DemoDataset(path)
    ds.decisions()  # reads every array: labels out of range or non-finite values are refused
    meta = ds.meta
    names = list(dict.fromkeys(list(meta["skills"]) + list(registry.skills())))
    usage = {arm: dict.fromkeys(names, 0) for arm in ARMS}
    push_by_arm = dict.fromkeys(ARMS, 0)
    time = dict.fromkeys(("parallel", "bimanual", "sequential", "idle"), 0.0)
    eds, cps, segs, ok = [], [], [], 0
    with _open(ds.path, "r") as f:
        eps = [_episode_attrs(f["data"][f"demo_{i}"], ds.path) for i in range(ds.total)]
    for ep in eps:
        sched = ep["schedule"]
        eds.append(ep["ed"])
        cps.append(ep["cp"])
        ok += ep["success"]
        n = 0
        for a, lane in enumerate(sched[:2]):
            for s in lane:
                usage[ARMS[a]][s.skill] = usage[ARMS[a]].get(s.skill, 0) + 1
                if s.skill == "push":
                    push_by_arm[ARMS[a]] += 1
                if s.skill != "wait" and (a == 0 or not _is_bimanual(s.skill)):
                    n += 1
        segs.append(n)
        duration = ep["ed"] if ep["ed"] > 0 else max((s.end for lane in sched for s in lane), default=0.0)
        for k, v in _division(sched, duration).items():
            time[k] += v
    total_time = sum(time.values())
    return {
        "path": str(ds.path),
        "mode": meta["mode"],
        "n_objects": meta["n_objects"],
        "layouts": meta["layouts"],
        "demos": ds.total,
        "attempts": ds.attempts,
        "success_rate": ds.total / ds.attempts if ds.attempts else None,
        "demo_success_fraction": ok / ds.total if ds.total else None,
        "decisions": int(sum(ds.n_decisions)),
        "skill_usage": usage,
        "push_by_arm": push_by_arm,
        "time_fraction": {k: (v / total_time if total_time > 0 else 0.0) for k, v in time.items()},
        "episode_time_s": total_time,
        "mean_ed": float(np.mean(eds)) if eds else None,
        "mean_cp": float(np.mean(cps)) if cps else None,
        "mean_segments": float(np.mean(segs)) if segs else None,
    }


def _episode_attrs(g: h5py.Group, path: Path) -> dict[str, Any]:
    """A demo group's attrs only (no arrays), schedule decoded."""
    return {
        "success": bool(_py(g.attrs["success"])),
        "cp": float(_py(g.attrs["cp"])),
        "ed": float(_py(g.attrs["ed"])),
        "layout_index": int(_py(g.attrs["layout_index"])),
        "schedule": _decode_schedule(_py(g.attrs["schedule"]), g.name.rsplit("/", 1)[-1], path),
    }
