"""Aggregate construction by random attachment (docs/model.md §7.2), relaxation (§7.3) and a disk cache.

An aggregate is built in its body frame: centre at the origin, semi-axes (a, b, c) along (x, y, z).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit
from dustcollide.schemas.base import sha256
from dustcollide.schemas.material import identity_dump
from dustcollide.schemas.versions import BUILDER_VERSION, KERNEL_VERSION
from dustcollide.kernel.files import atomic_file
from dustcollide.kernel.fragments import contact_pairs, fragment_labels
from dustcollide.kernel.state import kinetic_energy

PARENT_TOLERANCE = 1e-12  # relative slack of the spacing test, so the parent itself never rejects


# --- point-to-ellipsoid distance (D. Eberly, "Distance from a point to an ellipse, an ellipsoid,
# or a hyperellipsoid", 2013: bisection on the secular function, robust on axes and planes) ---

@njit(cache=True)
def _root2(r0, z0, z1, g):
    n0 = r0 * z0
    s0 = z1 - 1.0
    s1 = 0.0 if g < 0 else math.sqrt(n0 * n0 + z1 * z1) - 1.0
    s = 0.0
    for _ in range(2200):
        s = 0.5 * (s0 + s1)
        if s == s0 or s == s1:
            break
        a = n0 / (s + r0)
        b = z1 / (s + 1.0)
        g = a * a + b * b - 1.0
        if g > 0:
            s0 = s
        elif g < 0:
            s1 = s
        else:
            break
    return s


@njit(cache=True)
def _root3(r0, r1, z0, z1, z2, g):
    n0 = r0 * z0
    n1 = r1 * z1
    s0 = z2 - 1.0
    s1 = 0.0 if g < 0 else math.sqrt(n0 * n0 + n1 * n1 + z2 * z2) - 1.0
    s = 0.0
    for _ in range(2200):
        s = 0.5 * (s0 + s1)
        if s == s0 or s == s1:
            break
        a = n0 / (s + r0)
        b = n1 / (s + r1)
        c = z2 / (s + 1.0)
        g = a * a + b * b + c * c - 1.0
        if g > 0:
            s0 = s
        elif g < 0:
            s1 = s
        else:
            break
    return s


@njit(cache=True)
def _dist_ellipse(e0, e1, y0, y1):
    """e0 >= e1 > 0, y0, y1 >= 0."""
    if y1 > 0:
        if y0 > 0:
            z0 = y0 / e0
            z1 = y1 / e1
            g = z0 * z0 + z1 * z1 - 1.0
            if g == 0:
                return 0.0
            r0 = (e0 / e1) ** 2
            s = _root2(r0, z0, z1, g)
            x0 = r0 * y0 / (s + r0)
            x1 = y1 / (s + 1.0)
            return math.sqrt((x0 - y0) ** 2 + (x1 - y1) ** 2)
        return abs(y1 - e1)
    numer0 = e0 * y0
    denom0 = e0 * e0 - e1 * e1
    if numer0 < denom0:
        xde0 = numer0 / denom0
        x0 = e0 * xde0
        x1 = e1 * math.sqrt(1.0 - xde0 * xde0)
        return math.sqrt((x0 - y0) ** 2 + x1 * x1)
    return abs(y0 - e0)


@njit(cache=True)
def _dist_sorted(e0, e1, e2, y0, y1, y2):
    """e0 >= e1 >= e2 > 0, y_i >= 0."""
    if y2 > 0:
        if y1 > 0:
            if y0 > 0:
                z0 = y0 / e0
                z1 = y1 / e1
                z2 = y2 / e2
                g = z0 * z0 + z1 * z1 + z2 * z2 - 1.0
                if g == 0:
                    return 0.0
                r0 = (e0 / e2) ** 2
                r1 = (e1 / e2) ** 2
                s = _root3(r0, r1, z0, z1, z2, g)
                x0 = r0 * y0 / (s + r0)
                x1 = r1 * y1 / (s + r1)
                x2 = y2 / (s + 1.0)
                return math.sqrt((x0 - y0) ** 2 + (x1 - y1) ** 2 + (x2 - y2) ** 2)
            return _dist_ellipse(e1, e2, y1, y2)
        if y0 > 0:
            return _dist_ellipse(e0, e2, y0, y2)
        return abs(y2 - e2)
    denom0 = e0 * e0 - e2 * e2
    denom1 = e1 * e1 - e2 * e2
    numer0 = e0 * y0
    numer1 = e1 * y1
    if numer0 < denom0 and numer1 < denom1:
        xde0 = numer0 / denom0
        xde1 = numer1 / denom1
        discr = 1.0 - xde0 * xde0 - xde1 * xde1
        if discr > 0:
            x0 = e0 * xde0
            x1 = e1 * xde1
            x2 = e2 * math.sqrt(discr)
            return math.sqrt((x0 - y0) ** 2 + (x1 - y1) ** 2 + x2 * x2)
    return _dist_ellipse(e0, e1, y0, y1)


@njit(cache=True)
def _surface_distance(ea, eb, ec, px, py, pz):
    """Euclidean distance of point p to the surface of the ellipsoid with semi-axes (ea, eb, ec)."""
    e0, y0, e1, y1, e2, y2 = ea, abs(px), eb, abs(py), ec, abs(pz)
    if e0 < e1:
        e0, y0, e1, y1 = e1, y1, e0, y0
    if e1 < e2:
        e1, y1, e2, y2 = e2, y2, e1, y1
    if e0 < e1:
        e0, y0, e1, y1 = e1, y1, e0, y0
    return _dist_sorted(e0, e1, e2, y0, y1, y2)


@njit(cache=True)
def _surface_distances(semi, p):
    out = np.empty(p.shape[0])
    for i in range(p.shape[0]):
        out[i] = _surface_distance(semi[0], semi[1], semi[2], p[i, 0], p[i, 1], p[i, 2])
    return out


def ellipsoid_distance(semi_axes, points) -> np.ndarray:
    """Distance of each point (M, 3) to the surface of the ellipsoid (inside or outside) [m]."""
    semi = np.asarray(semi_axes, dtype=np.float64).reshape(3)
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    return _surface_distances(semi, p)


# --- random attachment ---

@njit(cache=True)
def _build(ea, eb, ec, n, r, spacing, seed, max_attempts):
    np.random.seed(seed)
    x = np.zeros((n, 3))
    h = spacing
    nx = int(2.0 * ea / h) + 1
    ny = int(2.0 * eb / h) + 1
    nz = int(2.0 * ec / h) + 1
    head = np.full(nx * ny * nz, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    lim2 = (spacing * (1.0 - PARENT_TOLERANCE)) ** 2
    ia, ib, ic = 1.0 / (ea * ea), 1.0 / (eb * eb), 1.0 / (ec * ec)
    # grain 0 at the centre
    c0 = (min(int(ea / h), nx - 1) * ny + min(int(eb / h), ny - 1)) * nz + min(int(ec / h), nz - 1)
    head[c0] = 0
    placed = 1
    attempts = 0
    while placed < n and attempts < max_attempts:
        attempts += 1
        p = np.random.randint(0, placed)
        cz = 2.0 * np.random.random() - 1.0
        phi = 2.0 * math.pi * np.random.random()
        sz = math.sqrt(max(0.0, 1.0 - cz * cz))
        qx = x[p, 0] + spacing * sz * math.cos(phi)
        qy = x[p, 1] + spacing * sz * math.sin(phi)
        qz = x[p, 2] + spacing * cz
        if qx * qx * ia + qy * qy * ib + qz * qz * ic > 1.0:
            continue
        gx = min(max(int((qx + ea) / h), 0), nx - 1)
        gy = min(max(int((qy + eb) / h), 0), ny - 1)
        gz = min(max(int((qz + ec) / h), 0), nz - 1)
        ok = True
        for ix in range(max(gx - 1, 0), min(gx + 2, nx)):
            for iy in range(max(gy - 1, 0), min(gy + 2, ny)):
                for iz in range(max(gz - 1, 0), min(gz + 2, nz)):
                    j = head[(ix * ny + iy) * nz + iz]
                    while j >= 0:
                        dx = x[j, 0] - qx
                        dy = x[j, 1] - qy
                        dz = x[j, 2] - qz
                        if dx * dx + dy * dy + dz * dz < lim2:
                            ok = False
                            break
                        j = nxt[j]
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if not ok or _surface_distance(ea, eb, ec, qx, qy, qz) < r:
            continue
        x[placed, 0] = qx
        x[placed, 1] = qy
        x[placed, 2] = qz
        cell = (gx * ny + gy) * nz + gz
        nxt[placed] = head[cell]
        head[cell] = placed
        placed += 1
    return x, placed, attempts


def attachment_distance(material) -> float:
    """Centre distance of a newly attached grain: 2r − δ_eq [m]."""
    return 2.0 * material.radius - material.equilibrium_overlap


def build_aggregate(semi_axes, n_grains, radius, spacing, seed, max_attempts_factor=2000) -> np.ndarray:
    """Random attachment (model §7.2) of n_grains grains of radius r into the ellipsoid semi_axes.

    Each new grain sits at centre distance `spacing` (2r − δ_eq) from a uniformly chosen grain in
    an isotropic direction, kept if it lies wholly inside the shape (distance of its centre to the
    surface >= r) and no centre is closer than spacing. Deterministic for a given seed.
    """
    ea, eb, ec = (float(s) for s in semi_axes)
    n = int(n_grains)
    if n < 1:
        raise ValueError(f"n_grains={n_grains!r}: expected an integer >= 1")
    if not (radius > 0 and 0 < spacing <= 2 * radius):
        raise ValueError(f"radius={radius!r}, spacing={spacing!r}: expected 0 < spacing <= 2 radius")
    if min(ea, eb, ec) < radius:
        raise ValueError(f"semi_axes={tuple(semi_axes)!r}: the smallest must be >= the grain radius {radius!r}")
    if not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed={seed!r}: expected an integer in [0, 2**32)")
    max_attempts = int(max_attempts_factor * n)
    x, placed, attempts = _build(ea, eb, ec, n, float(radius), float(spacing), int(seed), max_attempts)
    if placed < n:
        phi = n * radius**3 / (ea * eb * ec)
        raise RuntimeError(f"build_aggregate: placed only {placed} of {n} grains in {attempts} attempts "
                           f"(filling factor {phi:.3g}); the shape is too small for N at this spacing, "
                           f"or raise max_attempts_factor (now {max_attempts_factor})")
    return x


# --- analysis ---

@dataclass(frozen=True)
class RelaxationReport:
    kinetic_energy_per_grain: float        # (translational + rotational), in E_br, before zeroing
    internal_kinetic_energy_per_grain: float  # same, without the rigid drift and spin, in E_br
    drift_speed: float                     # |v_cm| [m/s]
    spin: float                            # |ω| of the rigid rotation [rad/s]
    n_fragments: int
    largest_fragment: int
    accepted: bool                         # one fragment of N grains and KE below the threshold
    filling_factor: float | None           # N (4π/3) r³ / V_shape (None without semi_axes)
    radial_profile: list | None            # [(ρ_lo, ρ_hi, grains, local Φ)] in ellipsoid-normalised ρ
    coordination_histogram: list           # [number of grains with k contacts for k = 0, 1, ...]
    mean_coordination: float

    def as_dict(self) -> dict:
        return asdict(self)


def rigid_motion(material, x, v, w):
    """(x_cm, v_cm, ω) of the aggregate: ω = I_tot⁻¹ L about the CM, grain spins included."""
    m, ig = material.mass, material.moment_of_inertia
    xc = x.mean(axis=0)
    vc = v.mean(axis=0)
    d = x - xc
    L = m * np.cross(d, v - vc).sum(axis=0) + ig * w.sum(axis=0)
    I = m * ((d * d).sum() * np.eye(3) - d.T @ d) + len(x) * ig * np.eye(3)
    return xc, vc, np.linalg.solve(I, L)


def aggregate_structure(material, x) -> dict:
    """The structure of an aggregate: grains, mean coordination number (contacts at L < 2r per
    grain), share of grains with exactly one contact, radius of gyration R_g = √⟨|x − x_cm|²⟩ [m]
    (grain centres, equal masses), and the coordination histogram."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    n = len(x)
    coord = np.bincount(contact_pairs(x, 2.0 * material.radius).ravel(), minlength=n)
    d = x - x.mean(axis=0)
    return {"n_grains": int(n), "mean_coordination": float(coord.mean()),
            "single_contact_fraction": float(np.count_nonzero(coord == 1) / n),
            "radius_of_gyration": float(np.sqrt((d * d).sum(axis=1).mean())),
            "coordination_histogram": np.bincount(coord).tolist()}


