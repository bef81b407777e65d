"""Dense mesh -> low-poly mesh with fast-simplification (quadric edge collapse).

The result is cleaned: fast-simplification can leave back-to-back duplicate
triangles and collapsed faces, which would confuse the unwrap and the bake.
"""

from dataclasses import dataclass

import numpy as np

from bake.errors import MeshError
from bake.mesh import Cleaning, Mesh, clean

__all__ = ["Simplified", "simplify", "target_face_count"]

# fast-simplification's `agg` (how freely it collapses): a pass at 3, finished at the library's
# default of 7 where the first stops short of the target (at 3 it often does: the armadillo at
# 2 % of its faces stopped at 3,902 instead of 1,730). At 2 % of the faces, renders with the
# baked normal map came closer to the dense mesh than renders with vertex normals by a mean-FLIP
# factor of 3.5-4.9 on the bunny and 2.6-2.8 on the armadillo this way, against 2.4-3.2 and
# 2.4-2.5 with 7 alone (3 views each, 320 px).
AGGRESSIVENESS = 3.0
FINISHING_AGGRESSIVENESS = 7.0


@dataclass(frozen=True, slots=True)
class Simplified:
    mesh: Mesh
    cleaning: Cleaning
    target_faces: int


def target_face_count(face_count: int, *, faces: int | None = None, ratio: float | None = None) -> int:
    """The face count asked for by `faces` (absolute) or `ratio` (fraction of `face_count`)."""
    if (faces is None) == (ratio is None):
        raise ValueError("give exactly one of faces and ratio")
    if faces is not None:
        if faces < 4:
            raise MeshError(f"--faces: expected at least 4 faces, found {faces}")
        return min(int(faces), face_count)
    assert ratio is not None
    if not 0.0 < ratio <= 1.0:
        raise MeshError(f"--ratio: expected a fraction in (0, 1], found {ratio}")
    return max(4, int(round(face_count * ratio)))


def simplify(mesh: Mesh, *, target_faces: int, aggressiveness: float = AGGRESSIVENESS) -> Simplified:
    """Quadric simplification to about `target_faces` faces; uvs and normals are dropped.

    A target at or above the input's face count returns the input, cleaned.
    """
    import fast_simplification

    if target_faces >= mesh.face_count:
        low, cleaning = clean(Mesh(positions=mesh.positions, faces=mesh.faces))
        return Simplified(low, cleaning, target_faces)
    points, triangles = mesh.positions, mesh.faces
    # A careful pass first; where it stops short of the target (it can, at low agg), a pass
    # at the library's default finishes the job.
    for agg in (aggressiveness, max(aggressiveness, FINISHING_AGGRESSIVENESS)):
        points, triangles = fast_simplification.simplify(
            np.asarray(points, np.float64),
            np.asarray(triangles, np.int32),
            target_count=int(target_faces),
            agg=agg,
        )
        if len(triangles) <= target_faces * 1.02:
            break
    low, cleaning = clean(Mesh(positions=np.asarray(points, np.float64), faces=np.asarray(triangles, np.int64)))
    if low.face_count == 0:
        raise MeshError(f"simplification to {target_faces} faces left no faces")
    return Simplified(low, cleaning, target_faces)
