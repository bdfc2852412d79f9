"""Variants against a reference curve: v_fu and v_gr of each variant with its 95 % interval, its
shift from the reference and its ratio to it, from the JSON of `dustcollide report --json`.

    dustcollide report --campaign size-300-1000 --json > default.json
    dustcollide report --campaign choices-damping --json > damping.json   # and so on
    python docs/size-study/shifts.py default.json damping.json ... [--plot choices.png]
    python docs/size-study/shifts.py --n 3000 size-3000.json geometry-3000.json   # the geometries
    python docs/size-study/shifts.py --n 300 docs/validation/results.csv docs/validation/results.csv
    python docs/size-study/shifts.py --n 3000 --campaign size-3000 docs/validation/results.csv docs/validation/results.csv

The reference is the first sph-sph curve at N grains (--n, default 1000) in the first file (in
campaign --campaign, if given); the variants are every other curve at that N of the other
files, whatever its geometry (the model's choices are sph-sph curves; geometry-3000's are the
ellipsoid geometries). Each ratio's 95 %
interval is `kernel.critical.critical_ratio`'s: the two curves' replicas resampled
independently, the ratio of each pair of resampled crossings, from 100 000 resamples
(conservative: coverage 0.994-1.000 with 2-3 replicas per velocity, tests/test_critical.py). A
shift is called clear when that interval excludes 1 by more than EDGE, and at the edge when an
end lies within EDGE of 1: with t resampling at 1-2 degrees of freedom the tails are heavy, and
at 100 000 resamples the ends move with the bootstrap's seed by a standard deviation of 0.0015
(median over the study's ratios) to 0.006 (largest), so EDGE is over 3 of the largest. The variants
share the default's seeds, but the relaxation variants show that one collision's outcome changes
with its initial state down to round-off, so their outcomes are nearly independent of the
default's; were they positively correlated, the independent resampling would make the interval
wider than it need be, not narrower."""
import argparse
import csv
import json
import sys

from dustcollide.campaign.report import group_entry, growth_curves
from dustcollide.kernel.critical import critical_ratio

EDGE = 0.02
N_BOOT = 100_000


def curves(path):
    """(campaign, group, N, {velocity: [n_gr of each finished replica]}) per curve of a report,
    or of a results.csv (its rows per campaign, geometry and sweep, analysed as the report does)."""
    reported = {}  # a report's own group entries, used as it states them
    if path.endswith(".csv"):
        rows = list(csv.DictReader(open(path)))
    else:
        rep = json.load(open(path))
        rows = [{**r, "campaign": rep["campaign"], "n_grains_1": r["n_grains"][0],
                 "n_grains_2": r["n_grains"][1]} for r in rep["runs"]]
        reported = {(rep["campaign"], json.dumps(g["sweep"], sort_keys=True), g["geometry"]): g
                    for g in rep["groups"]}
    for (campaign, sweep, geometry), c in growth_curves(rows).items():
        g = reported.get((campaign, sweep, geometry)) or {
            "sweep": json.loads(sweep), "geometry": geometry,
            **group_entry(c["curve"], c["sizes"], c["unfinished"], 1000)}
        n = {n1 for n1, _ in c["sizes"]}  # N of the first aggregate, if one
        yield campaign, g, n.pop() if len(n) == 1 else None, c["curve"]


def cell(g, k, ref, ratio):
    """(value with interval, shift from ref, ratio to ref with its interval) as table text."""
    v, ci = g[k], g[f"{k}_ci"]
    if v is None:
        return f"{g[f'{k}_bound'] or '-'}", "-", "-"
    text = f"{v:.2f}" + (" [{:.2f}, {:.2f}]".format(*ci) if ci else " (no interval)")
    if ref[k] is None:
        return text, "-", "-"
    r = ratio[k]
    assert abs(r["ratio"] - v / ref[k]) < 1e-9, "the report and the runs give different crossings"
    if r["ci"] is None:
        return text, f"{v - ref[k]:+.2f}", f"{r['ratio']:.2f} (no interval)"
    lo, hi = r["ci"]
    clear = lo > 1 + EDGE or hi < 1 - EDGE
    edge = not clear and (abs(lo - 1) <= EDGE or abs(hi - 1) <= EDGE)
    return (text, f"{v - ref[k]:+.2f}" + (" (clear)" if clear else " (at the edge)" if edge else ""),
            "{:.2f} [{:.2f}, {:.2f}]".format(r["ratio"], *r["ci"]))


