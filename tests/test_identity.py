"""A campaign name is bound to its physics; analysis and output cadence are not in the run key;
`reanalyse` applies a new analysis from the final snapshots, bit-identical to a fresh run;
`migrate` brings a schema-1 database up to date. Real SQLite files and worker processes."""
import json
import shutil
import sqlite3
from pathlib import Path

import pytest
import yaml

from conftest import cli_in_process as cli
from dustcollide.campaign.db import SCHEMA_VERSION
from dustcollide.kernel import ANALYSIS_VERSION

MINI = {"name": "mini", "aggregates": {"n_grains": 40, "filling_factor": 0.24, "seed": 7},
        "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
        "geometries": ["sph-sph", "c-par-v"], "velocities": [2.5, 10.0],
        "run": {"duration": 0.6e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}}
# another analysis: a looser connection, another large-fragment threshold, other τ ranges
OTHER = {"connect_distance": 1.55e-6, "large_fraction": 0.05, "angle_bins": 9,
         "tau_ranges": [[1, 5], [5, 40]]}


def write(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec))
    return path


def run_keys(db: Path) -> list[str]:
    con = sqlite3.connect(db)
    keys = sorted(k for (k,) in con.execute("SELECT key FROM runs"))
    con.close()  # an open connection would fold its WAL into the file later
    return keys


def one_row(db: Path, sql: str) -> tuple:
    con = sqlite3.connect(db)
    row = con.execute(sql).fetchone()
    con.close()
    return row


def dump(db: Path) -> list[str]:
    con = sqlite3.connect(db)
    lines = list(con.iterdump())
    con.close()
    return lines


def one_error_line(res, *fragments):
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """The mini campaign run once (default analysis); tests work on copies of its folder."""
    d = tmp_path_factory.mktemp("mini")
    spec = write(d / "mini.yaml", MINI)
    assert cli("run", spec, "--workers", "2", "--db", d / "db.sqlite", cwd=d).returncode == 0
    return d


def copy(ran, tmp_path) -> Path:
    """A copy of the campaign's folder whose database points at the copied run folders."""
    d = tmp_path / "copy"
    shutil.copytree(ran, d)
    con = sqlite3.connect(d / "db.sqlite")
    with con:
        con.execute("UPDATE runs SET workdir = replace(workdir, ?, ?)", (str(ran), str(d)))
    con.close()
    return d


def stored(db: Path):
    """Every stored value a run's analysis or physics decides (not wall times or provenance)."""
    con = sqlite3.connect(db)
    q = {"outcomes": "SELECT r.key, o.n1, o.n_reference, o.growth_ratio, o.n_fragments, o.n_monomers, "
                     "o.monomer_mass, o.large_fragment_mass, o.tau_small, o.tau_large, o.tau_small_se, "
                     "o.tau_large_se, o.tau_small_n, o.tau_large_n, o.steps, o.simulated_time, "
                     "o.early_stopped, o.max_overlap, o.analysis FROM outcomes o JOIN runs r "
                     "ON r.id = o.run_id ORDER BY r.key",
         "sizes": "SELECT r.key, f.size, f.count FROM fragment_sizes f JOIN runs r ON r.id = f.run_id "
                  "ORDER BY 1, 2",
         "angles": "SELECT r.key, a.bin, a.theta_lo, a.theta_hi, a.count FROM monomer_angles a JOIN runs r "
                   "ON r.id = a.run_id ORDER BY 1, 2",
         "series": "SELECT r.key, t.step, t.time, t.n1, t.n_fragments, t.n_contacts, t.kinetic_energy "
                   "FROM timeseries t JOIN runs r ON r.id = t.run_id ORDER BY 1, 2",
         "structures": "SELECT key, aggregate, stage, shape, n_grains, mean_coordination, "
                       "single_contact_fraction, radius_of_gyration FROM structures ORDER BY 1, 2, 3"}
    out = {k: con.execute(v).fetchall() for k, v in q.items()}
    con.close()
    return out


