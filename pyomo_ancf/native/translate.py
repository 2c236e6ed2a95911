"""Translate a generated element function (straight-line Python) into a batched C function.

The Python source produced by :func:`pyomo_ancf.ancf._codegen.generate` is straight-line
arithmetic; it is parsed with :mod:`ast` and translated line by line into a C
function that loops over a batch of ``n`` columns::

    void NAME(int n, const double* g0, int s0, const double* g1, int s1, ..., double* out)

Layout (all arrays float64):

* argument group ``i`` (``q``, ``p``, ...): entry ``k`` of column ``j`` is
  ``g_i[k*s_i + j]``, i.e. a C-contiguous ``(group_size, n)`` array has row
  stride ``s_i = n``.  ``s_i = 0`` marks a group shared by all columns, stored
  as a contiguous 1-D array (entry ``k`` is ``g_i[k]``).
* output ``i`` of column ``j`` is ``out[i*n + j]``: a C-contiguous
  ``(n_outputs, n)`` array.

The evaluation order of the Python source is kept (every operation is
parenthesized as parsed; :data:`pyomo_ancf.native.build.CFLAGS` has no ``-ffast-math``
and ``-ffp-contract=off``), so results agree with the numpy path up to the last bits
of ``pow`` versus repeated multiplication for small integer powers.  The ``wrap`` hook
is the identity.
"""

from __future__ import annotations

import ast

__all__ = ["MAX_EXPANDED_POWER", "TranslationError", "translate"]

#: Integer powers with ``|e|`` up to this are expanded into multiplications.
MAX_EXPANDED_POWER = 4


class TranslationError(ValueError):
    """The generated source contains a construct the translator does not handle."""


def _c_float(v) -> str:
    v = float(v)
    if v != v or v in (float("inf"), float("-inf")):
        raise TranslationError(f"non-finite constant {v!r}")
    text = repr(v)
    if "." not in text and "e" not in text and "n" not in text:
        text += ".0"
    return f"({text})" if v < 0 else text


