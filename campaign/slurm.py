"""Slurm: the executor of array jobs through submitit (SlurmExecutor), what a job runs (SlurmRun,
SlurmBatch), and what squeue and sacct say of the jobs (slurm_states, slurm_job_error)."""
from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import time
from pathlib import Path

from dustcollide.campaign.errors import FailedInBatch
from dustcollide.campaign.executors import Executor, _BatchHandle, _control, batch_failure
from dustcollide.campaign.runfolder import SLURM, RunFolder

try:  # submitit is a dependency; the import is guarded only so local runs never need it
    from submitit.helpers import Checkpointable as _Checkpointable
    from submitit.helpers import DelayedSubmission as _DelayedSubmission
except ImportError:  # pragma: no cover
    _Checkpointable, _DelayedSubmission = object, None


SLURM_OWNER = "slurm:"
# job states in which a run may still produce its outcome: never reclaimed, never re-submitted
SLURM_LIVE = frozenset({"PENDING", "RUNNING", "CONFIGURING", "COMPLETING", "REQUEUED",
                        "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING", "SUSPENDED", "STAGE_OUT",
                        "SIGNALING", "STOPPED", "RESV_DEL_HOLD"})


class SlurmUnavailable(RuntimeError):
    """squeue could not be asked (no Slurm here, or slurmctld not answering): states unknown."""


def _log_attempt(workdir: Path) -> None:
    """Each start of a Slurm job appends a line to <workdir>/slurm/attempts.jsonl: job id, host,
    the checkpoint step the run starts from."""
    from dustcollide.kernel.state import checkpoint_step
    folder = RunFolder(workdir)
    job = os.environ.get("SLURM_ARRAY_JOB_ID")
    job = (f"{job}_{os.environ.get('SLURM_ARRAY_TASK_ID')}" if job
           else os.environ.get("SLURM_JOB_ID", ""))
    entry = {"job": job, "host": socket.gethostname(), "started": time.time(),
             "restart_count": int(os.environ.get("SLURM_RESTART_COUNT", 0) or 0),
             "resumed_from_step": checkpoint_step(folder.checkpoint)}
    folder.log_attempt(entry)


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
            if not RunFolder(wd).finished():  # a requeued batch: its finished runs stay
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


class SlurmExecutor(Executor):
    """One Slurm array task per run (one array per submission batch), through submitit; with
    device="cuda", one array task per GPU batch of up to `batch` runs of one time step and skin,
    each task asking for `gpus_per_job` GPUs (1, the one a batch uses, or 0 for the CUDA simulator).

    submitit's folder is <workroot>/slurm/%j (workroot: the parent of the aggregate cache), and
    each run folder gets a link <workdir>/slurm/<jobid> to its job's files (script, logs, result).
    Jobs outlive the driver: Ctrl-C or killing the driver leaves them queued or running.
    """

    batches = True
    detached = True

    def __init__(self, *, partition=None, account=None,
                 time=60, cpus_per_run=1, mem_gb=None, array_parallelism=None, sbatch_args=None,
                 signal_delay_s=90, max_requeue=3, job_name="dustcollide", folder=None,
                 setup=None, wait=True, poll_s=1.0, device="cpu", batch=1, gpus_per_job=1):
        import submitit  # noqa: F401  (fail early with a clear ImportError)
        super().__init__(1)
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
        # the aggregate cache (items' cache_dir) lies in the work folder
        folder = Path(self.folder) if self.folder else Path(items[0][2]).parent / SLURM / "%j"
        ex = self._executor(folder)
        if self.device == "cuda":
            jobs = self._submit_batches(ex, items)
        else:
            with ex.batch():
                jobs = [ex.submit(SlurmRun(), spec, wd, cache, self.cpus_per_run)
                        for spec, wd, cache, _ in items]
        for job, (_, wd, _, _) in zip(jobs, items):
            job = getattr(job, "batch", job)
            link = RunFolder(wd).slurm / str(job.job_id)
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

    def owner(self, job) -> str:
        return f"{SLURM_OWNER}{getattr(job, 'batch', job).job_id}"

    def failure_status(self, exc) -> str:
        """The run's function raised (or its batch said it failed): failed; the job ended without
        a result: interrupted."""
        from submitit.core.utils import FailedJobError
        return "failed" if isinstance(exc, (FailedJobError, FailedInBatch)) else "interrupted"

    def stop(self):
        pass  # the jobs are the cluster's: they go on; `resume` or `status` ingests them later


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
    link = RunFolder(workdir).slurm / str(job_id)
    candidates = [link, Path(workdir).parent.parent / SLURM / str(job_id)]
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


