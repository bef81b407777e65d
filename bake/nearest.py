"""Exact nearest points on a triangle mesh: a uniform grid of the triangles, searched ring by
ring outward from each query point's cell until no closer triangle can lie beyond (the search
stops at the searched box's nearest wall). Serves the fit's queries against the low-poly
(simplify.py), rebuilt each round as its vertices move; queries against a dense mesh use
Embree's point query instead (bake.raycast.closest), which shares `closest_on_corners`.

Point-to-triangle: Ericson, *Real-Time Collision Detection* (2005), 5.1.5.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.mesh import Mesh, bounds
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["Closest", "SurfaceGrid", "closest_points", "closest_on_corners"]


@numba.njit(nogil=True, cache=True)
def closest_on_corners(
    px: float, py: float, pz: float,
    ax: float, ay: float, az: float,
    bx: float, by: float, bz: float,
    cx: float, cy: float, cz: float,
) -> tuple[float, float, float]:  # fmt: skip
    """Barycentric weights (of a, b, c) of the point of triangle abc nearest to p (Ericson,
    Real-Time Collision Detection, 5.1.5)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = va + vb + vc
    if denom == 0.0:  # a degenerate triangle: its first vertex stands for it
        return 1.0, 0.0, 0.0
    v, w = vb / denom, vc / denom
    return 1.0 - v - w, v, w


@numba.njit(nogil=True, cache=True)
def _closest_on_triangle(px: float, py: float, pz: float, tri: NDArray[np.float64]) -> tuple[float, float, float]:
    """`closest_on_corners` of a (3, 3) triangle."""
    return closest_on_corners(  # type: ignore[no-any-return]
        px, py, pz, tri[0, 0], tri[0, 1], tri[0, 2], tri[1, 0], tri[1, 1], tri[1, 2], tri[2, 0], tri[2, 1], tri[2, 2]
    )


