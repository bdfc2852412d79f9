"""A run's state outside the force loop: its kinetic energy, and its checkpoint file.

The checkpoint is one format for the CPU kernel (integrate.Simulation) and a run of a GPU batch
(gpu.BatchSimulation), so either resumes the other's: an .npz of the arrays in CHECKPOINT_ARRAYS,
written atomically. Its contacts are listed once each, i < j, with the history as seen from i.
"""
from __future__ import annotations

import os
import zipfile

import numpy as np

from dustcollide.kernel.files import atomic_file

CHECKPOINT_ARRAYS = ("x", "v", "w", "f", "t", "step", "max_overlap", "contact_i", "contact_j", "springs")


def kinetic_energy(material, v, w) -> float:
    """Translational plus rotational kinetic energy [J] of grains with velocities v and angular
    velocities w, (N, 3) arrays."""
    return float(0.5 * material.mass * (v**2).sum() + 0.5 * material.moment_of_inertia * (w**2).sum())


def save_checkpoint(path, *, x, v, w, f, t, step, max_overlap, contact_i, contact_j, springs) -> None:
    """The whole state of a run: grains (x, v, w and the forces f, t to integrate with), the step,
    the largest overlap so far, and the touching contacts (i < j) with their spring history."""
    with atomic_file(path) as fh:
        np.savez(fh, x=x, v=v, w=w, f=f, t=t, step=np.int64(step), max_overlap=max_overlap,
                 contact_i=contact_i, contact_j=contact_j, springs=springs)


def load_checkpoint(path, n: int) -> dict:
    """Every array of a checkpoint of n grains, read into memory ("step" as an int,
    "max_overlap" as a float); ValueError if it holds another number of grains."""
    with np.load(os.fspath(path)) as z:
        if z["x"].shape != (n, 3):
            raise ValueError(f"checkpoint {path}: holds {len(z['x'])} grains, expected {n}")
        got = {k: z[k] for k in CHECKPOINT_ARRAYS}
    got["step"], got["max_overlap"] = int(got["step"]), float(got["max_overlap"])
    return got


def check_checkpoint(path) -> None:
    """Raise (ValueError, OSError, zipfile.BadZipFile, EOFError) saying what is wrong with a
    checkpoint file: not an .npz, arrays missing, or a member cut short. Reads only."""
    if not zipfile.is_zipfile(path):
        raise ValueError("not an .npz (zip) archive")
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in CHECKPOINT_ARRAYS if k not in z.files]
        if missing:
            raise ValueError(f"lacks the arrays {', '.join(missing)}")
        for k in CHECKPOINT_ARRAYS:
            z[k]  # read every array: a truncated member fails here


def checkpoint_grains(path) -> int | None:
    """How many grains a checkpoint holds; None where it cannot be read."""
    try:
        with np.load(os.fspath(path)) as z:
            return len(z["x"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def checkpoint_step(path) -> int:
    """The step a checkpoint was written at: 0 where there is none, -1 where it cannot be read."""
    if not os.path.exists(path):
        return 0
    try:
        with np.load(os.fspath(path)) as z:
            return int(z["step"])
    except Exception:  # a corrupted checkpoint is the worker's to report
        return -1
