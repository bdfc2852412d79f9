"""Critical velocities from growth-ratio curves n_gr(v).

v_fu is where n_gr falls through 1.5 (fusion), v_gr where it falls through 1.0 (growth);
docs/model.md §7.4.

One rule everywhere (point estimate and every bootstrap resample): the crossing is the *first
downward* crossing, scanning from the lowest sampled velocity, of the replica-mean curve, placed by
linear interpolation between the two bracketing sampled velocities. A curve that crosses the level
more than once is flagged non-monotone.

The interval (`critical_velocities`) is a bootstrap over the replicas at each velocity:

* method "t" (default): at each velocity with n >= 2 replicas the resampled mean is
  x̄ + (s/√n)·T, T ~ Student t with n-1 degrees of freedom (s the sample standard deviation),
  independently per velocity, i.e. a draw of the Gaussian mean from its Jeffreys-prior posterior.
  For one velocity its equal-tailed percentile interval is the exact Student-t interval. A
  crossing combines two or more velocities with their own spreads (a Behrens–Fisher problem), and
  the interval is conservative: with 3 replicas per velocity, simulated coverage of a nominal 95 %
  interval is 0.966–0.989 (tests/test_critical.py::test_coverage_by_simulation).
* "rescaled": resample the replicas with replacement, deviations from the mean scaled by
  √(n/(n-1)) so the bootstrap variance is s²/n instead of (n-1)/n·s²/n. Coverage 0.81–0.86: the
  right variance, but s from 2 degrees of freedom is used as if it were known.
* "percentile": plain replica resampling. With 3 replicas its bootstrap variance is 2/3 of the
  sampling variance and s has only 2 degrees of freedom; coverage 0.74–0.80 (the old method).

A resample whose curve never falls below the level counts as crossing above the sampled range
(+inf); one that is below the level at the lowest velocity and never falls through it counts as
crossing below it (-inf). The equal-tailed interval at level L exists only when both quantiles
(1-L)/2 and (1+L)/2 of these extended values are finite, i.e. fewer than (1-L)/2 of the resamples
fall outside the range on each side (so at least L of them cross); otherwise a one-sided bound at
level L is given: "> q_(1-L)" when resamples escape above, "< q_L" when they escape below.

An interval needs every velocity that decides it to have >= 2 replicas: all sampled velocities
from the lowest up to the upper bracket of the point estimate's crossing (the first-crossing rule
inspects each of them: any lower velocity that could fall below the level would move the crossing
down), extended up to the upper end of the segment that holds the interval's upper end (or the
bound), and all velocities when the point estimate or the statement lies outside the sampled range
or is an upper bound (whether a resample that starts below the level ever falls through it depends
on every velocity). Velocities above that do not change any quantile: whether a resample crosses at
or below a velocity x depends only on the means up to the segment that holds x.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Crossing", "crossing", "critical_velocities", "critical_ratio", "FUSION_LEVEL", "GROWTH_LEVEL", "MAX_GAP",
           "BOOT_METHODS"]

FUSION_LEVEL = 1.5
GROWTH_LEVEL = 1.0
# Widest gap between the bracketing velocities that is interpolated without a flag [m/s]: the
# coarsest spacing of the paper's grid (10, 12.5, 15 m/s; 1.25 m/s below 10 m/s). A wider bracket
# means a grid velocity is missing (unfinished or failed runs) or the grid is coarser than the
# paper's anywhere, and the interpolation bias is no longer the one the paper accepted.
MAX_GAP = 2.5
BOOT_METHODS = ("t", "rescaled", "percentile")


@dataclass(frozen=True)
class Crossing:
    value: float | None  # interpolated velocity, None if the level is not crossed downwards
    bound: str | None  # ">vmax" / "<vmin" when the level lies outside the sampled range
    non_monotone: bool  # the curve crosses the level more than once (or only upwards)
    note: str = ""
    bracket: tuple[float, float] | None = None  # sampled velocities (v_lo, v_hi) around the crossing
    gap_flag: str | None = None  # set when v_hi - v_lo exceeds max_gap


def _curve(velocities, growth_ratio):
    v = np.asarray(velocities, dtype=float).ravel()
    n = np.asarray(growth_ratio, dtype=float).ravel()
    if v.shape != n.shape:
        raise ValueError(f"velocities and growth_ratio differ in length ({v.size} vs {n.size})")
    vu, inv = np.unique(v, return_inverse=True)
    if vu.size < 2:
        raise ValueError(f"a crossing needs at least two distinct velocities, got {vu.size}")
    # repeated velocities are averaged so the curve is single-valued
    nu = np.bincount(inv, weights=n) / np.bincount(inv)
    return vu, nu


def _first_crossings(v: np.ndarray, curves: np.ndarray, level: float):
    """First downward crossing of each row of `curves` (shape (..., K), columns = sorted v).

    Returns (value, segment): value is the interpolated velocity, +inf where the row never falls
    below the level, -inf where it has no downward crossing but is below the level somewhere (it is
    below at the lowest velocity); segment is the index i of the bracket (v[i], v[i+1]), -1 if none.
    """
    above = curves >= level
    down = above[..., :-1] & ~above[..., 1:]
    has = down.any(axis=-1)
    i = np.argmax(down, axis=-1)
    n_i = np.take_along_axis(curves, i[..., None], axis=-1)[..., 0]
    n_j = np.take_along_axis(curves, (i + 1)[..., None], axis=-1)[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        # n_i >= level > n_j where has, so the fraction lies in [0, 1); n_i == level gives v[i]
        val = v[i] + (v[i + 1] - v[i]) * (n_i - level) / (n_i - n_j)
    val = np.where(has, val, np.where(above.all(axis=-1), np.inf, -np.inf))
    return val, np.where(has, i, -1)


def _gap_flag(lo: float, hi: float, max_gap: float) -> str | None:
    if hi - lo > max_gap * (1 + 1e-9):
        return (f"interpolated over {hi - lo:g} m/s ({lo:g} to {hi:g} m/s), wider than the "
                f"{max_gap:g} m/s limit")
    return None


def crossing(velocities, growth_ratio, level: float, max_gap: float = MAX_GAP) -> Crossing:
    """Velocity where n_gr(v) first goes from ≥ level to < level (ascending v, linear interpolation)."""
    v, n = _curve(velocities, growth_ratio)
    above = n >= level
    if above.all():
        return Crossing(None, f">{v[-1]:g}", False, f"n_gr >= {level:g} at all sampled velocities")
    if not above.any():
        return Crossing(None, f"<{v[0]:g}", False, f"n_gr < {level:g} at all sampled velocities")
    changes = np.flatnonzero(above[:-1] != above[1:])
    value, seg = _first_crossings(v, n, level)
    if seg < 0:
        return Crossing(None, None, True, f"n_gr only rises through {level:g}; no downward crossing")
    i = int(seg)
    non_monotone = changes.size > 1
    note = ""
    if non_monotone:
        note = f"n_gr crosses the level {level:g} {changes.size} times; first downward crossing taken"
    return Crossing(float(value), None, non_monotone, note, (float(v[i]), float(v[i + 1])),
                    _gap_flag(float(v[i]), float(v[i + 1]), max_gap))


def _replicas(velocities, growth_ratios_per_replica) -> tuple[np.ndarray, list[np.ndarray]]:
    """Normalise the accepted input forms to (sorted velocities, list of replica n_gr arrays)."""
    groups: dict[float, list[float]] = {}
    if growth_ratios_per_replica is None:
        if isinstance(velocities, Mapping):
            items = ((float(k), val) for k, val in velocities.items())
            for vel, vals in items:
                groups.setdefault(vel, []).extend(np.atleast_1d(np.asarray(vals, dtype=float)).tolist())
        else:  # rows (velocity, replica, n_gr)
            for row in velocities:
                vel, _replica, ngr = row
                groups.setdefault(float(vel), []).append(float(ngr))
    else:
        if len(velocities) != len(growth_ratios_per_replica):
            raise ValueError("velocities and growth_ratios_per_replica differ in length")
        for vel, vals in zip(velocities, growth_ratios_per_replica):
            groups.setdefault(float(vel), []).extend(np.atleast_1d(np.asarray(vals, dtype=float)).tolist())
    if any(len(g) == 0 for g in groups.values()):
        raise ValueError("every velocity needs at least one replica n_gr")
    vs = np.array(sorted(groups))
    return vs, [np.array(groups[vel]) for vel in vs]


def _boot_means(reps: list[np.ndarray], n_boot: int, rng: np.random.Generator, method: str) -> np.ndarray:
    """(n_boot, K) resampled replica means; a velocity with one replica (or identical ones) keeps its
    value."""
    cols = []
    for r in reps:
        n, m = r.size, float(r.mean())
        if n < 2 or np.ptp(r) == 0:  # nothing to resample (replicas that agree exactly)
            cols.append(np.full(n_boot, m))
        elif method == "t":
            cols.append(m + r.std(ddof=1) / math.sqrt(n) * rng.standard_t(n - 1, size=n_boot))
        else:
            bm = r[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
            if method == "rescaled":
                bm = m + math.sqrt(n / (n - 1)) * (bm - m)
            cols.append(bm)
    return np.column_stack(cols)


def _xquantile(c_sorted: np.ndarray, q: float) -> float:
    """Linear-interpolation quantile of sorted values that may hold ±inf; an infinite neighbour
    makes the quantile infinite (the tail reaches outside the sampled range)."""
    h = (c_sorted.size - 1) * q
    lo, hi = math.floor(h), math.ceil(h)
    a, b = float(c_sorted[lo]), float(c_sorted[hi])
    if lo == hi or a == b:
        return a
    if a == -math.inf:
        return -math.inf
    if b == math.inf:
        return math.inf
    return a + (b - a) * (h - lo)


def _fmt_v(vals) -> str:
    return ", ".join(f"{x:g}" for x in vals)


def _interval(vs, reps, mean, point: Crossing, c: np.ndarray | None, level: float, lev_name: str,
              ci: float, method: str) -> dict:
    """The interval entry for one level; c holds the resampled crossings (None: no bootstrap)."""
    K = vs.size
    n_rep = np.array([r.size for r in reps])
    alpha = 1 - ci
    res = {"ci": None, "bound": None, "bound_value": None, "level": ci, "method": method,
           "n_boot": 0, "n_crossed": 0, "n_above_range": 0, "n_below_range": 0, "n_other_branch": 0,
           "deciding": [], "lacking_replicas": [], "note": None}
    # upper index of the velocities that decide; the point estimate's bracket first
    u = K - 1 if point.value is None else int(np.searchsorted(vs, point.bracket[1]))
    notes = []
    statement_end = None  # finite upper end of the interval or bound, if any
    if c is not None:
        B = c.size
        n_above, n_below = int(np.sum(c == np.inf)), int(np.sum(c == -np.inf))
        res.update(n_boot=B, n_crossed=B - n_above - n_below, n_above_range=n_above,
                   n_below_range=n_below)
        if point.value is not None and point.non_monotone:
            # the mean curve is back at or above the level at vs[j]: crossings from there on lie on
            # a later branch than the point estimate's
            back = np.flatnonzero(mean[u:] >= level)
            if back.size:
                vj = float(vs[u + back[0]])
                res["n_other_branch"] = int(np.sum(np.isfinite(c) & (c >= vj)))
                if res["n_other_branch"]:
                    notes.append(f"{res['n_other_branch']} of {B} resamples first cross {level:g} on a "
                                 f"later branch (at or above {vj:g} m/s, where the mean curve is back "
                                 f"above it)")
        cs = np.sort(c)
        lo, hi = _xquantile(cs, alpha / 2), _xquantile(cs, 1 - alpha / 2)
        side = None
        if math.isfinite(lo) and math.isfinite(hi):
            res["ci"] = [lo, hi]
            statement_end = hi
        elif hi == math.inf and (lo > -math.inf or n_above >= n_below):
            side, b = ">", _xquantile(cs, alpha)
        else:
            side, b = "<", _xquantile(cs, 1 - alpha)
        pct = f"{100 * ci:g} %"
        if side is not None:
            esc = []
            if n_above:
                esc.append(f"{n_above} never fall{'s' if n_above == 1 else ''} below it up to "
                           f"{vs[-1]:g} m/s")
            if n_below:
                esc.append(f"{n_below} {'is' if n_below == 1 else 'are'} below it from {vs[0]:g} m/s "
                           f"on")
            why = f"{res['n_crossed']} of {B} resamples cross {level:g} ({', '.join(esc)})"
            if side == ">" and b > -math.inf:
                if b == math.inf:  # more than a fraction `ci` never cross: no crossing in range
                    res["bound"], res["bound_value"] = f">{vs[-1]:g}", float(vs[-1])
                else:
                    res["bound"], res["bound_value"] = f">{b:.2f}", b
                    statement_end = b
                notes.append(f"{why}: one-sided {pct} lower bound instead of an interval")
            elif side == "<" and b < math.inf:
                if b == -math.inf:
                    res["bound"], res["bound_value"] = f"<{vs[0]:g}", float(vs[0])
                else:
                    res["bound"], res["bound_value"] = f"<{b:.2f}", b
                # statement_end stays None: whether a resample below the level at the lowest
                # velocity ever falls through it depends on every velocity
                notes.append(f"{why}: one-sided {pct} upper bound instead of an interval")
            else:
                notes.append(f"{why}: resamples leave the sampled range on both sides; no interval "
                             f"or bound at {pct}")
        # velocities up to the segment holding the statement's upper end decide it; all of them when
        # it reaches outside the sampled range
        u = K - 1 if statement_end is None else \
            max(u, min(int(np.searchsorted(vs, statement_end, side="right")), K - 1))
    deciding = vs[: u + 1]
    lacking = deciding[n_rep[: u + 1] < 2]
    res["deciding"] = deciding.tolist()
    res["lacking_replicas"] = lacking.tolist()
    if lacking.size:
        res["ci"] = res["bound"] = res["bound_value"] = None
        notes = [f"no interval: {lev_name} depends on n_gr at {_fmt_v(deciding)} m/s, and "
                 f"{_fmt_v(lacking)} m/s {'has' if lacking.size == 1 else 'have'} one replica"]
    elif c is None:
        notes = ["no interval: n_boot = 0"]
    elif res["ci"] is not None and res["ci"][1] - res["ci"][0] <= 1e-12 * max(1.0, abs(res["ci"][1])):
        same = deciding[[np.ptp(reps[k]) == 0 for k in range(u + 1)]]
        res["ci"] = None
        notes = [f"no interval: the replicas agree exactly at {_fmt_v(same)} m/s; the resamples "
                 f"show no spread"]
    res["note"] = "; ".join(notes) or None
    return res


def _check(ci: float, method: str, max_gap: float) -> None:
    if method not in BOOT_METHODS:
        raise ValueError(f"method {method!r}: expected one of {BOOT_METHODS}")
    if not 0 < ci < 1:
        raise ValueError(f"ci {ci!r}: the confidence level must lie between 0 and 1")
    if not max_gap > 0:
        raise ValueError(f"max_gap {max_gap!r}: must be positive")


def _levels(vs, reps, n_boot: int, rng: np.random.Generator, ci: float, method: str, max_gap: float):
    """Mean curve, point crossings, resampled crossings (None: no bootstrap) and interval entries,
    per level name."""
    mean = np.array([r.mean() for r in reps])
    levels = {"v_fu": FUSION_LEVEL, "v_gr": GROWTH_LEVEL}
    point = {k: crossing(vs, mean, lev, max_gap) for k, lev in levels.items()}
    boot = None
    if n_boot > 0 and max(r.size for r in reps) >= 2:
        boot = _boot_means(reps, int(n_boot), rng, method)
    resampled = {k: None if boot is None else _first_crossings(vs, boot, lev)[0] for k, lev in levels.items()}
    intervals = {k: _interval(vs, reps, mean, point[k], resampled[k], lev, k, ci, method)
                 for k, lev in levels.items()}
    return mean, point, resampled, intervals


def critical_velocities(velocities, growth_ratios_per_replica=None, n_boot: int = 1000, seed: int = 0,
                        ci: float = 0.95, method: str = "t", max_gap: float = MAX_GAP) -> dict:
    """v_fu and v_gr from the replica-mean n_gr curve, with a bootstrap interval over replicas.

    Input: `velocities` a sequence of v with `growth_ratios_per_replica` the matching sequence of replica
    n_gr lists (or scalars); or `velocities` alone as a mapping v -> [n_gr, ...] or as rows
    (velocity, replica, n_gr). `ci` is the confidence level, `method` one of BOOT_METHODS (module
    docstring), `max_gap` the widest bracket [m/s] interpolated without a gap flag.
    Returns plain Python types; see out["intervals"] for the interval, bound and counts per level.
    """
    _check(ci, method, max_gap)
    vs, reps = _replicas(velocities, growth_ratios_per_replica)
    mean, point, resampled, intervals = _levels(vs, reps, n_boot, np.random.default_rng(seed), ci,
                                                method, max_gap)
    crossings = {}
    for k, c in point.items():
        d = asdict(c)
        d["bracket"] = list(c.bracket) if c.bracket is not None else None
        crossings[k] = d
    return {
        "v_fu": point["v_fu"].value,
        "v_gr": point["v_gr"].value,
        "bounds": {k: c.bound for k, c in point.items()},
        "crossings": crossings,
        "curve": {"velocity": vs.tolist(), "mean_growth_ratio": mean.tolist(),
                  "n_replicas": [int(r.size) for r in reps],
                  "sd_growth_ratio": [float(r.std(ddof=1)) if r.size > 1 else None for r in reps]},
        "ci": {k: iv["ci"] for k, iv in intervals.items()},
        "ci_level": ci,
        "method": method,
        "max_gap": max_gap,
        "n_boot": 0 if resampled["v_fu"] is None else int(n_boot),
        "n_boot_valid": {k: iv["n_crossed"] for k, iv in intervals.items()},
        "intervals": intervals,
    }


def critical_ratio(variant, reference, n_boot: int = 1000, seed: int = 0, ci: float = 0.95,
                   method: str = "t", max_gap: float = MAX_GAP) -> dict:
    """v_fu and v_gr of one curve over another's (a geometry's or a model variant's over sph-sph's
    or the default's), each with a bootstrap interval of the ratio.

    Each input is what `critical_velocities` takes as `velocities` alone: a mapping v -> [n_gr, ...]
    or rows (velocity, replica, n_gr). The two curves are resampled independently (two campaigns'
    replicas), as in `critical_velocities`, and the ratio of each pair of resampled crossings is
    taken; the interval is its equal-tailed quantiles. It is conservative: with 2 replicas per
    velocity on both curves, simulated coverage of a nominal 95 % interval, where one is given, is
    0.9986-1.000; with 2 against 3 replicas 0.998-1.000, with 3 and 3 0.994-0.999 (measured with
    20 000 pairs of campaigns per case on the 9 velocities of tests/test_critical.py: the same
    curve twice, a variant at 0.83x and, for 2 replicas, one at 0.64x the reference; the test
    repeats the first two with 1000 pairs). Each curve's t resampling with few degrees of freedom
    is itself conservative, and the ratio combines two. So a ratio whose interval excludes 1 is a
    shift at well below the 5 % level, and a small shift goes undetected more often than at 5 %.
    Where a crossing lies near the lowest sampled velocity the resamples escape below it and v_fu
    has no interval in many campaigns (in 75 % at 0.83x with 2 replicas).

    A ratio has an interval only where every sampled velocity of both curves has >= 2 replicas
    (the ratio's tails draw on each curve's tails beyond its own interval, so no velocity may be
    held fixed) and both curves' own intervals exist. A resample pair whose variant escapes above
    its range or whose reference escapes below counts as a ratio beyond the upper tail, the
    opposite as beyond the lower tail, and a pair that escapes both ways on both tails; the
    interval exists when neither quantile falls among them. Each entry's note carries the
    curves' own notes (non-monotone curves, gap flags, their intervals' notes) after its own.
    Returns {"v_fu": {"ratio", "ci", "note"}, "v_gr": {...}, "ci_level", "method", "n_boot"}.
    """
    _check(ci, method, max_gap)
    rng = np.random.default_rng(seed)
    single, point, resampled, interval = {}, {}, {}, {}  # per side: "variant", "reference"
    for name, curve in (("variant", variant), ("reference", reference)):
        vs, reps = _replicas(curve, None)  # one generator, drawn in turn: independent resamples
        single[name] = [float(v) for v, r in zip(vs, reps) if r.size < 2]
        _, point[name], resampled[name], interval[name] = _levels(vs, reps, n_boot, rng, ci, method,
                                                                  max_gap)
    out = {"ci_level": ci, "method": method, "n_boot": int(n_boot)}
    for k in ("v_fu", "v_gr"):
        notes, own = [], []
        for name in point:
            c = point[name][k]
            own += [f"{name}: {t}" for t in (c.note, c.gap_flag, interval[name][k]["note"]) if t]
        values = {name: p[k].value for name, p in point.items()}
        entry = {"ratio": None, "ci": None}
        if None in values.values():
            which = [f"the {name}" for name, v in values.items() if v is None]
            notes.append(f"no ratio: {' and '.join(which)} {'has' if len(which) == 1 else 'have'} "
                         f"no {k} crossing")
        else:
            entry["ratio"] = values["variant"] / values["reference"]
            held = [f"the {name} at {_fmt_v(vs)} m/s" for name, vs in single.items() if vs]
            lacking = [f"the {name}" for name, iv in interval.items() if iv[k]["ci"] is None]
            if held:
                notes.append(f"no interval: one replica at a sampled velocity of {' and '.join(held)}")
            elif lacking:
                notes.append(f"no interval: {' and '.join(lacking)} "
                             f"{'has' if len(lacking) == 1 else 'have'} no {k} interval")
            else:
                ca, cb = resampled["variant"][k], resampled["reference"][k]
                with np.errstate(divide="ignore", invalid="ignore"):
                    r = ca / cb
                high = (ca == np.inf) | (cb == -np.inf)
                low = (ca == -np.inf) | (cb == np.inf)
                # escapes beyond the tails; a pair escaping both ways counts against both ends
                lo_vals = np.sort(np.where(low, -np.inf, np.where(high, np.inf, r)))
                hi_vals = np.sort(np.where(high, np.inf, np.where(low, -np.inf, r)))
                alpha = 1 - ci
                lo, hi = _xquantile(lo_vals, alpha / 2), _xquantile(hi_vals, 1 - alpha / 2)
                if math.isfinite(lo) and math.isfinite(hi):
                    entry["ci"] = [lo, hi]
                else:
                    notes.append(f"no interval: {int(np.sum(high | low))} of {r.size} resample pairs "
                                 f"cross outside the sampled ranges")
        entry["note"] = "; ".join(notes + own) or None
        out[k] = entry
    return out
