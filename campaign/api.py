"""dustcollide's Python API, and what the command line does: campaign/cli.py is a thin layer that
parses options, calls these functions and prints what they return.

Public (exported at the package's top, docs/api.md): `open`, `Study`, `StudyRun`, `plan_campaign`,
`run_campaign`, `material`, `pair`, `UserError`. Bad input raises UserError with the message the
CLI prints as its one-line error.
"""
from __future__ import annotations

import os
import warnings
from enum import Enum
from pathlib import Path
from typing import Optional

from dustcollide.campaign.errors import UserError
from dustcollide.campaign.runfolder import (AGGREGATES, campaign_specs, current_folder, keep_campaign_spec,
                                            run_folder, run_specs)


class Executor(str, Enum):
    local = "local"
    slurm = "slurm"


class Device(str, Enum):
    cpu = "cpu"
    cuda = "cuda"


def database(db: Optional[str]) -> str:
    """The database: as given, else $DUSTCOLLIDE_DB, else ./dustcollide.sqlite."""
    return str(db) if db else os.environ.get("DUSTCOLLIDE_DB") or "dustcollide.sqlite"


def workroot(db: str, workdir: Optional[Path]) -> Path:
    """The folder of the run folders and the aggregate cache: --workdir, else next to the database."""
    if workdir is not None:
        return Path(workdir).absolute()
    if "://" not in db:
        return Path(db).expanduser().absolute().parent / "dustcollide-runs"
    return Path.cwd() / "dustcollide-runs"


class Quiet:
    """The progress interface the scheduler reports to, doing nothing (the CLI's shows a bar)."""

    def start(self, total):
        pass

    def advance(self, n):
        pass

    def running(self, items):
        pass

    def stop(self):
        pass


# --------------------------------------------------------------------------------- planning

def expanded(spec_path, spec, searched=None):
    """The spec's runs (plan.expand); its refusals name the spec file."""
    from dustcollide.campaign.plan import expand
    try:
        return expand(spec, searched)
    except UserError as exc:
        raise UserError(f"{spec_path}: {exc}") from None


