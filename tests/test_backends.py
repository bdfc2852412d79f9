"""The campaign on both database backends, SQLite and PostgreSQL: plan, run with 2 workers, kill and
resume, two drivers, read-only query, report, export. Real servers and processes: the PostgreSQL
tests need $DUSTCOLLIDE_TEST_POSTGRES (.ci/postgres-up.sh starts one on localhost; CI fails
without it). Every backend must store the same outcomes, bit for bit, as the SQLite reference."""
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from dustcollide.campaign.db import database_url

CLI = [sys.executable, "-m", "dustcollide"]
MINI = """\
name: mini
aggregates: {n_grains: 40, filling_factor: 0.24, seed: 11}
relaxation: {drag_duration: 0.2e-6, free_duration: 0.05e-6}
geometries: [sph-sph, c-par-v]
velocities: [2.5, 10.0]
run: {duration: 0.6e-6, checkpoint_interval: 0.1e-6, output_interval: 0.05e-6}
"""


def cli(*args, db, cwd, check=True, timeout=300):
    res = subprocess.run([*CLI, *map(str, args), "--db", str(db)], capture_output=True, text=True,
                         cwd=cwd, timeout=timeout)
    if check and res.returncode != 0:
        raise AssertionError(f"{args}: exit {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def fetch(db, sql):
    engine = sa.create_engine(database_url(str(db)))
    try:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(sa.text(sql)).all()]
    finally:
        engine.dispose()


def outcomes(db):
    """Everything a run stores that the physics decides, in a fixed order."""
    rows = fetch(db, "SELECT geometry, velocity, replica, seed, status, n1, growth_ratio, "
                     "n_fragments, n_monomers, simulated_time FROM results ORDER BY geometry, velocity")
    sizes = fetch(db, "SELECT r.geometry, r.velocity, f.size, f.count FROM fragment_sizes f "
                      "JOIN runs r ON r.id = f.run_id ORDER BY 1, 2, 3")
    series = fetch(db, "SELECT r.geometry, r.velocity, t.step, t.n1, t.n_contacts, t.kinetic_energy "
                       "FROM timeseries t JOIN runs r ON r.id = t.run_id ORDER BY 1, 2, 3")
    return rows, sizes, series


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The mini campaign on SQLite, one worker: what every backend must reproduce."""
    d = tmp_path_factory.mktemp("reference")
    (d / "mini.yaml").write_text(MINI)
    db = d / "dustcollide.sqlite"
    cli("run", d / "mini.yaml", db=db, cwd=d)
    return d, outcomes(db)


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request, tmp_path, reference):
    """(database, folder): a new database of that backend and a folder holding the spec and the
    reference's aggregate cache (saves the relaxations)."""
    ref_dir, _ = reference
    d = tmp_path / "work"
    shutil.copytree(ref_dir / "dustcollide-runs" / "aggregates", d / "dustcollide-runs" / "aggregates")
    (d / "mini.yaml").write_text(MINI)
    db = d / "dustcollide.sqlite" if request.param == "sqlite" else request.getfixturevalue("postgres_db")
    return db, d


def wait_for(db, sql, deadline):
    while time.time() < deadline:
        try:
            if fetch(db, sql)[0][0]:
                return True
        except sa.exc.SQLAlchemyError:  # not planned yet
            pass
        time.sleep(0.1)
    return False


def test_plan_run_query_report_export(backend, reference):
    db, d = backend
    plan = json.loads(cli("plan", d / "mini.yaml", "--json", db=db, cwd=d).stdout)
    assert plan["added"] == 4 and {r["status"] for r in plan["runs"]} == {"pending"}
    # derived seeds pass 2^31 and grain-step counts can pass it: 64-bit columns
    seeds = {s for (s,) in fetch(db, "SELECT seed FROM runs")}
    assert max(seeds) > 2**31
    out = json.loads(cli("run", d / "mini.yaml", "--workers", "2", "--json", db=db, cwd=d).stdout)
    assert out["ran"] == {"done": 4, "failed": 0, "interrupted": 0} and out["failed"] == []
    assert outcomes(db) == reference[1]
    # read-only query: rows exactly as stored; a write hidden in a CTE is refused, nothing changes
    sql = ("SELECT r.key, r.seed, o.growth_ratio, t.kinetic_energy FROM runs r JOIN outcomes o "
           "ON o.run_id = r.id JOIN timeseries t ON t.run_id = r.id ORDER BY r.key, t.step")
    rows = json.loads(cli("query", sql, "--json", db=db, cwd=d).stdout)
    stored = fetch(db, sql)
    assert [tuple(r.values()) for r in rows] == stored
    before = fetch(db, "SELECT key, status FROM runs ORDER BY key")
    res = cli("query", "WITH d AS (DELETE FROM runs RETURNING key) SELECT * FROM d", db=db, cwd=d,
              check=False)
    assert res.returncode == 2 and res.stderr.startswith("error: query:") and res.stderr.count("\n") == 1
    assert fetch(db, "SELECT key, status FROM runs ORDER BY key") == before
    rep = json.loads(cli("report", "--json", db=db, cwd=d).stdout)
    by = {(r["geometry"], r["velocity"]): r["growth_ratio"] for r in rep["runs"]}
    assert by == {(g, v): gr for g, v, _, _, _, _, gr, *_ in reference[1][0]}
    key = rows[0]["key"]
    path = Path(json.loads(cli("export", key[:10], "--format", "extxyz", "--out", d, "--json",
                               db=db, cwd=d).stdout)["path"])
    assert int(path.read_text().splitlines()[0]) == 80


def test_kill_then_resume(backend, reference):
    db, d = backend
    proc = subprocess.Popen([*CLI, "run", str(d / "mini.yaml"), "--workers", "2", "--db", str(db)],
                            cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert wait_for(db, "SELECT COUNT(*) FROM runs WHERE status = 'done'", time.time() + 120)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # the kill came mid-campaign (a run running, or, between one run's ingest and the next
    # claim, only pending ones)
    assert fetch(db, "SELECT COUNT(*) FROM runs WHERE status <> 'done'")[0][0] > 0
    cli("resume", db=db, cwd=d)
    assert outcomes(db) == reference[1]
    assert fetch(db, "SELECT COUNT(*), COUNT(DISTINCT run_id) FROM outcomes") == [(4, 4)]


def test_two_drivers_share_the_runs(backend, reference):
    db, d = backend
    cli("plan", d / "mini.yaml", db=db, cwd=d)
    procs = [subprocess.Popen([*CLI, "run", str(d / "mini.yaml"), "--db", str(db)], cwd=d,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert outcomes(db) == reference[1]
    assert {a for (a,) in fetch(db, "SELECT attempts FROM runs")} == {1}   # each run ran once


def test_postgresql_refusals_are_one_line(postgres_db, tmp_path):
    """A login the server refuses and a database it lacks: one line, exit 2, nothing made."""
    server = postgres_db.rsplit("/", 1)[0]
    host = server.split("@", 1)[1]
    for db, fragment in ((f"postgresql://nosuchrole@{host}/postgres", 'role "nosuchrole" does not exist'),
                         (f"{server}/nosuchdb", 'database "nosuchdb" does not exist')):
        (tmp_path / "mini.yaml").write_text(MINI)
        res = subprocess.run([*CLI, "run", str(tmp_path / "mini.yaml"), "--db", db], capture_output=True,
                             text=True, cwd=tmp_path)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and fragment in res.stderr, res.stderr
        assert "Traceback" not in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mini.yaml"]