def test_a_name_is_bound_to_its_physics(ran, tmp_path):
    d = copy(ran, tmp_path)
    db = d / "db.sqlite"
    before = db.read_bytes()
    smaller = write(d / "n30.yaml", {**MINI, "aggregates": {**MINI["aggregates"], "n_grains": 30}})
    one_error_line(cli("plan", smaller, "--db", db, cwd=d), "campaign 'mini' is stored with other physics",
                   "aggregates.n_grains (40 stored, 30 now)", "--as NAME")
    assert db.read_bytes() == before
    harder = write(d / "stiff.yaml", {**MINI, "material": {"overrides": {"normal_damping": 55.6}}})
    one_error_line(cli("run", harder, "--db", db, cwd=d), "material.normal_damping (27.8 stored, 55.6 now)")
    assert db.read_bytes() == before
    # --as stores it as a campaign of its own; the first keeps its runs and its report
    out = json.loads(cli("plan", smaller, "--as", "mini-n30", "--json", "--db", db, cwd=d).stdout)
    assert out["campaign"] == "mini-n30" and out["added"] == 4
    rep = json.loads(cli("report", "--campaign", "mini", "--json", "--db", db, cwd=d).stdout)
    assert set(rep["geometries"]["sph-sph"]["replicas"].values()) == {1}
    one_error_line(cli("plan", smaller, "--as", "bad name", "--db", db, cwd=d), "--as 'bad name'")


def test_what_cannot_change_a_trajectory_plans_nothing(ran, tmp_path):
    d = copy(ran, tmp_path)
    db = d / "db.sqlite"
    variants = {"analysis": {**MINI, "analysis": OTHER},
                "cadence": {**MINI, "run": {**MINI["run"], "checkpoint_interval": 0.2e-6,
                                            "output_interval": 0.1e-6}},
                "description": {**MINI, "description": "the same study, described"}}
    for name, spec in variants.items():
        out = json.loads(cli("plan", write(d / f"{name}.yaml", spec), "--json", "--db", db, cwd=d).stdout)
        assert out["added"] == 0 and {r["status"] for r in out["runs"]} == {"done"}, name
    # a campaign may grow: one more velocity adds its runs
    out = json.loads(cli("plan", write(d / "more.yaml", {**MINI, "velocities": [2.5, 5.0, 10.0]}),
                         "--json", "--db", db, cwd=d).stdout)
    assert out["added"] == 2
    # with the early stop on, the output cadence is its clock: part of the physics
    early = {**MINI, "name": "early", "run": {**MINI["run"], "early_stop": {"enabled": True, "window": 0.2e-6}}}
    cli("plan", write(d / "early.yaml", early), "--db", db, cwd=d)
    early["run"] = {**early["run"], "output_interval": 0.1e-6}
    one_error_line(cli("plan", write(d / "early2.yaml", early), "--db", db, cwd=d),
                   "run.output_interval (5e-08 stored, 1e-07 now)")


def test_reanalyse_equals_a_fresh_run_and_resumes(ran, tmp_path):
    d = copy(ran, tmp_path)
    db = d / "db.sqlite"
    other = write(d / "other.yaml", {**MINI, "analysis": OTHER})
    res = cli("plan", other, "--db", db, cwd=d)
    assert "4 finished run(s) of mini were analysed with other settings" in res.stderr
    # a run whose snapshot cannot be read fails alone, with its reason; the others are done
    con = sqlite3.connect(db)
    (victim,) = con.execute("SELECT workdir FROM runs ORDER BY id LIMIT 1").fetchone()
    con.close()
    final = Path(victim) / "final.npz"
    final.rename(final.with_suffix(".keep"))
    res = cli("reanalyse", other, "--json", "--db", db, cwd=d)
    assert res.returncode == 1
    out = json.loads(res.stdout)
    assert out["reanalysed"] == 3 and len(out["failed"]) == 1 and "final.npz" in out["failed"][0]["error"]
    final.with_suffix(".keep").rename(final)
    out = json.loads(cli("reanalyse", other, "--json", "--db", db, cwd=d).stdout)
    assert out["reanalysed"] == 1 and out["already"] == 3       # it goes on where it stopped
    out = json.loads(cli("reanalyse", other, "--json", "--db", db, cwd=d).stdout)
    assert out["reanalysed"] == 0 and out["already"] == 4
    got = stored(db)
    analyses = {r[-1] for r in got["outcomes"]}  # the database records the analysis each used
    assert len(analyses) == 1
    assert json.loads(analyses.pop()) == {**OTHER, "angle_normalisation": "per-bin",
                                       "version": ANALYSIS_VERSION}
    # a fresh campaign with that analysis from the start (same aggregates: copied cache)
    f = tmp_path / "fresh"
    shutil.copytree(d / "dustcollide-runs" / "aggregates", f / "dustcollide-runs" / "aggregates")
    assert cli("run", write(f / "other.yaml", {**MINI, "analysis": OTHER}), "--workers", "2",
               "--db", f / "db.sqlite", cwd=f).returncode == 0
    fresh = stored(f / "db.sqlite")
    assert got == fresh
    assert len(got["angles"]) == 4 * 9                      # the new analysis' 9 angle bins
    before = stored(ran / "db.sqlite")
    assert before["outcomes"] != got["outcomes"]            # and it did change something
    # the exported labels follow the new connection
    for key in run_keys(db):
        a = json.loads(cli("export", key[:12], "--format", "extxyz", "--out", tmp_path / "a.xyz",
                           "--force", "--json", "--db", db, cwd=d).stdout)["path"]
        b = json.loads(cli("export", key[:12], "--format", "extxyz", "--out", tmp_path / "b.xyz",
                           "--force", "--json", "--db", f / "db.sqlite", cwd=f).stdout)["path"]
        assert Path(a).read_text().splitlines()[2:] == Path(b).read_text().splitlines()[2:]