def register_spec(spec_path, db: str, workdir: Optional[Path], rename: Optional[str] = None,
                  retry_limit: int = 3, advice: Optional[str] = None, notice=None,
                  command: str = "plan"):
    """Validate the spec and store its runs (identity-checked, search rounds so far) as pending:
    (spec, runs, engine, runs added, {key: status}). notice(text) hears what the user should know."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import (AS_ADVICE, Outcome, Run, await_write_lock, check_location,
                                         open_database, register)
    from dustcollide.campaign.plan import load_spec
    from dustcollide.campaign.stored import search_states, searched_velocities
    notice = notice or (lambda text: warnings.warn(text, stacklevel=3))
    spec = load_spec(spec_path, rename)
    expanded(spec_path, spec)  # a sweep that repeats runs is refused before a database is made
    root = workroot(db, workdir)
    check_location(db)  # the database first, as it was always checked first
    keep_campaign_spec(root, spec)  # then an unwritable --workdir, before anything is stored
    engine = open_database(db)
    await_write_lock(engine, notice, command)
    runs = expanded(spec_path, spec, searched_velocities(search_states(engine, spec, retry_limit)))
    camp, added = register(engine, spec, runs, root, advice or AS_ADVICE)
    with Session(engine) as s:
        status = dict(s.execute(select(Run.key, Run.status).where(Run.campaign_id == camp.id)).all())
        used = s.scalars(select(Outcome.analysis).join(Run).where(Run.campaign_id == camp.id)).all()
    from dustcollide.campaign.worker import analysis_record
    other = sum(1 for a in used if a != analysis_record(spec.analysis))
    if other and command != "reanalyse":
        notice(f"note: {other} finished run(s) of {spec.name} were analysed with other settings "
               f"than this spec's `analysis`, or by an older analysis; `dustcollide reanalyse "
               f"{spec_path}` applies it")
    return spec, runs, engine, added, status


def plan_campaign(spec, db: Optional[str] = None, workdir=None, name: Optional[str] = None,
                  notice=None) -> dict:
    """Validate a campaign spec (a YAML path), store its runs as pending and price them: the
    document `dustcollide plan --json` prints (runs with keys and status, grain-steps, the
    estimated core-hours and the rate they assume, and where that rate comes from).

    notice(text): what the user should know on the way (default: a warning).

    >>> plan = dustcollide.plan_campaign("campaigns/smoke.yaml", db="study.sqlite")
    """
    from dustcollide.campaign.plan import group_key
    from dustcollide.campaign.stored import cost_rates
    from dustcollide.schemas.campaign import SearchVelocities
    db = database(db)
    cs, runs, engine, added, status = register_spec(spec, db, workdir, name, notice=notice)
    gs = sum(r.grain_steps for r in runs)
    rates, rate_source = cost_rates(engine, sum(sum(r.n_grains) for r in runs) / max(len(runs), 1))
    hours = [gs / rate / 3600 for rate in sorted(rates, reverse=True)]
    bound = None
    if isinstance(cs.velocities, SearchVelocities):  # at most this many velocities per curve
        per_run = {group_key(r.sweep, r.geometry.slug): r.grain_steps for r in runs}
        bound = sum(per_run.values()) * cs.replicas * cs.velocity_count_bound
    return {"campaign": cs.name, "grain_steps": gs, "added": added,
            **({"grain_steps_upper_bound": bound, "velocity_count_bound": cs.velocity_count_bound,
                "estimated_cpu_hours_upper_bound": bound / min(rates) / 3600} if bound else {}),
            "estimated_cpu_hours": hours[1], "estimated_cpu_hours_range": hours,
            "grain_steps_per_s_assumed": list(rates), "rate_source": rate_source,
            "early_stop": cs.run.early_stop.enabled,
            "runs": [{"key": r.key, "geometry": r.geometry.slug, "velocity": r.velocity,
                      "replica": r.replica, "grains": list(r.n_grains), "status": status[r.key],
                      **({"sweep": dict(r.sweep)} if r.sweep else {})}
                     for r in runs]}


# -------------------------------------------------------------------------------- executing

def check_executor_options(executor, workers, threads, partition=None, account=None, time="60",
                           cpus=1, mem=None, parallelism=None, sbatch=None, wait=True):
    """Check every executor option before anything is stored; returns (Slurm options, threads)."""
    from dustcollide.campaign.slurm import parse_sbatch_args, parse_time_min
    executor = Executor(executor)
    if executor is Executor.local:
        cores = os.cpu_count() or 1
        if workers * threads > cores:
            raise UserError(f"--workers {workers} × --threads {threads}: expected at most {cores} "
                            f"(the cores of this machine)")
        given = [name for name, value in (("--partition", partition), ("--account", account),
                                          ("--mem-gb", mem), ("--array-parallelism", parallelism),
                                          ("--sbatch-arg", sbatch)) if value]
        if given:
            raise UserError(f"{given[0]}: a Slurm option; expected --executor slurm with it")
        return None, threads
    # each executor takes only what it honours: Slurm runs one run per array task
    if workers != 1:
        raise UserError(f"--workers {workers}: an option of the local executor; with --executor slurm, "
                        f"--array-parallelism caps the runs at once")
    if threads != 1:
        raise UserError(f"--threads {threads}: an option of the local executor; with --executor slurm, "
                        f"--cpus-per-run gives each run its CPUs")
    try:
        parse_time_min(time)
    except ValueError as exc:
        raise UserError(f"--time {exc}") from None
    try:
        parse_sbatch_args(list(sbatch or []))
    except ValueError as exc:
        raise UserError(f"--sbatch-arg: {exc}") from None
    if mem is not None and not (0 < mem < float("inf")):
        raise UserError(f"--mem-gb {mem:g}: expected a positive, finite number of GB")
    return dict(partition=partition, account=account, time=time, cpus_per_run=cpus, mem_gb=mem,
                array_parallelism=parallelism, sbatch_args=list(sbatch or []), wait=wait), cpus


def check_device_options(device, batch, executor, threads, gpus_per_job=None) -> dict:
    """Check --device, --batch and --gpus-per-job before anything is stored; the executor
    options they add."""
    device, executor = Device(device), Executor(executor)
    if device is Device.cpu:
        given = [n for n, v in (("--batch", batch), ("--gpus-per-job", gpus_per_job)) if v is not None]
        if given:
            raise UserError(f"{given[0]}: a GPU option; expected --device cuda with it")
        return {}
    if executor is Executor.slurm:  # --cpus-per-run gives the job's CPUs (its host threads)
        if batch is None:  # the GPU whose memory would set it is the job's, not this machine's
            raise UserError("--batch: expected with --executor slurm --device cuda (runs per GPU job)")
        from dustcollide.kernel.gpu import unusable
        why = unusable(probe_device=False)  # the jobs' GPUs are not this machine's to probe
        if why:
            raise UserError(f"--device cuda: {why}")
        return {"device": "cuda", "batch": batch, "gpus_per_job": 1 if gpus_per_job is None else gpus_per_job}
    if gpus_per_job is not None:
        raise UserError("--gpus-per-job: a Slurm option; expected --executor slurm with it")
    if threads > 1:
        raise UserError(f"--threads {threads} with --device cuda: expected 1 (a GPU run uses no "
                        f"numba threads)")
    from dustcollide.kernel.gpu import unusable
    why = unusable()
    if why:
        raise UserError(f"--device cuda: {why}")
    return {"device": "cuda", "batch": batch}


def check_folders(rows, root: Path, retry_limit) -> None:
    """Pre-flight over the folders the runs about to execute go on in (current_folder under the
    work folder root), from rows (status, attempts, stored folder, campaign, key); reads only."""
    from dustcollide.campaign.db import to_run
    from dustcollide.campaign.runfolder import RunFolder
    for status, attempts, stored, name, key in rows:  # a running run is reclaimed if its worker died
        if to_run(status, attempts, retry_limit) or status == "running":
            RunFolder(current_folder(stored, root, name, key)).check()


def preflight_run(spec_path, db: str, workdir: Optional[Path], retry_limit: int,
                  rename: Optional[str] = None) -> None:
    """For `run`: validate the spec and check the run folders before the database is touched."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Run, database_url, open_database
    from dustcollide.campaign.plan import load_spec
    spec = load_spec(spec_path, rename)
    runs = expanded(spec_path, spec)
    known = {}
    url = database_url(db)
    if not url.startswith("sqlite:///") or Path(url.removeprefix("sqlite:///")).exists():
        engine = open_database(db, create=True)
        try:
            with Session(engine) as s:
                known = {k: (st, a, w) for k, st, a, w in s.execute(
                    select(Run.key, Run.status, Run.attempts, Run.workdir)
                    .where(Run.key.in_([r.key for r in runs]))).all()}
        finally:
            engine.dispose()
    check_folders([(*known.get(r.key, ("pending", 0, None)), spec.name, r.key) for r in runs],
                  workroot(db, workdir), retry_limit)


