"""A fast reader for plain Wavefront OBJ files (v, vt, vn and f lines).

trimesh reads a 300k-face OBJ in about 0.5 s, after 0.4 s of importing itself;
this reader takes about 0.1 s. A numba pass sorts the lines and parses face
indices; numbers are parsed by Clinger's fast path or Lemire's algorithm where
they have up to 19 significant digits (`_parse_span`) and by numpy's C parser
otherwise, so values round exactly as trimesh's do. Both passes run on a thread
per core, over parts of the file. It keeps what `trimesh.load(path,
process=False)` keeps: face order, corner order, and one vertex per distinct
(v, vt, vn) triple, in v order; a negative index counts back from its own line, as the OBJ spec says
(trimesh counts back from the end of the file, which differs where objects
follow one another, each with its faces after its vertices). Anything it does
not handle returns None: `v` lines with colours or w, polygons, `l`/`p`
elements, corners with and without vt in one file, out-of-range indices,
anything that is not a number. `read_obj_lines` reads those files line by
line, and names the line of anything wrong in them.
"""

import warnings
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from bake.errors import MeshError
from bake.io.images import from_srgb

__all__ = ["read_plain_obj", "read_obj_lines", "ObjLines", "corner_key", "lines_starting"]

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


def lines_starting(data: NDArray[np.uint8], firsts: NDArray[np.uint8]) -> NDArray[np.int64]:
    """(L, 2) start and end (its newline) of each line whose first byte after blanks is one of
    the three `firsts`; the start is the line's own, before its blanks. In parts of the file
    on a thread each (`_line_parts`)."""
    from bake.parallel import default_threads, run_spans

    parts = _line_parts(data, default_threads())
    found = run_spans(lambda a, b: _lines_starting(data[a:b], firsts) + a, parts, threads=len(parts))
    return np.concatenate(found)


@numba.njit(nogil=True, cache=True)
def _lines_starting(data: NDArray[np.uint8], firsts: NDArray[np.uint8]) -> NDArray[np.int64]:
    """`lines_starting` in one part."""
    n = data.shape[0]
    found = np.zeros((0, 2), np.int64)
    out = np.zeros((64, 2), np.int64)
    count = 0
    i = 0
    while i < n:
        line = i
        start, end, i = _next_line(data, i)
        if start < n and (data[start] == firsts[0] or data[start] == firsts[1] or data[start] == firsts[2]):
            if count == out.shape[0]:
                grown = np.zeros((2 * count, 2), np.int64)
                grown[:count] = out
                out = grown
            out[count, 0], out[count, 1] = line, end
            count += 1
    found = out[:count].copy()
    return found


@numba.njit(nogil=True, cache=True)
def _sizes(data: NDArray[np.uint8]) -> NDArray[np.int64]:
    """[f lines, bytes of v lines, of vt lines, of vn lines, v lines, vt lines, vn lines]: what
    `_scan` needs room for, and the lines it numbers (for a later part's negative indices)."""
    n = data.shape[0]
    sizes = np.zeros(7, np.int64)
    i = 0
    while i < n:
        # The same line reader as _scan, so both classify every line the same way.
        start, end, i = _next_line(data, i)
        length = end - start + 1
        c0 = data[start] if start < n else _LF
        c1 = data[start + 1] if start + 1 < n else _LF
        c2 = data[start + 2] if start + 2 < n else _LF
        if c0 == 102 and _is_space(c1):
            sizes[0] += 1
        elif c0 == 118:
            kind = 0 if _is_space(c1) else (1 if c1 == 116 else 2)
            sizes[1 + kind] += length
            if kind == 0 or _is_space(c2):
                sizes[4 + kind] += 1
    return sizes