def _make_schema_1(db: Path):
    """Turn a schema-2 database into what schema 1 stored: keys hashing the whole run spec
    (analysis and output cadence included), no τ errors, no physics binding."""
    import hashlib
    from dustcollide.schemas.campaign import RunSpec, canonical_json
    con = sqlite3.connect(db)
    with con:
        con.execute("DROP VIEW results")
        con.execute("DROP VIEW structures")
        con.execute("DROP TABLE aggregate_structures")
        for col in ("tau_small_se", "tau_large_se", "tau_small_n", "tau_large_n", "analysis"):
            con.execute(f"ALTER TABLE outcomes DROP COLUMN {col}")
        con.execute("ALTER TABLE campaigns DROP COLUMN physics_json")
        for col in ("filling_factor", "sweep"):
            con.execute(f"ALTER TABLE runs DROP COLUMN {col}")
        for rid, spec_json in con.execute("SELECT id, spec_json FROM runs").fetchall():
            rs = RunSpec.model_validate_json(spec_json)
            old_key = hashlib.sha256(canonical_json(rs.model_dump(mode="json")).encode()).hexdigest()
            con.execute("UPDATE runs SET key = ? WHERE id = ?", (old_key, rid))
        con.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
        from dustcollide.campaign.db import RESULTS_VIEW
        view = RESULTS_VIEW
        for col in ("o.tau_small_se AS tau_small_se, ", "o.tau_large_se AS tau_large_se,\n       ",
                    "o.tau_small_n AS tau_small_n, ", "o.tau_large_n AS tau_large_n, ",
                    " r.filling_factor AS filling_factor,\n       r.sweep AS sweep,"):
            view = view.replace(col, "")
        con.execute(view)
    con.close()


def test_migrate_a_schema_1_database(ran, tmp_path):
    d = copy(ran, tmp_path)
    db = d / "db.sqlite"
    keys = run_keys(db)
    values = stored(db)
    _make_schema_1(db)
    before = db.read_bytes()
    one_error_line(cli("status", "--db", db, cwd=d), "schema version 1 (older)", "dustcollide migrate")
    one_error_line(cli("run", d / "mini.yaml", "--db", db, cwd=d), "dustcollide migrate")
    assert db.read_bytes() == before
    out = json.loads(cli("migrate", "--json", "--db", db, cwd=d).stdout)
    assert out["from"] == 1 and out["to"] == SCHEMA_VERSION
    (tmp_path / "before.sqlite").write_bytes(before)
    assert dump(Path(out["backup"])) == dump(tmp_path / "before.sqlite")   # the copy kept
    assert run_keys(db) == keys
    after = stored(db)
    assert {k: v for k, v in after.items() if k not in ("outcomes", "structures")} == \
        {k: v for k, v in values.items() if k not in ("outcomes", "structures")}
    # the structure as far as the old outcomes kept it: relaxed coordination, no R_g, no built
    assert [r[:7] + (None,) for r in values["structures"] if r[2] == "relaxed"] == after["structures"]
    assert len(after["structures"]) == 8 and "radius of gyration" in " ".join(out["notes"])
    # run plans nothing; the outcomes were made by analysis version 1: reanalyse redoes them
    res = cli("run", d / "mini.yaml", "--json", "--db", db, cwd=d)
    assert json.loads(res.stdout)["ran"] == {"done": 0, "failed": 0, "interrupted": 0}
    assert "by an older analysis" in res.stderr
    out = json.loads(cli("reanalyse", d / "mini.yaml", "--json", "--db", db, cwd=d).stdout)
    assert out["reanalysed"] == 4
    assert stored(db) == values
    con = sqlite3.connect(db)
    assert set(con.execute("SELECT filling_factor, sweep FROM results").fetchall()) == {(0.24, "{}")}
    con.close()
    assert json.loads(cli("migrate", "--json", "--db", db, cwd=d).stdout)["from"] == SCHEMA_VERSION


