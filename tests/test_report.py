"""What the report states and withholds: units, τ with its error and sample size, no interval
without replicas (naming the velocities), the unequal-size warning. Real campaigns and SQLite."""
import json
import sqlite3

import pytest
import yaml

from conftest import cli_in_process as cli


def test_report_withholds_intervals_without_replicas_and_states_units(smoke_db, tmp_path):
    rep = json.loads(cli("report", "--json", "--db", smoke_db, cwd=tmp_path).stdout)
    g = rep["geometries"]["sph-sph"]
    # one replica per velocity: an estimate, never an interval, and the report says why
    assert g["v_gr"] is not None and g["v_gr_ci"] is None and g["v_gr_interval"]["ci"] is None
    assert g["v_gr_interval"]["lacking_replicas"] == [2.5, 10.0]
    assert any("2.5, 10 m/s have one replica" in n for n in g["notes"])
    assert g["v_gr_bracket"] == [2.5, 10.0] and any("interpolated over 7.5 m/s" in n for n in g["notes"])
    text = cli("report", "--db", smoke_db, cwd=tmp_path).stdout
    for header in ("v [m/s]", "N1 [grains]", "large-fragment mass [grains]", "v_fu [m/s]",
                   "τ (1-10) ± SE [fragments]", "simulated time [µs]"):
        assert header in text
    assert "[" not in text.split("| sph-sph |")[1].split("\n")[0].split("|")[-2]  # no v_gr interval
    # τ with its standard error and fragment count, as stored; none where too few fragments
    con = sqlite3.connect(smoke_db)
    stored = {k: (t, se, n) for k, t, se, n in con.execute(
        "SELECT key, tau_small, tau_small_se, tau_small_n FROM results")}
    large = {k: (t, n) for k, t, n in con.execute("SELECT key, tau_large, tau_large_n FROM results")}
    con.close()
    for r in rep["runs"]:
        assert (r["tau_small"], r["tau_small_se"], r["tau_small_n"]) == stored[r["key"]]
        t, n = large[r["key"]]
        assert t is None and n < 30            # 10-100: too few fragments of that size here
    t, se, n = next(v for v in stored.values() if v[0] is not None)
    assert f"{t:.2f} ± {se:.2f} [{n}]" in text


def test_report_warns_when_aggregates_differ_in_size(tmp_path):
    spec = {"name": "unequal", "aggregates": {"n_grains": 40, "filling_factor": 0.24, "seed": 3},
            "relaxation": {"drag_duration": 0.2e-6, "free_duration": 0.05e-6},
            "geometries": [{"slug": "big-small", "aggregates": [{"shape": {"kind": "sphere"}},
                                                                 {"shape": {"kind": "sphere"}, "n_grains": 20}]}],
            "velocities": [2.5, 10.0],
            "run": {"duration": 0.4e-6, "checkpoint_interval": 0.1e-6, "output_interval": 0.05e-6}}
    (tmp_path / "u.yaml").write_text(yaml.safe_dump(spec))
    assert cli("run", tmp_path / "u.yaml", "--workers", "2", "--db", tmp_path / "db.sqlite",
               cwd=tmp_path).returncode == 0
    rep = json.loads(cli("report", "--json", "--db", tmp_path / "db.sqlite", cwd=tmp_path).stdout)
    notes = rep["geometries"]["big-small"]["notes"]
    assert any("unequal aggregates (40 and 20 grains): complete sticking gives n_gr = 1.5" in n
               for n in notes), notes
    assert "complete sticking gives n_gr = 1.5" in cli("report", "--db", tmp_path / "db.sqlite",
                                                       cwd=tmp_path).stdout


def test_size_sweep_is_fitted_extrapolated_and_plotted():
    """Critical velocities on a power law in N: the report's size fit recovers it, extrapolates
    to 20,000 within its interval, and the figure plots the points and the fitted curves."""
    from dustcollide.campaign.figures import sweep_figures
    from dustcollide.campaign.report import markdown, sweep_series
    sizes = [300, 1000, 3000, 6000, 10000]
    groups = []
    for n in sizes:
        fu, gr = 0.6 * n ** 0.3, 0.9 * n ** 0.28
        groups.append({"sweep": {"aggregates.n_grains": n}, "geometry": "sph-sph", "v_fu": fu,
                       "v_gr": gr, "v_fu_ci": [fu * 0.95, fu * 1.05], "v_gr_ci": [gr * 0.95, gr * 1.05],
                       "v_fu_bound": None, "v_gr_bound": None})
    (series,) = sweep_series(groups)
    assert [p["x"] for p in series["points"]] == sizes
    power = series["fits"]["v_fu"]["power"]
    assert power["ok"] and abs(power["params"]["beta"] - 0.3) < 1e-6
    lo, hi = power["prediction"]["interval"]
    assert lo < 0.6 * 20000 ** 0.3 < hi and power["prediction"]["n"] == 20000
    (at_6000,) = sweep_series(groups, n_target=6000)
    assert at_6000["fits"]["v_fu"]["power"]["prediction"]["v"] == pytest.approx(0.6 * 6000 ** 0.3, rel=1e-6)
    report = {"campaign": "sizes", "groups": [], "sweeps": [series], "runs": [],
              "provenance": {"git_commits": [], "versions": []}}
    text = markdown(report)
    assert "critical velocities against aggregates.n_grains" in text and "at N = 20,000" in text
    (fig,) = sweep_figures(report).values()
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    curves = {ln.get_label(): ln for ln in ax.get_lines()}
    fitted = curves["v_fu, power law"]
    x, y = fitted.get_xdata(), fitted.get_ydata()
    assert abs(y[0] - 0.6 * x[0] ** 0.3) < 1e-9 and x[-1] == 20000


def test_results_csv_gives_the_reports_curves(smoke_db, tmp_path):
    """A CSV of the results view (`query --csv`, as docs/validation/results.csv is written),
    grouped by growth_curves, gives the report's growth ratios and critical velocities exactly."""
    import csv
    import io
    from dustcollide.campaign.report import group_entry, growth_curves
    rep = json.loads(cli("report", "--json", "--db", smoke_db, cwd=tmp_path).stdout)
    text = cli("query", "SELECT * FROM results", "--csv", "--db", smoke_db, cwd=tmp_path).stdout
    curves = growth_curves(csv.DictReader(io.StringIO(text)))
    assert [(c, json.loads(s), g) for c, s, g in curves] == [
        (rep["campaign"], g["sweep"], g["geometry"]) for g in rep["groups"]]
    for g, c in zip(rep["groups"], curves.values()):
        entry = json.loads(json.dumps(group_entry(c["curve"], c["sizes"], c["unfinished"], 1000)))
        for k in ("growth_ratio", "replicas", "v_fu", "v_gr", "v_fu_ci", "v_gr_ci", "notes"):
            assert entry[k] == g[k], k
        assert sum(map(len, c["curve"].values())) == sum(
            r["status"] == "done" and r["geometry"] == g["geometry"] for r in rep["runs"])
