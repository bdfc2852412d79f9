"""A campaign on the GPU path through the CLI (real SQLite, a real worker process): the same
stored outcomes as on the CPU; killed mid-way, `resume` finishes it, on the CPU from the GPU's
checkpoints, with the CPU's outcomes again."""
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from numba import cuda

pytestmark = pytest.mark.skipif(not cuda.is_available(), reason="no CUDA device or simulator")
EXACT = os.environ.get("NUMBA_ENABLE_CUDASIM") == "1"
TINY = {"name": "tiny", "aggregates": {"n_grains": 10, "filling_factor": 0.24, "seed": 7},
        "relaxation": {"drag_duration": 0.02e-6, "free_duration": 0.005e-6},
        "geometries": ["sph-sph"], "velocities": [5.0, 20.0],
        "run": {"duration": 0.015e-6, "checkpoint_interval": 0.005e-6,
                "output_interval": 0.0025e-6, "gap": 2.0e-9}}


def cli(*args, cwd, wait=True):
    cmd = [sys.executable, "-m", "dustcollide", *map(str, args)]
    if not wait:
        return subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)


def stored(db):
    con = sqlite3.connect(db)
    out = (con.execute("SELECT key, n1, growth_ratio, n_fragments, n_monomers, steps, simulated_time, "
                       "max_overlap FROM outcomes o JOIN runs r ON r.id = o.run_id ORDER BY key").fetchall(),
           con.execute("SELECT r.key, t.step, t.n1, t.n_fragments, t.n_contacts, t.kinetic_energy "
                       "FROM timeseries t JOIN runs r ON r.id = t.run_id ORDER BY 1, 2").fetchall())
    con.close()
    return out


@pytest.fixture(scope="module")
def cpu_db(tmp_path_factory):
    d = tmp_path_factory.mktemp("cpu")
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    res = cli("run", "tiny.yaml", "--db", "db.sqlite", cwd=d)
    assert res.returncode == 0, res.stderr
    return d


def close(a, b):
    if EXACT:
        assert a == b
    else:  # on a card: the same counts, energies within 1e-9
        for (ra, rb) in zip(a[1], b[1]):
            assert ra[:5] == rb[:5] and ra[5] == pytest.approx(rb[5], rel=1e-9)


def test_gpu_campaign_stores_the_cpu_outcomes(cpu_db, tmp_path):
    shutil_copy_cache(cpu_db, tmp_path)
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    res = cli("run", "tiny.yaml", "--device", "cuda", "--batch", "2", "--db", "db.sqlite", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    close(stored(tmp_path / "db.sqlite"), stored(cpu_db / "db.sqlite"))
    con = sqlite3.connect(tmp_path / "db.sqlite")
    prov = [p for (p,) in con.execute("SELECT json_extract(provenance, '$.batch') FROM runs")]
    con.close()
    assert prov == [2, 2]


@pytest.mark.parametrize("resume_on", [[], ["--device", "cuda", "--batch", "2"]], ids=["cpu", "gpu"])
def test_killed_gpu_campaign_resumes(cpu_db, tmp_path, resume_on):
    """Killed with checkpoints written: resumed on the CPU, or on the GPU (both checkpoints
    loaded into one batch), it stores the CPU campaign's outcomes."""
    shutil_copy_cache(cpu_db, tmp_path)
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    proc = cli("run", "tiny.yaml", "--device", "cuda", "--db", "db.sqlite", cwd=tmp_path, wait=False)
    deadline = time.time() + 300
    while time.time() < deadline and not list(tmp_path.glob("dustcollide-runs/tiny/*/checkpoint.npz")):
        time.sleep(0.2)
    assert not list(tmp_path.glob("dustcollide-runs/tiny/*/outcome.json")), "finished before the kill"
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    res = cli("resume", *resume_on, "--db", "db.sqlite", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    close(stored(tmp_path / "db.sqlite"), stored(cpu_db / "db.sqlite"))


def shutil_copy_cache(src, dst):
    """The same aggregates (the cache of the CPU campaign): setup costs no relaxation again."""
    import shutil
    shutil.copytree(Path(src) / "dustcollide-runs" / "aggregates", Path(dst) / "dustcollide-runs" / "aggregates")
