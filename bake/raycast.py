"""Ray queries against the dense mesh: (R, 3) rays in, Hits out, one row per ray.

Embree works in float32, so the scene is built around the bounds' centre and
hit points are rebuilt in float64 from face ids and barycentrics. Triangles are
hit from both sides. Embree reads those float32 arrays in place (bake.embree);
one `EmbreeScene.run` traces serially but releases the GIL, so `cast` splits large
batches over threads.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bake.mesh import Mesh, bounds
from bake.nearest import Closest
from bake.parallel import default_threads, even_spans, run_spans

if TYPE_CHECKING:
    from bake.embree import EmbreeScene

__all__ = ["Hits", "Scene", "build_scene", "cast", "closest", "hit_points"]

# Rays per Embree call when a batch is split across threads.
THREAD_CHUNK = 262_144
# Points per Embree point-query call when a batch is split across threads.
POINT_CHUNK = 16_384


@dataclass(frozen=True, slots=True)
class Hits:
    face: NDArray[np.int64]  # (R,) -1 where the ray missed
    distance: NDArray[np.float64]  # (R,) inf where the ray missed
    barycentric: NDArray[np.float64]  # (R, 2) weights of the face's 2nd and 3rd vertex


@dataclass(frozen=True, slots=True)
class Scene:
    mesh: Mesh
    centre: NDArray[np.float64]  # (3,) subtracted before the float32 cast
    embree: "EmbreeScene"  # Embree on shared buffers (bake.embree)
    half: NDArray[np.float64]  # (3,) the mesh's box about `centre`: [centre - half, centre + half]


def build_scene(mesh: Mesh) -> Scene:
    """Embree scene of `mesh`, built once and shared by every query."""
    from bake.embree import EmbreeScene

    lo, hi = bounds(mesh.positions)
    centre = 0.5 * (lo + hi)
    scene = EmbreeScene(mesh.positions, mesh.faces, offset=centre)
    return Scene(mesh=mesh, centre=centre, embree=scene, half=np.maximum(np.abs(lo - centre), np.abs(hi - centre)))


def _run(
    scene: Scene, origins: NDArray[np.float32], directions: NDArray[np.float32], dists: NDArray[np.float32]
) -> tuple[NDArray[np.int32], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    out = scene.embree.run(origins, directions, dists=dists, output=1)  # type: ignore[attr-defined]
    return out["primID"], out["tfar"], out["u"], out["v"]


def cast(
    scene: Scene,
    origins: ArrayLike,
    directions: ArrayLike,
    *,
    max_distance: ArrayLike = np.inf,
    threads: int | None = None,
) -> Hits:
    """Nearest hit along each ray; a miss is a row with face == -1, not an error.

    Parameters
    ----------
    origins, directions : (R, 3) float
        Directions must be unit length, so distances are in object units.
    max_distance : float or (R,) float
        Hits beyond it count as misses.
    """
    o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64) - scene.centre, dtype=np.float32)
    d = np.ascontiguousarray(directions, dtype=np.float32)
    r = o.shape[0]
    limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (r,))
    dists = np.ascontiguousarray(np.minimum(limit, np.finfo(np.float32).max), dtype=np.float32)
    threads = default_threads() if threads is None else threads
    parts = run_spans(
        lambda a, b: _run(scene, o[a:b], d[a:b], dists[a:b]), even_spans(r, THREAD_CHUNK), threads=threads
    )
    prim = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int32)
    tfar = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.float32)
    u = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, np.float32)
    v = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0, np.float32)
    face = prim.astype(np.int64)
    missed = face < 0
    face[missed] = -1
    distance = tfar.astype(np.float64)
    distance[missed] = np.inf
    bary = np.stack([u, v], axis=1).astype(np.float64)
    bary[missed] = 0.0
    return Hits(face=face, distance=distance, barycentric=bary)


def hit_points(scene: Scene, hits: Hits) -> NDArray[np.float64]:
    """(R, 3) float64 hit positions rebuilt from faces and barycentrics (zeros at misses)."""
    face = np.where(hits.face < 0, 0, hits.face)
    p = scene.mesh.positions[scene.mesh.faces[face]]
    u, v = hits.barycentric[:, 0:1], hits.barycentric[:, 1:2]
    points = p[:, 0] * (1.0 - u - v) + p[:, 1] * u + p[:, 2] * v
    points[hits.face < 0] = 0.0
    return points


def closest(scene: Scene, points: ArrayLike, *, threads: int | None = None) -> Closest:
    """The exact nearest point of the scene's surface to each of `points` (P, 3), by Embree's
    point query (bake.embree): no grid of the dense mesh to build, and a query costs the
    BVH's depth, not the faces near it. Ties between faces (a point nearest a shared vertex or
    edge) go to the lowest face index."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    mesh = scene.mesh
    threads = default_threads() if threads is None else threads
    parts = run_spans(
        lambda a, b: scene.embree.closest(points[a:b], mesh.positions, mesh.faces),
        even_spans(len(points), POINT_CHUNK),
        threads=threads,
    )
    if not parts:
        return Closest(face=np.zeros(0, np.int64), barycentric=np.zeros((0, 3)), distance=np.zeros(0))
    return Closest(
        face=np.concatenate([p[0] for p in parts]),
        barycentric=np.concatenate([p[1] for p in parts]),
        distance=np.concatenate([p[2] for p in parts]),
    )
