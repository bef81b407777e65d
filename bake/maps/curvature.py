"""Curvature map: the signed mean curvature H of the dense surface at each hit, 1/object units.

Sign: H > 0 where the surface is convex seen from the side its normals point to (the outside of
a sphere with outward normals, H = 1/r), H < 0 where it is concave, 0 on a plane; a cylinder of
radius r has H = 1/(2r).

Per dense vertex, once per bake (`prepare`): the cotangent Laplacian of the positions over the
mixed Voronoi area (Meyer, Desbrun, Schröder and Barr 2003, "Discrete differential-geometry
operators for triangulated 2-manifolds"), the mean-curvature normal
K_i = (1 / 2A_i) sum_j (cot a_ij + cot b_ij) (x_j - x_i) = -2 H_i n_i, so H_i = -K_i . n_i / 2
with n_i the dense mesh's smooth vertex normal. Vertices are welded by position first, so a UV
seam is no boundary. At a boundary vertex (an edge of one face), a non-manifold one (an edge of
three faces or more) or one with no area, the one-ring is incomplete and K is not the curvature:
such a vertex takes the mean H of its neighbours that have a full one-ring, spreading inward
from them a few rings at most, else 0. Each hit then gets H interpolated at its barycentrics.

Written twice: `curvature.exr` (32-bit float, channel Y, raw H) and `curvature.png` (16-bit grey,
value = 0.5 + 0.5 * H / scale clipped to [0, 1], 0.5 = flat, the scale the 99th percentile of |H|
over covered texels, in the manifest); 0 (flat) beyond the padding.
"""

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake.maps.kind import Chunk, EncodeOptions, MapKind, Output, SampleOptions
from bake.maps.surface import add_vertex_values
from bake.maps.unit import read_scalar
from bake.mesh import Mesh, edge_uses, weld_by_position

__all__ = ["mean_curvature", "png_scale", "KIND"]

UNITS = "1/object units"
EXR_ENCODING = "32-bit float, signed mean curvature H of the dense surface, positive convex (sphere: 1/r)"
PNG_ENCODING = "16-bit linear grey, value = clip(0.5 + 0.5 * H / scale, 0, 1): 0.5 = flat, above convex"
# The PNG's scale: this percentile of |H| over covered texels, so that a few sharp creases or
# noisy vertices do not squeeze the rest of the map towards 0.5.
SCALE_PERCENTILE = 99.0
# A vertex without a full one-ring takes its neighbours' mean H, repeated this many rings
# inward at most (a strip a few faces wide); vertices still unreached get 0.
FILL_RINGS = 8


