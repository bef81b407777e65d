"""Work split over threads: one per core this process may run on, in spans of a range.

numba loops and Embree calls release the GIL, so the stages split their work over threads;
each span's result depends on its own items only, so the split never changes an output.
"""

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["default_threads", "even_spans", "run_spans"]

T = TypeVar("T")


def default_threads() -> int:
    """Cores this process may run on (its affinity mask where the system has one)."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def even_spans(count: int, size: int) -> list[tuple[int, int]]:
    """[0, count) in spans of `size` items (the last one shorter)."""
    bounds = list(range(0, count, max(1, size))) + [count]
    return list(zip(bounds[:-1], bounds[1:], strict=False))


def run_spans(
    work: Callable[[int, int], T],
    spans: list[tuple[int, int]],
    *,
    threads: int,
    done: Callable[[int, int], None] | None = None,
) -> list[T]:
    """`work(a, b)` for every span, on up to `threads` threads; results in span order, and
    `done(a, b)` called in that order as they come (progress)."""
    results: list[T] = []
    if threads <= 1 or len(spans) <= 1:
        for a, b in spans:
            results.append(work(a, b))
            if done is not None:
                done(a, b)
        return results
    with ThreadPoolExecutor(threads) as pool:
        for (a, b), result in zip(spans, pool.map(lambda s: work(*s), spans), strict=True):
            results.append(result)
            if done is not None:
                done(a, b)
    return results
