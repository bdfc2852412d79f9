"""The dustcollide command line (typer). Exit codes: 0 success, 1 some runs failed, 2 bad input."""
from __future__ import annotations

import contextlib
import functools
import inspect
import os
import signal
import statistics
import sys
import threading
from enum import Enum
from pathlib import Path
from typing import List, Optional

import typer

from dustcollide.campaign.errors import UserError

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,  # "[m/s]" is text, not markup
                  help="Collisions of adhesive dust aggregates: campaigns, results, critical velocities.")

DbOpt = typer.Option(None, "--db", help="database path or SQLAlchemy URL [default: $DUSTCOLLIDE_DB or ./dustcollide.sqlite]")
JsonOpt = typer.Option(False, "--json", help="print one JSON document on stdout")
WorkOpt = typer.Option(None, "--workdir", help="folder for run folders and the aggregate cache [default: next to the database]")


def _version(value: bool):
    if value:
        from dustcollide.campaign.provenance import code_version
        v = code_version()
        commit = v["git_commit"] or "commit unknown"
        typer.echo(f"dustcollide {v['version']} ({commit}{', modified' if v['git_dirty'] else ''})")
        raise typer.Exit(0)


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and commit, then exit")):
    """Collisions of adhesive dust aggregates: campaigns, results, critical velocities."""


from dustcollide.campaign import api  # noqa: E402  (what each command does; this file parses and prints)
from dustcollide.campaign.api import Device, Executor  # noqa: E402

_db = api.database
_workroot = api.workroot


def _emit(data, as_json: bool, text: str = "") -> None:
    if as_json:
        from dustcollide.campaign.output import dumps
        sys.stdout.write(dumps(data) + "\n")
    elif text:
        typer.echo(text)


AsOpt = typer.Option(None, "--as", help="store the spec under this campaign name (e.g. a stored name's physics differs)")


def _plan(spec_path: Path, db: str, workdir: Optional[Path], rename: Optional[str] = None,
          retry_limit: int = 3, advice: Optional[str] = None):
    return api.register_spec(spec_path, db, workdir, rename, retry_limit, advice,
                             notice=lambda text: typer.echo(text, err=True),
                             command=_command() or "plan")


@app.command()
def plan(spec: Path = typer.Argument(..., help="campaign spec (YAML)"), db: Optional[str] = DbOpt,
         workdir: Optional[Path] = WorkOpt, rename: Optional[str] = AsOpt, as_json: bool = JsonOpt):
    """Validate the spec, register its runs as pending, print the plan and its cost."""
    data = api.plan_campaign(spec, _db(db), workdir, rename, notice=lambda t: typer.echo(t, err=True))
    gs, hours, rates, bound = (data["grain_steps"], data["estimated_cpu_hours_range"],
                               data["grain_steps_per_s_assumed"], data.get("grain_steps_upper_bound"))
    lines = [f"campaign {data['campaign']}: {len(data['runs'])} runs ({data['added']} new), "
             f"{gs:.3g} grain-steps, {hours[0]:.3g}-{hours[1]:.3g} core-hours at {rates[0]:.2g}-"
             f"{rates[1]:.2g} grain-steps/s per run, {data['rate_source']}"
             + ("; fewer where the early stop ends runs sooner" if data["early_stop"] else "")]
    if bound:
        lines.append(f"velocity search: the runs above are its rounds so far; all rounds together at most "
                     f"{data['velocity_count_bound']} velocities per curve, {bound:.3g} grain-steps, "
                     f"{data['estimated_cpu_hours_upper_bound']:.3g} core-hours")
    lines += [f"  {r['key'][:12]}  {r['geometry']:<20} v={r['velocity']:<6g} replica={r['replica']} "
              f"grains={r['grains']}"
              + "".join(f" {k.split('.')[-1]}={v:g}" if isinstance(v, (int, float)) else f" {k.split('.')[-1]}={v}"
                        for k, v in r.get("sweep", {}).items())
              + f" {r['status']}" for r in data["runs"]]
    _emit(data, as_json, "\n".join(lines))


def _spinner(enabled: bool, text: str):
    """A rich status line on stderr for long steps (a no-op with --json)."""
    import contextlib
    if not enabled:
        return contextlib.nullcontext()
    from rich.console import Console
    return Console(stderr=True).status(text)


