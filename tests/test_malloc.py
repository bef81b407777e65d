import resource
import sys

import numpy as np
import pytest

from bake._malloc import from_the_heap, sparse_zeros

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")

BLOCK = 96 << 20  # above glibc's largest mmap threshold (32 MiB)


def _faults_making_a_block() -> int:
    """Page faults (huge pages count once) while a block of BLOCK bytes is made and written."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = np.ones(BLOCK, np.uint8)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    del block
    return after - before


def test_a_freed_block_is_made_again_from_the_heap_and_mapped_apart_after():
    with from_the_heap() as changed:
        assert changed
        _faults_making_a_block()  # the heap grows to hold it
        again = _faults_making_a_block()
    # Outside, each block gets pages of its own, first touched as it is written: at least one
    # fault per 2 MiB huge page, 48 here, 24,576 in 4 KiB pages.
    apart = _faults_making_a_block()
    assert again <= 2 < BLOCK // (2 << 20) <= apart


def test_sparse_zeros_are_zeros():
    for shape, dtype in (((3, 5), np.float32), ((1 << 21, 3), np.float32), (1 << 23, np.bool_)):
        z = sparse_zeros(shape, dtype)
        assert z.shape == (shape if isinstance(shape, tuple) else (shape,)) and z.dtype == dtype
        assert not z.any()
