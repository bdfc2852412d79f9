"""One run in its own folder: build or load the aggregates, collide, checkpoint, write the outcome.

The folder's files are campaign.runfolder's. Workers never open the database.
"""
from __future__ import annotations

import time
import zipfile
from pathlib import Path

import numpy as np

from dustcollide.campaign.errors import RunFailed
from dustcollide.campaign.provenance import provenance
from dustcollide.campaign.runfolder import RunFolder
from dustcollide.schemas.versions import ANALYSIS_VERSION
from dustcollide.kernel.aggregate import aggregate_structure, cached_aggregate
from dustcollide.kernel.collision import place_collision
from dustcollide.kernel.fragments import fragment_labels
from dustcollide.kernel.integrate import NumericalFailure, Simulation
from dustcollide.kernel.state import checkpoint_grains
from dustcollide.kernel.observables import CollisionObservables
from dustcollide.schemas.campaign import RunOutcome, RunSpec

# θ = 0 along −x: the paper's "motion to the left" (aggregate 1 starts on the left, moving +x)
ANGLE_AXIS = np.array([-1.0, 0.0, 0.0])


def _row(sim, connect):
    labels = fragment_labels(sim.x, connect)
    sizes = np.bincount(labels)
    return {"step": sim.step, "time": sim.time, "n1": int(sizes.max()), "n_fragments": len(sizes),
            "n_contacts": len(sim.contact_pairs()[0]), "kinetic_energy": sim.kinetic_energy()}


def _settled(rows, window):
    """N1 and the fragment count unchanged over the last `window` seconds."""
    last = rows[-1]
    if last["time"] - rows[0]["time"] < window:
        return False
    for row in reversed(rows):
        if (row["n1"], row["n_fragments"]) != (last["n1"], last["n_fragments"]):
            return False
        if last["time"] - row["time"] >= window:
            return True
    return False


def initial_aggregates(spec: RunSpec, cache_dir, threads=1):
    """The two relaxed aggregates (body frame) and what the outcome records of each: shape,
    orientation, seed, relaxation report and structure as built and as relaxed."""
    material = spec.material
    bodies, reports = [], []
    for k, agg in enumerate(spec.geometry.aggregates):
        semi = agg.shape.semi_axes(spec.n_grains[k], spec.filling_factors[k], material.radius)
        x, report, built = cached_aggregate(cache_dir, semi, spec.n_grains[k], material,
                                            spec.seeds[k], spec.relaxation, threads=threads)
        bodies.append(x)
        reports.append({"shape": agg.shape.model_dump(), "semi_axes": list(semi),
                        "orientation": list(agg.orientation.axis), "seed": spec.seeds[k],
                        "relaxation": report,
                        "structure": {"built": built, "relaxed": aggregate_structure(material, x)}})
    return bodies, reports


def setup_collision(spec: RunSpec, cache_dir, threads=1):
    material = spec.material
    bodies, reports = initial_aggregates(spec, cache_dir, threads)
    a1, a2 = (a.orientation.axis for a in spec.geometry.aggregates)
    x, v, origin = place_collision(bodies[0], bodies[1], a1, a2, spec.velocity, material.radius,
                                   spec.run.gap, spec.geometry.impact_parameter)
    return x, v, origin, reports


