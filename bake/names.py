"""The names of what bake makes: map kinds and relief techniques.

Kept apart from the numerical code (numba, Embree) so that the command line can list them,
and `bake --help` answer, without loading it.
"""

__all__ = ["MAP_NAMES", "TECHNIQUES"]

# Maps a bake writes, in the order they are written and listed.
MAP_NAMES = ("normal_ts", "normal_os", "height")

# Relief techniques of the verification renderer (bake.render), plainest first.
TECHNIQUES = ("vertex", "normal_os", "normal_ts", "bump", "parallax", "pom", "displace")
