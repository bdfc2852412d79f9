"""The batched CUDA kernel against the CPU kernel (docs/performance.md, the GPU path).

Run by tests/test_gpu.py in a subprocess: under numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1)
the arithmetic is the CPU's IEEE arithmetic without FMA contraction, so the GPU path must give
the CPU kernel's numbers bit for bit; on a card (DUSTCOLLIDE_GPU_TESTS=1) NVVM contracts
multiply-adds, so there the agreement is to a tolerance.
"""
import numpy as np
import pytest

from numba import cuda

from conftest import lattice_cluster, two_cluster_collision
from dustcollide.kernel.fragments import fragment_labels
from dustcollide.kernel.gpu import BatchSimulation, simulator
from dustcollide.kernel.integrate import Simulation
from dustcollide.schemas import Material

pytestmark = pytest.mark.skipif(not cuda.is_available(), reason="no CUDA device or simulator")
EXACT = simulator()
MAT = Material()


def same(a, b, rtol):
    """Bit-identical under the simulator; on a card within rtol of the largest magnitude."""
    a, b = np.asarray(a), np.asarray(b)
    if EXACT:
        assert np.array_equal(a, b), np.abs(a - b).max()
    else:
        scale = max(np.abs(b).max(), 1e-300)
        assert np.abs(a - b).max() <= rtol * scale


def stirred_cluster(seed=3, k=3):
    """A lattice cluster squeezed a little, with random velocities and spins: every contact
    loads its normal, sliding, rolling and twisting modes."""
    rng = np.random.default_rng(seed)
    x = lattice_cluster(MAT, k) * 0.995 + rng.normal(scale=3e-9, size=(k**3, 3))
    return x, rng.normal(scale=0.5, size=x.shape), rng.normal(scale=3e5, size=x.shape)


def test_forces_and_steps_equal_the_cpu_kernel():
    x, v, w = stirred_cluster()
    cpu = Simulation(MAT, x, v, w)
    gpu = BatchSimulation([(MAT, x, v, w)])
    xg, vg, wg, fg, tg = gpu.state(0)
    assert np.abs(cpu.f).max() > 0 and np.abs(cpu.t).max() > 0
    same(fg, cpu.f, 1e-12)
    same(tg, cpu.t, 1e-12)
    cpu.run(40)
    gpu.run(40)
    for a, b in zip(gpu.state(0), (cpu.x, cpu.v, cpu.w, cpu.f, cpu.t)):
        same(a, b, 1e-12)
    i, j, s = gpu.contact_pairs(0)
    ci, cj = cpu.contact_pairs()
    assert np.array_equal(i, ci) and np.array_equal(j, cj) and len(i) > 20
    same(s, cpu.springs[cpu.touch.astype(bool)], 1e-9)
    assert np.abs(s[:, :3]).max() > 0 and np.abs(s[:, 3:6]).max() > 0 and np.abs(s[:, 6]).max() > 0


def test_short_collision_equals_the_cpu_kernel():
    x, v = two_cluster_collision(MAT, k=3, velocity=10.0)
    cpu = Simulation(MAT, x, v)
    gpu = BatchSimulation([(MAT, x, v, None)])
    cpu.run(150)
    gpu.run(150)
    assert gpu.steps[0] == 150
    assert gpu.kinetic_energy(0) == pytest.approx(cpu.kinetic_energy(), rel=1e-9)
    if EXACT:
        assert gpu.kinetic_energy(0) == cpu.kinetic_energy()
    xg = gpu.state(0)[0]
    for labels in (fragment_labels(xg, 2 * MAT.radius), fragment_labels(cpu.x, 2 * MAT.radius)):
        sizes = np.bincount(labels)
        assert sizes.max() >= 27  # the clusters met
    a, b = (np.bincount(fragment_labels(y, 2 * MAT.radius)) for y in (xg, cpu.x))
    assert (a.max(), len(a), int((a == 1).sum())) == (b.max(), len(b), int((b == 1).sum()))


