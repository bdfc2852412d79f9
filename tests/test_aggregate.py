"""Random-attachment construction (docs/model.md §7.2, T13), relaxation (§7.3), aggregate cache."""
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dustcollide.kernel.aggregate import (aggregate_cache_key, aggregate_structure, attachment_distance,
                              build_aggregate, cached_aggregate, ellipsoid_distance,
                              relax_aggregate, rigid_motion)
from dustcollide.kernel.fragments import fragment_labels
from dustcollide.schemas.geometry import PROLATE_2_1, SPHERE, Shape
from dustcollide.schemas.material import Material
from dustcollide.schemas.relaxation import RelaxationProtocol

MAT = Material()
R = MAT.radius
SPACING = attachment_distance(MAT)
SHORT = RelaxationProtocol(drag_duration=0.3e-6, free_duration=0.05e-6)


def _surface(e, nt=300, nphi=600):
    t = np.linspace(0, math.pi, nt)
    p = np.linspace(0, 2 * math.pi, nphi, endpoint=False)
    T, P = np.meshgrid(t, p, indexing="ij")
    pts = np.stack([e[0] * np.sin(T) * np.cos(P), e[1] * np.sin(T) * np.sin(P), e[2] * np.cos(T)], -1)
    # largest distance from any surface point to its nearest sample (bounded by the cell diagonals)
    h = max(np.linalg.norm(np.diff(pts, axis=0), axis=-1).max(),
            np.linalg.norm(np.diff(pts, axis=1), axis=-1).max())
    return pts.reshape(-1, 3), T.ravel(), P.ravel(), h


def _brute_distance(e, points):
    """Independent distance to the surface: dense sampling, then zooming parameter grids."""
    e = np.asarray(e, float)
    pts, T, P, h = _surface(e)
    d, k = cKDTree(pts).query(points)
    t0, p0 = T[k], P[k]
    wt, wp = math.pi / 299 * 2, 2 * math.pi / 600 * 2
    g = np.linspace(-1, 1, 21)
    for _ in range(24):  # each round: a 21 x 21 grid around the best point, window shrinks 5x
        tt = t0[:, None, None] + wt * g[None, :, None]
        pp = p0[:, None, None] + wp * g[None, None, :]
        s = np.stack([e[0] * np.sin(tt) * np.cos(pp), e[1] * np.sin(tt) * np.sin(pp),
                      e[2] * np.cos(tt) + 0 * pp], -1)
        dist2 = ((s - points[:, None, None, :]) ** 2).sum(-1).reshape(len(points), -1)
        best = dist2.argmin(axis=1)
        t0 = t0 + wt * g[best // 21]
        p0 = p0 + wp * g[best % 21]
        d = np.minimum(d, np.sqrt(dist2.min(axis=1)))
        wt, wp = wt / 5, wp / 5
    return d, h


SHAPES = [(1e-5, 1e-5, 1e-5), (1e-5, 1e-5, 2e-5), (2e-5, 2e-5, 1e-5), (1e-5, 1.7e-5, 2.6e-5)]


@pytest.mark.parametrize("e", SHAPES)
def test_point_ellipsoid_distance(e):
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.3, 1.3, (60, 3)) * e
    q[:5, 1:] = 0        # on the x axis
    q[5:10, 2] = 0       # in the xy plane
    q[10:13, 0] = 0      # in the yz plane
    q[13] = 0            # the centre
    ours = ellipsoid_distance(e, q)
    brute, _ = _brute_distance(e, q)
    assert np.allclose(ours, brute, rtol=0, atol=1e-9 * max(e))
    assert (ours <= brute + 1e-15).all()  # brute force is a surface point: never below the true min


BUILDS = [SPHERE, PROLATE_2_1, Shape(kind="ellipsoid", axis_ratios=(1.4, 2.2))]


@pytest.fixture(scope="module", params=BUILDS, ids=["sphere", "prolate", "triaxial"])
def built(request):
    e = request.param.semi_axes(2000, 0.24, R)
    return e, build_aggregate(e, 2000, R, SPACING, seed=5)


def test_built_aggregate(built):
    e, x = built
    assert x.shape == (2000, 3) and np.isfinite(x).all()
    assert (((x / e) ** 2).sum(axis=1) < 1).all()
    # independent containment check: sampled surface distance minus its resolution, refined
    pts, _, _, h = _surface(e)
    d, _ = cKDTree(pts).query(x)
    near = d - h < R * (1 + 1e-9)
    if near.any():
        d[near] = _brute_distance(e, x[near])[0]
    assert d.min() >= R * (1 - 1e-9)
    tree = cKDTree(x)
    dmin, _ = tree.query(x, k=2)
    assert dmin[:, 1].min() >= SPACING * (1 - 1e-9)
    assert len(np.unique(fragment_labels(x, 2 * R))) == 1
    assert np.abs(x[0]).max() == 0.0  # first grain at the centre


def test_build_reproducible():
    e = SPHERE.semi_axes(500, 0.24, R)
    a = build_aggregate(e, 500, R, SPACING, seed=1)
    assert np.array_equal(a, build_aggregate(e, 500, R, SPACING, seed=1))
    assert not np.array_equal(a, build_aggregate(e, 500, R, SPACING, seed=2))


def test_build_impossible_raises():
    e = SPHERE.semi_axes(100, 0.74, R)  # denser than random attachment can reach
    with pytest.raises(RuntimeError, match="placed only"):
        build_aggregate(e, 100, R, SPACING, seed=1, max_attempts_factor=50)
    with pytest.raises(ValueError, match="n_grains"):
        build_aggregate(e, 0, R, SPACING, seed=1)
    with pytest.raises(ValueError, match="semi_axes"):
        build_aggregate((0.5 * R, R, R), 1, R, SPACING, seed=1)


