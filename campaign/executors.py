"""Executors behind one interface: submit(spec_json, workdir, cache_dir, threads) -> a handle with
.done() and .result() (a concurrent.futures.Future locally, a submitit Job on Slurm).

An executor may also offer submit_batch(items) -> handles (Slurm: one job array for all runs),
owner(handle) -> the lease owner to record for that run ("slurm:<jobid>"), failure_status(exc)
("failed" or "interrupted"), and detached = True when its jobs outlive the driver.
"""
from __future__ import annotations

import concurrent.futures as cf
import ctypes
import json
import multiprocessing as mp
import os
import re
import shlex
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

try:  # submitit is a dependency; the import is guarded only so local runs never need it
    from submitit.helpers import Checkpointable as _Checkpointable
    from submitit.helpers import DelayedSubmission as _DelayedSubmission
except ImportError:  # pragma: no cover
    _Checkpointable, _DelayedSubmission = object, None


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


class _OwnPool:
    """An executor whose work runs in its own process pool (self.pool): submit, stop and close.

    A worker that dies (killed, out of memory) breaks a ProcessPoolExecutor for good: its
    running runs fail with BrokenProcessPool, and the next submit raises it. The runs still to
    come then go to a fresh pool. A broken pool also never stops a worker it was starting at
    that moment: that one waits for work for ever, and shutting the pool down, or the driver's
    exit, would wait for it. So a broken pool's workers are killed before it is let go."""

    detached = False

    def __init__(self, workers: int, **options):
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
    """Worker processes on this machine, one run at a time each."""

    def __init__(self, workers: int, threads: int):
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
        return self.batch is not None and (self.batch.done() or (Path(self.workdir) / "outcome.json").exists())

    def result(self):
        from dustcollide.campaign.worker import FailedInBatch, RunFailed
        outcome = Path(self.workdir) / "outcome.json"
        if outcome.exists():  # finished, whatever became of the batch after it
            return str(outcome)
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
    return got if got and not got.endswith("outcome.json") else None


class _JobOnce:
    """A Slurm job whose result all runs of its batch share, read once: submitit waits up to
    15 s for a missing result file on every call."""

    def __init__(self, job):
        self.job, self.job_id, self.paths, self._got = job, job.job_id, job.paths, None

    def done(self):
        return self._got is not None or self.job.done()

    def result(self):
        if self._got is None:
            try:
                self._got = (True, self.job.result())
            except Exception as exc:
                self._got = (False, exc)
        ok, value = self._got
        if ok:
            return value
        raise value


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


# ----------------------------------------------------------------------------------------- Slurm

SLURM_OWNER = "slurm:"
# job states in which a run may still produce its outcome: never reclaimed, never re-submitted
SLURM_LIVE = frozenset({"PENDING", "RUNNING", "CONFIGURING", "COMPLETING", "REQUEUED",
                        "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING", "SUSPENDED", "STAGE_OUT",
                        "SIGNALING", "STOPPED", "RESV_DEL_HOLD"})


class SlurmUnavailable(RuntimeError):
    """squeue could not be asked (no Slurm here, or slurmctld not answering): states unknown."""


def _checkpoint_step(workdir: Path) -> int:
    ckpt = workdir / "checkpoint.npz"
    if not ckpt.exists():
        return 0
    try:
        import numpy as np
        with np.load(ckpt) as z:
            return int(z["step"])
    except Exception:  # a corrupted checkpoint is the worker's to report
        return -1


def _log_attempt(workdir: Path) -> None:
    """Each start of a Slurm job appends a line to <workdir>/slurm/attempts.jsonl: job id, host,
    the checkpoint step the run starts from."""
    (workdir / "slurm").mkdir(parents=True, exist_ok=True)
    job = os.environ.get("SLURM_ARRAY_JOB_ID")
    job = (f"{job}_{os.environ.get('SLURM_ARRAY_TASK_ID')}" if job
           else os.environ.get("SLURM_JOB_ID", ""))
    entry = {"job": job, "host": socket.gethostname(), "started": time.time(),
             "restart_count": int(os.environ.get("SLURM_RESTART_COUNT", 0) or 0),
             "resumed_from_step": _checkpoint_step(workdir)}
    with open(workdir / "slurm" / "attempts.jsonl", "a") as fh:
        fh.write(json.dumps(entry) + "\n")


