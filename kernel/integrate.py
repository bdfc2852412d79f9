"""Velocity Verlet for translation and rotation (LAMMPS run_style verlet + fix nve/sphere order).

Per step: half kick, drift, forces at x(t+Δt) with half-step velocities (springs incremented with
those), half kick. The contact history lives on the neighbour-list entries (one 7-float spring
record per pair i < j) and is carried over at each rebuild.

Forces never depend on the thread count: the grains are split into index ranges (chunks), and
every grain's force is summed in the one-thread order of contacts, (i, q) ascending. Pairs
within a chunk are added onto both grains at once; the few pairs between chunks are evaluated
first, into records, which each grain then takes in their place in that order (compute_forces).

The hot loops index with uint64 casts of the indices they read from arrays, and with block
columns masked by BLOCK - 1: numba wraps a negative signed index around, a compare and select on
every access that LLVM drops only where it can prove the index >= 0 (together 1.18x at N = 20k).
"""
from __future__ import annotations


import numba
import numpy as np
from numba import njit, prange, uint64

from dustcollide.kernel.contact import (BLOCK, DELTA_MAX, DRAG, DT, FADH, IN_D, IN_L2, IN_S, IN_VR, IN_WI,
                            IN_WJ, INERTIA, KN, KR, KS, KT, MASS, N_IN, N_OUT, OUT_DELTA, OUT_F,
                            N_SPRING, OUT_S, OUT_TI, OUT_TJ, R, STRIDE, contact_block, pack_parameters)
from dustcollide.kernel.state import kinetic_energy, load_checkpoint, save_checkpoint
from dustcollide.kernel.neighbors import build_neighbors, cross_entries, transfer_springs

N_PAIR = 9    # force on i[3], torque on i[3], torque on j[3]
CHUNKS_PER_THREAD = 2  # with threads: chunks per thread (balance against the ~2 % cross pairs)

# status codes returned by the stepping loop
OK, NEED_REBUILD, OVERLAP_TOO_LARGE = 0, 1, 2


@njit(cache=True, error_model="numpy")
def _flush(cross, nb, inb, outb, cq, ci, cj, ns, order, P, springs, f, t, pair):
    """Evaluate the nb gathered contacts, write their springs back, and either store them as
    cross records (`pair` row q) or apply the ns queued additions in their order: order[e] >= 0
    is an evaluated column, added onto both its grains; order[e] < 0 is the cross record of
    entry q = −order[e] − 1, added onto its grain i. Returns the largest overlap."""
    contact_block(inb, outb, nb, P)
    B = BLOCK
    S = STRIDE
    md = 0.0
    for c in range(nb):
        q = uint64(cq[c])
        for k in range(N_SPRING):
            springs[q, k] = outb[(OUT_S + k) * S + c]
        if outb[OUT_DELTA * S + c] > md:
            md = outb[OUT_DELTA * S + c]
        if cross:
            for k in range(N_PAIR):
                pair[q, k] = outb[k * S + c]
    if not cross:
        for e in range(ns):
            o = order[e]
            if o >= 0:
                c = uint64(o)
                i = uint64(ci[c])
                j = uint64(cj[c])
                for d in range(3):
                    f[i, d] += outb[(OUT_F + d) * S + c]
                    f[j, d] -= outb[(OUT_F + d) * S + c]
                    t[i, d] += outb[(OUT_TI + d) * S + c]
                    t[j, d] += outb[(OUT_TJ + d) * S + c]
            else:
                q = uint64(-o - 1)
                i = uint64(ci[B + e])
                for d in range(3):
                    f[i, d] += pair[q, OUT_F + d]
                    t[i, d] += pair[q, OUT_TI + d]
    return md