def test_structure_of_the_aggregates_is_queryable(ran, tmp_path):
    """Each run records both initial aggregates as built and as relaxed; the built ones are the
    random-attachment aggregates of the run's seeds, built here again; the report averages them
    over the distinct aggregates of each curve."""
    from dustcollide.kernel.aggregate import aggregate_structure, attachment_distance, build_aggregate
    from dustcollide.schemas.campaign import RunSpec
    db = ran / "db.sqlite"
    con = sqlite3.connect(db)
    rows = con.execute("SELECT s.key, s.aggregate, s.stage, s.shape, s.n_grains, s.mean_coordination, "
                       "s.single_contact_fraction, s.radius_of_gyration, r.spec_json FROM structures s "
                       "JOIN runs r ON r.key = s.key ORDER BY 1, 2, 3").fetchall()
    con.close()
    assert len(rows) == 4 * 2 * 2
    for key, k, stage, shape, n, mc, single, rg, spec_json in rows:
        spec = RunSpec.model_validate_json(spec_json)
        agg = spec.geometry.aggregates[k - 1]
        assert shape == agg.shape.kind and n == 40
        if stage == "built":
            semi = agg.shape.semi_axes(n, 0.24, spec.material.radius)
            x = build_aggregate(semi, n, spec.material.radius, attachment_distance(spec.material),
                                spec.seeds[k - 1])
            assert (mc, single, rg) == tuple(aggregate_structure(spec.material, x)[f] for f in
                                             ("mean_coordination", "single_contact_fraction",
                                              "radius_of_gyration"))
        assert mc >= 2 * (n - 1) / n and 0 <= single < 1 and 0 < rg < 10 * spec.material.radius
    rep = json.loads(cli("report", "--json", "--db", db, "--out", tmp_path / "rep", cwd=ran).stdout)
    for g in rep["groups"]:
        assert [(e["aggregate"], e["stage"], e["aggregates"]) for e in g["structure"]] == \
            [(1, "built", 1), (1, "relaxed", 1), (2, "built", 1), (2, "relaxed", 1)]
        # both velocities of the one replica start from the same aggregates: the mean is theirs
        mine = [r for r in rows if json.loads(r[8])["geometry"]["slug"] == g["geometry"]]
        assert g["structure"][0]["radius_of_gyration"] == mine[0][7]
    assert "## Structure of the initial aggregates" in (tmp_path / "rep" / "report.md").read_text()


