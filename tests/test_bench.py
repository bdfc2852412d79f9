"""The benchmarks' bookkeeping (their speed is measured by `dustcollide bench`, never here)."""
import numpy as np

from kernel.bench import bench_through_collision, collision_state
from schemas.material import Material


def test_through_collision_follows_the_fragments_as_they_spread():
    res = bench_through_collision(n_grains=20, velocity=15.0, duration=4e-6, segments=4)
    rows = res["segments"]
    assert len(rows) == 4 and res["grains"] == 40
    assert np.allclose([r["time_s"] for r in rows], np.arange(1, 5) * 1e-6, rtol=1e-9)
    spread = [r["spread_m"] for r in rows]
    # the aggregates start ~2 R apart and fly apart at up to 7.5 m/s each after the collision
    x, _ = collision_state(20, 1, Material(), 15.0)
    r0 = np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).max())
    assert r0 < spread[-1] < r0 + 4e-6 * 15.0
    assert all(r["grain_steps_per_s"] > 0 for r in rows)
    assert res["flatness"] == min(r["grain_steps_per_s"] for r in rows) / max(
        r["grain_steps_per_s"] for r in rows)
