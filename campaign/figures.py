"""Campaign figures (PNG, matplotlib Agg) after the paper's Figs. 2-6, straight from the database.

Each `*_data` function returns plain numbers (what a figure shows) so tests can check them
against SQL; `write_figures` draws them. Only finished runs (status "done") enter the data
figures; the snapshot tableau shows unfinished runs as empty "not finished" panels.
"""
from __future__ import annotations

import re
import zipfile
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from sqlalchemy import select
from sqlalchemy.orm import Session

from dustcollide.campaign.db import Campaign, FragmentSize, MonomerAngle, Outcome, Run, TimeSeries
from dustcollide.campaign.errors import UserError
from dustcollide.campaign.runfolder import RunFolder

AXES = {"x": (1, 2), "y": (0, 2), "z": (0, 1)}  # projection along an axis keeps these columns
ORIGIN_COLOURS = ("tab:blue", "tab:orange")
MARKERS = "osD^vP*Xph"
DPI = 130


def _campaign(engine, campaign: str | None) -> str:
    with Session(engine) as s:
        names = list(s.scalars(select(Campaign.name).order_by(Campaign.id)))
    if not names:
        raise UserError("the database holds no campaign (run `dustcollide run SPEC.yaml` first)")
    if campaign is None:
        return names[-1]
    if campaign not in names:
        raise UserError(f"--campaign {campaign!r}: unknown campaign; the database holds {names}")
    return campaign


def _runs(engine, campaign: str) -> list:
    """Every run of the campaign with its outcome columns (None where unfinished), plan order.
    In a sweep, `geometry` names the curve: the geometry and the run's swept values, so that
    no figure pools the sweep's points."""
    with Session(engine) as s:
        rows = s.execute(select(Run.id, Run.key, Run.geometry, Run.velocity, Run.replica, Run.status,
                                Run.workdir, Run.n_grains_1, Run.n_grains_2, Outcome.growth_ratio,
                                Outcome.monomer_mass, Outcome.large_fragment_mass, Run.sweep)
                         .join(Campaign).outerjoin(Outcome)
                         .where(Campaign.name == campaign).order_by(Run.id)).all()
    if not any(r.sweep for r in rows):
        return rows
    from types import SimpleNamespace
    from dustcollide.campaign.plan import group_label
    return [SimpleNamespace(**{**r._asdict(), "geometry": group_label(r.geometry, r.sweep)})
            for r in rows]


def _geometries(runs) -> list[str]:
    return list(dict.fromkeys(r.geometry for r in runs))


def geometry_colours(geometries) -> dict:
    """One fixed colour per geometry, in the order given (shared by every figure)."""
    geometries = list(geometries)
    cmap = colormaps["tab10" if len(geometries) <= 10 else "tab20"]
    return {g: cmap(i % cmap.N) for i, g in enumerate(geometries)}


def _style(colours, g) -> dict:
    """Colour and (open, so that coinciding points stay visible) marker of one geometry."""
    return {"color": colours[g], "marker": MARKERS[list(colours).index(g) % len(MARKERS)], "ms": 6,
            "mfc": "none", "mew": 1.5}


def choose_velocity(runs, velocity: float | None) -> float | None:
    """The requested velocity (matched to a sampled one), or the highest with finished runs."""
    done = sorted({r.velocity for r in runs if r.status == "done"})
    if velocity is None:
        return done[-1] if done else None
    for v in done:
        if np.isclose(v, velocity, rtol=1e-9, atol=1e-12):
            return v
    raise UserError(f"--velocity {velocity:g}: no finished run at this velocity; finished velocities "
                    f"are {[f'{v:g}' for v in done] or 'none'} m/s")


def growth_ratio_data(engine, campaign: str | None = None) -> dict:
    """{geometry: {"velocity", "mean", "min", "max", "replicas"}} over finished runs (lists by v)."""
    runs = _runs(engine, _campaign(engine, campaign))
    curves = defaultdict(lambda: defaultdict(list))
    for r in runs:
        if r.status == "done":
            curves[r.geometry][r.velocity].append(r.growth_ratio)
    out = {}
    for g in _geometries(runs):
        vs = sorted(curves[g])
        out[g] = {"velocity": vs, "mean": [float(np.mean(curves[g][v])) for v in vs],
                  "min": [min(curves[g][v]) for v in vs], "max": [max(curves[g][v]) for v in vs],
                  "replicas": [len(curves[g][v]) for v in vs]}
    return out