def _duration(seconds) -> str:
    if seconds is None:
        return ""
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _Progress:
    """Progress on stderr (rich): the share of the grain-steps to do that is done (finished runs,
    and the fraction of each running run from its progress file), and a line per running run
    with its fraction and ETA."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bar = None

    def start(self, total):
        if self.enabled and total:
            import time
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                                TextColumn("{task.fields[eta]}"), console=Console(stderr=True))
            self.bar.start()
            self.total, self.finished, self.t0 = total, 0, time.monotonic()
            self.task = self.bar.add_task("all runs", total=total, eta="")
            self.rows = {}

    def advance(self, n):
        if self.bar:
            self.finished += n
            self._overall(self.finished)

    def _overall(self, completed):
        import time
        spent = time.monotonic() - self.t0
        eta = (self.total - completed) * spent / completed if completed > 0 else None
        self.bar.update(self.task, completed=completed,
                        eta=f"ETA {_duration(eta)}" if eta is not None else "")

    def running(self, items):
        """items: (run row, its read_progress() or None) for each running run."""
        if not self.bar:
            return
        partial, seen = 0.0, set()
        for r, p in items:
            seen.add(r.key)
            fraction = min(1.0, p["fraction"]) if p else 0.0
            partial += fraction * r.grain_steps
            if p is None:
                eta = "starting"
            elif p["phase"] == "setup":
                eta = "building aggregates"
            else:
                eta = f"ETA {_duration(p['eta_s'])}" if p["eta_s"] is not None else ""
            if r.key not in self.rows:
                self.rows[r.key] = self.bar.add_task(
                    f"  {r.key[:8]} {r.geometry} v={r.velocity:g} #{r.replica}", total=1.0, eta="")
            self.bar.update(self.rows[r.key], completed=fraction, eta=eta)
        for key in [k for k in self.rows if k not in seen]:
            self.bar.remove_task(self.rows.pop(key))
        self._overall(self.finished + partial)

    def stop(self):
        if self.bar:
            self.bar.stop()
            self.bar = None


# How the runs of `run` and `resume` are executed: declared once, given to each command as one
# dict of api.run_campaign's keywords (see execution_options); the Slurm ones: docs/cluster.md.
EXECUTION = {
    "workers": (int, typer.Option(1, "--workers", min=1, help="worker processes (local executor)")),
    "executor": (Executor, typer.Option(Executor.local, "--executor")),
    "threads": (int, typer.Option(1, "--threads", min=1, help="numba threads per run (local executor); workers × threads must not exceed the cores")),
    "retry_limit": (int, typer.Option(3, "--retry-limit", min=1, help="attempts per failed run")),
    "device": (Device, typer.Option(Device.cpu, "--device", help="cpu, or cuda: runs in batches on this machine's GPU")),
    "batch": (Optional[int], typer.Option(None, "--batch", min=1, help="with --device cuda: runs per batch [default: as many as fit the GPU's memory, at most 72]")),
    "partition": (Optional[str], typer.Option(None, "--partition", help="Slurm partition")),
    "account": (Optional[str], typer.Option(None, "--account", help="Slurm account")),
    "time": (str, typer.Option("60", "--time", help="Slurm time limit per run (minutes, H:MM:SS, D-HH:MM:SS); runs longer are requeued from their checkpoint")),
    "cpus": (int, typer.Option(1, "--cpus-per-run", min=1, help="CPUs per Slurm run (its numba threads)")),
    "mem": (Optional[float], typer.Option(None, "--mem-gb", help="memory per Slurm run [GB]")),
    "parallelism": (Optional[int], typer.Option(None, "--array-parallelism", min=1, help="at most this many runs at once")),
    "sbatch": (Optional[List[str]], typer.Option(None, "--sbatch-arg", help="extra sbatch flag, long form --name=value (repeatable)")),
    "wait": (bool, typer.Option(True, "--wait/--no-wait", help="wait for the Slurm jobs, or return once submitted")),
    "gpus_per_job": (Optional[int], typer.Option(None, "--gpus-per-job", min=0, max=1, help="with --device cuda: GPUs per Slurm job (one batch each, on one GPU; 0 for the CUDA simulator) [default: 1]")),
}


def execution_options(command):
    """The command gains the EXECUTION options, and receives them as `execution` (a dict)."""
    sig = inspect.signature(command)
    own = [p for name, p in sig.parameters.items() if name != "execution"]
    added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=kind)
             for name, (kind, option) in EXECUTION.items()]

    @functools.wraps(command)
    def with_execution(**kwargs):
        execution = {name: kwargs.pop(name) for name in EXECUTION}
        return command(**kwargs, execution=execution)

    with_execution.__signature__ = sig.replace(parameters=own + added)
    return with_execution


_device = api.check_device_options


@contextlib.contextmanager
def _progress_bar(as_json: bool, executor):
    """A progress bar for running runs; Ctrl-C says what becomes of the running runs."""
    progress = _Progress(not as_json)
    try:
        yield progress
    except KeyboardInterrupt:
        progress.stop()
        msg = ("interrupted: running runs keep their checkpoints; `dustcollide resume` finishes them"
               if Executor(executor) is Executor.local else
               "interrupted: the Slurm jobs go on; `dustcollide status` or `resume` ingests them")
        typer.echo(msg, err=True)
        raise typer.Exit(130)
    finally:
        progress.stop()




def _failed_lines(failed) -> list[str]:
    return [f"  failed {f['key'][:12]} {f['geometry']} v={f['velocity']:g} replica={f['replica']} "
            f"(attempt {f['attempts']}): {f['error'] or 'no reason recorded'}" for f in failed]


def _report_outcome(data, as_json):
    counts, failed = data["ran"], data["failed"]
    text = f"done {counts['done']}, failed {counts['failed']}"
    if "submitted" in counts:
        text += f"; Slurm: submitted {counts['submitted']}, waiting {counts['waiting']}"
    _emit(data, as_json, "\n".join([text, *_failed_lines(failed)]))
    if counts["failed"]:
        raise typer.Exit(1)


@app.command()
@execution_options
def run(spec: Path = typer.Argument(..., help="campaign spec (YAML)"), db: Optional[str] = DbOpt,
        workdir: Optional[Path] = WorkOpt, as_json: bool = JsonOpt, rename: Optional[str] = AsOpt,
        *, execution: dict):
    """Plan if needed, then run every run not yet done (done runs are skipped)."""
    with _progress_bar(as_json, execution["executor"]) as progress:
        data = api.run_campaign(spec, _db(db), workdir=workdir, name=rename, progress=progress,
                                notice=lambda t: typer.echo(t, err=True), **execution)
    _report_outcome(data, as_json)


@app.command()
@execution_options
def resume(db: Optional[str] = DbOpt, campaign: Optional[str] = typer.Option(None, "--campaign", help="only this campaign [default: all]"),
           workdir: Optional[Path] = WorkOpt, as_json: bool = JsonOpt,
           rebuild: bool = typer.Option(False, "--rebuild", help="recreate a lost database from the run folders (their campaign.json, checkpoints and outcomes) first"),
           *, execution: dict):
    """Finish interrupted, pending and failed runs from their checkpoints."""
    with _progress_bar(as_json, execution["executor"]) as progress:
        data = api.resume_campaigns(_db(db), campaign, workdir, rebuild, progress=progress, **execution)
    _report_outcome(data, as_json)


@app.command()
def status(db: Optional[str] = DbOpt, as_json: bool = JsonOpt):
    """Counts of runs by status per campaign; each running run's fraction and ETA, each failed
    run's reason."""
    from dustcollide.campaign.db import STATUSES
    from dustcollide.campaign.plan import group_label
    doc = api.status_document(_db(db))
    data, live, running = doc["campaigns"], doc.get("slurm", {}), doc.get("running", [])
    failed, searches = doc.get("failed", []), doc.get("search", {})
    lines = (["(read-only database: the counts as stored; runs that finished since were not ingested)"]
             if doc.get("read_only") else [])
    for name, c in data.items():
        line = f"{name}: " + ", ".join(f"{c[k]} {k}" for k in STATUSES)
        if live.get(name):
            line += f" (Slurm: {live[name]['queued']} queued, {live[name]['running']} running)"
        lines.append(line)
        for r in (r for r in running if r["campaign"] == name):
            where = (f"{r['fraction']:.1%} of {r['total_steps']} steps, t = "
                     f"{r['simulated_time'] * 1e6:.3g} us" if r["phase"] == "colliding" else
                     "building aggregates" if r["phase"] == "setup" else "not started")
            eta = f", ETA {_duration(r['eta_s'])}" if r["eta_s"] is not None else ""
            lines.append(f"  running {r['key'][:12]} {r['geometry']} v={r['velocity']:g} "
                         f"replica={r['replica']}: {where}{eta}")
        lines += _failed_lines(f for f in failed if f["campaign"] == name)
        lines += [f"  search {group_label(g['geometry'], g['sweep'])}: {_search_text(g)}"
                  for g in searches.get(name, [])]
    _emit(doc, as_json, "\n".join(lines) or "no campaigns")


