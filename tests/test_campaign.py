"""The smoke campaign end to end through the CLI: real SQLite file, real worker processes."""
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "campaigns" / "smoke.yaml"
CLI = [sys.executable, "-m", "dustcollide"]


def cli(*args, db, check=True, **kw):
    res = subprocess.run([*CLI, *map(str, args), "--db", str(db)], capture_output=True, text=True,
                         cwd=db.parent, **kw)
    if check and res.returncode != 0:
        raise AssertionError(f"{args}: exit {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def wait_for_runs(db, status, deadline, interval):
    """Poll until some run has `status` (or the deadline passes)."""
    while time.time() < deadline:
        time.sleep(interval)
        if not db.exists():
            continue
        try:
            con = sqlite3.connect(db, timeout=5)
            n = con.execute("SELECT COUNT(*) FROM runs WHERE status = ?", (status,)).fetchone()[0]
            con.close()
        except sqlite3.OperationalError:
            continue
        if n:
            return


def results(db):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT geometry, velocity, replica, status, n1, growth_ratio, n_fragments, "
                       "n_monomers FROM results ORDER BY geometry, velocity, replica").fetchall()
    sizes = con.execute("SELECT r.geometry, r.velocity, f.size, f.count FROM fragment_sizes f "
                        "JOIN runs r ON r.id = f.run_id ORDER BY 1, 2, 3").fetchall()
    con.close()
    return rows, sizes


def test_smoke_campaign_runs_every_run(smoke_db):
    rows, sizes = results(smoke_db)
    assert len(rows) == 6 and all(r[3] == "done" for r in rows)
    for geometry, velocity, _, _, n1, gr, nf, nm in rows:
        assert 1 <= n1 <= 200 and gr == pytest.approx(n1 / 100)
    # fragment sizes weighted by size account for every grain of every run
    per_run = {}
    for g, v, size, count in sizes:
        per_run[(g, v)] = per_run.get((g, v), 0) + size * count
    assert set(per_run.values()) == {200}


def runs_table(db):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT key, status, attempts, started, finished, wall_s FROM runs "
                       "ORDER BY key").fetchall()
    con.close()
    return rows


def test_run_twice_runs_nothing(smoke_db):
    before, runs_before = results(smoke_db), runs_table(smoke_db)
    out = json.loads(cli("run", SMOKE, "--json", db=smoke_db).stdout)
    assert out["ran"] == {"done": 0, "failed": 0, "interrupted": 0}
    assert results(smoke_db) == before and runs_table(smoke_db) == runs_before


def test_plan_status_report_query_contracts(smoke_db):
    plan = json.loads(cli("plan", SMOKE, "--json", db=smoke_db).stdout)
    assert plan["campaign"] == "smoke" and plan["grain_steps"] == 6 * 200 * 80000
    assert {r["geometry"] for r in plan["runs"]} == {"sph-sph", "c-par-v"}
    for r in plan["runs"]:
        assert set(r) >= {"key", "geometry", "velocity", "replica", "grains", "status"}
        assert r["grains"] == [100, 100] and r["status"] == "done" and len(r["key"]) == 64
    status = json.loads(cli("status", "--json", db=smoke_db).stdout)
    assert status == {"campaigns": {"smoke": {"pending": 0, "running": 0, "done": 6, "failed": 0,
                                              "interrupted": 0}}}
    rep = json.loads(cli("report", "--json", db=smoke_db).stdout)
    assert rep["campaign"] == "smoke"
    rows = json.loads(cli("query", "SELECT geometry, velocity, growth_ratio FROM results", "--json",
                          db=smoke_db).stdout)
    assert len(rows) == 6
    for g in ("sph-sph", "c-par-v"):
        entry = rep["geometries"][g]
        assert set(entry) >= {"v_fu", "v_gr", "v_fu_bound", "v_gr_bound", "growth_ratio"}
        # the report's curve is the database's, not its own
        db_curve = {f"{r['velocity']:g}": r["growth_ratio"] for r in rows if r["geometry"] == g}
        assert entry["growth_ratio"] == pytest.approx(db_curve)
        for name in ("v_fu", "v_gr"):
            assert (entry[name] is None) != (entry[f"{name}_bound"] is None)


def test_same_spec_same_outcomes(smoke_db, tmp_path):
    db = tmp_path / "again.sqlite"
    shutil.copytree(smoke_db.parent / "dustcollide-runs" / "aggregates",
                    tmp_path / "dustcollide-runs" / "aggregates")
    cli("run", SMOKE, "--workers", "1", db=db)
    assert results(db) == results(smoke_db)