def analyse_aggregate(material, x, semi_axes=None, shells=10):
    """Fragments, Φ, radial profile and coordination of an aggregate at rest (dict)."""
    n, r = len(x), material.radius
    sizes = np.bincount(fragment_labels(x, 2.0 * r))
    st = aggregate_structure(material, x)
    out = dict(n_fragments=int(len(sizes)), largest_fragment=int(sizes.max()),
               coordination_histogram=st["coordination_histogram"],
               mean_coordination=st["mean_coordination"], filling_factor=None, radial_profile=None)
    if semi_axes is not None:
        e = np.asarray(semi_axes, dtype=float)
        vshape = 4.0 / 3.0 * math.pi * e.prod()
        vgrain = 4.0 / 3.0 * math.pi * r**3
        out["filling_factor"] = float(n * vgrain / vshape)
        rho = np.sqrt((((x - x.mean(axis=0)) / e) ** 2).sum(axis=1))
        edges = np.linspace(0.0, max(1.0, float(rho.max()) * (1 + 1e-12)), shells + 1)
        counts = np.histogram(rho, edges)[0]
        out["radial_profile"] = [(float(lo), float(hi), int(c), float(c * vgrain / (vshape * (hi**3 - lo**3))))
                                 for lo, hi, c in zip(edges[:-1], edges[1:], counts)]
    return out


