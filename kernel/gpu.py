"""The batched CUDA path (numba-cuda): many runs in one device state, one launch per phase per step.

The runs' grains are concatenated (run r owns grains offset[r] .. offset[r+1]-1). Every grain
has a full neighbour list: the grains of its own run within 2r + skin, both directions, in
ascending index. One thread per grain gathers its contacts in that order with the contact
functions of kernel/contact.py compiled as device functions, so a grain's force is summed as in
the CPU kernel's one-thread order (drag, then its partners ascending) and no floating-point
atomics are used: a batch repeats bit for bit, and a run's result does not depend on the runs
beside it. Each directed entry keeps its own contact history; the two entries of a pair are
exact mirrors of each other (ξ_s of one is −ξ_s of the other, ξ_r and φ are the same), so the
forces on the two grains are exactly opposite and the history is carried to a new list by
partner, like the CPU's.

Neighbour lists are built on the host (kernel/neighbors.py) whenever any grain of the batch may
have moved half the skin since the last build; a rebuild changes no result (only touching pairs
carry force or history, and every one of them stays in the list), so the whole batch rebuilds
together. State is structure-of-arrays on the device: x[d, g], springs[c, k, g].
"""
from __future__ import annotations

import functools
import math
import os

import numpy as np
from numba import cuda, njit

from dustcollide.kernel.contact import (DELTA_MAX, DRAG, DT, INERTIA, MASS, R, N_PARAMS, N_SPRING,
                                        make_contact_functions, pack_parameters)
from dustcollide.kernel.state import kinetic_energy, load_checkpoint, save_checkpoint
from dustcollide.kernel.integrate import NumericalFailure
from dustcollide.kernel.neighbors import build_neighbors

# threads per block; the simulator runs each thread of a block as a Python thread, so fewer there
THREADS = 32 if os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1" else 128
_SIGN = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0, 1.0)  # the mirror entry's history: −ξ_s, ξ_r, φ

_, _, contact_forces = make_contact_functions(cuda.jit(device=True, inline="always"))


def simulator() -> bool:
    """True under numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1): exact IEEE arithmetic, no FMA."""
    return os.environ.get("NUMBA_ENABLE_CUDASIM", "0") == "1"


BYTES_PER_GRAIN = 2048  # device memory a grain may take, transients of a rebuild included
MAX_BATCH = 72          # the paper's campaign: 8 geometries × 9 velocities


_PROBE = """
import json
from numba import cuda
try:
    if not cuda.is_available():
        print(json.dumps({"error": "numba-cuda finds no usable CUDA driver or GPU on this machine"}))
    else:
        dev = cuda.get_current_device()
        free = cuda.current_context().get_memory_info()[0]
        print(json.dumps({"free": int(free)}))
except Exception as exc:
    print(json.dumps({"error": "CUDA is not usable here: " + (str(exc).splitlines() or [type(exc).__name__])[0]}))
"""