# Bounds checks stay on: the buffers are sized by _sizes, and a mismatch must fail, not corrupt.
@numba.njit(nogil=True, cache=True, boundscheck=True)
def _scan(
    data: NDArray[np.uint8],
    numbers: NDArray[np.uint8],
    heads: NDArray[np.int64],
    corners: NDArray[np.int64],
    before: NDArray[np.int64],
) -> NDArray[np.int64]:
    """Copy the numbers of v, vt and vn lines into `numbers` (by kind), parse f lines into `corners`.

    `heads` are where each kind's region of `numbers` starts. Returns counts: [v lines, vt
    lines, vn lines, faces, bytes of v, of vt, of vn, status], status 0 when the file is plain,
    1 when the caller must fall back; counted from `before`, the counts of the file's parts
    ahead of `data` (zeros for the first).
    """
    n = data.shape[0]
    counts = before.copy()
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
                    if digits == 0 and part == 0:
                        counts[7] = 1
                        return counts
                    if digits and sign < 0:
                        # Counted back from this line (the spec's rule): -1 is the last one read.
                        value = counts[part] + 1 - value
                        if value <= 0:
                            counts[7] = 1  # before the first: the line reader names the line
                            return counts
                    corners[base + corner * 3 + part] = value if digits else 0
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


# Spans of numbers parsed on separate threads, at least this many bytes each.
_SPAN_BYTES = 1 << 22
# Powers of ten that doubles hold exactly: the fast path's scales (`_parse_span`).
_EXACT_POWERS = np.array([10.0**k for k in range(23)])


def _powers_of_five() -> NDArray[np.uint64]:
    """(651, 2) the 128-bit truncated, normalised 5**q for q in -342..308, high and low words:
    the table of Lemire's number parsing (fast_float's script/table_generation.py), made
    here with Python's exact integers."""
    rows = []
    for q in range(-342, 0):
        power5 = 5**-q
        z = power5.bit_length()  # least z with 2**z >= 5**-q (never a power of two)
        c = 2 ** (z + 127) // power5 + 1 if q >= -27 else 2 ** (2 * z + 128) // power5 + 1
        while c >= 1 << 128:
            c //= 2
        rows.append(c)
    for q in range(0, 309):
        power5 = 5**q
        while power5 < 1 << 127:
            power5 *= 2
        while power5 >= 1 << 128:
            power5 //= 2
        rows.append(power5)
    return np.array([[c >> 64, c & (2**64 - 1)] for c in rows], np.uint64)


_POWERS_OF_FIVE = _powers_of_five()
_U32 = np.uint64(0xFFFFFFFF)


@numba.njit(nogil=True, cache=True)
def _multiply(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:
    """(high, low) 64-bit words of the 128-bit product a * b."""
    a_lo, a_hi = a & _U32, a >> np.uint64(32)
    b_lo, b_hi = b & _U32, b >> np.uint64(32)
    p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p0 >> np.uint64(32)) + (p1 & _U32) + (p2 & _U32)
    low = (p0 & _U32) | (mid << np.uint64(32))
    high = p3 + (p1 >> np.uint64(32)) + (p2 >> np.uint64(32)) + (mid >> np.uint64(32))
    return high, low


@numba.njit(nogil=True, cache=True)
def _eisel_lemire(w: np.uint64, q: int, powers: NDArray[np.uint64]) -> tuple[np.uint64, bool]:
    """The bits of the double nearest w * 10**q (0 < w < 2**64), rounded to even, and whether
    they are sure: Lemire, "Number Parsing at a Gigabyte per Second" (2021), as fast_float's
    compute_float computes it for binary64. Not sure (the caller falls back): subnormal or
    overflowing results, q outside -342..308, and the rare product it cannot decide."""
    if q < -342 or q > 308:
        return np.uint64(0), False
    lz = 0
    while (w << np.uint64(lz)) < np.uint64(1) << np.uint64(63):
        lz += 1
    w = w << np.uint64(lz)
    row = q + 342
    high, low = _multiply(w, powers[row, 0])
    mask = np.uint64(0x1FF)  # the bits below the 55 kept: a product that may carry into them
    if high & mask == mask:
        second_high, _ = _multiply(w, powers[row, 1])
        low += second_high
        if second_high > low:
            high += np.uint64(1)
        if high & mask == mask and low == np.uint64(0xFFFFFFFFFFFFFFFF) and (q < -27 or q > 55):
            return np.uint64(0), False
    upper = int(high >> np.uint64(63))
    shift = np.uint64(upper + 9)
    mantissa = high >> shift
    power2 = (((152170 + 65536) * q) >> 16) + 63 + upper - lz + 1023
    if power2 <= 0:
        return np.uint64(0), False
    # Exactly halfway between two doubles (only possible for small q): round down to even.
    if low <= np.uint64(1) and -4 <= q <= 23 and mantissa & np.uint64(3) == np.uint64(1):
        if (mantissa << shift) == high:
            mantissa &= ~np.uint64(1)
    mantissa += mantissa & np.uint64(1)
    mantissa >>= np.uint64(1)
    if mantissa >= np.uint64(2) << np.uint64(52):
        mantissa = np.uint64(1) << np.uint64(52)
        power2 += 1
    mantissa &= ~(np.uint64(1) << np.uint64(52))
    if power2 >= 0x7FF:
        return np.uint64(0), False
    return mantissa | (np.uint64(power2) << np.uint64(52)), True


