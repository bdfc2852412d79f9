"""The house rules that a change could break without any other test noticing: the floors
(schemas ← kernel ← campaign), no import circles, one owner for the run folder's file names, one
kinetic energy. Read from the sources with ast, every import included (those inside functions too)."""
import ast
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FLOORS = ("schemas", "kernel", "campaign")


def _modules():
    for floor in FLOORS:
        for f in sorted((ROOT / floor).glob("*.py")):
            name = f"dustcollide.{floor}" + ("" if f.stem == "__init__" else f".{f.stem}")
            yield name, f, ast.parse(f.read_text())


def _imports(name, tree):
    """Every dustcollide module a module imports, anywhere in it."""
    package = name if name.count(".") == 1 else name.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = package + ("." + base if base else "")
            if base.startswith("dustcollide"):
                yield base
                for alias in node.names:  # `from dustcollide.kernel import contact`
                    yield f"{base}.{alias.name}"
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("dustcollide"))


MODULES = {name: (path, tree) for name, path, tree in _modules()}
GRAPH = {name: {m for m in _imports(name, tree) if m in MODULES and m != name}
         for name, (_, tree) in MODULES.items()}


@pytest.mark.parametrize("floor, above", [("schemas", ("kernel", "campaign")), ("kernel", ("campaign",))])
def test_a_floor_imports_nothing_above_it(floor, above):
    wrong = [(name, m) for name, deps in GRAPH.items() if name.split(".")[1] == floor
             for m in deps if m.split(".")[1] in above]
    assert not wrong


def circles(graph) -> list:
    """Tarjan's strongly connected components of more than one module."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circles():
    """(The kernel package's __init__ imports its numba modules, which import their siblings,
    not it.)"""
    assert not circles(GRAPH)


def test_the_circle_finder_finds_circles():
    """Not vacuous: the graph holds the imports it should, and one edge back makes a circle."""
    assert "dustcollide.campaign.runfolder" in GRAPH["dustcollide.campaign.worker"]
    assert "dustcollide.kernel.state" in GRAPH["dustcollide.kernel.integrate"]
    assert "dustcollide.campaign.db" in GRAPH["dustcollide.campaign.stored"]
    back = {**GRAPH, "dustcollide.campaign.db": GRAPH["dustcollide.campaign.db"] | {"dustcollide.campaign.stored"}}
    assert circles(back) == [["dustcollide.campaign.db", "dustcollide.campaign.stored"]]


def test_only_runfolder_spells_the_run_files():
    """A run folder's file names are written once (campaign/runfolder.py); elsewhere a name is
    RunFolder's attribute, so renaming a file is one edit."""
    from dustcollide.campaign.runfolder import CAMPAIGN_SPEC, RunFolder
    names = set(RunFolder.FILES) | {CAMPAIGN_SPEC}
    found = [(str(path.relative_to(ROOT)), node.lineno) for name, (path, tree) in MODULES.items()
             if name != "dustcollide.campaign.runfolder"
             for node in ast.walk(tree)
             if isinstance(node, ast.Constant) and node.value in names]
    assert not found
    assert len(names) == 7


def test_kinetic_energy_is_half_m_v2_plus_half_i_w2():
    """Against the grain's mass and moment of inertia of a solid sphere, 2/5 m r² (the default
    inertia_factor), summed by hand over two grains."""
    from dustcollide.kernel.state import kinetic_energy
    from dustcollide.schemas.material import Material
    m = Material()
    v = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 0.0]])
    w = np.array([[1e5, 0.0, 0.0], [0.0, -2e5, 3e5]])
    inertia = 2 / 5 * 3.68e-15 * 0.76e-6**2
    expected = (0.5 * 3.68e-15 * (1 + 4 + 0.25 + 9) + 0.5 * inertia * (1e10 + 4e10 + 9e10))
    assert kinetic_energy(m, v, w) == pytest.approx(expected, rel=1e-12)
    assert not math.isclose(kinetic_energy(m, v, 2 * w), expected, rel_tol=1e-3)  # ω counts
