"""Malformed specs and command lines: each gives exit code 2, exactly one line on
stderr that names the field (dotted path) or the file and what was expected, nothing on stdout
with --json, no traceback, and leaves an existing database byte-identical."""
import copy
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import cli_in_process
from dustcollide.campaign.db import SCHEMA_VERSION

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "campaigns" / "smoke.yaml"
CLI = [sys.executable, "-m", "dustcollide"]
BASE = yaml.safe_load(SMOKE.read_text())


def cli(*args, cwd):
    """In process, through the real entry point (fast); test_bad_input_in_a_real_process checks
    that a separate interpreter behaves the same."""
    return cli_in_process(*args, cwd=cwd)


def cli_subprocess(*args, cwd):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def snapshot(db: Path):
    wal = Path(f"{db}-wal")
    return db.read_bytes(), wal.read_bytes() if wal.exists() else None


def assert_unchanged(db: Path, before):
    data, wal = snapshot(db)
    assert data == before[0], f"{db} changed"
    if wal is not None:  # an empty WAL (no frames: at most its 32-byte header) changes nothing
        assert len(wal) <= 32, f"{db}-wal holds frames"


def assert_bad_input(res, *fragments):
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert res.stdout == "", res.stdout
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    line = lines[0]
    assert line.startswith("error: ") and "Traceback" not in line, line
    for f in fragments:
        assert f in line, (f, line)
    return line


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """A real database (the smoke campaign planned: cheap)."""
    folder = tmp_path_factory.mktemp("planned")
    db = folder / "dustcollide.sqlite"
    res = cli("plan", SMOKE, "--db", db, "--json", cwd=folder)
    assert res.returncode == 0, res.stderr
    return db


def spec_with(**changes):
    """The smoke spec with dotted-path changes (a value of ... deletes the key)."""
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        *head, last = path.split("__")
        node = d
        for h in head:
            node = node.setdefault(h, {})
        node[last] = value
    return yaml.safe_dump(d, sort_keys=False)


def geometry(**kw):
    g = {"slug": "custom", "aggregates": [{}, {}]}
    g.update(kw)
    return g