def test_rigid_motion_removal():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3)) * 1e-5
    w = rng.normal(size=(50, 3)) * 1e4
    omega = np.array([1e3, -2e3, 5e2])
    v = 0.3 + np.cross(omega, x) + rng.normal(size=(50, 3)) * 1e-3
    xc, vc, om = rigid_motion(MAT, x, v, w)
    vi, wi = v - vc - np.cross(om, x - xc), w - om
    m, ig = MAT.mass, MAT.moment_of_inertia
    assert np.abs(vi.sum(axis=0)).max() < 1e-12 * np.abs(v).sum()
    L = m * np.cross(x - xc, vi).sum(axis=0) + ig * wi.sum(axis=0)
    scale = m * np.abs(np.cross(x - xc, v)).sum() + ig * np.abs(w).sum()
    assert np.abs(L).max() < 1e-10 * scale


def test_relaxation():
    n = 300
    e = SPHERE.semi_axes(n, 0.24, R)
    x = build_aggregate(e, n, R, SPACING, seed=9)
    x = x + np.random.default_rng(1).normal(scale=5e-11, size=x.shape)  # stress the contacts
    xr, rep = relax_aggregate(MAT, x, SHORT, semi_axes=e, threads=1)
    assert xr.shape == (n, 3) and np.abs(xr.mean(axis=0)).max() < 1e-18
    assert rep.n_fragments == 1 and rep.largest_fragment == n and rep.accepted
    assert rep.kinetic_energy_per_grain < 1e-3
    assert rep.filling_factor == pytest.approx(0.24, rel=1e-12)
    assert sum(row[2] for row in rep.radial_profile) == n
    assert sum(rep.coordination_histogram) == n and rep.mean_coordination >= 2 * (n - 1) / n - 1e-12


def test_cache(tmp_path):
    e = PROLATE_2_1.semi_axes(200, 0.24, R)
    k = aggregate_cache_key(e, 200, MAT, 3, SHORT)
    assert k == aggregate_cache_key(tuple(e), 200, Material(), 3, RelaxationProtocol(**SHORT.model_dump()))
    assert len({k, aggregate_cache_key(e, 200, MAT, 4, SHORT), aggregate_cache_key(e, 201, MAT, 3, SHORT),
                aggregate_cache_key(e, 200, MAT, 3, None),
                aggregate_cache_key(e, 200, MAT.model_copy(update={"surface_energy": 0.02}), 3, SHORT)}) == 5
    a, report, built = cached_aggregate(tmp_path, e, 200, MAT, 3, None)
    assert report is None
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].name.endswith(".npz")
    assert np.array_equal(a, build_aggregate(e, 200, R, SPACING, 3))
    assert built == aggregate_structure(MAT, a)
    assert cached_aggregate(tmp_path, e, 200, MAT, 3, None)[2] == built
    assert np.array_equal(a, cached_aggregate(tmp_path, e, 200, MAT, 3, None)[0])
    assert len(list(tmp_path.iterdir())) == 1
    # a cache file from before the built structure was kept: it is rebuilt, the same
    with np.load(files[0]) as z:
        old = {"x": z["x"], "report": z["report"]}
    np.savez(files[0], **old)
    assert cached_aggregate(tmp_path, e, 200, MAT, 3, None)[2] == built


def test_structure_by_hand():
    """Four grains on a line, 1.9r, 1.9r and 2.05r apart: the last pair does not touch (L > 2r).
    Coordination (1, 2, 1, 0); centres at 0, 1.9, 3.8, 5.85 r about the mean 2.8875 r:
    ⟨d²⟩ = (2.8875² + 0.9875² + 0.9125² + 2.9625²)/4 = 4.73046875 r²."""
    x = np.array([[0.0, 0, 0], [1.9, 0, 0], [3.8, 0, 0], [5.85, 0, 0]]) * R
    st = aggregate_structure(MAT, x)
    assert st["n_grains"] == 4 and st["coordination_histogram"] == [1, 2, 1]
    assert st["mean_coordination"] == 1.0 and st["single_contact_fraction"] == 0.5
    assert st["radius_of_gyration"] == pytest.approx(math.sqrt(4.73046875) * R, rel=1e-12)
    # a closed square of side 1.9r (diagonals 2.69r apart): two contacts each, none with one
    sq = np.array([[0.0, 0, 0], [1.9, 0, 0], [1.9, 1.9, 0], [0, 1.9, 0]]) * R + 3e-6
    st = aggregate_structure(MAT, sq)
    assert (st["mean_coordination"], st["single_contact_fraction"]) == (2.0, 0.0)
    assert st["radius_of_gyration"] == pytest.approx(1.9 * R / math.sqrt(2), rel=1e-12)


def test_built_aggregate_structure():
    """Random attachment adds each grain touching one placed grain: at least N - 1 contacts
    (mean coordination >= 2(N - 1)/N); the aggregate fills its sphere about uniformly, so R_g is
    near √(3/5) of the sphere's radius less one grain radius (within 10 %)."""
    n = 1000
    e = SPHERE.semi_axes(n, 0.24, R)
    st = aggregate_structure(MAT, build_aggregate(e, n, R, SPACING, seed=5))
    assert st["mean_coordination"] >= 2 * (n - 1) / n
    assert 0.0 < st["single_contact_fraction"] < 1.0
    assert st["radius_of_gyration"] == pytest.approx(math.sqrt(0.6) * (e[0] - R), rel=0.10)