def rebuild(db: str, workdir: Optional[Path]) -> int:
    """Recreate the database from the campaigns found under the work folder (resume --rebuild)."""
    from pydantic import ValidationError
    from dustcollide.campaign.db import open_database, register
    from dustcollide.campaign.plan import expand
    from dustcollide.schemas.campaign import CampaignSpec
    root = workroot(db, workdir)
    found = campaign_specs(root)
    if not found:
        raise UserError(f"{root}: no campaign.json under the work folder; nothing to rebuild from "
                        f"(pass --workdir where the run folders are)")
    specs = []
    for path in found:
        try:
            specs.append(CampaignSpec.model_validate_json(path.read_text()))
        except (ValidationError, OSError) as exc:
            raise UserError(f"{path}: unreadable campaign spec ({str(exc).splitlines()[0]})") from None
    engine = open_database(db)
    for spec in specs:
        register(engine, spec, expand(spec), root)
    find_run_folders(engine, root, [s.name for s in specs])
    engine.dispose()
    return len(specs)


def find_run_folders(engine, root: Path, names) -> None:
    """Point each run at the folder that holds its spec.json: folders are named by the first 16
    characters of the run key, and a database migrated from schema 1 keys runs anew."""
    from sqlalchemy import update
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Run
    from dustcollide.schemas.campaign import RunSpec
    with Session(engine) as s, s.begin():
        for name in names:
            for spec_file in run_specs(root, name):
                try:
                    key = RunSpec.model_validate_json(spec_file.read_text()).key
                except (ValueError, OSError):
                    continue
                if spec_file.parent != run_folder(root, name, key):
                    s.execute(update(Run).where(Run.key == key).values(workdir=str(spec_file.parent)))