def _const_value(node):
    """Numeric value of a constant (possibly negated) node, else ``None``."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _const_value(node.operand)
        if v is not None:
            return -v if isinstance(node.op, ast.USub) else v
    return None


class _Translator:
    def __init__(self, names):
        self.names = names  # python name -> C name

    def name(self, ident):
        try:
            return self.names[ident]
        except KeyError:
            raise TranslationError(f"undefined name {ident!r}") from None

    def expr(self, node) -> str:
        v = _const_value(node)
        if v is not None:
            return _c_float(v)
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.Call):
            if isinstance(node.func, ast.Name) and node.func.id == "wrap" and len(node.args) == 1 and not node.keywords:
                return self.expr(node.args[0])
            raise TranslationError("unsupported call")
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return f"(-{self.expr(node.operand)})"
            if isinstance(node.op, ast.UAdd):
                return self.expr(node.operand)
            raise TranslationError("unsupported unary operator")
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Pow):
                return self.power(node.left, node.right)
            if isinstance(node.op, (ast.Add, ast.Sub)):
                return self.chain(node, (ast.Add, ast.Sub), {ast.Add: "+", ast.Sub: "-"})
            if isinstance(node.op, (ast.Mult, ast.Div)):
                return self.chain(node, (ast.Mult, ast.Div), {ast.Mult: "*", ast.Div: "/"})
        raise TranslationError(f"unsupported expression {ast.dump(node)[:80]}")

    def chain(self, node, ops, symbols):
        # Left-nested chain a op b op c ... emitted flat (C is left-associative
        # as Python), avoiding deep recursion on long sums.
        right = []
        while isinstance(node, ast.BinOp) and isinstance(node.op, ops):
            right.append((symbols[type(node.op)], node.right))
            node = node.left
        parts = [self.expr(node)]
        for sym, r in reversed(right):
            parts.append(f" {sym} {self.expr(r)}")
        return "(" + "".join(parts) + ")"

    def power(self, base, exponent):
        b = self.expr(base)
        e = _const_value(exponent)
        if e is None:
            return f"pow({b}, {self.expr(exponent)})"
        if e == 0.5:
            return f"sqrt({b})"
        if float(e).is_integer() and 1 <= abs(e) <= MAX_EXPANDED_POWER:
            k = int(abs(e))
            prod = "(" + " * ".join([b] * k) + ")" if k > 1 else b
            return f"(1.0 / {prod})" if e < 0 else prod
        return f"pow({b}, {_c_float(e)})"


def translate(source: str, name: str | None = None):
    """C source of the generated function in ``source``.

    Returns
    -------
    (c_source, c_name, groups, min_sizes, n_outputs)
        ``groups`` are the argument group names in order, ``min_sizes`` the
        smallest admissible length of each group (largest index read + 1).
    """
    mod = ast.parse(source)
    funcs = [n for n in mod.body if isinstance(n, ast.FunctionDef)]
    if len(funcs) != 1:
        raise TranslationError("expected exactly one function")
    fn = funcs[0]
    if name is not None and fn.name != name:
        raise TranslationError(f"function is called {fn.name!r}, expected {name!r}")
    groups = [a.arg for a in fn.args.args]
    if not groups or groups[-1] != "wrap":
        raise TranslationError("last argument must be 'wrap'")
    groups = groups[:-1]
    gindex = {g: i for i, g in enumerate(groups)}
    min_sizes = [0] * len(groups)
    names: dict = {}
    tr = _Translator(names)
    body: list = []
    outputs = None
    for stmt in fn.body:
        if isinstance(stmt, ast.Assign):
            if len(stmt.targets) != 1 or not isinstance(stmt.targets[0], ast.Name):
                raise TranslationError("unsupported assignment")
            target = stmt.targets[0].id
            val = stmt.value
            if (
                isinstance(val, ast.Subscript)
                and isinstance(val.value, ast.Name)
                and val.value.id in gindex
                and isinstance(_const_value(val.slice), int)
            ):
                gi = gindex[val.value.id]
                k = _const_value(val.slice)
                if k < 0:
                    raise TranslationError("negative index")
                min_sizes[gi] = max(min_sizes[gi], k + 1)
                rhs = f"g{gi}[{k}*r{gi} + j*c{gi}]"
            else:
                rhs = tr.expr(val)
            cname = f"v_{target}"
            if target in names:  # re-assignment: new C variable
                cname = f"v{len(body)}_{target}"
            body.append(f"        const double {cname} = {rhs};")
            names[target] = cname
        elif isinstance(stmt, ast.Return):
            val = stmt.value
            if not isinstance(val, ast.Tuple):
                raise TranslationError("return must be a tuple")
            outputs = [tr.expr(e) for e in val.elts]
        elif isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
            continue  # docstring
        else:
            raise TranslationError(f"unsupported statement {type(stmt).__name__}")
    if outputs is None:
        raise TranslationError("no return statement")
    cfn = f"ancf_{fn.name}"
    params = ", ".join(f"const double* restrict g{i}, int s{i}" for i in range(len(groups)))
    lines = [
        "#include <math.h>",
        "",
        f"/* generated from pyomo_ancf function {fn.name}({', '.join(groups)}) */",
        f"void {cfn}(int n{', ' if params else ''}{params}, double* restrict out)",
        "{",
    ]
    for i in range(len(groups)):
        lines.append(f"    const long r{i} = s{i} ? (long)s{i} : 1L, c{i} = s{i} ? 1L : 0L;")
    lines.append("    for (long j = 0; j < n; ++j) {")
    lines.extend(body)
    for i, o in enumerate(outputs):
        lines.append(f"        out[{i}L*n + j] = {o};")
    lines.append("    }")
    lines.append("}")
    return "\n".join(lines) + "\n", cfn, groups, min_sizes, len(outputs)
