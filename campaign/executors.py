"""The executors: what runs a campaign's runs, behind one interface (Executor, below).

LocalExecutor: worker processes on this machine; CudaExecutor: batches on this machine's GPU;
SlurmExecutor (campaign/slurm.py): Slurm array jobs through submitit. scheduler.make_executor
picks one.
"""
from __future__ import annotations

import concurrent.futures as cf
import ctypes
import json
import multiprocessing as mp
import os
import signal
import threading
from pathlib import Path

from dustcollide.campaign.errors import FailedInBatch, RunFailed
from dustcollide.campaign.runfolder import RunFolder


class Executor:
    """What the scheduler asks of an executor (campaign/scheduler.py, execute). A subclass
    implements submit (or, with batches = True, submit_batch) and keeps the defaults it needs.

    submit(spec_json, workdir, cache_dir, threads) -> a handle with .done() and .result() (the
    path of the run's outcome.json, or raises why the run failed).
    """

    batches = False    # True: every run at once through submit_batch (a Slurm job array)
    detached = False   # True: the runs outlive the driver (Ctrl-C leaves them to the cluster)
    wait = True        # False: the driver returns once the runs are submitted
    poll_s = 0.05      # how often the driver looks at its handles [s]

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))

    def free_slots(self, outstanding: int) -> int:
        """How many more runs to claim and submit now, with `outstanding` submitted."""
        return self.workers - outstanding

    def submit(self, spec_json, workdir, cache_dir, threads):
        raise NotImplementedError

    def submit_batch(self, items):
        """items: (spec_json, workdir, cache_dir, threads) -> handles in the same order."""
        return [self.submit(*item) for item in items]

    def flush(self) -> None:
        """Start what submit queued (a GPU batch starts with all its runs)."""

    def owner(self, handle) -> str | None:
        """The lease owner to record for a run (None: the driver itself)."""
        return None

    def failure_status(self, exc) -> str:
        """The status of a run whose handle raised exc: "failed" or "interrupted"."""
        return "failed"

    def stop(self) -> None:
        """Ctrl-C: stop the runs now (their checkpoints stay)."""

    def close(self) -> None:
        """The campaign is over: release what the executor holds."""


def _die_with_parent(parent: int) -> None:
    """Linux: a worker gets SIGKILL when its driver dies, so no orphan runs on. A driver that
    died while this worker was starting up sent no signal: then the worker ends here."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    if os.getppid() != parent:
        os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle


def _run(spec_json, workdir, cache_dir, threads):
    from dustcollide.campaign.worker import run_one
    return run_one(spec_json, workdir, cache_dir, threads)


def _spawn_pool(workers: int, **options) -> cf.ProcessPoolExecutor:
    """Worker processes on this machine, spawned (numba and threads start clean), each killed
    with its driver and leaving Ctrl-C to it."""
    return cf.ProcessPoolExecutor(max_workers=max(1, workers), mp_context=mp.get_context("spawn"),
                                  initializer=_die_with_parent, initargs=(os.getpid(),), **options)


class _OwnPool(Executor):
    """An executor whose work runs in its own process pool (self.pool): submit, stop and close.

    A worker that dies (killed, out of memory) breaks a ProcessPoolExecutor for good: its
    running runs fail with BrokenProcessPool, and the next submit raises it. The runs still to
    come then go to a fresh pool. A broken pool also never stops a worker it was starting at
    that moment: that one waits for work for ever, and shutting the pool down, or the driver's
    exit, would wait for it. So a broken pool's workers are killed before it is let go."""

    def __init__(self, workers: int, **options):
        super().__init__(workers)
        self._pool_args = (workers, options)
        self.pool = _spawn_pool(workers, **options)

    def _submit(self, fn, *args):
        try:
            return self.pool.submit(fn, *args)
        except cf.process.BrokenProcessPool:  # an earlier run's worker died; its runs have failed
            self.stop()
            workers, options = self._pool_args
            self.pool = _spawn_pool(workers, **options)
            return self.pool.submit(fn, *args)

    def stop(self):
        """Kill the workers now (Ctrl-C): their runs keep their checkpoints."""
        self.close(kill=True)

    def close(self, kill: bool = False):
        """Shut the pool down once its runs are over, as shutdown(wait=True) does, but from a
        thread of its own, so as to kill the workers if the pool breaks meanwhile (or at once,
        with kill). The manager thread's own table of workers is read at each look, since the
        GPU's pool starts a fresh worker per batch."""
        pool = self.pool
        workers = getattr(pool, "_processes", None)
        if workers is None:  # shut down already (not `or {}`: an empty table fills up again)
            workers = {}

        def kill_workers():
            for p in list(workers.values()):
                p.kill()
        closing = threading.Thread(target=pool.shutdown, kwargs={"wait": True, "cancel_futures": True},
                                   daemon=True)
        try:
            closing.start()
            while closing.is_alive():
                if kill or getattr(pool, "_broken", False):
                    kill_workers()
                closing.join(0.2)
        except BaseException:  # Ctrl-C while waiting: the workers ignore it, so they go now
            kill_workers()
            raise


