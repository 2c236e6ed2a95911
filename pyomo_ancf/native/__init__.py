"""Native code: C built from generated sources, cached on disk and verified before it is loaded.

* :mod:`pyomo_ancf.native.cache` - the on-disk cache (``$PYOMO_ANCF_CACHE`` or
  ``~/.cache/pyomo_ancf``): entries keyed by :data:`~pyomo_ancf.native.cache.CODE_VERSION`,
  each checked against its manifest before use, leftovers of killed writers removed;
* :mod:`pyomo_ancf.native.build` - the C compiler, building a library into the cache and
  loading it (:func:`~pyomo_ancf.native.build.shared_library`);
* :mod:`pyomo_ancf.native.translate` - straight-line Python of a generated function to C;
* :mod:`pyomo_ancf.native.kernels` - the element kernels: translate, build, load
  (:func:`~pyomo_ancf.native.kernels.compile_function`).

The ANCF elements (:mod:`pyomo_ancf.ancf`), the derived-model cache
(:mod:`pyomo_ancf.symbolic_cache`) and the MUMPS interposer
(:mod:`pyomo_ancf.solver.mumps_controls`) use it.
"""

from pyomo_ancf.native.build import find_compiler, shared_library
from pyomo_ancf.native.cache import CODE_VERSION, cache_dir
from pyomo_ancf.native.kernels import CompiledFunction, compile_function

__all__ = ["CODE_VERSION", "cache_dir", "find_compiler", "shared_library", "CompiledFunction", "compile_function"]
