"""The driver: claims runs with a lease, dispatches them to an executor, ingests outcomes.

Only the driver writes the database, one transaction per state change. A lease (owner, expiry,
renewed by a heartbeat) keeps two drivers from running the same run; a lease whose owner died
or stopped renewing is reclaimed as interrupted.
"""
from __future__ import annotations

import concurrent.futures as cf
import os
import socket
import time
from pathlib import Path

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from campaign.db import Campaign, Run, ingest, now
from campaign.executors import make_executor
from campaign.worker import RunFailed, read_outcome

LEASE_S = 60.0
HEARTBEAT_S = 5.0
RETRY_LIMIT = 3

OWNER = f"{socket.gethostname()}:{os.getpid()}"


def _owner_dead(owner: str | None) -> bool:
    if not owner:
        return True
    host, _, pid = owner.rpartition(":")
    if host != socket.gethostname():
        return False
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError):
        return True
    except PermissionError:
        return False
    return False


def reclaim_stale(engine) -> int:
    """Runs marked running whose driver is gone become interrupted (their checkpoints stay)."""
    n = 0
    with Session(engine) as s, s.begin():
        for run in s.scalars(select(Run).where(Run.status == "running")):
            if _owner_dead(run.lease_owner) or (run.lease_expires or 0) < time.time():
                run.status, run.lease_owner, run.lease_expires = "interrupted", None, None
                n += 1
    return n


def _claim(engine, run_id: int, old_status: str) -> bool:
    """Compare-and-set: only one driver wins a run."""
    with Session(engine) as s, s.begin():
        res = s.execute(update(Run).where(Run.id == run_id, Run.status == old_status).values(
            status="running", attempts=Run.attempts + 1, started=now(), lease_owner=OWNER,
            lease_expires=time.time() + LEASE_S))
        return res.rowcount == 1


def _renew(engine, run_ids) -> None:
    if run_ids:
        with Session(engine) as s, s.begin():
            s.execute(update(Run).where(Run.id.in_(run_ids), Run.lease_owner == OWNER)
                      .values(lease_expires=time.time() + LEASE_S))


def _mark(engine, run_id: int, status: str, error: str | None = None) -> None:
    with Session(engine) as s, s.begin():
        s.execute(update(Run).where(Run.id == run_id).values(
            status=status, error=error, finished=now() if status == "failed" else None,
            lease_owner=None, lease_expires=None))


def runnable(engine, campaigns=None, retry_limit=RETRY_LIMIT):
    """(id, key, status, spec_json, workdir, grain_steps) of runs still to do, in plan order."""
    with Session(engine) as s:
        q = select(Run.id, Run.key, Run.status, Run.spec_json, Run.workdir, Run.grain_steps,
                   Run.attempts).join(Campaign)
        if campaigns:
            q = q.where(Campaign.name.in_(campaigns))
        rows = s.execute(q.order_by(Run.id)).all()
    return [r for r in rows if r.status in ("pending", "interrupted")
            or (r.status == "failed" and r.attempts < retry_limit)]


def execute(engine, cache_dir: Path, campaigns=None, executor="local", workers=1,
            retry_limit=RETRY_LIMIT, progress=None, executor_options=None) -> dict:
    """Run everything runnable; returns counts {'done', 'failed', 'interrupted'}."""
    reclaim_stale(engine)
    todo = runnable(engine, campaigns, retry_limit)
    counts = {"done": 0, "failed": 0, "interrupted": 0}
    pending = []
    for r in todo:
        outcome = Path(r.workdir) / "outcome.json"
        if outcome.exists():  # finished before a crash: its product exists, ingest it
            try:
                ingest(engine, r.key, read_outcome(outcome))
                counts["done"] += 1
                continue
            except RunFailed:
                outcome.unlink()
        pending.append(r)
    total_work = sum(r.grain_steps for r in pending)
    if progress:
        progress.start(total_work)
    if not pending:
        return counts
    cores = os.cpu_count() or 1
    threads = max(1, cores // max(1, workers))
    pool = make_executor(executor, workers, threads, **(executor_options or {}))
    futures = {}
    try:
        for r in pending:
            if not _claim(engine, r.id, r.status):
                continue  # another driver took it
            fut = pool.submit(r.spec_json, r.workdir, str(cache_dir), threads)
            futures[fut] = r
        while futures:
            done, _ = cf.wait(list(futures), timeout=HEARTBEAT_S, return_when=cf.FIRST_COMPLETED)
            _renew(engine, [r.id for r in futures.values()])
            for fut in done:
                r = futures.pop(fut)
                try:
                    outcome = read_outcome(Path(fut.result()))
                    ingest(engine, r.key, outcome)
                    counts["done"] += 1
                except Exception as exc:  # the run failed; the others go on
                    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                    _mark(engine, r.id, "failed", f"{type(exc).__name__}: {msg}")
                    counts["failed"] += 1
                if progress:
                    progress.advance(r.grain_steps)
    except KeyboardInterrupt:
        pool.stop()
        for r in futures.values():
            _mark(engine, r.id, "interrupted")
            counts["interrupted"] += 1
        raise
    finally:
        pool.close()
    return counts