class LocalExecutor(_OwnPool):
    """Worker processes on this machine, one run at a time each (the numba threads per run come
    with each submit)."""

    def __init__(self, workers: int):
        super().__init__(workers)

    def submit(self, spec_json, workdir, cache_dir, threads):
        return self._submit(_run, spec_json, workdir, cache_dir, threads)


def _control(spec_json):
    run = json.loads(spec_json)["run"]
    return run["dt"], run["skin"]


def _run_batch(items, cache_dir):
    from dustcollide.campaign.worker import run_batch
    return run_batch(items, cache_dir)


class _BatchHandle:
    """One run of a GPU batch, for the driver: done once its outcome.json is written (the run
    dropped out of the batch) or the batch is over."""

    def __init__(self, workdir):
        self.workdir, self.batch = str(Path(workdir)), None  # as run_batch's keys

    def done(self):
        return self.batch is not None and (self.batch.done() or RunFolder(self.workdir).finished())

    def result(self):
        folder = RunFolder(self.workdir)
        if folder.finished():  # finished, whatever became of the batch after it
            return str(folder.outcome)
        entries = self.batch.result()  # raises what the batch raised
        why = batch_failure(entries, self.workdir)
        if why is not None:
            raise FailedInBatch(why)
        if not entries.get(self.workdir):
            raise RunFailed("the batch ended without this run")
        return entries[self.workdir]


def batch_failure(entries: dict, workdir) -> str | None:
    """Why a run failed inside its GPU batch, from the batch's result (worker.run_batch's
    {workdir: outcome.json's path or the reason}); None where it finished or has no entry."""
    got = entries.get(str(Path(workdir)))
    return got if got and not got.endswith(RunFolder.OUTCOME) else None


class CudaExecutor(_OwnPool):
    """Runs in batches of up to `batch` on this machine's GPU (kernel/gpu.py), one batch at a
    time in a worker process of its own. The driver claims a batch's runs only when no batch is
    running (free_slots), submits them, then flush() starts them together."""

    poll_s = 0.2

    def __init__(self, batch: int):
        self.batch = max(1, int(batch))
        # a fresh process per batch: a CUDA error leaves its context unusable, not the next batch's
        super().__init__(1, max_tasks_per_child=1)
        self.queued, self.current = [], None

    def free_slots(self, outstanding: int) -> int:
        if self.current is not None and not self.current.done():
            return 0
        return self.batch - outstanding  # the queued runs are outstanding already

    def submit(self, spec_json, workdir, cache_dir, threads):
        handle = _BatchHandle(workdir)
        self.queued.append((spec_json, str(workdir), str(cache_dir), handle))
        return handle

    def flush(self):
        """Start a batch of the queued runs that share the first one's time step and skin (the
        others wait for the next batch)."""
        if not self.queued or (self.current is not None and not self.current.done()):
            return
        control = _control(self.queued[0][0])
        now = [q for q in self.queued if _control(q[0]) == control]
        self.queued = [q for q in self.queued if _control(q[0]) != control]
        self.current = self._submit(_run_batch, [(spec, wd) for spec, wd, _, _ in now], now[0][2])
        for *_, handle in now:
            handle.batch = self.current