def _ids_at(runs, velocity) -> dict:
    ids = defaultdict(list)
    for r in runs:
        if r.status == "done" and r.velocity == velocity:
            ids[r.geometry].append(r.id)
    return ids


def fragment_size_data(engine, campaign: str | None = None, velocity: float | None = None) -> dict:
    """{geometry: (sizes, mean count per run)} at one velocity; the velocity under "_velocity"."""
    runs = _runs(engine, _campaign(engine, campaign))
    v = choose_velocity(runs, velocity)
    out = {"_velocity": v}
    with Session(engine) as s:
        for g, ids in _ids_at(runs, v).items():
            rows = s.execute(select(FragmentSize.size, FragmentSize.count)
                             .where(FragmentSize.run_id.in_(ids))).all()
            total = defaultdict(int)
            for size, count in rows:
                total[size] += count
            sizes = sorted(k for k in total if total[k] > 0)
            out[g] = (np.array(sizes), np.array([total[k] / len(ids) for k in sizes]))
    return out


def monomer_angle_data(engine, campaign: str | None = None, velocity: float | None = None) -> dict:
    """{geometry: (bin centres [deg], monomers per bin summed over replicas)} at one velocity."""
    runs = _runs(engine, _campaign(engine, campaign))
    v = choose_velocity(runs, velocity)
    out = {"_velocity": v}
    with Session(engine) as s:
        for g, ids in _ids_at(runs, v).items():
            rows = s.execute(select(MonomerAngle.bin, MonomerAngle.theta_lo, MonomerAngle.theta_hi,
                                    MonomerAngle.count).where(MonomerAngle.run_id.in_(ids))).all()
            bins = {}
            for b, lo, hi, c in rows:
                centre, total = bins.get(b, (0.5 * (lo + hi), 0))
                bins[b] = (centre, total + c)
            keys = sorted(bins)
            out[g] = (np.array([bins[b][0] for b in keys]), np.array([bins[b][1] for b in keys], float))
    return out


def mass_data(engine, campaign: str | None = None, velocity: float | None = None) -> dict:
    """{geometry: (mean monomer mass, mean large-fragment mass)} in grains at one velocity."""
    runs = _runs(engine, _campaign(engine, campaign))
    v = choose_velocity(runs, velocity)
    acc = defaultdict(list)
    for r in runs:
        if r.status == "done" and r.velocity == v:
            acc[r.geometry].append((r.monomer_mass, r.large_fragment_mass))
    out = {"_velocity": v}
    out.update({g: tuple(np.mean(np.array(m, float), axis=0)) for g, m in acc.items()})
    return out


def _empty(ax, message):
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _plot_growth(data, colours) -> Figure:
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for g, c in data.items():
        if not c["velocity"]:
            continue
        mean = np.array(c["mean"])
        yerr = None
        if max(c["replicas"]) > 1:
            yerr = [mean - np.array(c["min"]), np.array(c["max"]) - mean]
        ax.errorbar(c["velocity"], mean, yerr=yerr, capsize=3, **_style(colours, g), label=g)
    for level, text in ((1.0, "growth"), (1.5, "fusion")):
        ax.axhline(level, ls=":", color="k", lw=1)
        ax.annotate(f"n_gr = {level:g} ({text})", (1.0, level), xycoords=("axes fraction", "data"),
                    xytext=(-4, 3), textcoords="offset points", ha="right", va="bottom", fontsize=8)
    ax.set(xlabel="collision velocity v [m/s]", ylabel="growth ratio $n_{gr} = N_1/N$",
           title="Growth ratio against velocity (cf. Fig. 4)")
    if any(max(c["replicas"], default=0) > 1 for c in data.values()):
        ax.text(0.01, 0.01, "points: mean over replicas; bars: min to max", transform=ax.transAxes,
                fontsize=8, color="0.4")
    if any(c["velocity"] for c in data.values()):
        ax.legend(title="geometry", fontsize=8)
    else:
        _empty(ax, "no finished runs")
    return fig