@numba.njit(nogil=True, cache=True)
def _parse_span(
    raw: NDArray[np.uint8],
    a: int,
    b: int,
    out: NDArray[np.float64],
    bits: NDArray[np.uint64],
    first: int,
    powers: NDArray[np.uint64],
) -> int:
    """Parse the space-separated decimal numbers in raw[a:b] (each followed by one space, as
    `_scan` copies them) into out[first:] (`bits`: the same memory as uint64); returns how many
    it could not, 0 when all were.

    A number's significant digits, without the point, form an integer w (up to 19 digits) and
    its point and exponent a power of ten q. Clinger's fast path (1990): w <= 2**53 and
    |q| <= 22 make w * 10**q (or w / 10**-q) one IEEE operation on two exact doubles, so it
    rounds exactly as strtod (and np.fromstring) does. Other w and q take Lemire's algorithm
    (`_eisel_lemire`), as exact. Every other token (20 digits or more, `nan`, subnormals,
    anything not a number) counts as not parsed: the caller parses the whole run with
    np.fromstring instead. Measured on one thread: 15M numbers written `%.6f` (142 MB) 0.65 s
    where np.fromstring took 3.5 s; the 15M of a 10M-face OBJ written `%.17g` (305 MB) 1.2-1.7 s
    where np.fromstring took 11.2 s; bit for bit (tests/test_io.py, and 8.6M numbers of every
    form and exponent, near-halfway cases among them, in the session that wrote this)."""
    limit = np.uint64(1) << np.uint64(53)
    i = a
    k = first
    missed = 0
    while i < b:
        negative = raw[i] == 45
        if raw[i] == 45 or raw[i] == 43:
            i += 1
        w = np.uint64(0)
        digits = 0  # significant: leading zeros do not count
        seen = False
        q = 0
        while i < b and 48 <= raw[i] <= 57:
            w = w * np.uint64(10) + np.uint64(raw[i] - 48)
            digits += w != np.uint64(0)
            seen = True
            i += 1
        if i < b and raw[i] == 46:
            i += 1
            while i < b and 48 <= raw[i] <= 57:
                w = w * np.uint64(10) + np.uint64(raw[i] - 48)
                digits += w != np.uint64(0)
                seen = True
                q -= 1
                i += 1
        fine = seen
        if fine and i < b and (raw[i] == 101 or raw[i] == 69):  # e, E
            i += 1
            minus = i < b and raw[i] == 45
            if i < b and (raw[i] == 45 or raw[i] == 43):
                i += 1
            e = 0
            e_digits = 0
            while i < b and 48 <= raw[i] <= 57:
                e = min(e * 10 + (raw[i] - 48), 10_000)
                e_digits += 1
                i += 1
            fine = e_digits > 0
            q += -e if minus else e
        # Past 19 digits w may have wrapped: such a number is not parsed here.
        fine = bool(fine and i < b and raw[i] == _SPACE and digits <= 19)
        sign = np.uint64(1) << np.uint64(63) if negative else np.uint64(0)
        if fine and w == np.uint64(0):
            bits[k] = sign  # +-0.0, whatever the exponent
        elif fine and w <= limit and -22 <= q <= 22:
            value = float(w) * _EXACT_POWERS[q] if q >= 0 else float(w) / _EXACT_POWERS[-q]
            out[k] = -value if negative else value
        elif fine:
            found, fine = _eisel_lemire(w, q, powers)
            bits[k] = found | sign
        if not fine:
            missed += 1
            while i < b and raw[i] != _SPACE:
                i += 1
        i += 1  # the space after the number
        k += 1
    return missed


