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
    assert "ccong.analysis.engine" in graph and "ccong.optimize.mpc" in graph
    assert _cycles(graph) == []


def test_the_engine_imports_nothing_of_the_service() -> None:
    graph = _imports()

    def part(module: str) -> str:
        return (module.split(".") + [""])[1]

    engine = [m for m in graph
              if part(m) in {"model", "optimize", "interventions", "measures", "analysis", "calibration", "study"}]
    assert len(engine) > 10
    for module in engine:
        service = {d for d in graph[module] if part(d) in {"api", "db", "jobs"}}
        assert not service, (module, service)


# ---- the service's layers (issue 32): SQL lives in db/, threads below api/, schemas below services ----

#: SQLAlchemy's statement builders: a module that imports one writes SQL
SQL_BUILDERS = {"select", "update", "delete", "insert", "text", "func", "and_", "or_", "exists", "literal",
                "literal_column", "column", "table", "case", "cast", "union", "union_all"}
#: calls that run a statement on a session or connection (with an argument: a Redis pipeline's execute() has none)
SQL_CALLS = {"execute", "scalar", "scalars", "exec_driver_sql"}
#: where SQL may be written: the repositories, and the job store (the job machinery's unscoped operations)
SQL_HOMES = ("ccong.db", "ccong.jobs.store")
#: modules that still write SQL outside those homes, each with what moves it (the test fails once it no longer
#: does, so that the entry goes with it)
SQL_PENDING: dict[str, str] = {}


def _modules() -> dict[str, ast.Module]:
    return {".".join(p.relative_to(BACKEND).with_suffix("").parts).removesuffix(".__init__"): ast.parse(p.read_text())
            for p in BACKEND.rglob("*.py")}


def _sql_uses(tree: ast.Module) -> list[str]:
    """What in ``tree`` writes or runs SQL, each as ``line: what``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "sqlalchemy":
            if (node.module or "").startswith("sqlalchemy.sql"):
                found.append(f"{node.lineno}: from {node.module} import ...")
            found += [f"{node.lineno}: from {node.module} import {a.name}" for a in node.names if a.name in SQL_BUILDERS]
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in ("sqlalchemy", "sa") and node.attr in SQL_BUILDERS:
            found.append(f"{node.lineno}: {node.value.id}.{node.attr}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in SQL_CALLS \
                and node.args:
            found.append(f"{node.lineno}: .{node.func.attr}(...)")
    return found


def _threads(tree: ast.Module) -> list[str]:
    """Threads that ``tree`` defines or creates: a Thread subclass, ``Thread(...)`` or ``Timer(...)``, or those
    names imported from threading."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for base in node.bases:
                name = base.attr if isinstance(base, ast.Attribute) else getattr(base, "id", "")
                if name.endswith("Thread"):
                    found.append(f"{node.lineno}: class {node.name}({name})")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "threading" \
                and node.attr in ("Thread", "Timer"):
            found.append(f"{node.lineno}: threading.{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module == "threading":
            found += [f"{node.lineno}: from threading import {a.name}" for a in node.names
                      if a.name in ("Thread", "Timer")]
    return found


def test_the_layer_checkers_find_violations() -> None:
    assert _sql_uses(ast.parse("from sqlalchemy import select, update\nrows = s.execute(q)\nsa.text('x')\n")) == [
        "1: from sqlalchemy import select", "1: from sqlalchemy import update", "2: .execute(...)", "3: sa.text"]
    assert _sql_uses(ast.parse("from sqlalchemy.orm import Session\npipe.execute()\n")) == []
    assert sorted(_threads(ast.parse("import threading\nclass W(threading.Thread): pass\nthreading.Timer(1, f)\n"))) == [
        "2: class W(Thread)", "2: threading.Thread", "3: threading.Timer"]
    assert _threads(ast.parse("import threading\nlock = threading.Lock()\n")) == []


def test_only_db_writes_sql() -> None:
    """Queries live in ccong.db (where ``Repo`` scopes every lookup to its agency) and the job store; nothing
    else builds or runs a statement."""
    outside = {m: _sql_uses(tree) for m, tree in _modules().items()
               if not m.startswith(SQL_HOMES)}
    assert "ccong.api.routes.webhooks" in outside and "ccong.webhooks.delivery" in outside
    assert {m: uses for m, uses in outside.items() if uses and m not in SQL_PENDING} == {}
    assert [m for m in SQL_PENDING if not outside.get(m)] == [], "no SQL left there: remove it from SQL_PENDING"


def test_the_api_holds_no_threads() -> None:
    """Background workers (the reaper, the webhook dispatcher) live below api/; its lifespan only starts and
    stops them."""
    api = {m: _threads(tree) for m, tree in _modules().items() if m.startswith("ccong.api")}
    assert "ccong.api.app" in api
    assert {m: found for m, found in api.items() if found} == {}


def test_schemas_import_no_services_or_routes() -> None:
    graph = _imports()
    schemas = [m for m in graph if m.startswith("ccong.api.schemas")]
    assert "ccong.api.schemas.corridors" in schemas
    above = ("ccong.api.services", "ccong.api.routes", "ccong.api.app", "ccong.api.deps")
    assert {m: sorted(d for d in graph[m] if d.startswith(above)) for m in schemas
            if any(d.startswith(above) for d in graph[m])} == {}


# ---- layers: "package X imports nothing of package Y" (issue 32, section 2) --------------------------------
# A layer is a dotted name below ``ccong.``: ``io`` holds ccong.io.*, ``analysis.options`` the module ccong.analysis.options.
# A rule holds through other modules too: X may not reach Y by any chain of imports. One rule a line.

LAYERS = [
    ("io", "calibration"),  # the calibration reads observed data through io, never the other way round
    ("analysis.options", "optimize"),  # the options (solver limits included) sit below the optimizer ...
    ("analysis.options", "controllers"),  # ... and below the controllers (posting rules, controller names)
]


def _in(module: str, layer: str) -> bool:
    return module == f"ccong.{layer}" or module.startswith(f"ccong.{layer}.")


def _reaches(graph: dict[str, set[str]], package: str, forbidden: str) -> list[list[str]]:
    """One import chain from a module of ``package`` to each module of ``forbidden`` it reaches (breadth
    first, so each chain is a shortest one); [] when it reaches none."""
    start = sorted(m for m in graph if _in(m, package))
    parent: dict[str, str | None] = {m: None for m in start}
    queue = list(start)
    chains = []
    while queue:
        module = queue.pop(0)
        if _in(module, forbidden):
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
             "ccong.calibration.fit": {"ccong.io.a"}, "ccong.analysis.options": set()}
    assert _reaches(graph, "io", "calibration") == [["ccong.io.a", "ccong.scenario", "ccong.calibration.fit"]]
    assert _reaches(graph, "analysis.options", "calibration") == []


@pytest.mark.parametrize(("package", "forbidden"), LAYERS, ids=[f"{a}-not-{b}" for a, b in LAYERS])
def test_layers(package: str, forbidden: str) -> None:
    graph = _imports()
    assert any(_in(m, package) for m in graph), f"no module of {package!r}: a rule of a renamed package?"
    assert any(_in(m, forbidden) for m in graph), f"no module of {forbidden!r}: a rule of a renamed package?"
    assert _reaches(graph, package, forbidden) == [], f"{package} imports {forbidden}"


#: modules that loop over the control registry (issue 32): none names a kind's model input or key
KIND_FREE = ("ccong/analysis/engine.py", "ccong/figures.py", "ccong/analysis/sweeps.py", "ccong/cli", "ccong/api/routes/analyses.py",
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
