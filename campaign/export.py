"""A run's final snapshot (final.npz) as extended XYZ or a LAMMPS dump, for OVITO, ASE and friends.

extxyz follows the ASE/OVITO convention: positions and radii in Ångström (the comment line says
`units=angstrom`), velocities in m/s in a column `vel_m_s` (not `velo`, which ASE would read as
velocities in its own units); the comment line's `time` is in s, `impact_velocity` in m/s.
The LAMMPS dump is in LAMMPS `units micro`, stated in the file by LAMMPS's own `ITEM: UNITS`
section (`micro`): positions, box bounds and radius in µm, velocities in µm/µs = m/s, `ITEM: TIME`
in µs. (In SI the cell of a µm-sized system, ~1e-14 m³, is below OVITO's tolerance: its cluster
analysis calls it degenerate.) Both carry per grain the aggregate of origin (0/1; the dump's type
is origin + 1) and the fragment id (0 = largest fragment).

Every number is written as the shortest decimal that parses back to the very float64 computed
(Python's repr): SI value × 1e10 (Å) or × 1e6 (µm, µs), both factors exact in binary; velocities
unscaled. So float(text) == value * factor bit for bit, e.g. the radius 0.76e-6 m reads 7600.0 Å
and 0.76 µm.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from dustcollide.campaign.db import Outcome, Run
from dustcollide.campaign.errors import UserError
from dustcollide.campaign.outpaths import output_file, write_text
from dustcollide.campaign.runfolder import RunFolder

FORMATS = {"extxyz": "extxyz", "lammps-dump": "lammpstrj"}  # format -> file extension
ANGSTROM = 1e10  # Å per metre (extxyz)
MICRO = 1e6  # µm per metre and µs per second (LAMMPS units micro; velocities: µm/µs = m/s)


def _num(value) -> str:
    """The shortest text that float() parses back to exactly this float64 (e.g. 5.66e-13, 0.76)."""
    return repr(float(value))


def find_run(engine, key_prefix: str):
    """The one run whose key is key_prefix or starts with it (with its outcome's steps and time)."""
    prefix = (key_prefix or "").strip().lower()
    if not prefix:
        raise UserError("export: expected a run key or key prefix (see `dustcollide plan`)")
    with Session(engine) as s:
        rows = s.execute(select(Run.key, Run.geometry, Run.velocity, Run.replica, Run.status,
                                Run.workdir, Run.spec_json, Outcome.steps, Outcome.simulated_time)
                         .outerjoin(Outcome).where(Run.key.startswith(prefix, autoescape=True))
                         .order_by(Run.id).limit(6)).all()
    if not rows:
        raise UserError(f"export: no run with key {key_prefix!r} (run keys: `dustcollide plan SPEC` or "
                        f"`dustcollide query \"SELECT key, geometry, velocity FROM results\"`)")
    if len(rows) > 1:
        some = ", ".join(f"{r.key[:12]} ({r.geometry}, v={r.velocity:g}, replica {r.replica})"
                         for r in rows[:5])
        raise UserError(f"export: key prefix {key_prefix!r} is ambiguous: it matches {some}"
                        f"{', ...' if len(rows) > 5 else ''}; give more characters")
    return rows[0]


def _snapshot(run):
    folder = RunFolder(run.workdir or "")
    path = folder.final
    if not path.exists():
        raise UserError(f"export: run {run.key[:12]} ({run.geometry}, v={run.velocity:g}) is "
                        f"{run.status}: no final snapshot {path} yet (`dustcollide resume` finishes it)")
    try:
        return folder.read_final()
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise UserError(f"export: {path}: unreadable final snapshot ({exc})") from None


def _extxyz(run, snap, radius) -> str:
    x = np.asarray(snap["x"], dtype=np.float64) * ANGSTROM
    v = np.asarray(snap["v"], dtype=np.float64)
    n = len(x)
    header = ('Properties=species:S:1:pos:R:3:vel_m_s:R:3:origin:I:1:fragment:I:1:radius:R:1 '
              f'units=angstrom velocity_units=m/s run_key={run.key} geometry={run.geometry} '
              f'impact_velocity={_num(run.velocity)} replica={run.replica} '
              f'time={_num(run.simulated_time or 0.0)} step={run.steps or 0} pbc="F F F"')
    lines = [str(n), header]
    r = _num(float(radius) * ANGSTROM)
    for k in range(n):
        lines.append(f"Si {_num(x[k, 0])} {_num(x[k, 1])} {_num(x[k, 2])} {_num(v[k, 0])} "
                     f"{_num(v[k, 1])} {_num(v[k, 2])} {int(snap['origin'][k])} "
                     f"{int(snap['labels'][k])} {r}")
    return "\n".join(lines) + "\n"


def _lammps_dump(run, snap, radius) -> str:
    x = np.asarray(snap["x"], dtype=np.float64) * MICRO
    v = np.asarray(snap["v"], dtype=np.float64)
    r = float(radius) * MICRO
    lo, hi = x.min(axis=0) - r, x.max(axis=0) + r
    lines = ["ITEM: UNITS", "micro"]  # as LAMMPS writes it with `dump_modify units yes`
    if run.simulated_time is not None:
        lines += ["ITEM: TIME", _num(float(run.simulated_time) * MICRO)]  # µs
    lines += ["ITEM: TIMESTEP", str(run.steps or 0), "ITEM: NUMBER OF ATOMS", str(len(x)),
              "ITEM: BOX BOUNDS ss ss ss"]
    lines += [f"{_num(lo[d])} {_num(hi[d])}" for d in range(3)]
    lines.append("ITEM: ATOMS id type x y z vx vy vz radius origin fragment")
    rs = _num(r)
    for k in range(len(x)):
        o = int(snap["origin"][k])
        lines.append(f"{k + 1} {o + 1} {_num(x[k, 0])} {_num(x[k, 1])} {_num(x[k, 2])} "
                     f"{_num(v[k, 0])} {_num(v[k, 1])} {_num(v[k, 2])} {rs} {o} "
                     f"{int(snap['labels'][k])}")
    return "\n".join(lines) + "\n"


def export_run(engine, run_key_prefix: str, fmt: str, out_path=None, force: bool = False) -> Path:
    """Write the run's final snapshot as fmt ("extxyz" or "lammps-dump"); returns the file written.

    The default file is <key[:12]>.<ext> in the current folder; an existing folder as out_path
    receives that name inside it. An existing file is overwritten only with force.
    """
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    run = find_run(engine, run_key_prefix)
    snap = _snapshot(run)
    radius = json.loads(run.spec_json)["material"]["radius"]
    name = f"{run.key[:12]}.{FORMATS[fmt]}"
    out = Path.cwd() / name if out_path is None else Path(out_path)
    if out.is_dir():
        out = out / name
    output_file(out, force)
    text = _extxyz(run, snap, radius) if fmt == "extxyz" else _lammps_dump(run, snap, radius)
    write_text(out, text)
    return out
