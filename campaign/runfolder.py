"""The work folder's layout and a run folder's files: their names, and how each is written and read.

    <work folder>/
        aggregates/                  the aggregate cache (kernel.aggregate)
        slurm/<job>/                 submitit's job folders (unless --slurm-folder says otherwise)
        <campaign>/campaign.json     the campaign's spec, to rebuild a lost database from
        <campaign>/<key[:16]>/       one run's folder (RunFolder):
            spec.json                the run's spec
            progress.json            how far it is (for the driver and `status`)
            timeseries.json          the time series up to the checkpoint
            checkpoint.npz           the last good state (format: kernel.state)
            final.npz                the final state: x, v, origin, fragment labels
            outcome.json             written last: the run has finished
            slurm/attempts.jsonl     a line per start of one of its Slurm jobs
            slurm/<job>              a link to that job's submitit folder

Every file is written to a temporary name and renamed (kernel.files.atomic_file), so a kill at
any moment leaves either the old or the new file, never half of one. Importing the kernel package
loads its compiled numerics, so what writes imports it when called: reading a run folder
(`status`, `report`, `export`) does without.
"""
from __future__ import annotations

import json
import time
import zipfile
from pathlib import Path

from dustcollide.campaign.errors import RunFailed, UserError
from dustcollide.schemas.campaign import RunOutcome

AGGREGATES, SLURM = "aggregates", "slurm"
CAMPAIGN_SPEC = "campaign.json"
FINAL_ARRAYS = ("x", "v", "origin", "labels")


def write_atomic(path, text: str) -> None:
    from dustcollide.kernel.files import atomic_file
    with atomic_file(path, "w") as fh:
        fh.write(text)


def run_folder(root, campaign: str, key: str) -> Path:
    """Where a run of a campaign lives under the work folder: named by its key's first 16 characters."""
    return Path(root) / campaign / key[:16]


def current_folder(stored, root, campaign: str, key: str) -> str:
    """Where a run not yet done goes on: its stored folder, unless the campaign folder around it
    is gone (the database was moved, or restored from a dump on another machine); then its
    place under this work folder."""
    if stored and Path(stored).parent.exists():
        return stored
    return str(run_folder(root, campaign, key))


def keep_campaign_spec(root, spec) -> None:
    """The campaign's spec beside its run folders (rewritten only where it changed)."""
    folder = Path(root) / spec.name
    path, text = folder / CAMPAIGN_SPEC, spec.model_dump_json(indent=1)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text() != text:
            write_atomic(path, text)
    except OSError as exc:
        raise UserError(f"{folder}: cannot write the run folders ({exc.strerror or exc}); "
                        f"expected a writable --workdir") from None


def campaign_specs(root) -> list[Path]:
    """The campaign.json files under a work folder."""
    return sorted(Path(root).glob(f"*/{CAMPAIGN_SPEC}"))


def run_specs(root, campaign: str) -> list[Path]:
    """The spec.json of every run folder of a campaign under a work folder."""
    return sorted((Path(root) / campaign).glob(f"*/{RunFolder.SPEC}"))


