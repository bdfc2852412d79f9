"""Crashes, kills and concurrent drivers with real processes and a real SQLite file: nothing lost."""
import json
import os
import random
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "dustcollide"]

MINI = """\
name: mini
aggregates: {n_grains: 40, filling_factor: 0.24, seed: 7}
relaxation: {drag_duration: 0.2e-6, free_duration: 0.05e-6}
geometries: [sph-sph, c-par-v]
velocities: [2.5, 10.0]
run: {duration: 0.6e-6, checkpoint_interval: 0.1e-6, output_interval: 0.05e-6}
"""


# the head of the pool scripts below: a script of their own, whose nap the spawned workers import
POOL_SCRIPT = """\
import os, signal, sys, time
import concurrent.futures.process as cfp
from dustcollide.campaign.executors import CudaExecutor, LocalExecutor

def nap(s):
    time.sleep(s)
    return s

"""


def cli(*args, db, check=True, timeout=300):
    res = subprocess.run([*CLI, *map(str, args), "--db", str(db)], capture_output=True, text=True,
                         cwd=db.parent, timeout=timeout)
    if check and res.returncode != 0:
        raise AssertionError(f"{args}: exit {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def outcomes(db):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT geometry, velocity, replica, status, n1, growth_ratio, n_fragments, "
                       "n_monomers FROM results ORDER BY geometry, velocity").fetchall()
    sizes = con.execute("SELECT r.geometry, r.velocity, f.size, f.count FROM fragment_sizes f "
                        "JOIN runs r ON r.id = f.run_id ORDER BY 1, 2, 3").fetchall()
    series = con.execute("SELECT r.geometry, r.velocity, t.step, t.n1, t.n_contacts, t.kinetic_energy "
                         "FROM timeseries t JOIN runs r ON r.id = t.run_id ORDER BY 1, 2, 3").fetchall()
    n_out = con.execute("SELECT COUNT(*), COUNT(DISTINCT run_id) FROM outcomes").fetchone()
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    return rows, sizes, series, n_out


def planned(db) -> bool:
    """The database exists and holds the planned campaign."""
    if not db.exists():
        return False
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT COUNT(*) FROM runs").fetchone()[0] > 0
    except sqlite3.OperationalError:
        return False
    finally:
        con.close()


def fresh(tmp_path, name, reference_dir):
    """A new folder with the spec and the reference's aggregate cache (saves the relaxations)."""
    d = tmp_path / name
    (d / "dustcollide-runs").mkdir(parents=True)
    shutil.copytree(reference_dir / "dustcollide-runs" / "aggregates", d / "dustcollide-runs" / "aggregates")
    (d / "mini.yaml").write_text(MINI)
    return d


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("reference")
    (d / "mini.yaml").write_text(MINI)
    db = d / "dustcollide.sqlite"
    cli("run", d / "mini.yaml", "--workers", "2", db=db)
    return d, outcomes(db)


def children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(p) for p in fh.read().split()]
    except OSError:
        return []


def test_kill_anywhere_then_resume(reference, tmp_path):
    """SIGKILL of the driver or of a worker at ten random moments; resume finishes everything."""
    ref_dir, expected = reference
    rng = random.Random(2026)
    for trial in range(10):
        d = fresh(tmp_path, f"trial{trial}", ref_dir)
        db = d / "dustcollide.sqlite"
        proc = subprocess.Popen([*CLI, "run", str(d / "mini.yaml"), "--workers", "2", "--db", str(db)],
                                cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.5, 5.0))
        victim = proc.pid
        if trial % 2 and children(proc.pid):
            kids = [k for c in children(proc.pid) for k in [c] + children(c)]
            victim = rng.choice(kids)
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            pass  # it had finished already: resume must then do nothing
        proc.wait(timeout=120)
        if not planned(db):
            # killed before the plan was stored (a slow start under load): nothing to resume yet,
            # `resume` says so, and running the spec again starts it
            if not db.exists():
                assert "no such database" in cli("resume", db=db, check=False).stderr
            cli("run", d / "mini.yaml", "--workers", "2", db=db)
        cli("resume", db=db, check=False)
        cli("resume", db=db)  # a second resume finds nothing left, or finishes what a kill failed
        got = outcomes(db)
        assert got[0] == expected[0], f"trial {trial}"
        assert got[1:] == expected[1:], f"trial {trial}"
        assert got[3] == (4, 4)
        for f in (d / "dustcollide-runs" / "mini").glob("*/outcome.json"):
            json.loads(f.read_text())  # complete, never half-written