def relax_aggregate(material, x, protocol, semi_axes=None, threads=1):
    """Model §7.3: run with drag, then without; returns (x recentred at the CM, RelaxationReport).

    The returned aggregate is at rest: its velocities and spins are discarded after the report.
    """
    from dustcollide.kernel.integrate import Simulation
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    sim = Simulation(material, x, np.zeros_like(x), dt=protocol.dt, drag_time=protocol.drag_time,
                     threads=threads)
    sim.run(protocol.drag_steps)
    sim.set_drag(0.0)
    sim.run(protocol.free_steps)
    xr, v, w = sim.x.copy(), sim.v.copy(), sim.w.copy()
    ebr = material.breakup_energy
    ke = kinetic_energy(material, v, w) / (n * ebr)
    xc, vc, omega = rigid_motion(material, xr, v, w)
    vi = v - vc - np.cross(omega, xr - xc)
    ke_int = kinetic_energy(material, vi, w - omega) / (n * ebr)
    xr -= xc
    info = analyse_aggregate(material, xr, semi_axes)
    accepted = (info["n_fragments"] == 1 and ke < protocol.max_kinetic_energy)
    report = RelaxationReport(kinetic_energy_per_grain=float(ke),
                              internal_kinetic_energy_per_grain=float(ke_int),
                              drift_speed=float(np.linalg.norm(vc)), spin=float(np.linalg.norm(omega)),
                              accepted=bool(accepted), **info)
    return xr, report


