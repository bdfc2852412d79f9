"""The Python API (dustcollide.open, run_campaign, plan_campaign, material, pair) against the
command line's own output on the same database, and the example notebook executed in a fresh
kernel."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

import dustcollide
from conftest import ROOT, cli_in_process as cli, digest

SMOKE = ROOT / "campaigns" / "smoke.yaml"
TINY = {"name": "tiny", "aggregates": {"n_grains": 30, "filling_factor": 0.24, "seed": 5},
        "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
        "geometries": ["sph-sph"], "velocities": [2.5, 10.0],
        "run": {"duration": 0.6e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}}


def same(a, b):
    """Equal, floats bit for bit (NaN equal to NaN or to None: JSON writes NaN as null)."""
    if isinstance(a, float) and math.isnan(a):
        return b is None or (isinstance(b, float) and math.isnan(b))
    if isinstance(b, float) and math.isnan(b):
        return a is None
    return a == b


def plain(frame):
    """A DataFrame's rows as dicts of Python values (numpy scalars unwrapped)."""
    return [{k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
            for row in frame.to_dict(orient="records")]


def test_open_never_writes_and_reads_a_read_only_copy(smoke_db, tmp_path, read_only):
    folder = tmp_path / "db"
    folder.mkdir()
    import sqlite3
    src, dst = sqlite3.connect(smoke_db), sqlite3.connect(folder / "s.sqlite")
    src.backup(dst)
    src.close(), dst.close()
    before = digest(folder)
    s = dustcollide.open(folder / "s.sqlite")
    s.campaigns(), s.results(), s.critical_velocities()
    r = s.run(s.results().key[0])
    r.outcome, r.timeseries(), r.fragment_sizes(), r.final_state()
    s.engine.dispose()
    after = digest(folder)
    # the database's bytes are unchanged; in a writable folder SQLite's WAL reader may leave its
    # shared-memory index and an empty -wal beside it, nothing else
    assert after["s.sqlite"] == before["s.sqlite"]
    assert set(after) <= {"s.sqlite", "s.sqlite-wal", "s.sqlite-shm"}
    assert (folder / "s.sqlite-wal").stat().st_size == 0 if "s.sqlite-wal" in after else True
    for extra in set(after) - set(before):
        (folder / extra).unlink()
    ro = read_only(folder)
    s = dustcollide.open(ro / "s.sqlite")
    assert len(s.results()) == 6 and list(s.campaigns().name) == ["smoke"]
    s.engine.dispose()
    assert digest(folder) == before


def test_campaigns_results_and_critical_velocities_are_the_clis(smoke_db):
    s = dustcollide.open(smoke_db)
    status = json.loads(cli("status", "--db", smoke_db, "--json").stdout)["campaigns"]
    assert plain(s.campaigns()) == [{"name": n, "runs": sum(c.values()), **c} for n, c in status.items()]
    cli_rows = json.loads(cli("query", "SELECT * FROM results", "--db", smoke_db, "--json").stdout)
    api_rows = plain(s.results())
    assert len(api_rows) == len(cli_rows) == 6
    for a, c in zip(api_rows, cli_rows):
        assert a.keys() == c.keys() and all(same(a[k], c[k]) for k in a), (a, c)
    assert plain(s.results("smoke")) == api_rows
    report = json.loads(cli("report", "--db", smoke_db, "--json").stdout)
    cv = s.critical_velocities()
    assert list(cv.geometry) == [g["geometry"] for g in report["groups"]]
    for row, g in zip(plain(cv), report["groups"]):
        for k in ("v_fu", "v_gr"):
            assert same(row[k], g[k]) and same(row[f"{k}_bound"], g[f"{k}_bound"])
            ci = g[f"{k}_ci"] or [None, None]
            assert same(row[f"{k}_lo"], ci[0]) and same(row[f"{k}_hi"], ci[1])
        assert row["note"] == g["note"] and row["campaign"] == "smoke"
    with pytest.raises(dustcollide.UserError, match="campaign 'nope': unknown campaign"):
        s.results("nope")


def test_a_run_is_the_clis_export_and_query(smoke_db, tmp_path):
    s = dustcollide.open(smoke_db)
    key = s.results().key[3]
    run = s.run(key[:10])
    assert run.key == key and same(run.outcome["growth_ratio"], s.results().growth_ratio[3])
    ts = json.loads(cli("query", "SELECT t.time, t.n1, t.kinetic_energy FROM timeseries t JOIN runs r "
                                 f"ON r.id = t.run_id WHERE r.key = '{key}' ORDER BY t.step",
                        "--db", smoke_db, "--json").stdout)
    assert plain(run.timeseries()[["time", "n1", "kinetic_energy"]]) == ts
    fs = run.fragment_sizes()
    assert int((fs["size"] * fs["count"]).sum()) == 200          # every grain in one fragment
    state = run.final_state()
    out = tmp_path / "x.extxyz"
    assert cli("export", key[:12], "--format", "extxyz", "--db", smoke_db, "--out", out).returncode == 0
    lines = out.read_text().splitlines()
    header = lines[1]
    cols = np.array([ln.split() for ln in lines[2:]])
    assert len(cols) == len(state["x"]) == 200 and "origin" in header
    # extxyz: species, position [Å], velocity, origin, fragment id, radius per grain
    np.testing.assert_allclose(cols[:, 1:4].astype(float), state["x"] * 1e10, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(cols[:, 4:7].astype(float), state["v"], rtol=1e-12, atol=1e-12)
    assert np.array_equal(cols[:, -2].astype(int), state["fragment"])
    assert np.array_equal(cols[:, -3].astype(int), state["origin"])
    assert int(state["fragment"].max()) + 1 == int(fs["count"].sum())


def test_plan_and_run_campaign_are_the_clis(tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump(TINY))
    plan = dustcollide.plan_campaign(spec, db=tmp_path / "api.sqlite")
    via_cli = json.loads(cli("plan", spec, "--db", tmp_path / "cli.sqlite", "--json").stdout)
    assert plan == via_cli
    done = dustcollide.run_campaign(spec, db=tmp_path / "api.sqlite", workers=2)
    via_cli = json.loads(cli("run", spec, "--db", tmp_path / "cli.sqlite", "--workers", "2",
                             "--json").stdout)
    assert done == via_cli and done["ran"]["done"] == 2
    a = plain(dustcollide.open(tmp_path / "api.sqlite").results()[["key", "n1", "growth_ratio", "n_fragments"]])
    b = plain(dustcollide.open(tmp_path / "cli.sqlite").results()[["key", "n1", "growth_ratio", "n_fragments"]])
    assert a == b   # the same outcomes, bit for bit
    again = dustcollide.run_campaign(spec, db=tmp_path / "api.sqlite", workers=2)
    assert again["ran"]["done"] == 0   # nothing left: done runs are skipped
    resumed = dustcollide.resume_campaigns(db=tmp_path / "api.sqlite", campaign="tiny")
    assert resumed == json.loads(cli("resume", "--db", tmp_path / "cli.sqlite", "--campaign", "tiny",
                                     "--json").stdout)
    assert resumed["ran"]["done"] == 0 and resumed["campaigns"]["tiny"]["done"] == 2
    sql = "SELECT key, velocity, growth_ratio FROM results ORDER BY key"
    cols, rows = dustcollide.query(sql, tmp_path / "api.sqlite")
    assert [dict(zip(cols, r)) for r in rows] == json.loads(cli("query", sql, "--db", tmp_path / "cli.sqlite",
                                                                "--json").stdout)
    status = dustcollide.status_document(db=tmp_path / "api.sqlite")
    assert status == json.loads(cli("status", "--db", tmp_path / "cli.sqlite", "--json").stdout)


def test_bad_input_raises_the_clis_message(tmp_path):
    spec = tmp_path / "bad.yaml"
    spec.write_text(yaml.safe_dump({**TINY, "replicas": True}))
    line = cli("plan", spec, "--db", tmp_path / "db.sqlite").stderr.strip()
    with pytest.raises(dustcollide.UserError) as exc:
        dustcollide.plan_campaign(spec, db=tmp_path / "db.sqlite")
    assert line == f"error: {exc.value}" and "replicas: expected an integer" in line
    line = cli("run", spec, "--db", tmp_path / "db.sqlite", "--workers", "99").stderr.strip()
    with pytest.raises(dustcollide.UserError) as exc:
        dustcollide.run_campaign(spec, db=tmp_path / "db.sqlite", workers=99)
    assert line == f"error: {exc.value}" and "--workers 99" in line
    with pytest.raises(dustcollide.UserError, match="normal_damping: expected a number"):
        dustcollide.material(normal_damping="27.8")
    with pytest.raises(dustcollide.UserError, match="unknown material preset 'nope'"):
        dustcollide.material("nope")
    assert not (tmp_path / "db.sqlite").exists()


def test_material_and_pair_are_the_clis():
    m = dustcollide.material(normal_damping=55.6)
    assert m.normal_damping == 55.6 and m.equilibrium_overlap == dustcollide.material().equilibrium_overlap
    for v in (0.2, 1.0, 5.0):
        assert dustcollide.pair(v) == json.loads(cli("pair", "--velocity", v, "--json").stdout)
    # A = 55.6 Pa s captures the pair below 0.71 m/s (docs/model.md §8 T6): stuck at 0.6, not at 0.8
    assert dustcollide.pair(0.6, material=m)["stuck"] and not dustcollide.pair(0.8, material=m)["stuck"]
    assert dustcollide.pair(1.0, material=m)["restitution"] < dustcollide.pair(1.0)["restitution"]


def test_the_example_notebook_runs(tmp_path):
    """docs/example.ipynb in a fresh kernel, from docs/ as a reader opens it: a cell that raises
    fails the test."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    path = ROOT / "docs" / "example.ipynb"
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit it cleared"
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}}).execute()
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 5
