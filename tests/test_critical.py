import math

import numpy as np
import pytest

from dustcollide.kernel.critical import MAX_GAP, critical_ratio, crossing, critical_velocities

V = [2.5, 5.0, 7.5, 10.0]
# the paper's velocity grid (docs/model.md T16)
V9 = [2.5, 3.75, 5.0, 6.25, 7.5, 8.75, 10.0, 12.5, 15.0]


def campaign(means, sd, n=3, seed=0, velocities=V9):
    """{v: [n_gr of each replica]}: Gaussian replica noise of standard deviation sd about means."""
    rng = np.random.default_rng(seed)
    return {v: (m + sd * rng.standard_normal(n)).tolist() for v, m in zip(velocities, means)}


def t2_sf(t):
    """P(T > t) for Student t with 2 degrees of freedom (closed form)."""
    return 0.5 * (1 - t / math.sqrt(2 + t * t))


def test_monotone_curve():
    n = [1.9, 1.6, 1.2, 0.8]
    fu, gr = crossing(V, n, 1.5), crossing(V, n, 1.0)
    assert fu.value == pytest.approx(5.625) and gr.value == pytest.approx(8.75)
    assert not fu.non_monotone and fu.bound is None
    assert fu.bracket == (5.0, 7.5) and gr.bracket == (7.5, 10.0)
    res = critical_velocities(V, n)
    assert res["v_fu"] == pytest.approx(5.625) and res["v_gr"] == pytest.approx(8.75)
    assert res["ci"] == {"v_fu": None, "v_gr": None}  # single replica: no bootstrap
    assert res["n_boot"] == 0
    for k in ("v_fu", "v_gr"):
        iv = res["intervals"][k]
        assert iv["ci"] is None and iv["bound"] is None and iv["n_boot"] == 0
        assert iv["lacking_replicas"] == iv["deciding"] and "one replica" in iv["note"]
    assert res["intervals"]["v_fu"]["deciding"] == [2.5, 5.0, 7.5]
    assert res["intervals"]["v_gr"]["deciding"] == [2.5, 5.0, 7.5, 10.0]


def test_non_monotone_takes_first_downward_crossing():
    c = crossing(V, [1.9, 1.4, 1.7, 1.2], 1.5)
    assert c.non_monotone and c.note
    assert c.value == pytest.approx(2.5 + 2.5 * 0.4 / 0.5)
    assert c.bracket == (2.5, 5.0)


def test_never_crossing_bounds():
    hi = crossing(V, [1.9, 1.8, 1.7, 1.6], 1.5)
    lo = crossing(V, [0.9, 0.8, 0.7, 0.6], 1.0)
    assert hi.value is None and hi.bound == ">10" and hi.bracket is None
    assert lo.value is None and lo.bound == "<2.5"


def test_crossing_at_sampled_point():
    assert crossing(V, [1.9, 1.5, 1.2, 0.8], 1.5).value == 5.0


def test_unsorted_input():
    assert crossing(V[::-1], [0.8, 1.2, 1.6, 1.9], 1.0).value == pytest.approx(8.75)


def test_fewer_than_two_velocities_raises():
    with pytest.raises(ValueError, match="two distinct velocities"):
        crossing([5.0, 5.0], [1.2, 1.1], 1.0)


def test_bad_options_raise():
    reps = {2.5: [1.9, 1.8], 5.0: [1.2, 1.1]}
    with pytest.raises(ValueError, match="method"):
        critical_velocities(reps, method="bca")
    with pytest.raises(ValueError, match="confidence level"):
        critical_velocities(reps, ci=95)
    with pytest.raises(ValueError, match="max_gap"):
        critical_velocities(reps, max_gap=0)