def _search_text(g) -> str:
    state = ("converged" if g["converged"] else "stopped at max_rounds" if g["stopped"] else
             "running" if g["in_progress"] else "planned")
    parts = []
    for t in g["targets"]:
        where = (f"[{t['bracket'][0]:g}, {t['bracket'][1]:g}]" if t["bracket"] else t["bound"] or "")
        parts.append(f"n_gr = {t['target']:g} {t['status']} {where}".rstrip()
                     + (f" (non-monotone, turns at {', '.join(f'{v:g}' for v in t['turns'])} m/s)"
                        if t["non_monotone"] else ""))
    return f"round {g['round']} ({state}), {len(g['sampled'])} velocities; " + "; ".join(parts)


@app.command()
def reanalyse(spec: Path = typer.Argument(..., help="campaign spec (YAML) whose `analysis` to apply"),
              db: Optional[str] = DbOpt, workdir: Optional[Path] = WorkOpt, as_json: bool = JsonOpt):
    """Apply the spec's `analysis` to the finished runs of its campaign, from their final
    snapshots, and record the aggregates' structure again from the aggregate cache; runs not
    yet done take it when they run. Safe to stop and repeat."""
    progress = _Progress(not as_json)
    try:
        data = api.reanalyse_campaign(spec, _db(db), workdir, progress,
                                      notice=lambda t: typer.echo(t, err=True))
    finally:
        progress.stop()
    failed = data["failed"]
    text = (f"{data['campaign']}: reanalysed {data['reanalysed']} finished run(s), {data['already']} "
            f"already had this analysis" + "".join(f"\n  failed {f['key'][:12]}: {f['error']}" for f in failed))
    _emit(data, as_json, text)
    if failed:
        raise typer.Exit(1)


