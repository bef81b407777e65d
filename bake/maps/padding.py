"""Padding: every map grown outward from its charts, so bilinear filtering and mip-maps never
read the fill beyond them. Each ring takes the mean of its filled 8-neighbours (renormalised for
unit vectors); the rings come from one chessboard distance transform shared by all maps.
"""

import math

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["dilate", "padding_rings"]


@numba.njit(nogil=True, cache=True)
def _chessboard_rings(
    filled: NDArray[np.bool_], rings: int, first: int, end: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Flat indices of the texels of rows first..end that lie 1..`rings` steps (8-neighbour)
    from `filled`, ring by ring.

    A two-pass chessboard distance transform (Rosenfeld and Pfaltz 1966) over those rows and
    `rings` rows either side: a texel within `rings` steps of a filled one has it within that
    many rows, so ring k of the rows is exactly their texels at distance k, whatever lies
    farther. Returns (indices, starts): ring k is indices[starts[k-1]:starts[k]], row-major.
    """
    h, w = filled.shape
    top, bottom = max(first - rings, 0), min(end + rings, h)
    far = rings + 1
    d = np.full((bottom - top, w), far, np.int32)
    for y in range(top, bottom):
        r = y - top
        for x in range(w):
            if filled[y, x]:
                d[r, x] = 0
                continue
            best = d[r, x]
            if x > 0:
                best = min(best, d[r, x - 1] + 1)
            if r > 0:
                for xx in range(max(x - 1, 0), min(x + 2, w)):
                    best = min(best, d[r - 1, xx] + 1)
            d[r, x] = min(best, far)
    for r in range(bottom - top - 1, -1, -1):
        for x in range(w - 1, -1, -1):
            best = d[r, x]
            if best == 0:
                continue
            if x < w - 1:
                best = min(best, d[r, x + 1] + 1)
            if r < bottom - top - 1:
                for xx in range(max(x - 1, 0), min(x + 2, w)):
                    best = min(best, d[r + 1, xx] + 1)
            d[r, x] = min(best, far)
    counts = np.zeros(rings + 1, np.int64)
    for y in range(first, end):
        for x in range(w):
            k = d[y - top, x]
            if 0 < k <= rings:
                counts[k] += 1
    starts = np.zeros(rings + 1, np.int64)
    for k in range(1, rings + 1):
        starts[k] = starts[k - 1] + counts[k]
    fill = starts.copy()
    indices = np.zeros(starts[rings], np.int64)
    for y in range(first, end):
        for x in range(w):
            k = d[y - top, x]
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


@numba.njit(nogil=True, cache=True)
def _fill_ring_labels(image: NDArray[np.float32], filled: NDArray[np.bool_], indices: NDArray[np.int64]) -> None:
    """Set each ring texel to the value most of its filled 8-neighbours hold (read before any
    is written; a tie goes to the first met, rows top to bottom, each left to right)."""
    h, w, c = image.shape
    chosen = np.zeros(indices.shape[0], np.int64)  # the flat index of the neighbour it copies
    for k in range(indices.shape[0]):
        y, x = indices[k] // w, indices[k] % w
        best, most = -1, 0
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                yy, xx = y + dy, x + dx
                if not (0 <= yy < h and 0 <= xx < w and filled[yy, xx]):
                    continue
                same = 0  # the filled neighbours holding this one's value
                for ey in range(-1, 2):
                    for ex in range(-1, 2):
                        y2, x2 = y + ey, x + ex
                        if 0 <= y2 < h and 0 <= x2 < w and filled[y2, x2]:
                            equal = True
                            for ch in range(c):
                                equal = equal and image[y2, x2, ch] == image[yy, xx, ch]
                            same += equal
                if same > most:
                    best, most = yy * w + xx, same
        chosen[k] = best
    for k in range(indices.shape[0]):
        y, x = indices[k] // w, indices[k] % w
        for ch in range(c):
            image[y, x, ch] = image[chosen[k] // w, chosen[k] % w, ch]


# Rows per band of the distance transform, each band with `padding_px` rows either side.
RING_BAND_ROWS = 256


def padding_rings(covered: NDArray[np.bool_], padding_px: int) -> list[NDArray[np.int64]]:
    """Flat texel indices of each of the `padding_px` rings that grow outward from `covered`:
    bands of rows on every core, joined in row order (the same lists as one pass makes). The
    torus's 8 rings, medians of 5 against one pass: 2048 px 31 -> 23 ms, 4096 px 151 -> 73 ms,
    8192 px 599 -> 271 ms."""
    if padding_px <= 0:
        return []
    rings = int(padding_px)
    spans = even_spans(covered.shape[0], RING_BAND_ROWS)
    bands = run_spans(lambda a, b: _chessboard_rings(covered, rings, a, b), spans, threads=default_threads())
    out = [
        np.concatenate([indices[starts[k - 1] : starts[k]] for indices, starts in bands]) for k in range(1, rings + 1)
    ]
    return [ring for ring in out if ring.size]


def dilate(
    image: NDArray[np.float32],
    covered: NDArray[np.bool_],
    padding_px: int,
    *,
    renormalise: bool = False,
    labels: bool = False,
    rings: list[NDArray[np.int64]] | None = None,
    in_place: bool = False,
) -> NDArray[np.float32]:
    """Grow `image` outward from `covered` texels by `padding_px` rings.

    Each ring takes the mean of its already-filled 8-neighbours, so values flow
    outward from chart borders; texels further out keep their value. With `labels`
    (a map of labels, material_id's) each takes instead the value most of those
    neighbours hold, never a blend. Pass the `padding_rings` of `covered` to share
    them between maps; `in_place` pads a float32 `image` itself instead of a copy.
    """
    img = image if in_place and image.dtype == np.float32 else np.array(image, dtype=np.float32, copy=True)
    view = img[:, :, None] if img.ndim == 2 else img
    filled = covered.copy()
    for indices in padding_rings(covered, padding_px) if rings is None else rings:
        if labels:
            _fill_ring_labels(view, filled, indices)
        else:
            _fill_ring(view, filled, indices, renormalise)
        filled.ravel()[indices] = True
    return img