def test_report_over_campaigns_of_other_sizes(ran, tmp_path):
    """Campaigns that differ only in N make one size series; each point is its campaign's own
    v_fu and v_gr. Campaigns with other physics are refused, naming the field."""
    d = copy(ran, tmp_path)
    db = d / "db.sqlite"
    names = ["mini"]
    for n in (20, 30):
        spec = {**MINI, "name": f"mini-n{n}", "aggregates": {**MINI["aggregates"], "n_grains": n}}
        assert cli("run", write(d / f"n{n}.yaml", spec), "--workers", "2", "--db", db, cwd=d).returncode == 0
        names.append(f"mini-n{n}")
    args = [a for name in names for a in ("--campaign", name)]
    rep = json.loads(cli("report", *args, "--json", "--db", db, "--out", tmp_path / "series", cwd=d).stdout)
    assert rep["campaigns"] == names
    own = {name: json.loads(cli("report", "--campaign", name, "--json", "--db", db, cwd=d).stdout)
           for name in names}
    assert {sw["geometry"] for sw in rep["sweeps"]} == {"sph-sph", "c-par-v"}
    for sw in rep["sweeps"]:
        assert sw["axis"] == "aggregates.n_grains" and [p["x"] for p in sw["points"]] == [20, 30, 40]
        for p, name in zip(sw["points"], ["mini-n20", "mini-n30", "mini"]):
            g = own[name]["geometries"][sw["geometry"]]
            assert (p["v_fu"], p["v_gr"], p["v_fu_bound"], p["v_gr_bound"]) == \
                (g["v_fu"], g["v_gr"], g["v_fu_bound"], g["v_gr_bound"])
        assert set(sw["fits"]) == {"v_fu", "v_gr"}
    assert {r["campaign"] for r in rep["runs"]} == set(names) and len(rep["runs"]) == 12
    assert (tmp_path / "series" / "report.md").exists()
    assert list((tmp_path / "series").glob("*.png"))  # the size figure(s)
    damped = {**MINI, "name": "mini-damped", "material": {"overrides": {"normal_damping": 55.6}}}
    cli("plan", write(d / "damped.yaml", damped), "--db", db, cwd=d)
    one_error_line(cli("report", "--campaign", "mini", "--campaign", "mini-damped", "--db", db, cwd=d),
                   "--campaign 'mini-damped'", "material.normal_damping (27.8 stored, 55.6 now)")


def test_a_longer_window_goes_on_from_the_shorter_window_s_checkpoint(tmp_path):
    """docs/calibration/seed_checkpoints.py: a run stopped early by a short window, carried on
    from its last checkpoint under a longer one, ends as the longer window's fresh run does, bit
    for bit; a copy with other physics is refused."""
    import subprocess
    import sys
    script = Path(__file__).resolve().parents[1] / "docs" / "calibration" / "seed_checkpoints.py"
    run = {"duration": 4.0e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}
    short = {**MINI, "name": "short", "geometries": ["sph-sph"], "velocities": [10.0],
             "run": {**run, "early_stop": {"enabled": True, "window": 0.2e-6}}}
    long = {**short, "name": "long", "run": {**run, "early_stop": {"enabled": True, "window": 0.6e-6}}}
    seeded, fresh = tmp_path / "seeded", tmp_path / "fresh"
    seeded.mkdir(), fresh.mkdir()
    db = seeded / "db.sqlite"
    assert cli("run", write(seeded / "short.yaml", short), "--db", db, cwd=seeded).returncode == 0
    t_stop, early = one_row(db, "SELECT simulated_time, early_stopped FROM outcomes")
    assert early == 1 and t_stop < 4.0e-6
    for name, spec in (("long", long), ("other", {**long, "name": "other", "velocities": [10.0],
                                                  "aggregates": {**MINI["aggregates"], "seed": 8}})):
        assert cli("plan", write(seeded / f"{name}.yaml", spec), "--db", db, cwd=seeded).returncode == 0
    res = subprocess.run([sys.executable, script, db, "short", "other"], capture_output=True, text=True)
    assert res.returncode == 1 and "more than a longer early-stop window" in res.stderr
    res = subprocess.run([sys.executable, script, db, "short", "long"], capture_output=True, text=True)
    assert res.returncode == 0 and "from " in res.stdout, res.stderr
    assert cli("run", seeded / "long.yaml", "--db", db, cwd=seeded).returncode == 0
    (folder,) = one_row(db, "SELECT r.workdir FROM runs r JOIN campaigns c ON c.id = r.campaign_id "
                            "WHERE c.name = 'long'")
    start = json.loads((Path(folder) / "progress.json").read_text())["start_step"]
    assert 0 < start * 5e-11 < t_stop  # it went on from the short run's last checkpoint
    assert cli("run", write(fresh / "long.yaml", long), "--db", fresh / "db.sqlite", cwd=fresh).returncode == 0
    a, b = stored(db), stored(fresh / "db.sqlite")
    keep = set(run_keys(fresh / "db.sqlite"))
    for table in ("outcomes", "sizes", "angles", "series"):
        assert [r for r in a[table] if r[0] in keep] == b[table] and b[table], table
