"""The package's import graph has no cycle, imports inside functions included (a cycle hidden in a function
body still ties two modules together); imports only for type checking do not count."""

from __future__ import annotations

import ast
from pathlib import Path

BACKEND = Path(__file__).resolve().parents[2] / "backend"


def _imports() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in BACKEND.rglob("*.py"):
        name = ".".join(path.relative_to(BACKEND).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        type_only = {id(sub) for node in ast.walk(tree)
                     if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"
                     for sub in ast.walk(node)}
        graph[name] = {node.module for node in ast.walk(tree)
                       if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ccong")
                       and id(node) not in type_only}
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


#: modules that loop over the control registry (issue 32): none names a kind's model input or key
KIND_FREE = ("ccong/engine.py", "ccong/figures.py", "ccong/sweeps.py", "ccong/cli", "ccong/api/routes/analyses.py",
             "ccong/optimize/window_controls.py", "ccong/optimize/feasibility.py", "ccong/optimize/casadi_backend.py",
             "ccong/optimize/pyomo_backend.py")
KIND_NAMES = {"SPEED_LIMIT", "RAMP_RATE", "SPEED_LIMITS", "RAMP_METERING"}
KIND_KEYS = {"vsl", "rm"}


def _kind_branches(source: str) -> list[str]:
    """Names of a kind's input or registry entry, and comparisons with a kind's key (``"rm" in ...``,
    ``key == "vsl"``), in a module's source."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Name) and node.id in KIND_NAMES:
            found.append(f"line {node.lineno}: {node.id}")
        elif isinstance(node, ast.ImportFrom):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names if a.name in KIND_NAMES]
        elif isinstance(node, ast.Compare):
            for side in (node.left, *node.comparators):
                if isinstance(side, ast.Constant) and side.value in KIND_KEYS:
                    found.append(f"line {node.lineno}: compares with {side.value!r}")
    return found


def test_the_kind_checker_finds_a_branch() -> None:
    assert len(_kind_branches('from ccong.model.metanet import SPEED_LIMIT\nif kind.input == SPEED_LIMIT: pass\n'
                              'if "rm" in options.interventions: pass\n')) == 3
    assert _kind_branches('for kind in interventions_of(names):\n    if kind.caps_speed: pass\n') == []


def test_registry_loops_name_no_kind() -> None:
    files = [p for rel in KIND_FREE for p in ([BACKEND / rel] if rel.endswith(".py") else sorted((BACKEND / rel).rglob("*.py")))]
    found = {str(p.relative_to(BACKEND)): hits for p in files if (hits := _kind_branches(p.read_text()))}
    assert not found, f"these modules branch on a control kind instead of reading what it declares: {found}"
