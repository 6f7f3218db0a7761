"""The parts of drake_pathfollow depend on each other one way: no subpackage imports one
that imports it back, directly or round a longer cycle.

Every module's imports are read with ``ast`` (imports inside functions too, relative
imports resolved, ``importlib.import_module`` of a literal name), each mapped to the part
of the package it comes from: a subpackage (``egm``, ``station``, ...) or a top-level
module (``scenario``, ``diagram``, ...), each a node of the graph. The package's own
``__init__.py`` is not a node.
"""

import ast
from pathlib import Path

import pytest

import drake_pathfollow

PACKAGE_DIR = Path(drake_pathfollow.__file__).parent

def _ModuleName(path: Path, package_dir: Path) -> list[str]:
    """The dotted name of the module at ``path``, as parts (a package: its __init__)."""
    parts = [package_dir.name, *path.relative_to(package_dir).with_suffix("").parts]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _ImportedNames(tree: ast.AST, module: list[str], is_package: bool):
    """(dotted name, line) of everything the module imports, anywhere in it."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                # Relative to the module's package (a package's __init__ is its own).
                base = module if is_package else module[:-1]
                base = base[:len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module
            if "." in prefix:
                yield prefix, node.lineno
            else:
                # "from drake_pathfollow import x": x is the node.
                for alias in node.names:
                    yield f"{prefix}.{alias.name}", node.lineno
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute)
                    and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name)
                       and node.func.id in ("__import__", "import_module")))):
            yield node.args[0].value, node.lineno


def _Node(parts: list[str], package: str) -> str | None:
    """The part of the package a dotted name belongs to, None outside it (or the package
    itself)."""
    if len(parts) < 2 or parts[0] != package:
        return None
    return parts[1]


def ImportGraph(package_dir: Path) -> dict[str, dict[str, list[str]]]:
    """node -> imported node -> where ("egm/egm_station.py:33 drake_pathfollow.station...")
    for every import between two different nodes of the package in ``package_dir``."""
    package = package_dir.name
    graph: dict[str, dict[str, list[str]]] = {}
    for path in sorted(package_dir.rglob("*.py")):
        module = _ModuleName(path, package_dir)
        source = _Node(module, package)
        if source is None:
            continue
        graph.setdefault(source, {})
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for name, line in _ImportedNames(tree, module, path.name == "__init__.py"):
            target = _Node(name.split("."), package)
            if target is None or target == source:
                continue
            where = f"{path.relative_to(package_dir)}:{line} {name}"
            graph[source].setdefault(target, []).append(where)
    return graph


def _StronglyConnected(graph) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one node."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def Visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                Visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            Visit(v)
    return components


def Cycles(graph, *, limit: int = 100) -> list[list[str]]:
    """The elementary cycles of the graph (each from its smallest node, without the
    repeat), at most ``limit`` of them."""
    cycles = []

    def Extend(path: list[str], allowed: set[str]):
        # Every way back to path[0] from path[-1] through allowed nodes not on the path.
        for w in sorted(graph.get(path[-1], {})):
            if len(cycles) >= limit:
                return
            if w == path[0]:
                cycles.append(list(path))
            elif w in allowed and w not in path:
                Extend(path + [w], allowed)

    for component in _StronglyConnected(graph):
        for start in component:
            # Cycles through start and nodes after it only: each cycle found once.
            Extend([start], {v for v in component if v > start})
    return cycles


def _Describe(graph, cycle: list[str]) -> str:
    steps = [" -> ".join(cycle + [cycle[0]])]
    for a, b in zip(cycle, cycle[1:] + cycle[:1]):
        sites = graph[a][b]
        more = f" (and {len(sites) - 3} more)" if len(sites) > 3 else ""
        steps.append(f"    {a} -> {b}: " + "; ".join(sites[:3]) + more)
    return "\n".join(steps)


def test_the_graph_is_read():
    # A graph read wrong (no modules, imports missed) would have no cycle to find.
    graph = ImportGraph(PACKAGE_DIR)
    assert {"control", "controllers", "path", "systems", "scenario", "diagram"} <= set(graph)
    assert "control" in graph["controllers"]
    assert "controllers" in graph["diagram"]
    # An import inside a function counts (scenario's check of station.listen_host).
    assert "egm" in graph["scenario"]


def test_no_import_cycles_between_subpackages():
    graph = ImportGraph(PACKAGE_DIR)
    cycles = sorted(Cycles(graph), key=len)
    if cycles:
        pytest.fail(f"{len(cycles)} import cycles between parts of drake_pathfollow (the "
                    "shortest first):\n"
                    + "\n".join(_Describe(graph, cycle) for cycle in cycles[:10]))


def _Write(path: Path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_a_cycle_is_found(tmp_path):
    # A made-up package: one -> two (inside a function), two -> three (relative),
    # three -> one (top-level module, through "from package import"), and a one-way
    # leaf.
    root = tmp_path / "drake_pathfollow"
    _Write(root / "__init__.py", "")
    _Write(root / "one" / "__init__.py", "")
    _Write(root / "one" / "a.py",
           "def F():\n    from drake_pathfollow.two.b import G\n    return G\n")
    _Write(root / "two" / "__init__.py", "")
    _Write(root / "two" / "b.py", "from .. import three\nfrom ..leaf import x\n")
    _Write(root / "three.py", "from drake_pathfollow import one\n")
    _Write(root / "leaf.py", "import numpy\nx = 1\n")
    graph = ImportGraph(root)
    assert Cycles(graph) == [["one", "two", "three"]]
    assert "one/a.py:2" in _Describe(graph, ["one", "two", "three"])


STATION_KINDS = {"SimEgmStation", "EgmStation"}


def _StationKindChecks(path: Path) -> list[str]:
    """Where ``path`` uses a station kind as code (an isinstance, a type comparison, a
    match): every name of a station kind outside strings and docstrings."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return [f"{path.name}:{node.lineno} {node.id}" for node in ast.walk(tree)
            if isinstance(node, ast.Name) and node.id in STATION_KINDS]


def test_only_the_station_and_the_scenario_know_the_station_kinds():
    # Everything above asks the station's handle or its profile; a third station kind
    # touches station/ (and the scenario's union) only.
    found = []
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        relative = path.relative_to(PACKAGE_DIR)
        if relative.parts[0] in ("station", "scenario"):
            continue
        found += _StationKindChecks(path)
    assert not found, found


def test_a_station_kind_check_is_found(tmp_path):
    module = tmp_path / "runner.py"
    module.write_text('"""Mentions EgmStation in prose."""\n'
                      "from drake_pathfollow.scenario import EgmStation\n"
                      "def F(s):\n    return isinstance(s.station, EgmStation)\n")
    assert _StationKindChecks(module) == ["runner.py:4 EgmStation"]