@njit(cache=True, error_model="numpy")
def _contacts(i0, i1, cross, xi, xq, x, v, w, P, start, index, grain_of, springs, touch, f, t,
              pair):
    """The contacts of grains i0..i1-1 (as i) in order of (i, q), gathered a block at a time into
    column buffers and evaluated side by side by contact_block. Pairs that do not touch lose
    their history. Returns the largest overlap.

    An entry whose j lies beyond this chunk (j >= i1) is a cross entry. cross=True evaluates
    only those (grain xi[e], entry xq[e]), into their `pair` records. cross=False evaluates the
    others onto f, t and adds each touching cross record onto its grain i at its place in the
    order, so that every grain's sum has the one-thread order.
    """
    B = BLOCK
    S = STRIDE
    inb = np.empty(N_IN * S)
    outb = np.empty(N_OUT * S)
    cq = np.empty(B, dtype=np.int64)
    ci = np.empty(2 * B, dtype=np.int64)  # grain i of a column; [B + e]: of a queued record
    cj = np.empty(B, dtype=np.int64)
    order = np.empty(B, dtype=np.int64)
    two_r2 = (2.0 * P[R]) ** 2
    md = 0.0
    nb = np.int64(0)  # (a plain 0 would be typed as a literal at the last flush: a 2nd compile)
    ns = np.int64(0)
    # one flat loop over the entries, not a loop per grain: with 0-4 entries per grain, an inner
    # loop would mispredict its exit at almost every grain
    for r in range(xq.shape[0] if cross else start[i1] - start[i0]):
        qs = xq[r] if cross else start[i0] + r
        q = uint64(qs)
        i = uint64(xi[r] if cross else grain_of[q])
        js = index[q]
        j = uint64(js)
        if not cross and js >= i1:
            if touch[q]:  # a cross record, evaluated in phase 1
                e = ns & (B - 1)
                order[e] = -qs - 1
                ci[B + e] = i
                ns += 1
        else:
            dx = x[j, 0] - x[i, 0]
            dy = x[j, 1] - x[i, 1]
            dz = x[j, 2] - x[i, 2]
            L2 = dx * dx + dy * dy + dz * dz
            if L2 < two_r2 and L2 > 0.0:
                touch[q] = 1
                c = nb & (B - 1)
                inb[(IN_D + 0) * S + c] = dx
                inb[(IN_D + 1) * S + c] = dy
                inb[(IN_D + 2) * S + c] = dz
                inb[IN_L2 * S + c] = L2
                for d in range(3):
                    inb[(IN_VR + d) * S + c] = v[j, d] - v[i, d]
                    inb[(IN_WI + d) * S + c] = w[i, d]
                    inb[(IN_WJ + d) * S + c] = w[j, d]
                for k in range(N_SPRING):
                    inb[(IN_S + k) * S + c] = springs[q, k]
                cq[c] = q
                ci[c] = i
                cj[c] = j
                order[ns & (B - 1)] = nb
                nb += 1
                ns += 1
            else:
                touch[q] = 0
                if L2 == 0.0:
                    md = 2.0 * P[R]  # coincident grains: an overlap beyond any bound
                else:
                    for k in range(N_SPRING):
                        springs[q, k] = 0.0  # contact lost (L >= 2r): history discarded
        if ns == B:
            md = max(md, _flush(cross, nb, inb, outb, cq, ci, cj, ns, order, P, springs, f,
                                t, pair))
            nb = 0
            ns = 0
    if ns > 0:
        md = max(md, _flush(cross, nb, inb, outb, cq, ci, cj, ns, order, P, springs, f, t,
                            pair))
    return md


