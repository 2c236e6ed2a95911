"""Ipopt's multipliers of one collocation mesh carried to another mesh of the same problem.

A finer mesh is another NLP, but its multipliers approximate the same functions of
time.  A collocation row at a point with quadrature weight ``w`` (element length times
the point's weight) has a multiplier ``w lambda(tau)``, with ``lambda`` a costate-like
density that the mesh only samples (``CollocationModel.costates`` reads the states'
costates this way); the bound multiplier of an unknown at a point is such a density
too.  :class:`MeshMultipliers` keeps, for every row and bounded unknown of a solved
mesh, that density against time; :meth:`MeshMultipliers.onto` interpolates it at the
points of another mesh and multiplies by the weights there.  Ipopt then starts from
them (``warm_start_init_point``) and skips its least-squares estimate of the first
multipliers, which at 300,000 unknowns costs as much as eight iterations.

What a component's entries are is read from its index:

- indexed by a time point first (``ode[t, i]``, ``x[t, i]``, ``path[t, r]``): the
  density at an active point (one with a quadrature weight); at a point without one
  (Legendre's element boundaries, where continuity rows sit) the value itself;
- indexed by the finite element first (``tf_link[e]``, ``u_elem[e, j]``): a row whose
  name ends in ``_link`` ties an element to its left neighbour (element 0: to the
  problem's own unknown) and its multiplier is a running sum over the elements from
  there on, so it is carried by the element's start as it is; any other
  element-local entry scales with the element length;
- anything else (``final[r]``, ``tf``, ``u_nodes[j, k]``): the same index on both meshes.

An entry of the new mesh that the old one has no counterpart for starts at zero
(``MappedMultipliers.unmatched`` counts them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pyomo_ancf.solver.report import Multipliers

#: Components of a CollocationModel indexed by the finite element first (lifted final time and
#: spline nodes, piecewise-constant controls).
ELEMENT_COMPONENTS = frozenset({"tf_elem", "tf_link", "u_nodes_elem", "u_nodes_link", "u_elem"})


@dataclass(frozen=True)
class MeshMultipliers:
    """The multipliers of one solved collocation mesh as functions of time (plain data).

    Attributes
    ----------
    signature : tuple
        What must agree for another mesh to use them: states, controls, parameters,
        the state names, scheme and points per element.
    nfe : int
        Finite elements of the mesh they come from.
    at_points : dict
        ``(kind, component, tail) -> (tau (K,), values (K,), density (K,) bool)`` for
        entries indexed by a time point: ``kind`` one of ``'rows'``, ``'lower'``, ``'upper'``;
        ``tail`` the rest of the index; ``density`` says which values are divided by
        their point's weight.
    at_elements : dict
        ``(kind, component, tail) -> (element starts (E,), element lengths (E,), values (E,))``.
    elsewhere : dict
        ``(kind, component, index) -> value`` for everything else.
    """

    signature: tuple
    nfe: int
    at_points: dict = field(default_factory=dict)
    at_elements: dict = field(default_factory=dict)
    elsewhere: dict = field(default_factory=dict)

    @classmethod
    def of(cls, cm, interface, multipliers: Multipliers) -> "MeshMultipliers":
        """Read the multipliers of a solve of ``cm`` (a CollocationModel) in the order of ``interface``."""
        nlp = interface.nlp
        sources = (
            ("rows", nlp.get_pyomo_constraints(), multipliers.constraints),
            ("lower", interface.variables, multipliers.lower),
            ("upper", interface.variables, multipliers.upper),
        )
        points, elements, elsewhere = {}, {}, {}
        layout = _Layout(cm)
        for kind, components, values in sources:
            values = np.asarray(values, dtype=float)
            for comp, value in zip(components, values):
                if kind != "rows" and not _has_bound(comp, kind):
                    continue  # the bound multiplier of an unknown without that bound is zero
                where, name, tail, at = layout.classify(comp)
                if where == "point":
                    w = layout.weights.get(at)
                    entry = points.setdefault((kind, name, tail), ([], [], []))
                    entry[0].append(at)
                    entry[1].append(value / w if w else value)
                    entry[2].append(bool(w))
                elif where == "element":
                    entry = elements.setdefault((kind, name, tail), ([], [], []))
                    entry[0].append(layout.fe[at])
                    entry[1].append(layout.fe[at + 1] - layout.fe[at])
                    entry[2].append(value)
                else:
                    elsewhere[(kind, name, tail)] = float(value)
        return cls(
            signature=_signature(cm),
            nfe=int(cm.collocation.nfe),
            at_points={k: _sorted_arrays(v) for k, v in points.items()},
            at_elements={k: _sorted_arrays(v) for k, v in elements.items()},
            elsewhere=elsewhere,
        )

    def onto(self, cm, interface) -> "MappedMultipliers":
        """Multipliers for the NLP ``interface`` of ``cm``, another mesh of the same problem.

        Raises
        ------
        ValueError
            When ``cm`` is not a mesh of the problem these came from (the message names what differs).
        """
        mine, theirs = self.signature, _signature(cm)
        if mine != theirs:
            names = ("states", "controls", "parameters", "state names", "scheme", "points per element")
            diff = [f"{n}: {a!r} here, {b!r} there" for n, a, b in zip(names, mine, theirs) if a != b]
            raise ValueError("MeshMultipliers.onto: the multipliers belong to another problem (" + "; ".join(diff)
                             + ")")
        nlp = interface.nlp
        layout = _Layout(cm)
        out, unmatched = {}, 0
        for kind, components in (("rows", nlp.get_pyomo_constraints()), ("lower", interface.variables),
                                 ("upper", interface.variables)):
            vals = np.zeros(len(components))
            # the entries of one (kind, component, tail) are interpolated together, in one call
            groups = {}
            for r, comp in enumerate(components):
                if kind != "rows" and not _has_bound(comp, kind):
                    continue
                where, name, tail, at = layout.classify(comp)
                if where == "elsewhere":
                    value = self.elsewhere.get((kind, name, tail))
                    if value is None:
                        unmatched += 1
                    else:
                        vals[r] = value
                    continue
                rows, ats = groups.setdefault((where, (kind, name, tail)), ([], []))
                rows.append(r)
                ats.append(at)
            for (where, key), (rows, ats) in groups.items():
                source = (self.at_points if where == "point" else self.at_elements).get(key)
                if source is None:
                    unmatched += len(rows)
                    continue
                rule = _at_points if where == "point" else _at_elements
                carried = rule(source, key[1], layout, np.asarray(ats))
                found = ~np.isnan(carried)
                unmatched += int(np.count_nonzero(~found))
                vals[np.asarray(rows)[found]] = carried[found]
            out[kind] = vals
        return MappedMultipliers(Multipliers(out["rows"], out["lower"], out["upper"]), unmatched, from_nfe=self.nfe)


def start_multipliers(cm, warm_start, interface, multipliers) -> tuple:
    """Ipopt's first multipliers for a solve of the collocation model ``cm``.

    ``warm_start`` as :meth:`CollocationModel.solve
    <pyomo_ancf.transcription.collocation_model.CollocationModel.solve>` takes it;
    ``interface`` and ``multipliers`` are those of ``cm``'s last solve (None before one).
    Returns ``(interface, multipliers, mapped, mapping_seconds, written)``: the NLP
    interface to solve with (``written``: made here), the multipliers to start from, the
    :class:`MappedMultipliers` when they were carried, and the time the carrying took [s].
    """
    from pyomo_ancf.solver.nlp_interface import NLPInterface

    carry, mapped, mapping_seconds, written = None, None, 0.0, False
    t0 = time.perf_counter()
    if isinstance(warm_start, MeshMultipliers):
        carry, multipliers = warm_start, None
    elif warm_start:
        if multipliers is None:
            raise ValueError("CollocationModel.solve: warm_start=True needs an earlier solve of this model")
        if not interface.matches(cm.model):
            # rows were added or removed since (a proximal term taken off): a new NLP of the
            # same mesh, so carry the multipliers by component and index; new rows start at zero
            carry = MeshMultipliers.of(cm, interface, multipliers)
            interface = None
    else:
        multipliers = None
    if carry is not None:
        # the mapping needs this NLP's order of rows and unknowns: write the interface first
        if interface is None or not interface.matches(cm.model):
            interface, written = NLPInterface(cm.model), True
        mapped = carry.onto(cm, interface)
        multipliers = mapped.multipliers
        mapping_seconds = time.perf_counter() - t0
    return interface, multipliers, mapped, mapping_seconds, written


def _at_points(source, name, layout, ats):
    """``source`` (tau, values, density) at the time points ``ats`` of the new mesh; nan where
    it has no entry of the kind the point needs."""
    tau, values, density = source
    ats = ats.astype(float)
    w = np.array([layout.weights.get(t, 0.0) for t in ats])
    weighted = w > 0
    out = np.full(ats.size, np.nan)
    # a point with a weight takes the density times its weight, one without the value itself
    for here, there in ((weighted, density), (~weighted, ~density)):
        if np.any(here) and np.any(there):
            out[here] = np.interp(ats[here], tau[there], values[there])
    out[weighted] *= w[weighted]
    return out


def _at_elements(source, name, layout, ats):
    """``source`` (starts, lengths, values) on the finite elements ``ats`` of the new mesh."""
    starts, lengths, values = source
    ats = ats.astype(int)
    begin, length = layout.fe[ats], layout.fe[ats + 1] - layout.fe[ats]
    if name.endswith("_link"):
        # element 0's row ties the first copy to the problem's unknown, every other one to
        # its left neighbour: its multiplier is the running sum over the elements from there
        # to the end, a function of the element's start that is zero at the end
        if starts.size < 2:
            return np.full(ats.size, float(values[0]))
        out = np.interp(begin, np.append(starts[1:], layout.fe[-1]), np.append(values[1:], 0.0))
        out[ats == 0] = values[0]
        return out
    e = np.clip(np.searchsorted(starts, begin + 0.5 * length, side="right") - 1, 0, starts.size - 1)
    return values[e] * length / lengths[e]


@dataclass(frozen=True)
class MappedMultipliers:
    """Multipliers carried onto a mesh: ``multipliers`` for ``solve_pyomo``, and how many entries had no source."""

    multipliers: Multipliers
    unmatched: int
    from_nfe: int


class _Layout:
    """Where an NLP entry of a CollocationModel sits: at a time point, on a finite element, or neither."""

    def __init__(self, cm):
        self.tau = {float(t) for t in cm.tau}
        self.weights = cm._weights
        self.fe = np.asarray(cm.finite_elements, dtype=float)
        self._names = {}  # a component's full name, built once (not once per entry)

    def classify(self, comp):
        parent = comp.parent_component()
        name = self._names.get(id(parent))
        if name is None:
            name = self._names[id(parent)] = parent.name
        index = comp.index()
        if index is None:
            return "elsewhere", name, (), None
        index = index if isinstance(index, tuple) else (index,)
        first = index[0]
        if isinstance(first, float) and first in self.tau:
            return "point", name, index[1:], first
        if isinstance(first, (int, np.integer)) and not isinstance(first, bool) and self._by_element(parent):
            return "element", name, index[1:], int(first)
        return "elsewhere", name, index, None

    @staticmethod
    def _by_element(parent):
        # the components the transcription indexes by finite element (a count of rows or
        # controls can equal nfe by chance, so the index alone does not tell)
        return parent.local_name in ELEMENT_COMPONENTS


def _has_bound(var, kind) -> bool:
    return (var.lb if kind == "lower" else var.ub) is not None


def _signature(cm) -> tuple:
    pb, col = cm.problem, cm.collocation
    return (pb.n_states, pb.n_controls, pb.n_parameters, tuple(pb.dynamics.state_names), col.scheme, col.ncp)


def _sorted_arrays(entry):
    order = np.argsort(np.asarray(entry[0], dtype=float), kind="stable")
    return tuple(np.asarray(part)[order] for part in entry)
