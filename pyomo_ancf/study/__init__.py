"""Studies: many solves of one problem family -- multistarts, parameter sweeps, continuation chains -- on Dask.

A :class:`Study` is a named function of plain parameters plus the parameter sets to
run (:class:`Grid`, :class:`ListOf`, :class:`RandomStarts`, :class:`Chain`);
:func:`run_study` runs it on an embedded ``LocalCluster`` or an existing Dask
scheduler, writes every run's result atomically under the study folder, skips what is
complete on a rerun and reports a table (and, for a multistart, the distinct local
optima).  See ``docs/studies.md``; the studies that ship are in
:mod:`pyomo_ancf.study.shipped` (``pyomo-ancf study --list``).

Dask is imported only when a study runs on it.
"""

from pyomo_ancf.study.api import Outcome, Study
from pyomo_ancf.study.cluster import SCHEDULER_ENV, connect, serial_without_dask
from pyomo_ancf.study.parameters import Chain, Grid, ListOf, ParameterSet, RandomStarts, settled
from pyomo_ancf.study.plain_data import StudyError
from pyomo_ancf.study.results import StudyResults
from pyomo_ancf.study.runner import report_study, run_study

__all__ = ["Chain", "Grid", "ListOf", "Outcome", "ParameterSet", "RandomStarts", "Study", "StudyError", "settled",
           "SCHEDULER_ENV", "StudyResults", "connect", "report_study", "run_study", "serial_without_dask"]