def test_kill_driver_then_resume(smoke_db, tmp_path):
    """SIGKILL the driver mid-campaign; resume ends with every run done once, same outcomes."""
    db = tmp_path / "killed.sqlite"
    proc = subprocess.Popen([*CLI, "run", str(SMOKE), "--workers", "2", "--db", str(db)],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    wait_for_runs(db, "done", deadline, 0.2)  # kill once a run is done and others are still to do
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    cli("resume", db=db)
    rows, sizes = results(db)
    assert [r[3] for r in rows] == ["done"] * 6
    assert (rows, sizes) == results(smoke_db)
    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM outcomes").fetchone()[0] == 6
    assert not list(tmp_path.rglob(".outcome.json-*"))
    con.close()


def test_lost_database_is_rebuilt_from_the_run_folders(smoke_db, tmp_path):
    d = tmp_path / "lost"
    shutil.copytree(smoke_db.parent, d)
    db = d / "dustcollide.sqlite"
    for f in d.glob("dustcollide.sqlite*"):
        f.unlink()
    out = json.loads(cli("resume", "--rebuild", "--json", db=db).stdout)
    assert out["ran"]["done"] == 6
    assert results(db) == results(smoke_db)
    con = sqlite3.connect(db)
    # ingested from the outcome files, nothing ran again
    assert {a for (a,) in con.execute("SELECT attempts FROM runs")} == {0}
    con.close()


def test_sigint_while_a_worker_starts_is_raised_after_the_start():
    """A thread started before the worker's start (the progress display's) leaves SIGINT
    unmasked, so the kernel may hand a Ctrl-C to it: it must still be held back until the worker
    has its data (else the new worker dies with EOFError)."""
    import threading
    from dustcollide.campaign.scheduler import sigint_deferred
    go = threading.Event()
    sender = threading.Thread(target=lambda: (go.wait(), os.kill(os.getpid(), signal.SIGINT)))
    sender.start()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    reached_end = False
    try:
        with pytest.raises(KeyboardInterrupt):
            with sigint_deferred():
                go.set()
                sender.join()
                for _ in range(100000):  # bytecodes at which an undeferred signal would be raised
                    pass
                reached_end = True
    finally:
        signal.signal(signal.SIGINT, previous)
    assert reached_end


def test_ctrl_c_marks_running_runs_interrupted_then_resume_finishes(smoke_db, tmp_path):
    d = tmp_path / "ctrlc"
    d.mkdir()
    shutil.copytree(smoke_db.parent / "dustcollide-runs" / "aggregates", d / "dustcollide-runs" / "aggregates")
    db = d / "dustcollide.sqlite"
    # started as a background job of a shell script is, with SIGINT ignored: it still counts
    proc = subprocess.Popen([*CLI, "run", str(SMOKE), "--workers", "2", "--db", str(db)], cwd=d,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    # mid-campaign: some run running and at most half of the six done (the driver marks the runs
    # it hands to the pool as running, so there may be none pending)
    deadline, counts = time.time() + 60, {}
    while time.time() < deadline:
        time.sleep(0.05)
        try:
            con = sqlite3.connect(db, timeout=5)
            counts = dict(con.execute("SELECT status, COUNT(*) FROM runs GROUP BY status").fetchall())
            con.close()
        except sqlite3.OperationalError:
            continue
        if counts.get("running") and counts.get("done", 0) <= 3:
            break
    else:
        pytest.fail(f"never saw the campaign mid-way (last counts {counts})")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    con = sqlite3.connect(db)
    statuses = [s for (s,) in con.execute("SELECT status FROM runs")]
    con.close()
    assert proc.returncode == 130, f"SIGINT sent at {counts}, after it: {statuses}; {err}"
    assert "resume" in err and "Traceback" not in err
    assert "running" not in statuses and "interrupted" in statuses
    cli("resume", db=db)
    assert results(db) == results(smoke_db)


def test_early_stop_ends_a_settled_run_sooner_with_the_same_outcome(smoke_db, tmp_path):
    d = tmp_path / "early"
    d.mkdir()
    shutil.copytree(smoke_db.parent / "dustcollide-runs" / "aggregates", d / "dustcollide-runs" / "aggregates")
    spec = SMOKE.read_text().replace("velocities: [2.5, 10.0, 15.0]", "velocities: [15.0]")
    spec = spec.replace("duration: 4.0e-6", "duration: 8.0e-6")
    (d / "full.yaml").write_text(spec.replace("name: smoke", "name: full"))
    (d / "early.yaml").write_text(spec.replace("name: smoke", "name: early").replace(
        "  gap: 10.0e-9", "  gap: 10.0e-9\n  early_stop: {enabled: true, window: 0.3e-6}"))
    db = d / "dustcollide.sqlite"
    cli("run", d / "full.yaml", "--workers", "2", db=db)
    cli("run", d / "early.yaml", "--workers", "2", db=db)
    con = sqlite3.connect(db)
    got = {c: con.execute("SELECT geometry, n1, n_fragments, early_stopped, simulated_time FROM results "
                          "WHERE campaign = ? ORDER BY geometry", (c,)).fetchall() for c in ("full", "early")}
    con.close()
    for (g, n1, nf, stopped, t), (g2, n1_full, nf_full, stopped_full, t_full) in zip(got["early"], got["full"]):
        assert g == g2 and stopped == 1 and stopped_full == 0
        assert t < t_full == pytest.approx(8.0e-6)
        # settled is not frozen: a loose dimer may still break or two monomers meet later, so
        # allow the growth ratio 0.01 (one grain of 100) and the fragment count 5 %
        assert abs(n1 - n1_full) <= 1 and abs(nf - nf_full) <= 0.05 * nf_full
    con = sqlite3.connect(db)
    for key, t_end in con.execute("SELECT key, simulated_time FROM results WHERE campaign = 'early'"):
        window = con.execute("SELECT DISTINCT t.n1, t.n_fragments FROM timeseries t JOIN runs r "
                             "ON r.id = t.run_id WHERE r.key = ? AND t.time >= ?",
                             (key, t_end - 0.3e-6 - 1e-12)).fetchall()
        assert len(window) == 1                  # unchanged over the whole window
    con.close()