def _plot_sizes(data, colours) -> Figure:
    v = data.pop("_velocity")
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    raw, norm = fig.subplots(1, 2)
    nmax = max([s.max() for s, _ in data.values()] + [10])
    guide_n = np.array([1.0, nmax])
    for g, (sizes, counts) in data.items():
        style = _style(colours, g)
        raw.loglog(sizes, counts, **style, label=g)
        if sizes[0] == 1:
            norm.loglog(sizes, counts / counts[0], **style, label=g)
        else:
            norm.plot([], [], **style, label=f"{g} (no monomers)")
    top = max([c.max() for _, c in data.values()] + [1])
    for ax, scale in ((raw, top), (norm, 1.0)):
        for tau, dash in ((2.0, (6, 3)), (1.5, (2, 2))):
            ax.loglog(guide_n, scale * guide_n ** -tau, ls=(0, dash), color="0.45", lw=1,
                      label=f"∝ $N^{{-{tau:g}}}$")
        ax.set_xlabel("fragment size N [grains]")
        if data:
            ax.legend(title="geometry", fontsize=8)
        else:
            _empty(ax, "no finished runs")
    vt = f"v = {v:g} m/s" if v is not None else "no finished runs"
    raw.set(ylabel="f(N) [fragments per run]", title=f"(a) fragment sizes, {vt}")
    norm.set(ylabel="f(N) / f(1)", title=f"(b) normalised to f(1) = 1, {vt}")
    fig.suptitle("Fragment size distribution (cf. Fig. 5)")
    return fig


def _plot_angles(data, colours) -> Figure:
    v = data.pop("_velocity")
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for g, (theta, counts) in data.items():
        peak = counts.max()
        label = g + ("" if peak else " (no monomers)")
        ax.plot(theta, counts / peak if peak else counts, **_style(colours, g), label=label)
    ax.set(xlim=(0, 180), ylim=(0, 1.08), xticks=range(0, 181, 30), xlabel="polar angle θ [°]   (θ = 0°: motion along −x, the side aggregate 1 came from)",
           ylabel="$N_m(θ)$ / peak",
           title=f"Monomer ejection angles, v = {v:g} m/s (cf. Fig. 3)" if v is not None
           else "Monomer ejection angles (cf. Fig. 3)")
    if data:
        ax.legend(title="geometry", fontsize=8)
    else:
        _empty(ax, "no finished runs")
    return fig


def _plot_masses(data, colours) -> Figure:
    v = data.pop("_velocity")
    fig = Figure(figsize=(max(6, 1.1 * len(data) + 3), 4.5), layout="constrained")
    ax = fig.add_subplot()
    geoms = list(data)
    x = np.arange(len(geoms))
    w = 0.38
    for k, (name, hatch) in enumerate((("monomers", ""), ("large fragments", "//"))):
        vals = np.array([data[g][k] for g in geoms], float)
        pos = x + (k - 0.5) * w
        ax.bar(pos, np.where(vals > 0, vals, np.nan), w, color=[colours[g] for g in geoms],
               hatch=hatch, edgecolor="k", label=name)
        for p, val in zip(pos, vals):
            ax.annotate(f"{val:.0f}" if val == int(val) else f"{val:.1f}", (p, max(val, 1)),
                        ha="center", va="bottom", fontsize=8, xytext=(0, 2), textcoords="offset points")
    ax.set_yscale("log")
    top = max([max(m) for m in data.values()] + [1.0])
    ax.set_ylim(0.8, top * 4)  # headroom for the value labels
    ax.set_xticks(x, geoms, rotation=20 if len(geoms) > 4 else 0)
    ax.set(ylabel="mass [grains]", xlabel="geometry",
           title=(f"Mass in monomers and in large fragments, v = {v:g} m/s (cf. Fig. 6)"
                  if v is not None else "Mass in monomers and in large fragments (cf. Fig. 6)"))
    handles = [Patch(facecolor="white", edgecolor="k", hatch=h) for h in ("", "//")]
    ax.legend(handles, ["monomers", "large fragments"], fontsize=8)
    if not geoms:
        _empty(ax, "no finished runs")
    return fig


