"""Every third-party module the product imports at run time is a declared dependency of the plain install
(``[project].dependencies``, not an extra), and every declared dependency is used.

The test command installs the dev extras, so a module that only an extra brings (httpx once was) passes every
other test while ``bash scripts/install.sh && .venv/bin/ccong serve`` fails on a fresh machine. This reads the
imports from the source, so it fails whether or not the module happens to be installed here.
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RUNTIME_ROOTS = ("backend", "worker")
OWN_PACKAGES = {"ccong", "worker"}
#: declared without a direct import, each for a reason a test of imports cannot see
USED_WITHOUT_IMPORT = {
    "psycopg": "SQLAlchemy's PostgreSQL driver, named in the database URL (postgresql+psycopg://)",
    "python-multipart": "FastAPI's form and multipart parser (the uploads)",
    "httptools": "uvicorn's C HTTP parser, picked up when installed",
    "uvloop": "uvicorn's event loop, picked up when installed",
}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    return {_normalise(re.split(r"[\s<>=!~;\[]", spec, maxsplit=1)[0]) for spec in project["dependencies"]}


def _runtime_imports() -> dict[str, set[str]]:
    """Top-level module -> the files importing it, under backend/ and worker/ (imports only for type
    checking left out: they never run)."""
    found: dict[str, set[str]] = {}
    for root in RUNTIME_ROOTS:
        for path in (REPO / root).rglob("*.py"):
            tree = ast.parse(path.read_text())
            type_only = {id(sub) for node in ast.walk(tree)
                         if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"
                         for sub in ast.walk(node)}
            for node in ast.walk(tree):
                if id(node) in type_only:
                    continue
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in OWN_PACKAGES:
                        found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


@functools.cache
def _module_distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


def _distributions(module: str) -> set[str]:
    return {_normalise(d) for d in _module_distributions().get(module, [])}


def _undeclared(imports: dict[str, set[str]], declared: set[str]) -> dict[str, list[str]]:
    """The imported modules that no declared distribution provides, with (up to three of) their files."""
    return {module: sorted(files)[:3] for module, files in sorted(imports.items())
            if not (_distributions(module) or {_normalise(module)}) & declared}


def test_every_runtime_import_is_a_declared_dependency() -> None:
    imports = _runtime_imports()
    assert "fastapi" in imports and "numpy" in imports  # the walk found the source
    missing = _undeclared(imports, _declared())
    assert not missing, ("imported at run time but not in [project].dependencies of pyproject.toml (an extra "
                         f"is not enough: the README's install has none): {missing}")


def test_every_declared_dependency_is_used() -> None:
    imported = {d for module in _runtime_imports() for d in (_distributions(module) or {_normalise(module)})}
    unused = sorted(d for d in _declared() if d not in imported and d not in USED_WITHOUT_IMPORT)
    assert not unused, (f"declared in [project].dependencies but imported nowhere under {RUNTIME_ROOTS}: {unused}; "
                        "remove it, or say in USED_WITHOUT_IMPORT why it is needed without an import")


def test_the_checker_reports_a_module_only_an_extra_declares() -> None:
    imports = _runtime_imports()
    assert "httpx" in imports  # the webhook sender
    without_httpx = _declared() - {"httpx"}
    assert list(_undeclared(imports, without_httpx)) == ["httpx"]
