"""Velocity searches and sweeps end to end: real SQLite files, real worker processes.

A search's state lives only in the stored runs, so a driver stopped between or inside rounds,
or two drivers at once, end with the same velocities and outcomes as one uninterrupted run."""
import json
import shutil
import sqlite3
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from conftest import cli_in_process as cli

CLI = [sys.executable, "-m", "dustcollide"]
SEARCH = {"name": "search", "aggregates": {"n_grains": 40, "filling_factor": 0.24, "seed": 7},
          "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
          "geometries": ["sph-sph"],
          "velocities": {"search": {"range": [0.25, 4.0], "initial": [0.25, 2.0, 4.0],
                                    "tolerance": 0.5, "max_rounds": 5}},
          "run": {"duration": 0.6e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}}


def write(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec))
    return path


def runs_of(db: Path):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT velocity, replica, status, n1, n_fragments, attempts FROM results "
                       "ORDER BY velocity, replica").fetchall()
    con.close()
    return rows


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """The search run once, uninterrupted."""
    d = tmp_path_factory.mktemp("search")
    spec = write(d / "s.yaml", SEARCH)
    res = cli("run", spec, "--workers", "2", "--db", d / "db.sqlite", cwd=d)
    assert res.returncode == 0, res.stderr
    return d


def fresh(searched, tmp_path) -> Path:
    d = tmp_path / "again"
    shutil.copytree(searched / "dustcollide-runs" / "aggregates", d / "dustcollide-runs" / "aggregates")
    write(d / "s.yaml", SEARCH)
    return d


def test_search_converges_with_few_runs_and_says_so(searched, tmp_path):
    db = searched / "db.sqlite"
    rows = runs_of(db)
    velocities = [v for v, *_ in rows]
    assert all(s == "done" for _, _, s, *_ in rows)
    assert len(velocities) == len(set(velocities)) < 3 + 4 * 2    # under the search's upper bound
    step = 0.5 / 4
    assert all(abs(v / step - round(v / step)) < 1e-9 for v in velocities)   # on the key grid
    rep = json.loads(cli("report", "--json", "--db", db, cwd=tmp_path).stdout)
    g = rep["geometries"]["sph-sph"]
    assert g["search"]["converged"] and g["search"]["rounds"] >= 2
    for k in ("v_fu", "v_gr"):  # located: the crossing lies in a bracket within the tolerance
        lo, hi = g[f"{k}_bracket"]
        assert hi - lo <= 0.5 + 1e-9 and lo <= g[k] <= hi
        assert lo in velocities and hi in velocities
    status = json.loads(cli("status", "--json", "--db", db, cwd=tmp_path).stdout)
    (s,) = status["search"]["search"]
    assert s["converged"] and [t["status"] for t in s["targets"]] == ["located", "located"]
    assert "converged" in cli("status", "--db", db, cwd=tmp_path).stdout
    # converged: running the spec again plans and runs nothing
    out = json.loads(cli("run", searched / "s.yaml", "--json", "--db", db, cwd=tmp_path).stdout)
    assert out["ran"] == {"done": 0, "failed": 0, "interrupted": 0} and runs_of(db) == rows
    plan = json.loads(cli("plan", searched / "s.yaml", "--json", "--db", db, cwd=tmp_path).stdout)
    assert plan["added"] == 0 and plan["grain_steps_upper_bound"] >= plan["grain_steps"]


def test_stopped_between_rounds_resume_finishes_the_same_search(searched, tmp_path):
    from dustcollide.campaign.db import open_database
    from dustcollide.campaign.scheduler import execute
    d = fresh(searched, tmp_path)
    db = d / "db.sqlite"
    assert json.loads(cli("plan", d / "s.yaml", "--json", "--db", db, cwd=d).stdout)["added"] == 3
    engine = open_database(str(db))
    counts = execute(engine, d / "dustcollide-runs" / "aggregates", ["search"])  # round 1 only:
    engine.dispose()                                                        # the driver stops here
    assert counts["done"] == 3
    status = json.loads(cli("status", "--json", "--db", db, cwd=d).stdout)
    assert not status["search"]["search"][0]["converged"]
    assert cli("resume", "--workers", "2", "--db", db, cwd=d).returncode == 0
    assert runs_of(db) == runs_of(searched / "db.sqlite")


