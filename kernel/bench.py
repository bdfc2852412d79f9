"""Throughput benchmark: a head-on sphere–sphere collision, ours and (optionally) LAMMPS.

Two sphere aggregates of N grains each, filling factor Φ = 0.24 (R = (N/Φ)^(1/3) r), built by
random attachment at the equilibrium spacing 2r − δ_eq and NOT relaxed (construction already puts
every bond at δ_eq; relaxation would change nothing the timing cares about), placed with a 1 nm
surface gap and approaching at 10 m/s relative velocity (±5 m/s). The timed runs cover the
approach and first contact of the collision.

Method. compile_s is the first Simulation construction + run(1) on a tiny (2-grain) system of
the same types: numba compilation, or loading the on-disk cache. Then the 2N-grain Simulation is
built and stepped once (set-up, untimed), and `repeats` consecutive calls `sim.run(steps)` on the
SAME simulation (continuing in time) are timed with perf_counter. grain-steps/s = 2N·steps/s,
reported as median (headline), min and max over the repeats. Resident memory: VmRSS before the
big Simulation is built (after compilation) and after its first timed run; the increase over 2N.

peer="lammps" runs the same positions and velocities in LAMMPS (PyPI wheel, serial, one thread)
in the same process, set up after our first timed run (one untimed `run 1`); then each of our
repeats is followed by one `run steps pre no post no`, timed the same way. Alternating puts
both codes in the same swings of machine speed; `ratio_per_repeat` holds ours/LAMMPS per pair.
"""
from __future__ import annotations

import copy
import ctypes
import glob
import os
import statistics
import sys
import tempfile
import time

import numpy as np

from dustcollide.schemas.material import Material
from dustcollide.kernel.state import kinetic_energy

FILLING_FACTOR = 0.24
VELOCITY = 10.0   # m/s, relative
GAP = 1e-9        # m, smallest surface gap at the start
DT = 50e-12
SKIN = 1e-7

_AGGREGATES: dict = {}


def _rss_bytes(trim: bool = True) -> int:
    """VmRSS [bytes]; first hands freed heap back to the OS (malloc_trim), so that memory freed
    by the aggregate construction and reused by the Simulation does not hide its growth."""
    if trim:
        try:
            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("VmRSS not found in /proc/self/status")


def collision_state(n_grains: int, seed: int = 1, material: Material | None = None,
                    velocity: float = VELOCITY):
    """(x, v) of the benchmark collision, 2N grains; cached in memory per (N, seed, velocity)."""
    from dustcollide.kernel.aggregate import build_aggregate
    from dustcollide.kernel.collision import place_collision
    from dustcollide.schemas.geometry import Shape

    m = material or Material()
    key = (int(n_grains), int(seed), m.model_dump_json(), float(velocity))
    if key not in _AGGREGATES:
        semi = Shape(kind="sphere").semi_axes(n_grains, FILLING_FACTOR, m.radius)
        spacing = 2 * m.radius - m.equilibrium_overlap
        x1 = build_aggregate(semi, n_grains, m.radius, spacing, seed)
        x2 = build_aggregate(semi, n_grains, m.radius, spacing, seed + 1)
        x, v, _ = place_collision(x1, x2, (0, 0, 1), (0, 0, 1), velocity, m.radius, GAP, 0.0)
        _AGGREGATES[key] = (x, v)
    x, v = _AGGREGATES[key]
    return x.copy(), v.copy()


def _arrays(values):
    """The numpy arrays among values, those inside tuples included (Simulation.chunks)."""
    for a in values:
        if isinstance(a, np.ndarray):
            yield a
        elif isinstance(a, tuple):
            yield from _arrays(a)


def _stats(seconds, work):
    rates = [work / s for s in seconds]
    return statistics.median(rates), min(rates), max(rates)


