"""Campaign reports from the database: growth-ratio table, v_fu and v_gr per geometry."""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from dustcollide.campaign.db import AggregateStructure, Campaign, Outcome, Run
from dustcollide.campaign.errors import UserError
from dustcollide.campaign.output import dumps
from dustcollide.kernel.critical import critical_velocities


def campaign_names(engine) -> list[str]:
    with Session(engine) as s:
        return list(s.scalars(select(Campaign.name).order_by(Campaign.id)))


LEVELS = {"v_fu": "fusion velocity (n_gr = 1.5)", "v_gr": "growth velocity (n_gr = 1)"}


def build_report(engine, campaign: str | None = None, n_boot: int = 1000,
                 n_target: int = 20000) -> dict:
    names = campaign_names(engine)
    if not names:
        raise UserError("the database holds no campaign (run `dustcollide run SPEC.yaml` first)")
    chosen = campaign is None
    if campaign is None:
        campaign = names[-1]  # the latest stored
    elif campaign not in names:
        raise UserError(f"--campaign {campaign!r}: unknown campaign; the database holds {names}")
    with Session(engine) as s:
        rows = s.execute(select(Run.geometry, Run.velocity, Run.replica, Run.status,
                                Run.n_grains_1, Run.n_grains_2, Run.sweep,
                                Outcome.growth_ratio, Outcome.n_fragments, Outcome.n_monomers,
                                Outcome.monomer_mass, Outcome.large_fragment_mass, Outcome.n1,
                                Outcome.tau_small, Outcome.tau_large, Outcome.tau_small_se,
                                Outcome.tau_large_se, Outcome.tau_small_n, Outcome.tau_large_n,
                                Outcome.simulated_time, Outcome.detail, Outcome.analysis,
                                Run.provenance, Run.key)
                         .join(Campaign).outerjoin(Outcome)
                         .where(Campaign.name == campaign).order_by(Run.id)).all()
    curves = growth_curves({**r._mapping, "campaign": campaign} for r in rows)
    runs = []
    commits, versions, analyses = set(), set(), set()
    for r in rows:
        if r.status == "done":
            commits.add((r.provenance or {}).get("git_commit"))
            versions.add((r.provenance or {}).get("version"))
            analyses.add(json.dumps(r.analysis, sort_keys=True) if r.analysis else None)
        fits = list(((r.detail or {}).get("tau_fit") or {}).values())
        runs.append({"key": r.key, "geometry": r.geometry, "sweep": r.sweep or {},
                     "velocity": r.velocity, "replica": r.replica,
                     "status": r.status, "n_grains": [r.n_grains_1, r.n_grains_2], "n1": r.n1,
                     "growth_ratio": r.growth_ratio, "n_fragments": r.n_fragments,
                     "n_monomers": r.n_monomers, "monomer_mass": r.monomer_mass,
                     "large_fragment_mass": r.large_fragment_mass, "simulated_time": r.simulated_time,
                     "tau_small": r.tau_small, "tau_large": r.tau_large,
                     "tau_small_se": r.tau_small_se, "tau_large_se": r.tau_large_se,
                     "tau_small_n": r.tau_small_n, "tau_large_n": r.tau_large_n,
                     "tau_notes": [f.get("note") for f in fits] if fits else None})
    # the Runs table by curve (in the order of first planning), then velocity and replica: a
    # search plans its velocities round by round
    first = {}
    for r in runs:
        first.setdefault((json.dumps(r["sweep"], sort_keys=True), r["geometry"]), len(first))
    runs.sort(key=lambda r: (first[(json.dumps(r["sweep"], sort_keys=True), r["geometry"])],
                             r["velocity"], r["replica"]))
    groups = [{"sweep": json.loads(sweep), "geometry": geom,
               **group_entry(c["curve"], c["sizes"], c["unfinished"], n_boot)}
              for (_, sweep, geom), c in curves.items()]
    with Session(engine) as s:
        spec_json = s.scalar(select(Campaign.spec_json).where(Campaign.name == campaign))
    from dustcollide.campaign.plan import group_key
    from dustcollide.campaign.stored import search_states
    from dustcollide.schemas.campaign import CampaignSpec
    states = search_states(engine, CampaignSpec.model_validate_json(spec_json))
    for g in groups:
        st = states.get(group_key(g["sweep"], g["geometry"]))
        if st is not None:
            g["search"] = {"rounds": len(st.rounds), "converged": st.converged, "stopped": st.stopped,
                           "in_progress": st.in_progress,
                           "non_monotone": {f"{t.target:g}": list(t.turns) for t in st.targets
                                            if t.non_monotone}}
    structure = aggregate_structures(engine, campaign)
    for g in groups:
        g["structure"] = structure.get((json.dumps(g["sweep"], sort_keys=True), g["geometry"]), [])
    points = {json.dumps(g["sweep"], sort_keys=True) for g in groups}
    geometries = ({g["geometry"]: {k: v for k, v in g.items() if k not in ("sweep", "geometry")}
                   for g in groups} if len(points) <= 1 else {})
    others = [n for n in names if n != campaign]
    return {"campaign": campaign,
            **({"chosen": "the latest stored", "other_campaigns": others} if chosen and others else {}),
            "geometries": geometries, "groups": groups,
            "sweeps": sweep_series(groups, n_target), "runs": runs,
            "analyses": [json.loads(a) for a in sorted(x for x in analyses if x)],
            "provenance": {"git_commits": sorted(c for c in commits if c),
                           "versions": sorted(v for v in versions if v)}}


