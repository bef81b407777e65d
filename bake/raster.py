"""The renders' camera samples by rasterising: the face each sample sees first, and where.

A render's camera samples (bake.render: pixel by pixel, row by row, the k x k samples of a pixel
together, each at its sub-pixel centre) lie on a regular grid of the image plane, and every ray
starts at the eye: the face a sample's ray meets first is the nearest face whose projection
covers the sample. So the faces are projected once and each is scanned over the samples of its
box, keeping the nearest (largest 1 / depth); its barycentrics at the sample, corrected for
perspective, are those of the ray's hit (u, v: the weights of the face's second and third
corners, as Embree gives them).

Shared edges are watertight: each edge's function is computed once per pair of corners, in the
order of their vertex indices, so the two faces of an edge see the same value with opposite
signs, and a sample on the edge goes to one of them (the top-left rule). Faces are scanned in
bands of sample rows, a band per task on every core; each band's answer depends on its faces
alone, so the split never changes a render.

Against Embree's camera rays (rtcIntersect16, the box around the mesh culled), the armadillo's
5,405-face level at 2048 px and 4 samples: 0.43-0.51 s for the rays inside a render (1.13 s
alone, in a slower hour), 0.06-0.11 s rasterised; its 86k-face dense mesh 0.81 s against
0.09-0.15 s. A mesh
that reaches behind the eye's plane is not rasterised (`camera_samples` answers None; the
caller traces rays): bake's cameras frame the mesh from outside it.
"""

import math

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.parallel import default_threads, run_spans

__all__ = ["camera_samples"]

# Sample rows per band: a task's share of the image.
BAND_ROWS = 32


def camera_samples(
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    eye: NDArray[np.float64],
    forward: NDArray[np.float64],
    right: NDArray[np.float64],
    up: NDArray[np.float64],
    tan_half_fov: float,
    size: int,
    per_side: int,
) -> tuple[NDArray[np.int32], NDArray[np.float32], NDArray[np.float32]] | None:
    """The face each of the camera's size^2 * k^2 samples sees (-1 where none) and its u and v
    (0 where none; their pages are written at hits only), or None where a face reaches from in
    front of the eye to behind it."""
    rel = np.asarray(positions, np.float64) - eye
    depth = rel @ forward
    faces = np.ascontiguousarray(faces, np.int64)
    ahead = depth[faces] > 1e-9 * max(float(np.abs(depth).max(initial=0.0)), 1e-300)
    if (ahead.any(axis=1) & ~ahead.all(axis=1)).any():
        return None
    seen = np.flatnonzero(ahead.all(axis=1))
    total = (size * per_side) ** 2
    # Embree's own widths (int32 faces, float32 barycentrics), as the traced samples have them.
    face = np.full(total, -1, np.int32)
    u, v = np.zeros(total, np.float32), np.zeros(total, np.float32)
    if not len(seen):
        return face, u, v
    safe = np.where(depth > 0, depth, 1.0)
    # Grid coordinates: sample (row r, column c) of the (S k) x (S k) grid sits at (c, r).
    half = 0.5 * size * per_side
    gx = ((rel @ right) / safe / tan_half_fov + 1.0) * half - 0.5
    gy = (1.0 - (rel @ up) / safe / tan_half_fov) * half - 0.5
    inverse_depth = 1.0 / safe
    width = size * per_side
    bands = math.ceil(width / BAND_ROWS)
    start, listed = _bin_by_band(gx, gy, faces, seen, width, bands)
    tasks = [(b, b + 1) for b in range(bands) if start[b + 1] > start[b]]

    def scan(a: int, b: int) -> None:
        _scan_band(a, gx, gy, inverse_depth, faces, start, listed, width, size, per_side, face, u, v)

    run_spans(scan, tasks, threads=default_threads())
    return face, u, v


@numba.njit(nogil=True, cache=True)
def _rows_and_columns(
    gx: NDArray[np.float64], gy: NDArray[np.float64], tri: NDArray[np.int64], width: int
) -> tuple[int, int, int, int]:
    """The sample rows and columns of the grid inside a face's box (empty ranges where none)."""
    lo_x = min(gx[tri[0]], gx[tri[1]], gx[tri[2]])
    hi_x = max(gx[tri[0]], gx[tri[1]], gx[tri[2]])
    lo_y = min(gy[tri[0]], gy[tri[1]], gy[tri[2]])
    hi_y = max(gy[tri[0]], gy[tri[1]], gy[tri[2]])
    # Clamped before the conversion: a face far off screen projects beyond any integer.
    c0 = int(math.ceil(max(lo_x, 0.0)))
    c1 = int(math.floor(min(hi_x, width - 1.0)))
    r0 = int(math.ceil(max(lo_y, 0.0)))
    r1 = int(math.floor(min(hi_y, width - 1.0)))
    return r0, r1, c0, c1


