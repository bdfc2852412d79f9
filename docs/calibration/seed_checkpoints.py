"""Start a longer-window copy of finished runs from their last checkpoints.

    python docs/calibration/seed_checkpoints.py DB SOURCE TARGET

TARGET is a campaign planned in DB (`dustcollide plan SPEC --db DB --workdir DIR`) whose runs
differ from SOURCE's (same geometry, velocity, replica) only in the name and a longer early-stop
window. The trajectory up to the source's stop does not depend on the window, and the shorter
window had not fired by the source's last checkpoint, so neither would the longer one: each
pending target run's folder gets the source run's checkpoint.npz and timeseries.json, and
`dustcollide run SPEC` then goes on from there, as a resume does, bit for bit. Anything else
(another difference, a shorter window, a target folder with files of its own) is refused."""
import json
import shutil
import sqlite3
import sys
from pathlib import Path

db, source, target = sys.argv[1:4]
con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
q = ("SELECT r.geometry, r.velocity, r.replica, r.status, r.spec_json, r.workdir FROM runs r "
     "JOIN campaigns c ON c.id = r.campaign_id WHERE c.name = ?")
src = {(g, v, k): (st, json.loads(j), w) for g, v, k, st, j, w in con.execute(q, (source,))}
runs = con.execute(q, (target,)).fetchall()
con.close()
if not runs:
    sys.exit(f"error: {target}: no such campaign in {db} (plan it first)")


def without_window(spec):
    spec = json.loads(json.dumps(spec))
    window = spec["run"]["early_stop"].pop("window")
    spec.pop("campaign")
    return spec, window


for g, v, k, status, spec_json, workdir in runs:
    if status != "pending":
        print(f"{g} {v} m/s replica {k}: {status}, left as it is")
        continue
    if (g, v, k) not in src or src[(g, v, k)][0] != "done":
        sys.exit(f"error: {g} {v} m/s replica {k}: no finished run in {source} to start from")
    _, sspec, sdir = src[(g, v, k)]
    (a, wa), (b, wb) = without_window(sspec), without_window(json.loads(spec_json))
    if a != b or not wb > wa:
        sys.exit(f"error: {g} {v} m/s replica {k}: {target}'s run differs from {source}'s in more than "
                 f"a longer early-stop window (windows {wa} and {wb} s)")
    folder, sfolder = Path(workdir), Path(sdir)
    if folder.exists() and any(folder.iterdir()):
        sys.exit(f"error: {folder}: not empty; expected a run folder not yet started")
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("checkpoint.npz", "timeseries.json"):
        shutil.copy2(sfolder / name, folder / name)
    step = max(r["step"] for r in json.loads((folder / "timeseries.json").read_text()))
    print(f"{g} {v} m/s replica {k}: from {sfolder.name} at step {step} (window {wa} -> {wb} s)")
