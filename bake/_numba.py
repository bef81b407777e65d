"""numba, for every kernel of bake, loaded without the BLAS probe bake has no use for.

When the first kernel is compiled or loaded from its cache, numba loads its array functions
(`numba.np.arraymath`), and that module imports scipy.linalg to learn whether BLAS is there
(`_check_blas`). The answer only chooses the inner product of np.convolve and np.correlate in
compiled code, which no kernel of bake calls (np.dot and np.linalg check BLAS again when they
are compiled). The import was 0.19-0.26 s of a 1.4-2.5 s `bake maps` (scipy.linalg with what
it imports: scipy's array API layer imports numpy.f2py, 0.09 s of it); loaded here first with
that one import refused, the probe answers "no BLAS" at once and scipy.linalg stays unloaded.
A process that loaded numba's array functions before bake keeps what it has.

numba caches each kernel beside its code, or else in the user's cache folder; where it can
write to neither (a read-only install run by a user without a writable home, as in a container)
it refuses to load any kernel marked for caching, so bake would not start: `_cache_dir` gives it
a folder in the temporary directory then.
"""

import os
import sys
import tempfile
from pathlib import Path


def _writable(folder: Path) -> bool:
    """Whether a file can be made in `folder`, or it made in its nearest existing ancestor."""
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder.is_dir() and os.access(folder, os.W_OK)


def _cache_dir() -> str | None:
    """A NUMBA_CACHE_DIR where numba would find no place to cache (see above), else None."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(Path(__file__).parent / "__pycache__"):  # numba's first choice, beside the code
        return None
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "numba"  # its second
    if _writable(user):
        return None
    return str(Path(tempfile.gettempdir()) / f"bake-numba-cache-{os.getuid()}")


if (_folder := _cache_dir()) is not None:
    os.environ["NUMBA_CACHE_DIR"] = _folder

import numba  # noqa: E402  (after NUMBA_CACHE_DIR, which numba reads as it loads)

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