@functools.lru_cache(maxsize=1)
def _probe() -> dict:
    """The GPU asked in a process of its own, so that the driver holds no CUDA context (a GPU in
    exclusive-process mode takes one process only): {"free": bytes} or {"error": reason}."""
    import json
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    res = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env,
                         timeout=120)
    try:
        return json.loads(res.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {"error": "CUDA is not usable here: " + ((res.stderr.strip().splitlines() or ["no answer"])[-1])}


def unusable(probe_device: bool = True) -> str | None:
    """Why --device cuda cannot run here (a missing package, driver or device), or None.
    probe_device=False asks for the package only (the GPU is another machine's: a Slurm job's)."""
    try:
        import numba_cuda  # noqa: F401  (numba's own numba.cuda is deprecated and lacks the toolkit wheels)
    except ImportError:
        return "the package numba-cuda is not installed (pip install 'dustcollide[cuda]')"
    if simulator() or not probe_device:
        return None
    return _probe().get("error")


def default_batch(grains_per_run: int) -> int:
    """Runs per batch that fit 70 % of the GPU's free memory (at most MAX_BATCH; 8 under the
    simulator, whose speed is the limit there)."""
    if simulator():
        return 8
    free = _probe().get("free", 0)
    return int(max(1, min(MAX_BATCH, 0.7 * free // (BYTES_PER_GRAIN * max(1, grains_per_run)))))


def device_name() -> str:
    if simulator():
        return "CUDA simulator"
    dev = cuda.get_current_device()
    name = dev.name
    return name.decode() if isinstance(name, bytes) else str(name)


# --- kernels ---

@cuda.jit
def _forces(x, v, w, P, run_of, active, nbr, count, springs, touch, f, t, maxdelta, update):
    """Forces and torques of grain g at the current state; update = 0 leaves the history as it
    is (the set-up evaluation before the first step). maxdelta[r]: largest overlap of run r."""
    g = cuda.grid(1)
    if g >= x.shape[1]:
        return
    r = run_of[g]
    if active[r] == 0:
        return
    p = P[r]
    m = p[MASS]
    inertia = p[INERTIA]
    drag = p[DRAG]
    two_r = 2.0 * p[R]
    two_r2 = two_r * two_r  # as the CPU's (2r)**2, which numba computes as a product
    fx = -m * drag * v[0, g]
    fy = -m * drag * v[1, g]
    fz = -m * drag * v[2, g]
    tx = -inertia * drag * w[0, g]
    ty = -inertia * drag * w[1, g]
    tz = -inertia * drag * w[2, g]
    md = 0.0
    for k in range(count[g]):
        j = nbr[k, g]
        dx = x[0, j] - x[0, g]
        dy = x[1, j] - x[1, g]
        dz = x[2, j] - x[2, g]
        L2 = dx * dx + dy * dy + dz * dz
        if L2 < two_r2 and L2 > 0.0:
            touch[k, g] = 1
            res = contact_forces(dx, dy, dz, math.sqrt(L2), v[0, j] - v[0, g], v[1, j] - v[1, g],
                                 v[2, j] - v[2, g], w[0, g], w[1, g], w[2, g], w[0, j], w[1, j],
                                 w[2, j], springs[0, k, g], springs[1, k, g], springs[2, k, g],
                                 springs[3, k, g], springs[4, k, g], springs[5, k, g],
                                 springs[6, k, g], p)
            fx += res[0]
            fy += res[1]
            fz += res[2]
            tx += res[3]
            ty += res[4]
            tz += res[5]
            if res[9] > md:
                md = res[9]
            if update != 0:
                for c in range(N_SPRING):
                    springs[c, k, g] = res[10 + c]
        else:
            touch[k, g] = 0
            if L2 == 0.0:
                md = 2.0 * p[R]  # coincident grains: an overlap beyond any bound
            elif update != 0:
                for c in range(N_SPRING):
                    springs[c, k, g] = 0.0  # contact lost (L >= 2r): history discarded
    f[0, g] = fx
    f[1, g] = fy
    f[2, g] = fz
    t[0, g] = tx
    t[1, g] = ty
    t[2, g] = tz
    if md > 0.0:
        cuda.atomic.max(maxdelta, r, md)  # a maximum: the same whatever the order


@cuda.jit
def _kick_drift(x, v, w, f, t, P, run_of, active, kicks, drift, v2max):
    """`kicks` half kicks (as kernel/integrate._kick_drift), then with drift = 1 the drift;
    v2max[0]: the largest |v|² drifted with over the batch."""
    g = cuda.grid(1)
    if g >= x.shape[1]:
        return
    r = run_of[g]
    if active[r] == 0:
        return
    p = P[r]
    dt = p[DT]
    hm = 0.5 * dt / p[MASS]
    hi = 0.5 * dt / p[INERTIA]
    v2 = 0.0
    for d in range(3):
        for _ in range(kicks):
            v[d, g] += hm * f[d, g]
            w[d, g] += hi * t[d, g]
        if drift != 0:
            x[d, g] += dt * v[d, g]
        v2 += v[d, g] * v[d, g]
    if drift != 0:
        cuda.atomic.max(v2max, 0, v2)


@cuda.jit
def _carry_history(old_nbr, old_count, old_springs, nbr, count, springs):
    """History onto a new list from the old one, by partner (both sorted per grain)."""
    g = cuda.grid(1)
    if g >= count.shape[0]:
        return
    p = 0
    pe = old_count[g]
    for k in range(count[g]):
        j = nbr[k, g]
        while p < pe and old_nbr[p, g] < j:
            p += 1
        if p < pe and old_nbr[p, g] == j:
            for c in range(N_SPRING):
                springs[c, k, g] = old_springs[c, p, g]
        else:
            for c in range(N_SPRING):
                springs[c, k, g] = 0.0


# --- host side ---

@njit(cache=True)
def full_rows(start, index, n, offset, cap, nbr, count):
    """A run's half list (CSR, i < j) as full rows: grain i's partners ascending, below i then
    above, written as global indices (+offset) into nbr[k, offset + i] up to `cap` per grain.
    Returns the largest number of partners of a grain (more than cap: rows incomplete)."""
    c = np.zeros(n, dtype=np.int64)
    for i in range(n):  # partners below: ascending i, since i runs up
        for q in range(start[i], start[i + 1]):
            j = index[q]
            if c[j] < cap:
                nbr[c[j], offset + j] = offset + i
            c[j] += 1
    for i in range(n):
        for q in range(start[i], start[i + 1]):
            if c[i] < cap:
                nbr[c[i], offset + i] = offset + index[q]
            c[i] += 1
    most = 0
    for i in range(n):
        count[offset + i] = min(c[i], cap)
        most = max(most, c[i])
    return most


class BatchSimulation:
    """Runs of one time step, integrated side by side on the GPU. Each run is given as
    (material, x, v, w or None), SI arrays of shape (N_r, 3), like kernel.integrate.Simulation;
    all advance together by `run(nsteps)`. A run that fails (non-finite state, overlap beyond
    its bound) drops out with its reason in `failed`; `drop(r)` takes a finished one out."""

    def __init__(self, runs, dt=50e-12, skin=1e-7, drag_time=0.0, max_overlap_fraction=0.1):
        from dustcollide.kernel.integrate import check_time_step
        self.n_runs = len(runs)
        if self.n_runs == 0:
            raise ValueError("BatchSimulation: expected at least one run")
        sizes = [len(np.asarray(r[1]).reshape(-1, 3)) for r in runs]
        self.offset = np.zeros(self.n_runs + 1, dtype=np.int64)
        np.cumsum(sizes, out=self.offset[1:])
        self.dt, self.skin = dt, skin
        P = np.zeros((self.n_runs, N_PARAMS))
        for k, (material, *_rest) in enumerate(runs):
            check_time_step(material, dt)
            P[k] = pack_parameters(material, dt, drag_time, max_overlap_fraction)
        self.materials = [r[0] for r in runs]
        self.P = P
        n = int(self.offset[-1])
        x = np.empty((3, n))
        v = np.empty((3, n))
        w = np.zeros((3, n))
        for k, (material, xr, vr, *wr) in enumerate(runs):
            sl = slice(self.offset[k], self.offset[k + 1])
            x[:, sl] = np.asarray(xr, dtype=np.float64).reshape(-1, 3).T
            v[:, sl] = np.asarray(vr, dtype=np.float64).reshape(-1, 3).T
            if wr and wr[0] is not None:
                w[:, sl] = np.asarray(wr[0], dtype=np.float64).reshape(-1, 3).T
        self.run_of = cuda.to_device(np.repeat(np.arange(self.n_runs, dtype=np.int32), sizes))
        self.x, self.v, self.w = cuda.to_device(x), cuda.to_device(v), cuda.to_device(w)
        self.f = cuda.to_device(np.zeros((3, n)))
        self.t = cuda.to_device(np.zeros((3, n)))
        self.d_P = cuda.to_device(P)
        self.active_host = np.ones(self.n_runs, dtype=np.int32)
        self.active = cuda.to_device(self.active_host)
        self.maxdelta = cuda.to_device(np.zeros(self.n_runs))
        self.v2max = cuda.to_device(np.zeros(1))
        self.steps = np.zeros(self.n_runs, dtype=np.int64)
        self.max_overlap = np.zeros(self.n_runs)
        self.failed: dict[int, NumericalFailure] = {}  # run -> why it dropped out
        self.travel = 0.0
        self.rebuilds = 0
        self.cap = 0
        self.nbr = self.count = self.springs = self.touch = None
        self._cache = {}
        self.preloaded: dict[int, str] = {}  # run -> checkpoint loaded by load_checkpoints
        self._rebuild(carry=False)
        self._forces(update=0)  # as LAMMPS does, before the first step

    @property
    def n(self) -> int:
        return int(self.offset[-1])

    def _grid(self, n=None):
        return (max(1, -(-(self.n if n is None else n) // THREADS)), THREADS)

    def _rebuild(self, carry=True):
        x = self._host("x")
        self._cache = {}
        n = self.n
        # capacity: the most partners any grain has, rounded up to a multiple of 4
        halves = []
        most = 0
        for r in range(self.n_runs):
            a, b = self.offset[r], self.offset[r + 1]
            if not self.active_host[r]:  # a run out of the batch keeps no list
                halves.append((np.zeros(b - a + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)))
                continue
            cutoff = 2.0 * self.P[r, R] + self.skin
            start, index = build_neighbors(np.ascontiguousarray(x[:, a:b].T), cutoff)
            halves.append((start, index))
            deg = np.diff(start) + np.bincount(index, minlength=b - a)
            most = max(most, int(deg.max()) if len(deg) else 0)
        cap = max(4, -(-most // 4) * 4)
        nbr = np.zeros((cap, n), dtype=np.int32)
        count = np.zeros(n, dtype=np.int32)
        for r, (start, index) in enumerate(halves):
            full_rows(start, index, self.offset[r + 1] - self.offset[r], self.offset[r], cap, nbr, count)
        d_nbr, d_count = cuda.to_device(nbr), cuda.to_device(count)
        # the history of every slot in use is written by _carry_history (zero where it is new);
        # slots beyond a grain's count are never read
        springs = cuda.device_array((N_SPRING, cap, n))
        if carry and self.nbr is not None:
            _carry_history[self._grid()](self.nbr, self.count, self.springs, d_nbr, d_count, springs)
        else:
            none = cuda.to_device(np.zeros(n, dtype=np.int32))
            _carry_history[self._grid()](d_nbr, none, springs, d_nbr, d_count, springs)
        self.nbr, self.count, self.springs, self.cap = d_nbr, d_count, springs, cap
        self.touch = cuda.device_array((cap, n), dtype=np.uint8)  # set by every force evaluation
        self.travel = 0.0
        self.rebuilds += 1

    def _forces(self, update=1):
        self._cache = {}
        _forces[self._grid()](self.x, self.v, self.w, self.d_P, self.run_of, self.active, self.nbr,
                              self.count, self.springs, self.touch, self.f, self.t, self.maxdelta,
                              np.int64(update))

    def _kick(self, kicks, drift):
        self._cache = {}
        _kick_drift[self._grid()](self.x, self.v, self.w, self.f, self.t, self.d_P, self.run_of,
                                  self.active, np.int64(kicks), np.int64(drift), self.v2max)

    def _host(self, name):
        """A host copy of device array `name`, kept until the state changes (one copy serves
        every run's view of the same moment)."""
        if name not in self._cache:
            self._cache[name] = getattr(self, name).copy_to_host()
        return self._cache[name]

    def _set_active(self):
        self.active = cuda.to_device(self.active_host)

    def drop(self, r: int) -> None:
        """Take run r out: the others go on, its state stays as it is."""
        self.active_host[r] = 0
        self._set_active()

    def run(self, nsteps: int) -> None:
        """Advance every active run nsteps steps (velocity Verlet as kernel/integrate.advance)."""
        if int(nsteps) <= 0:
            return
        half_skin = 0.5 * self.skin
        for s in range(int(nsteps)):
            if not self.active_host.any():
                return
            self.v2max.copy_to_device(np.zeros(1))
            self._kick(1 if s == 0 else 2, 1)
            self.travel += math.sqrt(self.v2max.copy_to_host()[0]) * self.dt
            if self.travel > half_skin:
                x = self._host("x")
                for r in np.flatnonzero(self.active_host):
                    if not np.isfinite(x[:, self.offset[r]:self.offset[r + 1]]).all():
                        self._fail(r, "non-finite grain positions", self.steps[r] + 1)
                if self.active_host.any():
                    self._rebuild()
            self.maxdelta.copy_to_device(np.zeros(self.n_runs))
            self._forces()
            md = self.maxdelta.copy_to_host()
            live = np.flatnonzero(self.active_host)
            self.steps[live] += 1
            self.max_overlap[live] = np.maximum(self.max_overlap[live], md[live])
            for r in live:
                if md[r] > self.P[r, DELTA_MAX]:
                    self._fail(r, f"overlap {md[r]:.3g} m exceeds the safe bound "
                                  f"{self.P[r, DELTA_MAX]:.3g} m", self.steps[r])
        self._kick(1, 0)
        for r in np.flatnonzero(self.active_host):
            if not all(np.isfinite(self.array(a, r)).all() for a in ("x", "v", "w")):
                self._fail(r, "non-finite grain state", self.steps[r])

    def _fail(self, r, reason, step):
        self.failed[int(r)] = NumericalFailure(reason, int(step))
        self.drop(r)

    # --- one run's view, in the CPU kernel's (N, 3) layout ---
    def array(self, name, r):
        """Run r's `name` ("x", "v", "w", "f" or "t") as an (N_r, 3) host array."""
        return np.ascontiguousarray(self._host(name)[:, self.offset[r]:self.offset[r + 1]].T)

    def state(self, r):
        """(x, v, w, f, t) of run r as (N_r, 3) host arrays."""
        return tuple(self.array(a, r) for a in ("x", "v", "w", "f", "t"))

    def time(self, r) -> float:
        return self.steps[r] * self.dt

    def kinetic_energy(self, r) -> float:
        return kinetic_energy(self.materials[r], self.array("v", r), self.array("w", r))

    def contact_pairs(self, r, history=True):
        """(i, j) of run r's touching contacts, i < j (local indices), as of the last force
        evaluation, and with history their history (from i's entry, the CPU kernel's view)."""
        a, b = self.offset[r], self.offset[r + 1]
        nbr = self._host("nbr")[:, a:b]
        used = np.arange(self.cap)[:, None] < self._host("count")[None, a:b]
        touch = self._host("touch")[:, a:b].astype(bool) & used
        k, g = np.nonzero(touch & (nbr > np.arange(a, b)[None, :]))
        order = np.lexsort((nbr[k, g], g))
        k, g = k[order], g[order]
        i, j = g.astype(np.int64), (nbr[k, g] - a).astype(np.int64)
        if not history:
            return i, j
        return i, j, self._host("springs")[:, k, a + g].T.copy()

    def save_checkpoint(self, r, path) -> None:
        """Run r's state in the CPU kernel's checkpoint format (Simulation.load_checkpoint)."""
        x, v, w, f, t = self.state(r)
        i, j, s = self.contact_pairs(r)
        save_checkpoint(path, x=x, v=v, w=w, f=f, t=t, step=self.steps[r], max_overlap=self.max_overlap[r],
                        contact_i=i, contact_j=j, springs=s)

    def load_checkpoint(self, r, path) -> None:
        """Run r's state from a checkpoint of either kernel (Simulation.save_checkpoint format)."""
        self.load_checkpoints({r: path})

    def load_checkpoints(self, paths: dict) -> None:
        """Several runs' states ({run: checkpoint path}) with one neighbour rebuild for all."""
        saved = {}
        for r, path in paths.items():
            saved[r] = load_checkpoint(path, self.offset[r + 1] - self.offset[r])
            self.steps[r], self.max_overlap[r] = saved[r]["step"], saved[r]["max_overlap"]
        for name in ("x", "v", "w", "f", "t"):
            host = self._host(name).copy()
            for r, z in saved.items():
                host[:, self.offset[r]:self.offset[r + 1]] = z[name].T
            getattr(self, name).copy_to_device(host)
        self._cache = {}
        self._rebuild(carry=True)
        # each saved pair's history onto both of its entries (the mirror onto j's), found by the
        # key grain × n + partner, ascending over the lists as they are sorted
        n, cap = self.n, self.cap
        nbr, count = self._host("nbr"), self._host("count")
        used = np.arange(cap)[:, None] < count[None, :]
        g_of, k_of = np.nonzero(used.T)  # by grain, then slot: keys ascending
        keys = g_of.astype(np.int64) * n + nbr[k_of, g_of]
        springs = self._host("springs").copy()
        sign = np.array(_SIGN)
        for r, z in saved.items():
            a, b = self.offset[r], self.offset[r + 1]
            springs[:, :, a:b] = 0.0
            i, j, hist = z["contact_i"].astype(np.int64) + a, z["contact_j"].astype(np.int64) + a, z["springs"]
            for g, partner, h in ((i, j, hist), (j, i, hist * sign)):
                at = np.searchsorted(keys, g * n + partner)
                ok = (at < len(keys)) & (keys[np.minimum(at, len(keys) - 1)] == g * n + partner)
                springs[:, k_of[at[ok]], g[ok]] = h[ok].T
        self.springs.copy_to_device(springs)
        # which pairs touch (scratch forces: the saved f, t are the ones to integrate with)
        f, t = self._host("f"), self._host("t")
        self._forces(update=0)
        self.f.copy_to_device(f)
        self.t.copy_to_device(t)


class BatchRun:
    """Run r of a batch seen as one kernel.integrate.Simulation is (what campaign.worker reads)."""

    def __init__(self, batch: BatchSimulation, r: int):
        self.batch, self.r = batch, r

    @property
    def n(self):
        return int(self.batch.offset[self.r + 1] - self.batch.offset[self.r])

    @property
    def step(self):
        return int(self.batch.steps[self.r])

    @property
    def time(self):
        return self.batch.time(self.r)

    @property
    def x(self):
        return self.batch.array("x", self.r)

    @property
    def v(self):
        return self.batch.array("v", self.r)

    @property
    def max_overlap(self):
        return float(self.batch.max_overlap[self.r])

    def contact_pairs(self):
        return self.batch.contact_pairs(self.r, history=False)

    def kinetic_energy(self):
        return self.batch.kinetic_energy(self.r)

    def save_checkpoint(self, path):
        self.batch.save_checkpoint(self.r, path)

    def load_checkpoint(self, path):
        if self.batch.preloaded.get(self.r) == os.fspath(path):  # run_batch loaded it with the others
            return
        self.batch.load_checkpoint(self.r, path)

    def run(self, nsteps):
        """Advance the whole batch (for a batch of this one run: the run); a failure of this run
        raises as the CPU kernel's does."""
        self.batch.run(nsteps)
        if self.r in self.batch.failed:
            raise self.batch.failed[self.r]
