"""Base class of planar two-node ANCF elements: lazy symbolic derivation, disk cache,
vectorized numeric evaluation.

An element is derived once with sympy for symbolic nodal coordinates ``q`` and
symbolic geometric/material parameters ``p``; every element of a mesh then
evaluates the same generated code with its own numbers (Publication III,
Sect. 4.1: the symbolic cost does not grow with the number of elements).

Generated functions (all plain arithmetic, see :mod:`._codegen`):

``mass(p)``            ``M`` (nd, nd), ``Ng`` (nd, 2), ``m`` (1,)
``mass_p(p)``          ``dM/dp`` (np, nd, nd), ``dNg/dp`` (np, nd, 2), ``dm/dp`` (np,)
``elastic(q, p)``      ``Qe = dU/dq`` (nd,)
``elastic_q(q, p)``    ``Qe`` (nd,), ``K = dQe/dq`` (nd, nd)
``elastic_p(q, p)``    ``dQe/dp`` (nd, np)
``energy(q, p)``       ``U`` (1,)
``rotation(q)``        ``c`` (2, nd): gradient of the cross-section angle at node 1, 2
``rotation_q(q)``      ``dc/dq`` (2, nd, nd)

``nd`` is the number of element coordinates, ``np`` the number of parameters.
``Ng`` maps a gravity vector ``g`` (m/s^2) to generalized forces ``Qg = Ng g``.
How these functions are laid out, checked when loaded and evaluated on arrays is
:mod:`pyomo_ancf.ancf.generated_code`.
"""

from __future__ import annotations

import time as _time

import numpy as np
import sympy as sp

from pyomo_ancf.ancf.building_blocks import float_array
from pyomo_ancf.ancf.generated_code import code_problem, compile_code, evaluate_function, generate_code, output_sizes
from pyomo_ancf.native import cache
from pyomo_ancf.native.kernels import compile_function


class NotDerivedError(RuntimeError):
    """Raised when symbolic expressions are requested before the element was derived."""