def test_bootstrap_interval_and_bound_are_deterministic():
    reps = {2.5: [1.95, 1.85, 1.9], 5.0: [1.7, 1.5, 1.6], 7.5: [1.3, 1.1, 1.2], 10.0: [0.9, 0.7, 0.8]}
    a = critical_velocities(reps, n_boot=4000, seed=7)
    rows = [(v, i, g) for v, gs in reps.items() for i, g in enumerate(gs)]
    b = critical_velocities(rows, n_boot=4000, seed=7)
    assert a == b
    assert a["v_fu"] == pytest.approx(5.625) and a["v_gr"] == pytest.approx(8.75)
    assert a["curve"]["n_replicas"] == [3, 3, 3, 3]
    assert a["curve"]["sd_growth_ratio"] == pytest.approx([0.05, 0.1, 0.1, 0.1])
    fu = a["intervals"]["v_fu"]
    lo, hi = a["ci"]["v_fu"]
    assert fu["ci"] == [lo, hi] and lo < a["v_fu"] < hi and fu["bound"] is None
    assert fu["n_crossed"] == 4000 and fu["level"] == 0.95 and fu["note"] is None
    # v_gr: n_gr(10 m/s) = 0.8 ± 0.1/√3 from 3 replicas. Its Student-t 95 % interval, 0.8 ± 4.30·0.058,
    # reaches above 1.0, so these data cannot say that n_gr falls below 1 within 10 m/s: a resample
    # stays above 1 up to 10 m/s with probability P(T2 > 3.46)·P(T2 > -3.46) = 3.57 % > 2.5 %, and the
    # statement is the one-sided bound, not an interval (the old percentile bootstrap gave [8.3, 9.2])
    gr = a["intervals"]["v_gr"]
    t = 0.2 / (0.1 / math.sqrt(3))
    p_above = t2_sf(t) * (1 - t2_sf(t))
    se = math.sqrt(p_above * (1 - p_above) / 4000)
    assert gr["n_above_range"] / 4000 == pytest.approx(p_above, abs=4 * se)
    assert gr["ci"] is None and a["ci"]["v_gr"] is None
    assert gr["bound"] == f">{gr['bound_value']:.2f}" and 7.5 < gr["bound_value"] < a["v_gr"]
    assert gr["n_crossed"] + gr["n_above_range"] + gr["n_below_range"] == 4000
    assert "one-sided 95 % lower bound" in gr["note"]
    assert a["n_boot_valid"] == {"v_fu": 4000, "v_gr": gr["n_crossed"]}
    assert critical_velocities(reps, n_boot=4000, seed=8)["ci"] != a["ci"]
    # with the plain percentile bootstrap the same data still give an interval (it undercovers)
    p = critical_velocities(reps, n_boot=4000, seed=7, method="percentile")
    assert p["ci"]["v_gr"] is not None and p["intervals"]["v_gr"]["method"] == "percentile"


def test_one_replica_at_a_deciding_velocity_gives_no_interval():
    means = [1.85, 1.6, 1.3, 0.9, 0.5, 0.3, 0.2, 0.1, 0.05]
    full = campaign(means, 0.05)
    # v_fu crosses 1.5 between 3.75 and 5, v_gr crosses 1.0 between 5 and 6.25
    r = critical_velocities(full)
    assert r["crossings"]["v_fu"]["bracket"] == [3.75, 5.0]
    assert r["crossings"]["v_gr"]["bracket"] == [5.0, 6.25]
    assert r["ci"]["v_fu"] is not None and r["ci"]["v_gr"] is not None
    # an interrupted campaign: the second and third replicas are missing at 6.25 m/s (upper bracket
    # of v_gr) -> no interval for v_gr, named; v_fu is decided below 6.25 m/s and keeps its interval
    cut = {**full, 6.25: full[6.25][:1]}
    r = critical_velocities(cut)
    gr = r["intervals"]["v_gr"]
    assert gr["ci"] is None and gr["bound"] is None and r["ci"]["v_gr"] is None
    assert gr["lacking_replicas"] == [6.25] and "6.25 m/s has one replica" in gr["note"]
    assert gr["deciding"] == [2.5, 3.75, 5.0, 6.25]
    assert r["ci"]["v_fu"] is not None and r["intervals"]["v_fu"]["lacking_replicas"] == []
    # a velocity below the bracket decides too: could it fall below the level, the first crossing
    # would move down to it, and with one replica its resamples cannot show that
    low = {**full, 2.5: full[2.5][:1]}
    r = critical_velocities(low)
    for k in ("v_fu", "v_gr"):
        assert r["ci"][k] is None and r["intervals"][k]["lacking_replicas"] == [2.5]
    # velocities above the segment of the interval's upper end do not decide
    high = {**full, 12.5: full[12.5][:1], 15.0: full[15.0][:1]}
    r = critical_velocities(high)
    assert r["ci"]["v_fu"] is not None and r["ci"]["v_gr"] is not None
    assert r["ci"] == critical_velocities(full)["ci"]  # held fixed or resampled: same quantiles