STRUCTURE_FIELDS = ("mean_coordination", "single_contact_fraction", "radius_of_gyration")


def aggregate_structures(engine, campaign: str) -> dict:
    """Per curve ((sweep JSON, geometry)): the structure of its initial aggregates, one entry per
    aggregate (1, 2) and stage (built, relaxed), each quantity the mean over the distinct
    aggregates (one per replica: every velocity of a replica starts from the same two) with
    their number; None where no aggregate has it (outcomes migrated from before it was kept)."""
    with Session(engine) as s:
        rows = s.execute(select(Run.sweep, Run.geometry, Run.replica, AggregateStructure)
                         .join(AggregateStructure, AggregateStructure.run_id == Run.id).join(Campaign)
                         .where(Campaign.name == campaign, Run.status == "done").order_by(Run.id)).all()
    distinct = defaultdict(dict)  # curve -> (aggregate, stage) -> replica -> row
    for sweep, geom, replica, a in rows:
        distinct[(json.dumps(sweep or {}, sort_keys=True), geom)].setdefault(
            (a.aggregate, a.stage), {}).setdefault(replica, a)
    out = {}
    for curve, entries in distinct.items():
        out[curve] = []
        for (k, stage), by_replica in sorted(entries.items(), key=lambda e: (e[0][0], e[0][1] != "built")):
            aggs = list(by_replica.values())
            entry = {"aggregate": k, "stage": stage, "shape": aggs[0].shape,
                     "n_grains": aggs[0].n_grains, "aggregates": len(aggs)}
            for f in STRUCTURE_FIELDS:
                vals = [getattr(a, f) for a in aggs if getattr(a, f) is not None]
                entry[f] = sum(vals) / len(vals) if vals else None
                entry[f"{f}_n"] = len(vals)
            out[curve].append(entry)
    return out


SIZE_AXIS = "aggregates.n_grains"