class PlanarElement:
    """Common machinery of the planar ANCF elements.

    Subclasses define :attr:`kind`, :attr:`node_coordinates`, :attr:`parameter_names`,
    :attr:`slope_coordinates` and :meth:`_derive`, which returns the symbolic quantities.

    Derivation is lazy: the first numeric call (or :meth:`derive`) loads the
    generated code from the disk cache, or derives and stores it.  Symbolic
    expressions are available through :meth:`expression` only after that.
    """

    kind: str = "abstract"
    #: names of the coordinates of one node, in order
    node_coordinates: tuple[str, ...] = ()
    #: names of the element parameters (geometric and material symbols), in order
    parameter_names: tuple[str, ...] = ()
    #: per node, the local coordinate pairs whose norm must not vanish (slopes)
    slope_coordinates: tuple[tuple[str, tuple[int, int]], ...] = ()
    #: extra generated functions of a subclass: name -> argument groups
    extra_functions: dict = {}
    #: admissible parameter values, checked by the named numeric methods and
    #: :meth:`parameter_vector`: name -> (lower, upper, lower included, upper included)
    parameter_ranges: dict = {}

    def __init__(self, **options):
        self.options = dict(options)
        self._functions = None
        self._symbolic = None
        self.derivation_seconds = None
        self.load_seconds = None
        self.loaded_from_cache = None
        self._sources = {}
        self._kernels = {}

    # -- sizes ---------------------------------------------------------------
    @property
    def n_node_dofs(self) -> int:
        return len(self.node_coordinates)

    @property
    def n_dofs(self) -> int:
        return 2 * self.n_node_dofs

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    @property
    def q_symbols(self):
        # No assumptions on the symbols: assumption queries dominate derivation time.
        return sp.symbols(f"q0:{self.n_dofs}")

    @property
    def p_symbols(self):
        return tuple(sp.Symbol(n) for n in self.parameter_names)

    @property
    def cache_stem(self) -> str:
        return cache.cache_key(self.kind, self.options)

    def __repr__(self):
        opts = ", ".join(f"{k}={v!r}" for k, v in self.options.items())
        state = "derived" if self._functions is not None else "not derived yet"
        return f"{type(self).__name__}({opts}) [{state}]"

    # -- derivation ------------------------------------------------------------
    def _derive(self) -> dict:
        """Return ``{output_name: sympy.Matrix}`` for all outputs (subclass)."""
        raise NotImplementedError

    def _function_specs(self):
        """``{function: (arg_groups, [output names])}``."""
        q, p = self.q_symbols, self.p_symbols
        specs = {
            "mass": ({"p": p}, ["M", "Ng", "m"]),
            "mass_p": ({"p": p}, ["M_p", "Ng_p", "m_p"]),
            "elastic": ({"q": q, "p": p}, ["Qe"]),
            "elastic_q": ({"q": q, "p": p}, ["Qe", "K"]),
            "elastic_p": ({"q": q, "p": p}, ["Qe_p"]),
            "energy": ({"q": q, "p": p}, ["U"]),
            "rotation": ({"q": q}, ["c"]),
            "rotation_q": ({"q": q}, ["c_q"]),
        }
        specs.update(self._extra_specs())
        return specs

    def _extra_specs(self):
        return {}

    @property
    def is_derived(self) -> bool:
        """True once the generated code is loaded (from cache or a fresh derivation)."""
        return self._functions is not None

    def derive(self, force: bool = False):
        """Load the generated code from the cache, or derive and cache it.

        A damaged cache entry (see :mod:`pyomo_ancf.native.cache`) is rebuilt in place with one
        WARNING log line: the generated code from the cached symbolic quantities
        when those are intact (seconds), else by a full derivation.

        Parameters
        ----------
        force : bool
            Re-derive even when a cache entry exists (and overwrite it).

        Returns
        -------
        self
        """
        if self._functions is not None and not force:
            return self
        t0 = _time.perf_counter()
        code = None if force else cache.load(self.cache_stem, "code", self._code_problem)
        funcs = None
        if code is not None:
            try:
                funcs = compile_code(code)
                self.loaded_from_cache = True
            except Exception as err:  # source that does not execute: rebuild it
                cache.warn_damaged(cache.entry_path(self.cache_stem, "code"), f"generated source fails: {err}"[:200])
        if funcs is None:
            symbolic = None if force else cache.load(self.cache_stem, "sympy", self._symbolic_problem)
            if symbolic is None:
                symbolic = self._derive_all()
                cache.store(self.cache_stem, "sympy", symbolic)
            code = self._generate(symbolic)
            cache.store(self.cache_stem, "code", code)
            funcs = compile_code(code)
            self._symbolic = symbolic
            self.loaded_from_cache = False
            self.derivation_seconds = _time.perf_counter() - t0
        self._functions = funcs
        self._sources = {name: source for name, (source, _) in code.items()}
        self._kernels = {}
        self._sizes = {}
        for name, (_, outputs) in funcs.items():
            self._sizes[name] = output_sizes(outputs)
        self.load_seconds = _time.perf_counter() - t0
        return self

    def _code_problem(self, code):
        """Why ``code`` (an unpickled cache entry) is not this element's generated code, or ``None``."""
        return code_problem(code, self._function_specs())

    def _symbolic_problem(self, sym):
        """Why ``sym`` (an unpickled cache entry) is not this element's symbolic quantities, or ``None``."""
        if not isinstance(sym, dict):
            return f"expected a dict of sympy matrices, got {type(sym).__name__}"
        needed = {o for _, outs in self._function_specs().values() for o in outs}
        missing = sorted(needed - set(sym))
        if missing:
            return f"quantities {missing} are missing"
        for name in needed:
            val = sym[name]
            mats = val if isinstance(val, list) else [val]
            if not all(isinstance(m, sp.MatrixBase) for m in mats):
                return f"{name} is not a sympy Matrix"
        nd = self.n_dofs
        for name, shape in (("M", (nd, nd)), ("K", (nd, nd)), ("Qe", (nd, 1))):
            if sym[name].shape != shape:
                return f"{name} has shape {sym[name].shape}, expected {shape}"
        return None

    def _derive_all(self) -> dict:
        sym = self._derive()
        q, p = self.q_symbols, self.p_symbols
        # Design sensitivities are derived symbolically from the same expressions.
        M, Ng, m = sym["M"], sym["Ng"], sym["m"]
        sym["M_p"] = [M.diff(s) for s in p]
        sym["Ng_p"] = [Ng.diff(s) for s in p]
        sym["m_p"] = sp.Matrix([m[0].diff(s) for s in p])
        if "Qe_p" not in sym:
            sym["Qe_p"] = sym["Qe"].jacobian(p)
        c = sym["c"]
        sym["c_q"] = [c[j, :].jacobian(q) for j in range(2)]
        return sym

    def _generate(self, sym) -> dict:
        return generate_code(self._function_specs(), sym)

    # -- symbolic access -----------------------------------------------------------
    def expression(self, name: str):
        """Symbolic quantity ``name`` (a sympy Matrix or list of Matrices).

        Raises
        ------
        NotDerivedError
            if the element has not been derived (or loaded) yet.
        KeyError
            if this element has no quantity of that name.
        """
        if self._functions is None:
            raise NotDerivedError(
                f"{type(self).__name__}: symbolic quantity {name!r} does not exist yet; "
                "call .derive() first (numeric methods derive on first use)"
            )
        if self._symbolic is None:
            sym = cache.load(self.cache_stem, "sympy", self._symbolic_problem)
            if sym is None:  # removed or damaged since loading: re-derive and repair the entry
                sym = self._derive_all()
                cache.store(self.cache_stem, "sympy", sym)
            self._symbolic = sym
        if name not in self._symbolic:
            raise KeyError(
                f"{type(self).__name__} has no symbolic quantity {name!r}; "
                f"available: {sorted(self._symbolic)}"
            )
        return self._symbolic[name]

    # -- numeric evaluation ------------------------------------------------------
    def function(self, name: str):
        """Generated function ``name`` and its output layout ``[(output, shape), ...]``."""
        self.derive()
        if name not in self._functions:
            raise KeyError(
                f"{type(self).__name__} has no generated function {name!r}; "
                f"available: {sorted(self._functions)}"
            )
        return self._functions[name]

    def function_source(self, name: str) -> str:
        """The generated Python source of function ``name`` (what :meth:`kernel` compiles)."""
        self.function(name)
        return self._sources[name]

    def kernel(self, name: str):
        """Compiled C kernel of function ``name`` (compiled or loaded on first use), or ``None``.

        ``None`` means the numpy path is used: no C compiler, compilation failed,
        or ``PYOMO_ANCF_NO_C=1`` was set when the kernel was first requested.
        """
        self.function(name)
        if name not in self._kernels:
            self._kernels[name] = compile_function(name, self._sources[name])
        return self._kernels[name]

    def backend(self, name: str) -> str:
        """``"c"`` if :meth:`evaluate` runs function ``name`` compiled, else ``"numpy"``."""
        return "numpy" if self.kernel(name) is None else "c"

    def evaluate(self, name: str, *args, backend: str = "auto"):
        """Evaluate generated function ``name`` on numpy arrays, vectorized.

        The inputs are not checked (this is the multibody system's hot path): a
        vanishing slope or a zero length gives non-finite values.  The named
        methods (:meth:`elastic_force`, :meth:`stiffness`, ...) check them first.

        Parameters
        ----------
        name : str
            One of the functions listed in the module docstring.
        *args : array_like
            One per argument group, shape ``(group_size,)`` or ``(group_size, N)``
            for ``N`` evaluations at once (elements x time points).
        backend : {"auto", "c", "numpy"}
            ``"auto"`` uses the compiled C kernel when available (see
            :meth:`kernel`), ``"numpy"`` forces the Python/numpy path, ``"c"``
            requires the kernel (``RuntimeError`` if unavailable).

        Returns
        -------
        dict[str, numpy.ndarray]
            Each output with shape ``out_shape`` or ``out_shape + (N,)``.
        """
        fn, outputs = self.function(name)
        return evaluate_function(name, fn, outputs, self._sizes[name], args, backend, self.kernel)

    # -- input checks ----------------------------------------------------------------
    # The named methods below (mass_matrix, elastic_force, ...) check their inputs, so
    # that a zero slope, a zero length or a NaN parameter is an error naming it instead
    # of NaN results.  evaluate() does not: it is the multibody system's hot path, where
    # Ipopt's line search may probe such points and copes with the non-finite values.
    def check_parameters(self, p, what: str = "p") -> np.ndarray:
        """``p`` as a float array of shape ``(n_parameters,)`` or ``(n_parameters, ...)``, validated.

        Raises
        ------
        ValueError
            naming the parameter and its value when it is not finite or outside
            :attr:`parameter_ranges` (e.g. ``l <= 0``).
        """
        arr = float_array(what, p)
        if arr.ndim == 0 or arr.shape[0] != self.n_parameters:
            raise ValueError(
                f"{what}: expected {self.n_parameters} parameters {list(self.parameter_names)}, "
                f"got shape {arr.shape}"
            )
        for k, name in enumerate(self.parameter_names):
            vals = arr[k]
            bad = ~np.isfinite(vals)
            lo, hi, lo_in, hi_in = self.parameter_ranges.get(name, (-np.inf, np.inf, False, False))
            with np.errstate(invalid="ignore"):
                bad |= (vals < lo) | (vals > hi) | ((vals == lo) & (not lo_in)) | ((vals == hi) & (not hi_in))
            if np.any(bad):
                first = float(np.atleast_1d(vals)[np.atleast_1d(bad)][0])
                rng = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"
                raise ValueError(
                    f"{what}: parameter {name} of {type(self).__name__} must be finite and in {rng}, got {first!r}"
                )
        return arr

    def check_coordinates(self, q, what: str = "q") -> np.ndarray:
        """``q`` as a float array of shape ``(n_dofs,)`` or ``(n_dofs, ...)``, validated.

        Raises
        ------
        ValueError
            naming the coordinate when a value is not finite, or naming the node
            when a slope vector (:attr:`slope_coordinates`) vanishes: the angle and
            the bending strain divide by its length.
        """
        arr = float_array(what, q)
        if arr.ndim == 0 or arr.shape[0] != self.n_dofs:
            raise ValueError(f"{what}: expected {self.n_dofs} element coordinates, got shape {arr.shape}")
        finite = np.isfinite(arr)
        if not np.all(finite):
            k = int(np.argwhere(~finite.reshape(self.n_dofs, -1))[0][0])
            raise ValueError(
                f"{what}: coordinate {k} ({self._coordinate_name(k)}) is not finite: {np.ravel(arr[k])[:3].tolist()}"
            )
        for sname, (i, j) in self.slope_coordinates:
            norm = np.hypot(arr[i], arr[j])
            if np.any(norm < 1e-12):
                node = i // self.n_node_dofs  # 0 or 1, as in rotation_gradient(q, node)
                raise ValueError(
                    f"{what}: the slope {sname} of node {node} (coordinates {i}, {j}) vanishes "
                    f"(|{sname}| = {float(np.min(norm)):g}); the element is undefined there"
                )
        return arr

    def _coordinate_name(self, k: int) -> str:
        nn = self.n_node_dofs
        return f"node {k // nn} {self.node_coordinates[k % nn]}"

    # -- conveniences ---------------------------------------------------------------
    def parameter_vector(self, **values) -> np.ndarray:
        """Parameter vector ``p`` in :attr:`parameter_names` order from keyword values (validated)."""
        missing = [n for n in self.parameter_names if n not in values]
        extra = [n for n in values if n not in self.parameter_names]
        if missing or extra:
            raise ValueError(
                f"{type(self).__name__} parameters are {list(self.parameter_names)}; "
                f"missing {missing}, unknown {extra}"
            )
        out = np.empty(self.n_parameters)
        for k, n in enumerate(self.parameter_names):
            v = float_array(f"parameter_vector: {n}", values[n])
            if v.ndim != 0:
                raise ValueError(f"parameter_vector: {n} must be one number, got {values[n]!r}")
            out[k] = v
        return self.check_parameters(out, "parameter_vector")

    def mass_matrix(self, p):
        """Constant element mass matrix, shape (nd, nd) [kg, kg m, ...]."""
        return self.evaluate("mass", self.check_parameters(p))["M"]

    def elastic_force(self, q, p):
        """``Q_elast(q)``, shape (nd,) or (nd, N) [N]."""
        return self.evaluate("elastic", self.check_coordinates(q), self.check_parameters(p))["Qe"]

    def stiffness(self, q, p):
        """Tangent stiffness ``dQ_elast/dq``, shape (nd, nd) or (nd, nd, N)."""
        return self.evaluate("elastic_q", self.check_coordinates(q), self.check_parameters(p))["K"]

    def strain_energy(self, q, p):
        """Strain energy ``U(q)`` [J], scalar or shape (N,)."""
        return self.evaluate("energy", self.check_coordinates(q), self.check_parameters(p))["U"][0]

    def rotation_gradient(self, q, node: int):
        """``c = d theta / dq`` of the cross-section angle at ``node`` (0 or 1), shape (nd,)."""
        return self.evaluate("rotation", self.check_coordinates(q))["c"][self._node(node)]

    @staticmethod
    def _node(node) -> int:
        if isinstance(node, bool) or node not in (0, 1):
            raise ValueError(f"node: expected 0 or 1 (the element's two nodes), got {node!r}")
        return int(node)

    def rotation_angle(self, q, node: int):
        """Cross-section angle at ``node`` (0 or 1) [rad], in ``(-pi, pi]``."""
        raise NotImplementedError

    def reference_coordinates(self, length: float, start=(0.0, 0.0), angle: float = 0.0, height=None):
        """Element coordinates of the undeformed straight element, shape (nd,).

        ``length`` must be positive and finite, ``start`` two finite numbers and
        ``angle`` finite (``ValueError`` naming the argument otherwise).
        """
        raise NotImplementedError
