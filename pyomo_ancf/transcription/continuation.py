"""Continuation: a sequence of related problems, each started from the last optimal solution.

A spline control with many nodes, a stiffer penalty or a finer model is often hard
to solve from a crude guess but easy from the solution of a nearby, easier problem
(fewer spline nodes, a softer penalty, a coarser model).  :func:`continuation` runs
such a sequence with any transcription that has ``solve(problem, guess, options)``
(:class:`~pyomo_ancf.transcription.Collocation`,
:class:`~pyomo_ancf.transcription.Shooting`).  A step that does not reach an optimal
point is kept in the result with its status, and the next step starts from the last
*optimal* solution instead, so one failure does not poison the rest of the chain.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable


def continuation(problems: Iterable, transcription, start=None, options=None,
                 report: Callable | None = None) -> list:
    """Solve ``problems`` in order, warm-starting each from the previous optimal solution.

    Parameters
    ----------
    problems : iterable of OptimalControlProblem or of (label, OptimalControlProblem)
        The sequence, easiest first.  A label (any printable value, e.g. the number of
        spline nodes) only appears in the log lines.
    transcription : object with ``solve(problem, guess, options)``
        For instance ``Collocation(nfe=100)`` or ``Shooting(gradient=Adjoint())``.
    start : initial guess, Solution or None
        The first problem's start (None: the transcription's default guess).
    options : IpoptOptions, optional
    report : callable, optional
        Called as ``report(label, solution)`` after each problem (for progress lines).

    Returns
    -------
    list of Solution
        One per problem, in order, including those that are not optimal.
    """
    solutions, guess = [], start
    for n, item in enumerate(problems):
        label, problem = item if isinstance(item, tuple) else (n, item)
        sol = transcription.solve(problem, guess, options)
        if report is not None:
            report(label, sol)
        solutions.append(sol)
        if sol.optimal:
            guess = sol
    return solutions
