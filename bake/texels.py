"""Texel centres -> (face, barycentric) samples on the low-poly surface.

Convention (written once, here): texture coordinate (u, v) lands at pixel
coordinates x = u * size, y = (1 - v) * size, so v = 1 is image row 0, as in
OBJ files and Blender. Texel (row, col) has its centre at (col + 0.5, row + 0.5).

With `samples` = k * k, each texel is split into a k x k stratified grid of
sub-texels and each sub-texel centre is a sample; the maps average them.

Rasterisation uses edge functions with a top-left rule, each shared edge
evaluated in one canonical vertex order, so a sample on an edge between two
faces belongs to exactly one of them. Where UV faces overlap (existing UVs
with stacked or mirrored islands), the first face in face order keeps the
sample and the overlap is counted.
"""

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._malloc import sparse_zeros
from bake._numba import numba
from bake.mesh import Mesh
from bake.parallel import default_threads, even_spans, run_spans

__all__ = ["TexelSamples", "texel_samples", "samples_per_side"]

# Texel rows gathered by one thread at a time.
ROWS_PER_BAND = 64


@dataclass(frozen=True, slots=True)
class TexelSamples:
    """A texture's samples, held as the low-poly face that owns each sub-texel (`owner`); the
    samples themselves, (texel, face, barycentric) in texel order, are gathered where they are
    used: a band of texel rows at a time (`rows`, what the bake's workers take), every n-th
    (`every`), or whole (`texel`, `face`, `barycentric`, gathered once when first asked).
    Gathered whole, a 2048 px texture's 9.3M samples at 4 a texel took 374 MB, and the first
    writes to that fresh memory 0.8 s of the 1.0 s the samples took here."""

    size_px: int
    per_side: int  # k: each texel holds k * k sub-texel samples
    overlapping: int  # samples claimed by more than one face; the first face kept them
    owner: NDArray[np.int32]  # (W * W,) index into `corners` of each sub-texel's face, -1 none; W = size_px * k
    corners: NDArray[np.float64]  # (F', 3, 2) the faces' corners in sub-texel units
    row_start: NDArray[np.int64]  # (size_px + 1,) index of each texel row's first sample, then the count
    face_ids: NDArray[np.int64] | None = None  # the mesh's face of each of `corners`, where only some were given
    _whole: dict[str, NDArray[Any]] = field(default_factory=dict, repr=False, compare=False)

    @property
    def count(self) -> int:
        """The number of samples."""
        return int(self.row_start[-1])

    def rows(self, first: int, end: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """The samples of texel rows [first, end): (texel, face, barycentric), samples
        row_start[first] to row_start[end]."""
        start, stop = int(self.row_start[first]), int(self.row_start[end])
        texel = np.zeros(stop - start, np.int64)
        face = np.zeros(stop - start, np.int64)
        barycentric = np.zeros((stop - start, 3), np.float64)
        _gather(
            self.owner, self.corners, self.size_px, self.per_side, first, end, start, 1, start, texel, face, barycentric
        )
        return texel, self._mesh_faces(face), barycentric

    def every(self, stride: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Samples 0, stride, 2 * stride, ...: (face, barycentric)."""
        count = -(-self.count // stride)
        face = np.zeros(count, np.int64)
        barycentric = np.zeros((count, 3), np.float64)
        self._gather_bands(stride, np.zeros(count, np.int64), face, barycentric)
        return self._mesh_faces(face), barycentric

    @property
    def texel(self) -> NDArray[np.int64]:
        """(N,) row * size_px + col of the texel each sample belongs to."""
        return self._gathered()["texel"]

    @property
    def face(self) -> NDArray[np.int64]:
        """(N,) low-poly face under each sample."""
        return self._gathered()["face"]

    @property
    def barycentric(self) -> NDArray[np.float64]:
        """(N, 3) weights of the face's three corners."""
        return self._gathered()["barycentric"]

    @property
    def covered(self) -> NDArray[np.bool_]:
        """(size_px, size_px) texels holding at least one sample."""
        mask = np.zeros((self.size_px, self.size_px), np.bool_)
        run_spans(
            lambda a, b: _covered_rows(self.owner, self.size_px, self.per_side, a, b, mask),
            even_spans(self.size_px, ROWS_PER_BAND),
            threads=default_threads(),
        )
        return mask

    def _gathered(self) -> dict[str, NDArray[Any]]:
        if not self._whole:
            texel = np.zeros(self.count, np.int64)
            face = np.zeros(self.count, np.int64)
            barycentric = np.zeros((self.count, 3), np.float64)
            self._gather_bands(1, texel, face, barycentric)
            self._whole.update(texel=texel, face=self._mesh_faces(face), barycentric=barycentric)
        return self._whole

    def _gather_bands(
        self, stride: int, texel: NDArray[np.int64], face: NDArray[np.int64], barycentric: NDArray[np.float64]
    ) -> None:
        """Every stride-th sample into the outputs, each band of rows on its own thread."""
        run_spans(
            lambda a, b: _gather(
                self.owner, self.corners, self.size_px, self.per_side, a, b, int(self.row_start[a]), stride, 0,
                texel, face, barycentric,
            ),
            even_spans(self.size_px, ROWS_PER_BAND),
            threads=default_threads(),
        )  # fmt: skip

    def _mesh_faces(self, face: NDArray[np.int64]) -> NDArray[np.int64]:
        return face if self.face_ids is None else self.face_ids[face]


def samples_per_side(samples: int) -> int:
    k = math.isqrt(samples)
    if samples < 1 or k * k != samples:
        raise ValueError(f"`samples`: expected a square number (1, 4, 9, 16, ...), found {samples}")
    return k


@numba.njit(cache=True)
def _edge(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@numba.njit(nogil=True, cache=True)
def _rasterise(xy: NDArray[np.float64], width: int, owner: NDArray[np.int32], first_row: int, end_row: int) -> int:
    """Write the face index of each covered sub-texel of sub-texel rows [first_row, end_row)
    into owner (-1 elsewhere, written here first); returns the samples claimed twice there."""
    for i in range(first_row * width, end_row * width):
        owner[i] = -1
    overlaps = 0
    for f in range(xy.shape[0]):
        x0, y0 = xy[f, 0, 0], xy[f, 0, 1]
        x1, y1 = xy[f, 1, 0], xy[f, 1, 1]
        x2, y2 = xy[f, 2, 0], xy[f, 2, 1]
        area = _edge(x0, y0, x1, y1, x2, y2)
        if area == 0.0 or not math.isfinite(area):
            continue
        orient = 1.0 if area > 0 else -1.0
        lo_x = max(int(math.floor(min(x0, x1, x2) - 0.5)), 0)
        hi_x = min(int(math.ceil(max(x0, x1, x2) - 0.5)), width - 1)
        lo_y = max(int(math.floor(min(y0, y1, y2) - 0.5)), first_row)
        hi_y = min(int(math.ceil(max(y0, y1, y2) - 0.5)), end_row - 1)
        for py in range(lo_y, hi_y + 1):
            cy = py + 0.5
            for px in range(lo_x, hi_x + 1):
                cx = px + 0.5
                inside = True
                for e in range(3):
                    ax, ay = xy[f, e, 0], xy[f, e, 1]
                    bx, by = xy[f, (e + 1) % 3, 0], xy[f, (e + 1) % 3, 1]
                    # Evaluate in a canonical order so both faces of an edge get
                    # exactly opposite values.
                    if ax < bx or (ax == bx and ay < by):
                        w = _edge(ax, ay, bx, by, cx, cy)
                    else:
                        w = -_edge(bx, by, ax, ay, cx, cy)
                    w *= orient
                    if w < 0.0:
                        inside = False
                        break
                    if w == 0.0:
                        # Top-left rule on the edge direction, seen with the face
                        # turned counter-clockwise.
                        dx = (bx - ax) * orient
                        dy = (by - ay) * orient
                        if not (dy < 0.0 or (dy == 0.0 and dx > 0.0)):
                            inside = False
                            break
                if inside:
                    i = py * width + px
                    if owner[i] < 0:
                        owner[i] = f
                    else:
                        overlaps += 1
    return overlaps


def texel_samples(
    mesh: Mesh, *, size_px: int, samples: int = 1, faces: NDArray[np.int64] | None = None, tile: int = 0
) -> TexelSamples:
    """Every (sub-)texel centre inside a UV face, as a point on that face, in texel order.

    Parameters
    ----------
    mesh : Mesh
        Must have uvs.
    size_px : int
        Side of the square texture.
    samples : int
        Samples per texel, a square number (1, 4, 9, ...).
    faces : (F',) int, optional
        Only these faces (ids into the mesh's faces, which the samples keep).
    tile : int
        The UDIM tile the texture is, counted from 0 (1001): texture coordinate u lands at
        x = (u - tile) * size.
    """
    if mesh.uvs is None:
        raise ValueError("texel_samples needs a mesh with uvs")
    k = samples_per_side(samples)
    width = size_px * k
    chosen = mesh.faces if faces is None else mesh.faces[faces]
    corner_uv = mesh.uvs[chosen]  # (F, 3, 2)
    xy = np.zeros_like(corner_uv)
    xy[..., 0] = (corner_uv[..., 0] - tile) * width
    xy[..., 1] = (1.0 - corner_uv[..., 1]) * width
    # Filled with -1 by the bands, each its own rows, in small pages: at 8192 px (268 MB) the
    # stage took 0.54-1.12 s with np.full (one thread, numpy's huge pages), 0.34-0.41 s so.
    owner = sparse_zeros(width * width, np.int32)
    flat = np.ascontiguousarray(xy)
    # Bands of rows on a thread each, every band visiting the faces in order: the first face
    # still keeps a sample two claim. 0.13 s of 0.22 on one thread for 5,000 faces at 2048 px.
    bands = even_spans(size_px, ROWS_PER_BAND)
    threads = default_threads()
    overlaps = sum(run_spans(lambda a, b: _rasterise(flat, width, owner, a * k, b * k), bands, threads=threads))
    per_row = np.zeros(size_px, dtype=np.int64)
    run_spans(lambda a, b: _row_counts(owner, width, k, a, b, per_row), bands, threads=threads)
    row_start = np.concatenate([[0], np.cumsum(per_row)])
    ids = None if faces is None else np.asarray(faces, dtype=np.int64)
    return TexelSamples(size_px, k, int(overlaps), owner, flat, row_start, ids)


@numba.njit(nogil=True, cache=True)
def _covered_rows(
    owner: NDArray[np.int32], size_px: int, k: int, first_row: int, end_row: int, out: NDArray[np.bool_]
) -> None:
    """Texels of rows [first_row, end_row) with a covered sub-texel: 0.012-0.021 s at 2048 px
    and 4 samples, where numpy's `(owner.reshape(S, k, S, k) >= 0).any(axis=(1, 3))` took 0.13 s."""
    width = size_px * k
    for row in range(first_row, end_row):
        for j in range(k):
            start = (row * k + j) * width
            for col in range(size_px):
                if out[row, col]:
                    continue
                for i in range(k):
                    if owner[start + col * k + i] >= 0:
                        out[row, col] = True
                        break


@numba.njit(nogil=True, cache=True)
def _row_counts(
    owner: NDArray[np.int32], width: int, k: int, first_row: int, end_row: int, out: NDArray[np.int64]
) -> None:
    """Covered sub-texels of each texel row in [first_row, end_row)."""
    for row in range(first_row, end_row):
        n = 0
        for i in range(row * k * width, (row + 1) * k * width):
            if owner[i] >= 0:
                n += 1
        out[row] = n


@numba.njit(nogil=True, cache=True)
def _gather(
    owner: NDArray[np.int32],
    xy: NDArray[np.float64],
    size_px: int,
    k: int,
    first_row: int,
    end_row: int,
    start: int,
    stride: int,
    base: int,
    texel: NDArray[np.int64],
    face: NDArray[np.int64],
    barycentric: NDArray[np.float64],
) -> None:
    """Collect the covered sub-texels of texel rows [first_row, end_row) in texel order, with
    barycentrics of their centres: of the samples, `start` the index of the rows' first, those
    whose index is a multiple of `stride`, sample j into row j // stride - base of the outputs."""
    width = size_px * k
    n = start
    pick = -(-start // stride) * stride  # the next index to keep
    out = pick // stride - base
    for row in range(first_row, end_row):
        for col in range(size_px):
            for j in range(k):
                for i in range(k):
                    sy = row * k + j
                    sx = col * k + i
                    f = owner[sy * width + sx]
                    if f < 0:
                        continue
                    if n != pick:
                        n += 1
                        continue
                    x, y = sx + 0.5, sy + 0.5
                    ax, ay = xy[f, 0, 0], xy[f, 0, 1]
                    bx, by = xy[f, 1, 0], xy[f, 1, 1]
                    cx, cy = xy[f, 2, 0], xy[f, 2, 1]
                    area = _edge(ax, ay, bx, by, cx, cy)
                    # Samples on an edge can come out a rounding error outside the face.
                    w0 = max(_edge(bx, by, cx, cy, x, y) / area, 0.0)
                    w1 = max(_edge(cx, cy, ax, ay, x, y) / area, 0.0)
                    w2 = max(_edge(ax, ay, bx, by, x, y) / area, 0.0)
                    total = w0 + w1 + w2
                    texel[out] = row * size_px + col
                    face[out] = f
                    barycentric[out, 0] = w0 / total
                    barycentric[out, 1] = w1 / total
                    barycentric[out, 2] = w2 / total
                    out += 1
                    pick += stride
                    n += 1
