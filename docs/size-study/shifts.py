"""The model's choices against the default: v_fu and v_gr of each variant with its 95 % interval,
and its shift from the default, from the JSON of `dustcollide report --json`.

    dustcollide report --campaign size-300-1000 --json > default.json
    dustcollide report --campaign choices-damping --json > damping.json   # and so on
    python docs/size-study/shifts.py default.json damping.json ... [--plot choices.png]

The default is the first file's sph-sph curve at N = 1000; the variants are the other files'
sph-sph curves at N = 1000. A shift is called clear when the two 95 % intervals are disjoint: a
conservative test (two independent estimates whose 95 % intervals do not overlap differ at well
below the 5 % level; the variants share the default's seeds, but the relaxation variants show
that one collision's outcome changes with its initial state down to round-off, so that gives
little correlation and the test is about as conservative as for independent estimates), chosen
because no interval of the difference itself has had its coverage tested. The t intervals over 2 replicas cover 0.98-0.997 (tests/test_critical.py)."""
import json
import sys


def curves(path):
    rep = json.load(open(path))
    for g in rep["groups"]:
        n = {r["n_grains"][0] for r in rep["runs"] if r["geometry"] == g["geometry"] and r["sweep"] == g["sweep"]}
        yield rep["campaign"], g, n.pop() if len(n) == 1 else None


def cell(g, k, ref):
    v, ci = g[k], g[f"{k}_ci"]
    if v is None:
        return f"{g[f'{k}_bound'] or '-'}", "-"
    text = f"{v:.2f}" + (" [{:.2f}, {:.2f}]".format(*ci) if ci else " (no interval)")
    if ref[k] is None or not ci or not ref[f"{k}_ci"]:
        return text, "-"
    clear = ci[1] < ref[f"{k}_ci"][0] or ci[0] > ref[f"{k}_ci"][1]
    return text, f"{v - ref[k]:+.2f}" + (" (clear)" if clear else "")


def plot(rows, path):
    """Each variant's v_fu and v_gr with its 95 % interval, the default's interval shaded."""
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


def main(paths):
    out = None
    if "--plot" in paths:
        i = paths.index("--plot")
        out, paths = paths[i + 1], paths[:i] + paths[i + 2:]
    default = [g for c, g, n in curves(paths[0]) if g["geometry"] == "sph-sph" and n == 1000][0]
    print("| variant | replicas | v_fu [m/s], 95 % interval | shift | v_gr [m/s], 95 % interval | shift |")
    print("|---|---|---|---|---|---|")
    rows = [(paths[0], default, "default")] + [
        (p, g, f"{c}: " + ", ".join(f"{k.split('.')[-1]} = {v}" for k, v in g["sweep"].items()) if g["sweep"] else c)
        for p in paths[1:] for c, g, n in curves(p) if g["geometry"] == "sph-sph" and n == 1000]
    for _, g, label in rows:
        fu, fu_shift = cell(g, "v_fu", default)
        gr, gr_shift = cell(g, "v_gr", default)
        counts = sorted(set(g["replicas"].values())) or [0]
        reps = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        print(f"| {label} | {reps} | {fu} | {fu_shift if label != 'default' else ''} | {gr} | {gr_shift if label != 'default' else ''} |")
    if out:
        plot(rows, out)


if __name__ == "__main__":
    main(sys.argv[1:])
