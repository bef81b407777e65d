"""A fast reader for plain Wavefront OBJ files (v, vt, vn and f lines).

trimesh reads a 300k-face OBJ in about 0.5 s, after 0.4 s of importing itself;
this reader takes about 0.1 s. A numba pass sorts the lines and parses face
indices; numbers are parsed by numpy's C parser, so values round exactly as
trimesh's do. It keeps what `trimesh.load(path, process=False)` keeps: face
order, corner order, and one vertex per distinct (v, vt, vn) triple, in v
order. Anything it does not handle returns None, and the caller falls
back to trimesh: `v` lines with colours or w, polygons, `l`/`p` elements,
corners with and without vt in one file, out-of-range indices.
"""

import warnings

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["read_plain_obj", "corner_key"]

_SPACE, _TAB, _CR, _LF, _HASH = 32, 9, 13, 10, 35


@numba.njit(cache=True)
def _is_space(c: int) -> bool:
    return c == _SPACE or c == _TAB or c == _CR


@numba.njit(cache=True)
def _next_line(data: NDArray[np.uint8], i: int) -> tuple[int, int, int]:
    """(start, end, next) of the line at i: leading blanks skipped, end at its newline."""
    n = data.shape[0]
    while i < n and _is_space(data[i]):
        i += 1
    start = i
    while i < n and data[i] != _LF:
        i += 1
    return start, i, i + 1


@numba.njit(cache=True)
def _sizes(data: NDArray[np.uint8]) -> NDArray[np.int64]:
    """[f lines, bytes of v lines, of vt lines, of vn lines]: what `_scan` needs room for."""
    n = data.shape[0]
    sizes = np.zeros(4, np.int64)
    i = 0
    while i < n:
        # The same line reader as _scan, so both classify every line the same way.
        start, end, i = _next_line(data, i)
        length = end - start + 1
        c0 = data[start] if start < n else _LF
        c1 = data[start + 1] if start + 1 < n else _LF
        if c0 == 102:
            sizes[0] += 1
        elif c0 == 118:
            sizes[1 if _is_space(c1) else (2 if c1 == 116 else 3)] += length
    return sizes


