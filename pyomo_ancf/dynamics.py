"""Dynamics in mass-matrix form, ``E(x, xi) dx/dt = F(x, u, xi)``, with two backends.

Every model in the package (a rigid robot derived with Lagrange's equations, an
assembled ANCF multibody system, a textbook double integrator) is handed to a
transcription as a :class:`Dynamics`.  A dynamics object knows how to

* write its equations onto Pyomo variables (the collocation side), and
* evaluate ``f = E^{-1} F`` and the Jacobians ``df/dx``, ``df/du``, ``df/dxi`` on
  numpy arrays (the shooting and verification side).

Both backends come from the same symbolic source, so a collocation solution and a
shooting re-simulation describe the same system.

:class:`SymbolicDynamics` covers any model given as sympy expressions; large
multibody systems implement the protocol element by element instead.
"""

from __future__ import annotations

import abc
from typing import Optional, Sequence

import numpy as np
from pyomo.common.dependencies import attempt_import

from pyomo_ancf import sympy_bridge

# deferred: sympy costs a quarter of a second to import, and `import pyomo_ancf` should not pay it
sp, _ = attempt_import("sympy")  # deferred (Pyomo's default)


class PointScale:
    """A time scale given per point: ``scale_at(PointScale(m), t) == m[t]``.

    Collocation passes one when ``tf`` is carried as one copy per finite element
    (``Collocation(lifted=True)``), so that each row refers to its own element's copy.
    """

    def __init__(self, mapping):
        self._mapping = mapping

    def __getitem__(self, t):
        return self._mapping[t]


def scale_at(scale, t):
    """The time scale of the rows at point ``t``: ``scale[t]`` for a :class:`PointScale`, else ``scale``."""
    return scale[t] if isinstance(scale, PointScale) else scale


class Dynamics(abc.ABC):
    """Abstract dynamics ``E(x, xi) dx/dt = F(x, u, xi)``.

    Subclasses set ``state_names``, ``control_names``, ``parameter_names``
    (design parameters ``xi``; may be empty), ``parameter_values`` (their
    nominal values), ``state_symbols``, ``control_symbols`` and
    ``parameter_symbols`` (one sympy symbol each, used to write objectives and
    constraints of a problem on this system), optionally ``control_units``, and
    implement the methods below.
    """

    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    parameter_names: tuple[str, ...] = ()
    parameter_values: np.ndarray = np.zeros(0)
    state_symbols: tuple[sp.Symbol, ...]
    control_symbols: tuple[sp.Symbol, ...]
    parameter_symbols: tuple[sp.Symbol, ...] = ()
    #: Units of the controls for figure labels, e.g. ``('N',)`` for a cart force;
    #: ``None`` where not given (see :func:`control_units_of` for the defaults).
    control_units: Optional[tuple[str, ...]] = None
    #: The unit of every control where ``control_units`` is not given; a family of models
    #: whose controls share one kind (the motors of a multibody system apply torques) says
    #: so here, so that this base class never needs to know its subclasses.
    default_control_unit: str = ""

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    # -- Pyomo backend ---------------------------------------------------
    @abc.abstractmethod
    def add_to_pyomo(self, block, time, x, dxdt, u, xi, scale):
        """Add ``E(x) dxdt = scale * F(x, u, xi)`` at every point of ``time``.

        Parameters
        ----------
        block : pyomo Block
            Where the constraint (and any helper ``Expression``) is added.
        time : pyomo.dae ContinuousSet
        x, dxdt : indexed by ``(t, i)``, ``i in range(n_states)``
            State variables and their ``DerivativeVar``.
        u : indexed by ``(t, j)``, ``j in range(n_controls)``
            Controls (Var or Expression).
        xi : indexed by ``l in range(n_parameters)`` (Var or Param), or an empty list.
        scale : float, scalar Var, or PointScale
            ``tf`` when time is normalized, 1 otherwise; a :class:`PointScale` gives
            each point its own (equal) copy of ``tf`` (use :func:`scale_at`).

        Returns
        -------
        Constraint indexed by ``(t, i)``: the equation for row ``i`` of ``E dx/dt``.
        """

    def state_bounds(self):
        """Box bounds that every physical state of this model lies in, or ``None``.

        :class:`~pyomo_ancf.transcription.Collocation` puts them on the state variables
        (``state_bounds=True``, the default), so that Ipopt's steps stay where the model
        means something: the domain of the model, not limits of the task (those are path
        constraints).  A point on one is no solution of the model, and the collocation gives it
        the status ``'at_state_bounds'``.

        Returns
        -------
        None or (lo, hi) : ndarray, shape (n_states,) each
            ``-inf`` / ``inf`` where a state is unbounded.
        """
        return None

    #: The collocation form this kind of model is measured to solve best in
    #: (``Collocation(form="auto")``; see :class:`~pyomo_ancf.transcription.Collocation`).
    COLLOCATION_FORM: str = "compact"

    #: Ipopt options this kind of model needs to converge (see :meth:`ipopt_settings`).
    IPOPT_SETTINGS: dict = {}

    def ipopt_settings(self, n_variables: int | None = None) -> dict:
        """Ipopt options the library chooses for collocations of this model.

        :class:`~pyomo_ancf.transcription.Collocation` and
        :func:`~pyomo_ancf.solver.solve_pyomo` apply them under the user's own
        ``IpoptOptions.extra`` (which win).  Empty for ordinary ODE models.

        Parameters
        ----------
        n_variables : int, optional
            Unknowns of the NLP the model ends up in (``solve_pyomo`` passes it), for
            settings that depend on the size of the problem.
        """
        return dict(self.IPOPT_SETTINGS)

    # -- numeric backend -------------------------------------------------
    @abc.abstractmethod
    def mass_matrix(self, x, xi=None) -> np.ndarray:
        """``E(x, xi)``, shape ``(n, n)``."""

    @abc.abstractmethod
    def force(self, x, u, xi=None) -> np.ndarray:
        """``F(x, u, xi)``, shape ``(n,)``."""

    @abc.abstractmethod
    def rhs(self, x, u, xi=None) -> np.ndarray:
        """``f = E^{-1} F``, shape ``(n,)``."""

    @abc.abstractmethod
    def jacobians(self, x, u, xi=None):
        """Return ``(f, f_x, f_u, f_xi)`` with shapes ``(n,), (n, n), (n, m), (n, p)``."""

    def compile(self):
        """The numeric form the shooting transcriptions integrate with: ``f``, ``f_x``, ``f_u``, ``f_xi``.

        Here :class:`~pyomo_ancf.compiled_dynamics.CompiledDynamics`, which calls :meth:`rhs`
        and :meth:`jacobians` one point at a time; a subclass with a faster form returns its
        own (:class:`SymbolicDynamics`: lambdified once; the multibody systems: vectorized).
        """
        from pyomo_ancf.compiled_dynamics import CompiledDynamics

        return CompiledDynamics(self)

    def design_vector(self, xi=None) -> np.ndarray:
        """The design parameters ``xi`` as a float array of shape ``(p,)``.

        ``None`` gives the nominal :attr:`parameter_values`; any other value must
        have ``p`` entries (a clear error names the expected parameters).
        """
        if xi is None:
            return np.asarray(self.parameter_values, dtype=float)
        xi = np.asarray(xi, dtype=float).reshape(-1)
        if xi.size != self.n_parameters:
            raise ValueError(
                f"xi: expected {self.n_parameters} design parameters "
                f"{list(self.parameter_names)}, got {xi.size}"
            )
        return xi

    # the short name used throughout the implementations of the protocol
    _xi = design_vector


