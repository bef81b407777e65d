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
    "accumulate",
    "finish",
    "chessboard_rings",
    "fill_ring",
    "encode16",
    "angle_weighted_sums",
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
def accumulate(
    texel: NDArray[np.int64],
    low_face: NDArray[np.int64],
    bary: NDArray[np.float64],
    point: NDArray[np.float64],
    normal: NDArray[np.float64],
    hit_face: NDArray[np.int64],
    signed: NDArray[np.float64],
    uv: NDArray[np.float64],
    low_faces: NDArray[np.int64],
    low_normals: NDArray[np.float64],
    corner_tangent: NDArray[np.float64],
    corner_sign: NDArray[np.float64],
    dense_faces: NDArray[np.int64],
    dense_normals: NDArray[np.float64],
    want_os: bool,
    want_ts: bool,
    want_h: bool,
    want_p: bool,
    sum_os: NDArray[np.float64],
    sum_ts: NDArray[np.float64],
    sum_h: NDArray[np.float64],
    sum_p: NDArray[np.float64],
    count: NDArray[np.int64],
) -> None:
    """Add each hit's maps to its texel's sums (callers give each thread whole texels)."""
    for i in range(texel.shape[0]):
        g = hit_face[i]
        if g < 0:
            continue
        t = texel[i]
        count[t] += 1
        u, v = uv[i, 0], uv[i, 1]
        a, b, c = dense_faces[g, 0], dense_faces[g, 1], dense_faces[g, 2]
        w0 = 1.0 - u - v
        dx = w0 * dense_normals[a, 0] + u * dense_normals[b, 0] + v * dense_normals[c, 0]
        dy = w0 * dense_normals[a, 1] + u * dense_normals[b, 1] + v * dense_normals[c, 1]
        dz = w0 * dense_normals[a, 2] + u * dense_normals[b, 2] + v * dense_normals[c, 2]
        length = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-300)
        dx, dy, dz = dx / length, dy / length, dz / length
        if want_os:
            sum_os[t, 0] += dx
            sum_os[t, 1] += dy
            sum_os[t, 2] += dz
        if want_h:
            sum_h[t] += signed[i]
        if want_p:
            for k in range(3):
                sum_p[t, k] += point[i, k] + normal[i, k] * signed[i]
        if want_ts:
            f = low_face[i]
            tx = ty = tz = nx = ny = nz = s = 0.0
            for corner in range(3):
                w = bary[i, corner]
                vtx = low_faces[f, corner]
                tx += w * corner_tangent[f, corner, 0]
                ty += w * corner_tangent[f, corner, 1]
                tz += w * corner_tangent[f, corner, 2]
                nx += w * low_normals[vtx, 0]
                ny += w * low_normals[vtx, 1]
                nz += w * low_normals[vtx, 2]
                s += w * corner_sign[f, corner]
            sign = -1.0 if s < 0.0 else 1.0
            # B = sign * (N x T), not renormalised, as Blender's baker builds it.
            bx = sign * (ny * tz - nz * ty)
            by = sign * (nz * tx - nx * tz)
            bz = sign * (nx * ty - ny * tx)
            # inv([T B N]) has rows (B x N, N x T, T x B) / det, det = T . (B x N).
            r0x, r0y, r0z = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
            r1x, r1y, r1z = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
            r2x, r2y, r2z = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
            det = tx * r0x + ty * r0y + tz * r0z
            if abs(det) > 1e-300:
                lx = (r0x * dx + r0y * dy + r0z * dz) / det
                ly = (r1x * dx + r1y * dy + r1z * dz) / det
                lz = (r2x * dx + r2y * dy + r2z * dz) / det
                ll = max(math.sqrt(lx * lx + ly * ly + lz * lz), 1e-300)
                sum_ts[t, 0] += lx / ll
                sum_ts[t, 1] += ly / ll
                sum_ts[t, 2] += lz / ll
            else:
                sum_ts[t, 2] += 1.0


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
def finish(
    base: int,
    count: NDArray[np.int64],
    sum_os: NDArray[np.float64],
    sum_ts: NDArray[np.float64],
    sum_h: NDArray[np.float64],
    sum_p: NDArray[np.float64],
    out_count: NDArray[np.int32],
    out_os: NDArray[np.float32],
    out_ts: NDArray[np.float32],
    out_h: NDArray[np.float32],
    out_p: NDArray[np.float64],
) -> None:
    """Write one chunk's texel means (normals renormalised) into the full images at `base`.

    Texels with no hit keep the images' fill; empty sum arrays mean "map not asked for".
    """
    for i in range(count.shape[0]):
        n = count[i]
        if n == 0:
            continue
        t = base + i
        out_count[t] = n
        if sum_os.shape[0]:
            length = math.sqrt(sum_os[i, 0] ** 2 + sum_os[i, 1] ** 2 + sum_os[i, 2] ** 2)
            if length > 0.0:
                for k in range(3):
                    out_os[t, k] = sum_os[i, k] / length
        if sum_ts.shape[0]:
            length = math.sqrt(sum_ts[i, 0] ** 2 + sum_ts[i, 1] ** 2 + sum_ts[i, 2] ** 2)
            if length > 0.0:
                for k in range(3):
                    out_ts[t, k] = sum_ts[i, k] / length
        if sum_h.shape[0]:
            out_h[t] = sum_h[i] / n
        if sum_p.shape[0]:
            for k in range(3):
                out_p[t, k] = sum_p[i, k] / n


@numba.njit(nogil=True, cache=True)
def encode16(image: NDArray[np.float32], scale: float, offset: float) -> NDArray[np.uint16]:
    """round(clip(image * scale + offset, 0, 1) * 65535) as uint16, in one pass and one allocation."""
    flat = image.reshape(-1)
    out = np.zeros(flat.shape[0], np.uint16)
    for i in range(flat.shape[0]):
        v = flat[i] * scale + offset
        v = min(max(v, 0.0), 1.0)
        out[i] = np.uint16(math.floor(v * 65535.0 + 0.5))
    return out.reshape(image.shape)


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