# Bounds checks stay on: the buffers are sized by _sizes, and a mismatch must fail, not corrupt.
@numba.njit(cache=True, boundscheck=True)
def _scan(
    data: NDArray[np.uint8], numbers: NDArray[np.uint8], heads: NDArray[np.int64], corners: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Copy the numbers of v, vt and vn lines into `numbers` (by kind), parse f lines into `corners`.

    `heads` are where each kind's region of `numbers` starts. Returns counts: [v lines, vt
    lines, vn lines, faces, bytes of v, of vt, of vn, status], status 0 when the file is plain,
    1 when the caller must fall back.
    """
    n = data.shape[0]
    counts = np.zeros(8, np.int64)
    i = 0
    while i < n:
        start, end, i = _next_line(data, i)
        if start >= end or data[start] == _HASH:
            continue
        c0 = data[start]
        c1 = data[start + 1] if start + 1 < end else _SPACE
        c2 = data[start + 2] if start + 2 < end else _SPACE
        kind = -1
        if c0 == 118:  # v
            if _is_space(c1):
                kind, skip, want = 0, 1, 3
            elif c1 == 116 and _is_space(c2):  # vt
                kind, skip, want = 1, 2, 2
            elif c1 == 110 and _is_space(c2):  # vn
                kind, skip, want = 2, 2, 3
            else:
                counts[7] = 1  # vp or unknown
                return counts
        elif c0 == 102 and _is_space(c1):  # f
            j = start + 1
            corner = 0
            base = counts[3] * 9
            while j < end:
                while j < end and _is_space(data[j]):
                    j += 1
                if j >= end or data[j] == _HASH:
                    break
                if corner == 3:
                    counts[7] = 1  # a polygon: trimesh triangulates it
                    return counts
                # "i", "i/j", "i//k", "i/j/k", each possibly negative.
                for part in range(3):
                    value = 0
                    sign = 1
                    digits = 0
                    if j < end and data[j] == 45:
                        sign = -1
                        j += 1
                    while j < end and 48 <= data[j] <= 57:
                        value = value * 10 + (data[j] - 48)
                        digits += 1
                        j += 1
                    corners[base + corner * 3 + part] = sign * value if digits else 0
                    if digits == 0 and part == 0:
                        counts[7] = 1
                        return counts
                    if j < end and data[j] == 47:  # '/'
                        j += 1
                    else:
                        for rest in range(part + 1, 3):
                            corners[base + corner * 3 + rest] = 0
                        break
                if j < end and not _is_space(data[j]):
                    counts[7] = 1
                    return counts
                corner += 1
            if corner != 3:
                counts[7] = 1
                return counts
            counts[3] += 1
            continue
        elif (c0 == 108 or c0 == 112) and _is_space(c1):  # l, p
            counts[7] = 1
            return counts
        if kind < 0:
            continue  # o, g, s, usemtl, mtllib: nothing to keep
        # Copy exactly `want` numbers; more (colours, w) means fall back.
        j = start + skip
        got = 0
        head = heads[kind] + counts[4 + kind]
        while j < end:
            while j < end and _is_space(data[j]):
                j += 1
            if j >= end or data[j] == _HASH:
                break
            if got == want:
                counts[7] = 1
                return counts
            while j < end and not _is_space(data[j]):
                numbers[head] = data[j]
                head += 1
                j += 1
            numbers[head] = _SPACE
            head += 1
            got += 1
        if got != want:
            counts[7] = 1
            return counts
        counts[4 + kind] = head - heads[kind]
        counts[kind] += 1
    return counts


def _floats(raw: NDArray[np.uint8], count: int, width: int) -> NDArray[np.float64] | None:
    if count == 0:
        return np.zeros((0, width), np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            # Parsed in place; a byte that is no part of a number stops the parse early (a
            # DeprecationWarning, or a count that falls short): the caller falls back.
            values = np.fromstring(raw, dtype=np.float64, sep=" ")  # type: ignore[call-overload]  # any buffer
        except (ValueError, DeprecationWarning):
            return None
    if values.size != count * width:
        return None
    return values.reshape(count, width)


def _resolve(index: NDArray[np.int64], count: int) -> NDArray[np.int64] | None:
    """1-based and negative (relative) OBJ indices to 0-based; None if any is out of range."""
    out = np.where(index < 0, index + count, index - 1)
    if out.size and (out.min() < 0 or out.max() >= count):
        return None
    return out


def corner_key(
    vi: NDArray[np.int64], ti: NDArray[np.int64], ni: NDArray[np.int64], nv: int, nt: int, nn: int
) -> NDArray[np.int64]:
    """One int64 per corner, equal for equal (v, vt, vn) triples and ordered as the triples are.

    The packed key `(vi * nt + ti) * nn + ni` is exact while nv * nt * nn fits in int64 (each
    count up to about 2 million); past that the triples are ranked as rows instead (slower).
    """
    if nv * max(nt, 1) * max(nn, 1) < 2**63:  # Python integers: the test itself cannot overflow
        return (vi * max(nt, 1) + ti) * max(nn, 1) + ni
    rows = np.stack((vi, ti, ni), axis=1)
    return np.unique(rows, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def read_plain_obj(
    data: bytes,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64] | None, NDArray[np.float64] | None] | None:
    """(positions, faces, uvs or None, normals or None), or None when trimesh must read the file."""
    buffer = np.frombuffer(data, dtype=np.uint8)
    # A first pass sizes the buffers, so memory follows the file's content, not a worst case.
    face_lines, v_bytes, vt_bytes, vn_bytes = (int(x) for x in _sizes(buffer))
    heads = np.array([0, v_bytes, v_bytes + vt_bytes], np.int64)
    numbers = np.zeros(v_bytes + vt_bytes + vn_bytes + 1, np.uint8)
    corners = np.zeros(9 * face_lines + 9, np.int64)
    try:
        counts = _scan(buffer, numbers, heads, corners)
    except IndexError:  # a line the two passes read differently: let trimesh read the file
        return None
    if counts[7]:
        return None
    nv, nt, nn, nf = (int(c) for c in counts[:4])
    v = _floats(numbers[: counts[4]], nv, 3)
    vt = _floats(numbers[heads[1] : heads[1] + counts[5]], nt, 2)
    vn = _floats(numbers[heads[2] : heads[2] + counts[6]], nn, 3)
    if v is None or vt is None or vn is None or nf == 0:
        return None
    corner = corners[: nf * 9].reshape(nf * 3, 3)
    vi = _resolve(corner[:, 0], nv)
    has_t, has_n = corner[:, 1] != 0, corner[:, 2] != 0
    if vi is None or has_t.any() != has_t.all() or has_n.any() != has_n.all():
        return None
    use_t, use_n = bool(has_t.all()) and nt > 0, bool(has_n.all()) and nn > 0
    if not use_t and not use_n:
        return v, vi.reshape(nf, 3), None, None
    ti = _resolve(corner[:, 1], nt) if use_t else np.zeros(nf * 3, np.int64)
    ni = _resolve(corner[:, 2], nn) if use_n else np.zeros(nf * 3, np.int64)
    if ti is None or ni is None:
        return None
    # One vertex per distinct (v, vt, vn), in v order as trimesh keeps them (ties by first use),
    # so a file whose corners read i/i/i keeps its vertex order.
    unique, first, inverse = np.unique(corner_key(vi, ti, ni, nv, nt, nn), return_index=True, return_inverse=True)
    order = np.lexsort((first, vi[first]))
    rank = np.zeros(unique.size, np.int64)
    rank[order] = np.arange(unique.size)
    faces = rank[inverse.ravel()].reshape(nf, 3)
    pick = first[order]
    return v[vi[pick]], faces, vt[ti[pick]] if use_t else None, vn[ni[pick]] if use_n else None