def test_zero_width_interval_is_impossible():
    # the old defect: replicas at one velocity only (not a bracket) made every resample reproduce
    # the point estimate, printed as "4.17 [4.17, 4.17]"
    reps = {2.5: [1.9, 1.8, 1.85], 3.75: [1.6], 5.0: [1.3], 6.25: [0.8], 7.5: [0.5]}
    r = critical_velocities(reps)
    assert r["v_fu"] == pytest.approx(3.75 + 1.25 * 0.1 / 0.3)
    for k in ("v_fu", "v_gr"):
        iv = r["intervals"][k]
        assert r["ci"][k] is None and iv["bound"] is None and iv["lacking_replicas"]
    assert r["intervals"]["v_fu"]["lacking_replicas"] == [3.75, 5.0]
    assert "3.75, 5 m/s have one replica" in r["intervals"]["v_fu"]["note"]
    # replicas that agree exactly leave nothing to resample either
    same = {v: [m, m, m] for v, m in zip(V, [1.9, 1.6, 1.2, 0.8])}
    r = critical_velocities(same)
    for k in ("v_fu", "v_gr"):
        assert r["ci"][k] is None and "agree exactly" in r["intervals"][k]["note"]
    # and over many random campaigns, an interval always has positive width
    for seed in range(30):
        r = critical_velocities(campaign([1.85, 1.6, 1.3, 0.9, 0.5, 0.3, 0.2, 0.1, 0.05], 0.05, n=2,
                                         seed=seed), seed=seed)
        for k in ("v_fu", "v_gr"):
            if r["ci"][k] is not None:
                assert r["ci"][k][1] > r["ci"][k][0]


def test_few_crossing_resamples_give_a_one_sided_bound():
    # v_gr: the mean curve just reaches 0.95 at 15 m/s; with sd 0.1 many resamples never fall below 1
    r = critical_velocities(campaign([1.9, 1.8, 1.7, 1.6, 1.45, 1.3, 1.2, 1.1, 0.95], 0.1, seed=4))
    assert r["v_gr"] is not None and r["crossings"]["v_gr"]["bracket"] == [12.5, 15.0]
    gr = r["intervals"]["v_gr"]
    assert gr["n_crossed"] < 0.95 * gr["n_boot"] and gr["n_above_range"] > 0.05 * gr["n_boot"]
    assert gr["ci"] is None and r["ci"]["v_gr"] is None  # the old code printed an interval here
    assert gr["bound"].startswith(">") and gr["bound_value"] < r["v_gr"]
    assert f"{gr['n_crossed']} of 1000 resamples cross 1" in gr["note"]
    # a mean curve that does not cross at all: the point is a bound, and so is the statement
    r = critical_velocities(campaign([1.9, 1.8, 1.7, 1.6, 1.45, 1.3, 1.2, 1.12, 1.08], 0.1, seed=5))
    assert r["v_gr"] is None and r["bounds"]["v_gr"] == ">15"
    gr = r["intervals"]["v_gr"]
    assert gr["ci"] is None and gr["bound"].startswith(">") and gr["n_crossed"] < 500
    assert gr["deciding"] == V9  # a statement about the whole range needs every velocity
    # the other side: n_gr(2.5 m/s) = 1.03 ± 0.06, so many resamples start below 1.0
    r = critical_velocities(campaign([1.03, 0.8, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.05], 0.1, seed=2))
    gr = r["intervals"]["v_gr"]
    assert gr["n_below_range"] > 0.05 * gr["n_boot"] and gr["ci"] is None
    assert gr["bound"] == f"<{gr['bound_value']:.2f}" and gr["bound_value"] > r["v_gr"]
    assert "upper bound" in gr["note"]


