"""Padding: every map grown outward from its charts, so bilinear filtering and mip-maps never
read the fill beyond them. Each ring takes the mean of its filled 8-neighbours (renormalised for
unit vectors); the rings come from one chessboard distance transform shared by all maps.
"""

import math

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba

__all__ = ["dilate", "padding_rings"]


@numba.njit(nogil=True, cache=True)
def _chessboard_rings(filled: NDArray[np.bool_], rings: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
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
def _fill_ring(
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


def padding_rings(covered: NDArray[np.bool_], padding_px: int) -> list[NDArray[np.int64]]:
    """Flat texel indices of each of the `padding_px` rings that grow outward from `covered`."""
    if padding_px <= 0:
        return []
    indices, starts = _chessboard_rings(covered, int(padding_px))
    rings = [indices[starts[k - 1] : starts[k]] for k in range(1, int(padding_px) + 1)]
    return [ring for ring in rings if ring.size]


def dilate(
    image: NDArray[np.float32],
    covered: NDArray[np.bool_],
    padding_px: int,
    *,
    renormalise: bool = False,
    rings: list[NDArray[np.int64]] | None = None,
    in_place: bool = False,
) -> NDArray[np.float32]:
    """Grow `image` outward from `covered` texels by `padding_px` rings.

    Each ring takes the mean of its already-filled 8-neighbours, so values flow
    outward from chart borders; texels further out keep their value. Pass the
    `padding_rings` of `covered` to share them between maps; `in_place` pads a
    float32 `image` itself instead of a copy.
    """
    img = image if in_place and image.dtype == np.float32 else np.array(image, dtype=np.float32, copy=True)
    view = img[:, :, None] if img.ndim == 2 else img
    filled = covered.copy()
    for indices in padding_rings(covered, padding_px) if rings is None else rings:
        _fill_ring(view, filled, indices, renormalise)
        filled.ravel()[indices] = True
    return img
