"""The CUDA path's tests (tests/gpu/), each in a process of its own: under numba's CUDA
simulator always, and on a card when one is present."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _gpu_cases(env_extra):
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-m", "pytest", "-rA", "-p", "no:cacheprovider", str(HERE / "gpu")],
                          cwd=HERE.parent, env=env, capture_output=True, text=True)


def test_cuda_path_under_the_simulator():
    pytest.importorskip("numba_cuda", reason="numba-cuda not installed (pip install -e '.[test]')")
    res = _gpu_cases({"NUMBA_ENABLE_CUDASIM": "1"})
    assert res.returncode == 0 and res.stdout.count("PASSED ") >= 4 and "SKIPPED" not in res.stdout, \
        res.stdout[-3000:] + res.stderr[-2000:]


def test_cuda_path_on_the_card():
    pytest.importorskip("numba_cuda", reason="numba-cuda not installed")
    probe = subprocess.run([sys.executable, "-c", "from numba import cuda; print(cuda.is_available())"],
                           env={k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"},
                           capture_output=True, text=True)
    if probe.stdout.strip() != "True":
        pytest.skip("no CUDA GPU on this machine")
    res = _gpu_cases({"NUMBA_ENABLE_CUDASIM": "0", "DUSTCOLLIDE_GPU_TESTS": "1"})
    assert res.returncode == 0 and res.stdout.count("PASSED ") >= 4 and "SKIPPED" not in res.stdout, \
        res.stdout[-3000:] + res.stderr[-2000:]
