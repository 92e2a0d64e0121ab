"""The package's import structure, read from the source (nothing is imported or compiled).

Every module of ``src/arenaloc`` is parsed; an import of another arenaloc module is an edge,
wherever it is written (module level, inside a function, under ``TYPE_CHECKING``), because a
lazy import hides a cycle without removing it. Two rules hold:

- no import cycle: the modules form a layering a reader can follow from the bottom up;
- no module takes another's private name (``from .x import _name`` or ``x._name``): a name
  shared between modules is public API, with a docstring, in the module that owns it.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "arenaloc"



@dataclass(frozen=True)
class Module:
    """One source file of the package: its dotted name, path and whether it is a package's ``__init__``."""

    name: str
    path: Path
    is_package: bool


def package_modules(root: Path = PACKAGE) -> dict[str, Module]:
    """Every ``.py`` file under ``root`` by dotted module name."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_package else parts)
        modules[name] = Module(name, path, is_package)
    return modules


def _absolute(module: Module, level: int, target: str | None) -> str:
    """The dotted name a relative ``from`` import in ``module`` names."""
    if level == 0:
        return target or ""
    base = module.name.split(".")
    if not module.is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def is_private(name: str) -> bool:
    """A leading underscore, dunders (``__version__``) aside."""
    return name.startswith("_") and not name.startswith("__")


def imports_and_privates(modules: dict[str, Module]) -> tuple[dict[str, set[str]], set[tuple[str, str, str]]]:
    """The import graph (module -> arenaloc modules it imports) and every private name a module
    takes from another, as ``(importer, owner, name)``."""
    graph: dict[str, set[str]] = {}
    privates: set[tuple[str, str, str]] = set()
    for module in modules.values():
        tree = ast.parse(module.path.read_text(encoding="utf-8"), filename=str(module.path))
        aliases: dict[str, str] = {}  # local name -> the arenaloc module it is bound to
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                target = _absolute(module, node.level, node.module)
                if target.split(".")[0] != "arenaloc":
                    continue
                for alias in node.names:
                    submodule = f"{target}.{alias.name}"
                    if submodule in modules:
                        deps.add(submodule)
                        aliases[alias.asname or alias.name] = submodule
                    else:
                        deps.add(target)
                        if is_private(alias.name):
                            privates.add((module.name, target, alias.name))
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "arenaloc":
                        deps.add(alias.name)
                        aliases[alias.asname or alias.name] = alias.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and is_private(node.attr)):
                privates.add((module.name, aliases[node.value.id], node.attr))
        graph[module.name] = {d for d in deps if d in modules and d != module.name}
    return graph, {p for p in privates if p[0] != p[1]}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


@pytest.fixture(scope="module")
def structure() -> tuple[dict[str, set[str]], set[tuple[str, str, str]]]:
    return imports_and_privates(package_modules())


def test_the_checks_see_a_cycle_and_a_private_import(tmp_path):
    """The checks themselves: a two-module cycle and a private name taken both ways are found."""
    pkg = tmp_path / "arenaloc"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("def f():\n    from .b import g\n")
    (pkg / "sub" / "b.py").write_text("from . import a\nfrom ..sub.a import _hidden\nx = a._other\ndef g(): ...\n")
    (pkg / "c.py").write_text("from .sub import b\n")
    graph, privates = imports_and_privates(package_modules(pkg))
    assert cycles(graph) == [["arenaloc.sub.a", "arenaloc.sub.b"]]
    assert privates == {("arenaloc.sub.b", "arenaloc.sub.a", "_hidden"), ("arenaloc.sub.b", "arenaloc.sub.a", "_other")}


def test_the_package_has_no_import_cycle(structure):
    graph, _ = structure
    assert len(graph) > 50, "the package's modules were not found"
    assert cycles(graph) == []


def test_no_module_takes_another_modules_private_names(structure):
    _, privates = structure
    assert sorted(privates) == []