class SlurmRun(_Checkpointable):
    """What a Slurm job runs: one run in its folder, resumed from its checkpoint if any.

    On timeout or preemption submitit calls checkpoint() (SIGUSR2, signal_delay_s before the
    limit) and requeues the job with the same callable; the worker then resumes from the last
    checkpoint.npz. Each start is logged (_log_attempt). It never opens the database.
    """

    def __call__(self, spec_json, workdir, cache_dir, threads):
        from dustcollide.campaign.worker import run_one
        _log_attempt(Path(workdir))
        return run_one(spec_json, workdir, cache_dir, threads)

    def checkpoint(self, spec_json, workdir, cache_dir, threads):
        # the worker checkpoints on its own (checkpoint.npz): requeue the same call
        return _DelayedSubmission(SlurmRun(), spec_json, workdir, cache_dir, threads)


class SlurmBatch(_Checkpointable):
    """What a Slurm GPU job runs: one batch of runs side by side on the job's GPU (run_batch),
    each resumed from its checkpoint if any; requeued on timeout as SlurmRun is. Returns
    run_batch's {workdir: outcome path or the reason the run failed}."""

    def __call__(self, items, cache_dir):
        if os.environ.get("SLURM_CPUS_PER_TASK"):  # the host's threads: the job's CPUs, not the node's
            os.environ["NUMBA_NUM_THREADS"] = os.environ["SLURM_CPUS_PER_TASK"]
        from dustcollide.campaign.worker import run_batch
        for _, wd in items:
            if not (Path(wd) / "outcome.json").exists():  # a requeued batch: its finished runs stay
                _log_attempt(Path(wd))
        return run_batch(items, cache_dir)

    def checkpoint(self, items, cache_dir):
        return _DelayedSubmission(SlurmBatch(), items, cache_dir)


_SLURM_TIME = re.compile(r"^(?:(\d+)-)?(\d+)(?::(\d+))?(?::(\d+))?$")
TIME_FORMATS = "minutes, MM:SS, H:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS"


def parse_time_min(value) -> int:
    """Slurm time limit as whole minutes (seconds round up): 90, "90", "45:00" (min:sec),
    "1:30:00", "2-00" (days-hours), "2-00:30", "2-00:00:00". Raises ValueError otherwise."""
    if value is None:
        return 60
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        minutes = int(value)
    else:
        m = _SLURM_TIME.match(str(value).strip())
        if not m:
            raise ValueError(f"{value!r}: expected a Slurm time limit ({TIME_FORMATS})")
        days, a, b, c = m.groups()
        a, b, c = int(a), None if b is None else int(b), None if c is None else int(c)
        if days is None:
            if b is None:
                minutes = a                                   # minutes
            elif c is None:
                minutes = a + (b > 0)                         # minutes:seconds
            else:
                minutes = a * 60 + b + (c > 0)                # hours:minutes:seconds
        else:
            minutes = int(days) * 1440 + a * 60 + (b or 0) + ((c or 0) > 0)
    if minutes < 1:
        raise ValueError(f"{value!r}: expected at least one minute")
    return minutes


# sbatch flags that dustcollide sets itself, and the option that sets each
_OWN_SBATCH = {"time": "--time", "t": "--time", "partition": "--partition", "p": "--partition",
               "account": "--account", "A": "--account", "cpus_per_task": "--cpus-per-run",
               "mem": "--mem-gb", "array": "--array-parallelism", "job_name": "",
               "output": "", "error": "", "signal": "", "open_mode": "",
               "gpus_per_node": "--gpus-per-job", "gpus": "--gpus-per-job"}


def parse_sbatch_args(args) -> dict:
    """Extra sbatch flags ("--qos=high --constraint=skylake --exclusive", or a list of them) as
    submitit's additional_parameters. Only the long form --name[=value] is accepted."""
    if not args:
        return {}
    if isinstance(args, str):
        args = shlex.split(args)
    else:
        args = [a for item in args for a in shlex.split(item)]
    out, i = {}, 0
    while i < len(args):
        a = args[i]
        if not a.startswith("--") or len(a) < 3:
            raise ValueError(f"sbatch flag {a!r}: expected the long form --name or --name=value")
        name, eq, value = a[2:].partition("=")
        if not re.fullmatch(r"[A-Za-z][\w-]*", name):
            raise ValueError(f"sbatch flag {a!r}: expected the long form --name or --name=value")
        key = name.replace("-", "_")
        if key in _OWN_SBATCH:
            own = _OWN_SBATCH[key]
            raise ValueError(f"sbatch flag {a!r}: dustcollide sets --{name} itself"
                             + (f"; use {own}" if own else ""))
        if not eq and i + 1 < len(args) and not args[i + 1].startswith("-"):
            value, i = args[i + 1], i + 1
        out[key] = value if (eq or value) else True
        i += 1
    return out


