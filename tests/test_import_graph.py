"""The package's modules import each other without a circle.

The graph has one node per module of ``pyomo_ancf`` (a package is its ``__init__``) and an
edge ``a -> b`` for every ``import`` statement in ``a`` that names ``b``: ``import
pyomo_ancf.b``, ``from pyomo_ancf import b`` (``b`` a submodule), ``from pyomo_ancf.b import
name`` (``name`` not a submodule) and the relative forms.  Every import statement counts,
wherever it stands: at module level, under ``if``/``try``, and inside functions and methods.
A function-local import only postpones a circle to the first call; it still ties the two
modules into one unit that can be neither understood nor tested apart.  Importing
``pyomo_ancf.pkg.b`` runs ``pyomo_ancf/pkg/__init__.py`` first, so a module outside ``pkg``
that imports ``b`` also depends on the package ``pkg`` (a module inside ``pkg`` does not: its
package is being imported already).  A strongly connected component of more than one
module is a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pyomo_ancf"


def modules(package: Path) -> dict:
    """``{dotted name: (path, is_package)}`` for every ``.py`` file under ``package``."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


def _known(name: str, mods: dict):
    """``name`` or the closest enclosing module the package has (``None`` outside it)."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(package: Path) -> dict:
    """``{module: set of modules it imports}`` within ``package`` (see the module docstring)."""
    mods = modules(package)
    top = package.name
    graph = {}
    for name, (path, is_package) in mods.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name == top or alias.name.startswith(top + "."):
                        edges.add(_known(alias.name, mods))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                if not (source == top or source.startswith(top + ".")):
                    continue
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    edges.add(sub if sub in mods else _known(source, mods))
        edges.discard(None)
        # importing pyomo_ancf.pkg.b runs pyomo_ancf/pkg/__init__.py first: a module outside
        # pkg depends on what that __init__ imports too
        for target in list(edges):
            parts = target.split(".")
            for k in range(2, len(parts)):
                package = ".".join(parts[:k])
                if package in mods and mods[package][1] and not (name == package or name.startswith(package + ".")):
                    edges.add(package)
        edges.discard(name)
        graph[name] = edges
    return graph


def strongly_connected(graph: dict) -> list:
    """The strongly connected components of ``graph`` (Tarjan, iterative), each a sorted list."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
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
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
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
                    out.append(sorted(comp))
    return out


def a_cycle(graph: dict, component: list) -> list:
    """One closed path ``[a, b, ..., a]`` through the first module of ``component``."""
    members, start = set(component), component[0]
    paths, seen = [[start]], {start}
    while paths:
        path = paths.pop(0)
        for w in sorted(graph[path[-1]] & members):
            if w == start:
                return path + [start]
            if w not in seen:
                seen.add(w)
                paths.append(path + [w])
    return component


def circles(package: Path) -> list:
    """Every circle of ``package`` as ``'a -> b -> a'``, empty when there is none."""
    graph = import_graph(package)
    return [" -> ".join(a_cycle(graph, c)) for c in strongly_connected(graph) if len(c) > 1]


def test_the_package_has_no_import_circle():
    found = circles(PACKAGE)
    assert not found, "import circles (every import statement counts, function-local ones too):\n" + "\n".join(found)


def test_the_graph_sees_the_kinds_of_import(tmp_path):
    pkg = tmp_path / "pyomo_ancf"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from pyomo_ancf.low import helper\n",
        "low.py": "import numpy\n\ndef helper():\n    return 1\n",
        "a.py": "from pyomo_ancf import low\n\ndef f():\n    from pyomo_ancf.sub.b import g\n    return g\n",
        "sub/__init__.py": "",
        "sub/b.py": "from ..a import f\n",
        "c.py": "import pyomo_ancf.sub.b\n",
    }
    for rel, text in files.items():
        (pkg / rel).write_text(text)
    graph = import_graph(pkg)
    assert graph["pyomo_ancf"] == {"pyomo_ancf.low"}
    # the function-local one counts, and so does the package sub/__init__.py it runs
    assert graph["pyomo_ancf.a"] == {"pyomo_ancf.low", "pyomo_ancf.sub.b", "pyomo_ancf.sub"}
    assert graph["pyomo_ancf.sub.b"] == {"pyomo_ancf.a"}  # relative
    assert graph["pyomo_ancf.c"] == {"pyomo_ancf.sub.b", "pyomo_ancf.sub"}
    assert circles(pkg) == ["pyomo_ancf.a -> pyomo_ancf.sub.b -> pyomo_ancf.a"]
    (pkg / "sub/b.py").write_text("def g():\n    return 2\n")
    assert circles(pkg) == []
    # a circle through a package's __init__: sub/__init__ imports c, c imports sub.b
    (pkg / "sub/__init__.py").write_text("from pyomo_ancf.c import *\n")
    assert graph_has_circle_through(pkg, "pyomo_ancf.sub")


def graph_has_circle_through(pkg, module) -> bool:
    return any(module in circle.split(" -> ") for circle in circles(pkg))