def _load_final(workdir):
    try:
        return tuple(RunFolder(workdir or "").read_final(("x", "origin", "labels")).values())
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _plot_snapshots(runs, axis) -> Figure:
    if axis not in AXES:
        raise UserError(f"--axis {axis!r}: expected x, y or z")
    i, j = AXES[axis]
    geoms = _geometries(runs)
    vs = sorted({r.velocity for r in runs})
    cell = {}
    for r in sorted(runs, key=lambda r: (r.status != "done", r.replica)):  # lowest finished replica
        cell.setdefault((r.geometry, r.velocity), r)
    fig = Figure(figsize=(2.4 * max(1, len(vs)) + 0.8, 2.4 * max(1, len(geoms)) + 0.6),
                 layout="constrained")
    axs = np.atleast_2d(fig.subplots(max(1, len(geoms)), max(1, len(vs)), squeeze=False))
    for row, g in enumerate(geoms):
        for col, v in enumerate(vs):
            ax = axs[row, col]
            r = cell.get((g, v))
            snap = _load_final(r.workdir) if r is not None and r.status == "done" else None
            if snap is None:
                _empty(ax, f"not finished\n({r.status if r is not None else 'not planned'})")
                ax.set_xticks([])
                ax.set_yticks([])
            else:
                x, origin, labels = snap
                centre = x[labels == 0].mean(axis=0) if (labels == 0).any() else x.mean(axis=0)
                p = (x - centre) * 1e6
                s = float(np.clip(3000.0 / len(p), 0.3, 8.0))
                for o in (0, 1):
                    m = origin == o
                    ax.scatter(p[m, i], p[m, j], s=s, color=ORIGIN_COLOURS[o], lw=0, rasterized=True)
                ax.set_aspect("equal", adjustable="datalim")
                ax.tick_params(labelsize=7)
            if row == 0:
                ax.set_title(f"v = {v:g} m/s", fontsize=10)
            if col == 0:
                ax.set_ylabel(f"{g}\n{'xyz'[j]} [µm]", fontsize=9)
            if row == len(geoms) - 1:
                ax.set_xlabel(f"{'xyz'[i]} [µm]", fontsize=9)
    handles = [Line2D([], [], ls="", marker="o", color=c, label=f"aggregate {k + 1}")
               for k, c in enumerate(ORIGIN_COLOURS)]
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=9)
    fig.suptitle(f"Final snapshots projected along {axis} (centred on the largest fragment)")
    return fig


def _plot_n1_time(engine, runs, colours) -> Figure:
    done = [r for r in runs if r.status == "done"]
    vs = sorted({r.velocity for r in done})
    styles = ["-", "--", "-.", ":"]
    few = len(vs) <= len(styles)
    fig = Figure(figsize=(7.5, 4.5), layout="constrained")
    ax = fig.add_subplot()
    with Session(engine) as s:
        for r in done:
            rows = s.execute(select(TimeSeries.time, TimeSeries.n1).where(TimeSeries.run_id == r.id)
                             .order_by(TimeSeries.step)).all()
            if not rows:
                continue
            t, n1 = np.array(rows, float).T
            k = vs.index(r.velocity)
            alpha = 1.0 if few else 0.3 + 0.7 * k / max(1, len(vs) - 1)
            ax.plot(t * 1e6, n1, ls=styles[k] if few else "-", alpha=alpha, color=colours[r.geometry],
                    lw=1.4)
    ax.set_yscale("log")
    ax.set(xlabel="time t [µs]", ylabel="largest fragment $N_1$ [grains]",
           title="Largest fragment against time: has each run settled?")
    if done:
        geo = [Line2D([], [], color=colours[g], label=g) for g in _geometries(done)]
        vel = [Line2D([], [], color="0.3", ls=styles[k] if few else "-",
                      alpha=1.0 if few else 0.3 + 0.7 * k / max(1, len(vs) - 1), label=f"{v:g} m/s")
               for k, v in enumerate(vs)]
        first = ax.legend(handles=geo, title="geometry", fontsize=8, loc="upper right")
        ax.add_artist(first)
        ax.legend(handles=vel, title="velocity", fontsize=8, loc="lower left")
    else:
        _empty(ax, "no finished runs")
    return fig