def build_series_report(engine, campaigns: list[str], n_target: int = 20000) -> dict:
    """One size series over several campaigns that differ only in their grains per aggregate
    (e.g. one campaign per size, with its own replicas and search range): each campaign's
    curves, placed at their N, and the critical velocities against N with the size laws. The
    campaigns' physics must agree but for aggregates.n_grains (and geometries they do not share)."""
    import copy
    from dustcollide.schemas.campaign import physics_differences
    reports = [build_report(engine, name, n_target=n_target) for name in campaigns]
    with Session(engine) as s:
        physics = {name: json.loads(s.scalar(select(Campaign.physics_json).where(Campaign.name == name)))
                   for name in campaigns}
    first = campaigns[0]
    for name in campaigns[1:]:
        a, b = copy.deepcopy(physics[first]), copy.deepcopy(physics[name])
        a["aggregates"].pop("n_grains"), b["aggregates"].pop("n_grains")
        diff = physics_differences(a, b)
        if diff:
            raise UserError(f"--campaign {name!r}: its physics differs from {first!r} in {diff[0]}; "
                            f"expected campaigns that differ only in aggregates.n_grains for one size series")
    groups, runs = [], []
    for name, rep in zip(campaigns, reports):
        for g in rep["groups"]:
            sizes = {r["n_grains"][0] for r in rep["runs"]
                     if r["geometry"] == g["geometry"] and r["sweep"] == g["sweep"]}
            if SIZE_AXIS not in g["sweep"] and len(sizes) == 1:
                g["sweep"] = {**g["sweep"], SIZE_AXIS: sizes.pop()}
            groups.append({**g, "campaign": name})
        for r in rep["runs"]:
            if SIZE_AXIS not in r["sweep"]:
                r["sweep"] = {**r["sweep"], SIZE_AXIS: r["n_grains"][0]}
            runs.append({**r, "campaign": name})
    keys = [(json.dumps(g["sweep"], sort_keys=True), g["geometry"]) for g in groups]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise UserError(f"--campaign: two campaigns hold the same curve ({repeated[0][1]} at "
                        f"{repeated[0][0]}); expected each size in one campaign")
    return {"campaign": " + ".join(campaigns), "campaigns": list(campaigns), "geometries": {},
            "groups": groups, "sweeps": [sw for sw in sweep_series(groups, n_target) if sw["axis"] == SIZE_AXIS],
            "runs": runs,
            "analyses": [a for i, rep in enumerate(reports) for a in rep["analyses"]
                         if a not in [b for r in reports[:i] for b in r["analyses"]]],
            "provenance": {k: sorted({x for rep in reports for x in rep["provenance"][k]})
                           for k in ("git_commits", "versions")}}


def sweep_series(groups, n_target: int = 20000) -> list[dict]:
    """v_fu and v_gr along each swept field, one series per geometry and values of the other
    swept fields; along n_grains also the power and saturating size laws (kernel/scaling.py),
    fitted with σ = CI half-width / 1.96 where every point has an interval, and extrapolated to
    n_target grains (default the paper's N = 20,000)."""
    from dustcollide.kernel.scaling import fit_size_laws
    axes = sorted({k for g in groups for k in g["sweep"]})
    out = []
    for axis in axes:
        series: dict = {}
        for g in groups:
            fixed = {k: v for k, v in g["sweep"].items() if k != axis}
            series.setdefault((g["geometry"], json.dumps(fixed, sort_keys=True)), []).append(g)
        for (geometry, fixed), members in series.items():
            members.sort(key=lambda g: g["sweep"][axis])
            points = [{"x": g["sweep"][axis], **{k: g[k] for k in ("v_fu", "v_gr", "v_fu_ci", "v_gr_ci",
                                                                  "v_fu_bound", "v_gr_bound")}}
                      for g in members]
            entry = {"axis": axis, "geometry": geometry, "fixed": json.loads(fixed), "points": points}
            if axis == SIZE_AXIS:
                entry["fits"] = {}
                for k in LEVELS:
                    pts = [p for p in points if p[k] is not None]
                    sigma = ([(p[f"{k}_ci"][1] - p[f"{k}_ci"][0]) / (2 * 1.96) for p in pts]
                             if pts and all(p[f"{k}_ci"] for p in pts) else None)
                    entry["fits"][k] = fit_size_laws([p["x"] for p in pts], [p[k] for p in pts], sigma,
                                                     n_target=n_target)
            out.append(entry)
    return out


