"""Dense mesh -> low-poly mesh with fast-simplification (quadric edge collapse).

The result is cleaned: fast-simplification can leave back-to-back duplicate
triangles and collapsed faces, which would confuse the unwrap and the bake.
"""

from dataclasses import dataclass

import numpy as np

from bake.errors import MeshError
from bake.mesh import Cleaning, Mesh, clean

__all__ = ["Simplified", "simplify", "target_face_count"]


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


def simplify(mesh: Mesh, *, target_faces: int, aggressiveness: float = 7.0) -> Simplified:
    """Quadric simplification to about `target_faces` faces; uvs and normals are dropped.

    A target at or above the input's face count returns the input, cleaned.
    """
    import fast_simplification

    if target_faces >= mesh.face_count:
        low, cleaning = clean(Mesh(positions=mesh.positions, faces=mesh.faces))
        return Simplified(low, cleaning, target_faces)
    points, triangles = fast_simplification.simplify(
        mesh.positions.astype(np.float64),
        mesh.faces.astype(np.int32),
        target_count=int(target_faces),
        agg=aggressiveness,
    )
    low, cleaning = clean(Mesh(positions=np.asarray(points, np.float64), faces=np.asarray(triangles, np.int64)))
    if low.face_count == 0:
        raise MeshError(f"simplification to {target_faces} faces left no faces")
    return Simplified(low, cleaning, target_faces)
