"""v_fu and v_gr of the validation campaign with the intervals of dustcollide.kernel.critical,
from the growth ratios stored in results.csv (all 3 replicas): `python docs/validation/intervals.py`."""
import csv
from pathlib import Path

from dustcollide.campaign.report import growth_curves
from dustcollide.kernel.critical import critical_velocities

rows = csv.DictReader(open(Path(__file__).with_name("results.csv")))
curves = {geometry: c["curve"] for (campaign, _, geometry), c in growth_curves(rows).items()
          if campaign == "validation"}


def cell(cv, k):
    iv = cv["intervals"][k]
    if cv[k] is None:
        return cv["bounds"][k] or "-"
    text = f"{cv[k]:.2f}"
    if iv["ci"]:
        return text + " [{:.2f}, {:.2f}]".format(*iv["ci"])
    if iv["bound"]:
        return text + f" ({iv['bound']})"
    return text + " (no interval)"


print("| geometry | v_fu [95 % CI] | v_gr [95 % CI] | resamples crossed (v_fu, v_gr) |")
print("|---|---|---|---|")
for geom, curve in curves.items():
    vs = sorted(curve)
    cv = critical_velocities(vs, [curve[v] for v in vs], n_boot=1000)
    crossed = ", ".join(str(cv["intervals"][k]["n_crossed"]) for k in ("v_fu", "v_gr"))
    print(f"| {geom} | {cell(cv, 'v_fu')} | {cell(cv, 'v_gr')} | {crossed} of 1000 |")
    for k in ("v_fu", "v_gr"):
        for note in (cv["crossings"][k].get("gap_flag"), cv["intervals"][k].get("note")):
            if note:
                print(f"  {geom} {k}: {note}")
