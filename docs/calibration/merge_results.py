"""Merge a calibration database's finished runs into docs/validation/results.csv.

    python docs/calibration/merge_results.py DB [docs/validation/results.csv]

Rows of campaigns named calibration-* or paper-20000-* that DB holds replace the CSV's rows with
the same campaign, geometry, velocity, replica and sweep, or are added; every other row is kept
as it is, so runs of a database that is gone stay in the CSV. The CSV's columns are taken from the
`results` view, written as `dustcollide query SQL --csv` writes them."""
import csv
import io
import sys
from pathlib import Path

import dustcollide
from dustcollide.campaign.output import csv_text

db = sys.argv[1]
out = Path(sys.argv[2] if len(sys.argv) > 2 else Path(__file__).parents[1] / "validation" / "results.csv")
old = list(csv.DictReader(out.open()))
header = list(old[0].keys())
sql = (f"SELECT {', '.join(header)} FROM results WHERE status = 'done' AND "
       "(campaign LIKE 'calibration-%' OR campaign LIKE 'paper-20000-%')")
new = list(csv.DictReader(io.StringIO(csv_text(*dustcollide.query(sql, db)))))


def key(row):
    return (row["campaign"], row["geometry"], float(row["velocity"]), int(row["replica"]), row["sweep"])


fresh = {key(r): r for r in new}
rows = [fresh.pop(key(r), r) for r in old] + sorted(fresh.values(), key=key)
with out.open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=header)
    w.writeheader()
    w.writerows(rows)
print(f"{out}: {len(rows)} rows, {len(new)} of them from {db}")