def build_figures(engine, campaign: str | None = None, velocity: float | None = None,
                  axis: str = "z") -> dict[str, Figure]:
    """The campaign's figures as matplotlib Figures keyed by PNG file name, in the order
    `write_figures` writes them (what it saves, so tests can inspect the plotted artists)."""
    campaign = _campaign(engine, campaign)
    if axis not in AXES:
        raise UserError(f"--axis {axis!r}: expected x, y or z")
    runs = _runs(engine, campaign)
    v = choose_velocity(runs, velocity)
    colours = geometry_colours(_geometries(runs))
    return {
        "growth_ratio.png": _plot_growth(growth_ratio_data(engine, campaign), colours),
        "fragment_sizes.png": _plot_sizes(fragment_size_data(engine, campaign, v), colours),
        "monomer_angles.png": _plot_angles(monomer_angle_data(engine, campaign, v), colours),
        "masses.png": _plot_masses(mass_data(engine, campaign, v), colours),
        "snapshots.png": _plot_snapshots(runs, axis),
        "n1_time.png": _plot_n1_time(engine, runs, colours),
    }


LEVEL_KEYS = ("v_fu", "v_gr")


def sweep_figures(report: dict) -> dict[str, Figure]:
    """v_fu and v_gr against each swept field (report["sweeps"]), with their intervals; against
    n_grains on a log axis with the fitted size laws and their extrapolation to N = 20,000."""
    figures = {}
    for sw in report.get("sweeps", []):
        def known(p):
            return any(p[k] is not None or p[f"{k}_bound"] for k in LEVEL_KEYS)
        if not any(known(p) for p in sw["points"]):
            continue  # no point of this series has a finished run: no figure
        fig = Figure(figsize=(7, 4.5), layout="constrained")
        ax = fig.add_subplot()
        for k, colour, label in (("v_fu", "tab:red", "v_fu (n_gr = 1.5)"), ("v_gr", "tab:blue", "v_gr (n_gr = 1)")):
            pts = [p for p in sw["points"] if p[k] is not None]
            x = np.array([p["x"] for p in pts], dtype=float)
            y = np.array([p[k] for p in pts], dtype=float)
            lo = np.array([p[k] - p[f"{k}_ci"][0] if p[f"{k}_ci"] else 0.0 for p in pts])
            hi = np.array([p[f"{k}_ci"][1] - p[k] if p[f"{k}_ci"] else 0.0 for p in pts])
            ax.errorbar(x, y, yerr=[lo, hi], fmt="o", color=colour, capsize=3, label=label)
            # a bound (no crossing in the sampled range): an open triangle at it, pointing its way
            for side, marker in (("<", "v"), (">", "^")):
                bx = [p["x"] for p in sw["points"] if p[k] is None and (p[f"{k}_bound"] or "").startswith(side)]
                by = [float(p[f"{k}_bound"][1:]) for p in sw["points"]
                      if p[k] is None and (p[f"{k}_bound"] or "").startswith(side)]
                if bx:
                    ax.plot(bx, by, marker, mfc="none", color=colour, ls="none", ms=9,
                            label=f"{k} {side} sampled range")
            fit = (sw.get("fits") or {}).get(k)
            if fit and len(x):
                from dustcollide.kernel.scaling import power_law, saturating_law
                grid = np.geomspace(x.min(), fit["n_target"], 100)
                for law, style, fn in (("power", "--", power_law), ("saturating", ":", saturating_law)):
                    f = fit[law]
                    if f["ok"]:
                        ax.plot(grid, fn(grid, *[f["params"][n] for n in f["param_names"]]), style,
                                color=colour, label=f"{k}, {law} law")
                        pr = f["prediction"]
                        ax.errorbar([pr["n"]], [pr["v"]], yerr=[[pr["v"] - pr["interval"][0]],
                                                               [pr["interval"][1] - pr["v"]]],
                                    fmt="s", mfc="none", color=colour, capsize=3)
        for p in sw["points"]:
            if not known(p):
                ax.axvline(p["x"], color="0.6", ls=":", lw=1)
                ax.annotate("no finished runs", (p["x"], 0.02), xycoords=("data", "axes fraction"),
                            rotation=90, fontsize=7, color="0.4", ha="right", va="bottom")
        if sw["axis"] == "aggregates.n_grains":
            ax.set_xscale("log")
            ax.set_xlabel("grains per aggregate N")
        else:
            ax.set_xlabel(sw["axis"])
        ax.set_ylabel("critical velocity [m/s]")
        fixed = "".join(f", {k.split('.')[-1]} = {v}" for k, v in sw["fixed"].items())
        ax.set_title(f"{sw['geometry']}{fixed}")
        ax.legend(fontsize=8)
        name = f"sweep_{sw['axis'].split('.')[-1]}_{sw['geometry']}"
        name += "".join(f"_{v}" for v in sw["fixed"].values())
        figures[name.replace("/", "-") + ".png"] = fig
    return figures