def test_interval_only_when_both_tails_stay_in_range():
    """Over random campaigns: an interval implies fewer than 2.5 % of resamples outside the range on
    each side (so ≥ 95 % crossed); fewer than 95 % crossed always gives a bound or nothing."""
    seen = {"ci": 0, "bound": 0}
    for seed in range(60):
        means = [1.9, 1.8, 1.7, 1.6, 1.45, 1.3, 1.2, 1.1, 1.0 - 0.005 * seed]
        r = critical_velocities(campaign(means, 0.1, seed=seed), n_boot=400, seed=seed)
        gr = r["intervals"]["v_gr"]
        assert gr["n_crossed"] + gr["n_above_range"] + gr["n_below_range"] == 400
        if gr["ci"] is not None:
            seen["ci"] += 1
            assert gr["bound"] is None
            assert gr["n_above_range"] < 0.025 * 400 and gr["n_below_range"] < 0.025 * 400
        if gr["n_crossed"] < 0.95 * 400:
            assert gr["ci"] is None
        if gr["bound"] is not None:
            seen["bound"] += 1
    assert seen["ci"] > 0 and seen["bound"] > 0


def test_non_monotone_curve_uses_the_first_crossing_in_every_resample():
    # n_gr falls through 1.0 between 5 and 6.25, rises back above it at 8.75 and falls again
    # between 10 and 12.5 m/s
    means = [1.9, 1.6, 1.3, 0.7, 0.6, 1.3, 1.2, 0.5, 0.3]
    r = critical_velocities(campaign(means, 0.03, seed=1))
    c, iv = r["crossings"]["v_gr"], r["intervals"]["v_gr"]
    assert c["non_monotone"] and "3 times" in c["note"] and c["bracket"] == [5.0, 6.25]
    assert not r["crossings"]["v_fu"]["non_monotone"]
    lo, hi = iv["ci"]
    assert 5.0 < lo < r["v_gr"] < hi < 6.25  # the whole interval on the first branch
    assert iv["n_other_branch"] == 0 and iv["n_crossed"] == 1000
    assert iv["deciding"] == [2.5, 3.75, 5.0, 6.25]
    # a dip that barely reaches below 1.0: resamples that miss it cross first on the later branch,
    # and the interval says so instead of silently mixing branches
    means[3:5] = [0.97, 1.2]
    r = critical_velocities(campaign(means, 0.05, seed=1))
    iv = r["intervals"]["v_gr"]
    assert r["crossings"]["v_gr"]["non_monotone"] and 5.0 < r["v_gr"] < 6.25
    assert 0 < iv["n_other_branch"] < iv["n_boot"]
    assert "later branch (at or above 7.5 m/s" in iv["note"]
    assert iv["ci"] is not None and iv["ci"][1] > 10.0 and iv["deciding"][-1] == 12.5