@njit(cache=True, parallel=True, error_model="numpy")
def compute_forces(x, v, w, P, start, index, grain_of, springs, touch, f, t, chunks):
    """Forces and torques at the current state; returns the largest overlap among contacts.

    chunks (Chunks): the grains split into ranges, one or a few per thread. Phase 1 (parallel)
    evaluates the cross entries (i in one chunk, j in a later one) into records; phase 2
    (parallel over chunks) starts each grain with its drag and the records where it is j (in
    ascending i), then adds the chunk's own contacts and its cross records where it is i, in
    order of (i, q). Every grain's sum is then in the one-thread order, so results are
    bit-identical for any number of threads.
    """
    bounds, rstart, rindex, pair, cstart, xi, xq = chunks
    n_chunks = bounds.shape[0] - 1
    drag = P[DRAG]
    m = P[MASS]
    inertia = P[INERTIA]
    maxdelta = np.zeros(n_chunks)
    if n_chunks > 1:
        for k in prange(n_chunks):
            c0 = cstart[k]
            c1 = cstart[k + 1]
            # cross = (k >= 0), not the constant True: numba would compile a second, constant-
            # folded _contacts for each literal (compile time counts for every user)
            maxdelta[k] = _contacts(bounds[k], bounds[k + 1], k >= 0, xi[c0:c1], xq[c0:c1], x,
                                    v, w, P, start, index, grain_of, springs, touch, f, t,
                                    pair)
    for k in prange(n_chunks):
        for gs in range(bounds[k], bounds[k + 1]):
            g = uint64(gs)
            for d in range(3):
                f[g, d] = -m * drag * v[g, d]
                t[g, d] = -inertia * drag * w[g, d]
            for r in range(rstart[g], rstart[g + 1]):  # cross records where g is j
                q = uint64(rindex[r])
                if touch[q]:
                    for d in range(3):
                        f[g, d] -= pair[q, OUT_F + d]
                        t[g, d] += pair[q, OUT_TJ + d]
        md = _contacts(bounds[k], bounds[k + 1], k < 0, xi[:0], xq[:0], x, v, w, P, start,
                       index, grain_of, springs, touch, f, t, pair)
        maxdelta[k] = max(maxdelta[k], md)
    return maxdelta.max()


@njit(cache=True, parallel=True)
def _kick(v, w, f, t, hm, hi):
    for i in prange(v.shape[0]):
        for d in range(3):
            v[i, d] += hm * f[i, d]
            w[i, d] += hi * t[i, d]


@njit(cache=True, parallel=True)
def _kick_drift(x, v, w, f, t, hm, hi, dt, kicks):
    """`kicks` half kicks (1, or 2 = the end of one step and the start of the next, fused into
    one pass with the same arithmetic), then the drift; returns the largest |v|² drifted with.
    (kicks comes as np.int64: a literal 1 or 2 would compile two copies.)"""
    v2max = 0.0
    for i in prange(x.shape[0]):
        v2 = 0.0
        for d in range(3):
            for _ in range(kicks):
                v[i, d] += hm * f[i, d]
                w[i, d] += hi * t[i, d]
            x[i, d] += dt * v[i, d]
            v2 += v[i, d] * v[i, d]
        v2max = max(v2max, v2)
    return v2max


@njit(cache=True, error_model="numpy")
def advance(x, v, w, f, t, P, start, index, grain_of, springs, touch, chunks, travel, half_skin,
            nsteps, mid_step):
    """Up to nsteps steps. Returns (steps completed, status, largest overlap).

    travel[0] bounds how far any grain has moved since the last rebuild: the sum over drifts of
    the largest speed × dt (no grain can have moved further, and it costs no pass over saved
    positions). Stops after the drift that takes it beyond skin/2 (status NEED_REBUILD, state
    left mid-step: call again with mid_step=True after rebuilding, which resets travel).
    """
    dt = P[DT]
    hm = 0.5 * dt / P[MASS]
    hi = 0.5 * dt / P[INERTIA]
    done = 0
    maxdelta = 0.0
    if not mid_step:
        travel[0] += np.sqrt(_kick_drift(x, v, w, f, t, hm, hi, dt, np.int64(1))) * dt
        if travel[0] > half_skin:
            return done, NEED_REBUILD, maxdelta
    while True:
        md = compute_forces(x, v, w, P, start, index, grain_of, springs, touch, f, t, chunks)
        if md > maxdelta:
            maxdelta = md
        done += 1
        if md > P[DELTA_MAX]:
            _kick(v, w, f, t, hm, hi)
            return done, OVERLAP_TOO_LARGE, maxdelta
        if done >= nsteps:
            _kick(v, w, f, t, hm, hi)
            return done, OK, maxdelta
        travel[0] += np.sqrt(_kick_drift(x, v, w, f, t, hm, hi, dt, np.int64(2))) * dt
        if travel[0] > half_skin:
            return done, NEED_REBUILD, maxdelta


