"""The SIMD pins (quadmppi.core.isa): the stages' kernels run at AVX2 on any x86-64 CPU, so numbers do not depend on
the CPU."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from quadmppi.core import isa
from quadmppi.core.executor import FORWARDED_ENV, worker_env
from quadmppi.pipeline.runner import run_stage

CPU_FLAGS = Path("/proc/cpuinfo").read_text().split() if Path("/proc/cpuinfo").exists() else []
HAS_AVX2 = "avx2" in CPU_FLAGS
HAS_AVX512 = HAS_AVX2 and "avx512f" in CPU_FLAGS
needs_avx2 = pytest.mark.skipif(not HAS_AVX2, reason="the pins cover x86-64 CPUs with AVX2")
needs_x86_64 = pytest.mark.skipif(platform.machine().lower() not in isa.X86_64,
                                  reason="the pins are set on x86-64 only")

NUMPY_PROBE = """
import hashlib, numpy as np
x = np.linspace(-20.0, 20.0, 200_001)
h = hashlib.sha256()
for p in (np.exp(x / 4), np.log1p(np.abs(x)), np.arctan2(x, 3.0), np.power(np.abs(x), 1.3), np.tanh(x / 7)):
    h.update(p.tobytes())
print(h.hexdigest())
"""
"""float64 functions whose AVX-512 kernels round differently from the AVX2 ones (measured on an AMD EPYC with
AVX-512: exp, log1p, arctan2 and power differ; tanh differs only without AVX2)."""
PINNED_PROBE_SHA = "02c61903063fd693e0d09a1ff8ba453252f6d146b3439dd9b129bbea97d5e5f7"
"""The probe's hash under the pins, recorded on an AMD EPYC with AVX-512 (48c3bf1, 2026-12-23).
Unpinned there it is cc35dc89…,
and with AVX2 off too (NumPy's baseline kernels) 6699d312…; under the pins the datasets there had the hashes of an
AVX2-only machine's build (docs/decisions.md), so this hash is what an AVX2 machine computes unpinned."""


def _probe(env: dict[str, str]) -> str:
    base = {k: v for k, v in os.environ.items() if k not in isa.PINS}
    out = subprocess.run([sys.executable, "-c", NUMPY_PROBE], env={**base, **env}, capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


def test_pinned_adds_each_pin_and_keeps_a_value_already_set():
    env = isa.pinned({"ATEN_CPU_CAPABILITY": "avx512", "PATH": "/bin"}, machine="x86_64")
    assert env == {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR", "ATEN_CPU_CAPABILITY": "avx512",
                   "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2", "PATH": "/bin"}
    assert isa.pinned({"PATH": "/bin"}, machine="AMD64") == {**isa.PINS, "PATH": "/bin"}


@pytest.mark.parametrize("machine", ["arm64", "aarch64", "ppc64le"])
def test_pinned_leaves_the_environment_alone_on_a_cpu_other_than_x86_64(machine):
    assert isa.pinned({"PATH": "/bin"}, machine=machine) == {"PATH": "/bin"}


def test_ray_workers_get_the_pins_on_a_cluster_and_the_thread_settings_only_locally():
    environ = {"ATEN_CPU_CAPABILITY": "avx2", "OMP_WAIT_POLICY": "PASSIVE", "HOME": "/root"}
    assert worker_env(environ, local=True) == {"ATEN_CPU_CAPABILITY": "avx2", "OMP_WAIT_POLICY": "PASSIVE"}
    assert worker_env(environ, local=False) == {"ATEN_CPU_CAPABILITY": "avx2"}
    assert "OMP_WAIT_POLICY" in FORWARDED_ENV


@needs_avx2
def test_numpy_under_the_pins_gives_the_recorded_avx2_result():
    assert _probe(dict(isa.PINS)) == PINNED_PROBE_SHA
    if HAS_AVX512:  # the pins are what makes it so: unpinned, AVX-512 rounds otherwise
        assert _probe({}) != PINNED_PROBE_SHA


@needs_x86_64
def test_a_stage_kernel_runs_with_the_pins_and_the_runner_leaves_its_environment_as_it_was(tmp_path, monkeypatch):
    for k in isa.PINS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_ENABLE_INSTRUCTIONS", "SSE4_2")  # a value the user set wins
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "language": "python",
                                                           "display_name": "Python 3"}})
    params = nbformat.v4.new_code_cell("out = ''")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell(
        "import json, os\nfrom quadmppi.core import isa\n"
        "json.dump({'env': {k: os.environ.get(k) for k in isa.PINS}, 'simd': isa.in_use()}, open(out, 'w'))")]
    src = tmp_path / "probe.ipynb"
    nbformat.write(nb, str(src))
    out = tmp_path / "seen.json"
    run_stage(src, tmp_path / "probe.done.ipynb", {"out": str(out)})
    seen = json.loads(out.read_text())
    assert seen["env"] == {**isa.PINS, "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}
    if HAS_AVX2:
        assert seen["simd"] == {"numpy": "X86_V3", "torch": "AVX2"}
    assert all(k not in os.environ for k in isa.PINS if k != "MKL_ENABLE_INSTRUCTIONS")
    assert os.environ["MKL_ENABLE_INSTRUCTIONS"] == "SSE4_2"


@needs_avx2
def test_the_command_wrapper_runs_a_command_under_the_pins():
    base = {k: v for k, v in os.environ.items() if k not in isa.PINS}
    code = "import json; from quadmppi.core import isa; print(json.dumps(isa.in_use()))"
    out = subprocess.run([sys.executable, "-m", "quadmppi.core.isa", sys.executable, "-c", code], env=base,
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == {"numpy": "X86_V3", "torch": "AVX2"}
    usage = subprocess.run([sys.executable, "-m", "quadmppi.core.isa"], capture_output=True, text=True)
    assert usage.returncode == 2 and "usage: python -m quadmppi.core.isa COMMAND" in usage.stderr