# --- cache ---

def aggregate_cache_key(semi_axes, n, material, seed, protocol=None) -> str:
    """SHA-256 of the canonical JSON of everything that determines the aggregate."""
    doc = {"builder": BUILDER_VERSION, "kernel": KERNEL_VERSION,
           "semi_axes": [float(s) for s in semi_axes], "n": int(n), "seed": int(seed),
           "material": identity_dump(material),
           "protocol": None if protocol is None else protocol.model_dump(mode="json")}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return sha256(text)


def cached_aggregate(folder, shape_semi_axes, n, material, seed, protocol=None, threads=1):
    """Built (and, with a protocol, relaxed) aggregate, loaded from folder/<key>.npz when present.

    Returns (x, relaxation report as a dict or None without a protocol, structure of the
    aggregate as built, before relaxation: aggregate_structure). A cache file written before
    the built structure was kept gets it by building the aggregate again (deterministic).
    """
    key = aggregate_cache_key(shape_semi_axes, n, material, seed, protocol)
    folder = os.fspath(folder)
    path = os.path.join(folder, f"aggregate-{key}.npz")
    spacing = attachment_distance(material)
    if os.path.exists(path):
        with np.load(path) as z:
            x, report = z["x"].copy(), json.loads(str(z["report"]))
            built = json.loads(str(z["built"])) if "built" in z.files else None
        if built is None:
            built = aggregate_structure(material, build_aggregate(shape_semi_axes, n, material.radius,
                                                                  spacing, seed))
        return x, report, built
    x = build_aggregate(shape_semi_axes, n, material.radius, spacing, seed)
    built = aggregate_structure(material, x)
    report = None
    if protocol is not None:
        x, rep = relax_aggregate(material, x, protocol, shape_semi_axes, threads=threads)
        report = rep.as_dict()
    os.makedirs(folder, exist_ok=True)
    with atomic_file(path) as fh:
        np.savez(fh, x=x, report=json.dumps(report), built=json.dumps(built))
    return x, report, built