def relocate_runs(engine, root: Path, names) -> None:
    """The runs not yet done take their current_folder under this work folder; done runs keep
    the record of where they ran."""
    from sqlalchemy import select, update
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, Run
    with Session(engine) as s, s.begin():
        q = select(Run.id, Run.key, Run.workdir, Campaign.name).join(Campaign).where(Run.status != "done")
        if names:
            q = q.where(Campaign.name.in_(names))
        for run_id, key, stored, name in s.execute(q).all():
            folder = current_folder(stored, root, name, key)
            if folder != stored:
                s.execute(update(Run).where(Run.id == run_id).values(workdir=folder))


def next_rounds(engine, db, workdir, names, retry_limit: int = 3) -> int:
    """Plan the next round of every velocity search whose round has finished; the runs added."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, register
    from dustcollide.campaign.plan import expand
    from dustcollide.campaign.stored import search_states, searched_velocities
    from dustcollide.schemas.campaign import CampaignSpec, SearchVelocities
    with Session(engine) as s:
        q = select(Campaign.spec_json)
        if names:
            q = q.where(Campaign.name.in_(names))
        specs = [CampaignSpec.model_validate_json(j) for j in s.scalars(q)]
    added = 0
    for spec in specs:
        if isinstance(spec.velocities, SearchVelocities):
            runs = expand(spec, searched_velocities(search_states(engine, spec, retry_limit)))
            added += register(engine, spec, runs, workroot(db, workdir))[1]
    return added


def execute_rounds(engine, db, workdir, names, executor, workers, retry_limit, options, threads,
                   progress=None) -> dict:
    """Run what is runnable; where a velocity search has finished a round, plan the next one
    and run that, until none is left (with Slurm and --no-wait: one round per call). The counts
    of what ran ({"done": n, "failed": n, ...}). A KeyboardInterrupt leaves every running run
    its checkpoint, for a later resume."""
    from dustcollide.campaign.scheduler import execute
    total: dict = {}
    while True:
        opts = dict(options or {})
        gpu = {k: opts.pop(k) for k in ("device", "batch") if k in opts}
        counts = execute(engine, workroot(db, workdir) / AGGREGATES, names, Executor(executor).value,
                         workers, retry_limit, progress or Quiet(), opts, threads, **gpu)
        for k, v in counts.items():
            total[k] = total.get(k, 0) + v
        if not next_rounds(engine, db, workdir, names, retry_limit):
            return total


def failed_runs(engine, campaigns=None) -> list[dict]:
    """Failed runs with their reasons (for run, resume and status)."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, Run
    with Session(engine) as s:
        q = (select(Campaign.name, Run.key, Run.geometry, Run.velocity, Run.replica, Run.attempts,
                    Run.error).join(Campaign).where(Run.status == "failed").order_by(Run.id))
        if campaigns:
            q = q.where(Campaign.name.in_(campaigns))
        return [{"campaign": c, "key": k, "geometry": g, "velocity": v, "replica": r,
                 "attempts": a, "error": e} for c, k, g, v, r, a, e in s.execute(q).all()]


def outcome_document(engine, counts, campaigns=None) -> dict:
    """What `run` and `resume` report: the counts of this call, every campaign's, the failures."""
    from dustcollide.campaign.db import status_counts
    return {"ran": counts, "campaigns": status_counts(engine), "failed": failed_runs(engine, campaigns)}


def run_campaign(spec, db: Optional[str] = None, workers: int = 1, threads: int = 1, workdir=None,
                 retry_limit: int = 3, name: Optional[str] = None, executor: str = "local",
                 device: str = "cpu", batch: Optional[int] = None, progress=None, notice=None,
                 gpus_per_job: Optional[int] = None, **slurm) -> dict:
    """Plan a campaign spec (a YAML path) if needed, then run every run not yet done, velocity
    search rounds included, as `dustcollide run` does: a stored campaign name must have the
    same physics (else UserError; name= stores it under another), done runs are skipped, and
    calling it again resumes what an interruption left. Returns the document `run --json`
    prints: {"ran": counts, "campaigns": status counts, "failed": [...]}. slurm: the Slurm
    executor's options (partition, account, time, cpus, mem, parallelism, sbatch, wait);
    progress: an object with the scheduler's progress methods (api.Quiet's); notice(text): what
    the user should know on the way (default: a warning).

    >>> dustcollide.run_campaign("campaigns/smoke.yaml", db="study.sqlite", workers=2)
    """
    db = database(db)
    options, threads = _execution_options(executor, workers, threads, device, batch, gpus_per_job, slurm)
    preflight_run(spec, db, workdir, retry_limit, name)
    cs, _, engine, _, _ = register_spec(spec, db, workdir, name, retry_limit=retry_limit,
                                        notice=notice, command="run")
    relocate_runs(engine, workroot(db, workdir), [cs.name])
    counts = execute_rounds(engine, db, workdir, [cs.name], executor, workers, retry_limit,
                            options, threads, progress)
    return outcome_document(engine, counts, [cs.name])


