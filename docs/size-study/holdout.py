"""The size series' held-out check: the power law fitted (weighted, kernel/scaling.py) to the
other sizes that have replica intervals, and its prediction at the held-out size, with the 95 %
delta-method interval, against the value measured there.

    dustcollide report --campaign size-300-1000 --campaign size-3000 --campaign size-6000 --json > series.json
    python docs/size-study/holdout.py series.json               # hold out the single-replica sizes
    python docs/size-study/holdout.py series.json --hold 6000   # hold out N = 6000

A measured value with a replica interval is compared through z = (measured - predicted) /
sqrt(se_pred^2 + se_meas^2), se_meas the interval's half-width / 1.96, as the fit weights the
sizes. z is approximate: the bootstrap intervals are asymmetric and conservative, not normal, and
se_pred takes the sizes' sigmas as known; where the fit's chi2/dof exceeds 1 a second z is
printed with se_pred scaled by sqrt(chi2/dof). A value without an interval carries its own
replica scatter, which it cannot show; the script prints the per-replica standard deviation at
the fitted sizes for scale (the crossing of each replica's own curve, as `dustcollide report`
takes the replica-mean one)."""
import argparse
import json
import sys

import numpy as np

from dustcollide.kernel.critical import critical_velocities
from dustcollide.kernel.scaling import fit_power_law

LEVELS = ("v_fu", "v_gr")


def standard_error(ci):
    """A 95 % interval's half-width / 1.96: the sigma the size laws are weighted by."""
    return (ci[1] - ci[0]) / (2 * 1.96)


def per_replica(report, n):
    """Each replica's own v_fu and v_gr at size n (sph-sph)."""
    runs = [r for r in report["runs"] if r["geometry"] == "sph-sph" and r["n_grains"][0] == n
            and r.get("growth_ratio") is not None]
    out = []
    for rep in sorted({r["replica"] for r in runs}):
        curve = {r["velocity"]: r["growth_ratio"] for r in runs if r["replica"] == rep}
        vs = sorted(curve)
        cv = critical_velocities(vs, [[curve[v]] for v in vs], n_boot=10)
        out.append({k: cv[k] for k in LEVELS})
    return out


def main(args):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("series", help="JSON of `dustcollide report --campaign A --campaign B ... --json`")
    parser.add_argument("--hold", type=int, action="append",
                        help="a size to hold out (repeatable; default: per level, the sizes without an interval)")
    opts = parser.parse_args(args)
    report = json.load(open(opts.series))
    series = [sw for sw in report["sweeps"] if sw["geometry"] == "sph-sph" and sw["axis"] == "aggregates.n_grains"]
    if not series:
        parser.error(f"{opts.series}: no sph-sph size series (expected `dustcollide report --campaign A "
                     f"--campaign B ... --json`)")
    points = series[0]["points"]
    sizes = [int(p["x"]) for p in points]
    if opts.hold and set(opts.hold) - set(sizes):
        parser.error(f"--hold: no size {min(set(opts.hold) - set(sizes))} in the series (it has "
                     f"{', '.join(map(str, sizes))})")
    replicas = {g["sweep"].get("aggregates.n_grains"): sorted(set(g["replicas"].values()))
                for g in report["groups"] if g["geometry"] == "sph-sph" and g["replicas"]}
    spread = {n: per_replica(report, n) for n in sizes}
    for k in LEVELS:
        # held out: the sizes named, or else those without an interval at this level
        hold = set(opts.hold) if opts.hold else {int(p["x"]) for p in points if not p[f"{k}_ci"]}
        fit = [p for p in points if p[k] is not None and p[f"{k}_ci"] and int(p["x"]) not in hold]
        held = [p for p in points if p[k] is not None and int(p["x"]) in hold]
        if not held:
            print(f"{k}: no size held out (every size has an interval; name one with --hold)")
        sigma = [standard_error(p[f"{k}_ci"]) for p in fit]
        for p in held:
            law = fit_power_law([q["x"] for q in fit], [q[k] for q in fit], sigma, n_target=p["x"])
            if not law["ok"]:
                print(f"{k}: power law not fitted: {law['note']}")
                continue
            pred = law["prediction"]
            fitted = ", ".join(f"{q['x']:g}" for q in fit)
            head = (f"{k}: power law over N = {fitted} "
                    f"(beta = {law['params']['beta']:.3f} +- {law['se']['beta']:.3f}, chi2 = {law['chi2']:.2f}, "
                    f"dof {law['dof']}) predicts {pred['v']:.2f} [{pred['interval'][0]:.2f}, "
                    f"{pred['interval'][1]:.2f}] m/s (se {pred['se']:.2f}) at N = {p['x']:g}; measured {p[k]:.2f}")
            if p[f"{k}_ci"]:
                lo, hi = p[f"{k}_ci"]
                se, d = standard_error(p[f"{k}_ci"]), p[k] - pred["v"]
                text = f"{head} [{lo:.2f}, {hi:.2f}] m/s (se {se:.2f}): z = {d / np.hypot(pred['se'], se):+.2f}"
                scale = np.sqrt(law["chi2"] / law["dof"])
                if scale > 1:  # the fit's scatter exceeds its intervals: se_pred scaled by it as well
                    text += (f", {d / np.hypot(pred['se'] * scale, se):+.2f} with se_pred scaled by "
                             f"sqrt(chi2/dof) = {scale:.2f}")
                print(text)
                continue
            sds = []
            for q in fit:
                reps = [r[k] for r in spread[int(q["x"])] if r[k] is not None]
                if len(reps) > 1:
                    sds.append(f"N = {q['x']:g}: {np.std(reps, ddof=1):.2f} ({len(reps)} replicas)")
            counts = replicas.get(int(p["x"]), [1])
            reps = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
            print(f"{head} m/s (no interval: {reps} replica(s) per velocity; per-replica SD "
                  f"{'; '.join(sds) or 'unknown'})")


if __name__ == "__main__":
    main(sys.argv[1:])
