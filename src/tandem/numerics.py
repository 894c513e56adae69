"""Pinned numeric code paths, so that a seeded run gives the same floats on other x86 CPUs.

torch and numpy pick kernels by the CPU they run on, and their results differ in the last
bits from one kernel to another; in a contact-rich rollout those bits grow until an episode
ends differently. Measured with ``scripts/repro_probe.py`` (docs/reproducibility.md): with
the CPU's native kernels, emulating an AVX2 CPU on this AVX-512 one changed 1-2 of 20
two-object episodes for each of MKL's matmuls, torch's elementwise kernels and numpy's
arctan2 / exp / log. These settings make every x86 CPU with AVX2 run the same kernels:

    MKL_CBWR=COMPATIBLE        MKL (torch's matmuls): the SSE2 branch, on Intel and AMD alike
                               (the AVX2 branch is only guaranteed on Intel CPUs)
    ATEN_CPU_CAPABILITY=avx2   torch's vectorised elementwise, softmax and norm kernels: AVX2
                               also on AVX-512 CPUs
    NPY_DISABLE_CPU_FEATURES   numpy's AVX-512 dispatch (its arctan2, exp, log): off, so AVX-512
                               CPUs run the AVX2 loops every AVX2 CPU runs

oneDNN, which torch uses for some float32 matmuls (a linear layer on a few rows), ignores
``MKL_CBWR`` and picks its kernels by the CPU: evaluation inference runs without it
(:func:`no_onednn`, in ``tandem.skills.policy.row_by_row``). Found on an AMD EPYC (AVX2, no
AVX-512), where ours' and sequential's episodes differed from the ones made on the Intel
AVX-512 machine while the expert's and hrl's came out identical.

The three pins are environment variables, read when numpy is imported and when torch first computes,
so :func:`pin` runs from ``tandem/__init__.py`` before tandem imports either; a value already
set in the environment wins, and ``TANDEM_NATIVE_NUMERICS=1`` keeps every library's native
kernels (faster, reproducible on one machine only). The training commands give torch its
native kernels back (:func:`release_torch`): pinned, a PPO update took about 2.8 times as long
and a short ``train-skill`` about a third more CPU time, while evaluation cost at most a
sixth more. What stays machine-dependent: the C math
library (glibc's sin, cos, atan2, exp pick an FMA variant at load time, used by MuJoCo, numpy
and numba alike) and the library versions themselves.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import metadata

OPT_OUT = "TANDEM_NATIVE_NUMERICS"
NUMPY_AVX512 = {
    # numpy >= 2.4 groups its x86 dispatch targets by micro-architecture level
    "new": "X86_V4 AVX512_ICL AVX512_SPR",
    "old": "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR",
}


def _numpy_avx512() -> str:
    """numpy's names for its AVX-512 dispatch targets (read from its version, not by importing it)."""
    try:
        major, minor = (int(p) for p in metadata.version("numpy").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return NUMPY_AVX512["new"]
    return NUMPY_AVX512["new" if (major, minor) >= (2, 4) else "old"]


def pins() -> dict[str, str]:
    """The environment settings :func:`pin` applies (empty when opted out)."""
    if os.environ.get(OPT_OUT, "") not in ("", "0"):
        return {}
    return {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2", "NPY_DISABLE_CPU_FEATURES": _numpy_avx512()}


TORCH_KEYS = ("MKL_CBWR", "ATEN_CPU_CAPABILITY")
MARK = "TANDEM_PINNED"
"""Lists the keys tandem set (not the user), so a child process (``tandem reproduce`` runs
each step as one) still knows which it may release."""
_set_here: dict[str, str] = {}


def pin() -> dict[str, str]:
    """Set the pins that are not already set; returns what is now in effect for each key."""
    ours = {k for k in os.environ.get(MARK, "").split(",") if k}
    applied = {}
    for key, value in pins().items():
        if key not in os.environ:
            os.environ[key] = value
            ours.add(key)
        if key in ours and os.environ[key] == value:
            _set_here[key] = value
        applied[key] = os.environ[key]
    if _set_here:
        os.environ[MARK] = ",".join(sorted(_set_here))
    # numpy warns at import that a CPU without AVX-512 cannot disable it: true, and harmless.
    warnings.filterwarnings("ignore", message=r".*You cannot disable CPU features", category=RuntimeWarning)
    return applied


def release_torch() -> None:
    """Undo tandem's torch pins (MKL and ATen; numpy's stay), before torch first computes.

    For training, where pinned kernels cost the most; values the user set stay."""
    for key in TORCH_KEYS:
        if key in _set_here and os.environ.get(key) == _set_here.pop(key):
            del os.environ[key]
    if _set_here:
        os.environ[MARK] = ",".join(sorted(_set_here))
    else:
        os.environ.pop(MARK, None)


def onednn_in_inference() -> bool:
    """Whether evaluation inference may use oneDNN: only where MKL is not pinned (:func:`no_onednn`)."""
    return os.environ.get("MKL_CBWR") is None


@contextmanager
def no_onednn() -> Iterator[None]:
    """Inference without oneDNN while MKL is pinned (``MKL_CBWR`` set), with it otherwise.

    torch runs some float32 matmuls (a linear layer on a few rows, say) through oneDNN, whose
    JIT kernels pick their instruction set by the CPU and ignore ``MKL_CBWR``: on this AMD
    (AVX2) CPU, ``ONEDNN_MAX_CPU_ISA=SSE41`` changed the scheduler's decision tables, so an
    AVX-512 CPU computes other last bits, and ours' and sequential's episodes differed from
    the ones committed from an Intel AVX-512 CPU. Without oneDNN those matmuls run in MKL,
    whose pinned branch is the same on every x86 CPU (and no slower here: the slot scheduler's
    decision 2.4 against 2.5 ms)."""
    import torch

    if onednn_in_inference():
        yield
        return
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def _cpuinfo(key: str) -> str | None:
    """The value of the first ``key`` line of ``/proc/cpuinfo`` (None where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(key):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``)."""
    import platform

    return _cpuinfo("model name") or platform.processor() or platform.machine()


def _cpu_flags(wanted: tuple[str, ...] = ("avx2", "fma", "avx512f")) -> list[str]:
    """Which of ``wanted`` the CPU has (``/proc/cpuinfo``; empty where it cannot be read)."""
    have = set((_cpuinfo("flags") or "").split())
    return [w for w in wanted if w in have]


VERSIONED = ("numpy", "torch", "mujoco", "numba", "llvmlite", "stable-baselines3")
"""The packages whose versions decide an evaluation's floats (docs/reproducibility.md)."""


def environment() -> dict[str, object]:
    """What decides a seeded evaluation's floats besides the code: the CPU (model and the
    instruction sets the kernels dispatch on), glibc, Python, the numeric packages' versions and
    the pins in effect. Recorded beside every evaluation's numbers (`tandem eval --json`,
    `reproduce.json`), so that two runs that differ can be told apart by where they ran."""
    import platform

    versions = {}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    libc, libc_version = platform.libc_ver()
    return {
        "cpu_model": cpu_model(),
        "cpu_flags": _cpu_flags(),
        "glibc": f"{libc}-{libc_version}" if libc else None,
        "python": platform.python_version(),
        "versions": versions,
        "pins": in_effect(),
        "onednn_in_inference": onednn_in_inference(),
    }


def in_effect() -> dict[str, object]:
    """What the running process uses (for run records): the settings, torch's CPU capability,
    and whether numpy's AVX-512 loops are on."""
    import numpy as np
    import torch

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    return {
        **{k: os.environ.get(k) for k in ("MKL_CBWR", "ATEN_CPU_CAPABILITY", "NPY_DISABLE_CPU_FEATURES", OPT_OUT)},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "numpy_avx512_loops": bool(features.get("X86_V4") or features.get("AVX512_SKX")),
        "numpy": np.__version__,
        "torch": torch.__version__,
    }
