"""What a campaign's stored runs say, beyond their rows: the state of each velocity search, and the
speed of the finished runs that prices the next plan. Above db (storage) and plan (specs to runs),
so neither needs the other's queries."""
from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from dustcollide.campaign.db import Campaign, Outcome, Run, to_run
from dustcollide.campaign.plan import group_key
from dustcollide.campaign.search import replay
from dustcollide.schemas.campaign import CampaignSpec, SearchVelocities

# Kernel throughput for cost estimates, grain-steps per core-second: the range `dustcollide bench`
# measured on one core of the 2-core development VM ("Intel(R) Xeon(R) Processor") at commit
# f49bd40 (2026-12-12), 2,000 to 200,000 grains per aggregate, as its load swung (docs/performance.md).
MEASURED_GRAIN_STEPS_PER_S = (0.9e7, 1.6e7)


def cost_rates(engine, grains_per_run: float) -> tuple[tuple[float, float], str]:
    """(slowest, fastest) grain-steps/s to price runs of about grains_per_run grains, and where
    they come from: this database's finished runs of a similar size (0.5-2x) where it has some,
    else all of its finished runs, else the development machine's benchmark range."""
    with Session(engine) as s:
        rows = s.execute(select(Run.n_grains_1 + Run.n_grains_2, Run.grain_steps_per_s)
                         .where(Run.status == "done", Run.grain_steps_per_s > 0)).all()
    similar = [r for n, r in rows if 0.5 <= n / max(grains_per_run, 1) <= 2]
    for chosen, what in ((similar, "of a similar size"), ([r for _, r in rows], "of other sizes")):
        if chosen:
            return ((min(chosen), max(chosen)),
                    f"the slowest-fastest of this database's {len(chosen)} finished run(s) {what}")
    return (MEASURED_GRAIN_STEPS_PER_S,
            "the benchmark range of dustcollide's 2-core development machine (no run has finished "
            "in this database yet; a finished run prices the next plan by this machine's speed)")


def search_states(engine, spec: CampaignSpec, retry_limit: int = 3) -> dict:
    """For a campaign with a velocity search: {group_key: SearchState} for every sweep point ×
    geometry of the spec, replayed from the runs stored (dustcollide.campaign.search.replay): no
    search state is kept anywhere else. {} for a velocity list."""
    if not isinstance(spec.velocities, SearchVelocities):
        return {}
    planned: dict = {}
    with Session(engine) as s:
        rows = s.execute(select(Run.geometry, Run.sweep, Run.velocity, Run.status, Run.attempts,
                                Outcome.growth_ratio)
                         .join(Campaign).outerjoin(Outcome).where(Campaign.name == spec.name)).all()
    for geometry, sweep, velocity, status, attempts, n_gr in rows:
        g = planned.setdefault(group_key(sweep or {}, geometry), {})
        # a run is over when done, or failed with no attempt left (then it has no n_gr)
        over = status == "done" or (status == "failed" and not to_run(status, attempts, retry_limit))
        g.setdefault(velocity, []).append((over, n_gr if status == "done" else None))
    states = {}
    for point in spec.sweep_points():
        for geometry in spec.geometries:
            runs = planned.get(group_key(point, geometry.slug), {})
            results = {v: [x for _, x in vals if x is not None] for v, vals in runs.items()}
            complete = [v for v, vals in runs.items()
                        if len(vals) >= spec.replicas and all(over for over, _ in vals)]
            states[group_key(point, geometry.slug)] = replay(spec.velocities.search, runs, results, complete)
    return states


def searched_velocities(states: dict) -> dict:
    """{group_key: the velocities to have runs for}: every round so far, the next one included."""
    return {k: st.sampled for k, st in states.items()}