def plot(rows, path):
    """Each variant's v_fu and v_gr with its 95 % interval, the reference's interval shaded."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 0.45 * len(rows) + 1.2), sharey=True)
    for ax, k in zip(axes, ("v_fu", "v_gr")):
        ref = rows[0][1]
        if ref[f"{k}_ci"]:
            ax.axvspan(*ref[f"{k}_ci"], color="0.85")
        for y, (_, g, _) in enumerate(rows):
            if g[k] is None:
                continue
            ci = g[f"{k}_ci"] or [g[k], g[k]]
            ax.errorbar(g[k], y, xerr=[[g[k] - ci[0]], [ci[1] - g[k]]], fmt="o", color="k", capsize=3)
        ax.set_xlabel(f"{k} [m/s], 95 % interval")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(rows)), [label.split(": ")[-1].removeprefix("choices-") for _, _, label in rows])
    axes[0].invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def label(campaign, g):
    parts = [] if g["geometry"] == "sph-sph" else [g["geometry"]]
    parts += [f"{k.split('.')[-1]} = {v}" for k, v in (g["sweep"] or {}).items()]
    return f"{campaign}: " + ", ".join(parts) if parts else campaign


def main(args):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reference", help="report JSON (or results.csv) whose first sph-sph curve at N "
                                          "is the reference")
    parser.add_argument("variants", nargs="+", help="report JSON files (or results.csv) with the variants' curves")
    parser.add_argument("--n", type=int, default=1000, help="grains per aggregate (default 1000)")
    parser.add_argument("--campaign", help="the reference's campaign in the first file (default: its first "
                                           "with an sph-sph curve at N)")
    parser.add_argument("--plot", help="draw the values and intervals to this image file")
    opts = parser.parse_args(args)
    out, n_grains, paths = opts.plot, opts.n, [opts.reference, *opts.variants]
    refs = [(c, g, cv) for c, g, n, cv in curves(paths[0]) if g["geometry"] == "sph-sph" and n == n_grains
            and opts.campaign in (None, c)]
    if not refs:
        parser.error(f"{paths[0]}: no sph-sph curve at N = {n_grains}"
                     + (f" in campaign {opts.campaign!r}" if opts.campaign else ""))
    ref_campaign, ref, ref_curve = refs[0]
    print("| variant | replicas | v_fu [m/s], 95 % interval | shift | ratio, 95 % interval | "
          "v_gr [m/s], 95 % interval | shift | ratio, 95 % interval |")
    print("|---|---|---|---|---|---|---|---|")
    rows = [(ref_curve, ref, label(ref_campaign, ref) + " (reference)")] + [
        (cv, g, label(c, g)) for p in paths[1:] for c, g, n, cv in curves(p)
        if n == n_grains and (c, g["geometry"], g["sweep"]) != (ref_campaign, "sph-sph", ref["sweep"])]
    for i, (cv, g, name) in enumerate(rows):
        if len(cv) < 2:  # a campaign still running: no crossing yet
            print(f"| {name} | - | {len(cv)} velocities finished: no crossing yet |||||| ")
            continue
        ratio = critical_ratio(cv, ref_curve, n_boot=N_BOOT)
        cells = [*cell(g, "v_fu", ref, ratio), *cell(g, "v_gr", ref, ratio)]
        if i == 0:
            cells = [cells[0], "", "", cells[3], "", ""]
        counts = sorted(set(g["replicas"].values())) or [0]
        reps = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        print(f"| {name} | {reps} | " + " | ".join(cells) + " |")
    if out:
        plot(rows, out)


if __name__ == "__main__":
    main(sys.argv[1:])
