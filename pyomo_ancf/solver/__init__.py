"""The one place that hands out Ipopt.

Collocation models go to Ipopt through Pyomo's PyNumero (``PyomoNLP``, which
needs the ASL library built by ``python -m pyomo.contrib.pynumero.build``) and
cyipopt; shooting problems go to cyipopt directly.  Both are configured here by
:class:`IpoptOptions`, and a missing piece is reported with the command that
installs it.

Every name is importable from ``pyomo_ancf.solver``; the modules:

* :mod:`~pyomo_ancf.solver.options`: :class:`IpoptOptions`;
* :mod:`~pyomo_ancf.solver.availability`: :class:`SolverUnavailable`, :func:`check_cyipopt`,
  :func:`check_pynumero`, :func:`ipopt_available`, :func:`mumps_blas` (the BLAS under MUMPS), ``INSTALL_HINT``;
* :mod:`~pyomo_ancf.solver.report`: :class:`SolveReport`, :class:`Multipliers`, :func:`status_word`;
* :mod:`~pyomo_ancf.solver.nlp_interface`: :class:`NLPInterface` (the hand-over, reused);
* :mod:`~pyomo_ancf.solver.pyomo_solve`: :func:`solve_pyomo`, :func:`model_ipopt_settings`, :func:`model_nlp_scaling`;
* :mod:`~pyomo_ancf.solver.scaling`: :class:`Equilibration`, :func:`equilibrate` (Ipopt's user scaling);
* :mod:`~pyomo_ancf.solver.mumps_controls`: MUMPS controls Ipopt does not expose (``mumps_icntl_12``) and
  MUMPS' statistics of every solve (``SolveReport.mumps``);
* :mod:`~pyomo_ancf.solver.callback`: :class:`CallbackNLP`, :class:`NLPCounts`, :func:`solve_nlp` (shooting);
* :mod:`~pyomo_ancf.solver.slsqp`: :class:`SLSQP` (SciPy's dense SQP for small shooting NLPs, passed as
  ``options=`` instead of :class:`IpoptOptions`), :func:`kkt_residual`;
* :mod:`~pyomo_ancf.solver.scipy_hook`: Pyomo's scipy hook without scipy.stats, swapped on import.
"""

from pyomo_ancf.solver.availability import (
    INSTALL_HINT,
    SolverUnavailable,
    check_cyipopt,
    check_pynumero,
    cyipopt,
    cyipopt_available,
    ipopt_available,
    mumps_blas,
)
from pyomo_ancf.solver.callback import CallbackNLP, NLPCounts, solve_nlp
from pyomo_ancf.solver.nlp_interface import NLPInterface
from pyomo_ancf.solver.options import IpoptOptions
from pyomo_ancf.solver.pyomo_solve import model_ipopt_settings, model_nlp_scaling, solve_pyomo
from pyomo_ancf.solver.report import Multipliers, SolveReport, status_word
from pyomo_ancf.solver.scaling import Equilibration, equilibrate
from pyomo_ancf.solver.scipy_hook import lighten_pyomo_scipy_hook
from pyomo_ancf.solver.slsqp import SLSQP, kkt_residual

# before anything imports scipy (the modules above import neither scipy nor cyipopt yet)
lighten_pyomo_scipy_hook()

__all__ = [
    "IpoptOptions",
    "SolveReport",
    "Multipliers",
    "status_word",
    "SolverUnavailable",
    "check_cyipopt",
    "check_pynumero",
    "ipopt_available",
    "mumps_blas",
    "INSTALL_HINT",
    "cyipopt",
    "cyipopt_available",
    "NLPInterface",
    "model_ipopt_settings",
    "model_nlp_scaling",
    "Equilibration",
    "equilibrate",
    "solve_pyomo",
    "NLPCounts",
    "CallbackNLP",
    "solve_nlp",
    "SLSQP",
    "kkt_residual",
]