# (id, spec text, fragments the stderr line must hold)
SPECS = [
    ("invalid-yaml", "name: smoke\ngeometries: [sph-sph\nvelocities: [1]\n", [":3: invalid YAML"]),
    ("top-level-list", "- sph-sph\n- 2.5\n", ["(top level): expected a mapping", "got list"]),
    ("empty-document", "", ["(top level): expected a mapping"]),
    ("velocities-wrong-type", spec_with(velocities="fast"), ["velocities:", "valid list"]),
    ("n-grains-wrong-type", spec_with(aggregates__n_grains="many"), ["aggregates.n_grains:", "integer"]),
    ("unknown-top-level-key", spec_with(speed=3), ["speed: unknown field; expected one of name,"]),
    ("unknown-nested-key", spec_with(run__dtt=1e-12), ["run.dtt: unknown field; expected one of dt,"]),
    ("unknown-geometry-slug", spec_with(geometries=["sph-sph", "sph-cube"]),
     ["geometries.1: unknown geometry slug 'sph-cube'; expected one of sph-sph"]),
    ("repeated-geometry", spec_with(geometries=["sph-sph", "sph-sph"]), ["geometries: geometry slugs repeat"]),
    ("empty-velocities", spec_with(velocities=[]), ["velocities: expected at least one velocity"]),
    # velocity searches and sweeps
    ("search-range-reversed", spec_with(velocities={"search": {"range": [15.0, 2.5]}}),
     ["velocities.search.range: expected 0 < low < high", "(got [15.0, 2.5])"]),
    ("search-range-not-positive", spec_with(velocities={"search": {"range": [0.0, 5.0]}}),
     ["velocities.search.range: expected 0 < low < high", "(got [0.0, 5.0])"]),
    ("search-initial-outside", spec_with(velocities={"search": {"range": [2.5, 15.0], "initial": [2.5, 20.0]}}),
     ["velocities.search.initial: 20.0 lies outside range [2.5, 15.0]"]),
    ("search-target-outside", spec_with(velocities={"search": {"range": [2.5, 15.0], "targets": [1.5, 2.5]}}),
     ["velocities.search.targets: 2.5 lies outside (0, 2]"]),
    ("search-tolerance", spec_with(velocities={"search": {"range": [2.5, 15.0], "tolerance": 0}}),
     ["velocities.search.tolerance: expected a positive velocity"]),
    ("search-max-rounds", spec_with(velocities={"search": {"range": [2.5, 15.0], "max_rounds": 0}}),
     ["velocities.search.max_rounds: expected at least 1"]),
    ("search-tolerance-tiny", spec_with(velocities={"search": {"range": [2.5, 15.0], "tolerance": 1e-9}}),
     ["velocities.search.tolerance: expected at least 0.001 m/s"]),
    ("search-initial-count-too-dense", spec_with(velocities={"search": {"range": [2.5, 2.6], "initial": 5}}),
     ["velocities.search.initial: that many velocities over [2.5, 2.6] do not stay distinct"]),
    ("search-initial-nearly-equal", spec_with(velocities={"search": {"range": [2.5, 15.0],
                                                                     "initial": [2.5, 2.50000000001]}}),
     ["velocities.search.initial: expected velocities that differ in the first 10 decimals"]),
    ("scaled-duration-below-a-step", spec_with(run__duration=1e-10, run__duration_reference_grains=20000),
     ["run.duration_reference_grains: the duration scales to", "below one time step"]),
    ("sweep-same-runs", spec_with(aggregates__n_grains=[100, 200],
                                  geometries=[geometry(aggregates=[{"n_grains": 150}, {"n_grains": 150}])]),
     ["sweep points", "give the same runs"]),
    ("sweep-duplicates", spec_with(aggregates__n_grains=[100, 300, 100]),
     ["aggregates.n_grains: values repeat in the sweep [100, 300, 100]"]),
    ("sweep-material-duplicates", spec_with(material={"overrides": {"normal_damping": [18.5, 18.5]}}),
     ["material.overrides.normal_damping: values repeat in the sweep"]),
    ("sweep-not-sweepable", spec_with(run__dt=[50e-12, 25e-12]),
     ["run.dt: a list, but run.dt cannot be swept; expected one value"]),
    ("sweep-seed", spec_with(aggregates__seed=[1, 2]),
     ["aggregates.seed: a list, but aggregates.seed cannot be swept"]),
    ("sweep-too-large", spec_with(aggregates__n_grains=list(range(100, 100 + 2 * 20000, 2)),
                                  velocities=list(range(1, 9))),
     ["plans 320000 runs", "expected at most 100000"]),
    ("negative-velocity", spec_with(velocities=[2.5, -1.0]), ["velocities:", "expected a positive"]),
    ("repeated-velocities", spec_with(velocities=[2.5, 2.5]), ["velocities:", "expected each velocity once"]),
    ("n-below-1", spec_with(aggregates__n_grains=0), ["aggregates.n_grains:", "greater than or equal to 1"]),
    ("phi-zero", spec_with(aggregates__filling_factor=0.0), ["aggregates.filling_factor:", "greater than 0"]),
    ("phi-above-0.74", spec_with(aggregates__filling_factor=0.8),
     ["aggregates.filling_factor:", "less than or equal to 0.74"]),
    ("dt-above-tenth-of-contact-period", spec_with(run__dt=2e-9),
     ["run.dt: expected at most a tenth of the contact period"]),
    ("relaxation-dt-too-large", spec_with(relaxation__dt=2e-9), ["relaxation.dt: expected at most a tenth"]),
    ("duration-shorter-than-a-step", spec_with(run__duration=1e-12),
     ["run.duration: expected at least one time step"]),
    ("nan-material-parameter", spec_with(material__overrides={"surface_energy": float("nan")}),
     ["material.overrides.surface_energy: expected a finite number"]),
    ("unknown-material-preset", spec_with(material__preset="granite"),
     ["material.preset: unknown material preset 'granite'; expected one of silica-0.76um"]),
    ("unknown-override-field", spec_with(material__overrides={"colour": 1.0}),
     ["material.overrides.colour: unknown material field; expected one of"]),
    ("poisson-ratio-0.5", spec_with(material__overrides={"poisson_ratio": 0.5}),
     ["material.overrides.poisson_ratio:", "less than 0.5"]),
    ("poisson-ratio-minus-1", spec_with(material__overrides={"poisson_ratio": -1.0}),
     ["material.overrides.poisson_ratio:", "greater than -1"]),
    ("negative-radius", spec_with(material__overrides={"radius": -1e-6}),
     ["material.overrides.radius:", "greater than 0"]),
    ("zero-length-axis", spec_with(geometries=["sph-sph", geometry(aggregates=[{"orientation": {"axis": [0, 0, 0]}}, {}])]),
     ["geometries.1.aggregates.0.orientation.axis: expected a vector of nonzero length"]),
    ("aspect-ratio-zero", spec_with(geometries=[geometry(aggregates=[{}, {"shape": {"kind": "spheroid", "aspect_ratio": 0}}])]),
     ["geometries.0.aggregates.1.shape.aspect_ratio:", "greater than 0"]),
    ("aspect-ratio-negative", spec_with(geometries=[geometry(aggregates=[{}, {"shape": {"kind": "spheroid", "aspect_ratio": -2}}])]),
     ["geometries.0.aggregates.1.shape.aspect_ratio:", "greater than 0"]),
    ("spheroid-without-aspect-ratio", spec_with(geometries=[geometry(aggregates=[{}, {"shape": {"kind": "spheroid"}}])]),
     ["geometries.0.aggregates.1.shape.aspect_ratio: required for kind 'spheroid'"]),
    ("unknown-aggregate-key", spec_with(geometries=[geometry(aggregates=[{"colour": "red"}, {}])]),
     ["geometries.0.aggregates.0.colour: unknown field; expected one of shape, orientation"]),
    ("aggregate-phi-above-0.74", spec_with(geometries=[geometry(aggregates=[{"filling_factor": 0.9}, {}])]),
     ["geometries.0.aggregates.0.filling_factor:", "0.74"]),
    ("replicas-zero", spec_with(replicas=0), ["replicas:", "greater than or equal to 1"]),
    ("bad-campaign-name", spec_with(name="my campaign"), ["name:", "pattern", "'my campaign'"]),
    ("negative-impact-parameter", spec_with(geometries=[geometry(impact_parameter=-1e-7)]),
     ["geometries.0.impact_parameter:", "greater than or equal to 0"]),
]


