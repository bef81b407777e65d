"""How many worker threads the stages use: one per core this process may run on.

numba loops and Embree calls release the GIL, so the stages split their work over threads.
"""

import os

__all__ = ["default_threads"]


def default_threads() -> int:
    """Cores this process may run on (its affinity mask where the system has one)."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