def control_units_of(dynamics) -> list:
    """Units of the controls of ``dynamics``, for figure labels.

    Parameters
    ----------
    dynamics : Dynamics
        Any model of the package.

    Returns
    -------
    list of str
        One unit per control: ``dynamics.control_units`` when set; else the class's
        ``default_control_unit`` for every control (``'N m'`` for the motors of a
        :class:`~pyomo_ancf.multibody.FlexibleMultibodySystem`, which apply torques;
        ``''``, unknown, for the base class).
    """
    units = getattr(dynamics, "control_units", None)
    if units is not None:
        return [str(u) for u in units]
    return [str(getattr(dynamics, "default_control_unit", ""))] * dynamics.n_controls


def _check_distinct(states, controls, parameters):
    """Every symbol names one thing: a state, a control or a parameter, once.

    A repeated or shared symbol would make two variables one (a control equal to
    a state fails deep inside sympy at solve time), so it is refused here.
    """
    seen = {}
    for what, group in (("states", states), ("controls", controls), ("parameters", parameters)):
        for s in group:
            if s in seen:
                other = seen[s]
                where = f"twice in {what}" if other == what else f"in {what} and in {other}"
                raise ValueError(f"{what}: symbol {str(s)!r} appears {where}; every symbol must name one variable")
            seen[s] = what


def _solve_mass(E, rhs, x):
    """``E^{-1} rhs``, with an error naming the state where ``E`` is singular."""
    try:
        return np.linalg.solve(E, rhs)
    except np.linalg.LinAlgError:
        raise ValueError(
            f"mass matrix E(x) is singular at x = {np.asarray(x, dtype=float).reshape(-1).tolist()}: "
            "E dx/dt = F does not determine dx/dt there"
        ) from None


