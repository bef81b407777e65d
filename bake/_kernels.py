"""Per-sample loops of the bake, compiled with numba (nogil, so worker threads run in parallel).

Kept apart from maps.py so the math there reads as the docstring says; each
kernel here is a plain loop over samples with the same formulas.
"""

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "surface_rays",
    "nearest",
    "chessboard_rings",
    "fill_ring",
    "png16_rows",
    "angle_weighted_sums",
    "first_equal",
    "components",
]


@numba.njit(nogil=True, cache=True)
def surface_rays(
    positions: NDArray[np.float64],
    normals: NDArray[np.float64],
    faces: NDArray[np.int64],
    face: NDArray[np.int64],
    bary: NDArray[np.float64],
    centre: NDArray[np.float64],
    offset: float,
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    ahead_origin: NDArray[np.float32],
    behind_origin: NDArray[np.float32],
    ahead_dir: NDArray[np.float32],
    behind_dir: NDArray[np.float32],
) -> None:
    """Sample points, unit interpolated normals, and both rays (float32, centred for Embree)."""
    for i in range(face.shape[0]):
        f = face[i]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        w0, w1, w2 = bary[i, 0], bary[i, 1], bary[i, 2]
        nx = w0 * normals[a, 0] + w1 * normals[b, 0] + w2 * normals[c, 0]
        ny = w0 * normals[a, 1] + w1 * normals[b, 1] + w2 * normals[c, 1]
        nz = w0 * normals[a, 2] + w1 * normals[b, 2] + w2 * normals[c, 2]
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if length < 1e-12:
            # Opposite corner normals cancel: use the face normal.
            e1 = positions[b] - positions[a]
            e2 = positions[c] - positions[a]
            nx = e1[1] * e2[2] - e1[2] * e2[1]
            ny = e1[2] * e2[0] - e1[0] * e2[2]
            nz = e1[0] * e2[1] - e1[1] * e2[0]
            length = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
        nx, ny, nz = nx / length, ny / length, nz / length
        for k, nk in ((0, nx), (1, ny), (2, nz)):
            pk = w0 * positions[a, k] + w1 * positions[b, k] + w2 * positions[c, k]
            point[i, k] = pk
            normal[i, k] = nk
            ahead_origin[i, k] = pk - nk * offset - centre[k]
            behind_origin[i, k] = pk + nk * offset - centre[k]
            ahead_dir[i, k] = nk
            behind_dir[i, k] = -nk


@numba.njit(nogil=True, cache=True)
def nearest(
    ahead_prim: NDArray[np.int32],
    ahead_t: NDArray[np.float32],
    ahead_u: NDArray[np.float32],
    ahead_v: NDArray[np.float32],
    behind_prim: NDArray[np.int32],
    behind_t: NDArray[np.float32],
    behind_u: NDArray[np.float32],
    behind_v: NDArray[np.float32],
    offset: float,
    face: NDArray[np.int64],
    signed: NDArray[np.float64],
    uv: NDArray[np.float64],
) -> int:
    """The hit nearest the sample of the two rays; returns the number of samples with none."""
    missed = 0
    for i in range(face.shape[0]):
        da = (ahead_t[i] - offset) if ahead_prim[i] >= 0 else np.inf
        db = (behind_t[i] - offset) if behind_prim[i] >= 0 else np.inf
        if ahead_prim[i] < 0 and behind_prim[i] < 0:
            face[i] = -1
            signed[i] = 0.0
            uv[i, 0] = 0.0
            uv[i, 1] = 0.0
            missed += 1
        elif abs(da) <= abs(db):
            face[i] = ahead_prim[i]
            signed[i] = da
            uv[i, 0] = ahead_u[i]
            uv[i, 1] = ahead_v[i]
        else:
            face[i] = behind_prim[i]
            signed[i] = -db
            uv[i, 0] = behind_u[i]
            uv[i, 1] = behind_v[i]
    return missed


