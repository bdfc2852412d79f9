"""The result database: SQLAlchemy 2 typed ORM; SQLite (WAL, busy timeout) by default.

Only the driver writes. Each finished run is ingested in one transaction.
"""
from __future__ import annotations

import os
import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

from sqlalchemy import (JSON, BigInteger, Float, ForeignKey, Integer, String, Text, create_engine, event,
                        insert, inspect, select, text, update)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

from dustcollide.campaign.errors import UserError
from dustcollide.campaign.runfolder import run_folder

from dustcollide.schemas.base import sha256
from dustcollide.schemas.versions import KERNEL_VERSION, SCHEMA_VERSION
STATUSES = ("pending", "running", "done", "failed", "interrupted")


class Base(DeclarativeBase):
    pass


class Meta(Base):
    __tablename__ = "meta"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


class Campaign(Base):
    __tablename__ = "campaigns"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    spec_hash: Mapped[str] = mapped_column(String(64))
    spec_json: Mapped[str] = mapped_column(Text)
    physics_json: Mapped[Optional[str]] = mapped_column(Text)  # what its name is bound to
    created: Mapped[str] = mapped_column(String(40))
    runs: Mapped[list["Run"]] = relationship(back_populates="campaign")


class Run(Base):
    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(String(64), unique=True)
    campaign_id: Mapped[int] = mapped_column(ForeignKey("campaigns.id"), index=True)
    geometry: Mapped[str] = mapped_column(String(100))
    velocity: Mapped[float] = mapped_column(Float)
    replica: Mapped[int] = mapped_column(BigInteger)
    seed: Mapped[int] = mapped_column(BigInteger)
    n_grains_1: Mapped[int] = mapped_column(BigInteger)
    n_grains_2: Mapped[int] = mapped_column(BigInteger)
    filling_factor: Mapped[Optional[float]] = mapped_column(Float)
    sweep: Mapped[Optional[dict]] = mapped_column(JSON)  # the run's swept values, {} without a sweep
    grain_steps: Mapped[int] = mapped_column(BigInteger)
    spec_json: Mapped[str] = mapped_column(Text)
    spec_hash: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(20), default="pending", index=True)
    attempts: Mapped[int] = mapped_column(BigInteger, default=0)
    started: Mapped[Optional[str]] = mapped_column(String(40))
    finished: Mapped[Optional[str]] = mapped_column(String(40))
    wall_s: Mapped[Optional[float]] = mapped_column(Float)
    grain_steps_per_s: Mapped[Optional[float]] = mapped_column(Float)
    error: Mapped[Optional[str]] = mapped_column(Text)
    workdir: Mapped[Optional[str]] = mapped_column(Text)
    lease_owner: Mapped[Optional[str]] = mapped_column(String(200))
    lease_expires: Mapped[Optional[float]] = mapped_column(Float)
    provenance: Mapped[Optional[dict]] = mapped_column(JSON)
    campaign: Mapped[Campaign] = relationship(back_populates="runs")
    outcome: Mapped[Optional["Outcome"]] = relationship(back_populates="run", cascade="all, delete-orphan")


class Outcome(Base):
    __tablename__ = "outcomes"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    n1: Mapped[int] = mapped_column(BigInteger)
    n_reference: Mapped[int] = mapped_column(BigInteger)
    growth_ratio: Mapped[float] = mapped_column(Float)
    n_fragments: Mapped[int] = mapped_column(BigInteger)
    n_monomers: Mapped[int] = mapped_column(BigInteger)
    monomer_mass: Mapped[int] = mapped_column(BigInteger)
    large_fragment_mass: Mapped[int] = mapped_column(BigInteger)
    tau_small: Mapped[Optional[float]] = mapped_column(Float)
    tau_large: Mapped[Optional[float]] = mapped_column(Float)
    tau_small_se: Mapped[Optional[float]] = mapped_column(Float)
    tau_large_se: Mapped[Optional[float]] = mapped_column(Float)
    tau_small_n: Mapped[Optional[int]] = mapped_column(BigInteger)
    tau_large_n: Mapped[Optional[int]] = mapped_column(BigInteger)
    analysis: Mapped[Optional[dict]] = mapped_column(JSON)  # the Analysis the outcome used
    steps: Mapped[int] = mapped_column(BigInteger)
    simulated_time: Mapped[float] = mapped_column(Float)
    early_stopped: Mapped[bool] = mapped_column(Integer)
    max_overlap: Mapped[float] = mapped_column(Float)
    detail: Mapped[dict] = mapped_column(JSON)
    run: Mapped[Run] = relationship(back_populates="outcome")


class FragmentSize(Base):
    __tablename__ = "fragment_sizes"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    size: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    count: Mapped[int] = mapped_column(BigInteger)


class MonomerAngle(Base):
    __tablename__ = "monomer_angles"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    bin: Mapped[int] = mapped_column(Integer, primary_key=True)
    theta_lo: Mapped[float] = mapped_column(Float)
    theta_hi: Mapped[float] = mapped_column(Float)
    count: Mapped[int] = mapped_column(BigInteger)


