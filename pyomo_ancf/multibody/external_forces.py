"""The elastic forces of a flexible system as AMPL external functions (compiled, with derivatives).

The expression path (:mod:`.pyomo_backend`) writes every element's forces into the model
as expression trees, which the NL writer writes and the ASL differentiates (about 36
expression nodes per unknown).  On this route every force component is one call of an
external function of a compiled library::

    Qe_a(q_e, p_e) = ancf_elastic_<element>(a, q_e[0], ..., q_e[nd-1], p_e[0], ..., p_e[np-1])

The library (C, ASL's ``funcadd`` interface, the way IDAES ships its property packages)
is generated from the element's own generated code: ``elastic_q`` (``Qe`` and ``K =
dQe/dq``) for the value and the gradient, ``elastic_hvp`` (:mod:`pyomo_ancf.ancf.second_derivatives`)
for the Hessian ``d2 Qe_a / dq2`` (``H(w)`` at ``w = e_a``).  All derivatives come from
the sympy derivation.  The ``nd`` calls of one element at one point evaluate the kernels
once: the library keeps the last results per argument vector (a small table keyed by
the arguments' bits).

The NLP is the expression path's own, with the same unknowns, rows and sparsity (each
call depends on its element's coordinates only); only the way its values and
derivatives are computed differs (a test checks them to 1e-10).  The mass matrix stays
plain coefficients.  Elements with design parameters among their parameters keep the
expression path (the library has no derivatives in ``p``).

The library is built with the C compiler of :mod:`pyomo_ancf.native.build` against
ASL's ``funcadd.h`` (:func:`funcadd_include`), stored in the element cache with a
manifest, verified before use and rebuilt when damaged, like the element kernels.
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

from pyomo_ancf.ancf.second_derivatives import elastic_hessian
from pyomo_ancf.native import build as _build
from pyomo_ancf.native.kernels import disabled
from pyomo_ancf.native.translate import translate

log = logging.getLogger(__name__)

__all__ = ["ElasticLibrary", "elastic_library", "funcadd_include", "library_problem"]

#: Where ASL's ``funcadd.h`` is looked for (after ``$PYOMO_ANCF_FUNCADD_INCLUDE``).
FUNCADD_DIRS = ("/usr/include/ampl-netlib-solvers", "/usr/include/asl", "/usr/local/include/asl",
                "/usr/include/coin-or/asl", "/usr/local/include/coin-or/asl")

#: Entries of the library's table of evaluated element points (direct-mapped by a hash).
SLOTS = 256

_TEMPLATE = r"""
#include <string.h>
#include "funcadd.h"
%(kernels)s
#define ND %(nd)d
#define NP %(np)d
#define NU (ND * (ND + 1) / 2)
#define SLOTS %(slots)d

/* one evaluated element point: Qe and the upper triangle of K; the Hessians of the ND components */
typedef struct { int used, has_hessians; double key[ND + NP]; double qk[ND + NU]; double h[ND * NU]; } slot;
static slot table[SLOTS];

static slot *evaluated(const double *x, int hessians)
{
    unsigned long long h = 1469598103934665603ULL;
    const unsigned char *b = (const unsigned char *)x;
    for (unsigned i = 0; i < sizeof(double) * (ND + NP); ++i) { h ^= b[i]; h *= 1099511628211ULL; }
    slot *s = &table[h %% SLOTS];
    if (!s->used || memcmp(s->key, x, sizeof(double) * (ND + NP)) != 0) {
        memcpy(s->key, x, sizeof(double) * (ND + NP));
        s->used = 1;
        s->has_hessians = 0;
        %(qk)s(1, x, 0, x + ND, 0, s->qk);
    }
    if (hessians && !s->has_hessians) {
        double w[ND];
        for (int a = 0; a < ND; ++a) {
            memset(w, 0, sizeof w);
            w[a] = 1.0;
            %(hvp)s(1, x, 0, x + ND, 0, w, 0, s->h + a * NU);
        }
        s->has_hessians = 1;
    }
    return s;
}

