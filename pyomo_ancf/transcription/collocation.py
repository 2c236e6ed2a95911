"""The settings of full collocation with Pyomo.DAE: :class:`Collocation`.

:meth:`Collocation.transcribe` builds the open Pyomo model of a problem
(:class:`~pyomo_ancf.transcription.collocation_model.CollocationModel`, where the
components are described); :meth:`Collocation.solve` solves it, on a fixed mesh or, when
none is given, on meshes refined adaptively
(:class:`~pyomo_ancf.transcription.adaptive.AdaptiveMesh`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription.adaptive import AdaptiveMesh
from pyomo_ancf.transcription.collocation_model import PYOMO_SCHEMES, CollocationModel
from pyomo_ancf.transcription.switch_times import SwitchTimes

_FORMS = ("auto", "compact", "classic")


@dataclass(frozen=True)
class Collocation:
    """Pyomo.DAE collocation settings.

    Parameters
    ----------
    nfe : int, optional
        Number of finite elements, equidistant in ``tau``: a fixed mesh.  Neither ``nfe``
        nor ``mesh`` given (the default): :meth:`solve` refines the mesh adaptively to
        ``adaptive``'s tolerance (:class:`~pyomo_ancf.transcription.adaptive.AdaptiveMesh`).
    mesh : sequence of float, optional
        The finite elements' boundaries in ``tau``, increasing from 0 to 1: a fixed mesh
        that need not be equidistant (``nfe`` is then ``len(mesh) - 1``).
    adaptive : AdaptiveMesh
        The refinement :meth:`solve` runs when no mesh is given.
    ncp : int
        Collocation points per element.
    scheme : {'radau', 'legendre'}
    form : {'auto', 'classic', 'compact'}
        How the derivatives enter the NLP.  ``'auto'`` (default): the form the problem's
        dynamics ask for (``Dynamics.COLLOCATION_FORM``: compact for ODE models, classic
        for flexible multibody systems).  ``'classic'``: Pyomo.DAE's own form, ``dx`` an
        unknown with one ``dx_disc_eq`` row per state and point.
        ``'compact'``: the ODE rows use the derivative as the scheme defines it, a linear
        combination of the element's states (``model.dx_expr``), so ``dx`` is no unknown
        of the NLP and its rows ``dx_disc_eq`` are inactive (re-activated where a
        constraint of the user's refers to ``dx``); ``model.dx`` still exists and holds
        the derivative values after a solve; a running cost that is a number ``c``
        (minimum time) becomes ``c tf`` in the objective, without a cost state.  Both
        solve the same discrete equations (sizes and measurements: docs/problems.md).
    lifted : bool
        Carry a free ``tf`` and the spline nodes as one copy per finite element
        (``tf_elem[e]``, ``u_nodes_elem[e, j, k]``), each equal to its neighbour's
        (``tf_link``, ``u_nodes_link``), instead of one unknown that every row refers to.
        Every row then touches only its own element, the KKT matrix is banded, and the
        sparse factorization has no dense columns to carry through the whole mesh.
        ``model.tf`` and ``model.u_nodes`` stay the problem's unknowns (linked to element 0).
    switch_times : SwitchTimes, optional
        Phases of a free control's bang-bang solution, whose durations are unknowns
        (``model.phase_duration``), with the controls of their saturated arcs fixed
        (:mod:`~pyomo_ancf.transcription.switch_times`; the adaptive mesh's last pass).
        Needs a ``mesh`` whose boundaries include the phases'.  The Solution's points are
        where the phases put them (``tau = time / tf``), with ``info['switch_times']``.
    spline_form : {'dense', 'local', 'points'}
        How a spline control enters the rows (the same spline and optimum in each).
        ``'dense'`` (default): ``u`` at a point is an Expression of all ``k`` nodes.
        ``'local'``: of its segment's two node values and two scaled moments
        ``model.u_moments`` (with the spline's ``k`` moment rows ``model.u_moment_eq``).
        ``'points'``: ``u`` is an unknown at every point, tied to the nodes by one row each
        (``model.u_spline_eq``), so the dynamics rows refer to their own point only.
    state_bounds : bool
        Put the dynamics' own box bounds (``Dynamics.state_bounds``: for a flexible
        multibody system, its workspace) on the state variables at every point (default).
        They keep Ipopt's steps where the model means something; a point where one is active
        is no solution of the model: its status is ``'at_state_bounds'`` (the states in
        ``info['active_state_bounds']`` and the message).
    """

    nfe: int | None = None
    ncp: int = 3
    scheme: str = "radau"
    form: str = "auto"
    lifted: bool = False
    spline_form: str = "dense"
    state_bounds: bool = True
    mesh: tuple | None = None
    adaptive: AdaptiveMesh = AdaptiveMesh()
    switch_times: SwitchTimes | None = None

    def __post_init__(self):
        if self.mesh is not None:
            try:
                mesh = tuple(float(b) for b in self.mesh)
            except (TypeError, ValueError):
                raise ValueError(f"Collocation.mesh must be a sequence of numbers, got {self.mesh!r}") from None
            if len(mesh) < 2 or mesh[0] != 0.0 or mesh[-1] != 1.0 or not np.all(np.diff(mesh) > 0):
                raise ValueError(f"Collocation.mesh must increase strictly from 0 to 1, got {self.mesh!r}")
            if self.nfe is not None and self.nfe != len(mesh) - 1:
                raise ValueError(f"Collocation.nfe ({self.nfe!r}) does not match mesh, which has {len(mesh) - 1} "
                                 "elements")
            object.__setattr__(self, "mesh", mesh)
            object.__setattr__(self, "nfe", len(mesh) - 1)
        if self.nfe is not None and (not isinstance(self.nfe, (int, np.integer)) or self.nfe < 1):
            raise ValueError(f"Collocation.nfe must be a positive integer, got {self.nfe!r}")
        if not isinstance(self.adaptive, AdaptiveMesh):
            raise ValueError(f"Collocation.adaptive must be an AdaptiveMesh, got {self.adaptive!r}")
        if not isinstance(self.ncp, (int, np.integer)) or not 1 <= self.ncp <= 10:
            raise ValueError(f"Collocation.ncp must be an integer in 1..10, got {self.ncp!r}")
        if self.scheme not in PYOMO_SCHEMES:
            raise ValueError(f"Collocation.scheme must be one of {sorted(PYOMO_SCHEMES)}, got {self.scheme!r}")
        if self.form not in _FORMS:
            raise ValueError(f"Collocation.form must be one of {_FORMS}, got {self.form!r}")
        if self.spline_form not in ("dense", "local", "points"):
            raise ValueError(f"Collocation.spline_form must be 'dense', 'local' or 'points', got {self.spline_form!r}")
        if not isinstance(self.lifted, bool):
            raise ValueError(f"Collocation.lifted must be True or False, got {self.lifted!r}")
        if not isinstance(self.state_bounds, bool):
            raise ValueError(f"Collocation.state_bounds must be True or False, got {self.state_bounds!r}")
        if self.switch_times is not None:
            if not isinstance(self.switch_times, SwitchTimes):
                raise ValueError(f"Collocation.switch_times must be a SwitchTimes, got {self.switch_times!r}")
            if self.mesh is None:
                raise ValueError("Collocation.switch_times needs a mesh whose boundaries include the phases'")
            if self.lifted:
                raise ValueError("Collocation.switch_times and lifted=True cannot be combined")
            self.switch_times.phase_edges(self.mesh)

    @property
    def is_adaptive(self) -> bool:
        """No mesh given: :meth:`solve` refines one (``adaptive``)."""
        return self.nfe is None

    @property
    def boundaries(self) -> np.ndarray:
        """The finite elements' boundaries in ``tau``, shape ``(nfe + 1,)`` (a fixed mesh only)."""
        if self.nfe is None:
            raise ValueError("Collocation.boundaries: an adaptive collocation has no mesh before it is solved")
        return np.array(self.mesh) if self.mesh is not None else np.linspace(0.0, 1.0, self.nfe + 1)

    def replace(self, **changes) -> "Collocation":
        """A copy with ``changes`` (``mesh=`` replaces ``nfe``, and the reverse)."""
        fields = {f: getattr(self, f) for f in self.__dataclass_fields__}
        if "mesh" in changes and "nfe" not in changes:
            fields["nfe"] = None
        if "nfe" in changes and "mesh" not in changes:
            fields["mesh"] = None
        fields.update(changes)
        return Collocation(**fields)

    def transcribe(self, problem: OptimalControlProblem, initial_guess=None) -> "CollocationModel":
        """Build the Pyomo model (not solved); an adaptive collocation on its first mesh."""
        col = self.replace(nfe=self.adaptive.initial_nfe) if self.is_adaptive else self
        return CollocationModel(problem, col, initial_guess)

    def solve(
        self, problem: OptimalControlProblem, initial_guess=None, options: IpoptOptions | None = None
    ) -> Solution:
        """Transcribe and solve in one call; without a mesh, refine one adaptively (``adaptive``)."""
        if self.is_adaptive:
            return self.adaptive.solve(self, problem, initial_guess, options)
        return self.transcribe(problem, initial_guess).solve(options)
