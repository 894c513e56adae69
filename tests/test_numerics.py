"""Pinned kernels: importing tandem pins MKL, torch and numpy, and the pins make an emulated
AVX2 CPU compute the same floats as this one (docs/reproducibility.md)."""

import json
import os
import subprocess
import sys

import pytest

PROBE = r"""
import sys, tandem, hashlib, json
import numpy as np, torch
from tandem.numerics import in_effect, release_torch
if "release" in sys.argv[1]:
    release_torch()  # what the training commands do
g = torch.Generator().manual_seed(0)
x, w = torch.randn(100, 46, generator=g), torch.randn(256, 46, generator=g)
rng = np.random.default_rng(0)
a, b = rng.uniform(-3, 3, 4096), rng.uniform(-3, 3, 4096)
h = lambda v: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
print(json.dumps({"matmul": h(torch.nn.functional.linear(x, w).numpy()), "softmax": h(torch.softmax(x, -1).numpy()),
                  "arctan2": h(np.arctan2(a, b)), "exp": h(np.exp(a)), "in_effect": in_effect()}))
"""
PINNED = ("MKL_CBWR", "ATEN_CPU_CAPABILITY", "NPY_DISABLE_CPU_FEATURES", "TANDEM_NATIVE_NUMERICS", "TANDEM_PINNED")
AVX2_CPU = {"MKL_ENABLE_INSTRUCTIONS": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "NPY_DISABLE_CPU_FEATURES": "X86_V4"}
"""An AVX2 CPU, emulated on an AVX-512 one: MKL, torch and numpy limited to AVX2 kernels."""


RUNS = {
    "pinned": {},
    "pinned_avx2": AVX2_CPU,
    "native": {"TANDEM_NATIVE_NUMERICS": "1"},
    "native_avx2": {"TANDEM_NATIVE_NUMERICS": "1", **AVX2_CPU},
    "given": {"MKL_CBWR": "AVX2"},
    "release": {},
    "release_given": {"MKL_CBWR": "AVX2"},
    # a training step that `tandem reproduce` starts: it inherits its parent's pins
    "child_release": {
        "MKL_CBWR": "COMPATIBLE",
        "ATEN_CPU_CAPABILITY": "avx2",
        "TANDEM_PINNED": "ATEN_CPU_CAPABILITY,MKL_CBWR",
    },
}


@pytest.fixture(scope="module")
def runs() -> dict[str, dict]:
    """PROBE in a fresh process under each setting of RUNS (in parallel)."""
    base = {k: v for k, v in os.environ.items() if k not in PINNED and k != "MKL_ENABLE_INSTRUCTIONS"}
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-c", PROBE, name],
            env={**base, **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, env in RUNS.items()
    }
    out = {}
    for name, p in procs.items():
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr
        out[name] = json.loads(stdout)
    return out


def _has_avx512() -> bool:
    try:
        return " avx512f " in open("/proc/cpuinfo").read().replace("\n", " ")
    except OSError:
        return False


def test_import_pins_the_kernels_and_the_environment_wins(runs):
    r = runs["pinned"]["in_effect"]
    assert r["MKL_CBWR"] == "COMPATIBLE" and r["ATEN_CPU_CAPABILITY"] == "avx2"
    assert r["torch_cpu_capability"] in ("AVX2", "DEFAULT") and not r["numpy_avx512_loops"]
    assert runs["given"]["in_effect"]["MKL_CBWR"] == "AVX2"
    native = runs["native"]["in_effect"]
    assert native["MKL_CBWR"] is None and native["ATEN_CPU_CAPABILITY"] is None


def test_training_gets_torchs_native_kernels_back_but_keeps_what_the_user_set(runs):
    released = runs["release"]["in_effect"]
    assert released["MKL_CBWR"] is None and released["ATEN_CPU_CAPABILITY"] is None
    assert released["torch_cpu_capability"] == runs["native"]["in_effect"]["torch_cpu_capability"]
    assert released["NPY_DISABLE_CPU_FEATURES"] is not None  # numpy's pin costs nothing: it stays
    assert runs["release"]["matmul"] == runs["native"]["matmul"]
    assert runs["release_given"]["in_effect"]["MKL_CBWR"] == "AVX2"
    assert runs["child_release"]["in_effect"]["MKL_CBWR"] is None


@pytest.mark.skipif(not _has_avx512(), reason="emulating an AVX2 CPU needs an AVX-512 one")
def test_pinned_kernels_give_an_emulated_avx2_cpu_the_same_floats(runs):
    keys = ("matmul", "softmax", "arctan2", "exp")
    assert {k: runs["pinned"][k] for k in keys} == {k: runs["pinned_avx2"][k] for k in keys}
    # Without the pins the same computation differs (what the pins are for).
    assert [k for k in keys if runs["native"][k] != runs["native_avx2"][k]] == list(keys)


def test_environment_names_what_decides_the_floats():
    import platform

    import numpy as np

    from tandem.numerics import environment

    env = environment()
    assert env["versions"]["numpy"] == np.__version__ and env["versions"]["mujoco"] == "4.0.1"
    assert env["python"] == platform.python_version() and env["cpu_model"]
    assert set(env["cpu_flags"]) <= {"avx2", "fma", "avx512f"}
    assert env["pins"]["MKL_CBWR"] == os.environ.get("MKL_CBWR")


ONEDNN_PROBE = r"""
import hashlib, numpy as np, tandem, torch
from tandem.scheduler.policy import LearnedScheduler
from tandem.skills.policy import row_by_row
s = LearnedScheduler.load("checkpoints/scheduler_slots/ours")
x = torch.from_numpy(np.random.default_rng(0).standard_normal((2, 10, s.mean.shape[-1])).astype(np.float32))
with torch.no_grad():
    out = row_by_row(s.model.decision_tables, x)
print(hashlib.sha256(b"".join(v.numpy().tobytes() for _, v in sorted(out.items()))).hexdigest())
"""


def _onednn_probe(env: dict) -> str:
    base = {k: v for k, v in os.environ.items() if k not in PINNED and not k.startswith("ONEDNN")}
    r = subprocess.run([sys.executable, "-c", ONEDNN_PROBE], env={**base, **env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_pinned_inference_does_not_depend_on_onednns_instruction_set():
    """The scheduler's heads run a few rows at once, which torch hands to oneDNN, whose kernels
    follow the CPU (here emulated with ONEDNN_MAX_CPU_ISA); pinned, inference runs without it."""
    assert _onednn_probe({}) == _onednn_probe({"ONEDNN_MAX_CPU_ISA": "SSE41"})
