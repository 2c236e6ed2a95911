"""The decision vector ``z = (tf, u_bar, xi)`` of the continuous shooting NLP."""

from __future__ import annotations

from typing import Optional

import numpy as np

from pyomo_ancf.signals import signal_for

__all__ = ["DecisionLayout"]


class DecisionLayout:
    """How ``z`` packs ``(tf, u_bar, xi)`` for a problem.

    Order: ``tf`` (if free), then the node values of control 0, of control 1, ...
    (``u_bar = (u_hat_1, ..., u_hat_m)`` as in Publication II), then ``xi`` (if
    ``design``).

    Parameters
    ----------
    problem : OptimalControlProblem
        Its control must be :class:`CubicSpline` or :class:`PiecewiseConstant`.
    intervals : int, optional
        Intervals of a piecewise-constant control (required for one).
    """

    def __init__(self, problem, intervals: Optional[int] = None):
        nb = problem.control.parameter_count(intervals)
        self.problem = problem
        self.m = problem.n_controls
        self.nb = nb
        self.free_tf = bool(problem.free_final_time)
        self.n_design = problem.n_parameters if problem.design else 0
        self.i_tf = 0 if self.free_tf else None
        start = 1 if self.free_tf else 0
        self.nodes_slice = slice(start, start + self.m * nb)
        self.xi_slice = slice(self.nodes_slice.stop, self.nodes_slice.stop + self.n_design)
        self.size = self.xi_slice.stop

    @property
    def names(self) -> list:
        """A label per entry of ``z``."""
        names = ["tf"] if self.free_tf else []
        ctrl = self.problem.dynamics.control_names
        names += [f"{ctrl[j]}[{i}]" for j in range(self.m) for i in range(self.nb)]
        if self.n_design:
            names += list(self.problem.dynamics.parameter_names)
        return names

    def split(self, z):
        """``z -> (tf, nodes (m, nb), xi (p,))``, checking shape and values."""
        z = np.asarray(z, dtype=float)
        if z.shape != (self.size,):
            raise ValueError(f"z: expected shape ({self.size},) [{self.describe()}], got {z.shape}")
        if not np.all(np.isfinite(z)):
            bad = [self.names[i] for i in np.flatnonzero(~np.isfinite(z))]
            raise ValueError(f"z: non-finite values in {bad}")
        tf = float(z[0]) if self.free_tf else float(self.problem.tf)
        if not tf > 0:
            raise ValueError(f"tf: must be a positive number of seconds, got {tf!r}")
        nodes = z[self.nodes_slice].reshape(self.m, self.nb)
        xi = z[self.xi_slice].copy() if self.n_design else np.asarray(self.problem.xi, dtype=float)
        return tf, nodes, xi

    def join(self, tf=None, nodes=None, xi=None) -> np.ndarray:
        """Pack ``(tf, nodes, xi)`` into ``z`` (defaults: the problem's ``tf``, zero nodes, nominal ``xi``)."""
        z = np.zeros(self.size)
        if self.free_tf:
            tf = self.problem.tf if tf is None else tf
            if not (np.isfinite(tf) and tf > 0):
                raise ValueError(f"tf: must be a positive number of seconds, got {tf!r}")
            z[0] = tf
        if nodes is not None:
            nodes = np.asarray(nodes, dtype=float)
            if nodes.shape != (self.m, self.nb):
                raise ValueError(f"node_values: expected shape ({self.m}, {self.nb}), got {nodes.shape}")
            z[self.nodes_slice] = nodes.reshape(-1)
        if self.n_design:
            xi = self.problem.xi if xi is None else xi
            xi = np.asarray(xi, dtype=float).reshape(-1)
            if xi.size != self.n_design:
                raise ValueError(f"xi: expected {self.n_design} values, got {xi.size}")
            z[self.xi_slice] = xi
        return z

    def bounds(self):
        """Variable bounds ``(lower, upper)``, each ``(size,)``: ``tf_bounds``, node bounds for
        ``HardBounds(where='nodes')`` or a piecewise-constant control under ``HardBounds``, ``xi_bounds``."""
        pb = self.problem
        lo, hi = np.full(self.size, -np.inf), np.full(self.size, np.inf)
        if self.free_tf:
            lo[0], hi[0] = pb.tf_bounds
        if pb.bounds.bounds_parameters(pb.control):
            lo[self.nodes_slice] = np.repeat(pb.u_lower, self.nb)
            hi[self.nodes_slice] = np.repeat(pb.u_upper, self.nb)
        if self.n_design:
            lo[self.xi_slice], hi[self.xi_slice] = pb.xi_bounds
        return lo, hi

    def describe(self) -> str:
        parts = ["tf"] if self.free_tf else []
        parts.append(f"{self.m}x{self.nb} control nodes")
        if self.n_design:
            parts.append(f"{self.n_design} design parameters")
        return " + ".join(parts)

    def signal(self, nodes):
        return signal_for(self.problem, nodes, self.nb)
