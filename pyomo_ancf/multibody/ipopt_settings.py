"""The Ipopt options the library chooses for collocations of flexible (ANCF) multibody systems.

:meth:`FlexibleMultibodySystem.ipopt_settings` applies them to every such model, under
the user's own ``IpoptOptions.extra`` (which win); ``add_to_pyomo`` records them on the
block it writes to, so a user's own Pyomo model gets them from ``solve_pyomo`` too.
Why each one, with the measurements: ``docs/flexible_arm.md``, "How to start a flexible
solve".
"""

from __future__ import annotations

from types import MappingProxyType

__all__ = ["FLEXIBLE_MULTIBODY", "FLEXIBLE_MULTIBODY_LARGE", "FLEXIBLE_MULTIBODY_COMPRESSED",
           "FLEXIBLE_LONG_MESH_POINTS",
           "FLEXIBLE_MULTIBODY_HUGE", "FLEXIBLE_HUGE_NLP_VARIABLES", "FLEXIBLE_FINE_ELEMENTS",
           "FLEXIBLE_FINE_NLP_VARIABLES", "flexible_ipopt_settings"]

#: Every ANCF collocation.  ``mumps_pivtol = 0.1``: one collocated row mixes bending
#: stiffness ``EI / l_e^3`` with slope inertia ``rhoA l_e^3`` (a ratio growing like the
#: sixth power of the elements per body), and MUMPS' default threshold accepts pivots
#: tiny enough to get the inertia wrong.  ``mumps_pivot_order = 4`` (PORD): with the
#: stricter pivoting MUMPS' automatic ordering fills in catastrophically.
FLEXIBLE_MULTIBODY = MappingProxyType({"mumps_pivtol": 0.1, "mumps_pivtolmax": 0.5, "mumps_pivot_order": 4})

#: Added on long time meshes (at least :data:`FLEXIBLE_LONG_MESH_POINTS` points): MUMPS'
#: iterative row and column scaling instead of its automatic one, which on long meshes
#: gives a factorization with the wrong inertia and, longer still, runs out of workspace;
#: the better scaling allows the lower pivot tolerance, which cuts the fill.
#: Ipopt's least-squares estimate of the first multipliers stays, although it costs one
#: factorization of a system larger than the Newton system (8 elements per arm, nfe 384:
#: 397 s of 1,383 s CPU): starting them at zero (``constr_mult_init_max = 0``) saved 10 % CPU
#: with 4 elements at nfe 192 (18 iterations instead of 17) but took 2 elements at nfe 384
#: from 18 iterations (109 s) to 55 (366 s).
FLEXIBLE_MULTIBODY_LARGE = MappingProxyType({"mumps_scaling": 8, "mumps_pivtol": 0.01})

#: Added on long time meshes ordered with SCOTCH (:data:`FLEXIBLE_MULTIBODY_HUGE`):
#: ``mumps_icntl_12 = 2``, MUMPS' compressed ordering, which keeps the matched pairs of the KKT
#: matrix together as 2x2 pivots (set by :mod:`pyomo_ancf.solver.mumps_controls`; Ipopt has no
#: option for it), and with it the pivot tolerance 0.001 (Ipopt raises it towards
#: ``mumps_pivtolmax`` when a factorization is not accurate enough).  8 elements per arm at
#: nfe 192, the same 4 Ipopt iterations (``benchmarks/mumps_controls.py``): a factorization
#: 15.1 s -> 8.8 s with the compressed ordering -> 5.5 s with the lower tolerance; the whole
#: eight-element count of the case study 1,239 s -> 977 s with the lower tolerance (2,195 s in
#: the session before, on a slower machine), the same tf on every mesh.  Not with PORD: one
#: element per arm at nfe 384 took 29 s for 3 iterations with MUMPS' default and had not
#: finished them after 330 s with the compressed ordering (``docs/flexible_scara.md``).
FLEXIBLE_MULTIBODY_COMPRESSED = MappingProxyType({"mumps_icntl_12": 2, "mumps_pivtol": 0.001})

