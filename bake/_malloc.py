"""glibc allocator settings for batch workers and LOD chains: freed memory is kept for reuse.

A bake allocates and frees arrays of a few MB to a few hundred MB, stage after stage. glibc
gives each one above its mmap threshold fresh pages and returns them on free; on virtual
machines that back guest memory lazily, first-touched memory costs about 1 to 2 ms per MB
(200 MB of fresh pages took 0.4 s where reused ones took 0.08 s). Dask's nanny makes it worse
for its workers: it starts them with MALLOC_TRIM_THRESHOLD_=65536, which also freezes the
mmap threshold at 128 KiB: its assets took 17-28 % longer than the same assets in local
workers; with these settings the two are within about 10 %. A LOD chain, which renders and
bakes at 2048 px dozens of times, keeps even blocks above glibc's largest mmap threshold
(`from_the_heap`).
"""

import ctypes
import functools
import mmap
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

__all__ = ["from_the_heap", "keep_freed_memory", "sparse_zeros"]

# mallopt parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_MMAP_MAX = -4
MMAP_MAX_DEFAULT = 65536  # glibc's own
MMAP_THRESHOLD = 32 << 20  # the largest glibc accepts: bigger blocks still get their own pages
TRIM_THRESHOLD = 256 << 20  # free memory kept at the top of the heap before it is returned


@functools.cache
def _libc() -> Any:
    """The C library the interpreter runs on, with mallopt and malloc_trim typed; None if not glibc."""
    try:
        libc = ctypes.CDLL(None)
        mallopt, malloc_trim = libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return None
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    malloc_trim.argtypes = [ctypes.c_size_t]
    malloc_trim.restype = ctypes.c_int
    return libc


def keep_freed_memory() -> bool:
    """Serve blocks up to 32 MiB from the heap and keep up to 256 MiB of it free; False if not glibc."""
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


# Free memory the heap keeps at its top while `from_the_heap` holds: a 2048 px render's
# temporaries, freed and asked for again by the next render, stay in the heap.
HEAP_KEPT = 1 << 30


@contextmanager
def from_the_heap() -> Iterator[bool]:
    """Every block from the heap while it holds, none given pages of its own, and up to 1 GiB
    of freed memory kept for the next: for work that makes and drops arrays of hundreds of MB
    over and over. glibc maps each block above 32 MiB apart and unmaps it when freed, so every
    new one is fresh memory the kernel zeroes as it is first touched (in transparent huge pages,
    which numpy asks for on large arrays): the armadillo's LOD chain, whose 2048 px renders make
    about 0.9 GB of temporaries each, spent 22-25 s in the kernel, 6 s with these settings, and
    its wall time went from 91-122 s (median 112) to 85-104 s (median 91), five alternating
    runs, the same bytes out; its peak from 1.70 GB to 1.78-1.84 GB. On leaving, large blocks
    are mapped again, the heap keeps what `keep_freed_memory` keeps and returns the rest.
    Yields False (nothing changed) where the C library is not glibc."""
    libc = _libc()
    if libc is None:
        yield False
        return
    libc.mallopt(M_MMAP_MAX, 0)
    libc.mallopt(M_TRIM_THRESHOLD, HEAP_KEPT)
    try:
        yield True
    finally:
        libc.mallopt(M_MMAP_MAX, MMAP_MAX_DEFAULT)
        libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
        libc.malloc_trim(0)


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
