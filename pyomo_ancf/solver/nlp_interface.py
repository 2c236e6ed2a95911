"""The hand-over of a Pyomo model to Ipopt, :class:`NLPInterface`: reused while the model's structure is unchanged."""

from __future__ import annotations

import enum
import numbers


class NLPInterface:
    """The NLP Ipopt sees for one Pyomo model, kept for re-solves of the same structure.

    Writing it (the NL file, the ASL structures, PyNumero's maps) is the "hand-over" of a
    solve.  A later solve of the same model reuses it while the structure it was written
    from is unchanged (:meth:`matches`: the same active constraints, objective and named
    expressions, each still holding the expression it was written from, and the same
    mutable Param values); the start point and the variable bounds are taken from the
    model at every solve.

    Fixed Vars are written as variables whose two bounds equal their value, so that a
    new fixed value (an initial state, a fixed design parameter or final time) is a new
    pair of bounds, not a new NLP; Ipopt takes such variables out of the problem
    (its default ``fixed_variable_treatment = make_parameter``), so the iterations are
    those of the NLP with the values substituted.

    Parameters
    ----------
    model : pyomo ConcreteModel
        With exactly one active objective.
    """

    def __init__(self, model):
        import pyomo.environ as pyo
        from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

        self.model = model
        fixed = [v for v in model.component_data_objects(pyo.Var, descend_into=True) if v.fixed and v.value is not None]
        saved = [(v, v.lower, v.upper) for v in fixed]
        for v in fixed:
            value = v.value
            v.unfix()
            v.setlb(value)
            v.setub(value)
        self.grey_boxes = _grey_boxes(model)
        try:
            if self.grey_boxes:
                # compiled model parts (pyomo_ancf.multibody.grey_box_forces): PyNumero's NLP of the
                # ASL part and the grey boxes together
                self.nlp = _GreyBoxNLP(model)
            else:
                self.nlp = PyomoNLP(model)
        finally:
            for v, lower, upper in saved:
                v.lower, v.upper = lower, upper
                v.fix()
        self.variables = self.nlp.get_pyomo_variables()
        self._structure = _model_structure(model)

    def matches(self, model) -> bool:
        """True when ``model`` is the model this was written from and its structure is unchanged."""
        return model is self.model and _same_structure(self._structure, _model_structure(model))

    def n_fixed(self) -> int:
        """NLP variables that are fixed in the model now (Ipopt removes them)."""
        return sum(1 for v in self.variables if v.fixed)

    def current(self):
        """The NLP with the model's current values as start and its current bounds (fixed: value)."""
        import numpy as np

        _start_grey_box_outputs(self.grey_boxes)
        n = len(self.variables)
        x0, lb, ub = np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf)
        for k, v in enumerate(self.variables):
            value = v.value
            if value is not None:
                x0[k] = value
            if v.fixed:
                if value is None:
                    raise ValueError(f"Var {v.name} is fixed but has no value")
                lb[k] = ub[k] = value
            else:
                lo, up = v.lb, v.ub
                if lo is not None:
                    lb[k] = lo
                if up is not None:
                    ub[k] = up
        if np.any(ub < lb):
            bad = [self.variables[k].name for k in np.flatnonzero(ub < lb)[:5]]
            raise ValueError(f"Vars with a lower bound above the upper bound: {bad}")
        return _StartedNLP(self.nlp, x0, lb, ub)


class _StartedNLP:
    """A PyomoNLP seen with another start point and other variable bounds (everything else passes through)."""

    def __init__(self, nlp, x0, lb, ub):
        self._nlp = nlp
        x0.flags.writeable = lb.flags.writeable = ub.flags.writeable = False
        self._x0, self._lb, self._ub = x0, lb, ub

    def init_primals(self):
        return self._x0

    def primals_lb(self):
        return self._lb

    def primals_ub(self):
        return self._ub

    def __getattr__(self, name):
        return getattr(self._nlp, name)


def _grey_boxes(model):
    """The active ``ExternalGreyBoxBlock`` data of ``model`` (empty without PyNumero's grey boxes in it)."""
    from pyomo.contrib.pynumero.interfaces.external_grey_box import ExternalGreyBoxBlock

    return [data for blk in model.component_objects(ExternalGreyBoxBlock, descend_into=True)
            for data in blk.values() if data.active]


def _start_grey_box_outputs(grey_boxes):
    """Set the output Vars of the grey boxes that can compute them from their inputs' values.

    The outputs are unknowns of the NLP: without this their start would be whatever the
    model held (zeros after the transcription), and Ipopt would begin far off the output
    rows, elsewhere than from the same start written as expressions.
    """
    for data in grey_boxes:
        ex = data.get_external_model()
        consistent = getattr(ex, "consistent_outputs", None)
        if consistent is None:
            continue
        values = [v.value for v in data.inputs.values()]
        if any(v is None for v in values):
            continue
        for var, value in zip(data.outputs.values(), consistent(values)):
            var.set_value(float(value))


def _GreyBoxNLP(model):
    """``PyomoNLPWithGreyBoxBlocks`` of ``model`` with the accessors of a ``PyomoNLP`` the package uses."""
    from pyomo.contrib.pynumero.interfaces.pyomo_grey_box_nlp import PyomoNLPWithGreyBoxBlocks

    class GreyBoxNLP(PyomoNLPWithGreyBoxBlocks):
        def get_pyomo_variables(self):
            # PyomoNLPWithGreyBoxBlocks orders its primals by name and keeps their Vars in this list
            return list(self._pyomo_model_var_datas)

        def get_pyomo_constraints(self):
            # rows of the grey boxes are (block, row name) pairs, as in PyNumero's own dual suffix
            return list(self._constraint_datas)

    return GreyBoxNLP(model)


def _model_structure(model):
    """What an NL file of ``model`` was written from, apart from Var values and bounds."""
    import pyomo.environ as pyo

    rows = [(c, c.expr) for c in model.component_data_objects(pyo.Constraint, active=True, descend_into=True)]
    objectives = [
        (o, o.expr, o.sense) for o in model.component_data_objects(pyo.Objective, active=True, descend_into=True)
    ]
    # arg(0) is the stored expression itself (.expr may wrap a number anew on every call)
    named = [(e, e.arg(0)) for e in model.component_data_objects(pyo.Expression, descend_into=True)]
    params = [
        (p, p.value) for p in model.component_data_objects(pyo.Param, descend_into=True) if p.parent_component().mutable
    ]
    # a grey box is written from its external model (ExternalGreyBoxBlock is no Block to the walk above)
    grey = [(data, data.get_external_model()) for data in _grey_boxes(model)]
    return rows, objectives, named, params, grey


def _same_structure(a, b) -> bool:
    """Two :func:`_model_structure` results agree: components and expressions by identity, numbers by value."""

    def same(x, y):
        return x is y or (isinstance(x, (numbers.Number, str, enum.Enum)) and type(x) is type(y) and x == y)

    return all(
        len(part_a) == len(part_b) and all(all(same(x, y) for x, y in zip(ta, tb)) for ta, tb in zip(part_a, part_b))
        for part_a, part_b in zip(a, b)
    )