/* %(name)s(a, q[0..ND-1], p[0..NP-1]) = Qe[a](q, p); derivatives in q (none in a, p) */
static real elastic(arglist *al)
{
    const int a = (int)al->ra[0];
    if (al->n != 1 + ND + NP || a < 0 || a >= ND) {
        al->Errmsg = "%(name)s: expected (a, q[ND], p[NP]) with 0 <= a < ND";
        return 0.0;
    }
    const double *x = al->ra + 1;
    slot *s = evaluated(x, al->hes != 0);
    if (al->derivs) {
        al->derivs[0] = 0.0;
        for (int b = 0; b < ND; ++b) {
            const int i = a < b ? a : b, j = a < b ? b : a;  /* K's upper triangle, row-major */
            al->derivs[1 + b] = s->qk[ND + i * ND - i * (i - 1) / 2 + (j - i)];
        }
        for (int k = 0; k < NP; ++k) al->derivs[1 + ND + k] = 0.0;
    }
    if (al->hes) {
        const int nr = 1 + ND + NP;
        memset(al->hes, 0, sizeof(real) * nr * (nr + 1) / 2);
        const double *h = s->h + a * NU;
        int k = 0;
        for (int i = 0; i < ND; ++i)
            for (int j = i; j < ND; ++j, ++k) {
                const int I = 1 + i, J = 1 + j;  /* ASL: hes[i + j (j + 1) / 2], i <= j */
                al->hes[I + J * (J + 1) / 2] = h[k];
            }
    }
    return s->qk[a];
}

void funcadd(AmplExports *ae)
{
    addfunc("%(name)s", (rfunc)elastic, 0, 1 + ND + NP, 0);
}
"""


def funcadd_include():
    """The folder with ASL's ``funcadd.h`` (``$PYOMO_ANCF_FUNCADD_INCLUDE`` first), or ``None``."""
    env = os.environ.get("PYOMO_ANCF_FUNCADD_INCLUDE")
    for d in ([env] if env else []) + list(FUNCADD_DIRS):
        if d and (Path(d) / "funcadd.h").is_file():
            return str(d)
    return None


def library_problem():
    """Why no external-function library can be built here (``None`` if it can)."""
    if disabled():
        return "PYOMO_ANCF_NO_C is set"
    if _build.find_compiler() is None:
        return "no C compiler ($CC, cc, gcc)"
    if funcadd_include() is None:
        return ("no funcadd.h of the AMPL solver library (install libamplsolver / ampl-netlib-solvers headers, "
                "or set PYOMO_ANCF_FUNCADD_INCLUDE)")
    return None


class ElasticLibrary:
    """The compiled external-function library of one element type.

    Attributes
    ----------
    path : pathlib.Path
        The shared library (in the element cache).
    function : str
        The name of its external function.
    n_dofs, n_params : int
        ``nd`` and ``np``: the function takes ``1 + nd + np`` arguments.
    compiled : bool
        Whether this process ran the compiler (False: a verified library was reused).
    """

    def __init__(self, element):
        element.derive()
        self.n_dofs = nd = element.n_dofs
        self.n_params = n_p = len(element.p_symbols)
        kq, cq, groups_q, *_ = translate(element.function_source("elastic_q"), "elastic_q")
        kh, ch, groups_h, *_ = translate(elastic_hessian(element).source, "elastic_hvp")
        if groups_q != ["q", "p"] or groups_h != ["q", "p", "w"]:
            raise ValueError(f"unexpected argument groups {groups_q}, {groups_h}")
        digest = hashlib.sha256((kq + kh).encode()).hexdigest()[:12]
        self.function = f"ancf_elastic_{digest}"
        source = _TEMPLATE % {"kernels": kq + kh.replace("#include <math.h>", ""), "nd": nd, "np": n_p,
                              "slots": SLOTS, "qk": cq, "hvp": ch, "name": self.function}
        include = funcadd_include()
        compiler = _build.find_compiler()
        cflags = (*_build.CFLAGS, f"-I{include}")
        # verified against its manifest and loaded once here (a damaged library is rebuilt); the
        # ASL loads it again by its path
        _, self.path, self.compiled = _build.shared_library(source, compiler, prefix="ancf_ampl", cflags=cflags)


_libraries: dict = {}


def elastic_library(element) -> ElasticLibrary:
    """The :class:`ElasticLibrary` of ``element`` (one per element type and options, per process)."""
    key = element.cache_stem
    if key not in _libraries:
        _libraries[key] = ElasticLibrary(element)
    return _libraries[key]