def resume_campaigns(db: Optional[str] = None, campaign: Optional[str] = None, workdir=None,
                     rebuild_first: bool = False, workers: int = 1, threads: int = 1,
                     retry_limit: int = 3, executor: str = "local", device: str = "cpu",
                     batch: Optional[int] = None, progress=None, gpus_per_job: Optional[int] = None,
                     **slurm) -> dict:
    """Finish the interrupted, pending and failed runs of every stored campaign (or of one,
    `campaign`) from their checkpoints, velocity search rounds included, as `dustcollide resume`
    does; rebuild_first recreates a lost database from the run folders first. The other
    arguments and the document returned are run_campaign's."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, Run, open_database
    db = database(db)
    options, threads = _execution_options(executor, workers, threads, device, batch, gpus_per_job, slurm)
    if rebuild_first:
        rebuild(db, workdir)
    engine = open_database(db, create=False)
    with Session(engine) as s:
        if campaign is not None:
            names = list(s.scalars(select(Campaign.name)))
            if campaign not in names:
                raise UserError(f"--campaign {campaign!r}: unknown campaign; the database holds "
                                f"{', '.join(names) or 'none'}")
        q = select(Run.status, Run.attempts, Run.workdir, Campaign.name, Run.key).join(Campaign)
        if campaign is not None:
            q = q.where(Campaign.name == campaign)
        rows = s.execute(q).all()
    root = workroot(db, workdir)
    check_folders(rows, root, retry_limit)
    names = [campaign] if campaign else None
    relocate_runs(engine, root, names)
    next_rounds(engine, db, workdir, names, retry_limit)  # killed between rounds: plan the next
    counts = execute_rounds(engine, db, workdir, names, executor, workers, retry_limit, options,
                            threads, progress)
    return outcome_document(engine, counts, names)


def _execution_options(executor, workers, threads, device, batch, gpus_per_job, slurm):
    """(the executor's options, the runs' threads), every option checked before anything is stored."""
    options, threads = check_executor_options(executor, workers, threads, **slurm)
    return {**(options or {}), **check_device_options(device, batch, executor, threads, gpus_per_job)}, threads


def status_document(db: Optional[str] = None) -> dict:
    """What `status --json` prints: counts of runs by status per campaign, and where there are
    any: the Slurm jobs' counts, each running run's progress, each failed run's reason, each
    velocity search's state, and "read_only" where the database could only be read (its counts
    as stored). Ingests the Slurm runs that have finished, where it may write."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, Run, open_for_reading, status_counts
    from dustcollide.campaign.runfolder import RunFolder
    from dustcollide.campaign.scheduler import slurm_overview
    engine, can_write = open_for_reading(database(db))
    # asks Slurm only when some run is held by a Slurm job; syncs only a database it may write
    live = slurm_overview(engine, sync=can_write)
    data = status_counts(engine)
    with Session(engine) as s:
        rows = s.execute(select(Campaign.name, Run.key, Run.geometry, Run.velocity, Run.replica,
                                Run.workdir, Run.lease_owner).join(Campaign)
                         .where(Run.status == "running").order_by(Run.id)).all()
    running = []
    for name, key, geometry, velocity, replica, workdir, owner in rows:
        p = RunFolder(workdir).read_progress() or {}
        running.append({"campaign": name, "key": key, "geometry": geometry, "velocity": velocity,
                        "replica": replica, "held_by": owner, "phase": p.get("phase"),
                        "fraction": p.get("fraction"), "step": p.get("step"),
                        "total_steps": p.get("total_steps"),
                        "simulated_time": p.get("simulated_time"), "eta_s": p.get("eta_s")})
    failed, searches = failed_runs(engine), search_summaries(engine)
    return {"campaigns": data, **({"slurm": live} if live else {}),   # the contract, plus
            **({"running": running} if running else {}),              # what is going on
            **({"failed": failed} if failed else {}),
            **({"search": searches} if searches else {}),
            **({} if can_write else {"read_only": True})}


