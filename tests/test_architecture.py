"""The house's rules, read from the sources: floors in the order data flows (nothing
imports upward, no import circle), one module that talks to SUMO, modules and functions
of a size a reader takes in (docs/development.md)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from hsc_cosim import package_modules

FLOORS = (
    "storage",
    "scenario",
    "models",
    "sumo_net",
    "sumo",
    "metrics",
    "session",
    "envs",
    "studies",
    "lab",
    "analysis",
    "aot",
    "api",
    "cli",
)
"""The subpackages (and top-level modules) lowest first: each imports only its own floor
and those below it."""

SUMO_MODULES = {"libsumo", "traci"}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 79


def _modules() -> dict[str, Path]:
    """Every module of the installed package by its dotted name (a package's
    ``__init__`` by the package's)."""
    return {name.removesuffix(".__init__"): path for name, path in package_modules().items()}


MODULES = _modules()


def _floor(module: str) -> int:
    """The floor of ``hsc_cosim.<floor>...``; -1 for the package itself (its version and
    source digest, which any floor may read)."""
    parts = module.split(".")
    return FLOORS.index(parts[1]) if len(parts) > 1 else -1


def _imports(path: Path, top_level_only: bool = False) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``path`` (also inside functions, unless
    ``top_level_only``); ``from hsc_cosim import x`` names ``hsc_cosim.x`` if it is a
    module."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = []
    for node in nodes:
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.append((node.lineno, sub if sub in MODULES else node.module))
    return found


@pytest.mark.parametrize("module", sorted(MODULES))
def test_every_module_imports(module):
    """A name imported from where it no longer lives fails here, not in a user's session."""
    importlib.import_module(module)


def test_every_module_sits_on_a_floor():
    unplaced = [m for m in MODULES if m != "hsc_cosim" and m.split(".")[1] not in FLOORS]
    assert not unplaced, f"modules of no floor (add them to FLOORS): {unplaced}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_nothing_imports_upward(module):
    mine = _floor(module)
    upward = [
        f"line {line}: {target}"
        for line, target in _imports(MODULES[module])
        if target.startswith("hsc_cosim.") and _floor(target) > mine
    ]
    assert not upward, f"{module} imports a higher floor: {upward}"


def test_only_the_bridge_imports_sumo():
    talkers = {
        m
        for m, path in MODULES.items()
        for _, target in _imports(path)
        if target.split(".")[0] in SUMO_MODULES
    }
    assert talkers == {"hsc_cosim.sumo.bridge"}


def test_no_import_circle():
    graph = {
        m: {t for _, t in _imports(p, top_level_only=True) if t in MODULES and t != m}
        for m, p in MODULES.items()
    }
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                pytest.fail(f"import circle: {' -> '.join([*path[path.index(t) :], t])}")
            if t not in state:
                visit(t, [*path, t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


@pytest.mark.parametrize("module", sorted(MODULES))
def test_modules_and_functions_a_reader_takes_in(module):
    source = MODULES[module].read_text()
    assert len(source.splitlines()) <= MAX_MODULE_LINES, f"{module}: over {MAX_MODULE_LINES}"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{module}: functions of {MAX_FUNCTION_LINES + 1} lines or more: {long}"


def test_the_rules_can_fail(tmp_path):
    """The walkers see what they look for: an upward import, a SUMO import, a circle."""
    (tmp_path / "a.py").write_text("import libsumo\nfrom hsc_cosim.cli import main\n")
    assert [t for _, t in _imports(tmp_path / "a.py")] == ["libsumo", "hsc_cosim.cli"]
    assert _floor("hsc_cosim.cli") > _floor("hsc_cosim.storage.atomic")
    (tmp_path / "b.py").write_text("def f():\n    from hsc_cosim import api\n")
    assert _imports(tmp_path / "b.py") == [(2, "hsc_cosim.api")]
    assert _imports(tmp_path / "b.py", top_level_only=True) == []