# `run` validates through the same load_spec: a few cases suffice there (keeps the suite fast)
RUN_TOO = {"invalid-yaml", "unknown-nested-key", "dt-above-tenth-of-contact-period", "zero-length-axis"}


@pytest.mark.parametrize("command, text, fragments",
                         [("plan", *c[1:]) for c in SPECS] + [("run", *c[1:]) for c in SPECS if c[0] in RUN_TOO],
                         ids=[f"plan-{c[0]}" for c in SPECS] + [f"run-{c[0]}" for c in SPECS if c[0] in RUN_TOO])
def test_bad_spec(planned, tmp_path, command, text, fragments):
    spec = tmp_path / "spec.yaml"
    spec.write_text(text)
    before = snapshot(planned)
    res = cli(command, spec, "--db", planned, "--json", cwd=tmp_path)
    line = assert_bad_input(res, str(spec), *fragments)
    assert_unchanged(planned, before)
    assert list(tmp_path.iterdir()) == [spec], line  # no database, no run folder created


def test_catalogue_is_large_enough():
    assert len(SPECS) + len(COMMANDS) >= 25


def test_line_numbers_point_at_the_field(planned, tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text(SMOKE.read_text().replace("  dt: 50.0e-12", "  dt: -1.0"))
    line = assert_bad_input(cli("plan", spec, "--db", planned, cwd=tmp_path))
    n = next(i for i, t in enumerate(spec.read_text().splitlines(), 1) if "dt: -1.0" in t)
    assert f"{spec}:{n}: run.dt: Input should be greater than 0 (got -1.0)" in line
    spec.write_text(SMOKE.read_text().replace("  filling_factor: 0.24", "  filling_factor: 0.9"))
    line = assert_bad_input(cli("plan", spec, "--db", planned, cwd=tmp_path))
    n = next(i for i, t in enumerate(spec.read_text().splitlines(), 1) if "filling_factor: 0.9" in t)
    assert f"{spec}:{n}: aggregates.filling_factor:" in line
    spec.write_text(SMOKE.read_text().replace("velocities: [2.5, 10.0, 15.0]",
                                              "velocities: [2.5, 10.0, 15.0]\nspeed: 3"))
    line = assert_bad_input(cli("plan", spec, "--db", planned, cwd=tmp_path))
    n = next(i for i, t in enumerate(spec.read_text().splitlines(), 1) if t.startswith("speed"))
    assert f"{spec}:{n}: speed: unknown field" in line


def test_format_validation_error_names_paths():
    from dustcollide.campaign.plan import load_spec
    from dustcollide.campaign.errors import UserError
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.yaml"
        p.write_text("name: x\ngeometries: [sph-sph]\nvelocities: [1.0]\nmaterial:\n"
                     "  overrides:\n    poisson_ratio: .nan\n")
        with pytest.raises(UserError, match=r"s\.yaml:6: material\.overrides\.poisson_ratio: "
                                            r"expected a finite number \(got nan\)"):
            load_spec(p)


# command lines: (id, args with DB for the planned database, fragments)
COMMANDS = [
    ("missing-spec-file", ["plan", "nosuch.yaml", "--db", "DB"], ["nosuch.yaml: no such spec file"]),
    ("spec-is-a-folder", ["plan", ".", "--db", "DB"], ["is a folder (expected a YAML campaign spec)"]),
    ("nonexistent-db-folder", ["plan", SMOKE, "--db", "nodir/x.sqlite"],
     ["nodir: database folder does not exist"]),
    ("db-under-proc", ["plan", SMOKE, "--db", "/proc/dustcollide/x.sqlite"],
     ["/proc/dustcollide: database folder does not exist"]),
    ("db-is-a-folder", ["status", "--db", "."], ["is a folder; expected a dustcollide database file"]),
    ("pair-negative-velocity", ["pair", "--velocity", "-1"], ["--velocity -1.0: expected a positive speed"]),
    ("bench-unknown-peer", ["bench", "--peer", "foo"], ["--peer 'foo': expected 'lammps'"]),
    ("bench-collision-with-peer", ["bench", "--through-collision", "--peer", "lammps"],
     ["--peer: not available with --through-collision"]),
    ("bench-collision-zero-duration", ["bench", "--through-collision", "--duration", "0"],
     ["--duration 0: expected positive values"]),
    ("run-zero-workers", ["run", SMOKE, "--workers", "0", "--db", "DB"], ["--workers"]),
    ("resume-zero-workers", ["resume", "--workers", "0", "--db", "DB"], ["--workers"]),
    ("report-unknown-campaign", ["report", "--campaign", "nosuch", "--db", "DB"],
     ["--campaign 'nosuch': unknown campaign"]),
    ("resume-unknown-campaign", ["resume", "--campaign", "nosuch", "--db", "DB"],
     ["--campaign 'nosuch': unknown campaign"]),
    ("report-missing-db", ["report", "--db", "nosuch.sqlite"], ["nosuch.sqlite: no such database"]),
    ("status-missing-db", ["status", "--db", "nosuch.sqlite"], ["nosuch.sqlite: no such database"]),
    ("resume-missing-db", ["resume", "--db", "nosuch.sqlite"], ["nosuch.sqlite: no such database"]),
    ("query-missing-db", ["query", "SELECT 1", "--db", "nosuch.sqlite"], ["nosuch.sqlite: no such database"]),
    ("export-unknown-key", ["export", "nosuchkey", "--format", "extxyz", "--db", "DB"],
     ["export: no run with key 'nosuchkey'"]),
    ("export-unknown-format", ["export", "abc", "--format", "pdb", "--db", "DB"], ["--format"]),
    ("run-zero-batch", ["run", SMOKE, "--device", "cuda", "--batch", "0", "--db", "DB"], ["--batch"]),
    ("run-unknown-device", ["run", SMOKE, "--device", "tpu", "--db", "DB"], ["--device"]),
    ("run-cuda-with-threads", ["run", SMOKE, "--device", "cuda", "--threads", "2", "--db", "DB"],
     ["--threads 2 with --device cuda: expected 1"]),
    ("resume-batch-without-cuda", ["resume", "--batch", "4", "--db", "DB"],
     ["--batch: a GPU option; expected --device cuda with it"]),
    ("run-cuda-on-slurm-without-batch", ["run", SMOKE, "--device", "cuda", "--executor", "slurm", "--db", "DB"],
     ["--batch: expected with --executor slurm --device cuda"]),
    ("run-gpus-per-job-without-cuda", ["run", SMOKE, "--executor", "slurm", "--gpus-per-job", "1", "--db", "DB"],
     ["--gpus-per-job: a GPU option; expected --device cuda with it"]),
    ("resume-gpus-per-job-local", ["resume", "--device", "cuda", "--gpus-per-job", "1", "--db", "DB"],
     ["--gpus-per-job: a Slurm option; expected --executor slurm with it"]),
    ("run-two-gpus-per-job", ["run", SMOKE, "--device", "cuda", "--executor", "slurm", "--batch", "2",
                              "--gpus-per-job", "2", "--db", "DB"], ["--gpus-per-job", "less than or equal to 1"]),
    ("run-sbatch-gpus", ["run", SMOKE, "--executor", "slurm", "--sbatch-arg=--gpus-per-node=2", "--db", "DB"],
     ["dustcollide sets --gpus-per-node itself; use --gpus-per-job"]),
]


@pytest.mark.parametrize("args, fragments", [c[1:] for c in COMMANDS], ids=[c[0] for c in COMMANDS])
def test_bad_command_line(planned, tmp_path, args, fragments):
    before = snapshot(planned)
    args = [planned if a == "DB" else a for a in args]
    res = cli(*args, "--json", cwd=tmp_path)
    assert_bad_input(res, *fragments)
    assert_unchanged(planned, before)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, fragments", [c[1:] for c in COMMANDS if c[0] in (
    "missing-spec-file", "run-zero-workers", "report-unknown-campaign")], ids=[
    "missing-spec-file", "run-zero-workers", "report-unknown-campaign"])