@njit(cache=True)
def potential_energy(x, P, start, index, springs):
    """U_n(δ) = −F_adh δ + (2/5) k_n δ^{5/2} plus the elastic energy of the springs."""
    two_r = 2.0 * P[R]
    u = 0.0
    for i in range(x.shape[0]):
        for q in range(start[i], start[i + 1]):
            j = index[q]
            L = np.sqrt(((x[j] - x[i]) ** 2).sum())
            if L < two_r:
                delta = two_r - L
                u += -P[FADH] * delta + 0.4 * P[KN] * delta ** 2.5
                s = springs[q]
                u += 0.5 * P[KS] * (s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
                u += 0.5 * P[KR] * (s[3] ** 2 + s[4] ** 2 + s[5] ** 2)
                u += 0.5 * P[KT] * s[6] ** 2
    return u


class NumericalFailure(RuntimeError):
    """The state went non-finite or an overlap exceeded its safe bound."""

    def __init__(self, reason: str, step: int):
        super().__init__(f"{reason} at step {step}")
        self.reason = reason
        self.step = step


def check_time_step(material, dt):
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"time step dt={dt!r}: expected a positive finite number of seconds")
    limit = 0.1 * material.normal_period
    if dt > limit:
        raise ValueError(f"time step dt={dt:g} s: expected at most a tenth of the contact period "
                         f"({limit:g} s)")