@numba.njit(nogil=True, cache=True)
def _spaces(raw: NDArray[np.uint8], a: int, b: int) -> int:
    n = 0
    for i in range(a, b):
        n += raw[i] == _SPACE
    return n


def _fast_floats(regions: list[NDArray[np.uint8]], total: int) -> NDArray[np.float64] | None:
    """The `total` numbers of `regions`, in order, by `_parse_span`, in spans of a region cut at
    spaces on the cores' threads; None where some number is not on its fast path, or the count
    differs."""
    from bake.parallel import default_threads, run_spans

    threads = default_threads()
    spans: list[tuple[NDArray[np.uint8], int, int]] = []
    for raw in regions:
        if len(raw) and raw[-1] != _SPACE:
            return None
        spans += [(raw, a, b) for a, b in _parts(raw, threads, _SPACE, _SPAN_BYTES)]
    firsts = np.cumsum([0] + [_spaces(raw, a, b) for raw, a, b in spans])
    if firsts[-1] != total:
        return None
    out = np.zeros(total, np.float64)
    bits = out.view(np.uint64)
    missed = run_spans(
        lambda k, _: _parse_span(spans[k][0], spans[k][1], spans[k][2], out, bits, int(firsts[k]), _POWERS_OF_FIVE),
        [(k, k + 1) for k in range(len(spans))],
        threads=min(threads, len(spans)),
    )
    return out if sum(missed) == 0 else None


def _floats(regions: list[NDArray[np.uint8]], count: int, width: int) -> NDArray[np.float64] | None:
    """(count, width) numbers from `regions` (a kind's numbers, as `_scan` copies them, part
    after part), or None where they are not that many numbers."""
    if count == 0:
        return np.zeros((0, width), np.float64)
    fast = _fast_floats(regions, count * width)
    if fast is not None:
        return fast.reshape(count, width)
    raw = regions[0] if len(regions) == 1 else np.concatenate(regions)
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


# Parts of a file scanned on separate threads, at least this many bytes each.
_PART_BYTES = 1 << 24


def _line_parts(buffer: NDArray[np.uint8], threads: int) -> list[tuple[int, int]]:
    """[0, len) in up to `threads` spans of whole lines, of at least _PART_BYTES each."""
    return _parts(buffer, threads, _LF, _PART_BYTES)