class SlurmExecutor:
    """One Slurm array task per run (one array per submission batch), through submitit; with
    device="cuda", one array task per GPU batch of up to `batch` runs of one time step and skin,
    each task asking for `gpus_per_job` GPUs (1, the one a batch uses, or 0 for the CUDA simulator).

    submitit's folder is <workroot>/slurm/%j (workroot: the parent of the aggregate cache), and
    each run folder gets a link <workdir>/slurm/<jobid> to its job's files (script, logs, result).
    Jobs outlive the driver: Ctrl-C or killing the driver leaves them queued or running.
    """

    detached = True

    def __init__(self, workers: int = 1, threads: int = 1, *, partition=None, account=None,
                 time=60, cpus_per_run=1, mem_gb=None, array_parallelism=None, sbatch_args=None,
                 signal_delay_s=90, max_requeue=3, job_name="dustcollide", folder=None,
                 setup=None, wait=True, poll_s=1.0, device="cpu", batch=1, gpus_per_job=1):
        import submitit  # noqa: F401  (fail early with a clear ImportError)
        self.device, self.batch, self.gpus_per_job = device, max(1, int(batch or 1)), int(gpus_per_job)
        self.partition, self.account = partition, account
        self.time_min = parse_time_min(time)
        self.cpus_per_run = max(1, int(cpus_per_run or 1))
        self.mem_gb = mem_gb
        self.array_parallelism = array_parallelism
        self.additional = parse_sbatch_args(sbatch_args)
        self.signal_delay_s = int(min(signal_delay_s, max(10, self.time_min * 60 // 4)))
        self.max_requeue, self.job_name = int(max_requeue), job_name
        self.folder, self.setup = folder, setup
        self.wait, self.poll_s = wait, poll_s

    def _executor(self, folder: Path):
        import submitit
        ex = submitit.SlurmExecutor(folder=str(folder), max_num_timeout=self.max_requeue)
        params = dict(job_name=self.job_name, time=self.time_min, cpus_per_task=self.cpus_per_run,
                      signal_delay_s=self.signal_delay_s)
        if self.partition:
            params["partition"] = self.partition
        if self.account:
            params["account"] = self.account
        if self.mem_gb:
            params["mem"] = (f"{int(self.mem_gb)}GB" if float(self.mem_gb) == int(self.mem_gb)
                             else f"{int(float(self.mem_gb) * 1024)}MB")
        if self.array_parallelism:
            params["array_parallelism"] = int(self.array_parallelism)
        if self.device == "cuda" and self.gpus_per_job > 0:
            params["gpus_per_node"] = self.gpus_per_job  # one node per job: the job's GPUs
        if self.additional:
            params["additional_parameters"] = dict(self.additional)
        if self.setup:
            params["setup"] = list(self.setup)
        ex.update_parameters(**params)
        return ex

    def submit_batch(self, items):
        """items: (spec_json, workdir, cache_dir, threads) tuples -> submitit Jobs, same order."""
        items = list(items)
        if not items:
            return []
        folder = Path(self.folder) if self.folder else Path(items[0][2]).parent / "slurm" / "%j"
        ex = self._executor(folder)
        if self.device == "cuda":
            jobs = self._submit_batches(ex, items)
        else:
            with ex.batch():
                jobs = [ex.submit(SlurmRun(), spec, wd, cache, self.cpus_per_run)
                        for spec, wd, cache, _ in items]
        for job, (_, wd, _, _) in zip(jobs, items):
            job = getattr(job, "batch", job)
            link = Path(wd) / "slurm" / str(job.job_id)
            link.parent.mkdir(parents=True, exist_ok=True)
            try:
                if not link.exists():
                    link.symlink_to(job.paths.folder, target_is_directory=True)
            except OSError:
                pass  # filesystems without symlinks: the logs stay under the slurm folder
        return jobs

    def _submit_batches(self, ex, items):
        """One job per batch of up to self.batch runs sharing a time step and skin; a handle per
        run (its item's order), done once its outcome.json is written or its job is over."""
        groups = {}
        for spec, wd, cache, _ in items:
            groups.setdefault(_control(spec), []).append((spec, str(Path(wd))))
        batches = [runs[i:i + self.batch] for runs in groups.values()
                   for i in range(0, len(runs), self.batch)]
        with ex.batch():
            jobs = [ex.submit(SlurmBatch(), b, str(items[0][2])) for b in batches]
        handles = {}
        for job, b in zip(map(_JobOnce, jobs), batches):
            for _, wd in b:
                handles[wd] = _BatchHandle(wd)
                handles[wd].batch = job
        return [handles[str(Path(wd))] for _, wd, _, _ in items]

    def submit(self, spec_json, workdir, cache_dir, threads):
        return self.submit_batch([(spec_json, workdir, cache_dir, threads)])[0]

    @staticmethod
    def owner(job) -> str:
        return f"{SLURM_OWNER}{getattr(job, 'batch', job).job_id}"

    @staticmethod
    def failure_status(exc) -> str:
        """The run's function raised (or its batch said it failed): failed; the job ended without
        a result: interrupted."""
        from submitit.core.utils import FailedJobError
        from dustcollide.campaign.worker import FailedInBatch
        return "failed" if isinstance(exc, (FailedJobError, FailedInBatch)) else "interrupted"

    def stop(self):
        pass  # the jobs are the cluster's: they go on; `resume` or `status` ingests them later

    def close(self):
        pass


def _run_cmd(cmd, timeout=60):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def slurm_states(job_ids) -> dict:
    """{job id: state or None (unknown to Slurm: purged or never existed)} for array-task ids
    ("123_4") and plain ids. squeue first (all of this user's jobs, finished ones it still knows),
    then sacct for the rest. Raises SlurmUnavailable when squeue cannot be asked at all."""
    ids = [str(j) for j in job_ids]
    if not ids:
        return {}
    import getpass
    try:
        res = _run_cmd(["squeue", "-h", "-r", "--states=all", "-u", getpass.getuser(),
                        "-o", "%i|%T"])
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SlurmUnavailable(f"squeue: {exc}") from None
    if res.returncode != 0:
        raise SlurmUnavailable(f"squeue: {res.stderr.strip() or res.returncode}")
    known = {}
    for line in res.stdout.splitlines():
        jid, _, state = line.strip().partition("|")
        if jid:
            known[jid] = state.split()[0] if state else ""
    out = {j: known.get(j) for j in ids}
    missing = [j for j in ids if out[j] is None]
    if missing:
        try:
            res = _run_cmd(["sacct", "-n", "-X", "-P", "-o", "JobID,State", "-j", ",".join(missing)])
            if res.returncode == 0:
                for line in res.stdout.splitlines():
                    jid, _, state = line.strip().partition("|")
                    if jid in out and out[jid] is None and state:
                        out[jid] = state.split()[0]
        except (OSError, subprocess.TimeoutExpired):
            pass
    return out


def slurm_job_error(workdir, job_id) -> str | None:
    """The error a finished job's run raised (from submitit's result file), or None."""
    link = Path(workdir) / "slurm" / str(job_id)
    candidates = [link, Path(workdir).parent.parent / "slurm" / str(job_id)]
    for folder in candidates:
        pkl = folder / f"{job_id}_0_result.pkl"
        if pkl.exists():
            try:
                from submitit.core.utils import pickle_load
                outcome, value = pickle_load(pkl)
            except Exception:
                return None
            if outcome == "error":
                lines = [ln for ln in str(value).splitlines() if ln.strip()]
                return lines[-1].strip() if lines else "error"
            if isinstance(value, dict):  # a GPU batch
                return batch_failure(value, workdir)
            return None
    return None


def make_executor(kind: str, workers: int, threads: int, device: str = "cpu", batch: int = 1,
                  **options):
    if kind == "local" and device == "cuda":
        return CudaExecutor(batch)
    if kind == "local":
        return LocalExecutor(workers, threads)
    if kind == "slurm":
        return SlurmExecutor(workers, threads, device=device, batch=batch, **options)
    raise ValueError(f"executor {kind!r}: expected 'local' or 'slurm'")