class TimeSeries(Base):
    __tablename__ = "timeseries"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    step: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    time: Mapped[float] = mapped_column(Float)
    n1: Mapped[int] = mapped_column(BigInteger)
    n_fragments: Mapped[int] = mapped_column(BigInteger)
    n_contacts: Mapped[int] = mapped_column(BigInteger)
    kinetic_energy: Mapped[float] = mapped_column(Float)


class AggregateStructure(Base):
    """One initial aggregate of a run (1 or 2), as built or as relaxed ("built", "relaxed")."""
    __tablename__ = "aggregate_structures"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    aggregate: Mapped[int] = mapped_column(Integer, primary_key=True)
    stage: Mapped[str] = mapped_column(String(20), primary_key=True)
    shape: Mapped[str] = mapped_column(String(20))
    n_grains: Mapped[int] = mapped_column(BigInteger)
    mean_coordination: Mapped[float] = mapped_column(Float)
    single_contact_fraction: Mapped[float] = mapped_column(Float)
    radius_of_gyration: Mapped[Optional[float]] = mapped_column(Float)  # [m]; null if migrated


STRUCTURES_VIEW = """
CREATE VIEW structures AS
SELECT c.name AS campaign, r.key AS key, r.geometry AS geometry, r.velocity AS velocity,
       r.replica AS replica, r.seed AS seed, r.sweep AS sweep, a.aggregate AS aggregate,
       a.stage AS stage, a.shape AS shape, a.n_grains AS n_grains,
       a.mean_coordination AS mean_coordination,
       a.single_contact_fraction AS single_contact_fraction,
       a.radius_of_gyration AS radius_of_gyration
FROM aggregate_structures a JOIN runs r ON r.id = a.run_id JOIN campaigns c ON c.id = r.campaign_id
"""


RESULTS_VIEW = """
CREATE VIEW results AS
SELECT c.name AS campaign, r.key AS key, r.geometry AS geometry, r.velocity AS velocity,
       r.replica AS replica, r.seed AS seed, r.status AS status, r.attempts AS attempts,
       r.n_grains_1 AS n_grains_1, r.n_grains_2 AS n_grains_2, r.filling_factor AS filling_factor,
       r.sweep AS sweep,
       o.n1 AS n1, o.growth_ratio AS growth_ratio, o.n_fragments AS n_fragments,
       o.n_monomers AS n_monomers, o.monomer_mass AS monomer_mass,
       o.large_fragment_mass AS large_fragment_mass, o.tau_small AS tau_small,
       o.tau_large AS tau_large, o.tau_small_se AS tau_small_se, o.tau_large_se AS tau_large_se,
       o.tau_small_n AS tau_small_n, o.tau_large_n AS tau_large_n, o.simulated_time AS simulated_time,
       o.early_stopped AS early_stopped, r.wall_s AS wall_s,
       r.grain_steps_per_s AS grain_steps_per_s, r.error AS error, r.workdir AS workdir
FROM runs r JOIN campaigns c ON c.id = r.campaign_id
LEFT JOIN outcomes o ON o.run_id = r.id
"""


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def database_url(db: str) -> str:
    """A path is an SQLite file; a plain postgresql:// (or postgres://) URL means psycopg 3,
    the driver of the `postgres` extra (SQLAlchemy would pick psycopg2). An in-memory SQLite
    database is refused: it would be gone when the command ends."""
    if "://" not in db:
        return f"sqlite:///{Path(db).expanduser().absolute()}"
    scheme, rest = db.split("://", 1)
    if scheme.split("+")[0] == "sqlite" and rest.split("?")[0] in ("", "/", "/:memory:"):
        raise UserError(f"--db {db}: an in-memory SQLite database is gone when the command ends; "
                        f"expected a file path or sqlite:///PATH")
    if scheme in ("postgresql", "postgres"):
        return f"postgresql+psycopg://{rest}"
    return db


def shown_url(db: str) -> str:
    """The database as given, without its password, for messages."""
    if "://" not in db:
        return db
    from sqlalchemy.engine import make_url
    try:
        return make_url(db).render_as_string(hide_password=True)
    except Exception:  # unparsable: say so in the caller's message, without echoing a secret
        return db.split("://", 1)[0] + "://..."


_ENGINES: list = []  # every engine this process made, for dispose_all


def dispose_all() -> None:
    """Close every connection this process opened (the CLI does at exit): SQLite then folds its
    write-ahead log back into the file, as when a process ends."""
    while _ENGINES:
        _ENGINES.pop().dispose()