@numba.njit(nogil=True, cache=True)
def _closest(
    points: NDArray[np.float64],
    triangles: NDArray[np.float64],
    lo: NDArray[np.float64],
    cell: float,
    dims: NDArray[np.int64],
    start: NDArray[np.int64],
    items: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Nearest surface point to each point, through a uniform grid of cells: (face (P,),
    barycentric (P, 3) weights of the face's three vertices, distance (P,)).

    Rings of cells are searched outward from the point's cell until the searched box's nearest
    wall is farther than the best triangle found. The grid must cover the points as well as
    the triangles.
    """
    count = points.shape[0]
    face = np.zeros(count, np.int64)
    barycentric = np.zeros((count, 3), np.float64)
    distance = np.zeros(count, np.float64)
    seen = np.full(triangles.shape[0], -1, np.int64)
    nx, ny, nz = dims[0], dims[1], dims[2]
    for i in range(count):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        cx = min(max(int((px - lo[0]) / cell), 0), nx - 1)
        cy = min(max(int((py - lo[1]) / cell), 0), ny - 1)
        cz = min(max(int((pz - lo[2]) / cell), 0), nz - 1)
        best = np.inf
        r = 0
        while True:
            for x in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
                for y in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                    for z in range(max(cz - r, 0), min(cz + r, nz - 1) + 1):
                        if max(abs(x - cx), abs(y - cy), abs(z - cz)) != r:
                            continue  # inner cells were searched by earlier rings
                        c = (x * ny + y) * nz + z
                        for k in range(start[c], start[c + 1]):
                            t = items[k]
                            if seen[t] == i:
                                continue
                            seen[t] = i
                            tri = triangles[t]
                            u, v, w = _closest_on_triangle(px, py, pz, tri)
                            qx = u * tri[0, 0] + v * tri[1, 0] + w * tri[2, 0]
                            qy = u * tri[0, 1] + v * tri[1, 1] + w * tri[2, 1]
                            qz = u * tri[0, 2] + v * tri[1, 2] + w * tri[2, 2]
                            d = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
                            if d < best:
                                best = d
                                face[i] = t
                                barycentric[i, 0], barycentric[i, 1], barycentric[i, 2] = u, v, w
            # Every unseen triangle lies outside the box of cells searched so far (a side at the
            # grid's edge has nothing beyond it): stop once the box's nearest wall is farther
            # than the best found.
            wall = np.inf
            if cx - r > 0:
                wall = min(wall, px - (lo[0] + (cx - r) * cell))
            if cx + r < nx - 1:
                wall = min(wall, lo[0] + (cx + r + 1) * cell - px)
            if cy - r > 0:
                wall = min(wall, py - (lo[1] + (cy - r) * cell))
            if cy + r < ny - 1:
                wall = min(wall, lo[1] + (cy + r + 1) * cell - py)
            if cz - r > 0:
                wall = min(wall, pz - (lo[2] + (cz - r) * cell))
            if cz + r < nz - 1:
                wall = min(wall, lo[2] + (cz + r + 1) * cell - pz)
            if wall == np.inf or (wall >= 0.0 and wall * wall >= best):
                break
            r += 1
        distance[i] = math.sqrt(best)
    return face, barycentric, distance


@numba.njit(nogil=True, cache=True)
def _cell_range(
    triangles: NDArray[np.float64], t: int, lo: NDArray[np.float64], cell: float, dims: NDArray[np.int64]
) -> tuple[int, int, int, int, int, int]:
    """The first and last cell of triangle t's box along x, y and z."""
    x0, x1 = _axis_cells(triangles, t, lo, cell, dims, 0)
    y0, y1 = _axis_cells(triangles, t, lo, cell, dims, 1)
    z0, z1 = _axis_cells(triangles, t, lo, cell, dims, 2)
    return x0, x1, y0, y1, z0, z1


@numba.njit(nogil=True, cache=True, inline="always")
def _axis_cells(
    triangles: NDArray[np.float64], t: int, lo: NDArray[np.float64], cell: float, dims: NDArray[np.int64], a: int
) -> tuple[int, int]:
    """`_cell_range` along axis a, in scalars: two arrays allocated a triangle had taken more
    than half of the armadillo's grid (86k faces: 29-42 ms, now 13-19 ms, the same lists)."""
    lo_t = min(triangles[t, 0, a], triangles[t, 1, a], triangles[t, 2, a])
    hi_t = max(triangles[t, 0, a], triangles[t, 1, a], triangles[t, 2, a])
    return min(max(int((lo_t - lo[a]) / cell), 0), dims[a] - 1), min(max(int((hi_t - lo[a]) / cell), 0), dims[a] - 1)


@numba.njit(nogil=True, cache=True)
def _bin_triangles(
    triangles: NDArray[np.float64], lo: NDArray[np.float64], cell: float, dims: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR lists of the triangles whose bounding box overlaps each grid cell: (start, items)."""
    ny, nz = dims[1], dims[2]
    start = np.zeros(dims[0] * ny * nz + 1, np.int64)
    for t in range(triangles.shape[0]):
        x0, x1, y0, y1, z0, z1 = _cell_range(triangles, t, lo, cell, dims)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                for z in range(z0, z1 + 1):
                    start[(x * ny + y) * nz + z + 1] += 1
    for c in range(1, start.shape[0]):
        start[c] += start[c - 1]
    items = np.zeros(start[-1], np.int64)
    fill = start.copy()
    for t in range(triangles.shape[0]):
        x0, x1, y0, y1, z0, z1 = _cell_range(triangles, t, lo, cell, dims)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                for z in range(z0, z1 + 1):
                    c = (x * ny + y) * nz + z
                    items[fill[c]] = t
                    fill[c] += 1
    return start, items


@dataclass(frozen=True, slots=True)
class Closest:
    """The nearest surface point of a mesh to each of P points."""

    face: NDArray[np.int64]  # (P,)
    barycentric: NDArray[np.float64]  # (P, 3) weights of the face's three vertices
    distance: NDArray[np.float64]  # (P,) object units


class SurfaceGrid:
    """A mesh's triangles binned in a uniform grid, for exact nearest-point queries.

    The grid covers the mesh's bounds grown by `margin` on every side; query points outside
    it are still answered exactly, only more slowly.
    """

    def __init__(self, mesh: Mesh, *, margin: float = 0.0) -> None:
        self.triangles = np.ascontiguousarray(mesh.positions[mesh.faces], dtype=np.float64)
        corners = self.triangles.reshape(-1, 3)
        lo, hi = bounds(corners)
        self.lo = lo - margin
        extent = np.maximum(hi + margin - self.lo, 1e-12)
        # About eight cells per triangle, at most 2^21 cells (a quarter faster than two,
        # measured on 200k points against 1.7k and 20k faces).
        cells = min(max(8 * mesh.face_count, 1), 1 << 21)
        cell = float((np.prod(extent) / cells) ** (1 / 3))
        self.cell = max(cell, float(extent.max()) / 256)
        self.dims = np.maximum(np.ceil(extent / self.cell).astype(np.int64), 1)
        self.start, self.items = _bin_triangles(self.triangles, self.lo, self.cell, self.dims)

    def closest(self, points: NDArray[np.float64], *, threads: int | None = None) -> Closest:
        """The nearest surface point to each of `points` (P, 3); large batches are split over
        `threads` (default: one per core)."""
        points = np.ascontiguousarray(points, dtype=np.float64)

        def part(a: int, b: int) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
            return _closest(  # type: ignore[no-any-return]
                points[a:b], self.triangles, self.lo, self.cell, self.dims, self.start, self.items
            )

        threads = default_threads() if threads is None else max(1, threads)
        # One span per thread, for batches large enough to be worth splitting.
        per_thread = -(-len(points) // threads) if len(points) >= 10_000 * threads else len(points)
        parts = run_spans(part, even_spans(len(points), per_thread), threads=threads)
        return Closest(
            face=np.concatenate([p[0] for p in parts]),
            barycentric=np.concatenate([p[1] for p in parts]),
            distance=np.concatenate([p[2] for p in parts]),
        )


def closest_points(points: NDArray[np.float64], mesh: Mesh, *, threads: int | None = None) -> Closest:
    """Exact nearest point of `mesh`'s surface to each of `points` (P, 3)."""
    points = np.asarray(points, dtype=np.float64)
    lo, hi = bounds(mesh.positions)
    near, far = bounds(points)
    # Grow the grid to cover the points too: a point outside it searches ring after ring.
    margin = float(max(np.max(lo - near), np.max(far - hi), 0.0))
    return SurfaceGrid(mesh, margin=margin).closest(points, threads=threads)
