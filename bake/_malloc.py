"""glibc allocator settings for batch workers: freed memory is kept for reuse.

A bake allocates and frees arrays of a few MB to a few hundred MB, stage after stage. glibc
gives each one above its mmap threshold fresh pages and returns them on free; on virtual
machines that back guest memory lazily, first-touched memory costs about 1 to 2 ms per MB
(200 MB of fresh pages took 0.4 s where reused ones took 0.08 s). Dask's nanny makes it worse
for its workers: it starts them with MALLOC_TRIM_THRESHOLD_=65536, which also freezes the
mmap threshold at 128 KiB: its assets took 17-28 % longer than the same assets in local
workers; with these settings the two are within about 10 %.
"""

import ctypes
import functools
import mmap
from typing import Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

__all__ = ["keep_freed_memory", "sparse_zeros"]

# mallopt parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # the largest glibc accepts: bigger blocks still get their own pages
TRIM_THRESHOLD = 256 << 20  # free memory kept at the top of the heap before it is returned


def keep_freed_memory() -> bool:
    """Serve blocks up to 32 MiB from the heap and keep up to 256 MiB of it free; False if not glibc."""
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


MADV_NOHUGEPAGE = 15  # madvise advice (linux/mman.h)


@functools.cache
def _madvise() -> Any:
    try:
        function = ctypes.CDLL(None, use_errno=True).madvise
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    function.restype = ctypes.c_int
    return function


def sparse_zeros(shape: int | tuple[int, ...], dtype: DTypeLike) -> NDArray[Any]:
    """np.zeros for an array that is written here and there (a map's covered texels): its
    pages are advised out of transparent huge pages, which numpy asks for on large arrays.
    A first write to a huge page zeroes all 2 MB of it; a small page costs only what is
    written. The 300k-face torus's ray stage at 2048 px (half its texels covered): 0.46-0.50 s
    against 0.57-0.65 s, alternating runs."""
    array = np.zeros(shape, dtype)
    madvise = _madvise()
    if madvise is None or array.nbytes < (4 << 20):
        return array
    start = array.ctypes.data
    first = -(-start // mmap.PAGESIZE) * mmap.PAGESIZE  # whole pages inside the array only
    last = (start + array.nbytes) // mmap.PAGESIZE * mmap.PAGESIZE
    if last > first:
        madvise(first, last - first, MADV_NOHUGEPAGE)  # advice: a failure changes nothing
    return array
