"""numba, for every kernel of bake, loaded without the BLAS probe bake has no use for.

When the first kernel is compiled or loaded from its cache, numba loads its array functions
(`numba.np.arraymath`), and that module imports scipy.linalg to learn whether BLAS is there
(`_check_blas`). The answer only chooses the inner product of np.convolve and np.correlate in
compiled code, which no kernel of bake calls (np.dot and np.linalg check BLAS again when they
are compiled). The import was 0.19-0.26 s of a 1.4-2.5 s `bake maps` (scipy.linalg with what
it imports: scipy's array API layer imports numpy.f2py, 0.09 s of it); loaded here first with
that one import refused, the probe answers "no BLAS" at once and scipy.linalg stays unloaded.
A process that loaded numba's array functions before bake keeps what it has.
"""

import sys

import numba

__all__ = ["numba"]

_PROBE = "scipy.linalg.cython_blas"


def _load_array_functions() -> None:
    if "numba.np.arraymath" in sys.modules or _PROBE in sys.modules:
        return
    sys.modules[_PROBE] = None  # type: ignore[assignment]  # makes `import _PROBE` raise ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        del sys.modules[_PROBE]


_load_array_functions()