@app.command()
def migrate(db: Optional[str] = DbOpt, as_json: bool = JsonOpt):
    """Bring a database made by an older dustcollide up to this one's schema (one transaction;
    an SQLite file is first copied to FILE.vN.bak)."""
    from dustcollide.campaign.db import migrate as run_migration
    res = run_migration(_db(db))
    text = (f"schema version {res['from']} -> {res['to']}" + (f"; backup {res['backup']}" if res["backup"] else "")
            if res["from"] != res["to"] else f"schema version {res['to']}: nothing to do")
    _emit(res, as_json, "\n".join([text, *res["notes"]]))


class Axis(str, Enum):
    x = "x"
    y = "y"
    z = "z"


@app.command()
def report(db: Optional[str] = DbOpt,
           campaign: Optional[list[str]] = typer.Option(None, "--campaign", help="campaign [default: the latest]; given more than once: one size series over campaigns that differ only in n_grains"),
           out: Optional[Path] = typer.Option(None, "--out", help="folder for report.md, report.json and figures"),
           velocity: Optional[float] = typer.Option(None, "--velocity", help="velocity [m/s] of the fragment, angle and mass figures [default: highest finished]"),
           axis: Axis = typer.Option(Axis.z, "--axis", help="snapshot projection axis"),
           render: Optional[str] = typer.Option(None, "--render", help="povray: also render each final snapshot with POV-Ray into DIR/povray"),
           extrapolate_to: int = typer.Option(20000, "--extrapolate-to", min=1, help="grains per aggregate to extrapolate size laws to (a sweep of n_grains)"),
           as_json: bool = JsonOpt):
    """Growth-ratio table, v_fu and v_gr per geometry, fragment statistics, figures."""
    from dustcollide.campaign.db import read_only_engine
    from dustcollide.campaign.report import build_report, build_series_report, markdown, write_report
    engine = read_only_engine(_db(db))
    campaigns = list(dict.fromkeys(campaign or []))
    if len(campaigns) > 1:
        if render or velocity is not None:
            raise UserError("--render and --velocity: for one campaign; expected one --campaign with them")
        rep = build_series_report(engine, campaigns, n_target=extrapolate_to)
    else:
        campaign = campaigns[0] if campaigns else None
        rep = build_report(engine, campaign, n_target=extrapolate_to)
    if render not in (None, "povray"):
        raise UserError(f"--render {render!r}: expected 'povray'")
    if render and out is None:
        raise UserError("--render povray: expected --out DIR for the rendered panels")
    if out is not None:
        from dustcollide.campaign.outpaths import output_folder, writing
        with writing(output_folder(out)):
            write_report(rep, out, engine=engine, velocity=velocity, axis=axis.value)
        if render:
            from dustcollide.campaign.figures import render_povray
            with _spinner(not as_json, "rendering snapshots with POV-Ray"):
                render_povray(engine, campaign, out, axis.value)
    _emit(rep, as_json, markdown(rep))