class RunFolder:
    """One run's folder: the paths of its files and the rules for writing and reading them."""

    SPEC, PROGRESS, TIMESERIES = "spec.json", "progress.json", "timeseries.json"
    CHECKPOINT, FINAL, OUTCOME = "checkpoint.npz", "final.npz", "outcome.json"
    FILES = (SPEC, PROGRESS, TIMESERIES, CHECKPOINT, FINAL, OUTCOME)
    RESUMES_FROM = (OUTCOME, CHECKPOINT, TIMESERIES)  # what a rerun reads (the pre-flight's files)

    def __init__(self, path):
        self.path = Path(path)

    def __str__(self):
        return str(self.path)

    spec = property(lambda self: self.path / self.SPEC)
    progress = property(lambda self: self.path / self.PROGRESS)
    timeseries = property(lambda self: self.path / self.TIMESERIES)
    checkpoint = property(lambda self: self.path / self.CHECKPOINT)
    final = property(lambda self: self.path / self.FINAL)
    outcome = property(lambda self: self.path / self.OUTCOME)
    slurm = property(lambda self: self.path / SLURM)

    def log_attempt(self, entry: dict) -> None:
        """A start of a Slurm job on this run: one JSON line appended (a line cut short by a kill
        is the last one, and only a log)."""
        self.slurm.mkdir(parents=True, exist_ok=True)
        with open(self.slurm / "attempts.jsonl", "a") as fh:
            fh.write(json.dumps(entry) + "\n")

    def finished(self) -> bool:
        return self.outcome.exists()

    def has_run_files(self) -> bool:
        return any((self.path / name).exists() for name in self.RESUMES_FROM)

    # --- while the run runs (the folder is its own) ---
    def open(self, spec_json: str) -> None:
        """Make the folder, drop what a killed write left, and keep the run's spec."""
        from dustcollide.kernel.files import remove_partial_files
        self.path.mkdir(parents=True, exist_ok=True)
        remove_partial_files(self.path, self.FILES)
        if not self.spec.exists():
            write_atomic(self.spec, spec_json)

    def write_progress(self, phase: str, step: int, total: int, sim_time: float, started: float,
                       start_step: int) -> None:
        """The run's progress (local workers and Slurm jobs alike): this attempt began at wall
        time `started` from step `start_step`."""
        write_atomic(self.progress, json.dumps({
            "phase": phase, "step": step, "total_steps": total, "simulated_time": sim_time,
            "started": started, "start_step": start_step, "updated": time.time()}))

    def read_progress(self) -> dict | None:
        """A running run's progress: phase ("setup": building or loading the aggregates, or
        "colliding"), fraction of its steps (of the full duration: the early stop may end it
        sooner), simulated time and the ETA of this attempt at its rate so far; None without a
        progress file."""
        try:
            p = json.loads(self.progress.read_text())
            step, total = int(p["step"]), int(p["total_steps"])
        except (OSError, ValueError, KeyError, TypeError):
            return None
        done = step - int(p["start_step"])
        spent = float(p["updated"]) - float(p["started"])
        eta = None
        if p["phase"] == "colliding" and done > 0 and spent > 0:
            eta = max(0.0, (total - step) * spent / done - (time.time() - float(p["updated"])))
        return {"phase": p["phase"], "step": step, "total_steps": total,
                "fraction": step / total if total else 0.0, "simulated_time": p["simulated_time"],
                "eta_s": eta, "updated": p["updated"]}

    def write_timeseries(self, rows) -> None:
        """Before each checkpoint: a kill between the two leaves rows that the resume discards."""
        write_atomic(self.timeseries, json.dumps(rows))

    def read_timeseries(self, up_to_step: int) -> list:
        return [r for r in json.loads(self.timeseries.read_text()) if r["step"] <= up_to_step]

    def write_result(self, x, v, origin, outcome: RunOutcome) -> None:
        """final.npz, then outcome.json (the run counts as finished once that exists)."""
        import numpy as np
        from dustcollide.kernel.files import atomic_file
        with atomic_file(self.final) as fh:
            np.savez_compressed(fh, x=x, v=v, origin=origin, labels=outcome.labels)
        write_atomic(self.outcome, outcome.model_dump_json(exclude={"labels"}))

    # --- reading a finished run ---
    def read_outcome(self) -> RunOutcome:
        try:
            return RunOutcome.model_validate_json(self.outcome.read_text())
        except (ValueError, OSError) as exc:
            raise RunFailed(f"{self.outcome}: corrupted outcome file ({str(exc).splitlines()[0]})") from None

    def read_final(self, arrays=FINAL_ARRAYS) -> dict:
        """The final state's arrays; OSError, KeyError, ValueError or BadZipFile where unreadable."""
        import numpy as np
        with np.load(self.final) as f:
            return {k: f[k] for k in arrays}

    # --- the pre-flight ---
    def check(self) -> None:
        """For a run about to be executed: its outcome.json, checkpoint.npz and timeseries.json,
        where present, must be readable. Reads only; raises UserError naming the file and what to
        do, so the driver can refuse before it changes anything."""
        if self.outcome.exists():
            self._check_outcome()
            return  # a finished run: its outcome is ingested, its checkpoint no longer matters
        if self.checkpoint.exists():
            self._check_checkpoint()

    def _check_outcome(self) -> None:
        from pydantic import ValidationError
        try:
            try:
                data = json.loads(self.outcome.read_bytes())
            except ValueError as exc:
                raise ValueError(f"not valid JSON: {exc}") from None
            try:
                RunOutcome.model_validate(data)
            except ValidationError as exc:
                e = exc.errors()[0]
                raise ValueError(f"{'.'.join(map(str, e['loc'])) or 'top level'}: {e['msg']}") from None
        except (ValueError, OSError) as exc:
            reason = " ".join(str(exc).split())[:120]
            raise UserError(f"{self.outcome}: corrupted outcome file ({reason}); delete it to rerun that "
                            f"run from its last checkpoint") from None

    def _check_checkpoint(self) -> None:
        from dustcollide.kernel.state import check_checkpoint
        ckpt, ts = self.checkpoint, self.timeseries
        restart = f"delete {ckpt.name} and {ts.name} in {self.path} to restart that run from the beginning"
        try:
            check_checkpoint(ckpt)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            reason = " ".join(str(exc).split())[:120] or type(exc).__name__
            raise UserError(f"{ckpt}: corrupted checkpoint ({reason}); {restart}") from None
        try:
            rows = json.loads(ts.read_text())
            if not isinstance(rows, list) or not all(isinstance(r, dict) and "step" in r for r in rows):
                raise ValueError("expected a list of time-series rows")
        except (OSError, ValueError) as exc:
            reason = " ".join(str(exc).split())[:120]
            raise UserError(f"{ts}: corrupted time series of the checkpoint ({reason}); {restart}") from None
