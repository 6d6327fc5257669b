"""The package's house rules, checked on its source: no import cycles (at module level or inside
functions), each subpackage's one job stated in its ``__init__`` and listed in the README's
layout, and no module growing past its size."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "python" / "diffwam_exec"

MAX_LINES = 500
"""About the most a module should hold; the ones below are larger and may only shrink."""
LARGER_MODULES: dict[str, int] = {}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def imported_modules(path: Path, known: dict[str, Path]) -> set[str]:
    """The package's modules that ``path`` imports anywhere in it (a function's import included:
    it runs as soon as the function does)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("diffwam_exec"):
            for alias in node.names:
                name = f"{node.module}.{alias.name}"
                found.add(name if name in known else node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("diffwam_exec"))
    return {name for name in found if name in known}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph[node]):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return cycles


def test_the_cycle_finder_finds_a_cycle():
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_itself_back():
    known = modules()
    graph = {name: imported_modules(path, known) - {name} for name, path in known.items()}
    assert import_cycles(graph) == []


def test_every_subpackage_states_its_job_and_is_in_the_readme_layout():
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout"):]
    subpackages = sorted(path.parent for path in PACKAGE.glob("*/__init__.py"))
    assert len(subpackages) >= 9
    for package in subpackages:
        docstring = ast.get_docstring(ast.parse((package / "__init__.py").read_text()))
        assert docstring, f"{package.name}/__init__.py has no docstring"
        assert len(docstring.splitlines()[0]) <= 120
        assert re.search(rf"^\s+{package.name}/\s", layout, re.M), f"{package.name}/ is not in the README's layout"


def test_modules_stay_small():
    too_large = {}
    for name, path in modules().items():
        relative = path.relative_to(PACKAGE).as_posix()
        lines = len(path.read_text().splitlines())
        if lines > LARGER_MODULES.get(relative, MAX_LINES):
            too_large[relative] = lines
    assert too_large == {}
    for relative in LARGER_MODULES:  # an entry outlives its module's split: drop it then
        assert (PACKAGE / relative).is_file(), relative