@numba.njit(nogil=True, cache=True)
def _bin_by_band(
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    faces: NDArray[np.int64],
    seen: NDArray[np.int64],
    width: int,
    bands: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The faces of `seen` whose box holds samples, listed by each band of BAND_ROWS rows that
    the box meets (in face order): band b's are listed[start[b]:start[b + 1]]."""
    count = np.zeros(bands + 1, np.int64)
    for f in seen:
        r0, r1, c0, c1 = _rows_and_columns(gx, gy, faces[f], width)
        if r0 > r1 or c0 > c1:
            continue
        for b in range(r0 // BAND_ROWS, r1 // BAND_ROWS + 1):
            count[b + 1] += 1
    start = np.cumsum(count)
    listed = np.zeros(start[-1], np.int64)
    filled = start[:-1].copy()
    for f in seen:
        r0, r1, c0, c1 = _rows_and_columns(gx, gy, faces[f], width)
        if r0 > r1 or c0 > c1:
            continue
        for b in range(r0 // BAND_ROWS, r1 // BAND_ROWS + 1):
            listed[filled[b]] = f
            filled[b] += 1
    return start, listed


@numba.njit(nogil=True, cache=True, inline="always")
def _edge(
    gx: NDArray[np.float64], gy: NDArray[np.float64], i: int, j: int
) -> tuple[float, float, float, float, float, bool]:
    """The edge from corner i to corner j as (ex, ey, ox, oy, sign, owns): its function at (x, y)
    is sign * (ex (y - oy) - ey (x - ox)), positive on its left (the cross product (j - i) x
    (s - i)), evaluated from the lower vertex index so that both faces of an edge see the same
    value with opposite signs; `owns`: whether the edge, taken from i to j, is top-left (rising,
    or level and running towards -x), so that the face on its left owns the samples on it."""
    a, b = (i, j) if i < j else (j, i)
    dx, dy = gx[j] - gx[i], gy[j] - gy[i]
    return gx[b] - gx[a], gy[b] - gy[a], gx[a], gy[a], (1.0 if i < j else -1.0), (dy > 0.0 or (dy == 0.0 and dx < 0.0))


@numba.njit(nogil=True, cache=True)
def _scan_band(
    band: int,
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    inverse_depth: NDArray[np.float64],
    faces: NDArray[np.int64],
    start: NDArray[np.int64],
    listed: NDArray[np.int64],
    width: int,
    size: int,
    k: int,
    face: NDArray[np.int32],
    u: NDArray[np.float32],
    v: NDArray[np.float32],
) -> None:
    """The nearest face at each sample of band `band`, and its perspective-correct weights."""
    top = band * BAND_ROWS
    rows = min(BAND_ROWS, width - top)
    nearest = np.zeros((rows, width))  # 1 / depth of the nearest face so far; 0: none
    for n in range(start[band], start[band + 1]):
        f = listed[n]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        r0, r1, c0, c1 = _rows_and_columns(gx, gy, faces[f], width)
        r0, r1 = max(r0, top), min(r1, top + rows - 1)
        # Twice the signed area; a face seen edge-on covers no sample.
        area = (gx[b] - gx[a]) * (gy[c] - gy[a]) - (gy[b] - gy[a]) * (gx[c] - gx[a])
        if area == 0.0:
            continue
        # Corners in the order that makes the area positive: every edge function is then
        # positive inside, edge (b, c)'s the weight of a times the area, and so on round.
        swapped = area < 0.0
        if swapped:
            b, c = c, b
            area = -area
        ex0, ey0, ox0, oy0, s0, own0 = _edge(gx, gy, b, c)
        ex1, ey1, ox1, oy1, s1, own1 = _edge(gx, gy, c, a)
        ex2, ey2, ox2, oy2, s2, own2 = _edge(gx, gy, a, b)
        ia, ib, ic = inverse_depth[a] / area, inverse_depth[b] / area, inverse_depth[c] / area
        for r in range(r0, r1 + 1):
            y = float(r)
            for col in range(c0, c1 + 1):
                x = float(col)
                w0 = s0 * (ex0 * (y - oy0) - ey0 * (x - ox0))
                if w0 < 0.0 or (w0 == 0.0 and not own0):
                    continue
                w1 = s1 * (ex1 * (y - oy1) - ey1 * (x - ox1))
                if w1 < 0.0 or (w1 == 0.0 and not own1):
                    continue
                w2 = s2 * (ex2 * (y - oy2) - ey2 * (x - ox2))
                if w2 < 0.0 or (w2 == 0.0 and not own2):
                    continue
                za, zb, zc = w0 * ia, w1 * ib, w2 * ic
                z = za + zb + zc
                if z <= nearest[r - top, col]:
                    continue
                nearest[r - top, col] = z
                i = (((r // k) * size + col // k) * k + r % k) * k + col % k
                face[i] = f
                # Embree's u and v: the weights of the face's own second and third corners.
                second, third = (zc, zb) if swapped else (zb, zc)
                u[i], v[i] = np.float32(second / z), np.float32(third / z)
