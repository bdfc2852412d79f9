"""n_gr against v for sph-sph: the default and the fitted constants, at N = 1000, 3000 and 20,000, from
docs/validation/results.csv, with the paper's v_fu and v_gr: `python docs/calibration/curves.py`
writes docs/calibration/curves.png. Dots: single runs; lines: the mean over replicas at each
velocity where every replica has run."""
import csv
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dustcollide.campaign.report import growth_curves

HERE = Path(__file__).parent
CURVES = [  # label, campaign, sweep (JSON as stored), colour
    ("default, N = 1000", "size-300-1000", {"aggregates.n_grains": 1000}, "0.6"),
    ("default, N = 3000", "size-3000", {}, "k"),
    ("A = 55.6 Pa s, ξ_r,crit = 3.2 nm, N = 1000", "calibration-n1000-rolling",
     {"material.normal_damping": 55.6}, "tab:orange"),
    ("fitted (same constants), N = 3000", "calibration-n3000", {}, "tab:red"),
    ("default, N = 20,000", "paper-20000-default", {}, "tab:brown"),
    ("fitted, N = 20,000", "paper-20000-fitted", {}, "tab:purple"),
]
curves = growth_curves(csv.DictReader((HERE.parent / "validation" / "results.csv").open()))
fig, ax = plt.subplots(figsize=(7, 4.5))
for label, campaign, sweep, colour in CURVES:
    runs = curves.get((campaign, json.dumps(sweep, sort_keys=True), "sph-sph"), {}).get("curve")
    if not runs:
        continue
    replicas = max(len(g) for g in runs.values())
    v = sorted(runs)
    ax.plot([x for x in v for _ in runs[x]], [g for x in v for g in runs[x]], ".", color=colour, alpha=0.5)
    full = [x for x in v if len(runs[x]) == replicas]
    ax.plot(full, [sum(runs[x]) / replicas for x in full], "-", color=colour,
            label=f"{label} ({replicas} replica{'s' if replicas > 1 else ''})")
for level in (1.5, 1.0):
    ax.axhline(level, color="0.8", lw=0.8, zorder=0)
for v, name in ((11.5, "paper v_fu"), (15.0, "paper v_gr")):
    ax.axvline(v, color="tab:blue", ls=":", lw=1)
    ax.text(v, 2.02, name, color="tab:blue", ha="center", fontsize=8)
ax.set(xlabel="impact velocity v [m/s]", ylabel="growth ratio n_gr = N1/N", ylim=(0, 2.1))
ax.legend(fontsize=8, loc="lower left")
fig.tight_layout()
fig.savefig(HERE / "curves.png", dpi=120)
print(HERE / "curves.png")
