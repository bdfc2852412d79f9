"""Executors behind one interface: submit(spec_json, workdir, cache_dir, threads) -> Future."""
from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing as mp
import signal


def _die_with_parent() -> None:
    """Linux: a worker gets SIGKILL when its driver dies, so no orphan runs on."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle


def _run(spec_json, workdir, cache_dir, threads):
    from campaign.worker import run_one
    return run_one(spec_json, workdir, cache_dir, threads)


class LocalExecutor:
    """Worker processes on this machine (spawned, so numba and threads start clean)."""

    def __init__(self, workers: int, threads: int):
        self.pool = cf.ProcessPoolExecutor(max_workers=max(1, workers),
                                           mp_context=mp.get_context("spawn"),
                                           initializer=_die_with_parent)

    def submit(self, spec_json, workdir, cache_dir, threads):
        return self.pool.submit(_run, spec_json, workdir, cache_dir, threads)

    def stop(self):
        for p in list(getattr(self.pool, "_processes", {}).values()):
            p.kill()
        self.pool.shutdown(wait=False, cancel_futures=True)

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


def make_executor(kind: str, workers: int, threads: int, **options):
    if kind == "local":
        return LocalExecutor(workers, threads)
    raise ValueError(f"executor {kind!r}: expected 'local'")
