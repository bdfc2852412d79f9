"""Two-body collisions: grain on grain (through the full kernel) and grain on an immobile flat.

The flat (docs/model.md §8 T18) and an independent cross-check of the kernel use a one-dimensional
velocity Verlet of Eq. 1 in the normal coordinate, generic in (contact distance, R_eff, μ, F_adh).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dustcollide.kernel.integrate import Simulation

# a pair still in contact this long after touching has been captured (the capture criterion of
# docs/model.md §8 T6; 200 ns is ~18 normal oscillation periods of 11 ns, §8 T4 and §7.1)
CAPTURE_TIME = 200e-9


@dataclass
class PairResult:
    velocity: float
    stuck: bool
    restitution: float
    contact_time: float

    def as_dict(self) -> dict:
        return {"velocity": self.velocity, "stuck": self.stuck,
                "restitution": self.restitution, "contact_time": self.contact_time}


def grain_grain(material, velocity: float, dt: float = 50e-12, gap: float = 1e-10,
                threads: int = 1, device: str = "cpu") -> PairResult:
    """Two grains head-on at relative speed `velocity`, no spin, integrated by the kernel
    (device "cuda": by the GPU path, kernel/gpu.py)."""
    r = material.radius
    L0 = 2 * r + gap
    x = np.array([[-L0 / 2, 0.0, 0.0], [L0 / 2, 0.0, 0.0]])
    v = np.array([[velocity / 2, 0.0, 0.0], [-velocity / 2, 0.0, 0.0]])
    if device == "cuda":
        from dustcollide.kernel.gpu import BatchRun, BatchSimulation
        sim = BatchRun(BatchSimulation([(material, x, v, None)], dt=dt), 0)
    else:
        sim = Simulation(material, x, v, dt=dt, threads=threads)
    touched_at = None
    chunk = 4
    max_steps = int((gap / max(velocity, 1e-3) + CAPTURE_TIME) / dt) + 10 * chunk
    while sim.step < max_steps:
        sim.run(chunk)
        L = sim.x[1, 0] - sim.x[0, 0]
        if touched_at is None:
            if L < 2 * r:
                touched_at = sim.step
        elif L >= 2 * r:
            vrel = sim.v[1, 0] - sim.v[0, 0]
            return PairResult(velocity, False, vrel / velocity, (sim.step - touched_at) * dt)
        if touched_at is not None and (sim.step - touched_at) * dt > CAPTURE_TIME:
            return PairResult(velocity, True, 0.0, math.inf)
    raise RuntimeError("grains never met")


@njit(cache=True)
def _normal_1d(L0, u0, contact, kn, fadh, A, reff, mu, dt, max_steps):
    """1D velocity Verlet of Eq. 1 in the centre distance L (u = dL/dt)."""

    def force(L, u):
        delta = contact - L
        if delta <= 0.0:
            return 0.0
        return kn * delta * math.sqrt(delta) - fadh - A * math.sqrt(reff * delta) * u

    L = L0
    u = u0
    F = force(L, u)
    touched = -1
    for step in range(1, max_steps + 1):
        u += 0.5 * dt * F / mu
        L += dt * u
        F = force(L, u)
        u += 0.5 * dt * F / mu
        if touched < 0:
            if L < contact:
                touched = step
        elif L >= contact:
            return u, (step - touched) * dt, False
        if touched >= 0 and (step - touched) * dt > 200e-9:
            return 0.0, math.inf, True
    return 0.0, math.inf, True


def normal_collision(velocity, contact_distance, reduced_radius, reduced_mass, adhesion_force,
                     hertz_constant, damping, dt=50e-12, gap=1e-10) -> PairResult:
    max_steps = int((gap / max(velocity, 1e-3) + 2 * CAPTURE_TIME) / dt)
    u, tc, stuck = _normal_1d(contact_distance + gap, -velocity, contact_distance, hertz_constant,
                              adhesion_force, damping, reduced_radius, reduced_mass, dt, max_steps)
    return PairResult(velocity, bool(stuck), 0.0 if stuck else u / velocity, tc)


def grain_flat(material, velocity: float, dt: float = 50e-12) -> PairResult:
    """A grain hitting an immobile flat of the same material (model §8 T18): R_eff = r, μ = m,
    F_adh = 4πγr, k_n = (4/3) E* √r."""
    r = material.radius
    return normal_collision(velocity, r, r, material.mass,
                            4 * math.pi * material.surface_energy * r,
                            4.0 / 3.0 * material.effective_modulus * math.sqrt(r),
                            material.normal_damping, dt)


def grain_grain_1d(material, velocity: float, dt: float = 50e-12) -> PairResult:
    """The head-on grain pair in the 1D normal coordinate: an independent check of the kernel."""
    return normal_collision(velocity, 2 * material.radius, material.reduced_radius,
                            material.reduced_mass, material.adhesion_force,
                            material.hertz_constant, material.normal_damping, dt)


def capture_velocity(collide, lo=0.01, hi=2.0, tol=1e-4) -> float:
    """Bisect the sticking threshold of `collide(v) -> PairResult`."""
    if not collide(lo).stuck or collide(hi).stuck:
        raise ValueError("capture velocity not bracketed")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if collide(mid).stuck:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
