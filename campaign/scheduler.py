"""The driver: claims runs with a lease, dispatches them to an executor, ingests outcomes.

Only the driver writes the database, one transaction per state change. A lease (owner, expiry,
renewed by a heartbeat) keeps two drivers from running the same run; a lease whose owner died
or stopped renewing is reclaimed as interrupted.

On Slurm the lease owner of a run is `slurm:<jobid>` and has no expiry: such a run is left alone
while its job is queued or running, ingested once its job ended with an outcome.json, marked
failed when the run raised, and interrupted (to be re-submitted by `resume`) when the job is gone
without an outcome (cancelled, node failure, time limit without requeue).
"""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from pathlib import Path

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from dustcollide.campaign.db import Campaign, Run, ingest, now, to_run
from dustcollide.campaign.errors import RunFailed, UserError
from dustcollide.campaign.executors import CudaExecutor, Executor, LocalExecutor
from dustcollide.campaign.slurm import (SLURM_LIVE, SLURM_OWNER, SlurmExecutor, SlurmUnavailable,
                                        slurm_job_error, slurm_states)
from dustcollide.campaign.runfolder import RunFolder

LEASE_S = 60.0
HEARTBEAT_S = 5.0
PROGRESS_S = 1.0  # how often the progress display reads the running runs' progress files
RETRY_LIMIT = 3

OWNER = f"{socket.gethostname()}:{os.getpid()}"