def search_summary(state) -> dict:
    """What status and report say of one group's velocity search."""
    return {"round": state.round, "rounds": len(state.rounds), "converged": state.converged,
            "stopped": state.stopped, "in_progress": state.in_progress,
            "sampled": state.sampled, "max_velocities": state.max_velocities,
            "targets": [{"target": t.target, "status": t.status,
                         "bracket": list(t.bracket) if t.bracket else None, "estimate": t.estimate,
                         "bound": t.bound, "non_monotone": t.non_monotone, "turns": list(t.turns)}
                        for t in state.targets]}


def search_summaries(engine) -> dict:
    """{campaign: [{"sweep", "geometry", **search_summary}]} for the campaigns with a search."""
    import json
    from sqlalchemy import select
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign
    from dustcollide.campaign.stored import search_states
    from dustcollide.schemas.campaign import CampaignSpec
    with Session(engine) as s:
        specs = [CampaignSpec.model_validate_json(j) for j in s.scalars(select(Campaign.spec_json))]
    out = {}
    for spec in specs:
        for key, state in search_states(engine, spec).items():
            g = json.loads(key)
            out.setdefault(spec.name, []).append({"sweep": g["sweep"], "geometry": g["geometry"],
                                                  **search_summary(state)})
    return out


def reanalyse_campaign(spec, db: Optional[str] = None, workdir=None, progress=None, notice=None) -> dict:
    """Apply a spec's `analysis` to the finished runs of its stored campaign, from their final
    snapshots, and record the aggregates' structure again from the aggregate cache, as
    `dustcollide reanalyse` does (safe to stop and repeat). Returns what `reanalyse --json`
    prints: {"campaign", "reanalysed", "already", "failed", "analysis"}."""
    from sqlalchemy import select, update
    from sqlalchemy.orm import Session
    from dustcollide.campaign.db import Campaign, Outcome, Run, ingest, open_database
    from dustcollide.campaign.errors import RunFailed
    from dustcollide.campaign.plan import load_spec
    from dustcollide.campaign.worker import analysis_record, reanalyse_run
    from dustcollide.schemas.campaign import RunSpec
    progress, db = progress or Quiet(), database(db)
    name = load_spec(spec).name
    check = open_database(db, create=False)  # an existing database, holding that campaign
    with Session(check) as s:
        names = list(s.scalars(select(Campaign.name)))
    check.dispose()
    if name not in names:
        raise UserError(f"{spec}: campaign {name!r} is not in the database (it holds "
                        f"{', '.join(names) or 'none'}); expected a spec of a stored campaign")
    cs, _, engine, _, _ = register_spec(
        spec, db, workdir, notice=notice, command="reanalyse",
        advice="reanalyse applies only a spec's `analysis`: change nothing else of the stored "
               "campaign's spec, or `run` this one under another name with --as")
    wanted = analysis_record(cs.analysis)
    with Session(engine) as s:
        rows = s.execute(select(Run.key, Run.spec_json, Run.workdir, Outcome.analysis)
                         .join(Outcome).join(Campaign).where(Run.status == "done", Campaign.name == cs.name)
                         .order_by(Run.id)).all()
    # a kill between the outcome and the run's spec leaves the spec behind: that is redone too
    todo = [r for r in rows if r.analysis != wanted
            or RunSpec.model_validate_json(r.spec_json).analysis != cs.analysis]
    progress.start(len(todo))
    done, failed = 0, []
    for key, spec_json, wd, _ in todo:
        new = RunSpec.model_validate_json(spec_json).model_copy(update={"analysis": cs.analysis})
        try:
            outcome = reanalyse_run(new.model_dump_json(), wd, workroot(db, workdir) / AGGREGATES)
        except RunFailed as exc:
            failed.append({"key": key, "error": str(exc)})
            continue
        finally:
            progress.advance(1)
        ingest(engine, key, outcome)
        with Session(engine) as s, s.begin():
            s.execute(update(Run).where(Run.key == key).values(spec_json=new.model_dump_json()))
        done += 1
    return {"campaign": cs.name, "reanalysed": done, "already": len(rows) - len(todo),
            "failed": failed, "analysis": wanted}


def query(sql: str, db: Optional[str] = None) -> tuple[list, list]:
    """One read-only SQL statement over a result database, as `dustcollide query`: (column names,
    rows as tuples), floats exact. UserError for anything but one statement that reads."""
    from dustcollide.campaign.query import run_query
    return run_query(sql, database(db))