def test_a_run_does_not_depend_on_its_batch():
    """Run A alone, and beside a faster collision (which forces more neighbour rebuilds) and a
    run of another material that drops out half-way: A's state is the same, bit for bit."""
    xa, va = two_cluster_collision(MAT, k=3, velocity=5.0)
    xb, vb = two_cluster_collision(MAT, k=2, velocity=40.0)
    other = Material(normal_damping=55.6)
    xc, vc, wc = stirred_cluster(seed=5, k=2)
    alone = BatchSimulation([(MAT, xa, va, None)])
    batch = BatchSimulation([(MAT, xb, vb, None), (MAT, xa, va, None), (other, xc, vc, wc)])
    alone.run(60)
    batch.run(30)
    batch.drop(2)
    batch.run(30)
    assert batch.steps.tolist() == [60, 60, 30] and batch.rebuilds > alone.rebuilds
    for a, b in zip(batch.state(1), alone.state(0)):
        assert np.array_equal(a, b)
    assert all(np.array_equal(a, b) for a, b in zip(batch.contact_pairs(1), alone.contact_pairs(0)))


def test_checkpoints_move_between_the_kernels(tmp_path):
    """CPU 20 steps -> GPU 20 more, and GPU 20 -> CPU 20 more, both equal CPU 40 straight."""
    x, v, w = stirred_cluster(seed=7)
    ref = Simulation(MAT, x, v, w)
    ref.run(40)
    cpu = Simulation(MAT, x, v, w)
    cpu.run(20)
    cpu.save_checkpoint(tmp_path / "cpu.npz")
    gpu = BatchSimulation([(MAT, x, v, w)])
    gpu.load_checkpoint(0, tmp_path / "cpu.npz")
    gpu.run(20)
    assert gpu.steps[0] == 40
    for a, b in zip(gpu.state(0), (ref.x, ref.v, ref.w, ref.f, ref.t)):
        same(a, b, 1e-12)
    gpu2 = BatchSimulation([(MAT, x, v, w)])
    gpu2.run(20)
    gpu2.save_checkpoint(0, tmp_path / "gpu.npz")
    back = Simulation(MAT, x, v, w)
    back.load_checkpoint(tmp_path / "gpu.npz")
    back.run(20)
    assert back.step == 40
    for a, b in zip((back.x, back.v, back.w, back.f, back.t), (ref.x, ref.v, ref.w, ref.f, ref.t)):
        same(a, b, 1e-12)


def test_pair_restitution_equals_the_cpu():
    from dustcollide.kernel.pair import grain_grain
    for v in (0.5, 3.0):
        a, b = grain_grain(MAT, v, device="cuda"), grain_grain(MAT, v)
        assert a.stuck == b.stuck
        assert a.restitution == pytest.approx(b.restitution, rel=1e-9, abs=1e-12)
        if EXACT:
            assert (a.restitution, a.contact_time) == (b.restitution, b.contact_time)


def test_a_failing_run_fails_alone_and_says_why():
    """Two grains at 300 m/s overlap beyond the safe bound within a few steps: that run drops
    out with the CPU kernel's reason, the run beside it goes on as if alone; pair raises."""
    from dustcollide.kernel.integrate import NumericalFailure
    from dustcollide.kernel.pair import grain_grain
    r = MAT.radius
    xf = np.array([[-r - 1e-10, 0.0, 0.0], [r + 1e-10, 0.0, 0.0]])
    vf = np.array([[150.0, 0.0, 0.0], [-150.0, 0.0, 0.0]])
    x, v, w = stirred_cluster(seed=11, k=2)
    batch = BatchSimulation([(MAT, xf, vf, None), (MAT, x, v, w)])
    alone = BatchSimulation([(MAT, x, v, w)])
    batch.run(30)
    alone.run(30)
    assert list(batch.failed) == [0] and "exceeds the safe bound" in str(batch.failed[0])
    with pytest.raises(NumericalFailure, match="exceeds the safe bound"):
        Simulation(MAT, xf, vf).run(30)
    assert all(np.array_equal(a, b) for a, b in zip(batch.state(1), alone.state(0)))
    for device in ("cuda", "cpu"):
        with pytest.raises(NumericalFailure, match="exceeds the safe bound"):
            grain_grain(MAT, 300.0, device=device)