def make_engine(db: str, **kw) -> Engine:
    """create_engine with one-line errors for a bad URL, an unknown backend or a missing driver."""
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError
    url = database_url(db)
    try:
        engine = create_engine(url, **kw)
        _ENGINES.append(engine)
        return engine
    except NoSuchModuleError:
        raise UserError(f"--db {shown_url(db)}: unknown database backend {url.split('://')[0]!r}; "
                        f"expected a file path, sqlite:///PATH or postgresql://USER@HOST/NAME") from None
    except ArgumentError as exc:
        raise UserError(f"--db {shown_url(db)}: not a database path or SQLAlchemy URL "
                        f"({str(exc).splitlines()[0]})") from None
    except ImportError as exc:
        extra = " (pip install 'dustcollide[postgres]')" if url.startswith("postgresql") else ""
        raise UserError(f"--db {shown_url(db)}: the database driver {exc.name or exc} is not "
                        f"installed{extra}") from None


BUSY_TIMEOUT_MS = 30000  # how long SQLite waits for another process's lock before it fails


def _sqlite_pragmas(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_MS)}")
        cur.execute("PRAGMA journal_mode = WAL")
        cur.execute("PRAGMA foreign_keys = ON")
        cur.close()


def await_write_lock(engine: Engine, notice, command: str) -> None:
    """On SQLite, before a command's first write: if another process holds the write lock, call
    notice(text) once, saying what is awaited, then wait for it (up to BUSY_TIMEOUT_MS); a lock
    held all that while is a UserError advising to run `command` again."""
    if engine.dialect.name != "sqlite":
        return
    import sqlite3
    path = engine.url.database
    probe = sqlite3.connect(path, timeout=0.5, isolation_level=None)
    try:
        try:
            probe.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) and "busy" not in str(exc):
                return  # not a lock: the command's own open reports it
            notice(f"waiting for the database {path}: another process holds its write lock "
                   f"(a `run` or `resume` storing an outcome, or another writer); waiting up to "
                   f"{BUSY_TIMEOUT_MS // 1000} s")
            probe.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_MS)}")
            try:
                probe.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError:
                raise UserError(f"{path}: another process held the database's write lock for "
                                f"{BUSY_TIMEOUT_MS // 1000} s; nothing was stored; run `dustcollide "
                                f"{command}` again once that process is done") from None
        probe.execute("ROLLBACK")
    finally:
        probe.close()


def _sqlite_uri(path: Path, **params) -> str:
    from urllib.parse import quote
    query = "&".join(f"{k}={v}" for k, v in params.items())
    return f"file:{quote(str(path))}?{query}"


def _check_tables(db: str, tables, version_of, create: bool) -> bool:
    """Raise UserError unless the tables are a dustcollide schema of this version; True if empty."""
    if "meta" in tables:
        version = version_of()
        if version in MIGRATIONS:
            raise UserError(f"{shown_url(db)}: database schema version {version} (older); this "
                            f"dustcollide reads version {SCHEMA_VERSION}: run `dustcollide migrate "
                            f"--db {shown_url(db)}` to bring it up to date (SQLite: it keeps a copy)")
        if version != SCHEMA_VERSION:
            newer = "newer" if version > SCHEMA_VERSION else "older"
            raise UserError(f"{shown_url(db)}: database schema version {version} ({newer}); this dustcollide "
                            f"reads version {SCHEMA_VERSION} (use a matching dustcollide)")
        return False
    if tables:
        raise UserError(f"{shown_url(db)}: not a dustcollide database (it holds tables {', '.join(sorted(tables)[:3])}"
                        f"{', ...' if len(tables) > 3 else ''}; expected one made by `dustcollide plan`)")
    if not create:
        raise UserError(f"{shown_url(db)}: empty database (run `dustcollide plan` or `run` first)")
    return True


def inspect_sqlite(path: Path, db: str, create: bool = False) -> bool:
    """Check an existing SQLite file without writing to it (not even its journal mode).

    Without a -wal file every page is in the main file, so it is read as immutable (no -wal or
    -shm is left behind); with one, another connection may hold it: read it with mode=ro.
    Returns True when the file is an empty database (only then may `create` fill it)."""
    import sqlite3
    if path.is_dir():
        raise UserError(f"{path}: is a folder; expected a dustcollide database file")
    wal = Path(f"{path}-wal")
    params = {"mode": "ro"} if wal.exists() else {"mode": "ro", "immutable": 1}
    try:
        conn = sqlite3.connect(_sqlite_uri(path, **params), uri=True, timeout=30)
    except sqlite3.Error as exc:
        raise UserError(f"{path}: cannot open database ({exc}){_unreadable_why(path)}") from None
    try:
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")]

        def version_of() -> int:
            row = conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            try:
                return int(row[0]) if row else 0
            except (TypeError, ValueError):
                return 0
        return _check_tables(db, tables, version_of, create)
    except sqlite3.DatabaseError as exc:
        if "not a database" in str(exc) or "malformed" in str(exc):
            raise UserError(f"{path}: not a dustcollide database (not an SQLite file: {exc})") from None
        raise UserError(f"{path}: cannot read database ({exc}){_unreadable_why(path)}") from None
    finally:
        conn.close()