@app.command()
def example(name: Optional[str] = typer.Argument(None, help="example campaign [default: list them]"),
            out: Optional[Path] = typer.Option(None, "--out", help="file to write [default: ./NAME.yaml]"),
            force: bool = typer.Option(False, "--force", help="overwrite an existing file")):
    """Write one of the example campaign specs shipped with dustcollide (smoke, validation, paper, ...)."""
    from importlib import resources
    folder = resources.files("dustcollide").joinpath("campaigns")
    names = sorted(p.name.removesuffix(".yaml") for p in folder.iterdir() if p.name.endswith(".yaml"))
    if name is None:
        typer.echo("\n".join(names))
        return
    if name.removesuffix(".yaml") not in names:
        raise UserError(f"example {name!r}: unknown example; expected one of {', '.join(names)}")
    name = name.removesuffix(".yaml")
    from dustcollide.campaign.outpaths import output_file, write_text
    target = out if out is not None else Path(f"{name}.yaml")
    if target.is_dir():
        target = target / f"{name}.yaml"
    write_text(output_file(target, force), folder.joinpath(f"{name}.yaml").read_text())
    typer.echo(str(target))


@app.command()
def docs(name: Optional[str] = typer.Argument(None, help="a document, e.g. model [default: list them]")):
    """Print one of dustcollide's documents (docs/NAME.md: the model, performance, the studies),
    shipped with the package so that an installed wheel has them too."""
    from importlib import resources
    folder = resources.files("dustcollide").joinpath("docs")
    names = sorted(p.name.removesuffix(".md") for p in folder.iterdir() if p.name.endswith(".md")) \
        if folder.is_dir() else []
    if name is None:
        typer.echo("\n".join(names))
        return
    stem = name.removeprefix("docs/").removesuffix(".md")
    if stem not in names:
        raise UserError(f"docs {name!r}: unknown document; expected one of {', '.join(names)}")
    sys.stdout.write(folder.joinpath(f"{stem}.md").read_text())


class ExportFormat(str, Enum):
    extxyz = "extxyz"
    lammps_dump = "lammps-dump"


@app.command()
def export(run: str = typer.Argument(..., help="run key or unique key prefix"),
           fmt: ExportFormat = typer.Option(..., "--format"),
           out: Optional[Path] = typer.Option(None, "--out", help="file or folder [default: ./<key[:12]>.<ext>]"),
           force: bool = typer.Option(False, "--force", help="overwrite an existing file"),
           db: Optional[str] = DbOpt, as_json: bool = JsonOpt):
    """A run's final snapshot (origin and fragment id per grain) for OVITO or ASE."""
    from dustcollide.campaign.db import read_only_engine
    from dustcollide.campaign.export import export_run
    path = export_run(read_only_engine(_db(db)), run, fmt.value, out, force=force)
    _emit({"path": str(path)}, as_json, str(path))


def _float6(x: float) -> str:
    return f"{x:.10g}"