def _load_lammps():
    """The lammps module with its MPI library (from the mpich wheel) loaded globally first."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "lammps" not in sys.modules:
        prefix = sys.prefix
        # real shared objects only (libmpi.so in the wheel is a tiny linker stub)
        cands = [p for p in glob.glob(os.path.join(prefix, "lib", "libmpi.so*"))
                 + glob.glob(os.path.join(prefix, "lib*", "**", "libmpi.so*"), recursive=True)
                 if os.path.isfile(p) and os.path.getsize(p) > 4096]
        errors = []
        for path in sorted(set(cands), key=len):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
                break
            except OSError as e:
                errors.append(f"{path}: {e}")
        try:
            import lammps  # noqa: F401
        except ImportError as e:
            raise RuntimeError(f"bench peer 'lammps': cannot import the lammps module ({e}); "
                               "install it with: pip install 'lammps[mpi]'"
                               + (f"; MPI load errors: {errors}" if errors else "")) from e
    import lammps
    try:
        lmp = lammps.lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
    except Exception as e:  # noqa: BLE001 - liblammps/libmpi load failures come in many types
        raise RuntimeError(f"bench peer 'lammps': the lammps module imports but liblammps does "
                           f"not start ({type(e).__name__}: {e}); is libmpi.so.12 loadable?") from e
    if not lmp.has_style("pair", "granular"):
        lmp.close()
        raise RuntimeError("bench peer 'lammps': this LAMMPS build lacks pair_style granular")
    return lmp


def _write_data(path, x, v, m: Material):
    n = len(x)
    diameter = 2 * m.radius
    density = m.mass / (4.0 / 3.0 * np.pi * m.radius**3)
    lo = x.min(axis=0) - 2 * m.radius
    hi = x.max(axis=0) + 2 * m.radius
    with open(path, "w") as fh:
        fh.write("dustcollide bench\n\n%d atoms\n1 atom types\n\n" % n)
        for d, ax in enumerate("xyz"):
            fh.write(f"{lo[d]:.17g} {hi[d]:.17g} {ax}lo {ax}hi\n")
        fh.write("\nAtoms # sphere\n\n")
        ids = np.arange(1, n + 1)
        atoms = np.column_stack([ids, np.ones(n), np.full(n, diameter), np.full(n, density), x])
        np.savetxt(fh, atoms, fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.17g"])
        fh.write("\nVelocities\n\n")
        vel = np.column_stack([ids, v, np.zeros((n, 3))])
        np.savetxt(fh, vel, fmt=["%d"] + ["%.17g"] * 6)


LAMMPS_PAIR = ("pair_coeff * * dmt 54.0e9 1.51106e16 0.17 0.025 damping viscoelastic "
               "tangential mindlin NULL 1.0 0.88 rolling sds 1.25664 9.617e-9 0.00421 "
               "twisting marshall")


class _LammpsPeer:
    """The benchmark system in LAMMPS, set up and stepped once (untimed); `run(steps)` times
    `run steps pre no post no`, so bench can alternate it with our runs."""

    def __init__(self, x, v, m: Material):
        self.m = m
        self.lmp = _load_lammps()
        try:
            with tempfile.TemporaryDirectory(prefix="dustcollide-bench-") as tmp:
                data = os.path.join(tmp, "grains.data")
                _write_data(data, x, v, m)
                for cmd in ["units si", "atom_style sphere", "atom_modify map array",
                            "boundary s s s", "comm_modify vel yes", f"read_data {data}",
                            "pair_style granular", LAMMPS_PAIR, "fix 1 all nve/sphere",
                            f"timestep {DT:g}", f"neighbor {SKIN:g} bin",
                            "neigh_modify delay 0 every 1 check yes", "thermo 0"]:
                    self.lmp.command(cmd)
            self.rss0 = _rss_bytes()
            self.lmp.command("run 1")  # set-up and first step, untimed
        except Exception:
            self.close()
            raise

    def close(self) -> None:
        self.lmp.close()

    def run(self, steps: int) -> float:
        t0 = time.perf_counter()
        self.lmp.command(f"run {steps} pre no post no")
        return time.perf_counter() - t0

    def finish(self):
        """(resident bytes added since before its set-up, kinetic energy, atoms); closes it."""
        try:
            rss = _rss_bytes() - self.rss0
            nlocal = self.lmp.extract_global("nlocal")
            vv = np.array(self.lmp.numpy.extract_atom("v")[:nlocal])
            ww = np.array(self.lmp.numpy.extract_atom("omega")[:nlocal])
            return rss, kinetic_energy(self.m, vv, ww), int(nlocal)
        finally:
            self.close()


def _warm_up(m: Material, threads: int) -> float:
    """Seconds to compile (or load from numba's cache) everything a run calls, a neighbour-list
    rebuild with its history transfer included, on a tiny system of the same array types."""
    from dustcollide.kernel.integrate import Simulation

    t0 = time.perf_counter()
    tiny = Simulation(m, np.array([[0.0, 0.0, 0.0], [2 * m.radius - m.equilibrium_overlap, 0, 0]]),
                      np.zeros((2, 3)), dt=DT, skin=SKIN, threads=threads)
    tiny.run(1)
    tiny._rebuild((tiny.start, tiny.index, tiny.springs))
    tiny.run(1)
    return time.perf_counter() - t0


def bench(n_grains=20000, steps=2000, threads=1, peer=None, repeats=3, seed=1) -> dict:
    """Grain-steps per second of the benchmark collision (see the module docstring)."""
    from dustcollide.kernel.integrate import Simulation

    n_grains, steps, repeats = int(n_grains), int(steps), int(repeats)
    if n_grains < 1 or steps < 1 or repeats < 1:
        raise ValueError(f"bench: n_grains={n_grains}, steps={steps}, repeats={repeats}: "
                         "expected positive integers")
    if peer not in (None, "lammps"):
        raise ValueError(f"bench: peer={peer!r}: expected None or 'lammps'")
    m = Material()
    x, v = collision_state(n_grains, seed, m)
    n = len(x)

    compile_s = _warm_up(m, threads)

    rss0 = _rss_bytes()
    t0 = time.perf_counter()
    sim = Simulation(m, x, v, dt=DT, skin=SKIN, threads=threads)
    sim.run(1)
    setup_s = time.perf_counter() - t0
    seconds, pseconds, peer_ = [], [], None
    try:
        for r in range(repeats):
            t0 = time.perf_counter()
            sim.run(steps)
            seconds.append(time.perf_counter() - t0)
            if r == 0:
                rss1 = _rss_bytes()  # ours alone (LAMMPS is set up after it)
                if peer == "lammps":
                    peer_ = _LammpsPeer(x, v, m)
            if peer_ is not None:  # alternate, so that both see the same swings of machine speed
                pseconds.append(peer_.run(steps))
    except BaseException:
        if peer_ is not None:
            peer_.close()
        raise
    arrays = sum(a.nbytes for a in _arrays(vars(sim).values()))
    med, lo, hi = _stats(seconds, n * steps)
    out = {
        "grains": n, "steps": steps, "repeats": repeats, "threads": int(threads),
        "timing": "consecutive runs of one simulation",
        "grain_steps_per_s": med, "grain_steps_per_s_min": lo, "grain_steps_per_s_max": hi,
        "seconds": seconds,
        "contacts": int(len(sim.contact_pairs()[0])),
        "rebuilds": int(sim.rebuilds),
        "kinetic_energy": sim.kinetic_energy(),
        "rss_bytes_per_grain": (rss1 - rss0) / n,
        "array_bytes_per_grain": arrays / n,
        "compile_s": compile_s, "setup_s": setup_s,
    }
    del sim
    if peer_ is not None:
        prss, pke, pn = peer_.finish()
        if pn != n:
            raise RuntimeError(f"bench peer 'lammps': holds {pn} atoms after the runs, expected {n} "
                               "(atoms lost)")
        pmed, plo, phi = _stats(pseconds, n * steps)
        out.update({"peer": "lammps", "peer_grain_steps_per_s": pmed, "peer_min": plo,
                    "peer_max": phi, "peer_seconds": pseconds, "ratio": med / pmed,
                    "ratio_per_repeat": [p / o for o, p in zip(seconds, pseconds)],
                    "peer_kinetic_energy": pke,
                    "peer_rss_bytes_per_grain_during_run": prss / n})
    return out


def bench_through_collision(n_grains=300, velocity=15.0, duration=100e-6, segments=10, threads=1,
                            seed=1, interleave=10) -> dict:
    """Throughput over a whole collision, segment by segment, from first contact until the
    fragments have spread (the neighbour search must stay O(N) however far grains fly).

    The benchmark collision at `velocity`, run for `duration` simulated seconds in `segments`
    equal parts, each timed; per segment: grain-steps/s, touching contacts, and the spread
    (the largest distance of a grain from the centre of mass). flatness = min/max rate.

    Each segment runs in `interleave` parts, and just before each part a reference run repeats
    as many steps from the state at first contact (a fresh copy each time: the same work every
    time), so that the reference follows only the machine's speed, which swings by ±30 %
    within seconds on a shared VM. normalised_rate = segment rate / reference rate over the
    same parts; normalised_flatness = min/max of it: the change of the work's cost with the
    machine's swings taken out.
    """
    from dustcollide.kernel.integrate import Simulation

    n_grains, segments = int(n_grains), int(segments)
    if n_grains < 1 or segments < 1 or not duration > 0 or not velocity > 0:
        raise ValueError(f"bench: n_grains={n_grains}, segments={segments}, duration={duration}, "
                         f"velocity={velocity}: expected positive values")
    m = Material()
    x, v = collision_state(n_grains, seed, m, velocity)
    n = len(x)
    compile_s = _warm_up(m, threads)
    sim = Simulation(m, x, v, dt=DT, skin=SKIN, threads=threads)
    sim.run(1)
    first_contact = copy.deepcopy(sim)
    steps = max(1, int(round(duration / DT / segments)))
    n_parts = max(1, min(int(interleave), steps))
    parts = np.diff(np.linspace(0, steps, n_parts + 1).round()).astype(int)
    rows = []
    for _ in range(segments):
        r0 = sim.rebuilds
        sec = ref_sec = 0.0
        for k in parts:
            ref = copy.deepcopy(first_contact)
            t0 = time.perf_counter()
            ref.run(k)
            ref_sec += time.perf_counter() - t0
            del ref
            t0 = time.perf_counter()
            sim.run(k)
            sec += time.perf_counter() - t0
        rate, ref_rate = n * steps / sec, n * steps / ref_sec
        spread = float(np.sqrt(((sim.x - sim.x.mean(axis=0)) ** 2).sum(axis=1).max()))
        rows.append({"time_s": sim.time, "grain_steps_per_s": rate,
                     "reference_grain_steps_per_s": ref_rate, "normalised_rate": rate / ref_rate,
                     "contacts": int(sim.touch.sum()), "rebuilds": sim.rebuilds - r0,
                     "spread_m": spread})
    rates = [r["grain_steps_per_s"] for r in rows]
    norm = [r["normalised_rate"] for r in rows]
    return {"grains": n, "velocity": float(velocity), "duration_s": steps * segments * DT,
            "threads": int(threads), "steps_per_segment": steps, "segments": rows,
            "compile_s": compile_s,
            "grain_steps_per_s": statistics.median(rates), "grain_steps_per_s_min": min(rates),
            "grain_steps_per_s_max": max(rates), "flatness": min(rates) / max(rates),
            "normalised_flatness": min(norm) / max(norm)}


def bench_gpu(n_grains=20000, steps=200, batch=1, repeats=3, seed=1) -> dict:
    """Grain-steps per second of `batch` copies of the benchmark collision side by side on the
    GPU (kernel/gpu.py), each of 2 × n_grains grains; device memory per grain from the arrays."""
    from dustcollide.kernel.gpu import BatchSimulation, device_name
    n_grains, steps, batch, repeats = int(n_grains), int(steps), int(batch), int(repeats)
    if min(n_grains, steps, batch, repeats) < 1:
        raise ValueError(f"bench: n_grains={n_grains}, steps={steps}, batch={batch}, "
                         f"repeats={repeats}: expected positive integers")
    m = Material()
    x, v = collision_state(n_grains, seed, m)
    t0 = time.perf_counter()
    sim = BatchSimulation([(m, x, v, None)] * batch, dt=DT, skin=SKIN)
    sim.run(1)  # compiles the kernels
    setup_s = time.perf_counter() - t0
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run(steps)
        seconds.append(time.perf_counter() - t0)
    n = sim.n
    device_bytes = sum(a.nbytes for a in (sim.x, sim.v, sim.w, sim.f, sim.t, sim.nbr, sim.count,
                                          sim.springs, sim.touch, sim.run_of))
    med, lo, hi = _stats(seconds, n * steps)
    return {"device": device_name(), "batch": batch, "grains": n, "grains_per_run": len(x),
            "steps": steps, "repeats": repeats, "timing": "consecutive runs of one batch",
            "grain_steps_per_s": med, "grain_steps_per_s_min": lo, "grain_steps_per_s_max": hi,
            "seconds": seconds, "rebuilds": int(sim.rebuilds), "neighbour_capacity": int(sim.cap),
            "device_bytes_per_grain": device_bytes / n, "setup_s": setup_s,
            "kinetic_energy_run_0": sim.kinetic_energy(0)}
