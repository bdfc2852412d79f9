"""Load a YAML campaign spec and expand it into run specs with content-hashed keys."""
from __future__ import annotations

import json
import re
import types
import typing
from pathlib import Path

import yaml
from pydantic import BaseModel, ValidationError

from dustcollide.campaign.errors import UserError
from dustcollide.schemas.versions import KERNEL_VERSION
from dustcollide.schemas.campaign import CampaignSpec, RunSpec, SearchVelocities, sha256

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


_UNION_TAGS = {"str", "float", "int", "bool", "dict", "list", "tuple", "none", "velocity-list",
               "velocity-search"}
# a message that starts with a field path ("run.dt=5e-09 s: ...", "aspect_ratio: required ...")
_MSG_PATH = re.compile(r"^([A-Za-z_]\w*(?:\.\w+)*)(?:=(.*?))?: (.*)$", re.S)


def _is_union_tag(part) -> bool:
    return isinstance(part, str) and (part in _UNION_TAGS or part.startswith(("function-", "Geometry", "constrained-", "SearchVelocities"))
                                      or "[" in part)


def _fields_at(model, loc) -> list[str] | None:
    """Field names of the model reached by following loc from `model` (None if not a model)."""
    tp = model
    for part in loc:
        tp = _unwrap(tp, part)
        if tp is None:
            return None
    tp = _unwrap(tp, None)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    return None


def _unwrap(tp, part):
    """The type one step into tp: a model's field (part: str) or a container's item (part: int)."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            tp = (models or args)[0]
        elif isinstance(part, int) and origin in (list, tuple):
            tp = typing.get_args(tp)[0]
            part = None
        elif isinstance(part, str) and isinstance(tp, type) and issubclass(tp, BaseModel):
            field = tp.model_fields.get(part)
            if field is None:
                return None
            tp, part = field.annotation, None
        else:
            return tp if part is None else None


def _got(value) -> str:
    if isinstance(value, (int, float, str, bool)) or value is None:
        text = repr(value)
        return f" (got {text[:40]}{'...' if len(text) > 40 else ''})"
    return ""


class SpecLoader(yaml.SafeLoader):
    """YAML as a spec is read: a repeated key is an error (not the last one silently winning), and
    1e-9 is a float as in YAML 1.2 (PyYAML's YAML 1.1 wants 1.0e-9 and would read a string)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, (str, int, float, bool)) and key is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"a mapping key must be a plain name, got a {type(key).__name__}",
                    key_node.start_mark)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"the key {key!r} appears twice in one mapping (also on line "
                    f"{seen[key] + 1}); expected each key once", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


SpecLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def format_validation_error(err: ValidationError, source: str, root=None, model=CampaignSpec) -> str:
    """One line: `FILE[:LINE]: dotted.field.path: what was expected`, for the first error; an
    unknown field (a likely typo, which may cause the other errors) is named first."""
    e = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")[0]
    loc = [p for p in e["loc"] if not _is_union_tag(p)]
    msg = e["msg"].removeprefix("Value error, ")
    got = ""
    if e["type"] == "extra_forbidden":
        fields = _fields_at(model, loc[:-1])
        import difflib
        close = difflib.get_close_matches(str(loc[-1]), fields, n=1) if loc and fields else []
        msg = ("unknown field" + (f"; expected one of {', '.join(fields)}" if fields else "")
               + (f" (did you mean {close[0]!r}?)" if close else ""))
    elif e["type"] == "value_error":
        m = _MSG_PATH.match(msg)
        if m:  # the validator named the field: extend the location by it
            path = m.group(1).split(".")
            if loc and path[0] == str(loc[-1]):
                path = path[1:]
            loc += [int(p) if p.isdigit() else p for p in path]
            msg = m.group(3)
            if m.group(2) is not None:
                got = f" (got {m.group(2)})"
    else:
        got = _got(e.get("input"))
    field = ".".join(str(p) for p in loc) or "(top level)"
    where = source
    line = _line_of(root, loc) if root is not None else None
    if line:
        where += f":{line}"
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return " ".join(f"{where}: {field}: {msg}{got}{more}".split("\n"))