def mean_curvature(mesh: Mesh) -> NDArray[np.float64]:
    """(V,) signed mean curvature at each vertex of `mesh` (with smooth normals), 1/object units.

    Cotangent Laplacian over mixed Voronoi areas (Meyer et al. 2003), projected on the vertex
    normal; positive where the surface bends away from its normals (a sphere's outside, 1/r).
    Vertices that share a position share a value. Vectorised numpy, one thread: 0.25 to 0.4 s
    for the 300k-face bumpy torus here (a quarter of it finding the edges of one face).
    Hand-written: trimesh's `discrete_mean_curvature_measure` (a ball measure per query point)
    needs rtree, which is not installed, so it was not measured; libigl would be a new dependency.
    """
    assert mesh.normals is not None
    if mesh.face_count == 0:
        return np.zeros(mesh.vertex_count)
    # Step 1: weld by position, so that seams (split vertices) are interior.
    first = weld_by_position(mesh.positions)
    unique, welded = np.unique(first, return_inverse=True)
    count = len(unique)
    p = mesh.positions[unique]
    f = welded[mesh.faces]
    n = np.zeros((count, 3))
    for k in range(3):
        n[:, k] = np.bincount(welded, weights=mesh.normals[:, k], minlength=count)

    # Step 2: per corner i of each face, the edges to the other two corners j, k and its
    # cotangent, u . v / |u x v| (|u x v| is twice the face's area at every corner).
    corner = p[f]  # (F, 3, 3)
    to_next = np.roll(corner, -1, axis=1) - corner  # x_j - x_i, j the next corner
    to_prev = np.roll(corner, 1, axis=1) - corner  # x_k - x_i, k the previous corner
    double_area = np.linalg.norm(np.cross(to_next[:, 0], to_prev[:, 0]), axis=1)  # (F,)
    solid = double_area > 0.0
    inverse = np.divide(1.0, double_area, out=np.zeros_like(double_area), where=solid)
    dots = (to_next * to_prev).sum(axis=2)  # (F, 3)
    cot = dots * inverse[:, None]  # zero-area faces add nothing

    # Step 3: the Laplacian at corner i: the edge to j is weighted by the cotangent at k
    # (the corner opposite it) and the edge to k by the cotangent at j.
    cot_next, cot_prev = np.roll(cot, -1, axis=1), np.roll(cot, 1, axis=1)
    laplacian = cot_prev[:, :, None] * to_next + cot_next[:, :, None] * to_prev  # (F, 3, 3)

    # Step 4: mixed areas: the Voronoi share for a non-obtuse face, else half the face to the
    # obtuse corner and a quarter to each other one.
    len_next = (to_next * to_next).sum(axis=2)
    len_prev = (to_prev * to_prev).sum(axis=2)
    voronoi = (len_next * cot_prev + len_prev * cot_next) / 8.0
    area = 0.5 * double_area[:, None]
    obtuse = dots < 0.0
    mixed = np.where(obtuse.any(axis=1)[:, None], np.where(obtuse, area / 2.0, area / 4.0), voronoi)

    index = f.ravel()
    sums = np.zeros((count, 3))
    for k in range(3):
        sums[:, k] = np.bincount(index, weights=laplacian[:, :, k].ravel(), minlength=count)
    areas = np.bincount(index, weights=mixed.ravel(), minlength=count)

    # Step 5: H = -K . n / 2 with K = sums / (2 A), n the unit normal.
    length = np.linalg.norm(n, axis=1)
    full = (areas > 0.0) & (length > 0.0)
    uses = edge_uses(f)
    partial = uses != 2  # (F, 3) edges v0 v1, v1 v2, v2 v0 of one face, or of three and more
    full[f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2)[partial].ravel()] = False
    dot = (sums * n).sum(axis=1)
    h = np.divide(-dot, 4.0 * areas * length, out=np.zeros(count), where=full)

    # Step 6: vertices without a full one-ring take the mean of their known neighbours.
    edges = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    known = full.copy()
    for _ in range(FILL_RINGS):
        if known.all():
            break
        take = known[src] & ~known[dst]
        if not take.any():
            break
        total = np.bincount(dst[take], weights=h[src[take]], minlength=count)
        seen = np.bincount(dst[take], minlength=count)
        fresh = seen > 0
        h[fresh] = total[fresh] / seen[fresh]
        known |= fresh
    return h[welded]


def _prepare(dense: Mesh, options: SampleOptions) -> NDArray[np.float64]:
    return mean_curvature(dense)


def _accumulate(chunk: Chunk, sums: NDArray[np.float64]) -> None:
    curvature = chunk.prepared.get("curvature")
    if curvature is None:  # a chunk made by hand, outside bake_maps
        curvature = mean_curvature(chunk.dense)
    add_vertex_values(chunk, curvature[:, None], sums)


def png_scale(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> float:
    """The PNG's scale: SCALE_PERCENTILE of |H| over covered texels (1 where that is 0: flat)."""
    values = np.abs(image[covered].astype(np.float64))
    scale = float(np.percentile(values, SCALE_PERCENTILE)) if values.size else 0.0
    return scale if scale > 0.0 else 1.0


def _summary(image: NDArray[np.float32], covered: NDArray[np.bool_]) -> dict[str, Any]:
    values = image[covered]
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 0.0)
    return {"curvature": {"range": [lo, hi], "png_scale": png_scale(image, covered), "units": UNITS}}


def _encode(image: NDArray[np.float32], covered: NDArray[np.bool_], options: EncodeOptions) -> list[Output]:
    scale = png_scale(image, covered)
    return [
        Output(
            "curvature.exr",
            {"map": "curvature", "encoding": EXR_ENCODING, "channel": "Y", "units": UNITS},
            image,
            "exr",
            channels=("Y",),
        ),
        Output(
            "curvature.png",
            {"map": "curvature", "encoding": PNG_ENCODING, "scale": scale, "units": UNITS},
            image,
            "png16",
            scale=0.5 / scale,
            offset=0.5,
        ),
    ]


def _decode(folder: Path, manifest: dict[str, Any]) -> NDArray[np.float32] | None:
    return read_scalar(folder / "curvature.exr")


KIND = MapKind(
    name="curvature",
    channels=1,
    fill=(0.0,),
    unit=False,
    accumulate=_accumulate,
    encode=_encode,
    decode=_decode,
    summary=_summary,
    prepare=_prepare,
)
