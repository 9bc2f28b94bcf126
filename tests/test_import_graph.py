"""The package's modules import each other without a cycle and only downwards through its layers, read from the
source with ``ast``.

Every import counts, also one inside a function: a deferred import only hides a cycle until that function runs.
"""

from __future__ import annotations

import ast
from pathlib import Path

import clhf_exact

PACKAGE = Path(clhf_exact.__file__).parent


def _module_name(path: Path) -> str:
    parts = ("clhf_exact", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(name: str, modules: set[str]) -> str | None:
    """The package module that ``import name`` runs last: ``name`` itself, or the longest package prefix."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """Module → the package modules it imports (``from x import y`` counts ``x.y`` when that is a module)."""
    files = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    modules = set(files)
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        is_package = path.name == "__init__.py"
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = module.split(".")[: len(module.split(".")) - node.level + is_package]
                    origin = ".".join([*base, node.module] if node.module else base)
                else:
                    origin = node.module or ""
                names = [origin] + [f"{origin}.{alias.name}" for alias in node.names]
            else:
                continue
            for name in names:
                if name == "clhf_exact" or name.startswith("clhf_exact."):
                    target = _resolve(name, modules)
                    if target is not None and target != module:
                        targets.add(target)
        graph[module] = targets
    return graph


def _without_parent_packages(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Drop the edge a module has to a package it lies in: Python runs ``clhf_exact/envs/__init__`` before any
    ``clhf_exact.envs.x``, so that edge is how packages work, not a cycle a module can create."""
    return {module: {t for t in targets if not module.startswith(t + ".")} for module, targets in graph.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle ``[m_1, ..., m_k, m_1]`` of ``graph`` if there is one (depth-first search), else ``None``."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)) is not None:
            return cycle
    return None


def test_the_finder_sees_a_cycle_and_its_absence():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_holds_known_edges():
    graph = import_graph()
    assert "clhf_exact.costs" in graph["clhf_exact.learning.feedback"]
    assert "clhf_exact._gymnasium_tables" in graph["clhf_exact.mdp"]
    assert not any(target.startswith("clhf_exact.envs") for target in graph["clhf_exact.mdp"])


def test_no_import_cycle_in_the_package():
    cycle = find_cycle(_without_parent_packages(import_graph()))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


#: The layers of the package, lowest first: a module may import its own layer (no cycle, tested above) and those
#: below it, never one above. ``clhf_exact`` itself (the flat surface of ``__init__``) is the top.
LAYERS = (
    (
        "utilities",
        {
            "_validation",
            "_files",
            "_progress",
            "_version",
            "_gymnasium_tables",
            "budget",
            "results",
            "figures",
            "sweeps",
            "_arguments",
        },
    ),
    ("core types", {"mdp", "costs"}),
    ("engine", {"engine", "policy"}),
    ("solvers", {"solvers"}),
    ("learning, theory, environments", {"learning", "theory", "envs", "testing"}),
    ("files", {"io"}),
    ("experiments", {"experiments"}),
    ("claims", {"claims"}),
    ("command line", {"cli"}),
)


def layer_of(module: str) -> int:
    """The index in :data:`LAYERS` of ``module`` (``clhf_exact.x...`` by its first part ``x``; the root on top)."""
    parts = module.split(".")
    if len(parts) == 1:
        return len(LAYERS)
    for index, (_, members) in enumerate(LAYERS):
        if parts[1] in members:
            return index
    raise AssertionError(f"{module} is in no layer of LAYERS: add it where it belongs")


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{module} ({LAYERS[layer_of(module)][0]}) imports {target} ({LAYERS[layer_of(target)][0]})"
        for module, targets in graph.items()
        for target in targets
        if layer_of(target) > layer_of(module) and layer_of(target) < len(LAYERS)
    )


def test_the_layer_check_sees_an_upward_import():
    assert upward_imports({"clhf_exact.engine.lattice": {"clhf_exact.solvers.lagrangian"}}) == [
        "clhf_exact.engine.lattice (engine) imports clhf_exact.solvers.lagrangian (solvers)"
    ]
    assert upward_imports({"clhf_exact.solvers.lagrangian": {"clhf_exact.engine.lattice"}}) == []


def test_every_module_imports_only_its_own_layer_and_those_below():
    graph = _without_parent_packages(import_graph())
    root_importers = sorted(module for module, targets in graph.items() if "clhf_exact" in targets)
    assert root_importers == [], (
        f"modules importing the package root (import from the module instead): {root_importers}"
    )
    assert upward_imports(graph) == []