def test_two_drivers_share_a_search(searched, tmp_path):
    d = fresh(searched, tmp_path)
    db = d / "db.sqlite"
    cli("plan", d / "s.yaml", "--db", db, cwd=d)
    procs = [subprocess.Popen([*CLI, "run", str(d / "s.yaml"), "--db", str(db)], cwd=d,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    got = runs_of(db)
    assert [r[:5] for r in got] == [r[:5] for r in runs_of(searched / "db.sqlite")]
    assert Counter(r[5] for r in got) == {1: len(got)}            # each run ran once


def test_sweep_is_the_cross_product_with_scaled_durations(tmp_path):
    spec = {"name": "sweep", "aggregates": {"n_grains": [30, 40], "filling_factor": 0.24, "seed": 5},
            "material": {"overrides": {"rolling_critical_displacement": [2.0e-10, 8.0e-10]}},
            "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
            "geometries": ["sph-sph"], "velocities": [2.5],
            "run": {"duration": 0.4e-6, "duration_reference_grains": 40, "checkpoint_interval": 0.1e-6,
                    "output_interval": 0.05e-6}}
    path = write(tmp_path / "sweep.yaml", spec)
    db = tmp_path / "db.sqlite"
    plan = json.loads(cli("plan", path, "--json", "--db", db, cwd=tmp_path).stdout)
    assert plan["added"] == 4
    assert cli("run", path, "--workers", "2", "--db", db, cwd=tmp_path).returncode == 0
    con = sqlite3.connect(db)
    rows = con.execute("SELECT n_grains_1, filling_factor, sweep, status FROM results").fetchall()
    steps = dict(con.execute("SELECT r.n_grains_1, o.steps FROM runs r JOIN outcomes o ON o.run_id = r.id"))
    con.close()
    sweeps = sorted(json.loads(s)["aggregates.n_grains"] * 1e12 + json.loads(s)[
        "material.rolling_critical_displacement"] * 1e10 for _, _, s, _ in rows)
    assert sweeps == [30e12 + 2, 30e12 + 8, 40e12 + 2, 40e12 + 8]
    assert {(n, phi, st) for n, phi, _, st in rows} == {(30, 0.24, "done"), (40, 0.24, "done")}
    # the duration is given for 40 grains and scales with the radius, ∝ N^(1/3)
    assert steps[40] == 8000 and steps[30] == round(0.4e-6 * (30 / 40) ** (1 / 3) / 50e-12)
    rep = json.loads(cli("report", "--json", "--db", db, cwd=tmp_path).stdout)
    assert rep["geometries"] == {} and len(rep["groups"]) == 4
    assert {json.dumps(g["sweep"], sort_keys=True) for g in rep["groups"]} == {
        json.dumps(json.loads(s), sort_keys=True) for _, _, s, _ in rows}
    # a sweep may gain points, not lose them
    spec["aggregates"]["n_grains"] = [30, 40, 50]
    assert json.loads(cli("plan", write(tmp_path / "more.yaml", spec), "--json", "--db", db,
                          cwd=tmp_path).stdout)["added"] == 2
    spec["aggregates"]["n_grains"] = [40, 50]
    res = cli("plan", write(tmp_path / "less.yaml", spec), "--db", db, cwd=tmp_path)
    assert res.returncode == 2 and "aggregates.n_grains" in res.stderr and "[30] missing" in res.stderr


def test_a_value_that_becomes_a_sweep_keeps_its_runs_and_reports_per_point(tmp_path):
    """n_grains 30, then [30, 40]: the 30-grain runs join the sweep (their `sweep` column set),
    the report and the figures keep the two sizes apart."""
    from dustcollide.campaign.db import open_database
    from dustcollide.campaign.figures import growth_ratio_data
    spec = {"name": "grow", "aggregates": {"n_grains": 30, "filling_factor": 0.24, "seed": 5},
            "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
            "geometries": ["sph-sph"], "velocities": [2.5, 10.0],
            "run": {"duration": 0.3e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}}
    db = tmp_path / "db.sqlite"
    assert cli("run", write(tmp_path / "a.yaml", spec), "--workers", "2", "--db", db, cwd=tmp_path).returncode == 0
    spec["aggregates"]["n_grains"] = [30, 40]
    assert cli("run", write(tmp_path / "b.yaml", spec), "--workers", "2", "--db", db, cwd=tmp_path).returncode == 0
    con = sqlite3.connect(db)
    rows = con.execute("SELECT n_grains_1, sweep, attempts FROM results ORDER BY n_grains_1").fetchall()
    con.close()
    assert [(n, json.loads(s), a) for n, s, a in rows] == [
        (n, {"aggregates.n_grains": n}, 1) for n in (30, 30, 40, 40)]      # nothing ran twice
    rep = json.loads(cli("report", "--json", "--db", db, cwd=tmp_path).stdout)
    assert sorted(g["sweep"]["aggregates.n_grains"] for g in rep["groups"]) == [30, 40]
    engine = open_database(str(db), create=False)
    curves = growth_ratio_data(engine, "grow")
    engine.dispose()
    assert sorted(curves) == ["sph-sph, n_grains = 30", "sph-sph, n_grains = 40"]
    assert all(c["replicas"] == [1, 1] for c in curves.values())


def test_a_run_failed_for_good_does_not_stall_its_search(searched, tmp_path):
    """At 2000 m/s grains overlap past the safe bound: that run fails. With no attempt left
    (--retry-limit 1) its velocity is over without an n_gr and the search goes on without it."""
    d = fresh(searched, tmp_path)
    spec = {**SEARCH, "velocities": {"search": {**SEARCH["velocities"]["search"], "range": [0.25, 2000.0],
                                                "initial": [0.25, 2.0, 4.0, 2000.0]}}}
    res = cli("run", write(d / "f.yaml", spec), "--workers", "2", "--retry-limit", "1",
              "--db", d / "db.sqlite", cwd=d)
    assert res.returncode == 1 and "v=2000" in res.stdout
    velocities = {v for v, *_ in runs_of(d / "db.sqlite")}
    assert velocities > {0.25, 2.0, 4.0, 2000.0}                   # later rounds were planned
    from dustcollide.campaign.db import open_database
    from dustcollide.campaign.plan import load_spec
    from dustcollide.campaign.stored import search_states
    engine = open_database(str(d / "db.sqlite"), create=False)
    (state,) = search_states(engine, load_spec(d / "f.yaml"), retry_limit=1).values()
    engine.dispose()
    assert state.converged and [t.status for t in state.targets] == ["located", "located"]
    assert state.failed == (2000.0,)
    # under the default limit of 3 attempts, the failed run is still to retry: not over yet
    status = json.loads(cli("status", "--json", "--db", d / "db.sqlite", cwd=d).stdout)
    assert not status["search"]["search"][0]["converged"]
