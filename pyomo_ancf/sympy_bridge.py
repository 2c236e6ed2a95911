"""Turn sympy expressions into Pyomo expressions and numpy callables.

One symbolic source feeds both backends: :func:`to_pyomo_function` maps the
elementary functions onto Pyomo's intrinsic functions (so the NL writer sees
``sin``, ``cos``, ... and Ipopt gets exact derivatives), :func:`to_numpy_function`
lambdifies with numpy; :func:`tf_symbol` is the final time's symbol.
"""

from __future__ import annotations

import numpy as np
from pyomo.common.dependencies import attempt_import

# deferred: sympy costs a quarter of a second to import, and `import pyomo_ancf` should not pay it
sp, _ = attempt_import("sympy")  # deferred (Pyomo's default)


def tf_symbol():
    """The final time as a sympy symbol (``tf``, positive), for Mayer terms; also ``pyomo_ancf.TF``.

    A function, so that importing the package does not import sympy; sympy returns the
    same symbol for the same name and assumptions, so every call gives ``TF``.
    """
    return sp.Symbol("tf", positive=True)


def _pyomo_modules():
    import pyomo.environ as pyo

    return [
        {
            "sin": pyo.sin,
            "cos": pyo.cos,
            "tan": pyo.tan,
            "asin": pyo.asin,
            "acos": pyo.acos,
            "atan": pyo.atan,
            "exp": pyo.exp,
            "log": pyo.log,
            "sqrt": pyo.sqrt,
            "sinh": pyo.sinh,
            "cosh": pyo.cosh,
            "tanh": pyo.tanh,
            "pi": np.pi,
            "E": np.e,
        },
        "math",
    ]


def to_pyomo_function(args, expr):
    """Callable ``g(*pyomo_objects) -> pyomo expression`` for one scalar sympy ``expr``.

    Constants come back as floats; functions outside the elementary set raise
    ``NameError`` at call time with the function's name.
    """
    expr = sp.sympify(expr)
    if expr.is_number:
        value = float(expr)
        return lambda *a: value
    return sp.lambdify(args, expr, modules=_pyomo_modules(), cse=False)


def to_numpy_function(args, expr):
    """Numpy callable of a scalar or matrix sympy expression (common subexpressions shared)."""
    return sp.lambdify(args, expr, modules="numpy", cse=True)


def unique_name(block, base: str) -> str:
    """A component name on ``block`` starting with ``base`` that is not taken yet: ``base``, ``base_1``, ...

    Pyomo's ``pyomo.common.modeling.unique_component_name`` makes the same check (no
    component and no attribute of that name) but appends random digits on a collision;
    this one counts up, so a model's names (in ``pprint``, solver labels and logs) are the
    same on every run.
    """

    def free(name):
        return block.component(name) is None and not hasattr(block, name)

    if free(base):
        return base
    i = 1
    while not free(f"{base}_{i}"):
        i += 1
    return f"{base}_{i}"