def test_gap_flag():
    r = critical_velocities(campaign([1.85, 1.6, 1.3, 0.9, 0.5, 0.3, 0.2, 0.1, 0.05], 0.05))
    assert r["max_gap"] == MAX_GAP == 2.5
    assert r["crossings"]["v_fu"]["gap_flag"] is None and r["crossings"]["v_gr"]["gap_flag"] is None
    # 5 and 6.25 m/s missing: v_gr interpolates from 3.75 to 7.5 m/s
    vs = [2.5, 3.75, 7.5, 8.75, 10.0]
    r = critical_velocities(campaign([1.85, 1.6, 0.5, 0.3, 0.2], 0.05, velocities=vs))
    c = r["crossings"]["v_gr"]
    assert c["bracket"] == [3.75, 7.5]
    assert c["gap_flag"] == "interpolated over 3.75 m/s (3.75 to 7.5 m/s), wider than the 2.5 m/s limit"
    # the paper's top spacing (10 to 12.5 m/s) is within the default limit, not within a tighter one
    assert crossing(V9, [1.9, 1.8, 1.7, 1.6, 1.55, 1.52, 1.51, 1.3, 1.2], 1.5).gap_flag is None
    tight = crossing(V9, [1.9, 1.8, 1.7, 1.6, 1.55, 1.52, 1.51, 1.3, 1.2], 1.5, max_gap=2.0)
    assert tight.bracket == (10.0, 12.5) and "2.5 m/s (10 to 12.5 m/s)" in tight.gap_flag


# Coverage by simulation. True mean curves n(v) = 0.04 + 1.91 / (1 + exp((v - v0)/w)), sampled at the
# paper's 9 velocities, 3 replicas with Gaussian noise. The estimator's target is the crossing of
# the piecewise-linear interpolant of the TRUE means at the sampled velocities; the true smooth
# curve's crossing differs from it by the interpolation bias, which no interval over replicas covers.
# (v0, w, sd): a validation-like curve (v_fu ≈ 4.0, v_gr ≈ 5.5 m/s, like sph-sph at N = 300) at the
# validation's spread, and a paper-like one (v_fu ≈ 10.2, v_gr ≈ 11.9 m/s) on the coarse top grid.
COVERAGE_CASES = [(5.5, 1.2, 0.1), (12.0, 1.5, 0.05)]
M_CAMPAIGNS = 1000
# Measured with 20 000 campaigns each (seed 12345): method "t" covers 0.966-0.989, "rescaled"
# 0.81-0.86, "percentile" 0.74-0.80 (see kernel/critical.py).
# Binomial tolerance for M_CAMPAIGNS: 3 standard errors at 95 % = 0.021.
TOL = 3 * math.sqrt(0.95 * 0.05 / M_CAMPAIGNS)


def _true_curve(v, v0, w):
    return 0.04 + 1.91 / (1 + np.exp((np.asarray(v) - v0) / w))


def _targets(mu):
    """v_fu and v_gr of the interpolant of decreasing true means at V9, inverted directly
    (independent of `crossing`)."""
    return {k: float(np.interp(lev, mu[::-1], np.array(V9)[::-1])) for k, lev in
            (("v_fu", 1.5), ("v_gr", 1.0))}


def _coverage(v0, w, sd, method, n_replicas=3):
    mu = _true_curve(V9, v0, w)
    target = _targets(mu)
    rng = np.random.default_rng(2024)
    covered = {k: 0 for k in target}
    intervals = {k: 0 for k in target}
    for m in range(M_CAMPAIGNS):
        x = mu[:, None] + sd * rng.standard_normal((len(V9), n_replicas))
        r = critical_velocities(V9, x.tolist(), seed=m, **({} if method is None else {"method": method}))
        for k, t in target.items():
            iv = r["intervals"][k]
            if iv["ci"] is not None:
                intervals[k] += 1
                covered[k] += iv["ci"][0] <= t <= iv["ci"][1]
            elif iv["bound"] is not None:  # a one-sided statement covers if it holds
                covered[k] += t > iv["bound_value"] if iv["bound"][0] == ">" else t < iv["bound_value"]
    return {k: covered[k] / M_CAMPAIGNS for k in target}, {k: intervals[k] / M_CAMPAIGNS for k in target}