# ---------------------------------------------------------------------------------- physics

def material(preset: str = "silica-0.76um", **overrides):
    """A grain material (schemas.Material): a preset with any fields overridden; its derived
    constants (equilibrium_overlap, adhesion_force, rolling_stiffness, ...) are properties.

    >>> dustcollide.material(normal_damping=55.6).equilibrium_overlap
    """
    from pydantic import ValidationError
    from dustcollide.schemas.material import material_preset
    try:
        return material_preset(preset, **overrides)
    except ValidationError as err:
        e = err.errors()[0]
        raise UserError(f"material {'.'.join(map(str, e['loc']))}: "
                        f"{e['msg'].removeprefix('Value error, ')}") from None
    except ValueError as exc:
        raise UserError(f"material: {exc}") from None


def pair(velocity: float, material=None, target: str = "grain", dt: float = 50e-12,
         device: str = "cpu") -> dict:
    """Two grains head-on (target "grain") or a grain on an immobile flat ("flat") at a relative
    speed [m/s]: stuck, restitution coefficient, contact time [s] (None if stuck), as
    `dustcollide pair --json`. material: a Material (default: the default preset) or a preset name.

    >>> dustcollide.pair(1.0, material=dustcollide.material(normal_damping=55.6))["restitution"]
    """
    from dustcollide.kernel.integrate import check_time_step
    from dustcollide.kernel.pair import grain_flat, grain_grain
    if material is None or isinstance(material, str):
        material = globals()["material"](material or "silica-0.76um")
    m = material
    if target not in ("grain", "flat"):
        raise UserError(f"--target {target!r}: expected grain or flat")
    if not (velocity > 0 and velocity < 1e4):
        raise UserError(f"--velocity {velocity}: expected a positive speed in m/s")
    try:
        check_time_step(m, dt)
    except ValueError as exc:
        raise UserError(f"--dt: {exc}") from None
    if Device(device) is Device.cuda:
        if target == "flat":
            raise UserError("--device cuda: for --target grain; expected --device cpu with --target flat")
        check_device_options(device, None, Executor.local, 1)
        res = grain_grain(m, velocity, dt=dt, device="cuda").as_dict()
    else:
        res = (grain_flat if target == "flat" else grain_grain)(m, velocity, dt=dt).as_dict()
    res["target"], res["device"], res["material"] = target, Device(device).value, m.name
    if res["contact_time"] == float("inf"):
        res["contact_time"] = None
    from dustcollide.campaign.output import plain
    return {k: plain(v) for k, v in res.items()}


def curve_critical_velocities(growth_ratios: dict, n_grains=None, n_boot: int = 1000) -> dict:
    """v_fu and v_gr of one growth-ratio curve, computed as the report computes them: linear
    interpolation of the replica-mean n_gr, a bootstrap interval over the replicas, or a bound.
    growth_ratios: {velocity [m/s]: [n_gr of each replica]}; n_grains: (N_1, N_2) of the two
    aggregates (sets the complete-sticking level when they differ).

    >>> dustcollide.curve_critical_velocities({2.5: [1.9, 1.95], 10.0: [0.6, 0.7]})["v_fu"]
    """
    from dustcollide.campaign.report import group_entry
    curve = {float(v): [float(x) for x in xs] for v, xs in growth_ratios.items()}
    sizes = {tuple(n_grains)} if n_grains is not None else {(1, 1)}
    return group_entry(curve, sizes, [], n_boot)


# ----------------------------------------------------------------------------------- reading

def open(db: Optional[str] = None) -> "Study":  # noqa: A001 (the API's name: dustcollide.open)
    """A study: a handle on a result database (a path or an SQLAlchemy URL). Opening it never
    writes, so it also reads a copy in a read-only folder.

    >>> s = dustcollide.open("dustcollide.sqlite"); s.critical_velocities()
    """
    from dustcollide.campaign.db import read_only_engine
    db = database(db)
    return Study(db, read_only_engine(db))