def write_figures(engine, campaign: str | None, out_dir, velocity: float | None = None,
                  axis: str = "z") -> list[Path]:
    """Write the campaign's figures as PNGs into out_dir; returns their paths."""
    figures = build_figures(engine, campaign, velocity, axis)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [_save(fig, out / name) for name, fig in figures.items()]


# POV-Ray colours of the two aggregates of origin (tab:blue, tab:orange)
_POV_RGB = ("<0.12, 0.47, 0.71>", "<1.0, 0.50, 0.05>")


def _pov_scene(x, origin, axis: str, radius_scale: float) -> str:
    """A scene like the paper's Fig. 2 panels: camera along `axis`, light from the top."""
    c = x.mean(axis=0)
    p = (x - c) * 1e6  # µm
    span = float(np.abs(p).max()) * 1.1 + 1.0
    view = {"x": "<1, 0, 0>", "y": "<0, 1, 0>", "z": "<0, 0, 1>"}[axis]
    up = "<0, 0, 1>" if axis != "z" else "<0, 1, 0>"
    lines = ["#version 3.7;", "global_settings { assumed_gamma 1.0 }", "background { color rgb 1 }",
             f"camera {{ orthographic location {view} * {4 * span:.4g} look_at <0, 0, 0> "
             f"up {up} * {2 * span:.4g} right -x * {2 * span:.4g} sky {up} }}"
             if axis != "x" else
             f"camera {{ orthographic location {view} * {4 * span:.4g} look_at <0, 0, 0> "
             f"up {up} * {2 * span:.4g} right y * {2 * span:.4g} sky {up} }}",
             f"light_source {{ {up} * {10 * span:.4g} color rgb 1 }}",
             f"light_source {{ {view} * {10 * span:.4g} color rgb 0.5 }}"]
    for o, rgb in enumerate(_POV_RGB):
        pts = p[origin == o]
        if len(pts):
            lines.append("union {")
            lines += [f"sphere {{ <{a:.5g}, {b:.5g}, {d:.5g}>, {radius_scale:.4g} }}" for a, b, d in pts]
            lines.append(f"pigment {{ color rgb {rgb} }} finish {{ ambient 0.2 diffuse 0.8 }} }}")
    return "\n".join(lines) + "\n"


def render_povray(engine, campaign: str | None, out_dir, axis: str = "z", size: int = 400) -> list[Path]:
    """Render each finished run's final snapshot with POV-Ray (as the paper's Fig. 2 was)."""
    import shutil
    import subprocess
    povray = shutil.which("povray")
    if povray is None:
        raise UserError("--render povray: POV-Ray is not installed (Debian/Ubuntu: "
                        "`apt-get install povray`; then run the report again)")
    if axis not in AXES:
        raise UserError(f"--axis {axis!r}: expected x, y or z")
    campaign = _campaign(engine, campaign)
    out = Path(out_dir) / "povray"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for r in _runs(engine, campaign):
        snap = _load_final(r.workdir) if r.status == "done" else None
        if snap is None:
            continue
        x, origin, _ = snap
        # grains drawn larger than life when the cloud is wide, so that monomers stay visible
        spread = float(np.abs(x - x.mean(axis=0)).max()) * 1e6
        radius = max(0.76, spread / 150.0)
        name = re.sub(r"[^\w.-]+", "_", f"{r.geometry}-v{r.velocity:g}-r{r.replica}")  # sweep labels
        pov, png = out / f"{name}.pov", out / f"{name}.png"
        pov.write_text(_pov_scene(x, origin, axis, radius))
        res = subprocess.run([povray, f"+I{pov}", f"+O{png}", f"+W{size}", f"+H{size}", "-D",
                              "+A0.3", "-V", "+FN"], capture_output=True, text=True)
        if res.returncode != 0 or not png.exists():
            tail = (res.stderr or res.stdout).strip().splitlines()[-1:] or ["no output"]
            raise UserError(f"--render povray: POV-Ray failed on {pov}: {tail[0]}")
        written.append(png)
    return written