def _symbols(names: Sequence[str], given, what: str):
    if given is None:
        return tuple(sp.Symbol(n) for n in names)
    given = tuple(given)
    for s in given:
        if not isinstance(s, sp.Symbol):
            raise TypeError(f"{what}: expected sympy Symbols, got {s!r}")
    return given


class SymbolicDynamics(Dynamics):
    """Dynamics given as sympy expressions, ``E(x, xi) dx/dt = F(x, u, xi)``.

    Parameters
    ----------
    states : sequence of sympy.Symbol, length n
        The state ``x``.
    controls : sequence of sympy.Symbol, length m
        The control ``u``; may be empty (an unforced system).
    force : sequence of sympy expressions, length n
        ``F(x, u, xi)``; with ``mass=None`` this is ``f`` itself.
    mass : sympy Matrix (n, n), optional
        ``E(x, xi)``; must be invertible along trajectories.  Defaults to the
        identity.  The collocation side writes ``E dx/dt = F`` as it stands (no
        inverse); the numeric side solves with ``E`` at every evaluation.
    parameters : sequence of sympy.Symbol, length p, optional
        Design parameters ``xi``.
    parameter_values : sequence of float, length p
        Nominal values of ``xi``.
    control_units : sequence of str, length m, optional
        Units of the controls for figure labels, e.g. ``['N']``.

    Notes
    -----
    The symbolic Jacobians are formed once, on first numeric use, and cached.
    """

    def __init__(self, states, controls, force, mass=None, parameters=(), parameter_values=(), control_units=None):
        self.state_symbols = _symbols([], states, "states")
        self.control_symbols = _symbols([], controls, "controls")
        self.parameter_symbols = _symbols([], parameters, "parameters")
        self.state_names = tuple(str(s) for s in self.state_symbols)
        self.control_names = tuple(str(s) for s in self.control_symbols)
        self.parameter_names = tuple(str(s) for s in self.parameter_symbols)
        n, m, p = len(self.state_symbols), len(self.control_symbols), len(self.parameter_symbols)
        if n == 0:
            raise ValueError("states: at least one state is needed")
        _check_distinct(self.state_symbols, self.control_symbols, self.parameter_symbols)
        F = sp.Matrix(list(force))
        if F.shape != (n, 1):
            raise ValueError(f"force: expected {n} expressions (one per state), got {F.shape[0]}")
        E = sp.eye(n) if mass is None else sp.Matrix(mass)
        if E.shape != (n, n):
            raise ValueError(f"mass: expected shape ({n}, {n}), got {E.shape}")
        allowed = set(self.state_symbols) | set(self.control_symbols) | set(self.parameter_symbols)
        for name, expr in (("force", F), ("mass", E)):
            extra = expr.free_symbols - allowed
            if extra:
                raise ValueError(
                    f"{name}: symbols {sorted(map(str, extra))} are neither states, controls nor parameters"
                )
        if len(parameter_values) != p:
            raise ValueError(f"parameter_values: expected {p} values, got {len(parameter_values)}")
        self.parameter_values = np.asarray(parameter_values, dtype=float)
        if not np.all(np.isfinite(self.parameter_values)):
            raise ValueError(f"parameter_values: must be finite, got {self.parameter_values.tolist()}")
        if control_units is not None:
            control_units = tuple(str(c) for c in control_units)
            if len(control_units) != m:
                raise ValueError(f"control_units: expected {m} units (one per control), got {len(control_units)}")
        self.control_units = control_units
        self.F = F
        self.E = E
        self.identity_mass = mass is None
        self._numeric = None
        if not self.identity_mass and not (E.free_symbols - set(self.parameter_symbols)):
            # a mass matrix that does not depend on the state is checked now, at the nominal xi
            En = np.asarray(E.subs(dict(zip(self.parameter_symbols, self.parameter_values))).evalf(), dtype=float)
            rank = np.linalg.matrix_rank(En) if np.all(np.isfinite(En)) else -1
            if rank < n:
                raise ValueError(
                    f"mass: E is singular (rank {rank} of {n}) at the nominal parameters: "
                    f"E dx/dt = F does not determine dx/dt; E = {En.tolist()}"
                )

    # -- Pyomo -----------------------------------------------------------
    def add_to_pyomo(self, block, time, x, dxdt, u, xi, scale):
        import pyomo.environ as pyo

        n, m, p = self.n_states, self.n_controls, self.n_parameters
        args = (*self.state_symbols, *self.control_symbols, *self.parameter_symbols)
        F = [sympy_bridge.to_pyomo_function(args, self.F[i]) for i in range(n)]
        E = [[sympy_bridge.to_pyomo_function(args, self.E[i, j]) for j in range(n)] for i in range(n)]
        nonzero = [[self.E[i, j] != 0 for j in range(n)] for i in range(n)]

        def rule(b, t, i):
            vals = [x[t, a] for a in range(n)] + [u[t, j] for j in range(m)] + [xi[l] for l in range(p)]
            lhs = sum(E[i][j](*vals) * dxdt[t, j] for j in range(n) if nonzero[i][j])
            return lhs == scale_at(scale, t) * F[i](*vals)

        con = pyo.Constraint(time, range(n), rule=rule)
        block.add_component(sympy_bridge.unique_name(block, "ode"), con)
        return con

    # -- numeric ---------------------------------------------------------
    def _compile(self):
        if self._numeric is not None:
            return self._numeric
        args = (*self.state_symbols, *self.control_symbols, *self.parameter_symbols)
        xs, us, ps = self.state_symbols, self.control_symbols, self.parameter_symbols
        Fx = self.F.jacobian(xs) if xs else sp.zeros(self.n_states, 0)
        Fu = self.F.jacobian(us) if us else sp.zeros(self.n_states, 0)
        Fp = self.F.jacobian(ps) if ps else sp.zeros(self.n_states, 0)
        def lam(M):
            return sympy_bridge.to_numpy_function(args, M)

        num = {"F": lam(self.F), "Fx": lam(Fx), "Fu": lam(Fu), "Fp": lam(Fp)}
        if not self.identity_mass:
            num["E"] = lam(self.E)
            # dE/dx_k and dE/dxi_l as stacked matrices: the product rule for E^{-1}F.
            num["Ex"] = [lam(self.E.diff(s)) for s in xs]
            num["Ep"] = [lam(self.E.diff(s)) for s in ps]
            num["E_const_x"] = all(self.E.diff(s).is_zero_matrix for s in xs)
        self._numeric = num
        return num

    def _args(self, x, u, xi):
        x = np.asarray(x, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        if x.size != self.n_states:
            raise ValueError(f"x: expected {self.n_states} states, got {x.size}")
        if u.size != self.n_controls:
            raise ValueError(f"u: expected {self.n_controls} controls, got {u.size}")
        return (*x, *u, *self._xi(xi))

    def _mass_function(self):
        # E alone, without the Jacobians _compile forms: collocation's costates need only E
        if self._numeric is not None:
            return self._numeric["E"]
        if getattr(self, "_mass_fn", None) is None:
            args = (*self.state_symbols, *self.control_symbols, *self.parameter_symbols)
            self._mass_fn = sympy_bridge.to_numpy_function(args, self.E)
        return self._mass_fn

    def mass_matrix(self, x, xi=None):
        if self.identity_mass:
            return np.eye(self.n_states)
        args = self._args(x, np.zeros(self.n_controls), xi)
        return np.asarray(self._mass_function()(*args), dtype=float).reshape(self.n_states, self.n_states)

    def force(self, x, u, xi=None):
        num = self._compile()
        return np.asarray(num["F"](*self._args(x, u, xi)), dtype=float).reshape(-1)

    def rhs(self, x, u, xi=None):
        F = self.force(x, u, xi)
        if self.identity_mass:
            return F
        return _solve_mass(self.mass_matrix(x, xi), F, x)

    def compile(self):
        """``F``, its Jacobians and ``E`` lambdified once, the mass matrix classified
        (:class:`~pyomo_ancf.compiled_dynamics.CompiledSymbolicDynamics`)."""
        from pyomo_ancf.compiled_dynamics import CompiledSymbolicDynamics

        return CompiledSymbolicDynamics(self)

    def jacobians(self, x, u, xi=None):
        num = self._compile()
        n, m, p = self.n_states, self.n_controls, self.n_parameters
        args = self._args(x, u, xi)
        F = np.asarray(num["F"](*args), dtype=float).reshape(n)
        Fx = np.asarray(num["Fx"](*args), dtype=float).reshape(n, n)
        Fu = np.asarray(num["Fu"](*args), dtype=float).reshape(n, m)
        Fp = np.asarray(num["Fp"](*args), dtype=float).reshape(n, p)
        if self.identity_mass:
            return F, Fx, Fu, Fp
        E = np.asarray(num["E"](*args), dtype=float).reshape(n, n)
        f = _solve_mass(E, F, x)
        # d(E^{-1}F)/ds = E^{-1} (dF/ds - dE/ds f)
        if not num["E_const_x"]:
            Fx = Fx - np.column_stack(
                [np.asarray(dE(*args), dtype=float).reshape(n, n) @ f for dE in num["Ex"]]
            )
        if p:
            Fp = Fp - np.column_stack(
                [np.asarray(dE(*args), dtype=float).reshape(n, n) @ f for dE in num["Ep"]]
            )
        sol = _solve_mass(E, np.hstack([Fx, Fu, Fp]), x)
        return f, sol[:, :n], sol[:, n : n + m], sol[:, n + m :]
