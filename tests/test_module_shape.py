"""The shape of the package: small modules, one home per name, one front door.

* No module of ``pyomo_ancf`` is over :data:`MAX_LINES` lines.
* A name is imported from the module that defines it, or from a package (an
  ``__init__``) that exports it; never from a module that only imports it itself (a
  pass-through, which ties the importer to a module it does not use).  This holds for the
  package, the tests, the benchmarks, the case studies and every code block of the docs.
* The docs, the case studies and the benchmarks import a public name from the highest
  package that exports it (``from pyomo_ancf import IpoptOptions``, not ``from
  pyomo_ancf.solver import IpoptOptions``): the public API is reached one way.
* No module has a module-level ``__getattr__`` (a lazy alias), except ``pyomo_ancf``'s
  own, which makes ``pyomo_ancf.TF`` on first use so that ``import pyomo_ancf`` does not
  import sympy (``tests/test_problem.py`` checks that).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pyomo_ancf"
MAX_LINES = 550
#: Where examples of use live: they import from the front door.
EXAMPLES = ("benchmarks", "case_studies")
CODE_BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def modules() -> dict:
    """``{dotted name: (path, is_package)}`` for every ``.py`` file of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return out


def _targets(node) -> set:
    return {n.id for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
            for n in ast.walk(t) if isinstance(n, ast.Name)}


def module_names(path: Path) -> tuple[set, set]:
    """``(defined, imported)``: names a module binds at its top level (``if``/``try`` included)."""
    defined, imported = set(), set()
    todo = list(ast.parse(path.read_text()).body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            defined |= _targets(node)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            imported |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.If, ast.Try)):
            todo += node.body + node.orelse + getattr(node, "finalbody", [])
            todo += [n for h in getattr(node, "handlers", []) for n in h.body]
    return defined, imported


def sources() -> list:
    """``(label, text, is_example)`` for every Python file and docs code block that uses the package."""
    out = []
    for folder in ("pyomo_ancf", "tests", "scripts", *EXAMPLES):
        for path in sorted((ROOT / folder).rglob("*.py")):
            out.append((str(path.relative_to(ROOT)), path.read_text(), folder in EXAMPLES))
    for page in sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]:
        for i, block in enumerate(CODE_BLOCK.findall(page.read_text())):
            out.append((f"{page.relative_to(ROOT)} (code block {i + 1})", block, True))
    return out


def package_imports(text: str):
    """``(line, module, name)`` of every ``from pyomo_ancf... import name``."""
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "pyomo_ancf" or node.module.startswith("pyomo_ancf."):
                for alias in node.names:
                    yield node.lineno, node.module, alias.name


def exports(mods: dict) -> dict:
    """``{package: set of names in its __all__}``."""
    out = {}
    for name, (path, is_package) in mods.items():
        if not is_package:
            continue
        for node in ast.parse(path.read_text()).body:
            is_all = isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__"
                                                          for t in node.targets)
            if is_all:
                out[name] = set(ast.literal_eval(node.value))
    return out


def test_no_module_is_over_the_line_limit():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p, _ in modules().values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, f"modules over {MAX_LINES} lines (split them by concept):\n" + "\n".join(long)


def test_names_are_imported_from_their_home():
    mods, names, found = modules(), {}, []
    for label, text, _ in sources():
        for line, module, name in package_imports(text):
            if module not in mods:
                found.append(f"{label}:{line}: no module {module}")
                continue
            path, is_package = mods[module]
            if is_package or f"{module}.{name}" in mods:
                continue
            defined, imported = names.setdefault(module, module_names(path))
            if name not in defined:
                what = "which only imports it" if name in imported else "which does not have it"
                found.append(f"{label}:{line}: {name} from {module}, {what}")
    assert not found, "names imported from somewhere other than their home:\n" + "\n".join(found)


def test_examples_use_the_front_door():
    mods = modules()
    public = exports(mods)
    found = []
    for label, text, is_example in sources():
        if not is_example:
            continue
        for line, module, name in package_imports(text):
            parts = module.split(".")
            doors = (".".join(parts[:k]) for k in range(1, len(parts)))
            door = next((p for p in doors if name in public.get(p, ())), None)
            if door:
                found.append(f"{label}:{line}: {name} from {module}; import it from {door}")
    assert not found, "public names reached through a side door:\n" + "\n".join(found)


def test_no_module_level_getattr():
    found = []
    for name, (path, _) in modules().items():
        if name == "pyomo_ancf":
            continue  # pyomo_ancf.TF, made on first use (sympy stays unimported)
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.FunctionDef) and node.name in ("__getattr__", "__dir__"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: module-level {node.name}")
    assert not found, "lazy aliases:\n" + "\n".join(found)


def test_the_checks_see_a_pass_through(tmp_path):
    (tmp_path / "low.py").write_text("import numpy as np\nfrom os import path\n\nX = 1\n\ndef f():\n    pass\n")
    defined, imported = module_names(tmp_path / "low.py")
    assert defined == {"X", "f"} and imported == {"np", "path"}
    text = "from pyomo_ancf.solver import IpoptOptions\nfrom pyomo_ancf import Solution\n"
    assert list(package_imports(text)) == [(1, "pyomo_ancf.solver", "IpoptOptions"), (2, "pyomo_ancf", "Solution")]
