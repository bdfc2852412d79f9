"""The held-out observables of one campaign's runs at one velocity, per replica, from its database:

    python docs/calibration/held_out.py DB CAMPAIGN [VELOCITY=15] [GEOMETRY=sph-sph]

- τ over sizes 1–10 and 10–100 (the stored maximum-likelihood fits, ± SE, [fragments in range]),
  and the same fit on the fragments of all replicas pooled (each run's largest left out);
- the mass in large fragments (≥ 1 % of all grains) against the monomer mass;
- N_m(θ), the monomers' directions against the collision axis (10° bins): the share within
  80–100° (the collision plane ± 10°; 0.174 for an isotropic spray) and within 60–120° (0.5), and
  the bin of the peak of N_m per solid angle, and the share at θ < 90° (θ from −x: aggregate 1's
  side, the paper's "left-hand side");
- the two largest fragments' grains by aggregate of origin (1, 2), and how much of each fragment
  the aggregate it mostly came from makes up;
- where the run folder is still at hand (its final.npz), the three largest fragments' speed
  relative to the centre of mass and the angle of their motion to the collision axis (x).
"""
import json
import math
import sqlite3
import sys
from collections import Counter

import numpy as np

from dustcollide.campaign.runfolder import RunFolder
from dustcollide.kernel.observables import power_law_fit

db, campaign = sys.argv[1], sys.argv[2]
velocity = float(sys.argv[3]) if len(sys.argv) > 3 else 15.0
geometry = sys.argv[4] if len(sys.argv) > 4 else "sph-sph"
con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
runs = con.execute(
    "SELECT r.id, r.workdir, r.replica, o.n1, o.growth_ratio, o.n_monomers, o.monomer_mass, "
    "o.large_fragment_mass, o.tau_small, o.tau_small_se, o.tau_small_n, o.tau_large, "
    "o.tau_large_se, o.tau_large_n, o.detail FROM runs r JOIN campaigns c ON c.id = r.campaign_id "
    "JOIN outcomes o ON o.run_id = r.id WHERE c.name = ? AND r.geometry = ? AND r.velocity = ? "
    "AND r.status = 'done' ORDER BY r.replica", (campaign, geometry, velocity)).fetchall()
if not runs:
    sys.exit(f"{db}: no finished {geometry} run of {campaign} at {velocity:g} m/s")


def tau(t, se, n):
    return f"{t:.2f} ± {se:.2f} [{n}]" if t is not None else f"- [{n or 0}]"


print(f"{campaign}, {geometry}, {velocity:g} m/s")
print("| replica | n_gr | τ (1–10) | τ (10–100) | monomer mass | large-fragment mass | large / monomer "
      "| N_m at 80–100° | at 60–120° | at θ < 90° | peak bin | two largest fragments (origin 1, 2) |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
motion, pooled = [], Counter()
for (rid, workdir, rep, n1, g, nm, mm, lm, ts, tss, tsn, tl, tls, tln, detail) in runs:
    bins = con.execute("SELECT theta_lo, theta_hi, count FROM monomer_angles WHERE run_id = ? "
                       "ORDER BY bin", (rid,)).fetchall()
    total = sum(c for _, _, c in bins)
    plane = sum(c for lo, hi, c in bins if lo >= 80 and hi <= 100) / total
    wide = sum(c for lo, hi, c in bins if lo >= 60 and hi <= 120) / total
    left = sum(c for lo, hi, c in bins if hi <= 90) / total
    per_sr = [c / (2 * math.pi * (math.cos(math.radians(lo)) - math.cos(math.radians(hi))))
              for lo, hi, c in bins]
    k = max(range(len(bins)), key=per_sr.__getitem__)
    sizes = dict(con.execute("SELECT size, count FROM fragment_sizes WHERE run_id = ?", (rid,)))
    sizes[max(sizes)] -= 1  # the run's largest fragment, the remnant, as the stored fits leave it out
    pooled.update(sizes)
    origins = json.loads(detail)["fragment_origins"][:2]
    parts = ", ".join(f"{a + b} ({a}, {b}; {max(a, b) / (a + b):.0%})" for a, b in origins)
    print(f"| {rep} | {g:.3f} | {tau(ts, tss, tsn)} | {tau(tl, tls, tln)} | {mm} | {lm} | "
          f"{lm / mm:.1f}× | {plane:.3f} | {wide:.3f} | {left:.3f} | {bins[k][0]:g}–{bins[k][1]:g}° "
          f"(of {total} moving monomers) | {parts} |")
    folder = RunFolder(workdir)
    if folder.final.exists():
        final = folder.read_final()
        v, labels = np.asarray(final["v"]), np.asarray(final["labels"])
        rel = [v[labels == k].mean(axis=0) - v.mean(axis=0) for k in range(3)]
        motion.append(f"replica {rep}: " + ", ".join(
            f"{np.linalg.norm(u):.2f} m/s at {np.degrees(np.arccos(abs(u[0]) / np.linalg.norm(u))):.0f}°"
            for u in rel))
fits = [power_law_fit(pooled, lo, hi, exclude_largest=False) for lo, hi in ((1, 10), (10, 100))]
print(f"| all {len(runs)}, pooled | | " + " | ".join(tau(f["tau"], f["se"], f["n"]) for f in fits)
      + " | | | | | | | | |")
if motion:
    print("\nThe three largest fragments' motion (speed against the centre of mass, angle to the axis):")
    print("\n".join(motion))