def growth_curves(rows) -> dict:
    """Runs grouped into growth-ratio curves as the report groups them, in the order of first
    appearance: {(campaign, sweep as sorted JSON, geometry): {"curve": {velocity: [n_gr of each
    finished replica]}, "sizes": {(N_1, N_2)}, "unfinished": [{velocity, replica, status}]}}.
    rows: mappings with the `results` view's columns campaign, geometry, sweep, velocity,
    replica, status, growth_ratio, n_grains_1 and n_grains_2, as the database gives them or as
    text (a CSV of the view, e.g. docs/validation/results.csv)."""
    out = {}
    for r in rows:
        sweep = r["sweep"]
        sweep = json.loads(sweep or "{}") if isinstance(sweep, str) else (sweep or {})
        c = out.setdefault((r["campaign"], json.dumps(sweep, sort_keys=True), r["geometry"]),
                           {"curve": defaultdict(list), "sizes": set(), "unfinished": []})
        c["sizes"].add((int(r["n_grains_1"]), int(r["n_grains_2"])))
        if r["status"] == "done":
            c["curve"][float(r["velocity"])].append(float(r["growth_ratio"]))
        else:
            c["unfinished"].append({"velocity": float(r["velocity"]), "replica": int(r["replica"]),
                                    "status": r["status"]})
    for c in out.values():
        c["curve"] = dict(c["curve"])
    return out


def group_entry(curve, sizes, unfinished, n_boot) -> dict:
    """v_fu and v_gr of one growth-ratio curve (a geometry at one sweep point)."""
    vs = sorted(curve)
    mean = {f"{v:g}": sum(curve[v]) / len(curve[v]) for v in vs}
    entry = {"v_fu": None, "v_gr": None, "v_fu_bound": None, "v_gr_bound": None,
             "v_fu_ci": None, "v_gr_ci": None, "v_fu_bracket": None, "v_gr_bracket": None,
             "growth_ratio": mean, "replicas": {f"{v:g}": len(curve[v]) for v in vs},
             "unfinished": unfinished, "notes": [], "note": None}
    for n_a, n_b in sorted(sizes):
        if n_a != n_b:  # n_gr = N1/max(N_a, N_b): complete sticking is (N_a + N_b)/max
            entry["notes"].append(
                f"unequal aggregates ({n_a} and {n_b} grains): complete sticking gives n_gr = "
                f"{(n_a + n_b) / max(n_a, n_b):.3g}, so the levels 1.5 and 1 do not mean fusion "
                f"and growth as they do for equal aggregates")
    if len(vs) >= 2:
        cv = critical_velocities(vs, [curve[v] for v in vs], n_boot=n_boot)
        entry["method"] = {"interpolation": "linear between sampled velocities, first downward "
                                            "crossing of the replica-mean curve",
                           "interval": f"{cv['method']} bootstrap over replicas",
                           "max_gap": cv["max_gap"]}
        for k in LEVELS:
            c, iv = cv["crossings"][k], cv["intervals"][k]
            entry.update({k: cv[k], f"{k}_bound": cv["bounds"][k], f"{k}_ci": iv["ci"],
                          f"{k}_bracket": c.get("bracket"), f"{k}_interval": iv})
            for text in (c.get("note"), c.get("gap_flag"), iv.get("note")):
                if text:
                    entry["notes"].append(f"{k}: {text}")
    else:
        entry["notes"].append("fewer than two finished velocities: no critical velocities")
    entry["note"] = "; ".join(entry["notes"]) or None
    return entry


def _critical(g: dict, k: str) -> str:
    """A cell: the estimate with its interval, or its one-sided bound, or the range bound."""
    iv = g.get(f"{k}_interval") or {}
    if g[k] is None:
        return g[f"{k}_bound"] or "-"
    text = f"{g[k]:.2f}"
    if iv.get("ci"):
        text += " [{:.2f}, {:.2f}]".format(*iv["ci"])
    elif iv.get("bound"):
        text += f" ({iv['bound'][0]}{iv['bound_value']:.2f})" if iv.get("bound_value") is not None \
            else f" ({iv['bound']})"
    return text


def _f(x, spec="{}"):
    return "-" if x is None else spec.format(x)


def _label(group: dict) -> str:
    from dustcollide.campaign.plan import group_label
    return group_label(group["geometry"], group["sweep"])