@app.command()
def query(sql: str = typer.Argument(..., help="one read-only SQL statement"), db: Optional[str] = DbOpt,
          csv: bool = typer.Option(False, "--csv", help="print the rows as CSV (a header line first) on stdout"), as_json: bool = JsonOpt):
    """Read-only SQL over the results (e.g. SELECT * FROM results); also PRAGMA table_info(TABLE)."""
    from dustcollide.campaign.output import csv_text, dumps
    columns, rows = api.query(sql, _db(db))
    if as_json:  # floats exact (repr), as the database holds them
        sys.stdout.write(dumps([dict(zip(columns, r)) for r in rows]) + "\n")
    elif csv:
        sys.stdout.write(csv_text(columns, rows))
    elif rows:
        import pandas as pd
        # floats with 10 significant digits (pandas' default fixed point shows 3.86e-6 as 0.000004);
        # --json and --csv carry them exactly
        typer.echo(pd.DataFrame(rows, columns=columns).to_string(index=False, float_format=_float6))
    else:
        typer.echo("(no rows)")


class Target(str, Enum):
    grain = "grain"
    flat = "flat"


@app.command()
def pair(velocity: float = typer.Option(..., "--velocity", help="relative speed [m/s]"),
         target: Target = typer.Option(Target.grain, "--target"),
         dt: float = typer.Option(50e-12, "--dt", help="time step [s]"), as_json: bool = JsonOpt,
         device: Device = typer.Option(Device.cpu, "--device", help="cpu, or cuda: two grains on the GPU path"),
         preset: str = typer.Option("silica-0.76um", "--preset", help="material preset")):
    """Two grains head-on (or a grain on an immobile flat): stuck, restitution, contact time."""
    try:
        m = api.material(preset)
    except UserError as exc:
        raise UserError(f"--preset {preset!r}: {exc}") from None
    res = api.pair(velocity, m, target.value, dt, device.value)
    text = (f"v = {velocity:g} m/s on {target.value} ({res['material']}): " +
            ("stuck" if res["stuck"] else f"bounced, restitution {res['restitution']:.4f}, "
                                          f"contact time {res['contact_time'] * 1e9:.2f} ns"))
    _emit(res, as_json, text)


@app.command()
def bench(grains: int = typer.Option(20000, "--grains", min=2, help="grains per aggregate"),
          steps: int = typer.Option(1000, "--steps", min=1),
          threads: int = typer.Option(1, "--threads", min=1),
          repeats: int = typer.Option(3, "--repeats", min=1),
          peer: Optional[str] = typer.Option(None, "--peer", help="lammps: the same system in LAMMPS"),
          through_collision: bool = typer.Option(
              False, "--through-collision",
              help="time a whole collision segment by segment (--velocity, --duration, --segments)"),
          velocity: float = typer.Option(15.0, "--velocity",
                                         help="relative velocity for --through-collision [m/s]"),
          duration: float = typer.Option(100e-6, "--duration",
                                         help="simulated time for --through-collision [s]"),
          segments: int = typer.Option(10, "--segments", min=1),
          device: Device = EXECUTION["device"][1], batch: Optional[int] = typer.Option(
              None, "--batch", min=1, help="with --device cuda: copies of the collision side by side [default: 1]"),
          as_json: bool = JsonOpt):
    """Kernel throughput in grain-steps per second (sph-sph at 10 m/s), optionally against LAMMPS;
    or, with --through-collision, over a whole collision until the fragments have spread."""
    from dustcollide.campaign.provenance import cpu_model
    from dustcollide.kernel.bench import bench as run_bench, bench_through_collision
    machine = {"cpu": cpu_model(), "cores": os.cpu_count()}
    on = f"on {machine['cpu']}, {machine['cores']} cores"
    if peer not in (None, "lammps"):
        raise UserError(f"--peer {peer!r}: expected 'lammps'")
    if device is Device.cuda:
        if peer or through_collision:
            raise UserError("--device cuda: times the benchmark collision alone; expected no --peer "
                            "or --through-collision with it")
        _device(device, batch, Executor.local, threads)
        from dustcollide.kernel.bench import bench_gpu
        try:
            res = bench_gpu(n_grains=grains, steps=steps, batch=batch or 1, repeats=repeats)
        except RuntimeError as exc:
            raise UserError(f"bench: {exc}") from None
        res["machine"] = machine
        _emit(res, as_json, f"{res['device']} (host: {on})\n{res['batch']} run(s) of {res['grains_per_run']} "
                            f"grains, {res['steps']} steps: {res['grain_steps_per_s']:.3g} grain-steps/s "
                            f"(min {res['grain_steps_per_s_min']:.3g}, max {res['grain_steps_per_s_max']:.3g}); "
                            f"{res['device_bytes_per_grain']:.0f} bytes of device memory per grain")
        return
    if batch is not None:
        raise UserError("--batch: a GPU option; expected --device cuda with it")
    if through_collision:
        if peer:
            raise UserError("--peer: not available with --through-collision")
        if not (velocity > 0 and duration > 0):
            raise UserError(f"--velocity {velocity:g}, --duration {duration:g}: expected positive values")
        res = bench_through_collision(n_grains=grains, velocity=velocity, duration=duration,
                                      segments=segments, threads=threads)
        res["machine"] = machine
        lines = [on, f"{res['grains']} grains at {velocity:g} m/s for {res['duration_s'] * 1e6:.1f} us, "
                 f"{res['threads']} thread(s): flatness (min/max rate) {res['flatness']:.2f}, "
                 f"normalised by the reference runs {res['normalised_flatness']:.2f}"]
        lines += [f"  t = {r['time_s'] * 1e6:7.1f} us  {r['grain_steps_per_s']:.3g} grain-steps/s  "
                  f"(reference {r['reference_grain_steps_per_s']:.3g}, ratio "
                  f"{r['normalised_rate']:.3f})  {r['contacts']:6d} contacts  "
                  f"spread {r['spread_m'] * 1e3:.3f} mm"
                  for r in res["segments"]]
        _emit(res, as_json, "\n".join(lines))
        return
    try:
        res = run_bench(n_grains=grains, steps=steps, threads=threads, peer=peer, repeats=repeats)
    except RuntimeError as exc:
        raise UserError(f"bench: {exc}") from None
    res["machine"] = machine
    text = (f"{on}\n{res['grains']} grains, {res['steps']} steps, {res['threads']} thread(s): "
            f"{res['grain_steps_per_s']:.3g} grain-steps/s (min {res['grain_steps_per_s_min']:.3g}, "
            f"max {res['grain_steps_per_s_max']:.3g})")
    if peer:
        rr = sorted(res["ratio_per_repeat"])
        text += (f"\nLAMMPS: {res['peer_grain_steps_per_s']:.3g} grain-steps/s; ratio {res['ratio']:.2f}"
                 f" (per alternating repeat: median {statistics.median(rr):.2f}, "
                 f"min {rr[0]:.2f}, max {rr[-1]:.2f})")
    _emit(res, as_json, text)