class RunLog:
    """One run's bookkeeping around the kernel that integrates it (the CPU's Simulation, or a
    run of a GPU batch, kernel.gpu.BatchRun): its time series, early stop, checkpoints, progress
    file and outcome. The kernel is read through .x, .v, .n, .step, .time, .max_overlap,
    contact_pairs(), kinetic_energy(), save_checkpoint() and load_checkpoint()."""

    def __init__(self, spec: RunSpec, spec_json: str, workdir, cache_dir, threads=1):
        self.spec, self.folder = spec, RunFolder(workdir)
        self.wd = self.folder.path
        self.folder.open(spec_json)
        control = spec.run
        self.total = control.total_steps
        self.out_every = control.steps(control.output_interval)
        self.ck_every = control.steps(control.checkpoint_interval)
        self.folder.write_progress("setup", 0, self.total, 0.0, time.time(), 0)
        self.x, self.v, self.origin, self.reports = setup_collision(spec, cache_dir, threads)
        # the time series (and so the early stop) counts fragments of grains in contact, L < 2r,
        # whatever the analysis says: the analysis reads the final state alone (see `reanalyse`)
        self.connect = 2 * spec.material.radius
        self.ckpt = self.folder.checkpoint
        self.early = self.done = False

    def start(self, sim) -> None:
        """The kernel holds the initial state: go on from the checkpoint where there is one."""
        if self.ckpt.exists():
            try:
                sim.load_checkpoint(self.ckpt)
                self.rows = self.folder.read_timeseries(sim.step)
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                raise RunFailed(f"{self.ckpt}: corrupted checkpoint ({exc})") from None
        else:
            self.rows = [_row(sim, self.connect)]
        self.t0, self.step0, self.started = time.perf_counter(), sim.step, time.time()
        self.done = sim.step >= self.total
        self.folder.write_progress("colliding", sim.step, self.total, sim.time, self.started, self.step0)

    def target(self, step: int) -> int:
        """The next step at which the run is looked at (a time-series row)."""
        return min(self.total, (step // self.out_every + 1) * self.out_every)

    def record(self, sim) -> bool:
        """At a target step: the row, the early stop, the checkpoint. True once the run is over."""
        self.rows.append(_row(sim, self.connect))
        self.folder.write_progress("colliding", sim.step, self.total, sim.time, self.started, self.step0)
        control = self.spec.run
        if control.early_stop.enabled and _settled(self.rows, control.early_stop.window):
            self.early = self.done = True
            return True
        if sim.step % self.ck_every == 0 and sim.step < self.total:
            self.folder.write_timeseries(self.rows)
            sim.save_checkpoint(self.ckpt)
        self.done = sim.step >= self.total
        return self.done

    def finish(self, sim, kernel: dict) -> str:
        """The outcome from the final state; `kernel`: what integrated it, for the provenance."""
        wall = time.perf_counter() - self.t0
        spec = self.spec
        outcome = RunOutcome(
            key=spec.key, **analyse(spec, sim.x, sim.v, self.origin), timeseries=self.rows,
            steps=sim.step, simulated_time=sim.time, early_stopped=self.early,
            max_overlap=sim.max_overlap, wall_s=wall,
            grain_steps_per_s=sim.n * (sim.step - self.step0) / wall if wall > 0 else 0.0,
            aggregates=self.reports, provenance={**provenance(), "seeds": list(spec.seeds), **kernel})
        self.folder.write_result(sim.x, sim.v, self.origin, outcome)
        return str(self.folder.outcome)


def _finished(workdir) -> str | None:
    folder = RunFolder(workdir)
    if folder.finished():
        folder.read_outcome()
        return str(folder.outcome)
    return None


def run_one(spec_json: str, workdir: str, cache_dir: str, threads: int = 1) -> str:
    """Run (or finish) one run on the CPU; returns the path of its outcome.json."""
    spec = RunSpec.model_validate_json(spec_json)
    done = _finished(workdir)
    if done:
        return done
    log = RunLog(spec, spec_json, workdir, cache_dir, threads)
    sim = Simulation(spec.material, log.x, log.v, dt=spec.run.dt, skin=spec.run.skin, threads=threads)
    log.start(sim)
    try:
        while not log.done:
            sim.run(log.target(sim.step) - sim.step)
            log.record(sim)
    except NumericalFailure as exc:
        raise RunFailed(f"numerical failure: {exc}") from None
    return log.finish(sim, {"threads": threads})


def run_batch(items, cache_dir: str) -> dict:
    """Run (or finish) several runs side by side on the GPU (kernel.gpu): items are
    (spec_json, workdir) pairs, all of one time step and skin. A run drops out of the batch as
    soon as it is over (its outcome.json written) or fails, alone, as on the CPU; the others go
    on. Returns {workdir: outcome path, or the reason the run failed}."""
    import numba
    from dustcollide.kernel.gpu import BatchRun, BatchSimulation, device_name
    results, logs = {}, []
    for spec_json, wd in items:
        key = str(Path(wd))
        try:
            spec = RunSpec.model_validate_json(spec_json)
            done = _finished(wd)
            if done:
                results[key] = done
            else:
                logs.append(RunLog(spec, spec_json, wd, cache_dir))
        except Exception as exc:  # this run's set-up: it fails alone
            results[key] = f"{type(exc).__name__}: {exc}"
    if not logs:
        return results
    controls = {(log.spec.run.dt, log.spec.run.skin) for log in logs}
    if len(controls) > 1:
        raise ValueError(f"run_batch: runs of one batch need one time step and skin, got {sorted(controls)}")
    (dt, skin), = controls
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)  # the host's neighbour builds (a relaxation set 1)
    batch = BatchSimulation([(log.spec.material, log.x, log.v, None) for log in logs], dt=dt, skin=skin)
    views = [BatchRun(batch, r) for r in range(len(logs))]
    kernel = {"device": device_name(), "batch": len(logs)}
    # the readable checkpoints in one go (one neighbour rebuild); RunLog.start reports the others
    readable = {r: str(log.ckpt) for r, log in enumerate(logs)
                if log.ckpt.exists() and checkpoint_grains(log.ckpt) == views[r].n}
    if readable:
        batch.load_checkpoints(readable)
        batch.preloaded = readable
    live = []

    def fail(r, reason):
        results[str(logs[r].wd)] = reason
        batch.drop(r)
        if r in live:
            live.remove(r)

    for r, (log, view) in enumerate(zip(logs, views)):
        try:
            log.start(view)
            if log.done:
                results[str(log.wd)] = log.finish(view, kernel)
                batch.drop(r)
            else:
                live.append(r)
        except Exception as exc:
            fail(r, f"{type(exc).__name__}: {exc}")
    while live:
        targets = {r: logs[r].target(views[r].step) for r in live}
        batch.run(min(targets[r] - views[r].step for r in live))
        for r in list(live):
            log, view = logs[r], views[r]
            if r in batch.failed:
                fail(r, f"numerical failure: {batch.failed[r]}")
            elif view.step == targets[r]:
                try:
                    if log.record(view):
                        results[str(log.wd)] = log.finish(view, kernel)
                        batch.drop(r)
                        live.remove(r)
                except Exception as exc:  # its files or its analysis: this run alone
                    fail(r, f"{type(exc).__name__}: {exc}")
    return results


def analyse(spec: RunSpec, x, v, origin) -> dict:
    """The outcome's fields that the spec's `analysis` decides, from the final state: fragments,
    growth ratio, masses, τ fits, monomer angles (and the fragment labels, under "labels")."""
    n_ref = max(spec.n_grains)  # the paper's N: grains of one initial aggregate (the larger one)
    a = spec.analysis
    obs = CollisionObservables(n_ref, large_fraction=a.large_fraction, angle_bins=a.angle_bins,
                               angle_normalisation=a.angle_normalisation, tau_ranges=a.tau_ranges,
                               connect_distance=a.connect_distance or 2 * spec.material.radius
                               ).compute(x, v, origin, ANGLE_AXIS)
    d = obs.as_dict()
    return dict(
        n1=d["n1"], n_reference=n_ref, growth_ratio=d["growth_ratio"],
        n_fragments=d["n_fragments"], n_monomers=d["n_monomers"], monomer_mass=d["monomer_mass"],
        large_fragment_mass=d["large_fragment_mass"], tau=d["tau"], tau_fit=d["tau_fit"],
        size_counts={int(k): c for k, c in d["size_counts"].items()},
        monomer_angles={"edges_deg": d["monomer_angle_histogram"]["edges_deg"],
                        "counts": d["monomer_angle_histogram"]["counts"]},
        fragment_origins=[tuple(c) for c in d["origin_counts"]],
        analysis=analysis_record(a), labels=obs.labels)


def analysis_record(analysis) -> dict:
    """What an outcome records of the analysis it used: its settings and the analysis version."""
    return {**analysis.model_dump(mode="json"), "version": ANALYSIS_VERSION}


def reanalyse_run(spec_json: str, workdir, cache_dir) -> RunOutcome:
    """Apply spec_json's analysis to a finished run from its final snapshot: the outcome a fresh
    run with that analysis would store (the trajectory, time series and provenance are the run's;
    the provenance gains "reanalysed": the code that re-analysed it). The aggregates' records
    (relaxation and structure) are taken again from the aggregate cache in cache_dir, which
    builds and relaxes them anew where they are missing (deterministic: the same aggregates).
    Rewrites final.npz (its labels) and outcome.json; a kill between the two leaves the old
    outcome, so doing it again finishes it."""
    spec = RunSpec.model_validate_json(spec_json)
    folder = RunFolder(workdir)
    old = folder.read_outcome()
    try:
        x, v, origin = folder.read_final(("x", "v", "origin")).values()
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise RunFailed(f"{folder.final}: unreadable final snapshot ({exc})") from None
    keep = old.model_dump(include={"timeseries", "steps", "simulated_time", "early_stopped",
                                   "max_overlap", "wall_s", "grain_steps_per_s"})
    prov = {**old.provenance, "reanalysed": {**provenance(), "analysis": analysis_record(spec.analysis)}}
    aggregates = initial_aggregates(spec, cache_dir)[1]
    outcome = RunOutcome(key=spec.key, **analyse(spec, x, v, origin), **keep, aggregates=aggregates,
                         provenance=prov)
    folder.write_result(x, v, origin, outcome)
    return outcome
