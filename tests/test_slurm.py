"""`--executor slurm` against a real one-node Slurm (.ci/slurm-up.sh): same outcomes as the local
executor; a job cancelled after its first checkpoint is finished by `resume` from that checkpoint.

Skipped unless `sinfo` is on PATH and a node is idle (in CI, with CI=true, that fails instead). Without slurmdbd, .ci/sacct-shim answers
submitit's sacct query: it is put first on PATH here (and so in the jobs' environment).
"""
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "campaigns" / "smoke.yaml"
SHIM = ROOT / ".ci" / "sacct-shim"
CLI = [sys.executable, "-m", "dustcollide"]


def _slurm_idle() -> str | None:
    """None when usable, else the reason to skip."""
    if shutil.which("sinfo") is None:
        return "no Slurm here (sinfo not on PATH; .ci/slurm-up.sh starts a local one)"
    try:
        res = subprocess.run(["sinfo", "-h", "-N", "-o", "%T"], capture_output=True, text=True,
                             timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"sinfo failed: {exc}"
    if res.returncode != 0:
        return f"sinfo failed: {res.stderr.strip()}"
    if "idle" not in res.stdout.split():
        return f"no idle Slurm node (sinfo: {res.stdout.split()})"
    return None


_REASON = _slurm_idle()


@pytest.fixture(autouse=True)
def slurm_env(monkeypatch):
    if _REASON is not None:
        from conftest import service_missing
        service_missing(_REASON)
    if shutil.which("sacct") is None or subprocess.run(["sacct", "-n", "-j", "1"],
                                                       capture_output=True).returncode != 0:
        monkeypatch.setenv("PATH", f"{SHIM}{os.pathsep}{os.environ['PATH']}")
    from submitit.slurm.slurm import SlurmJob
    monkeypatch.setattr(SlurmJob, "_results_timeout_s", 2)


def tiny_spec(path: Path, name: str, velocities, **run) -> Path:
    spec = yaml.safe_load(SMOKE.read_text())
    spec["name"] = name
    spec["geometries"] = ["sph-sph"]
    spec["velocities"] = list(velocities)
    spec["run"].update(run)
    path.write_text(yaml.safe_dump(spec))
    return path


def cli(*args, db, check=True):
    res = subprocess.run([*CLI, *map(str, args), "--db", str(db)], capture_output=True, text=True,
                         cwd=db.parent, timeout=300)
    if check and res.returncode != 0:
        raise AssertionError(f"{args}: exit {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def outcomes(db):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT geometry, velocity, status, n1, growth_ratio, n_fragments FROM results "
                       "ORDER BY geometry, velocity").fetchall()
    sizes = con.execute("SELECT r.geometry, r.velocity, f.size, f.count FROM fragment_sizes f "
                        "JOIN runs r ON r.id = f.run_id ORDER BY 1, 2, 3").fetchall()
    series = con.execute("SELECT r.velocity, t.step, t.n1, t.n_fragments, t.n_contacts FROM timeseries t "
                         "JOIN runs r ON r.id = t.run_id ORDER BY 1, 2").fetchall()
    con.close()
    return rows, sizes, series


def copy_cache(src_db: Path, dst_db: Path):
    shutil.copytree(src_db.parent / "dustcollide-runs" / "aggregates",
                    dst_db.parent / "dustcollide-runs" / "aggregates")


def test_slurm_same_outcomes_as_local(tmp_path):
    spec = tiny_spec(tmp_path / "tiny.yaml", "slurm-tiny", [2.5, 10.0])
    (tmp_path / "local").mkdir()
    (tmp_path / "slurm").mkdir()
    local, slurm = tmp_path / "local" / "db.sqlite", tmp_path / "slurm" / "db.sqlite"
    cli("run", spec, "--workers", "2", db=local)
    copy_cache(local, slurm)
    t0 = time.time()
    out = json.loads(cli("run", spec, "--executor", "slurm", "--json", db=slurm).stdout)
    print(f"slurm run: {time.time() - t0:.1f} s")
    assert out["ran"]["done"] == 2 and out["ran"]["failed"] == 0
    assert outcomes(slurm) == outcomes(local)
    rows = outcomes(slurm)[0]
    assert len(rows) == 2 and all(r[2] == "done" for r in rows)
    # one array task per run, each run's job files linked from its own folder
    for wd in (p for p in (tmp_path / "slurm" / "dustcollide-runs" / "slurm-tiny").iterdir() if p.is_dir()):
        attempts = [json.loads(x) for x in (wd / "slurm" / "attempts.jsonl").read_text().splitlines()]
        assert len(attempts) == 1 and attempts[0]["resumed_from_step"] == 0
        assert (wd / "slurm" / attempts[0]["job"]).is_dir()


def _wait(pred, timeout, what):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _state(job):
    res = subprocess.run(["squeue", "-h", "-r", "--states=all", "-j", job, "-o", "%T"],
                         capture_output=True, text=True)
    return res.stdout.strip()


def test_scancel_then_resume_from_checkpoint(tmp_path):
    from dustcollide.campaign.db import open_database
    from dustcollide.campaign.plan import expand, load_spec
    from dustcollide.campaign.db import register
    from dustcollide.campaign.scheduler import execute, slurm_overview
    # long enough (about 8 s on one core) to be killed well after its first checkpoint
    kw = dict(duration=100.0e-6, checkpoint_interval=5.0e-6, output_interval=1.0e-6)
    spec = tiny_spec(tmp_path / "long.yaml", "slurm-long", [10.0], **kw)
    (tmp_path / "local").mkdir()
    (tmp_path / "slurm").mkdir()
    local, slurm = tmp_path / "local" / "db.sqlite", tmp_path / "slurm" / "db.sqlite"
    cli("run", spec, "--workers", "2", db=local)  # one thread, as the Slurm job (cpus_per_run=1)
    copy_cache(local, slurm)

    cs = load_spec(spec)
    engine = open_database(str(slurm))
    workroot = tmp_path / "slurm" / "dustcollide-runs"
    register(engine, cs, expand(cs), workroot)
    counts = execute(engine, workroot / "aggregates", [cs.name], executor="slurm",
                     executor_options={"cpus_per_run": 1, "time": 10, "wait": False})
    assert counts["submitted"] == 1 and counts["waiting"] == 1 and counts["done"] == 0
    con = sqlite3.connect(slurm)
    owner, workdir = con.execute("SELECT lease_owner, workdir FROM runs").fetchone()
    con.close()
    assert owner.startswith("slurm:")
    job, wd = owner.removeprefix("slurm:"), Path(workdir)
    # the driver has returned; the job goes on. Cancel it once its first checkpoint exists.
    _wait(lambda: (wd / "checkpoint.npz").exists(), 120, "the first checkpoint")
    assert slurm_overview(engine) == {cs.name: {"queued": 0, "running": 1, "ended": 0}}
    # status shows the job's progress, from the run folder the job writes
    (running,) = json.loads(cli("status", "--json", db=slurm).stdout)["running"]
    assert running["held_by"] == owner and running["phase"] == "colliding"
    assert 0 < running["fraction"] < 1 and running["eta_s"] is not None
    # SIGKILL at once: a plain scancel sends SIGTERM (which submitit ignores) and kills only
    # KillWait seconds later, by when this tiny run may have finished
    subprocess.run(["scancel", "--signal=KILL", "--full", job], check=True)
    _wait(lambda: _state(job) not in ("RUNNING", "COMPLETING", "PENDING", ""), 60, "the kill")
    assert not (wd / "outcome.json").exists(), "the run finished before it was killed"
    # status-time sync: the vanished run becomes interrupted, nothing is ingested
    assert slurm_overview(engine) == {}
    con = sqlite3.connect(slurm)
    assert con.execute("SELECT status FROM runs").fetchone()[0] == "interrupted"
    con.close()

    res = cli("resume", "--executor", "slurm", "--json", db=slurm)
    assert json.loads(res.stdout)["ran"]["done"] == 1
    attempts = [json.loads(x) for x in (wd / "slurm" / "attempts.jsonl").read_text().splitlines()]
    assert len(attempts) == 2 and attempts[0]["resumed_from_step"] == 0
    assert attempts[1]["resumed_from_step"] > 0  # the second job started from the checkpoint
    assert attempts[1]["job"] != job
    assert outcomes(slurm) == outcomes(local)


def test_slurm_search_submits_one_array_per_round(tmp_path):
    """A velocity search on Slurm: each round is one job array; the result is the local one."""
    spec = yaml.safe_load(SMOKE.read_text())
    spec.update(name="slurm-search", geometries=["sph-sph"],
                aggregates={"n_grains": 40, "filling_factor": 0.24, "seed": 7},
                velocities={"search": {"range": [0.25, 4.0], "initial": [0.25, 2.0, 4.0],
                                       "tolerance": 0.5, "max_rounds": 5}})
    spec["run"].update(duration=0.6e-6, checkpoint_interval=0.1e-6, output_interval=0.05e-6)
    path = tmp_path / "search.yaml"
    path.write_text(yaml.safe_dump(spec))
    (tmp_path / "local").mkdir()
    (tmp_path / "slurm").mkdir()
    local, slurm = tmp_path / "local" / "db.sqlite", tmp_path / "slurm" / "db.sqlite"
    cli("run", path, "--workers", "2", db=local)
    copy_cache(local, slurm)
    cli("run", path, "--executor", "slurm", db=slurm)
    assert outcomes(slurm) == outcomes(local)
    con = sqlite3.connect(slurm)
    velocity_rounds = {}
    for workdir, velocity in con.execute("SELECT workdir, velocity FROM runs"):
        (attempt,) = [json.loads(x) for x in (Path(workdir) / "slurm" / "attempts.jsonl").read_text().splitlines()]
        velocity_rounds.setdefault(attempt["job"].split("_")[0], []).append(velocity)
    con.close()
    arrays = sorted(velocity_rounds.values(), key=min)
    assert len(arrays) >= 2 and sorted(arrays[0]) == [0.25, 2.0, 4.0]   # round 1 is the first array


GPU_SPEC = {"name": "slurm-gpu", "aggregates": {"n_grains": 10, "filling_factor": 0.24, "seed": 7},
            "relaxation": {"drag_duration": 0.02e-6, "free_duration": 0.005e-6},
            "geometries": ["sph-sph"], "velocities": [5.0, 10.0, 20.0],
            "run": {"duration": 0.015e-6, "checkpoint_interval": 0.005e-6,
                    "output_interval": 0.0025e-6, "gap": 2.0e-9}}


def gpu_campaign(tmp_path, monkeypatch, velocities, **run):
    """A GPU spec at these velocities, with numba's CUDA simulator in the jobs (the driver's
    environment, which Slurm passes on), run first on the local CPU for the reference outcomes.
    Returns (spec path, local database, Slurm database, the local run's exit code); the Slurm
    side starts from the local side's cached aggregates."""
    pytest.importorskip("numba_cuda", reason="numba-cuda not installed (pip install -e '.[test]')")
    monkeypatch.setenv("NUMBA_ENABLE_CUDASIM", "1")
    spec = json.loads(json.dumps(GPU_SPEC))
    spec["run"].update(run)
    spec["velocities"] = list(velocities)
    path = tmp_path / "gpu.yaml"
    path.write_text(yaml.safe_dump(spec))
    (tmp_path / "local").mkdir()
    (tmp_path / "slurm").mkdir()
    local, slurm = tmp_path / "local" / "db.sqlite", tmp_path / "slurm" / "db.sqlite"
    rc = cli("run", path, "--retry-limit", "1", db=local, check=False).returncode
    copy_cache(local, slurm)
    return path, local, slurm, rc


def test_slurm_gpu_batches_under_the_simulator(tmp_path, monkeypatch):
    """`--executor slurm --device cuda --batch 2`: one GPU job (asking for its GPU) per batch of
    two runs, under numba's CUDA simulator in the jobs (the driver's environment, which Slurm
    passes on); the stored outcomes are the CPU's, bit for bit. A run that fails in its batch
    (2000 m/s: an overlap past the safe bound) is stored as failed with its reason, as on the CPU."""
    path, local, slurm, rc = gpu_campaign(tmp_path, monkeypatch, [5.0, 10.0, 20.0, 2000.0])
    assert rc == 1  # 2000 m/s fails on the CPU too
    res = cli("run", path, "--executor", "slurm", "--device", "cuda", "--batch", "2", "--retry-limit", "1",
              "--json", db=slurm, check=False)
    out = json.loads(res.stdout)
    assert res.returncode == 1 and out["ran"]["done"] == 3 and out["ran"]["failed"] == 1
    assert outcomes(slurm) == outcomes(local)
    (failed,) = out["failed"]
    assert failed["velocity"] == 2000.0 and "exceeds the safe bound" in failed["error"]
    con = sqlite3.connect(slurm)
    runs = con.execute("SELECT workdir, json_extract(provenance, '$.batch'), "
                       "json_extract(provenance, '$.device') FROM runs ORDER BY velocity").fetchall()
    con.close()
    jobs = []
    for workdir, batch, device in runs:
        (attempt,) = [json.loads(x) for x in (Path(workdir) / "slurm" / "attempts.jsonl").read_text().splitlines()]
        jobs.append((attempt["job"], batch))
        array = attempt["job"].split("_")[0]  # the array's sbatch script, in submitit's folder
        script = Path(workdir).parents[1] / "slurm" / array / f"{array}_submission.sh"
        assert "#SBATCH --gpus-per-node=1" in script.read_text()
    assert [d for _, _, d in runs[:3]] == ["CUDA simulator"] * 3
    assert jobs[0] == (jobs[1][0], 2) and jobs[1][1] == 2      # 5 and 10 m/s: one job
    assert jobs[2][1] == 2 and jobs[2][0] == jobs[3][0] != jobs[0][0]   # 20 and 2000 m/s: the next
    # without --batch the driver cannot size a batch for a GPU it does not see
    res = cli("run", path, "--executor", "slurm", "--device", "cuda", db=slurm, check=False)
    assert res.returncode == 2 and "--batch" in res.stderr and "Traceback" not in res.stderr


def test_slurm_gpu_batch_killed_then_resumed(tmp_path, monkeypatch):
    """A GPU batch job killed after its first checkpoints: `status` marks its runs interrupted,
    and `resume --executor slurm --device cuda` finishes both from their checkpoints, in one new
    batch, with the CPU's outcomes."""
    # 2 runs × 20 grains × 1000 steps in the simulator: killed after the first checkpoints (100 steps)
    path, local, slurm, rc = gpu_campaign(tmp_path, monkeypatch, [5.0, 20.0], duration=0.05e-6,
                                          checkpoint_interval=0.005e-6)
    assert rc == 0
    gpu = ("--executor", "slurm", "--device", "cuda", "--batch", "2", "--gpus-per-job", "0")
    out = json.loads(cli("run", path, *gpu, "--no-wait", "--json", db=slurm).stdout)
    assert out["ran"]["submitted"] == 2 and out["ran"]["waiting"] == 2
    con = sqlite3.connect(slurm)
    held = con.execute("SELECT lease_owner, workdir FROM runs").fetchall()
    con.close()
    owners = {o for o, _ in held}
    assert len(owners) == 1 and owners.pop().startswith("slurm:")  # both runs: one job
    job = held[0][0].removeprefix("slurm:")
    _wait(lambda: all((Path(w) / "checkpoint.npz").exists() for _, w in held), 180, "both checkpoints")
    subprocess.run(["scancel", "--signal=KILL", "--full", job], check=True)
    _wait(lambda: _state(job) not in ("RUNNING", "COMPLETING", "PENDING", ""), 60, "the kill")
    assert not any((Path(w) / "outcome.json").exists() for _, w in held), "finished before the kill"
    counts = json.loads(cli("status", "--json", db=slurm).stdout)["campaigns"]["slurm-gpu"]
    assert counts["interrupted"] == 2
    res = json.loads(cli("resume", *gpu, "--json", db=slurm).stdout)
    assert res["ran"]["done"] == 2 and res["ran"]["failed"] == 0
    assert outcomes(slurm) == outcomes(local)
    seconds = set()
    for _, w in held:
        first, second = [json.loads(x) for x in (Path(w) / "slurm" / "attempts.jsonl").read_text().splitlines()]
        assert first["resumed_from_step"] == 0 and second["resumed_from_step"] > 0
        assert first["job"] == job and second["job"] != job
        seconds.add(second["job"])
    assert len(seconds) == 1  # resumed together, in one new batch
    con = sqlite3.connect(slurm)
    assert [b for (b,) in con.execute("SELECT json_extract(provenance, '$.batch') FROM runs")] == [2, 2]
    con.close()


def test_slurm_gpu_batch_failure_seen_by_status(tmp_path, monkeypatch):
    """`run --no-wait`: nobody waits on the batch job, so a run that failed inside it is found by
    `status` from the job's result file once the job is over (stored failed, with its reason),
    and its batch partner's outcome is ingested as the CPU's."""
    path, local, slurm, rc = gpu_campaign(tmp_path, monkeypatch, [5.0, 2000.0])
    assert rc == 1
    out = json.loads(cli("run", path, "--executor", "slurm", "--device", "cuda", "--batch", "2",
                         "--gpus-per-job", "0", "--no-wait", "--json", db=slurm).stdout)
    assert out["ran"]["submitted"] == 2 and out["ran"]["waiting"] == 2
    con = sqlite3.connect(slurm)
    (owner,) = {o for (o,) in con.execute("SELECT lease_owner FROM runs")}
    con.close()
    job = owner.removeprefix("slurm:")
    _wait(lambda: _state(job) not in ("RUNNING", "COMPLETING", "PENDING", "CONFIGURING"), 180, "the batch job")
    counts = json.loads(cli("status", "--json", db=slurm).stdout)["campaigns"]["slurm-gpu"]
    assert counts["done"] == 1 and counts["failed"] == 1
    con = sqlite3.connect(slurm)
    rows = con.execute("SELECT velocity, status, error FROM runs ORDER BY velocity").fetchall()
    con.close()
    assert rows[0][:2] == (5.0, "done") and rows[0][2] is None
    assert rows[1][:2] == (2000.0, "failed")
    assert rows[1][2].startswith(f"slurm job {job}: ") and "exceeds the safe bound" in rows[1][2]
    assert outcomes(slurm) == outcomes(local)


ENDED = ("COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "BOOT_FAIL", "OUT_OF_MEMORY",
         "PREEMPTED", "DEADLINE")  # Slurm's terminal job states


def _preempt(job, workdirs):
    """SIGUSR2 to the job's steps, as Slurm sends it; returns once every run has started again.
    Slurm holds a requeued job for about two minutes before it is eligible; here it is released
    early, but only two seconds after the first start's processes are gone: slurmd revokes the
    job's credential when it kills it and compares credentials in whole seconds, so a start in
    the same second as the kill is refused ("Job credential revoked") and the job fails. It is
    released again while it stays pending (within the 240 s the hold itself ends anyway)."""
    subprocess.run(["scancel", "--signal=USR2", job], check=True)
    steps = f"slurmstepd: \\[{job.split('_')[0]}\\."
    gone = []  # when the job was first seen pending with its first start's processes gone

    def started_again():
        return all(len((w / "slurm" / "attempts.jsonl").read_text().splitlines()) == 2 for w in workdirs)

    def restarted():
        if started_again():
            return True
        state = _state(job)
        # over, or held where StartTime cannot release it: fail now, not after 240 s
        assert state not in ENDED + ("REQUEUE_HOLD",) or started_again(), \
            f"job {job} is {state} before every run started again"
        if state != "PENDING" or subprocess.run(["pgrep", "-f", steps], capture_output=True).returncode != 1:
            return False
        if not gone:
            gone.append(time.time())
        if time.time() - gone[0] >= 2.0:
            # again and again: a release while the requeue is still being processed can be undone
            subprocess.run(["scontrol", "update", f"JobId={job}", "StartTime=now"], capture_output=True)
            time.sleep(1)
        return False
    _wait(restarted, 240, "the requeued job's start")


def test_slurm_preempted_job_is_requeued_and_resumes(tmp_path):
    """SIGUSR2 to a running job (what Slurm sends before a time limit or a preemption): submitit
    checkpoints and requeues it, and the requeued job resumes the run from its checkpoint.npz,
    with the local run's outcome; the waiting driver was not there, `status` ingests it."""
    kw = dict(duration=100.0e-6, checkpoint_interval=5.0e-6, output_interval=1.0e-6)
    spec = tiny_spec(tmp_path / "long.yaml", "slurm-long", [10.0], **kw)
    (tmp_path / "local").mkdir()
    (tmp_path / "slurm").mkdir()
    local, slurm = tmp_path / "local" / "db.sqlite", tmp_path / "slurm" / "db.sqlite"
    cli("run", spec, "--workers", "2", db=local)
    copy_cache(local, slurm)
    out = json.loads(cli("run", spec, "--executor", "slurm", "--no-wait", "--json", db=slurm).stdout)
    assert out["ran"]["submitted"] == 1
    con = sqlite3.connect(slurm)
    owner, workdir = con.execute("SELECT lease_owner, workdir FROM runs").fetchone()
    con.close()
    job, wd = owner.removeprefix("slurm:"), Path(workdir)
    _wait(lambda: (wd / "checkpoint.npz").exists(), 120, "the first checkpoint")
    _preempt(job, [wd])
    _wait(lambda: (wd / "outcome.json").exists(), 240, "the requeued run")
    _wait(lambda: _state(job) not in ("RUNNING", "COMPLETING", "PENDING", "CONFIGURING", "REQUEUED"), 60, "the job's end")
    counts = json.loads(cli("status", "--json", db=slurm).stdout)["campaigns"]["slurm-long"]
    assert counts["done"] == 1
    first, second = [json.loads(x) for x in (wd / "slurm" / "attempts.jsonl").read_text().splitlines()]
    assert first["resumed_from_step"] == 0 and second["resumed_from_step"] > 0
    assert first["job"] == second["job"] == job  # requeued: the same job
    assert outcomes(slurm) == outcomes(local)


def test_slurm_gpu_batch_preempted_is_requeued_and_resumes(tmp_path, monkeypatch):
    """The same for a GPU batch: the requeued batch job resumes both runs from their checkpoints,
    with the CPU's outcomes."""
    path, local, slurm, rc = gpu_campaign(tmp_path, monkeypatch, [5.0, 20.0], duration=0.05e-6,
                                          checkpoint_interval=0.005e-6)
    assert rc == 0
    gpu = ("--executor", "slurm", "--device", "cuda", "--batch", "2", "--gpus-per-job", "0")
    cli("run", path, *gpu, "--no-wait", db=slurm)
    con = sqlite3.connect(slurm)
    held = con.execute("SELECT lease_owner, workdir FROM runs").fetchall()
    con.close()
    job, wds = held[0][0].removeprefix("slurm:"), [Path(w) for _, w in held]
    _wait(lambda: all((w / "checkpoint.npz").exists() for w in wds), 180, "both checkpoints")
    _preempt(job, wds)
    _wait(lambda: all((w / "outcome.json").exists() for w in wds), 240, "the requeued batch")
    _wait(lambda: _state(job) not in ("RUNNING", "COMPLETING", "PENDING", "CONFIGURING"), 60, "the job's end")
    counts = json.loads(cli("status", "--json", db=slurm).stdout)["campaigns"]["slurm-gpu"]
    assert counts["done"] == 2
    for w in wds:
        first, second = [json.loads(x) for x in (w / "slurm" / "attempts.jsonl").read_text().splitlines()]
        assert first["resumed_from_step"] == 0 and second["resumed_from_step"] > 0
        assert first["job"] == second["job"] == job
    assert outcomes(slurm) == outcomes(local)
