"""dustcollide: collisions of adhesive dust aggregates, grain by grain.

The repository root is this package: `dustcollide.kernel` (numba numerics), `dustcollide.schemas`
(the pydantic vocabulary) and `dustcollide.campaign` (CLI, API, planning, database, scheduling).

The Python API (docs/api.md), over the same code as the command line:

    import dustcollide
    study = dustcollide.open("dustcollide.sqlite")     # read-only
    study.critical_velocities()                        # v_fu, v_gr per curve, as `report --json`
    dustcollide.run_campaign("campaigns/smoke.yaml", db="study.sqlite", workers=2)
"""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("dustcollide")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

from dustcollide.campaign.api import (Study, StudyRun, curve_critical_velocities,  # noqa: E402
                                      material, open, pair, plan_campaign, query, reanalyse_campaign,
                                      resume_campaigns, run_campaign, status_document)
from dustcollide.campaign.errors import UserError  # noqa: E402

__all__ = ["open", "Study", "StudyRun", "plan_campaign", "run_campaign", "resume_campaigns",
           "status_document", "reanalyse_campaign", "query", "material", "pair", "curve_critical_velocities",
           "UserError", "__version__"]