@pytest.mark.parametrize("v0,w,sd", COVERAGE_CASES)
def test_coverage_by_simulation(v0, w, sd):
    cov_t, frac_ci = _coverage(v0, w, sd, None)  # the default method, "t"
    cov_p, _ = _coverage(v0, w, sd, "percentile")
    cov_r, _ = _coverage(v0, w, sd, "rescaled")
    print(f"v0={v0} w={w} sd={sd}: coverage default (t) {cov_t}, rescaled {cov_r}, percentile {cov_p}; "
          f"two-sided intervals {frac_ci}")
    for k in ("v_fu", "v_gr"):
        # the default covers at least the nominal 95 % within binomial noise, and is not so wide that it
        # covers every time (the 20 000-campaign coverage is at most 0.989; 0.989 + 3 se = 0.999)
        assert 0.95 - TOL <= cov_t[k] <= 0.999
        assert frac_ci[k] >= 0.95  # the coverage comes from two-sided intervals, not from bounds
        # replica resampling with 3 replicas undercovers, beyond binomial noise; rescaling the
        # deviations by sqrt(3/2) helps but does not reach the nominal level
        assert cov_p[k] < 0.95 - TOL and cov_r[k] < 0.95 - TOL
        assert cov_p[k] < cov_r[k] + TOL


@pytest.mark.parametrize("v0,w,sd", COVERAGE_CASES)
def test_coverage_with_two_replicas(v0, w, sd):
    """The size study and the choices run 2 replicas: the t intervals stay at or above 95 % there
    (20 000 campaigns each: v_fu 0.981-0.983, v_gr 0.996-0.997). With one degree of freedom they
    are wide, and at the validation-like spread 14 % of the v_fu statements are one-sided bounds,
    which count as covering when they hold."""
    cov, _ = _coverage(v0, w, sd, None, n_replicas=2)
    for k in ("v_fu", "v_gr"):
        assert cov[k] >= 0.95 - TOL


def test_interpolation_bias_is_outside_the_interval_target():
    # the smooth curve's crossing v0 + w ln(1.91/(L - 0.04) - 1) against the interpolant's: the
    # difference is a bias of the linear interpolation, stated here for the validation-like curve
    v0, w = 5.5, 1.2
    mu = _true_curve(V9, v0, w)
    for lev, bias in ((1.5, -0.057), (1.0, 0.005)):
        smooth = v0 + w * math.log(1.91 / (lev - 0.04) - 1)
        interp = crossing(V9, mu, lev).value
        assert interp - smooth == pytest.approx(bias, abs=0.001)


# The ratio of two curves' critical velocities (a geometry's to sph-sph's, a variant's to the default's).

