"""Variants against a reference curve: v_fu and v_gr of each variant with its 95 % interval, its
shift from the reference and its ratio to it, from the JSON of `dustcollide report --json`.

    dustcollide report --campaign size-300-1000 --json > default.json
    dustcollide report --campaign choices-damping --json > damping.json   # and so on
    python docs/size-study/shifts.py default.json damping.json ... [--plot choices.png]
    python docs/size-study/shifts.py --n 3000 size-3000.json geometry-3000.json   # the geometries

The reference is the first file's sph-sph curve at N grains (--n, default 1000); the variants are
every curve of the other files at that N, whatever its geometry (the model's choices are sph-sph
curves; geometry-3000's are the ellipsoid geometries). A shift is called clear when the two 95 % intervals are disjoint: a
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
    """(value with interval, shift from ref, ratio to ref) as table text."""
    v, ci = g[k], g[f"{k}_ci"]
    if v is None:
        return f"{g[f'{k}_bound'] or '-'}", "-", "-"
    text = f"{v:.2f}" + (" [{:.2f}, {:.2f}]".format(*ci) if ci else " (no interval)")
    if ref[k] is None:
        return text, "-", "-"
    ratio = f"{v / ref[k]:.2f}"
    if not ci or not ref[f"{k}_ci"]:
        return text, f"{v - ref[k]:+.2f} (no interval)", ratio
    clear = ci[1] < ref[f"{k}_ci"][0] or ci[0] > ref[f"{k}_ci"][1]
    return text, f"{v - ref[k]:+.2f}" + (" (clear)" if clear else ""), ratio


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


def option(args, name, default):
    if name not in args:
        return default, args
    i = args.index(name)
    return args[i + 1], args[:i] + args[i + 2:]


def label(campaign, g):
    parts = [] if g["geometry"] == "sph-sph" else [g["geometry"]]
    parts += [f"{k.split('.')[-1]} = {v}" for k, v in (g["sweep"] or {}).items()]
    return f"{campaign}: " + ", ".join(parts) if parts else campaign


def main(args):
    out, args = option(args, "--plot", None)
    n_grains, paths = option(args, "--n", "1000")
    n_grains = int(n_grains)
    default = [g for c, g, n in curves(paths[0]) if g["geometry"] == "sph-sph" and n == n_grains][0]
    print("| variant | replicas | v_fu [m/s], 95 % interval | shift | ratio | v_gr [m/s], 95 % interval | shift | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    rows = [(paths[0], default, "default")] + [
        (p, g, label(c, g)) for p in paths[1:] for c, g, n in curves(p) if n == n_grains]
    for _, g, name in rows:
        cells = [*cell(g, "v_fu", default), *cell(g, "v_gr", default)]
        if name == "default":
            cells = [cells[0], "", "", cells[3], "", ""]
        counts = sorted(set(g["replicas"].values())) or [0]
        reps = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        print(f"| {name} | {reps} | " + " | ".join(cells) + " |")
    if out:
        plot(rows, out)


if __name__ == "__main__":
    main(sys.argv[1:])