def check_location(db: str, create: bool = True) -> None:
    """Refuse an SQLite database that open_database would refuse, reading only: so a command
    can check the database first, then other things, before anything is written."""
    url = database_url(db)
    if url.startswith("sqlite:///"):
        path = Path(url.removeprefix("sqlite:///"))
        if path.exists():
            inspect_sqlite(path, db, create)
        elif not create:
            raise UserError(f"{path}: no such database (run `dustcollide plan` or `run` first)")
        elif not path.parent.is_dir():
            raise UserError(f"{path.parent}: database folder does not exist (expected an existing folder)")
        elif not os.access(path.parent, os.W_OK):
            raise UserError(f"{path.parent}: database folder is not writable")


def open_database(db: str, create: bool = True) -> Engine:
    """Open (and if asked create) the database; refuse one of another schema version.

    A refused SQLite file is only ever read (see inspect_sqlite), so it stays byte-identical."""
    check_location(db, create)
    url = database_url(db)
    engine = make_engine(db)
    if url.startswith("sqlite"):
        _sqlite_pragmas(engine)
    try:
        with engine.connect() as conn:
            tables = inspect(conn).get_table_names()

            def version_of() -> int:
                row = conn.execute(text("SELECT value FROM meta WHERE key='schema_version'")).first()
                return int(row[0]) if row else 0
            empty = _check_tables(db, tables, version_of, create)
        if empty:
            _create(engine)
    except DBAPIError as exc:
        raise UserError(f"{shown_url(db)}: cannot open database: {_first_line(exc)}") from None
    return engine


