"""The source layout of the packages, read with ``ast`` (nothing here imports them, so neither
Taichi nor the analysis stack is needed): files short enough to read, no import cycles, no
module reaching into another's private names, and the ``tomli`` fallback in one place.

Each check takes a package root, so that it can be pointed at another package of the
repository; ``taichi_chute/`` is checked for the line count and the cycles (its configuration
modules still share private helpers, which the private-import check would refuse)."""
from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Set, Tuple

import pytest

REPO = Path(__file__).resolve().parents[1]
ANALYSIS = REPO / "analysis"
TAICHI_CHUTE = REPO / "taichi_chute"

MAX_LINES = 800



def modules(root: Path) -> Dict[str, Tuple[Path, bool]]:
    """Dotted module name -> (source file, whether it is a package's ``__init__``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


def imports(root: Path) -> List[Tuple[str, str, str, int]]:
    """(importer, imported module, name or "", line) for every import of a module of the
    package by another, at any depth of the source (inside functions and ``if TYPE_CHECKING``
    blocks too: each is an edge of the dependency graph). ``from pkg import sub`` names the
    submodule itself; ``from mod import name`` gives (importer, mod, name). A package's
    ``__init__``, which Python runs before any module of the package, counts only where it is
    imported by name: otherwise every module would close a cycle through its own package."""
    mods = modules(root)
    out = []
    for name, (path, is_package) in mods.items():
        here = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                out += [(name, a.name, "", node.lineno) for a in node.names if a.name in mods]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = here.split(".")
                    base = parts[:len(parts) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target not in mods:
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    out.append((name, sub, "", node.lineno) if sub in mods
                               else (name, target, a.name, node.lineno))
    return out


def long_files(root: Path, limit: int = MAX_LINES) -> List[Tuple[str, int]]:
    out = []
    for path in sorted(root.rglob("*.py")):
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            out.append((str(path.relative_to(root.parent)), n))
    return out


def import_cycles(root: Path) -> List[List[str]]:
    """Every strongly connected set of two or more modules (or a module importing itself)."""
    graph: Dict[str, Set[str]] = {m: set() for m in modules(root)}
    for src, dst, _, _ in imports(root):
        graph[src].add(dst)
    # Tarjan's algorithm, iterative: the graph's depth is the package's, but a recursion limit
    # should not decide a layout test.
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    cycles = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                scc = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    scc.append(m)
                    if m == node:
                        break
                if len(scc) > 1 or node in graph[node]:
                    cycles.append(sorted(scc))
    return cycles


def private_imports(root: Path) -> List[str]:
    """``from .x import _name`` of one module from another. A private module
    (``from .. import _checks``) is the package's own and may be imported inside it."""
    return [f"{src}:{line} imports {name} from {dst}"
            for src, dst, name, line in imports(root)
            if name.startswith("_") and not name.startswith("__") and src != dst]


def tomli_fallbacks(root: Path) -> List[str]:
    """Files that import ``tomli`` (the tomllib fallback of Python 3.10)."""
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import) and any(a.name == "tomli" for a in node.names):
                out.append(str(path.relative_to(root.parent)))
                break
    return out


@pytest.mark.parametrize("root", [ANALYSIS, TAICHI_CHUTE],
                         ids=lambda p: p.name)
def test_no_file_is_over_the_line_limit(root):
    assert long_files(root) == []


@pytest.mark.parametrize("root", [ANALYSIS, TAICHI_CHUTE],
                         ids=lambda p: p.name)
def test_no_import_cycle(root):
    assert import_cycles(root) == []


@pytest.mark.parametrize("root", [ANALYSIS], ids=lambda p: p.name)
def test_no_module_imports_anothers_private_names(root):
    assert private_imports(root) == []


@pytest.mark.parametrize("root", [ANALYSIS], ids=lambda p: p.name)
def test_the_tomli_fallback_is_in_one_module(root):
    assert len(tomli_fallbacks(root)) == 1, tomli_fallbacks(root)


def test_the_checks_see_what_they_look_for(tmp_path):
    """The checks on a package that breaks each rule once: a cycle through a function-level
    relative import, a private name imported across modules, two tomli fallbacks."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub.b import public\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text(
        "def public():\n    from ..a import _private\n    return _private\n"
        "try:\n    import tomllib\nexcept ModuleNotFoundError:\n    import tomli as tomllib\n")
    (pkg / "c.py").write_text("import tomli\nfrom . import _d\n" + "x = 1\n" * MAX_LINES)
    (pkg / "_d.py").write_text("")
    assert import_cycles(pkg) == [["pkg.a", "pkg.sub.b"]]
    assert private_imports(pkg) == ["pkg.sub.b:2 imports _private from pkg.a"]
    assert len(tomli_fallbacks(pkg)) == 2
    assert [n for _, n in long_files(pkg)] == [MAX_LINES + 2]
