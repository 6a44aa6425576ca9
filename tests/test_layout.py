"""The shape of the code, held as a bar: no class over 300 lines, no function over 80 lines or
16 parameters (a compiled kernel's leaves take records), no import cycle anywhere in the tree
(an import inside a function or for typing only counts too), and at most 8 modules directly in
orchestrator/ (the rest in its sub-packages)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGES = ("faults", "protocol", "agent", "world", "engine", "orchestrator")
MAX_CLASS_LINES = 300
MAX_FUNCTION_LINES = 80
MAX_PARAMETERS = 16


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


MODULES = _modules()


def _trees():
    return {name: ast.parse(path.read_text()) for name, path in MODULES.items()}


def test_no_class_or_function_is_too_big() -> None:
    big = []
    for name, tree in _trees().items():
        for node in ast.walk(tree):
            lines = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
            if isinstance(node, ast.ClassDef) and lines > MAX_CLASS_LINES:
                big.append(f"class {name}.{node.name}: {lines} lines")
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) \
                    + bool(a.kwarg)
                if lines > MAX_FUNCTION_LINES:
                    big.append(f"function {name}.{node.name}: {lines} lines")
                if count > MAX_PARAMETERS:
                    big.append(f"function {name}.{node.name}: {count} parameters")
    assert not big, big


def _resolve(module: str) -> str | None:
    while module and module not in MODULES:
        module = module.rpartition(".")[0]
    return module or None


def _graph() -> dict[str, set[str]]:
    graph = {}
    for name, tree in _trees().items():
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    target = full if full in MODULES else _resolve(node.module)
                    if target:
                        deps.add(target)
            elif isinstance(node, ast.Import):
                deps.update(t for a in node.names if (t := _resolve(a.name)))
        deps.discard(name)
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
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
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle() -> None:
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_orchestrator_is_sub_packages_with_a_few_modules_on_top() -> None:
    top = [p.name for p in (ROOT / "orchestrator").glob("*.py")]
    assert len(top) <= 8, top
    for package in (p for p in (ROOT / "orchestrator").iterdir() if p.is_dir()
                    and p.name != "__pycache__"):
        init = package / "__init__.py"
        assert init.is_file() and ast.get_docstring(ast.parse(init.read_text())), package


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_says_what_it_is_for(package: str) -> None:
    assert ast.get_docstring(ast.parse((ROOT / package / "__init__.py").read_text()))


def test_no_script_folder_module_hides_a_package() -> None:
    """bench/ and tests/ put their own folder first on sys.path: a module there named like one
    of the project's packages would be imported instead of it (bench/ros2.py hid the ros2/
    package from every bench script that runs a fleet)."""
    packages = {path.parent.name for path in ROOT.glob("*/__init__.py")}
    for folder in ("bench", "tests"):
        shadows = {p.stem for p in (ROOT / folder).glob("*.py")} & packages
        assert not shadows, f"{folder}/ has modules named like packages: {sorted(shadows)}"