def test_bad_input_in_a_real_process(planned, tmp_path, args, fragments):
    before = snapshot(planned)
    res = cli_subprocess(*[planned if a == "DB" else a for a in args], "--json", cwd=tmp_path)
    assert_bad_input(res, *fragments)
    assert_unchanged(planned, before)


@pytest.fixture
def newer_db(planned, tmp_path):
    db = tmp_path / "newer.sqlite"
    shutil.copy(planned, db)
    con = sqlite3.connect(db)
    with con:
        con.execute("UPDATE meta SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION + 1),))
    con.close()
    return db


@pytest.mark.parametrize("command", [["status"], ["plan", SMOKE], ["run", SMOKE], ["resume"], ["report"],
                                     ["query", "SELECT 1"], ["export", "abc", "--format", "extxyz"]])
def test_newer_schema_version(newer_db, command):
    before = snapshot(newer_db)
    res = cli(*command, "--db", newer_db, "--json", cwd=newer_db.parent)
    assert_bad_input(res, str(newer_db), f"schema version {SCHEMA_VERSION + 1} (newer)",
                     f"reads version {SCHEMA_VERSION}")
    assert_unchanged(newer_db, before)


@pytest.fixture(params=["text", "foreign-sqlite"])
def foreign_db(request, tmp_path):
    db = tmp_path / "other.sqlite"
    if request.param == "text":
        db.write_text("these are not the tables you are looking for\n" * 100)
    else:  # a rollback-journal SQLite file: opening it in WAL mode would rewrite its header
        con = sqlite3.connect(db)
        with con:
            con.execute("CREATE TABLE foo (x)")
            con.execute("INSERT INTO foo VALUES (1)")
        con.close()
    return db


@pytest.mark.parametrize("command", [["status"], ["plan", SMOKE], ["resume"], ["report"], ["query", "SELECT 1"]])
def test_not_a_dustcollide_database(foreign_db, command):
    before = snapshot(foreign_db)
    res = cli(*command, "--db", foreign_db, "--json", cwd=foreign_db.parent)
    assert_bad_input(res, str(foreign_db), "not a dustcollide database")
    assert_unchanged(foreign_db, before)
    assert sorted(p.name for p in foreign_db.parent.iterdir()) == [foreign_db.name]


def test_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    if shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)], capture_output=True).returncode:
        pytest.skip("cannot mount a read-only tmpfs here")
    try:
        res = cli("plan", SMOKE, "--db", ro / "x.sqlite", "--json", cwd=tmp_path)
        assert_bad_input(res, f"{ro}: database folder is not writable")
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)