@pytest.mark.parametrize("command", ["run", "resume"])
def test_a_database_moved_elsewhere_goes_on_under_its_new_work_folder(reference, tmp_path, command):
    """A planned campaign's database moved (as a dump restored on another machine is): its runs
    go on in the work folder beside it, not at the paths stored where it was planned."""
    ref_dir, expected = reference
    old = fresh(tmp_path, "old", ref_dir)
    cli("plan", old / "mini.yaml", db=old / "dustcollide.sqlite")
    new = tmp_path / "new"
    shutil.copytree(old, new)
    shutil.rmtree(old)
    db = new / "dustcollide.sqlite"
    cli(*((command, new / "mini.yaml") if command == "run" else (command,)), "--workers", "2", db=db)
    assert not old.exists()
    assert outcomes(db)[:3] == expected[:3]
    con = sqlite3.connect(db)
    folders = [Path(w) for (w,) in con.execute("SELECT workdir FROM runs")]
    con.close()
    assert len(folders) == 4 and all(f.parent == new / "dustcollide-runs" / "mini" and f.is_dir() for f in folders)


def test_a_killed_worker_fails_its_pool_s_runs_and_the_driver_goes_on(reference, tmp_path):
    """SIGKILL of one worker while both run: the driver neither hangs nor crashes; the runs of
    the broken pool fail, the others finish in fresh workers, and resume does the rest."""
    ref_dir, expected = reference
    d = fresh(tmp_path, "oom", ref_dir)
    db = d / "dustcollide.sqlite"
    proc = subprocess.Popen([*CLI, "run", str(d / "mini.yaml"), "--workers", "2", "--db", str(db)],
                            cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    running = d / "dustcollide-runs" / "mini"
    deadline = time.monotonic() + 120
    while len(list(running.glob("*/progress.json"))) < 2:  # both workers are stepping a run
        assert time.monotonic() < deadline and proc.poll() is None, "the runs did not start"
        time.sleep(0.05)
    workers = [k for k in children(proc.pid) if b"resource_tracker" not in Path(f"/proc/{k}/cmdline").read_bytes()]
    os.kill(workers[0], signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (out, err)
    assert "Traceback" not in err, err
    done, failed = map(int, re.search(r"done (\d+), failed (\d+)", out).groups())
    # the killed worker's run fails, and the other's where the pool sees the death first
    assert failed in (1, 2) and done == 4 - failed, out
    assert out.count("BrokenProcessPool") == failed, out
    cli("resume", db=db)
    got = outcomes(db)
    assert got[0] == expected[0] and got[1:] == expected[1:]


@pytest.mark.skipif(not (3, 11, 6) <= sys.version_info[:3] < (3, 12), reason=(
    "the state can be forced on CPython 3.11.6 to 3.11.x alone: elsewhere the pool's manager "
    "needs the lock that submit holds before it marks the pool broken"))
@pytest.mark.parametrize("then", ["submit", "close"])
def test_a_worker_lost_while_another_starts_leaves_no_worker_behind(tmp_path, then):
    """A pool that breaks while it is starting a worker never stops that worker (it waits for
    work for ever, and shutting the pool down waited for it). Forced here: the first worker is
    killed after the second has started and before the pool has entered it in its table. Then
    the next run goes to a fresh pool, or the executor closes; either way no worker is left."""
    script = tmp_path / "race.py"
    script.write_text(POOL_SCRIPT + """\
def spawn(self):
    if not self._processes:
        return start(self)
    p = self._mp_context.Process(target=cfp._process_worker, args=(
        self._call_queue, self._result_queue, self._initializer, self._initargs,
        self._max_tasks_per_child))
    p.start()
    for q in list(self._processes.values()):
        os.kill(q.pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while not self._broken and time.monotonic() < deadline:
        time.sleep(0.05)  # the pool sees its first worker die and fails its runs
    print("broken before the second worker is entered:", bool(self._broken), flush=True)
    self._processes[p.pid] = p

start, cfp.ProcessPoolExecutor._spawn_process = cfp.ProcessPoolExecutor._spawn_process, spawn

if __name__ == "__main__":
    ex = LocalExecutor(2)
    lost = [ex._submit(nap, 5.0) for _ in range(2)]
    pids = list(ex.pool._processes)
    for f in lost:
        print(type(f.exception(timeout=30)).__name__, flush=True)
    if sys.argv[1] == "submit":
        print("fresh pool:", ex._submit(nap, 0.1).result(timeout=60), flush=True)
    ex.close()
    left = [p for p in pids if os.path.exists(f"/proc/{p}") and
            open(f"/proc/{p}/stat").read().split(")")[1].split()[0] != "Z"]
    print("left:", left, flush=True)
""")
    res = subprocess.run([sys.executable, str(script), then], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == [
        "broken before the second worker is entered: True", "BrokenProcessPool", "BrokenProcessPool",
        *(["fresh pool: 0.1"] if then == "submit" else []), "left: []"], res.stdout + res.stderr


@pytest.mark.skipif(sys.version_info < (3, 11), reason="max_tasks_per_child (the GPU's pool) needs Python 3.11")
def test_closing_a_pool_as_its_last_run_returns_is_clean(tmp_path):
    """The GPU's pool (a fresh worker per batch) closed while its batch is still returning: the
    pool's manager starts the next worker then, and must find its table still there."""
    script = tmp_path / "close.py"
    script.write_text(POOL_SCRIPT + """\
if __name__ == "__main__":
    for i in range(4):
        ex = CudaExecutor(batch=1)
        f = ex._submit(nap, 0.3)
        time.sleep(0.29)
        ex.close()
        print(f.result(), flush=True)
""")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.split() == ["0.3"] * 4, res.stdout + res.stderr
    assert "Traceback" not in res.stderr, res.stderr


def test_a_worker_whose_driver_died_while_it_started_ends(tmp_path):
    """A driver killed before its new worker has asked to be killed with it (the worker's first
    fraction of a second): the worker must end by itself, not take a run and wait for ever."""
    script = tmp_path / "orphan.py"
    script.write_text(POOL_SCRIPT + """\
if __name__ == "__main__":
    ex = LocalExecutor(1)
    ex._submit(nap, 3.0)
    print(*ex.pool._processes, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")
    out = tmp_path / "out.txt"
    with open(out, "w") as fh:  # not a pipe: an orphan holding it would keep it open
        rc = subprocess.run([sys.executable, str(script)], stdout=fh, stderr=subprocess.STDOUT,
                            timeout=60).returncode
    assert rc == -signal.SIGKILL, out.read_text()
    (worker,) = map(int, out.read_text().split())

    def alive():
        try:
            return open(f"/proc/{worker}/stat").read().split(")")[1].split()[0] != "Z"
        except OSError:
            return False
    deadline = time.monotonic() + 30  # within the nap's 3 s it would still be running it
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(), "the orphaned worker lives on"


def test_a_write_cut_short_by_a_kill_leaves_no_file_once_its_run_restarts(reference, tmp_path):
    """A worker killed inside an atomic write leaves its temporary file (".<name>-" and
    mkstemp's 8 characters); the run's next start removes those of its own files, and nothing
    else."""
    ref_dir, expected = reference
    d = fresh(tmp_path, "partial", ref_dir)
    db = d / "dustcollide.sqlite"
    cli("plan", d / "mini.yaml", db=db)
    con = sqlite3.connect(db)
    folders = [Path(w) for (w,) in con.execute("SELECT workdir FROM runs")]
    con.close()
    partial = [".outcome.json-k2x_9a0q", ".checkpoint.npz-0abcdefg", ".progress.json-zz_zz_zz"]
    kept = [".outcome.json-short", "outcome.json-abcdefgh", ".notes-abcdefgh"]
    for wd in folders:
        wd.mkdir(parents=True, exist_ok=True)
        for name in partial + kept:
            (wd / name).write_text("cut short")
    cli("resume", db=db)
    assert outcomes(db)[0] == expected[0]
    for wd in folders:
        names = {f.name for f in wd.iterdir()}
        assert not names & set(partial) and set(kept) <= names, names


def test_numerical_failure_marks_the_run_failed_and_others_go_on(reference, tmp_path):
    ref_dir, _ = reference
    d = fresh(tmp_path, "soft", ref_dir)
    # at 2000 m/s grains overlap past the safe bound (0.1 r) within a few steps of touching
    spec = MINI.replace("name: mini", "name: soft").replace("[2.5, 10.0]", "[2.5, 2000.0]")
    spec = spec.replace("duration: 0.6e-6", "duration: 0.3e-6")
    (d / "soft.yaml").write_text(spec)
    db = d / "dustcollide.sqlite"
    res = cli("run", d / "soft.yaml", "--workers", "2", db=db, check=False)
    assert res.returncode == 1
    con = sqlite3.connect(db)
    rows = dict(((g, v), (s, e)) for g, v, s, e in con.execute(
        "SELECT geometry, velocity, status, error FROM results"))
    con.close()
    for g in ("sph-sph", "c-par-v"):
        assert rows[(g, 2.5)][0] == "done"
        status, error = rows[(g, 2000.0)]
        assert status == "failed" and "overlap" in error and "step" in error


def test_two_drivers_never_run_a_run_twice(reference, tmp_path):
    ref_dir, expected = reference
    d = fresh(tmp_path, "two", ref_dir)
    db = d / "dustcollide.sqlite"
    cli("plan", d / "mini.yaml", db=db)
    procs = [subprocess.Popen([*CLI, "run", str(d / "mini.yaml"), "--workers", "1", "--db", str(db)],
                              cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    # status and query answer while the campaign runs
    seen = []
    while any(p.poll() is None for p in procs):
        st = cli("status", "--json", db=db)
        q = cli("query", "SELECT COUNT(*) AS n FROM results WHERE status = 'done'", "--json", db=db)
        seen.append((json.loads(st.stdout), json.loads(q.stdout)))
        time.sleep(0.3)
    for p in procs:
        out, err = p.communicate()
        assert p.returncode == 0, err
        assert "locked" not in err
    assert seen
    got = outcomes(db)
    assert got[:3] == expected[:3]
    con = sqlite3.connect(db)
    assert {a for (a,) in con.execute("SELECT attempts FROM runs")} == {1}  # each run ran once
    con.close()


def mount_tmpfs(path, size, read_only=False):
    opts = f"size={size}" + (",ro" if read_only else "")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True)
    if res.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")


def test_disk_full_fails_the_run_with_its_reason_and_loses_nothing(reference, tmp_path):
    ref_dir, expected = reference
    d = fresh(tmp_path, "full", ref_dir)
    db = d / "dustcollide.sqlite"
    cli("run", d / "mini.yaml", "--workers", "2", db=db)
    stored = outcomes(db)
    small = tmp_path / "small"
    small.mkdir()
    mount_tmpfs(small, "40k")
    try:
        shutil.copytree(d / "dustcollide-runs" / "aggregates", small / "aggregates")
        (d / "other.yaml").write_text(MINI.replace("name: mini", "name: other"))
        res = cli("run", d / "other.yaml", "--workers", "2", "--workdir", small, db=db, check=False)
        assert res.returncode in (1, 2), res.stderr
        con = sqlite3.connect(db)
        errors = [e for (e,) in con.execute(
            "SELECT error FROM results WHERE campaign = 'other' AND status = 'failed'")]
        con.close()
        if res.returncode == 1:
            assert errors and all("No space left on device" in e for e in errors)
        else:  # the spec itself did not fit: refused before any run
            assert "cannot write the run folders" in res.stderr and "\n" not in res.stderr.strip()
        got = outcomes(db)   # integrity_check inside
        mini = [r for r in got[0] if r in stored[0]]
        assert mini == stored[0]   # the finished campaign is untouched
    finally:
        subprocess.run(["umount", str(small)])


def test_read_only_run_folder_is_a_clear_error(reference, tmp_path):
    ref_dir, _ = reference
    d = fresh(tmp_path, "ro", ref_dir)
    ro = tmp_path / "ro-mount"
    ro.mkdir()
    mount_tmpfs(ro, "1m", read_only=True)
    try:
        db = d / "dustcollide.sqlite"
        res = cli("run", d / "mini.yaml", "--workdir", ro, db=db, check=False)
        assert res.returncode == 2
        assert "Read-only file system" in res.stderr and "Traceback" not in res.stderr
        assert res.stderr.strip().count("\n") == 0
    finally:
        subprocess.run(["umount", str(ro)])


def test_database_creation_is_all_or_nothing(tmp_path, monkeypatch):
    """A failure (or kill) while the schema is made leaves an empty file that a rerun fills."""
    from dustcollide.campaign import db as dbmod
    from dustcollide.campaign.errors import UserError
    path = tmp_path / "db.sqlite"
    monkeypatch.setattr(dbmod, "RESULTS_VIEW", "CREATE VIEW results AS SELECT FROM")  # fails last
    with pytest.raises(UserError):
        dbmod.open_database(str(path))
    con = sqlite3.connect(path)
    assert con.execute("SELECT name FROM sqlite_master").fetchall() == []
    con.close()
    monkeypatch.undo()
    dbmod.open_database(str(path)).dispose()
    con = sqlite3.connect(path)
    assert con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() == (
        str(dbmod.SCHEMA_VERSION),)
    con.close()
