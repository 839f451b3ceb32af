"""pmpar: MPI-parallel Particle Modeling of dynamic fracture."""

from ._jitcache import configure as _configure_jit_cache

__version__ = "0.1.0"

#: where numba caches the compiled kernels (a directory per source version; see
#: pmpar._jitcache), or None for numba's own default
JIT_CACHE = _configure_jit_cache()