# --- corrupted run folders: resume (and run) refuse before changing anything ---

@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ran")
    db = folder / "dustcollide.sqlite"
    res = cli("run", SMOKE, "--db", db, "--workers", "2", "--json", cwd=folder)
    assert res.returncode == 0, res.stderr
    return db


@pytest.fixture
def broken_run(ran, tmp_path):
    """One done run of the smoke campaign marked pending; its folder restored afterwards."""
    con = sqlite3.connect(ran)
    run_id, workdir = con.execute("SELECT id, workdir FROM runs ORDER BY id LIMIT 1").fetchone()
    con.close()
    wd = Path(workdir)
    keep = tmp_path / "keep"
    shutil.copytree(wd, keep)

    def mark(status):
        c = sqlite3.connect(ran)
        with c:
            c.execute("UPDATE runs SET status=? WHERE id=?", (status, run_id))
        c.close()
    mark("pending")
    yield wd
    shutil.rmtree(wd)
    shutil.copytree(keep, wd)
    mark("done")


def _write_garbage_outcome(wd):
    (wd / "outcome.json").write_text('{"key": "abc", "n1": ')


def _write_garbage_checkpoint(wd):
    (wd / "outcome.json").unlink()
    (wd / "checkpoint.npz").write_bytes(b"PK\x03\x04 not really a zip file")


