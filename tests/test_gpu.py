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


def test_gpu_check_script_under_the_simulator(tmp_path):
    """.ci/gpu-check end to end at toy sizes: its install (a link to the checkout), the benches at
    two batches and the CPU's, their summary, and a series whose outcomes come back as a tarball
    from which `resume --rebuild` makes a database elsewhere."""
    pytest.importorskip("numba_cuda", reason="numba-cuda not installed")
    import json
    import tarfile
    import yaml
    spec = tmp_path / "series.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "series-tiny", "aggregates": {"n_grains": 8, "filling_factor": 0.24, "seed": 7},
        "relaxation": {"drag_duration": 0.01e-6, "free_duration": 0.0}, "geometries": ["sph-sph"],
        "velocities": [5.0, 20.0], "run": {"duration": 0.01e-6, "checkpoint_interval": 0.005e-6,
                                           "output_interval": 0.0025e-6, "gap": 2.0e-9}}))
    out = tmp_path / "out"
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1", "PYTHON": sys.executable, "GPU_TESTS": "0",
           "GRAINS": "20", "STEPS": "2", "BATCHES": "1 2", "CPU_THREADS": "1",
           "SERIES_SPEC": str(spec), "DEADLINE_S": "300", "WHEELS": str(tmp_path / "no-wheels")}
    res = subprocess.run([str(HERE.parent / ".ci" / "gpu-check"), str(out)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    for b in (1, 2):
        r = json.loads((out / f"bench-cuda-{b}.json").read_text())
        assert r["device"] == "CUDA simulator" and r["batch"] == b and r["grains"] == 40 * b
    assert json.loads((out / "bench-cpu.json").read_text())["grain_steps_per_s"] > 0
    summary = (out / "bench-summary.txt").read_text()
    assert "batch 2 of 40 grains" in summary and "CPU kernel, 1 threads" in summary
    with tarfile.open(out / "series.tar.gz") as tar:
        tar.extractall(tmp_path / "back")
    assert len(list((tmp_path / "back").rglob("outcome.json"))) == 2
    reb = subprocess.run([sys.executable, "-m", "dustcollide", "resume", "--rebuild", "--json",
                          "--db", str(tmp_path / "back.sqlite"), "--workdir", str(tmp_path / "back" / "runs")],
                         capture_output=True, text=True, cwd=tmp_path)
    assert reb.returncode == 0, reb.stderr
    assert json.loads(reb.stdout)["ran"]["done"] == 2