def _first_line(exc) -> str:
    text = str(getattr(exc, "orig", None) or exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _create(engine: Engine) -> None:
    # one transaction (SQLite's DDL is transactional): a kill while creating leaves no half schema
    with engine.begin() as conn:
        if engine.dialect.name == "sqlite":
            conn.exec_driver_sql("BEGIN")  # else pysqlite runs each CREATE in autocommit
        Base.metadata.create_all(conn)
        conn.execute(insert(Meta).values(key="schema_version", value=str(SCHEMA_VERSION)))
        _create_views(conn)


AS_ADVICE = "give --as NAME to store this spec as a new campaign"


def register(engine: Engine, spec, runs, workroot: Path, advice: str = AS_ADVICE) -> tuple[Campaign, int]:
    """_register, again if another driver inserted the same campaign or runs at the same moment
    (its transaction then fails on a unique key; the second try finds them known)."""
    from sqlalchemy.exc import IntegrityError
    for attempt in range(3):
        try:
            return _register(engine, spec, runs, workroot, advice)
        except IntegrityError:
            if attempt == 2:
                raise


def _register(engine: Engine, spec, runs, workroot: Path, advice: str) -> tuple[Campaign, int]:
    """Insert the campaign and any of its runs not yet known; planning twice adds nothing.

    A stored campaign name is bound to its physics (CampaignSpec.physics): a spec under that
    name whose physics differs is refused, naming what differs, with nothing changed. One that
    agrees may add velocities, replicas or geometries, and may change what does not touch a
    trajectory (analysis, output cadence): the runs not yet done take those settings."""
    from dustcollide.schemas.campaign import physics_differences
    physics = spec.physics(KERNEL_VERSION)
    with Session(engine, expire_on_commit=False) as s, s.begin():
        camp = s.scalar(select(Campaign).where(Campaign.name == spec.name))
        if camp is None:
            camp = Campaign(name=spec.name, spec_hash=spec.spec_hash, spec_json=spec.model_dump_json(),
                            physics_json=json.dumps(physics, sort_keys=True), created=now())
            s.add(camp)
            s.flush()
        else:
            stored = json.loads(camp.physics_json)
            diff = physics_differences(stored, physics)
            if diff:
                more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
                raise UserError(f"campaign {spec.name!r} is stored with other physics: {diff[0]}{more}; "
                                f"expected the same physics under one name ({advice})")
            merged = {**physics, "geometries": {**stored["geometries"], **physics["geometries"]}}
            camp.spec_hash, camp.spec_json = spec.spec_hash, spec.model_dump_json()
            camp.physics_json = json.dumps(merged, sort_keys=True)
        known = dict(s.execute(select(Run.key, Run.status).where(Run.campaign_id == camp.id)).all())
        added = 0
        for r in runs:
            key = r.key
            if key in known:
                # where it sits in a sweep (a value may have become a list): any run's metadata
                values = {"sweep": dict(r.sweep), "filling_factor": r.filling_factors[0]}
                if known[key] != "done":  # and the analysis and cadence it will run with
                    values["spec_json"] = r.model_dump_json()
                s.execute(update(Run).where(Run.key == key).values(**values))
                continue
            s.add(Run(key=key, campaign_id=camp.id, geometry=r.geometry.slug, velocity=r.velocity,
                      replica=r.replica, seed=r.seed, n_grains_1=r.n_grains[0],
                      n_grains_2=r.n_grains[1], filling_factor=r.filling_factors[0],
                      sweep=dict(r.sweep), grain_steps=r.grain_steps,
                      spec_json=r.model_dump_json(), spec_hash=spec.spec_hash, status="pending",
                      attempts=0, workdir=str(run_folder(workroot, spec.name, key))))
            added += 1
    return camp, added


def _create_views(conn) -> None:
    for name, sql in (("results", RESULTS_VIEW), ("structures", STRUCTURES_VIEW)):
        conn.exec_driver_sql(f"DROP VIEW IF EXISTS {name}")
        conn.execute(text(sql))


def structure_rows(run_id: int, aggregates) -> list:
    """AggregateStructure rows from an outcome's aggregate records (none where a record lacks
    the structure, as outcomes made before it was kept)."""
    rows = []
    for k, agg in enumerate(aggregates or [], start=1):
        for stage, st in (agg.get("structure") or {}).items():
            rows.append(AggregateStructure(
                run_id=run_id, aggregate=k, stage=stage, shape=agg["shape"]["kind"],
                n_grains=st["n_grains"], mean_coordination=st["mean_coordination"],
                single_contact_fraction=st["single_contact_fraction"],
                radius_of_gyration=st["radius_of_gyration"]))
    return rows


def ingest(engine: Engine, run_key: str, outcome) -> None:
    """Store one finished run's outcome, in one transaction."""
    with Session(engine) as s, s.begin():
        run = s.scalar(select(Run).where(Run.key == run_key))
        if run.outcome is not None:
            s.delete(run.outcome)
            for table in (FragmentSize, MonomerAngle, TimeSeries, AggregateStructure):
                s.query(table).filter(table.run_id == run.id).delete()
            s.flush()
        taus = list(outcome.tau.values())
        fits = list(outcome.tau_fit.values())

        def fit(k, field):
            return fits[k].get(field) if len(fits) > k else None
        run.outcome = Outcome(
            n1=outcome.n1, n_reference=outcome.n_reference, growth_ratio=outcome.growth_ratio,
            n_fragments=outcome.n_fragments, n_monomers=outcome.n_monomers,
            monomer_mass=outcome.monomer_mass, large_fragment_mass=outcome.large_fragment_mass,
            tau_small=taus[0] if taus else None, tau_large=taus[1] if len(taus) > 1 else None,
            tau_small_se=fit(0, "se"), tau_large_se=fit(1, "se"), tau_small_n=fit(0, "n"),
            tau_large_n=fit(1, "n"), analysis=outcome.analysis,
            steps=outcome.steps, simulated_time=outcome.simulated_time,
            early_stopped=int(outcome.early_stopped), max_overlap=outcome.max_overlap,
            detail={"tau": outcome.tau, "tau_fit": outcome.tau_fit, "aggregates": outcome.aggregates,
                    "fragment_origins": outcome.fragment_origins})
        s.add_all(FragmentSize(run_id=run.id, size=k, count=v) for k, v in outcome.size_counts.items())
        s.add_all(structure_rows(run.id, outcome.aggregates))
        edges, counts = outcome.monomer_angles["edges_deg"], outcome.monomer_angles["counts"]
        s.add_all(MonomerAngle(run_id=run.id, bin=b, theta_lo=edges[b], theta_hi=edges[b + 1],
                               count=int(counts[b])) for b in range(len(counts)))
        s.add_all(TimeSeries(run_id=run.id, step=int(row["step"]), time=row["time"], n1=int(row["n1"]),
                             n_fragments=int(row["n_fragments"]), n_contacts=int(row["n_contacts"]),
                             kinetic_energy=row["kinetic_energy"]) for row in outcome.timeseries)
        run.status = "done"
        run.finished = now()
        run.error = None
        run.wall_s = outcome.wall_s
        run.grain_steps_per_s = outcome.grain_steps_per_s
        run.provenance = outcome.provenance
        run.lease_owner = None
        run.lease_expires = None


def to_run(status: str, attempts, retry_limit: int) -> bool:
    """The retry rule: a run is still to run when pending or interrupted, or failed with attempts
    left. (A running run belongs to its worker until reclaim_stale finds that worker gone.)"""
    return status in ("pending", "interrupted") or (status == "failed" and (attempts or 0) < retry_limit)


def status_counts(engine: Engine) -> dict:
    with Session(engine) as s:
        rows = s.execute(text("SELECT c.name, r.status, COUNT(*) FROM runs r JOIN campaigns c "
                              "ON c.id = r.campaign_id GROUP BY c.name, r.status")).all()
        names = s.scalars(select(Campaign.name)).all()
    out = {n: {k: 0 for k in STATUSES} for n in names}
    for name, status, count in rows:
        out[name][status] = count
    return out


def read_only_engine(db: str) -> Engine:
    """An engine that cannot write: SQLite opened with mode=ro, query_only and an authorizer that
    allows nothing but reading (see READ_ONLY_PRAGMAS); elsewhere read-only transactions."""
    url = database_url(db)
    if url.startswith("sqlite:///"):
        path = Path(url.removeprefix("sqlite:///"))
        if not path.exists():
            raise UserError(f"{path}: no such database (run `dustcollide plan` or `run` first)")
        inspect_sqlite(path, db, create=False)
        engine = create_engine("sqlite://", creator=lambda: _sqlite_ro(path))
        _ENGINES.append(engine)
    else:
        engine = make_engine(db, execution_options={"postgresql_readonly": True})
    return engine


def open_for_reading(db: str) -> tuple[Engine, bool]:
    """(engine, writable): the usual engine where the database may be written (so that `status`
    can sync it), else a read-only one, e.g. for a copy in a read-only folder."""
    url = database_url(db)
    if url.startswith("sqlite:///"):
        path = Path(url.removeprefix("sqlite:///"))
        if path.exists() and not writable(path):
            return read_only_engine(db), False
    return open_database(db, create=False), True


# PRAGMAs a query may use. Table-valued ones may take an argument (a table or index name);
# the settings may only be read (bare `PRAGMA user_version`), never given a value.
READ_ONLY_PRAGMAS_WITH_ARG = frozenset({
    "table_info", "table_xinfo", "table_list", "index_list", "index_info", "index_xinfo",
    "foreign_key_list", "foreign_key_check", "integrity_check", "quick_check"})
READ_ONLY_PRAGMAS_BARE = READ_ONLY_PRAGMAS_WITH_ARG | frozenset({
    "user_version", "schema_version", "application_id", "journal_mode", "page_size", "page_count",
    "freelist_count", "encoding", "database_list", "collation_list", "function_list",
    "module_list", "pragma_list", "compile_options", "foreign_keys", "query_only",
    "read_uncommitted"})


def pragma_is_read_only(name: str, arg) -> bool:
    name = (name or "").lower()
    if arg is None:
        return name in READ_ONLY_PRAGMAS_BARE
    return name in READ_ONLY_PRAGMAS_WITH_ARG


def _authorizer(refused: list):
    import sqlite3
    allowed = {sqlite3.SQLITE_SELECT, sqlite3.SQLITE_READ, sqlite3.SQLITE_FUNCTION,
               getattr(sqlite3, "SQLITE_RECURSIVE", 33)}
    actions = ("CREATE_INDEX", "CREATE_TABLE", "CREATE_TEMP_INDEX", "CREATE_TEMP_TABLE",
               "CREATE_TEMP_TRIGGER", "CREATE_TEMP_VIEW", "CREATE_TRIGGER", "CREATE_VIEW", "DELETE",
               "DROP_INDEX", "DROP_TABLE", "DROP_TEMP_INDEX", "DROP_TEMP_TABLE", "DROP_TEMP_TRIGGER",
               "DROP_TEMP_VIEW", "DROP_TRIGGER", "DROP_VIEW", "INSERT", "PRAGMA", "TRANSACTION",
               "UPDATE", "ATTACH", "DETACH", "ALTER_TABLE", "REINDEX", "ANALYZE",
               "CREATE_VTABLE", "DROP_VTABLE", "SAVEPOINT")
    names = {getattr(sqlite3, f"SQLITE_{n}"): n for n in actions if hasattr(sqlite3, f"SQLITE_{n}")}

    def check(action, arg1, arg2, _db_name, _trigger):
        if action in allowed:
            return sqlite3.SQLITE_OK
        if action == sqlite3.SQLITE_PRAGMA and pragma_is_read_only(arg1, arg2):
            return sqlite3.SQLITE_OK
        what = names.get(action, str(action))
        refused.append(f"PRAGMA {arg1}{'' if arg2 is None else '=' + str(arg2)}"
                       if action == sqlite3.SQLITE_PRAGMA else what.replace("_", " ").lower())
        return sqlite3.SQLITE_DENY
    return check


def writable(path: Path) -> bool:
    """Whether SQLite can write this database file (the file, and its folder for -wal and -shm)."""
    return os.access(path, os.W_OK) and os.access(path.parent, os.W_OK | os.X_OK)


def _read_params(path: Path) -> dict:
    """URI parameters that read a database without writing anything next to it.

    A WAL-mode database read with mode=ro still needs its -shm file, which SQLite cannot create
    in a read-only folder; without a -wal file every page is in the main file, and there no other
    process can be writing, so it is read as immutable."""
    if not os.access(path.parent, os.W_OK | os.X_OK) and not Path(f"{path}-wal").exists():
        return {"mode": "ro", "immutable": 1}
    return {"mode": "ro"}


def _unreadable_why(path: Path) -> str:
    """Why a database cannot be opened for reading, as far as the file system tells."""
    if not os.access(path, os.R_OK):
        return f": the file {path} is not readable by this user"
    if not os.access(path.parent, os.X_OK):
        return f": the folder {path.parent} cannot be entered by this user"
    wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
    if wal.exists() and not os.access(path.parent, os.W_OK):
        if not shm.exists():
            return (f": it has a {wal.name} file, and reading that needs {shm.name}, which cannot be "
                    f"created in the read-only folder {path.parent}; copy the database with its -wal "
                    f"file to a writable folder")
        if not os.access(shm, os.R_OK | os.W_OK):
            return f": its {shm.name} is not readable and writable by this user"
    return ""


def _sqlite_ro(path: Path):
    import sqlite3

    class ReadOnlyConnection(sqlite3.Connection):
        refused: list  # what the authorizer denied, for the error message

    try:
        conn = sqlite3.connect(_sqlite_uri(path, **_read_params(path)), uri=True, timeout=30,
                               factory=ReadOnlyConnection)
        conn.execute("PRAGMA query_only = ON")
    except sqlite3.Error as exc:
        raise UserError(f"{path}: cannot open the database for reading ({exc}){_unreadable_why(path)}") from None
    conn.refused = []
    conn.set_authorizer(_authorizer(conn.refused))
    return conn


# --------------------------------------------------------------------------------- migrations

def _run_physics(run_spec) -> str:
    """The physics of one stored run, for finding campaigns that mix studies."""
    from dustcollide.schemas.campaign import canonical_json, trajectory_control
    from dustcollide.schemas.material import identity_dump
    data = run_spec.model_dump(mode="json", include={"material", "relaxation", "n_grains",
                                                     "filling_factors", "kernel_version"})
    data["material"] = identity_dump(run_spec.material)
    data["run"] = trajectory_control(run_spec.run)
    return canonical_json(data)


def _migrate_1_to_2(conn) -> list[str]:
    """Version 1 keyed runs by a hash that included the analysis and the output cadence, and let
    one campaign name collect runs of different physics. Rekey every run (run folders keep their
    paths), record each outcome's analysis, bind each campaign to its physics, and move runs whose
    physics differ from their campaign's spec into a campaign of their own, NAME-moved-1, ...
    (reported and queried as they are; no spec is stored for their physics, so they are not
    planned or re-analysed again)."""
    from dustcollide.campaign.plan import expand
    from dustcollide.schemas.campaign import CampaignSpec, RunSpec
    notes = []
    for table, column, kind in (("campaigns", "physics_json", "TEXT"), ("outcomes", "tau_small_se", "FLOAT"),
                                ("outcomes", "tau_large_se", "FLOAT"), ("outcomes", "tau_small_n", "BIGINT"),
                                ("outcomes", "tau_large_n", "BIGINT"), ("outcomes", "analysis", "JSON")):
        conn.exec_driver_sql(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
    conn.exec_driver_sql("DROP VIEW IF EXISTS results")
    campaigns = conn.execute(text("SELECT id, name, spec_json FROM campaigns ORDER BY id")).all()
    names = {name for _, name, _ in campaigns}
    for cid, name, spec_json in campaigns:
        spec = CampaignSpec.model_validate_json(spec_json)
        own = {_run_physics(r) for r in expand(spec)}
        runs = conn.execute(text("SELECT id, key, status, finished, spec_json FROM runs "
                                 "WHERE campaign_id = :c ORDER BY id"), {"c": cid}).all()
        others: dict[str, int] = {}
        by_key: dict[str, list] = {}
        for rid, key, status, finished, rjson in runs:
            rs = RunSpec.model_validate_json(rjson)
            phys = _run_physics(rs)
            target = cid
            if phys not in own:
                if phys not in others:
                    k = 1
                    while f"{name}-moved-{k}" in names:
                        k += 1
                    names.add(f"{name}-moved-{k}")
                    res = conn.execute(insert(Campaign).values(
                        name=f"{name}-moved-{k}", spec_hash=sha256(phys), spec_json=spec_json,
                        physics_json=json.dumps({"runs": json.loads(phys)}, sort_keys=True),
                        created=now()))
                    others[phys] = res.inserted_primary_key[0]
                    notes.append(f"campaign {name!r} mixed runs of different physics: those unlike "
                                 f"its spec are now campaign {name}-moved-{k}")
                target = others[phys]
            by_key.setdefault(rs.key, []).append((status == "done", finished or "", rid, target, rs))
        for key, group in by_key.items():
            group.sort(key=lambda g: (g[0], g[1], -g[2]), reverse=True)  # done, newest first
            keep, drop = group[0], group[1:]
            for _, _, rid, _, _ in drop:  # the same trajectory planned again: one run stays
                for table in ("fragment_sizes", "monomer_angles", "timeseries", "outcomes"):
                    conn.execute(text(f"DELETE FROM {table} WHERE run_id = :r"), {"r": rid})
                conn.execute(text("DELETE FROM runs WHERE id = :r"), {"r": rid})
            if drop:
                notes.append(f"campaign {name!r}: {len(drop)} run(s) planned again only for another "
                             f"analysis or output cadence merged into run {key[:12]}")
            _, _, rid, target, rs = keep
            conn.execute(text("UPDATE runs SET key = :k, campaign_id = :c WHERE id = :r"),
                         {"k": key, "c": target, "r": rid})
            conn.execute(update(Outcome).where(Outcome.run_id == rid)  # by analysis version 1
                         .values(analysis={**rs.analysis.model_dump(mode="json"), "version": 1}))
        conn.execute(update(Campaign).where(Campaign.id == cid).values(
            physics_json=json.dumps(spec.physics(KERNEL_VERSION), sort_keys=True)))
    return notes


def _migrate_2_to_3(conn) -> list[str]:
    """Each run's filling factor and sweep point as columns (and in the results view)."""
    conn.exec_driver_sql("DROP VIEW IF EXISTS results")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN filling_factor FLOAT")
    conn.exec_driver_sql("ALTER TABLE runs ADD COLUMN sweep JSON")
    for rid, spec_json in conn.execute(text("SELECT id, spec_json FROM runs")).all():
        phi = json.loads(spec_json)["filling_factors"][0]
        conn.execute(update(Run).where(Run.id == rid).values(filling_factor=phi, sweep={}))
    return []


def _migrate_3_to_4(conn) -> list[str]:
    """The aggregates' structure as rows. Outcomes of version 3 kept the relaxed aggregates'
    coordination histogram only: their relaxed rows have the mean coordination and the one-contact
    share, no radius of gyration, and no built rows; `dustcollide reanalyse` fills in the rest."""
    AggregateStructure.__table__.create(conn)
    rows, partial = [], 0
    for rid, detail in conn.execute(select(Outcome.run_id, Outcome.detail)).all():
        for k, agg in enumerate((detail or {}).get("aggregates") or [], start=1):
            hist = (agg.get("relaxation") or {}).get("coordination_histogram")
            if not hist:
                continue
            n = sum(hist)
            rows.append({"run_id": rid, "aggregate": k, "stage": "relaxed", "shape": agg["shape"]["kind"],
                         "n_grains": n, "mean_coordination": sum(c * h for c, h in enumerate(hist)) / n,
                         "single_contact_fraction": (hist[1] if len(hist) > 1 else 0) / n,
                         "radius_of_gyration": None})
            partial += 1
    if rows:
        conn.execute(insert(AggregateStructure), rows)
    return [f"{partial} relaxed aggregate(s) recorded without a radius of gyration or the built "
            f"structure; `dustcollide reanalyse SPEC` records them"] if partial else []




MIGRATIONS = {1: _migrate_1_to_2, 2: _migrate_2_to_3, 3: _migrate_3_to_4}  # from version: function(conn) -> notes


def migrate(db: str) -> dict:
    """Bring a database up to SCHEMA_VERSION in one transaction; an SQLite file is first copied
    to <file>.v<old version>.bak. Refused while runs are running (stop the drivers first)."""
    url = database_url(db)
    path = Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None
    if path is not None and not path.exists():
        raise UserError(f"{path}: no such database")
    engine = make_engine(db)
    if path is not None:
        _sqlite_pragmas(engine)
    try:
        with engine.connect() as conn:
            tables = inspect(conn).get_table_names()
            if "meta" not in tables:
                raise UserError(f"{shown_url(db)}: not a dustcollide database (no meta table)")
            version = int(conn.execute(text("SELECT value FROM meta WHERE key='schema_version'")).scalar() or 0)
            if version == SCHEMA_VERSION:
                return {"from": version, "to": version, "backup": None, "notes": []}
            if version not in MIGRATIONS:
                raise UserError(f"{shown_url(db)}: database schema version {version}; this dustcollide "
                                f"migrates {', '.join(map(str, MIGRATIONS))} to {SCHEMA_VERSION}")
            running = conn.execute(text("SELECT COUNT(*) FROM runs WHERE status = 'running'")).scalar()
            if running:
                raise UserError(f"{shown_url(db)}: {running} run(s) are running; stop their drivers "
                                f"(or let them finish) before migrating")
        backup = None
        if path is not None:
            import sqlite3
            backup = path.with_name(f"{path.name}.v{version}.bak")
            if backup.exists():
                raise UserError(f"{backup}: a backup of that name exists; move it away first")
            src, dst = sqlite3.connect(path), sqlite3.connect(backup)
            with dst:
                src.backup(dst)
            src.close()
            dst.close()
        with engine.begin() as conn:
            if engine.dialect.name == "sqlite":
                conn.exec_driver_sql("BEGIN")  # one transaction, DDL included
            notes = []
            start = version
            while version != SCHEMA_VERSION:
                notes += MIGRATIONS[version](conn)
                version += 1
            _create_views(conn)
            conn.execute(update(Meta).where(Meta.key == "schema_version").values(value=str(version)))
        return {"from": start, "to": SCHEMA_VERSION, "backup": str(backup) if backup else None,
                "notes": notes}
    except DBAPIError as exc:
        raise UserError(f"{shown_url(db)}: migration failed, nothing changed: {_first_line(exc)}") from None
    finally:
        engine.dispose()
