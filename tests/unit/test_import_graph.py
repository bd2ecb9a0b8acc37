"""The package's import graph has no cycle, imports inside functions included (a cycle hidden in a function
body still ties two modules together); imports only for type checking do not count."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

BACKEND = Path(__file__).resolve().parents[2] / "backend"


def _imports() -> dict[str, set[str]]:
    """Module -> the ccong modules it imports: ``from a.b import c`` counts a.b, and a.b.c too where c is a
    module (``from ccong.jobs import store``); ``import ccong.figures`` counts ccong.figures."""
    graph: dict[str, set[str]] = {}
    for path in BACKEND.rglob("*.py"):
        name = ".".join(path.relative_to(BACKEND).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        type_only = {id(sub) for node in ast.walk(tree)
                     if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"
                     for sub in ast.walk(node)}
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in type_only:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ccong"):
                deps.add(node.module)
                deps.update(f"{node.module}.{alias.name}" for alias in node.names)
            elif isinstance(node, ast.Import):
                deps.update(alias.name for alias in node.names if alias.name.startswith("ccong"))
        graph[name] = deps
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[v] = min(low[v], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_checker_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle() -> None:
    graph = _imports()
    assert "ccong.engine" in graph and "ccong.optimize.mpc" in graph
    assert _cycles(graph) == []


def test_the_engine_imports_nothing_of_the_service() -> None:
    graph = _imports()

    def part(module: str) -> str:
        return (module.split(".") + [""])[1]

    engine = [m for m in graph
              if part(m) in {"model", "optimize", "controls", "measures", "engine", "plant", "study"}]
    assert len(engine) > 10
    for module in engine:
        service = {d for d in graph[module] if part(d) in {"api", "db", "jobs"}}
        assert not service, (module, service)


# ---- layers: "package X imports nothing of package Y" (issue 32, section 2) --------------------------------
# A package is the name after ``ccong.``: ``io`` holds ccong.io.*, ``options`` the root module ccong.options.
# A rule holds through other modules too: X may not reach Y by any chain of imports. One rule a line.

LAYERS = [
    ("io", "calibration"),  # the calibration reads observed data through io, never the other way round
    ("options", "optimize"),  # the options (solver limits included) sit below the optimizer ...
    ("options", "controllers"),  # ... and below the controllers (posting rules, controller names)
]


def _package(module: str) -> str:
    return (module.split(".") + [""])[1]


def _reaches(graph: dict[str, set[str]], package: str, forbidden: str) -> list[list[str]]:
    """One import chain from a module of ``package`` to each module of ``forbidden`` it reaches (breadth
    first, so each chain is a shortest one); [] when it reaches none."""
    start = sorted(m for m in graph if _package(m) == package)
    parent: dict[str, str | None] = {m: None for m in start}
    queue = list(start)
    chains = []
    while queue:
        module = queue.pop(0)
        if _package(module) == forbidden:
            chain = [module]
            while (up := parent[chain[-1]]) is not None:
                chain.append(up)
            chains.append(chain[::-1])
            continue
        for dep in sorted(graph[module]):
            if dep not in parent:
                parent[dep] = module
                queue.append(dep)
    return chains


def test_the_layer_check_finds_a_violation() -> None:
    graph = {"ccong.io.a": {"ccong.scenario"}, "ccong.scenario": {"ccong.calibration.fit"},
             "ccong.calibration.fit": {"ccong.io.a"}, "ccong.options": set()}
    assert _reaches(graph, "io", "calibration") == [["ccong.io.a", "ccong.scenario", "ccong.calibration.fit"]]
    assert _reaches(graph, "options", "calibration") == []


@pytest.mark.parametrize(("package", "forbidden"), LAYERS, ids=[f"{a}-not-{b}" for a, b in LAYERS])
def test_layers(package: str, forbidden: str) -> None:
    graph = _imports()
    assert any(_package(m) == package for m in graph), f"no module of {package!r}: a rule of a renamed package?"
    assert any(_package(m) == forbidden for m in graph), f"no module of {forbidden!r}: a rule of a renamed package?"
    assert _reaches(graph, package, forbidden) == [], f"{package} imports {forbidden}"
