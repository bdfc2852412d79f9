"""Load a YAML campaign spec and expand it into run specs with content-hashed keys."""
from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import ValidationError

from campaign.errors import UserError
from kernel import KERNEL_VERSION
from schemas.campaign import CampaignSpec, RunSpec, sha256

# assumed kernel throughput for cost estimates (grain-steps per core-second; see docs/performance.md)
ASSUMED_GRAIN_STEPS_PER_S = 1.0e7


def _line_of(node, loc) -> int | None:
    """Line (1-based) of the YAML node at a pydantic error location, as deep as it resolves."""
    line = node.start_mark.line + 1 if node is not None else None
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = next((v for k, v in node.value if k.value == part), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            nxt = node.value[part]
        else:
            nxt = None
        if nxt is None:
            break
        node = nxt
        line = node.start_mark.line + 1
    return line


def format_validation_error(err: ValidationError, source: str, root=None) -> str:
    e = err.errors()[0]
    loc = tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith(("function-", "str", "Geometry"))))
    field = ".".join(str(p) for p in loc) or "(top level)"
    msg = e["msg"].removeprefix("Value error, ")
    where = source
    line = _line_of(root, loc) if root is not None else None
    if line:
        where += f":{line}"
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{where}: {field}: {msg}{more}"


def load_spec(path) -> CampaignSpec:
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such spec file (expected a YAML campaign spec)")
    text = p.read_text()
    try:
        root = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}" if mark else str(p)
        raise UserError(f"{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(data, dict):
        raise UserError(f"{p}: expected a mapping of campaign fields at the top level")
    try:
        return CampaignSpec.model_validate(data)
    except ValidationError as err:
        raise UserError(format_validation_error(err, str(p), root)) from None


def derived_seed(base: int, replica: int, slot: int) -> int:
    """Independent, reproducible seed per (replica, aggregate slot)."""
    return int(sha256(f"{base}/{replica}/{slot}")[:8], 16)


def expand(spec: CampaignSpec) -> list[RunSpec]:
    material = spec.material.material()
    runs = []
    for geometry in spec.geometries:
        for velocity in spec.velocities:
            for replica in range(spec.replicas):
                aggs = geometry.aggregates
                runs.append(RunSpec(
                    campaign=spec.name, geometry=geometry, velocity=velocity, replica=replica,
                    seeds=tuple(derived_seed(spec.aggregates.seed, replica, k) for k in range(2)),
                    n_grains=tuple(a.n_grains or spec.aggregates.n_grains for a in aggs),
                    filling_factors=tuple(a.filling_factor or spec.aggregates.filling_factor for a in aggs),
                    material=material, relaxation=spec.relaxation, run=spec.run,
                    analysis=spec.analysis, kernel_version=KERNEL_VERSION))
    return runs