def test_ratio_point_and_notes():
    ref = campaign([1.85, 1.6, 1.3, 0.9, 0.5, 0.3, 0.2, 0.1, 0.05], 0.02, n=3, seed=1)
    var = campaign([1.8, 1.3, 0.9, 0.7, 0.4, 0.3, 0.2, 0.1, 0.05], 0.02, n=3, seed=2)
    r = critical_ratio(var, ref)
    a, b = critical_velocities(var), critical_velocities(ref)
    for k in ("v_fu", "v_gr"):
        assert r[k]["ratio"] == pytest.approx(a[k] / b[k], rel=1e-12)
        lo, hi = r[k]["ci"]
        assert lo < r[k]["ratio"] < hi and r[k]["note"] is None
    assert r == critical_ratio(var, ref)  # deterministic for a seed
    # the variant is clearly below the reference at v_fu (about 3.3 against 4.4 m/s)
    assert r["v_fu"]["ci"][1] < 1 and 0.65 < r["v_fu"]["ratio"] < 0.85
    # the same curve twice: ratio 1 inside an interval of its resamples' spread; were the two
    # curves resampled with the same random numbers, the interval would collapse to [1, 1]
    same = critical_ratio(ref, ref)
    for k in ("v_fu", "v_gr"):
        assert same[k]["ratio"] == 1.0 and same[k]["ci"][0] < 0.995 and same[k]["ci"][1] > 1.005
    # one replica at any sampled velocity of the reference (here 15 m/s, above both crossings):
    # a ratio, no interval, since the ratio's tails reach beyond each curve's own interval
    ref1 = {**ref, 15.0: ref[15.0][:1]}
    assert critical_velocities(ref1)["ci"]["v_fu"] is not None  # the reference's own interval stays
    r1 = critical_ratio(var, ref1)
    assert r1["v_fu"]["ci"] is None and r1["v_fu"]["ratio"] == r["v_fu"]["ratio"]
    assert r1["v_fu"]["note"] == "no interval: one replica at a sampled velocity of the reference at 15 m/s"
    # one at 5 m/s, which decides the reference's own v_fu: its note follows the ratio's
    r1 = critical_ratio(var, {**ref, 5.0: ref[5.0][:1]})
    assert r1["v_fu"]["note"].startswith("no interval: one replica at a sampled velocity of the "
                                         "reference at 5 m/s; reference: no interval: v_fu depends on")
    # no fusion at all in the variant: no ratio, and the variant's own note says why
    never = {v: [1.7, 1.75] for v in V9}
    r2 = critical_ratio(never, ref)
    assert r2["v_fu"]["ratio"] is None and r2["v_fu"]["ci"] is None
    assert r2["v_fu"]["note"].startswith("no ratio: the variant has no v_fu crossing; "
                                         "variant: n_gr >= 1.5 at all sampled velocities; variant: ")


# (variant, reference, sd): the null (the same curve twice, where a clear shift is a false alarm)
# and a geometry-like pair (variant 0.83x the reference), 2 replicas per velocity as in the study.
RATIO_CASES = [((5.5, 1.2), (5.5, 1.2), 0.1), ((4.6, 1.0), (5.5, 1.2), 0.1)]


def _ratio_coverage(var, ref, sd, n_replicas=2):
    mu_v, mu_r = _true_curve(V9, *var), _true_curve(V9, *ref)
    target = {k: v / _targets(mu_r)[k] for k, v in _targets(mu_v).items()}
    rng = np.random.default_rng(2025)
    covered = {k: 0 for k in target}
    given = {k: 0 for k in target}
    for m in range(M_CAMPAIGNS):
        xv = mu_v[:, None] + sd * rng.standard_normal((len(V9), n_replicas))
        xr = mu_r[:, None] + sd * rng.standard_normal((len(V9), n_replicas))
        r = critical_ratio(dict(zip(V9, xv.tolist())), dict(zip(V9, xr.tolist())), seed=m)
        for k, t in target.items():
            if r[k]["ci"] is not None:
                given[k] += 1
                covered[k] += r[k]["ci"][0] <= t <= r[k]["ci"][1]
    return {k: covered[k] / max(given[k], 1) for k in target}, {k: given[k] / M_CAMPAIGNS for k in target}


@pytest.mark.parametrize("var,ref,sd", RATIO_CASES)
def test_ratio_coverage_by_simulation(var, ref, sd):
    """Where an interval is given it covers the true ratio at >= 95 %; at the null, the same curve
    twice, that is a false-alarm rate of a clear shift below 5 %. Measured with 20 000 pairs of
    campaigns each, the coverage is 0.9986-1.000 (critical_ratio's docstring), so the test holds
    it to 0.985: resampling both curves with the same random numbers gives 0.92-0.98 here."""
    cov, given = _ratio_coverage(var, ref, sd)
    print(f"{var} over {ref}, sd {sd}: coverage {cov}, share with an interval {given}")
    for k in cov:
        assert given[k] * M_CAMPAIGNS >= 200  # enough intervals to measure coverage on
        assert cov[k] >= 0.985