def _write_checkpoint_without_arrays(wd):
    (wd / "outcome.json").unlink()
    np.savez(wd / "checkpoint.npz", x=np.zeros((3, 3)))


def _write_garbage_timeseries(wd):
    (wd / "outcome.json").unlink()
    (wd / "timeseries.json").write_text("[{\"step\": 1")


@pytest.mark.parametrize("corrupt, fragments", [
    (_write_garbage_outcome, ["outcome.json: corrupted outcome file", "delete it to rerun"]),
    (_write_garbage_checkpoint, ["checkpoint.npz: corrupted checkpoint", "restart that run from the beginning"]),
    (_write_checkpoint_without_arrays, ["checkpoint.npz: corrupted checkpoint (lacks the arrays v, w",
                                        "restart that run"]),
    (_write_garbage_timeseries, ["timeseries.json: corrupted time series", "restart that run"]),
], ids=["outcome", "checkpoint", "checkpoint-arrays", "timeseries"])
@pytest.mark.parametrize("command", [["resume"], ["run", SMOKE]], ids=["resume", "run"])
def test_corrupted_run_folder(ran, broken_run, command, corrupt, fragments):
    assert (broken_run / "checkpoint.npz").exists()
    corrupt(broken_run)
    files = {p.name: p.read_bytes() for p in broken_run.iterdir()}
    before = snapshot(ran)
    res = cli(*command, "--db", ran, "--json", cwd=ran.parent)
    assert_bad_input(res, str(broken_run), *fragments)
    assert_unchanged(ran, before)
    assert {p.name: p.read_bytes() for p in broken_run.iterdir()} == files
    status = json.loads(cli("status", "--json", "--db", ran, cwd=ran.parent).stdout)
    assert status["campaigns"]["smoke"]["pending"] == 1


def test_cuda_without_a_gpu_says_what_is_missing(planned, tmp_path):
    """No GPU here (and no simulator): one line naming what is missing, nothing stored."""
    import subprocess, sys
    probe = subprocess.run([sys.executable, "-c", "from numba import cuda; print(cuda.is_available())"],
                           capture_output=True, text=True, env={k: v for k, v in os.environ.items()
                                                                if k != "NUMBA_ENABLE_CUDASIM"})
    if probe.stdout.strip() == "True":
        pytest.skip("this machine has a GPU")
    before = snapshot(planned)
    res = cli("run", SMOKE, "--device", "cuda", "--db", planned, cwd=tmp_path)
    try:
        import numba_cuda  # noqa: F401
        assert_bad_input(res, "--device cuda: numba-cuda finds no usable CUDA driver or GPU")
    except ImportError:
        assert_bad_input(res, "--device cuda: the package numba-cuda is not installed")
    assert_unchanged(planned, before)