class Study:
    """A result database, read-only. Every table is a pandas DataFrame of the database's values
    (floats exact)."""

    def __init__(self, db: str, engine):
        self.db, self.engine = db, engine

    def __repr__(self):
        return f"dustcollide.Study({self.db!r})"

    def _frame(self, sql: str, **params):
        import pandas as pd
        from sqlalchemy import text
        with self.engine.connect() as conn:
            res = conn.execute(text(sql), params)
            return pd.DataFrame([tuple(r) for r in res.fetchall()], columns=list(res.keys()))

    def _names(self, campaign):
        from dustcollide.campaign.report import campaign_names
        names = campaign_names(self.engine)
        if campaign is None:
            return names
        if campaign not in names:
            raise UserError(f"campaign {campaign!r}: unknown campaign; the database holds "
                            f"{', '.join(names) or 'none'}")
        return [campaign]

    def campaigns(self):
        """One row per campaign: name, runs, and the runs by status (pending, running, done,
        failed, interrupted), as `dustcollide status --json` counts them."""
        import pandas as pd
        from dustcollide.campaign.db import STATUSES, status_counts
        counts = status_counts(self.engine)
        return pd.DataFrame([{"name": n, "runs": sum(c.values()), **{k: c[k] for k in STATUSES}}
                             for n, c in counts.items()], columns=["name", "runs", *STATUSES])

    def results(self, campaign: Optional[str] = None):
        """The `results` view (one row per run, its outcome's columns), optionally of one campaign."""
        self._names(campaign)
        if campaign is None:
            return self._frame("SELECT * FROM results")
        return self._frame("SELECT * FROM results WHERE campaign = :c", c=campaign)

    def report(self, campaign: Optional[str] = None) -> dict:
        """The document `dustcollide report --json` prints (default: the latest campaign)."""
        from dustcollide.campaign.report import build_report
        return build_report(self.engine, campaign)

    def critical_velocities(self, campaign: Optional[str] = None):
        """One row per report group (campaign, geometry, sweep point): v_fu and v_gr, their 95 %
        interval ends, bounds, brackets, the velocity search's rounds and whether it converged,
        and the note: the numbers of `dustcollide report --json`, of every campaign by default."""
        import pandas as pd
        rows = []
        for name in self._names(campaign):
            for g in self.report(name)["groups"]:
                row = {"campaign": name, "geometry": g["geometry"], "sweep": g["sweep"] or None}
                for k in ("v_fu", "v_gr"):
                    ci = g.get(f"{k}_ci") or (None, None)
                    row.update({k: g[k], f"{k}_lo": ci[0], f"{k}_hi": ci[1],
                                f"{k}_bound": g[f"{k}_bound"], f"{k}_bracket": g[f"{k}_bracket"]})
                search = g.get("search") or {}
                row.update({"rounds": search.get("rounds"), "converged": search.get("converged"),
                            "note": g.get("note")})
                rows.append(row)
        return pd.DataFrame(rows)

    def run(self, key: str) -> "StudyRun":
        """One run by its key or a unique key prefix."""
        from dustcollide.campaign.export import find_run
        return StudyRun(self, find_run(self.engine, key))


class StudyRun:
    """One run of a study: its outcome, time series, fragment sizes and final state."""

    def __init__(self, study: Study, row):
        self.study, self.key, self._row = study, row.key, row

    def __repr__(self):
        r = self._row
        return f"StudyRun({r.key[:12]}, {r.geometry}, v={r.velocity:g}, replica={r.replica}, {r.status})"

    @property
    def outcome(self) -> dict:
        """The run's row of the `results` view."""
        frame = self.study._frame("SELECT * FROM results WHERE key = :k", k=self.key)
        return frame.iloc[0].to_dict()

    def timeseries(self):
        """Time [s], N1, fragments, contacts and kinetic energy [J] at each output step."""
        return self.study._frame(
            "SELECT t.step, t.time, t.n1, t.n_fragments, t.n_contacts, t.kinetic_energy "
            "FROM timeseries t JOIN runs r ON r.id = t.run_id WHERE r.key = :k ORDER BY t.step",
            k=self.key)

    def fragment_sizes(self):
        """How many fragments of each size [grains] the final state holds."""
        return self.study._frame(
            "SELECT f.size, f.count FROM fragment_sizes f JOIN runs r ON r.id = f.run_id "
            "WHERE r.key = :k ORDER BY f.size", k=self.key)

    def final_state(self) -> dict:
        """The final snapshot as numpy arrays: positions x [m] and velocities v [m/s] (n × 3),
        fragment id per grain ("fragment") and aggregate of origin (0 or 1, "origin")."""
        from dustcollide.campaign.export import _snapshot
        snap = _snapshot(self._row)
        return {"x": snap["x"], "v": snap["v"], "fragment": snap["labels"], "origin": snap["origin"]}