class Simulation:
    """Grains of one material, integrated in time. Arrays are SI, shape (N, 3), float64."""

    def __init__(self, material, x, v, w=None, dt=50e-12, skin=1e-7, drag_time=0.0,
                 threads=1, max_overlap_fraction=0.1):
        check_time_step(material, dt)
        threads = max(1, min(int(threads or 1), numba.config.NUMBA_NUM_THREADS))
        numba.set_num_threads(threads)
        self.threads = threads  # the same sums for any count
        self.material = material
        self.P = pack_parameters(material, dt, drag_time, max_overlap_fraction)
        self.dt = dt
        self.skin = skin
        n = len(x)
        self.x = np.ascontiguousarray(x, dtype=np.float64).reshape(n, 3).copy()
        self.v = np.ascontiguousarray(v, dtype=np.float64).reshape(n, 3).copy()
        self.w = np.zeros((n, 3)) if w is None else np.array(w, dtype=np.float64).reshape(n, 3)
        self.f = np.zeros((n, 3))
        self.t = np.zeros((n, 3))
        self.step = 0
        self.max_overlap = 0.0
        self.rebuilds = 0
        self._rebuild(None)
        self._set_up_forces(self.f, self.t)  # as LAMMPS does, before the first step

    def _set_up_forces(self, f, t) -> None:
        """Forces of the current state into f, t (and which pairs touch), history untouched
        (they update a copy of the springs)."""
        compute_forces(self.x, self.v, self.w, self.P, self.start, self.index, self.grain_of,
                       self.springs.copy(), self.touch, f, t, self.chunks)

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def time(self) -> float:
        return self.step * self.dt

    def set_drag(self, drag_time: float) -> None:
        self.P[DRAG] = 1.0 / drag_time if drag_time > 0 else 0.0

    def _rebuild(self, old):
        start, index = build_neighbors(self.x, 2 * self.material.radius + self.skin)
        springs = np.zeros((len(index), N_SPRING))
        if old is not None:
            transfer_springs(old[0], old[1], old[2], start, index, springs)
        self.start, self.index, self.springs = start, index, springs
        self.grain_of = np.repeat(np.arange(self.n), np.diff(start))  # grain i of entry q
        # one chunk for one thread (no cross entries); else a few per thread, for balance
        n_chunks = 1 if self.threads == 1 else CHUNKS_PER_THREAD * self.threads
        bounds = np.linspace(0, self.n, n_chunks + 1).astype(np.int64)
        rstart, rindex, cstart, xi, xq = cross_entries(start, index, bounds)
        # records of cross entries only (np.zeros pages untouched elsewhere cost no memory)
        pair = np.zeros((len(index) if n_chunks > 1 else 0, N_PAIR))
        self.chunks = (bounds, rstart, rindex, pair, cstart, xi, xq)
        self.touch = np.zeros(len(index), dtype=np.uint8)
        self.travel = np.zeros(1)
        self.rebuilds += 1

    def run(self, nsteps: int) -> None:
        """Advance nsteps steps; raises NumericalFailure on a non-finite state or a huge overlap."""
        remaining = int(nsteps)
        mid = False
        while remaining > 0 or mid:
            done, status, md = advance(self.x, self.v, self.w, self.f, self.t, self.P,
                                       self.start, self.index, self.grain_of, self.springs,
                                       self.touch, self.chunks, self.travel, 0.5 * self.skin,
                                       max(remaining, 1), mid)
            self.step += done
            remaining -= done
            self.max_overlap = max(self.max_overlap, md)
            mid = False
            if status == NEED_REBUILD:
                if not np.isfinite(self.x).all():
                    raise NumericalFailure("non-finite grain positions", self.step)
                self._rebuild((self.start, self.index, self.springs))
                mid = True
            elif status == OVERLAP_TOO_LARGE:
                raise NumericalFailure(f"overlap {md:.3g} m exceeds the safe bound "
                                       f"{self.P[DELTA_MAX]:.3g} m", self.step)
        if not (np.isfinite(self.x).all() and np.isfinite(self.v).all() and np.isfinite(self.w).all()):
            raise NumericalFailure("non-finite grain state", self.step)

    # --- observables of the state ---
    def contact_pairs(self):
        """(i, j) of the touching contacts, i < j, as of the last force evaluation."""
        sel = self.touch.astype(bool)
        return self.grain_of[sel], self.index[sel]

    def kinetic_energy(self) -> float:
        return kinetic_energy(self.material, self.v, self.w)

    def potential_energy(self) -> float:
        return float(potential_energy(self.x, self.P, self.start, self.index, self.springs))

    def angular_momentum(self):
        m = self.material
        return m.mass * np.cross(self.x, self.v).sum(axis=0) + m.moment_of_inertia * self.w.sum(axis=0)

    # --- checkpoints: the whole state (kernel.state's format) ---
    def save_checkpoint(self, path) -> None:
        i, j = self.contact_pairs()
        save_checkpoint(path, x=self.x, v=self.v, w=self.w, f=self.f, t=self.t, step=self.step,
                        max_overlap=self.max_overlap, contact_i=i, contact_j=j,
                        springs=self.springs[self.touch.astype(bool)])

    def load_checkpoint(self, path) -> None:
        z = load_checkpoint(path, self.n)
        for name in ("x", "v", "w", "f", "t"):
            getattr(self, name)[:] = z[name]
        self.step, self.max_overlap = z["step"], z["max_overlap"]
        ci, cj, cs = z["contact_i"], z["contact_j"], z["springs"]
        counts = np.bincount(ci, minlength=self.n)
        old_start = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(counts, out=old_start[1:])
        self._rebuild((old_start, cj.astype(np.int64), np.ascontiguousarray(cs)))
        # refresh which pairs touch (scratch forces: the saved f, t are the ones to integrate with)
        self._set_up_forces(np.zeros_like(self.f), np.zeros_like(self.t))
