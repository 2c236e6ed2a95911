"""Generate plain-arithmetic Python source from sympy expressions.

The generated functions use only ``+ - * / **`` on their inputs, so one source
serves both backends: called with numpy arrays it evaluates element quantities
vectorized over elements and time points; called with Pyomo variables it builds
Pyomo expressions.  Common subexpressions (``sympy.cse``) become local
temporaries, each passed through a ``wrap`` hook: identity for numpy, a named
Pyomo ``Expression`` for the Pyomo backend so the NL file stays small.
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.str import StrPrinter


class _ArithmeticPrinter(StrPrinter):
    """Prints numbers as Python floats and powers as ``(b)**(e)``."""

    def _print_Rational(self, expr):
        return repr(float(expr))

    def _print_Integer(self, expr):
        return repr(float(expr)) if abs(int(expr)) > 2**52 else str(int(expr))

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp == sp.Rational(1, 2):
            return f"({self._print(base)})**0.5"
        if exp == -1:
            return f"(1.0/({self._print(base)}))"
        if exp.is_Integer:
            return f"({self._print(base)})**{int(exp)}"
        return f"({self._print(base)})**({self._print(exp)})"

    def _print_Pi(self, expr):
        return repr(float(sp.pi))


def generate(name: str, arg_groups: dict, outputs) -> str:
    """Source of ``def name(<groups...>, wrap): ... return (out0, out1, ...)``.

    Parameters
    ----------
    name : str
        Function name.
    arg_groups : dict[str, sequence of sympy.Symbol]
        Each group becomes one positional argument, indexed ``arg[k]`` inside.
    outputs : sequence of sympy expressions
        Flattened outputs, returned as a tuple in this order (numbers stay floats).
    """
    printer = _ArithmeticPrinter()
    outputs = [sp.sympify(o) for o in outputs]
    replacements, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("_t"), order="none")
    used = set()
    for _, e in replacements:
        used |= e.free_symbols
    for e in reduced:
        used |= e.free_symbols
    lines = [f"def {name}({', '.join(arg_groups)}, wrap):"]
    for group, symbols in arg_groups.items():
        for k, s in enumerate(symbols):
            if s in used:
                lines.append(f"    {s.name} = {group}[{k}]")
    for sym, e in replacements:
        lines.append(f"    {sym.name} = wrap({printer.doprint(e)})")
    outs = []
    for e in reduced:
        outs.append(repr(float(e)) if e.is_number else printer.doprint(e))
    lines.append("    return (" + ", ".join(outs) + ("," if len(outs) == 1 else "") + ")")
    return "\n".join(lines) + "\n"


def compile_source(name: str, source: str):
    """Execute generated ``source`` and return the function called ``name``."""
    namespace: dict = {}
    exec(compile(source, f"<pyomo_ancf generated {name}>", "exec"), namespace)
    return namespace[name]