@contextlib.contextmanager
def sigint_deferred():
    """A SIGINT that arrives while the block runs (in the main thread) is raised after it.
    execute's top_up wraps each hand-over of a run to a worker in it: a Ctrl-C in the middle
    would cut the data sent to a worker process the pool starts (it dies printing EOFError) or
    leave a claimed run outside the runs the driver marks interrupted.

    Masking the signal would not do: threads started earlier (the progress display's) leave it
    unmasked, the kernel hands it to one of them, and Python still raises it in the main thread
    at once. So the handler itself is swapped for one that only remembers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)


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


def _slurm_job(owner: str | None) -> str | None:
    return owner[len(SLURM_OWNER):] if owner and owner.startswith(SLURM_OWNER) else None


def ingest_finished(engine, key: str, workdir) -> bool:
    """Ingest the run's outcome.json if it has one (written atomically, last: the run finished);
    one that cannot be read is removed, so the run runs again. True if ingested."""
    folder = RunFolder(workdir)
    if not folder.finished():
        return False
    try:
        ingest(engine, key, folder.read_outcome())
        return True
    except RunFailed:
        folder.outcome.unlink()
        return False


def reclaim_stale(engine, counts=None) -> int:
    """Runs marked running whose driver (or Slurm job) is gone: ingested if their outcome exists,
    else interrupted (their checkpoints stay). A Slurm run's outcome is ingested as soon as it
    exists; the other runs whose Slurm job is queued or running, or whose job state cannot be
    asked right now, are left alone. Returns how many runs changed."""
    n = 0
    slurm_rows = []
    with Session(engine) as s, s.begin():
        for run in s.scalars(select(Run).where(Run.status == "running")):
            job = _slurm_job(run.lease_owner)
            if job is not None:
                slurm_rows.append((run.id, run.key, run.workdir, job))
            elif _owner_dead(run.lease_owner) or (run.lease_expires or 0) < time.time():
                run.status, run.lease_owner, run.lease_expires = "interrupted", None, None
                n += 1
    unfinished = []
    for run_id, key, workdir, job in slurm_rows:
        # a finished run's outcome (written atomically, last) is ingested even while its job is
        # live: a GPU batch's job goes on after some of its runs are done
        if ingest_finished(engine, key, workdir):
            n += 1
            if counts is not None:
                counts["done"] += 1
            continue
        unfinished.append((run_id, key, workdir, job))
    if not unfinished:
        return n
    try:
        states = slurm_states(job for *_, job in unfinished)
    except SlurmUnavailable:
        return n  # never reclaim what may still be running
    for run_id, key, workdir, job in unfinished:
        if states.get(job) in SLURM_LIVE:
            continue
        error = slurm_job_error(workdir, job)
        with Session(engine) as s, s.begin():  # only if still held by that job
            res = s.execute(update(Run).where(Run.id == run_id, Run.lease_owner == f"{SLURM_OWNER}{job}")
                            .values(status="failed" if error else "interrupted",
                                    error=f"slurm job {job}: {error}" if error else None,
                                    finished=now() if error else None,
                                    lease_owner=None, lease_expires=None))
        n += res.rowcount
    return n


def slurm_overview(engine, sync: bool = True) -> dict:
    """For `status`: {campaign: {"queued": n, "running": n, "ended": n}} over the runs held by a
    Slurm job, from Slurm's state ("ended": the job is over, its outcome not yet ingested, or
    Slurm cannot be asked). With sync, first ingests finished runs and marks vanished ones
    interrupted (reclaim_stale), so the database's counts are current."""
    if sync:
        reclaim_stale(engine)
    with Session(engine) as s:
        rows = s.execute(select(Campaign.name, Run.lease_owner).join(Campaign)
                         .where(Run.status == "running")).all()
    rows = [(name, _slurm_job(owner)) for name, owner in rows if _slurm_job(owner)]
    try:
        states = slurm_states(job for _, job in rows)
    except SlurmUnavailable:
        states = {}
    out: dict = {}
    for name, job in rows:
        c = out.setdefault(name, {"queued": 0, "running": 0, "ended": 0})
        st = states.get(job)
        if st in ("PENDING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "CONFIGURING"):
            c["queued"] += 1
        elif st in SLURM_LIVE:
            c["running"] += 1
        else:
            c["ended"] += 1
    return out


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


def _unclaim(engine, run_id: int, old_status: str) -> None:
    """Undo a claim whose submission failed."""
    with Session(engine) as s, s.begin():
        s.execute(update(Run).where(Run.id == run_id, Run.lease_owner == OWNER).values(
            status=old_status, attempts=Run.attempts - 1, lease_owner=None, lease_expires=None))


def _set_owner(engine, run_id: int, owner: str) -> None:
    """Hand a run's lease to its Slurm job: no expiry, the job's state is the lease."""
    with Session(engine) as s, s.begin():
        s.execute(update(Run).where(Run.id == run_id).values(lease_owner=owner, lease_expires=None))


def _wait_any(handles, timeout: float, poll_s: float) -> list:
    """Handles with .done() (Futures, submitit Jobs): those done, waiting up to timeout for one."""
    deadline = time.monotonic() + timeout
    while True:
        done = [h for h in handles if h.done()]
        if done or time.monotonic() >= deadline:
            return done
        time.sleep(min(poll_s, max(0.0, deadline - time.monotonic())))


def _mark(engine, run_id: int, status: str, error: str | None = None) -> None:
    with Session(engine) as s, s.begin():
        s.execute(update(Run).where(Run.id == run_id).values(
            status=status, error=error, finished=now() if status == "failed" else None,
            lease_owner=None, lease_expires=None))


def runnable(engine, campaigns=None, retry_limit=RETRY_LIMIT):
    """(id, key, status, spec_json, workdir, grain_steps, attempts, geometry, velocity, replica)
    of runs still to do, in plan order."""
    with Session(engine) as s:
        q = select(Run.id, Run.key, Run.status, Run.spec_json, Run.workdir, Run.grain_steps,
                   Run.attempts, Run.geometry, Run.velocity, Run.replica).join(Campaign)
        if campaigns:
            q = q.where(Campaign.name.in_(campaigns))
        rows = s.execute(q.order_by(Run.id)).all()
    return [r for r in rows if to_run(r.status, r.attempts, retry_limit)]


def make_executor(kind: str, workers: int, threads: int, device: str = "cpu", batch: int = 1,
                  **options) -> Executor:
    """The executor of a kind ("local" or "slurm") and device ("cpu" or "cuda"). Each takes
    only the options it honours: workers for local CPU runs (the runs' threads come with each
    submit), batch for the GPU, the Slurm options for Slurm (its runs' CPUs: cpus_per_run)."""
    if kind == "local" and device == "cuda":
        if options:
            raise ValueError(f"the GPU executor takes no {', '.join(sorted(options))}")
        return CudaExecutor(batch)
    if kind == "local":
        if options:
            raise ValueError(f"the local executor takes no {', '.join(sorted(options))}")
        return LocalExecutor(workers)
    if kind == "slurm":
        return SlurmExecutor(device=device, batch=batch, **options)
    raise ValueError(f"executor {kind!r}: expected 'local' or 'slurm'")


def execute(engine, cache_dir: Path, campaigns=None, executor="local", workers=1,
            retry_limit=RETRY_LIMIT, progress=None, executor_options=None, threads=1,
            device="cpu", batch=None) -> dict:
    """Run everything runnable; returns counts {'done', 'failed', 'interrupted'} (with Slurm also
    'submitted': the runs submitted, and 'waiting': those left to the cluster when not waiting).

    executor="slurm": executor_options go to campaign.slurm.SlurmExecutor (partition, account,
    time, cpus_per_run, mem_gb, array_parallelism, sbatch_args, wait, ...). With wait=False the
    driver returns once the jobs are submitted; `status` or `resume` ingests them later.
    device="cuda": batches of `batch` runs on this machine's GPU (None: as many as fit its memory)."""
    counts = {"done": 0, "failed": 0, "interrupted": 0}
    if executor == "slurm":
        counts.update(submitted=0, waiting=0)
    reclaim_stale(engine, counts)
    todo = runnable(engine, campaigns, retry_limit)
    pending = []
    for r in todo:
        if ingest_finished(engine, r.key, r.workdir):  # finished before a crash
            counts["done"] += 1
            continue
        pending.append(r)
    total_work = sum(r.grain_steps for r in pending)
    if progress:
        progress.start(total_work)
    if not pending:
        return counts
    cores = os.cpu_count() or 1
    threads = max(1, min(int(threads), cores))  # numba threads per run
    options = dict(executor_options or {})
    if device == "cuda" and batch is None:
        from dustcollide.kernel.gpu import default_batch
        from dustcollide.schemas.campaign import RunSpec
        batch = default_batch(max(sum(RunSpec.model_validate_json(r.spec_json).n_grains) for r in pending))
    pool = make_executor(executor, workers, threads, device=device, batch=batch or 1, **options)
    futures = {}
    try:
        if pool.batches:
            claimed = [r for r in pending if _claim(engine, r.id, r.status)]  # others: another driver's
            items = [(r.spec_json, r.workdir, str(cache_dir), threads) for r in claimed]
            try:
                handles = pool.submit_batch(items)
            except Exception as exc:
                for r in claimed:
                    _unclaim(engine, r.id, r.status)
                msg = str(exc).strip().splitlines()
                raise UserError(f"{executor} submission failed: {msg[-1] if msg else type(exc).__name__}") from None
            for h, r in zip(handles, claimed):
                _set_owner(engine, r.id, pool.owner(h))
                futures[h] = r
            counts["submitted"] = len(handles)
        queue = [] if pool.batches else list(pending)

        def top_up():
            """Local workers (or a GPU batch): claim a run only when a worker (a batch) is free,
            so `running` means running and a second driver on the same database shares the rest."""
            with sigint_deferred():  # a claimed run is in `futures` before a Ctrl-C counts
                while queue and pool.free_slots(len(futures)) > 0:
                    r = queue.pop(0)
                    if _claim(engine, r.id, r.status):  # else another driver took it
                        futures[pool.submit(r.spec_json, r.workdir, str(cache_dir), threads)] = r
                pool.flush()  # a GPU batch starts with all its runs

        top_up()
        if not pool.wait:
            counts["waiting"] = len(futures)
            futures = {}
        renewed = time.monotonic()
        while futures or queue:  # a GPU batch may still be closing while its runs are done
            done = _wait_any(list(futures), PROGRESS_S if progress else HEARTBEAT_S, pool.poll_s)
            if time.monotonic() - renewed >= HEARTBEAT_S or done:
                _renew(engine, [r.id for r in futures.values()])
                renewed = time.monotonic()
            if progress and getattr(progress, "enabled", True):  # no display: no reading
                progress.running([(r, RunFolder(r.workdir).read_progress()) for f, r in futures.items()
                                  if f not in done])
            for fut in done:
                r = futures.pop(fut)
                try:
                    outcome = RunFolder(Path(fut.result()).parent).read_outcome()
                    ingest(engine, r.key, outcome)
                    counts["done"] += 1
                except Exception as exc:  # the run failed; the others go on
                    status = pool.failure_status(exc)
                    # the job ended oddly but its run had finished
                    if status != "failed" and ingest_finished(engine, r.key, r.workdir):
                        counts["done"] += 1
                        continue
                    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                    _mark(engine, r.id, status, f"{type(exc).__name__}: {msg}")
                    counts[status] += 1
                finally:
                    if progress:
                        progress.advance(r.grain_steps)
            top_up()
    except KeyboardInterrupt:
        pool.stop()
        if pool.detached:
            counts["waiting"] = len(futures)  # their jobs go on; `resume` or `status` ingests them
        else:
            for r in futures.values():
                _mark(engine, r.id, "interrupted")
                counts["interrupted"] += 1
        raise
    finally:
        pool.close()
    return counts