#: Time points from which a collocation counts as a long mesh (Radau ncp = 3: nfe 96 has
#: 289 points and factors well with the automatic scaling, nfe 192 with 577 does not).
FLEXIBLE_LONG_MESH_POINTS = 400

#: Added for NLPs of at least :data:`FLEXIBLE_HUGE_NLP_VARIABLES` unknowns: the SCOTCH
#: ordering.  Debian's MUMPS 5.5 crashed (segmentation fault in its analysis, with PORD)
#: on the flexible SCARA with 4 elements per arm at nfe 384 (172,000 unknowns); with SCOTCH
#: the same solve converged in 18 iterations.  PORD stays below: asking for METIS (see below)
#: sent the fragile first solve from a rigid motion astray, and PORD converged at 125,000 unknowns (one
#: element per arm, nfe 768).  These measurements asked for METIS (``mumps_pivot_order 5``),
#: which Debian's MUMPS is built without: it falls back to its automatic choice, which was
#: SCOTCH on every NLP measured from 20,000 unknowns (``SolveReport.mumps["ordering"]``), so
#: the library now asks for SCOTCH by name.
FLEXIBLE_MULTIBODY_HUGE = MappingProxyType({"mumps_pivot_order": 3})

#: Unknowns from which a flexible NLP gets :data:`FLEXIBLE_MULTIBODY_HUGE`.
FLEXIBLE_HUGE_NLP_VARIABLES = 150_000

#: Bodies of at least this many elements are finely meshed: from
#: :data:`FLEXIBLE_FINE_NLP_VARIABLES` unknowns their NLPs get the SCOTCH ordering too.  The KKT
#: matrix of such a collocation is a grid (time points by elements along the body), and a direct
#: factorization of a 2-D grid costs at least (unknowns)^1.5 with a nested-dissection ordering.
#: Measured (``benchmarks/flexible_scaling.py``, nfe 48, s per Ipopt iteration, PORD -> SCOTCH, asked
#: for as METIS, see :data:`FLEXIBLE_MULTIBODY_HUGE`):
#: single link, 8 elements (20,016 unknowns) 4.08 -> 1.55, 16 elements (38,448) 17.9 -> 6.5
#: (time per iteration ~ unknowns^1.96 with PORD, ^1.43 with SCOTCH); flexible SCARA, 4 elements per
#: arm 1.22 -> 0.99, 8 elements 4.18 -> 4.06; the sizing robot's compact collocation, 4 elements per
#: arm (26,642 unknowns) 9x.  One and two elements per body keep PORD up to the huge size: asking for METIS sent
#: the fragile first solve of the one-element SCARA from a rigid motion astray (nfe 12), and
#: PORD's long-mesh solves there are measured.
FLEXIBLE_FINE_ELEMENTS = 4
FLEXIBLE_FINE_NLP_VARIABLES = 15_000

def flexible_ipopt_settings(n_points: int | None = None, n_variables: int | None = None,
                            elements_per_body: int | None = None) -> dict:
    """The options for an ANCF collocation with ``n_points`` time points, ``n_variables``
    unknowns and at most ``elements_per_body`` elements on one body (``None``: unknown, small)."""
    settings = dict(FLEXIBLE_MULTIBODY)
    long = n_points is not None and n_points >= FLEXIBLE_LONG_MESH_POINTS
    if long:
        settings.update(FLEXIBLE_MULTIBODY_LARGE)
    fine = (elements_per_body is not None and elements_per_body >= FLEXIBLE_FINE_ELEMENTS
            and n_variables is not None and n_variables >= FLEXIBLE_FINE_NLP_VARIABLES)
    if fine or (n_variables is not None and n_variables >= FLEXIBLE_HUGE_NLP_VARIABLES):
        settings.update(FLEXIBLE_MULTIBODY_HUGE)
        if long:
            settings.update(FLEXIBLE_MULTIBODY_COMPRESSED)
    return settings