def _parts(buffer: NDArray[np.uint8], threads: int, after: int, least: int) -> list[tuple[int, int]]:
    """[0, len) in up to `threads` spans of about equal size, each cut just after an `after`
    byte (a newline, a space) and of at least `least` bytes."""
    cuts = [0]
    for t in range(1, threads):
        at = max(cuts[-1], len(buffer) * t // threads)
        found = np.flatnonzero(buffer[at : at + (1 << 20)] == after)
        if not found.size:
            break
        at += int(found[0]) + 1
        if at - cuts[-1] >= least and len(buffer) - at >= least:
            cuts.append(at)
    cuts.append(len(buffer))
    return list(zip(cuts[:-1], cuts[1:], strict=False))


def _resolve(index: NDArray[np.int64], count: int) -> NDArray[np.int64] | None:
    """1-based OBJ indices (`_scan` has counted negative ones back from their line) to 0-based;
    None if any is out of range."""
    out = np.zeros(len(index), np.int64)
    return out if _resolved(index, count, out) else None


@numba.njit(nogil=True, cache=True)
def _resolved(index: NDArray[np.int64], count: int, out: NDArray[np.int64]) -> bool:
    """out = index - 1, and whether every one lies in [0, count): one pass where numpy's
    subtraction, min and max took three (0.5 s for the 30M corners of 10M faces)."""
    fine = True
    for i in range(index.shape[0]):
        value = index[i] - 1
        out[i] = value
        fine &= 0 <= value < count
    return fine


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
    from bake.parallel import default_threads, run_spans

    buffer = np.frombuffer(data, dtype=np.uint8)
    # The file in parts of whole lines, scanned on a thread each (`_line_parts`): a first pass
    # counts each part's lines and sizes its room, so memory follows the file's content, not a
    # worst case; each part then copies its numbers into a region of its own, its faces after
    # the faces of the parts ahead, its negative indices counted back over their lines too.
    parts = _line_parts(buffer, default_threads())
    sizes = np.array(run_spans(lambda a, b: _sizes(buffer[a:b]), parts, threads=len(parts)))
    room = sizes[:, 1:4].T.reshape(-1)  # bytes by kind, then part
    starts = np.concatenate([[0], np.cumsum(room)])
    numbers = np.zeros(int(starts[-1]) + 1, np.uint8)
    corners = np.zeros(9 * int(sizes[:, 0].sum()) + 9, np.int64)
    befores = np.zeros((len(parts) + 1, 8), np.int64)
    befores[1:, :3] = np.cumsum(sizes[:, 4:7], axis=0)  # v, vt, vn lines ahead of each part
    befores[1:, 3] = np.cumsum(sizes[:, 0])  # faces ahead

    def scan(k: int) -> NDArray[np.int64]:
        a, b = parts[k]
        heads = starts[[k, len(parts) + k, 2 * len(parts) + k]]
        return _scan(buffer[a:b], numbers, heads, corners, befores[k])

    try:
        done = run_spans(lambda k, _: scan(k), [(k, k + 1) for k in range(len(parts))], threads=len(parts))
    except IndexError:  # a line the two passes read differently: let trimesh read the file
        return None
    # Each part's lines as the first pass counted them: only then do the parts fit together.
    if any(c[7] for c in done) or any((c[:4] != after[:4]).any() for c, after in zip(done, befores[1:], strict=True)):
        return None
    nv, nt, nn, nf = (int(c) for c in done[-1][:4])

    def regions(kind: int) -> list[NDArray[np.uint8]]:
        at = starts[kind * len(parts) :]
        return [numbers[at[k] : at[k] + c[4 + kind]] for k, c in enumerate(done)]

    v, vt, vn = (_floats(regions(k), count, width) for k, count, width in ((0, nv, 3), (1, nt, 2), (2, nn, 3)))
    if v is None or vt is None or vn is None or nf == 0:
        return None
    corner = corners[: nf * 9].reshape(nf * 3, 3)
    vi = _resolve(corner[:, 0], nv)
    has_t, has_n = corner[:, 1] != 0, corner[:, 2] != 0
    if vi is None or has_t.any() != has_t.all() or has_n.any() != has_n.all():
        return None
    if (has_t.any() and nt == 0) or (has_n.any() and nn == 0):
        return None  # corners refer to texture coordinates or normals the file lacks
    use_t, use_n = bool(has_t.all()) and nt > 0, bool(has_n.all()) and nn > 0
    if not use_t and not use_n:
        return v, vi.reshape(nf, 3), None, None
    ti = _resolve(corner[:, 1], nt) if use_t else np.zeros(nf * 3, np.int64)
    ni = _resolve(corner[:, 2], nn) if use_n else np.zeros(nf * 3, np.int64)
    if ti is None or ni is None:
        return None
    return _split_vertices(v, vt, vn, vi, ti, ni, use_t, use_n)


def _split_vertices(
    v: NDArray[np.float64],
    vt: NDArray[np.float64],
    vn: NDArray[np.float64],
    vi: NDArray[np.int64],
    ti: NDArray[np.int64],
    ni: NDArray[np.int64],
    use_t: bool,
    use_n: bool,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Mesh arrays from the corners' (v, vt, vn) indices (0-based, three corners a face)."""
    nf = len(vi) // 3
    # One vertex per distinct (v, vt, vn), in v order as trimesh keeps them (ties by first use),
    # so a file whose corners read i/i/i keeps its vertex order.
    unique, first, inverse = np.unique(
        corner_key(vi, ti, ni, len(v), len(vt), len(vn)), return_index=True, return_inverse=True
    )
    order = np.lexsort((first, vi[first]))
    rank = np.zeros(unique.size, np.int64)
    rank[order] = np.arange(unique.size)
    faces = rank[inverse.ravel()].reshape(nf, 3)
    pick = first[order]
    return v[vi[pick]], faces, vt[ti[pick]] if use_t else None, vn[ni[pick]] if use_n else None


def _number(token: str, where: str) -> float:
    try:
        return float(token)
    except ValueError:
        raise MeshError(f"{where}: {token[:40]!r} is not a number") from None


def _index(token: str, where: str, kind: str, read: int) -> int:
    """The 1-based index `token` names; a negative one counts back from the `read` elements of
    its kind before this line (-1 is the last), as the OBJ spec says."""
    if not token or not (token.isdigit() or (token[0] == "-" and token[1:].isdigit())):
        raise MeshError(f"{where}: {token[:40]!r} is not a {kind} index")
    value = int(token)  # Python integers: 99999999999 stays 99999999999
    if value == 0:
        raise MeshError(f"{where}: a face refers to {kind} 0 (OBJ counts from 1)")
    if abs(value) >= 2**62:
        raise MeshError(f"{where}: a face refers to {kind} {value}, beyond what any file holds")
    if value < 0:
        if read + value < 0:
            plural = {"vertex": "vertices"}.get(kind, kind + "s")
            raise MeshError(f"{where}: a face refers to {kind} {value}, the file has {read} {plural} before it")
        value += read + 1
    return value


@dataclass(frozen=True, slots=True)
class ObjLines:
    """What `read_obj_lines` reads: the mesh's arrays, each face's `usemtl` and notes."""

    positions: NDArray[np.float64]
    faces: NDArray[np.int64]
    uvs: NDArray[np.float64] | None
    normals: NDArray[np.float64] | None
    colors: NDArray[np.float64] | None  # (V, 4) linear RGBA
    face_material: NDArray[np.int64]  # (F,) index into `material_names`, -1 before any usemtl
    material_names: list[str]  # in order of first use
    notes: list[str]


def read_obj_lines(data: bytes, name: str) -> ObjLines:
    """Any OBJ the fast reader hands back (or one with materials), line by line.

    Polygons are fan-triangulated ([0, 1, 2], [0, 2, 3], ...), as trimesh does. Vertex colours
    (`v x y z r g b`, sRGB in [0, 1] as Blender, MeshLab and ZBrush write them) are read when
    every vertex has them, as linear RGBA. `l` and `p` elements, other extra `v` values (w, or
    colours on some vertices only) and corners without the UVs or normals that other corners
    have are ignored and said in `notes`. Anything else wrong is a MeshError naming
    `name`, the line and what is wrong there, in the file's terms (OBJ counts from 1).
    About 1 s per million lines, against 0.1 s for the fast reader: only the files it cannot
    read come here.
    """
    head = data[:1024]
    if b"\0" in head or head.startswith(b"\x89PNG"):
        raise MeshError(f"{name}: not an OBJ text file (it starts with {data[:8]!r})")
    text = data.decode("utf-8", errors="replace").lstrip("\ufeff")
    v: list[tuple[float, float, float]] = []
    vt: list[tuple[float, float]] = []
    vn: list[tuple[float, float, float]] = []
    corners: list[tuple[int, int, int]] = []  # 1-based (negative ones counted back); 0 for none
    corner_line: list[int] = []
    ignored = {"l": 0, "p": 0}
    extra_values = 0
    rgb: list[tuple[float, float, float]] = []
    material_names: dict[str, int] = {}
    current = -1
    face_material: list[int] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].split()
        if not line:
            continue
        where = f"{name}:{number}"
        key = line[0]
        if key == "v":
            if len(line) < 4:
                raise MeshError(f"{where}: a vertex needs 3 coordinates, this one has {len(line) - 1}")
            extra_values += len(line) > 4
            v.append((_number(line[1], where), _number(line[2], where), _number(line[3], where)))
            if len(line) == 7:
                rgb.append((_number(line[4], where), _number(line[5], where), _number(line[6], where)))
        elif key == "vt":
            if len(line) < 2:
                raise MeshError(f"{where}: a texture coordinate needs a value")
            vt.append((_number(line[1], where), _number(line[2], where) if len(line) > 2 else 0.0))
        elif key == "vn":
            if len(line) < 4:
                raise MeshError(f"{where}: a normal needs 3 values, this one has {len(line) - 1}")
            vn.append((_number(line[1], where), _number(line[2], where), _number(line[3], where)))
        elif key == "f":
            if len(line) < 4:
                raise MeshError(f"{where}: a face needs 3 corners, this one has {len(line) - 1}")
            face = []
            for token in line[1:]:
                parts = token.split("/")
                if len(parts) > 3:
                    raise MeshError(f"{where}: {token[:40]!r} is not a face corner (v, v/vt, v//vn or v/vt/vn)")
                vi = _index(parts[0], where, "vertex", len(v))
                ti = _index(parts[1], where, "texture coordinate", len(vt)) if len(parts) > 1 and parts[1] else 0
                ni = _index(parts[2], where, "normal", len(vn)) if len(parts) > 2 and parts[2] else 0
                face.append((vi, ti, ni))
            face_material.extend([current] * (len(face) - 2))
            for k in range(1, len(face) - 1):
                corners.extend((face[0], face[k], face[k + 1]))
                corner_line.extend((number, number, number))
        elif key == "usemtl":
            current = material_names.setdefault(" ".join(line[1:]), len(material_names))
        elif key in ignored:
            ignored[key] += 1
    if not corners:
        raise MeshError(f"{name}: the file holds no triangle mesh (no `f` lines)")
    index = np.array(corners, np.int64)
    lines = np.array(corner_line, np.int64)
    notes: list[str] = []
    resolved: list[NDArray[np.int64] | None] = []
    kinds = (
        ("vertex", "vertices", len(v)),
        ("texture coordinate", "texture coordinates", len(vt)),
        ("normal", "normals", len(vn)),
    )
    for column, (kind, plural, count) in enumerate(kinds):
        raw_index = index[:, column]
        given = raw_index != 0
        if column and not given.all():
            if given.any():
                what = "texture coordinates" if column == 1 else "normals"
                notes.append(f"{name}: some face corners have {what} and some do not: the {what} are ignored")
            resolved.append(None)
            continue
        out = raw_index - 1  # negative ones were counted back from their line as they were read
        bad = np.flatnonzero((out < 0) | (out >= count))
        if bad.size:
            i = int(bad[0])
            raise MeshError(
                f"{name}:{lines[i]}: a face refers to {kind} {raw_index[i]}, the file has {count} {plural}"
                if count
                else f"{name}:{lines[i]}: a face refers to {kind} {raw_index[i]}, the file has none"
            )
        resolved.append(out.astype(np.int64))
    coloured = len(rgb) == len(v) > 0
    if extra_values and not coloured:
        notes.append(f"{name}: {extra_values} vertices have more than 3 values (colours or w): only x y z are read")
    for key, count in ignored.items():
        if count:
            notes.append(f"{name}: {count} `{key}` elements (lines or points) are not surfaces: ignored")
    positions = np.array(v, np.float64).reshape(-1, 3)
    if coloured:  # split with the positions, as one array
        positions = np.concatenate([positions, np.array(rgb, np.float64)], axis=1)
    uv_array = np.array(vt, np.float64).reshape(-1, 2)
    normal_array = np.array(vn, np.float64).reshape(-1, 3)
    vertex_of, uv_of, normal_of = resolved
    assert vertex_of is not None  # every corner has a vertex
    zeros = np.zeros(len(vertex_of), np.int64)
    positions, faces, uvs, normals = _split_vertices(
        positions,
        uv_array,
        normal_array,
        vertex_of,
        zeros if uv_of is None else uv_of,
        zeros if normal_of is None else normal_of,
        uv_of is not None,
        normal_of is not None,
    )
    colors = None
    if coloured:
        with np.errstate(invalid="ignore"):
            linear = from_srgb(positions[:, 3:])
        colors = np.concatenate([linear, np.ones((len(positions), 1))], axis=1)
        positions = np.ascontiguousarray(positions[:, :3])
    return ObjLines(
        positions, faces, uvs, normals, colors, np.array(face_material, np.int64), list(material_names), notes
    )