def load_spec(path, rename: str | None = None) -> CampaignSpec:
    """The validated spec of a YAML file; with rename, stored under that campaign name (--as)."""
    p = Path(path)
    if not p.is_file():
        what = "is a folder" if p.is_dir() else "no such spec file"
        raise UserError(f"{p}: {what} (expected a YAML campaign spec)")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{p}: cannot read the spec file ({exc}); expected a YAML campaign spec") from None
    try:
        root = yaml.compose(text, Loader=SpecLoader)
        data = yaml.load(text, Loader=SpecLoader)
    except RecursionError:
        raise UserError(f"{p}: invalid YAML: nested too deeply; expected a campaign spec") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}" if mark else str(p)
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise UserError(f"{where}: invalid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise UserError(f"{p}: (top level): expected a mapping of campaign fields (name, geometries, "
                        f"velocities, ...), got {type(data).__name__ if data is not None else 'an empty document'}")
    if rename is not None:
        data = {**data, "name": rename}
    try:
        return CampaignSpec.model_validate(data)
    except ValidationError as err:
        if rename is not None and err.errors()[0]["loc"] == ("name",):
            raise UserError(f"--as {rename!r}: expected a campaign name of letters, digits, '_', "
                            f"'.' and '-'") from None
        raise UserError(format_validation_error(err, str(p), root)) from None


def derived_seed(base: int, replica: int, slot: int) -> int:
    """Independent, reproducible seed per (replica, aggregate slot)."""
    return int(sha256(f"{base}/{replica}/{slot}")[:8], 16)


def group_label(geometry: str, sweep: dict) -> str:
    """A curve's name in text and figures: its geometry and swept values ("sph-sph, n_grains = 300")."""
    return geometry + "".join(f", {k.split('.')[-1]} = {v:g}" if isinstance(v, (int, float))
                              and not isinstance(v, bool) else f", {k.split('.')[-1]} = {v}"
                              for k, v in (sweep or {}).items())


def group_key(sweep: dict, geometry: str) -> str:
    """The group a run belongs to: its sweep point and geometry (one growth-ratio curve)."""
    return json.dumps({"sweep": sweep, "geometry": geometry}, sort_keys=True)


def expand(spec: CampaignSpec, searched: dict | None = None) -> list[RunSpec]:
    """The runs of a spec: sweep points × geometries × velocities × replicas. With a velocity
    search, `searched` gives the velocities of each group (group_key) so far; a group not in it
    (or searched None) has the search's first round."""
    initial = None
    if isinstance(spec.velocities, SearchVelocities):
        from dustcollide.campaign.search import initial_velocities
        initial = initial_velocities(spec.velocities.search)
    runs = []
    # Replica outermost: a campaign cut short still covers every (geometry, velocity) point.
    for replica in range(spec.replicas):
        for point in spec.sweep_points():
            material, n_default, phi_default = spec.point_settings(point)
            for geometry in spec.geometries:
                aggs = geometry.aggregates
                n_grains = tuple(a.n_grains or n_default for a in aggs)
                velocities = (spec.velocities if initial is None else
                              (searched or {}).get(group_key(point, geometry.slug), initial))
                for velocity in velocities:
                    runs.append(RunSpec(
                        campaign=spec.name, geometry=geometry, velocity=velocity, replica=replica,
                        seeds=tuple(derived_seed(spec.aggregates.seed, replica, k) for k in range(2)),
                        n_grains=n_grains,
                        filling_factors=tuple(a.filling_factor or phi_default for a in aggs),
                        material=material, relaxation=spec.relaxation,
                        run=spec.run.for_size(max(n_grains)), analysis=spec.analysis,
                        kernel_version=KERNEL_VERSION, sweep=point))
    seen: dict = {}
    for r in runs:
        other = seen.setdefault(r.key, r)
        if other is not r:
            raise UserError(f"sweep points {other.sweep} and {r.sweep} give the same runs "
                            f"({r.geometry.slug}, {r.velocity:g} m/s): expected sweep values that "
                            f"differ after conversion and a swept field the geometry does not fix")
    return runs