@numba.njit(nogil=True, cache=True)
def fill_ring(
    image: NDArray[np.float32], filled: NDArray[np.bool_], indices: NDArray[np.int64], renormalise: bool
) -> None:
    """Set each ring texel to the mean of its filled 8-neighbours (read before any is written)."""
    h, w, c = image.shape
    values = np.zeros((indices.shape[0], c), np.float64)
    for k in range(indices.shape[0]):
        y, x = indices[k] // w, indices[k] % w
        count = 0
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                yy, xx = y + dy, x + dx
                if 0 <= yy < h and 0 <= xx < w and filled[yy, xx]:
                    count += 1
                    for ch in range(c):
                        values[k, ch] += image[yy, xx, ch]
        length = 0.0
        for ch in range(c):
            values[k, ch] /= count
            length += values[k, ch] * values[k, ch]
        if renormalise and length > 0.0:
            length = math.sqrt(length)
            for ch in range(c):
                values[k, ch] /= length
    for k in range(indices.shape[0]):
        y, x = indices[k] // w, indices[k] % w
        for ch in range(c):
            image[y, x, ch] = values[k, ch]


@numba.njit(nogil=True, cache=True)
def png16_rows(image: NDArray[np.float32], scale: float, offset: float) -> NDArray[np.uint8]:
    """The filtered scanlines of a 16-bit PNG of round(clip(image * scale + offset, 0, 1) * 65535).

    (H, W, C) in, C-contiguous, (H, 1 + W * C * 2) bytes out: each row is filter type 1 (Sub)
    followed by its big-endian samples minus those of the pixel to the left, byte by byte,
    modulo 256.
    """
    height, width, channels = image.shape
    flat = image.reshape(height, width * channels)
    out = np.zeros((height, 1 + width * channels * 2), np.uint8)
    left = np.zeros(channels, np.int64)
    for y in range(height):
        out[y, 0] = 1
        left[:] = 0
        j = 1
        for i in range(width * channels):
            v = min(max(flat[y, i] * scale + offset, 0.0), 1.0)
            q = int(v * 65535.0 + 0.5)
            c = i % channels
            p = left[c]
            out[y, j] = ((q >> 8) - (p >> 8)) & 255
            out[y, j + 1] = ((q & 255) - (p & 255)) & 255
            left[c] = q
            j += 2
    return out


@numba.njit(nogil=True, cache=True)
def first_equal(bits: NDArray[np.uint64]) -> NDArray[np.int64]:
    """(N,) index of the first row equal to each row of an (N, 3) array, by open-addressing hash."""
    n = bits.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int64)
    first = np.zeros(n, np.int64)
    for i in range(n):
        a, b, c = bits[i, 0], bits[i, 1], bits[i, 2]
        h = a * np.uint64(0x9E3779B97F4A7C15)
        h = (h ^ (h >> np.uint64(29)) ^ b) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(32)) ^ c) * np.uint64(0x94D049BB133111EB)
        slot = (h ^ (h >> np.uint64(31))) & mask
        while True:
            j = table[slot]
            if j < 0:
                table[slot] = i
                first[i] = i
                break
            if bits[j, 0] == a and bits[j, 1] == b and bits[j, 2] == c:
                first[i] = j
                break
            slot = (slot + np.uint64(1)) & mask
    return first


