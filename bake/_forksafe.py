"""Which thread pools that do not survive fork() this process has started.

OpenImageIO (with OpenEXR's pool) and Embree (TBB) keep worker threads that a forked child
does not inherit; a child that uses the library again waits forever on them (measured: an
EXR written through OpenImageIO before the fork, another after it, hung the child). So does
the xatlas atlas that bake.unwrap keeps until the next unwrap: a child dropping it would join a
thread it has not.
`bake batch` forks its local workers only while none of them has been used in this process.
"""

__all__ = ["mark", "started"]

_started: set[str] = set()


def mark(pool: str) -> None:
    """Note that `pool` has been used in this process."""
    _started.add(pool)


def started() -> frozenset[str]:
    """The pools used in this process so far."""
    return frozenset(_started)