def markdown(report: dict) -> str:
    groups = report["groups"]
    vs = sorted({float(v) for g in groups for v in g["growth_ratio"]})
    lines = [f"# Campaign {report['campaign']}", ""]
    if report.get("other_campaigns"):
        others = report["other_campaigns"]
        lines += [f"The database holds {len(others) + 1} campaigns; this report is of the latest "
                  f"stored, {report['campaign']}. The others: {', '.join(others)} (`dustcollide "
                  f"report --campaign NAME`).", ""]
    lines += ["## Growth ratio n_gr = N1/N", "",
             "| geometry | " + " | ".join(f"{v:g} m/s" for v in vs) + " | v_fu [m/s] | v_gr [m/s] |",
             "|---" * (len(vs) + 3) + "|"]
    for g in groups:
        cells = [f"{g['growth_ratio'][f'{v:g}']:.3f}" if f"{v:g}" in g["growth_ratio"] else "…"
                 for v in vs]
        lines.append(f"| {_label(g)} | " + " | ".join(cells) + f" | {_critical(g, 'v_fu')} | {_critical(g, 'v_gr')} |")
    lines += ["", "n_gr is the replica mean (dimensionless; N = grains of the larger initial aggregate). "
              "… = not sampled or not finished. v_fu and v_gr interpolate linearly between the sampled velocities "
              "(the first downward crossing of 1.5 and 1); a bound (\">v\", \"<v\") means no crossing "
              "in the sampled range. [lo, hi]: a two-sided bootstrap interval over the replicas; "
              "(>v) or (<v): a one-sided bound where too few resamples crossed for an interval.", ""]
    searched = [g for g in groups if g.get("search")]
    if searched:
        lines += ["Velocity search:", ""] + [
            f"- {_label(g)}: {g['search']['rounds']} round(s), "
            + ("converged" if g["search"]["converged"] else "stopped at max_rounds" if g["search"]["stopped"]
               else "not finished") + "; brackets v_fu "
            + (str(g["v_fu_bracket"]) if g["v_fu_bracket"] else "-") + ", v_gr "
            + (str(g["v_gr_bracket"]) if g["v_gr_bracket"] else "-")
            + "".join(f"; n_gr = {lev} non-monotone, turns at {', '.join(f'{v:g}' for v in turns)} m/s"
                      for lev, turns in g["search"]["non_monotone"].items())
            for g in searched] + [""]
    for sw in report.get("sweeps", []):
        fixed = "".join(f", {k.split('.')[-1]} = {v}" for k, v in sw["fixed"].items())
        lines += [f"## {sw['geometry']}{fixed}: critical velocities against {sw['axis']}", "",
                  f"| {sw['axis'].split('.')[-1]} | v_fu [m/s] | v_gr [m/s] |", "|---|---|---|"]
        for p in sw["points"]:
            lines.append(f"| {p['x']:g} | {_critical({**p, 'v_fu_interval': {'ci': p['v_fu_ci']}}, 'v_fu')} | "
                         f"{_critical({**p, 'v_gr_interval': {'ci': p['v_gr_ci']}}, 'v_gr')} |")
        lines.append("")
        for k, fit in (sw.get("fits") or {}).items():
            for law in ("power", "saturating"):
                f = fit[law]
                if f["ok"]:
                    pars = ", ".join(f"{n} = {f['params'][n]:.3g} ± {f['se'][n]:.2g}" for n in f["param_names"])
                    pr = f["prediction"]
                    lines.append(f"- {k}, {law} law: {pars}; at N = {pr['n']:,}: {pr['v']:.2f} "
                                 f"[{pr['interval'][0]:.2f}, {pr['interval'][1]:.2f}] m/s ({pr['level']:.0%})")
                else:
                    lines.append(f"- {k}, {law} law: no fit ({f['note']})")
            lines.append(f"- {k}: {fit['comparison'] or fit.get('note') or 'laws not compared'}")
        lines.append("")
    iv_lines = []
    for g in groups:
        name = _label(g)
        for k in LEVELS:
            iv = g.get(f"{k}_interval")
            if iv and iv.get("n_boot"):
                what = ("interval" if iv.get("ci") else "bound" if iv.get("bound") else "none")
                iv_lines.append(f"- {name} {k}: {what} at {iv['level']:.0%}, {iv['method']} bootstrap, "
                                f"{iv['n_crossed']} of {iv['n_boot']} resamples crossed within the range")
    if iv_lines:
        lines += ["Intervals:", ""] + iv_lines + [""]
    st_lines = [f"| {_label(g)} | {e['aggregate']} ({e['shape']}, {e['n_grains']} grains) | {e['stage']} | "
                f"{e['aggregates']} | {_f(e['mean_coordination'], '{:.3f}')} | "
                f"{_f(e['single_contact_fraction'], '{:.3f}')} | "
                f"{_f(None if e['radius_of_gyration'] is None else e['radius_of_gyration'] * 1e6, '{:.3f}')} |"
                for g in groups for e in g.get("structure", [])]
    if st_lines:
        lines += ["## Structure of the initial aggregates", "",
                  "| curve | aggregate | stage | aggregates | mean coordination [contacts/grain] | "
                  "share with one contact | R_g [µm] |", "|---" * 7 + "|"] + st_lines + [
                  "", "Means over the distinct aggregates (one per replica); contacts at L < 2r; R_g of "
                  "the grain centres. \"built\": as placed by random attachment, \"relaxed\": after the "
                  "relaxation, as they collide (query the `structures` view for every run).", ""]
    notes = [(_label(g), t) for g in groups for t in g["notes"]]
    if notes:
        lines += ["Notes:", ""] + [f"- {n}: {t}" for n, t in notes] + [""]
    ranges = {tuple(map(tuple, a.get("tau_ranges", ()))) for a in report.get("analyses", [])}
    (first, second) = ([f"{lo}-{hi}" for lo, hi in ranges.pop()] + ["?", "?"])[:2] if len(ranges) == 1 \
        else ("first range", "second range")
    lines += ["## Runs", "", "| geometry | v [m/s] | replica | status | N1 [grains] | n_gr | fragments | "
              f"monomers | large-fragment mass [grains] | τ ({first}) ± SE [fragments] | "
              f"τ ({second}) ± SE [fragments] | simulated time [µs] |", "|---" * 12 + "|"]
    for r in report["runs"]:
        def tau(which):
            t, se, n = r[f"tau_{which}"], r[f"tau_{which}_se"], r[f"tau_{which}_n"]
            if t is None:
                return "-" if n is None else f"- [{n}]"
            return f"{t:.2f} ± {se:.2f} [{n}]" if se is not None else f"{t:.2f}"
        t_us = None if r["simulated_time"] is None else r["simulated_time"] * 1e6
        lines.append(f"| {_label(r)} | {r['velocity']:g} | {r['replica']} | {r['status']} | {_f(r['n1'])} | "
                     f"{_f(r['growth_ratio'], '{:.3f}')} | {_f(r['n_fragments'])} | {_f(r['n_monomers'])} | "
                     f"{_f(r['large_fragment_mass'])} | {tau('small')} | {tau('large')} | {_f(t_us, '{:.3g}')} |")
    lines += ["", "τ: the fragment-size exponent of f(N) ∝ N^−τ by discrete maximum likelihood over each "
              "size range, the largest fragment left out (docs/model.md §7.4: `dustcollide docs model`); \"-\" where fewer than 30 "
              "fragments fall in the range or all have one size; [n]: fragments in the range."]
    prov = report["provenance"]
    lines += ["", f"Code: dustcollide {', '.join(prov.get('versions', [])) or '(version unknown)'}, "
                  f"commit {', '.join(prov['git_commits']) or 'unknown'}", ""]
    return "\n".join(lines)


def write_report(report: dict, out: Path, engine=None, figures: bool = True,
                 velocity: float | None = None, axis: str = "z") -> list[Path]:
    """report.md and report.json in out; with an engine (and figures) also the PNG figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text, pngs = markdown(report), []
    if engine is not None and figures:
        from dustcollide.campaign.figures import write_figures
        from dustcollide.campaign.figures import _save, sweep_figures
        if "campaigns" not in report:  # a series over campaigns: its size figure only
            pngs = write_figures(engine, report["campaign"], out, velocity=velocity, axis=axis)
        pngs += [_save(fig, out / name) for name, fig in sweep_figures(report).items()]
        text += "\n## Figures\n\n" + "\n\n".join(f"![{p.stem.replace('_', ' ')}]({p.name})"
                                                   for p in pngs) + "\n"
    md = out / "report.md"
    md.write_text(text)
    js = out / "report.json"
    js.write_text(dumps(report, indent=1))
    return [md, js, *pngs]