@numba.njit(nogil=True, cache=True)
def angle_weighted_sums(
    positions: NDArray[np.float64], faces: NDArray[np.int64], welded: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per welded vertex: sum of unit face normals times corner angle, and of raw face normals."""
    v = positions.shape[0]
    weighted = np.zeros((v, 3), np.float64)
    raw = np.zeros((v, 3), np.float64)
    q = np.zeros((3, 3), np.float64)
    for f in range(faces.shape[0]):
        for c in range(3):
            for k in range(3):
                q[c, k] = positions[faces[f, c], k]
        e1x, e1y, e1z = q[1, 0] - q[0, 0], q[1, 1] - q[0, 1], q[1, 2] - q[0, 2]
        e2x, e2y, e2z = q[2, 0] - q[0, 0], q[2, 1] - q[0, 1], q[2, 2] - q[0, 2]
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        for c in range(3):
            c1, c2 = (c + 1) % 3, (c + 2) % 3
            ax, ay, az = q[c1, 0] - q[c, 0], q[c1, 1] - q[c, 1], q[c1, 2] - q[c, 2]
            bx, by, bz = q[c2, 0] - q[c, 0], q[c2, 1] - q[c, 1], q[c2, 2] - q[c, 2]
            xx, xy, xz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            angle = math.atan2(math.sqrt(xx * xx + xy * xy + xz * xz), ax * bx + ay * by + az * bz)
            w = welded[faces[f, c]]
            raw[w, 0] += nx
            raw[w, 1] += ny
            raw[w, 2] += nz
            if length > 0.0:
                scale = angle / length
                weighted[w, 0] += nx * scale
                weighted[w, 1] += ny * scale
                weighted[w, 2] += nz * scale
    return weighted, raw


@numba.njit(nogil=True, cache=True)
def components(count: int, a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    """Connected components of an undirected graph of `count` nodes and edges (a[i], b[i]).

    Labels are 0..K-1 in order of each component's smallest node (union-find, path halving).
    """
    parent = np.arange(count)
    for i in range(a.shape[0]):
        x, y = a[i], b[i]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x != y:
            if x < y:
                parent[y] = x
            else:
                parent[x] = y
    label = np.full(count, -1, np.int64)
    k = 0
    for i in range(count):
        root = i
        while parent[root] != root:
            root = parent[root]
        if label[root] < 0:
            label[root] = k
            k += 1
        label[i] = label[root]
    return label


@numba.njit(nogil=True, cache=True)
def chessboard_rings(filled: NDArray[np.bool_], rings: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Flat indices of the texels 1..`rings` steps (8-neighbour) from `filled`, ring by ring.

    A two-pass chessboard distance transform (Rosenfeld and Pfaltz 1966): ring k is exactly
    the texels at distance k. Returns (indices, starts): ring k is indices[starts[k-1]:starts[k]].
    """
    h, w = filled.shape
    far = rings + 1
    d = np.full((h, w), far, np.int32)
    for y in range(h):
        for x in range(w):
            if filled[y, x]:
                d[y, x] = 0
                continue
            best = d[y, x]
            if x > 0:
                best = min(best, d[y, x - 1] + 1)
            if y > 0:
                for xx in range(max(x - 1, 0), min(x + 2, w)):
                    best = min(best, d[y - 1, xx] + 1)
            d[y, x] = min(best, far)
    for y in range(h - 1, -1, -1):
        for x in range(w - 1, -1, -1):
            best = d[y, x]
            if best == 0:
                continue
            if x < w - 1:
                best = min(best, d[y, x + 1] + 1)
            if y < h - 1:
                for xx in range(max(x - 1, 0), min(x + 2, w)):
                    best = min(best, d[y + 1, xx] + 1)
            d[y, x] = min(best, far)
    counts = np.zeros(rings + 1, np.int64)
    for y in range(h):
        for x in range(w):
            if 0 < d[y, x] <= rings:
                counts[d[y, x]] += 1
    starts = np.zeros(rings + 1, np.int64)
    for k in range(1, rings + 1):
        starts[k] = starts[k - 1] + counts[k]
    fill = starts.copy()
    indices = np.zeros(starts[rings], np.int64)
    for y in range(h):
        for x in range(w):
            k = d[y, x]
            if 0 < k <= rings:
                indices[fill[k - 1]] = y * w + x
                fill[k - 1] += 1
    return indices, starts


@numba.njit(nogil=True, cache=True)
def _closest_on_triangle(px: float, py: float, pz: float, tri: NDArray[np.float64]) -> tuple[float, float, float]:
    """Barycentric weights (of the 1st, 2nd, 3rd vertex) of the triangle's point nearest to p
    (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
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
def closest_points(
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
    i0 = np.zeros(3, np.int64)
    i1 = np.zeros(3, np.int64)
    for a in range(3):
        lo_t = min(triangles[t, 0, a], triangles[t, 1, a], triangles[t, 2, a])
        hi_t = max(triangles[t, 0, a], triangles[t, 1, a], triangles[t, 2, a])
        i0[a] = min(max(int((lo_t - lo[a]) / cell), 0), dims[a] - 1)
        i1[a] = min(max(int((hi_t - lo[a]) / cell), 0), dims[a] - 1)
    return i0[0], i1[0], i0[1], i1[1], i0[2], i1[2]


@numba.njit(nogil=True, cache=True)
def bin_triangles(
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