def main() -> None:
    # Ctrl-C (SIGINT) stops a campaign cleanly, also for a driver started where SIGINT is ignored
    # (a background job of a shell script inherits SIG_IGN, which Python would keep)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _main_unclosed()
    finally:
        from dustcollide.campaign.db import dispose_all
        dispose_all()


def _command() -> str:
    """The subcommand this process runs (for advice that fits it)."""
    return next((a for a in sys.argv[1:] if not a.startswith("-")), "")


def _database_advice(exc) -> str:
    """What to do after a database error, for the command that met it."""
    locked = "locked" in str(exc) or "busy" in str(exc)
    command = _command()
    if command in ("run", "resume"):
        why = " by another process" if locked else ""
        return (f"{why}; finished runs keep their outcome files, and `dustcollide resume` ingests "
                f"them")
    if locked:
        return (f": another process held the write lock for the whole wait; nothing was stored; "
                f"run `dustcollide {command}` again once that process is done")
    return ""


def _main_unclosed() -> None:
    try:
        rc = app(standalone_mode=False)  # returns the exit code of typer.Exit here
        sys.exit(rc if isinstance(rc, int) else 0)
    except UserError as exc:
        typer.echo("error: " + " ".join(str(exc).split("\n")), err=True)  # always one line
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:
        from sqlalchemy.exc import SQLAlchemyError
        if isinstance(exc, SQLAlchemyError):  # e.g. the server went away, a file stayed locked
            from dustcollide.campaign.db import _first_line
            typer.echo(f"error: database: {_first_line(exc)}{_database_advice(exc)}", err=True)
            sys.exit(2)
        # typer's Exit/Abort and click's usage errors (typer may vendor click: no import here)
        if hasattr(exc, "format_message"):
            typer.echo("error: " + " ".join(exc.format_message().split("\n")), err=True)
            sys.exit(getattr(exc, "exit_code", 2) or 2)
        if type(exc).__name__ in ("Exit", "Abort"):
            sys.exit(getattr(exc, "exit_code", 130))
        raise


if __name__ == "__main__":
    main()
