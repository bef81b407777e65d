"""A fast reader for plain Wavefront OBJ files (v, vt, vn and f lines).

trimesh reads a 300k-face OBJ in about 0.5 s, after 0.4 s of importing itself;
this reader takes about 0.1 s. The file is read twice, a run of whole lines at a
time into one buffer (`_runs`), never whole: a first pass (`survey_obj`) counts
what each part of it holds, so every array is made once at its final size; a
second parses it straight into them. Each run is cut into parts on a thread per
core; numba parses face indices and numbers, by Clinger's fast path or Lemire's
algorithm where they have up to 19 significant digits (`_decimal`, `_double`) and by
numpy's C parser otherwise, so values round exactly as trimesh's do. It keeps
what `trimesh.load(path, process=False)` keeps: face order, corner order, and
one vertex per distinct (v, vt, vn) triple, in v order; a negative index counts
back from its own line, as the OBJ spec says (trimesh counts back from the end
of the file, which differs where objects follow one another, each with its
faces after its vertices). Colours are read where every `v` line has one.
Anything it does not handle returns None: `v` lines with w, or with colours on
some lines only, polygons, `l`/`p` elements, corners with and without vt in one
file, out-of-range indices, anything that is not a number.
`read_obj_lines` reads those files line by line, and names the line of
anything wrong in them.
"""

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError
from bake.io.images import from_srgb

__all__ = ["read_plain_obj", "survey_obj", "ObjSurvey", "read_obj_lines", "ObjLines"]

_SPACE, _TAB, _CR, _LF, _HASH, _SLASH = 32, 9, 13, 10, 35, 47
# What a file is read in: runs of whole lines of about this many bytes, one buffer reused.
_RUN_BYTES = 1 << 24
# Parts of a run scanned on separate threads, at least this many bytes each.
_PART_BYTES = 1 << 22
# `_sizes`'s counts of one part: f lines, v, vt and vn lines, f lines with a slash.
_FACES, _SLASHED = 0, 4


@numba.njit(cache=True)
def _is_space(c: int) -> bool:
    return c == _SPACE or c == _TAB or c == _CR


@numba.njit(cache=True)
def _after_blanks(data: NDArray[np.uint8], i: int, end: int) -> int:
    """Where the line from i to `end` starts once its leading blanks are skipped: the first pass
    and the second read every line so, and so class it the same way."""
    while i < end and _is_space(data[i]):
        i += 1
    return i


Source = bytes | bytearray | memoryview | Path


def _runs(source: Source) -> Iterator[NDArray[np.uint8]]:
    """The file (or the bytes) in runs of whole lines, each of about _RUN_BYTES: views of one
    buffer, valid until the next is asked for. A file is never held whole; a pass over 108 MB
    of it from the page cache takes 0.03 s here."""
    if not isinstance(source, Path):
        yield np.frombuffer(source, np.uint8)
        return
    buffer = np.zeros(_RUN_BYTES, np.uint8)
    kept = 0
    with open(source, "rb", buffering=0) as file:
        while True:
            filled, ended = kept, False
            while filled < len(buffer):
                got = file.readinto(buffer[filled:].data)
                if not got:
                    ended = True
                    break
                filled += got
            if ended:
                if filled:
                    yield buffer[:filled]
                return
            cut = _after_last_newline(buffer, kept, filled)
            if cut < 0:  # one line longer than the buffer: make room for it
                buffer = np.concatenate([buffer, np.zeros(len(buffer), np.uint8)])
                kept = filled
                continue
            yield buffer[:cut]
            kept = filled - cut
            buffer[:kept] = buffer[cut:filled]


@numba.njit(nogil=True, cache=True)
def _after_last_newline(buffer: NDArray[np.uint8], a: int, b: int) -> int:
    """Just past the last newline of buffer[a:b], -1 where it has none."""
    for i in range(b - 1, a - 1, -1):
        if buffer[i] == _LF:
            return i + 1
    return -1


def _line_parts(buffer: NDArray[np.uint8], threads: int) -> list[tuple[int, int]]:
    """[0, len) in up to `threads` spans of whole lines, of about equal size and at least
    _PART_BYTES each."""
    cuts = [0]
    for t in range(1, threads):
        at = max(cuts[-1], len(buffer) * t // threads)
        found = np.flatnonzero(buffer[at : at + (1 << 20)] == _LF)
        if not found.size:
            break
        at += int(found[0]) + 1
        if at - cuts[-1] >= _PART_BYTES and len(buffer) - at >= _PART_BYTES:
            cuts.append(at)
    cuts.append(len(buffer))
    return list(zip(cuts[:-1], cuts[1:], strict=False))


@dataclass(frozen=True, slots=True)
class ObjSurvey:
    """What the first pass over an OBJ found: each part's counts (`_sizes`, in file order), the
    text of its lines that start with one of the asked first bytes (o, g, mtllib: names;
    usemtl: materials) and, for each of those, the faces ahead of it in the file."""

    sizes: NDArray[np.int64]  # (parts, 5)
    named: list[bytes]
    named_after: list[int]  # faces before each named line


def survey_obj(source: Source, firsts: bytes = b"ogmu") -> ObjSurvey:
    """The first pass of `read_plain_obj`, and the lines that start with a byte of `firsts`
    after blanks (none of them f or v). Raises OSError where the file cannot be read."""
    from bake.parallel import default_threads, run_spans

    wanted = np.zeros(256, np.bool_)
    wanted[np.frombuffer(firsts, np.uint8)] = True
    sizes: list[NDArray[np.int64]] = []
    named: list[bytes] = []
    named_after: list[int] = []
    faces = 0
    for run in _runs(source):
        parts = _line_parts(run, default_threads())

        def count(a: int, b: int, run: NDArray[np.uint8] = run) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
            data = run[a:b]
            return _sizes(data, _line_ends(data), wanted)

        for (at, _), (counts, lines) in zip(parts, run_spans(count, parts, threads=len(parts)), strict=True):
            sizes.append(counts)
            named += [run[at + a : at + b].tobytes() for a, b, _ in lines]
            named_after += [faces + int(k) for _, _, k in lines]
            faces += int(counts[_FACES])
    return ObjSurvey(np.array(sizes, np.int64).reshape(-1, 5), named, named_after)


def _line_ends(data: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Where each line of `data` ends: its newline, or the end of `data` for a last line without
    one. numpy finds them at about 3 GB/s, where a byte loop in numba ran at 1.2 GB/s."""
    ends = np.flatnonzero(data == _LF)
    if data.size and data[-1] != _LF:
        ends = np.append(ends, data.size)
    return ends


@numba.njit(nogil=True, cache=True)
def _sizes(
    data: NDArray[np.uint8], ends: NDArray[np.int64], wanted: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """[f lines, v lines, vt lines, vn lines, f lines with a slash]: what `_scan` needs room
    for, and the lines it numbers (for a later part's negative indices). And (L, 3) the start
    and end (its newline) of each line whose first byte after blanks is `wanted` (a table of
    the 256 bytes), and the f lines ahead of it; the start is the line's own, before its blanks.
    `ends` are the lines' ends (`_line_ends`)."""
    n = data.shape[0]
    faces = slashed = 0
    lines = np.zeros(3, np.int64)  # v, vt, vn
    named = np.zeros((16, 3), np.int64)
    count = 0
    i = 0
    for end in ends:
        line, start, i = i, _after_blanks(data, i, end), end + 1
        c0 = data[start] if start < n else _LF
        c1 = data[start + 1] if start + 1 < n else _LF
        if c0 == 102 and _is_space(c1):
            faces += 1
            # Whether the first corner has a slash: one that other corners have and it has
            # not (or the other way) sends the file to the line reader (`_scan`).
            j = start + 1
            while j < end and _is_space(data[j]):
                j += 1
            while j < end and not _is_space(data[j]) and data[j] != _SLASH:
                j += 1
            slashed += j < end and data[j] == _SLASH
        elif c0 == 118:
            c2 = data[start + 2] if start + 2 < n else _LF
            kind = 0 if _is_space(c1) else (1 if c1 == 116 else 2)
            if kind == 0 or _is_space(c2):
                lines[kind] += 1
        elif wanted[c0]:
            if count == named.shape[0]:
                grown = np.zeros((2 * count, 3), np.int64)
                grown[:count] = named
                named = grown
            named[count, 0], named[count, 1], named[count, 2] = line, end, faces
            count += 1
    sizes = np.array([faces, lines[0], lines[1], lines[2], slashed], np.int64)
    return sizes, named[:count].copy()


# Every write is checked against its array's size, a line at a time: the arrays are sized by
# _sizes, and a mismatch must fail, not corrupt. (numba's bounds checks on every byte made the
# scan twice as slow.)
@numba.njit(nogil=True, cache=True)
def _scan(
    data: NDArray[np.uint8],
    ends: NDArray[np.int64],
    bits: tuple[NDArray[np.uint64], NDArray[np.uint64], NDArray[np.uint64]],
    corners: tuple[NDArray[np.integer], NDArray[np.integer], NDArray[np.integer]],
    planes: NDArray[np.int64],
    before: NDArray[np.int64],
    powers: NDArray[np.uint64],
    v_width: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Parse the numbers of v (`v_width` a line: 3, or 6 with a colour), vt and vn lines into
    `bits` (flat float64 arrays by kind, seen as uint64) and f lines into `corners`: a number
    a corner for v, vt and vn, in the plane of `corners` that `planes` names for each (-1
    where the file has none of a kind, and v's alone where no face has a slash); 0 for none.
    An index the planes' integers cannot hold falls back.

    Returns counts: [v lines, vt lines, vn lines, faces, status], status 0 when the file is
    plain, 1 when the caller must fall back; counted from `before`, the counts of the file's
    parts ahead of `data` (zeros for the first). And the numbers `_double` left to numpy: (M, 4)
    kind, index in its kind's array, start and end in `data`. `ends` are the lines' ends
    (`_line_ends`).
    """
    counts = np.zeros(5, np.int64)
    counts[:4] = before[:4]
    missed = np.zeros((16, 4), np.int64)
    misses = 0
    stride = 1 if planes[1] < 0 and planes[2] < 0 else 3  # numbers a corner may have
    plane = corners[0].shape[0]
    largest = np.iinfo(corners[0].dtype).max
    i = 0
    for end in ends:
        start, i = _after_blanks(data, i, end), end + 1
        if start >= end or data[start] == _HASH:
            continue
        c0 = data[start]
        c1 = data[start + 1] if start + 1 < end else _SPACE
        c2 = data[start + 2] if start + 2 < end else _SPACE
        kind = -1
        if c0 == 118:  # v
            if _is_space(c1):
                kind, skip, want = 0, 1, v_width
            elif c1 == 116 and _is_space(c2):  # vt
                kind, skip, want = 1, 2, 2
            elif c1 == 110 and _is_space(c2):  # vn
                kind, skip, want = 2, 2, 3
            else:
                counts[4] = 1  # vp or unknown
                return counts, missed[:misses]
        elif c0 == 102 and _is_space(c1):  # f
            j = start + 1
            corner = 0
            base = counts[3] * 3
            if base + 3 > plane:
                counts[4] = 1  # more faces than the first pass counted
                return counts, missed[:misses]
            while j < end:
                while j < end and _is_space(data[j]):
                    j += 1
                if j >= end or data[j] == _HASH:
                    break
                if corner == 3:
                    counts[4] = 1  # a polygon: trimesh triangulates it
                    return counts, missed[:misses]
                # "i", "i/j", "i//k", "i/j/k", each possibly negative.
                for part in range(stride):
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
                    if (digits == 0 and part == 0) or digits > 18 or value > largest:
                        counts[4] = 1  # no index, or one past any file's size
                        return counts, missed[:misses]
                    if digits and sign < 0:
                        # Counted back from this line (the spec's rule): -1 is the last one read.
                        value = counts[part] + 1 - value
                        if value <= 0:
                            counts[4] = 1  # before the first: the line reader names the line
                            return counts, missed[:misses]
                    if digits:
                        if planes[part] < 0:
                            counts[4] = 1  # a corner names what the file has none of
                            return counts, missed[:misses]
                        corners[planes[part]][base + corner] = value
                    if j < end and data[j] == _SLASH and part + 1 < stride:
                        j += 1
                    else:
                        break
                if j < end and not _is_space(data[j]):
                    counts[4] = 1
                    return counts, missed[:misses]
                corner += 1
            if corner != 3:
                counts[4] = 1
                return counts, missed[:misses]
            counts[3] += 1
            continue
        elif (c0 == 108 or c0 == 112) and _is_space(c1):  # l, p
            counts[4] = 1
            return counts, missed[:misses]
        if kind < 0:
            continue  # o, g, s, usemtl, mtllib: nothing to keep
        # Exactly `want` numbers; more (colours, w) means fall back.
        j = start + skip
        got = 0
        at = counts[kind] * want
        out_bits = bits[kind]
        if at + want > out_bits.shape[0]:
            counts[4] = 1  # more than the first pass counted
            return counts, missed[:misses]
        while j < end:
            while j < end and _is_space(data[j]):
                j += 1
            if j >= end or data[j] == _HASH:
                break
            if got == want:
                counts[4] = 1
                return counts, missed[:misses]
            token = j
            w, q, negative, fine, j = _decimal(data, j, end)
            if fine and (j == end or _is_space(data[j])):
                found, fine = _double(w, q, negative, powers)
                out_bits[at + got] = found
            if not fine or (j < end and not _is_space(data[j])):
                while j < end and not _is_space(data[j]):
                    j += 1
                if misses == missed.shape[0]:
                    grown = np.zeros((2 * misses, 4), np.int64)
                    grown[:misses] = missed
                    missed = grown
                missed[misses, 0], missed[misses, 1] = kind, at + got
                missed[misses, 2], missed[misses, 3] = token, j
                misses += 1
            got += 1
        if got != want:
            counts[4] = 1
            return counts, missed[:misses]
        counts[kind] += 1
    return counts, missed[:misses]


# Powers of ten that doubles hold exactly: the fast path's scales (`_double`).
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
        rows.append(c >> max(0, c.bit_length() - 128))  # halved until below 2**128
    for q in range(0, 309):
        power5 = 5**q
        rows.append(
            power5 << 128 - power5.bit_length() if power5.bit_length() < 128 else power5 >> power5.bit_length() - 128
        )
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
def _decimal(raw: NDArray[np.uint8], a: int, end: int) -> tuple[np.uint64, int, bool, bool, int]:
    """The decimal number that starts at raw[a] (before `end`): (w, q, negative, fine, stop),
    its significant digits without the point as an integer w and its point and exponent as a
    power of ten q, whether it has digits (and an exponent's) and at most 19 significant ones,
    and where it stops (at the first byte that is no part of it)."""
    i = a
    negative = raw[i] == 45
    if raw[i] == 45 or raw[i] == 43:
        i += 1
    w = np.uint64(0)
    digits = 0  # significant: leading zeros do not count
    seen = False
    q = 0
    while i < end and 48 <= raw[i] <= 57:
        w = w * np.uint64(10) + np.uint64(raw[i] - 48)
        digits += w != np.uint64(0)
        seen = True
        i += 1
    if i < end and raw[i] == 46:
        i += 1
        while i < end and 48 <= raw[i] <= 57:
            w = w * np.uint64(10) + np.uint64(raw[i] - 48)
            digits += w != np.uint64(0)
            seen = True
            q -= 1
            i += 1
    fine = seen
    if fine and i < end and (raw[i] == 101 or raw[i] == 69):  # e, E
        i += 1
        minus = i < end and raw[i] == 45
        if i < end and (raw[i] == 45 or raw[i] == 43):
            i += 1
        e = 0
        e_digits = 0
        while i < end and 48 <= raw[i] <= 57:
            e = min(e * 10 + (raw[i] - 48), 10_000)
            e_digits += 1
            i += 1
        fine = e_digits > 0
        q += -e if minus else e
    # Past 19 digits w may have wrapped: such a number is not parsed here.
    return w, q, negative, fine and digits <= 19, i


@intrinsic
def _bits_of(typingctx, x):  # type: ignore[no-untyped-def]  # numba's intrinsic protocol
    """The bits of a float64 as a uint64 (an LLVM bitcast; numba has no scalar view)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.IntType(64))

    return types.uint64(types.float64), codegen


@numba.njit(nogil=True, cache=True, inline="always")
def _double(w: np.uint64, q: int, negative: bool, powers: NDArray[np.uint64]) -> tuple[np.uint64, bool]:
    """The bits of the double nearest (-1 if negative) w * 10**q, rounded as strtod (and
    np.fromstring) rounds, and whether this could tell.

    Clinger's fast path (1990): w <= 2**53 and |q| <= 22 make w * 10**q (or w / 10**-q) one
    IEEE operation on two exact doubles. Other w and q take Lemire's algorithm
    (`_eisel_lemire`), as exact. Every other number (subnormals, overflows) is left to the
    caller, who hands it to np.fromstring with the tokens that are no numbers here (`nan`, 20
    digits and more). Bit for bit (tests/test_io.py, and 8.6M numbers of every form and
    exponent, near-halfway cases among them, in the session that wrote the parser). Measured
    on one thread: the 3M numbers of a 2M-face OBJ written `%.17g` (63 MB of v lines) take
    0.26 s parsed in their lines by `_scan`, where copying them out (0.13 s) and parsing the
    copy (0.08 s) took 0.21 s; but the copy was a second file's worth of memory, and a
    10M-face OBJ (406 MB, `%.6f`) now loads in 1.35 s and 575 MB where it took 2.35 s and
    1.81 GB (fresh processes, alternating)."""
    sign = np.uint64(1) << np.uint64(63) if negative else np.uint64(0)
    if w == np.uint64(0):
        return sign, True  # +-0.0, whatever the exponent
    if w <= np.uint64(1) << np.uint64(53) and -22 <= q <= 22:
        value = float(w) * _EXACT_POWERS[q] if q >= 0 else float(w) / _EXACT_POWERS[-q]
        return _bits_of(value) | sign, True
    found, fine = _eisel_lemire(w, q, powers)
    return found | sign, fine


def _numpy_numbers(tokens: list[bytes]) -> NDArray[np.float64] | None:
    """The numbers `_double` left, by numpy's own parser (strtod's rounding: nan, 20
    digits and more, subnormals); None where one is not a number."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            # A byte that is no part of a number stops the parse early (a DeprecationWarning,
            # or a count that falls short).
            values = np.fromstring(b" ".join(tokens) + b" ", dtype=np.float64, sep=" ")  # type: ignore[call-overload]
        except (ValueError, DeprecationWarning):
            return None
    return values if values.size == len(tokens) else None


@numba.njit(nogil=True, cache=True)
def _resolved(index: NDArray[np.int64], count: int, out: NDArray[np.int64]) -> bool:
    """out = index - 1 (out may be index itself), and whether every one lies in [0, count): 1-based
    OBJ indices (`_scan` has counted negative ones back from their line) to 0-based in one pass,
    where numpy's subtraction, min and max took three (0.5 s for the 30M corners of 10M faces)."""
    fine = True
    for i in range(index.shape[0]):
        value = index[i] - 1
        out[i] = value
        fine &= 0 <= value < count
    return fine


Plain = tuple[
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.float64] | None,
    NDArray[np.float64] | None,
    NDArray[np.float64] | None,
]


def read_plain_obj(source: Source, survey: ObjSurvey | None = None) -> Plain | None:
    """(positions, faces, uvs, normals, colours; None for each the file lacks) of a plain OBJ
    file (a Path) or text (bytes), or None when the line reader must read it. Colours are read
    where every v line has one (`v x y z r g b`, as the line reader reads them). `survey` is
    `survey_obj(source)` where the caller has it. Raises OSError where the file cannot be read.

    Memory: the arrays it returns and, for the duration, a buffer of _RUN_BYTES and the face
    corners' indices: with no slashes, the faces it returns; with them, 4 bytes a corner for
    each of v, vt and vn the file has, and the split's 8 to 12 bytes a vertex (`_split_vertices`).
    A 10M-face OBJ of 406 MB reads in 1.13x the memory of its arrays (with `validate`; each
    part's line ends take 13 MB a thread), where holding the file and a copy of its numbers
    took 4.6x; with a UV a vertex, 749 MB, in 1.38x, where 64-bit planes of corners and a split
    by a counting sort on v took 3.45x.
    """
    survey = survey_obj(source) if survey is None else survey
    sizes = survey.sizes
    nf, nv, nt, nn = (int(c) for c in sizes[:, :4].sum(axis=0))
    if nf == 0:
        return None
    # A plane of corner numbers for v, and for vt and vn where faces have slashes and the file
    # has them: with none, the v plane is the faces, 64-bit; with them, the planes are 32-bit
    # where the counts allow, to be split into vertices.
    slashed = bool(sizes[:, _SLASHED].any())
    planes = np.array([0, 1 if slashed and nt else -1, 2 if slashed and nn else -1], np.int64)
    narrow = slashed and max(nv, nt, nn, nf * 3) < np.iinfo(np.int32).max  # corners number vertices too
    index = np.int32 if narrow else np.int64
    corners: tuple[NDArray[Any], ...] = tuple(np.zeros(nf * 3 if k >= 0 else 0, index) for k in planes)
    v_width = _vertex_width(source)
    values = tuple(np.zeros(count * width, np.float64) for count, width in ((nv, v_width), (nt, 2), (nn, 3)))
    if not _parse(source, sizes, tuple(v.view(np.uint64) for v in values), corners, planes, v_width):
        return None
    # Indices to 0-based in place, plane by plane: v for every corner, vt and vn where given.
    vi, ti, ni = corners
    del corners
    if not _resolved(vi, nv, vi):
        return None
    given = [np.count_nonzero(plane) for plane in (ti, ni)]
    if any(0 < g < nf * 3 for g in given):
        return None  # corners with and without vt (or vn)
    use_t, use_n = (bool(g) for g in given)
    v, vt, vn = values[0].reshape(nv, v_width), values[1].reshape(nt, 2), values[2].reshape(nn, 3)
    del values
    if not use_t and not use_n:
        return _plain(v, vi.astype(np.int64, copy=False).reshape(nf, 3), None, None)
    if (use_t and not _resolved(ti, nt, ti)) or (use_n and not _resolved(ni, nn, ni)):
        return None
    arrays: list[NDArray[Any]] = [v, vt, vn, vi, ti, ni]
    del v, vt, vn, vi, ti, ni
    return _plain(*_split_vertices(arrays, use_t, use_n))


def _vertex_width(source: Source) -> int:
    """6 where the file's first v line (within its first 64 KB) has a colour (`v x y z r g b`),
    else 3: what `_scan` expects of every v line, a file with others going to the line reader."""
    if isinstance(source, Path):
        with open(source, "rb") as f:
            head = f.read(1 << 16)
    else:
        head = bytes(source[: 1 << 16])
    for line in head.split(b"\n")[:-1]:  # whole lines only
        words = line.split(b"#", 1)[0].split()
        if words and words[0] == b"v":
            return 6 if len(words) == 7 else 3
    return 3


def _plain(
    positions: NDArray[np.float64],
    faces: NDArray[np.int64],
    uvs: NDArray[np.float64] | None,
    normals: NDArray[np.float64] | None,
) -> Plain:
    """`read_plain_obj`'s answer, colours parted from positions where v lines carried them."""
    colours = None
    if positions.shape[1] == 6:
        positions, colours = split_colours(positions)
    return positions, faces, uvs, normals, colours


def split_colours(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Positions and linear RGBA colours of `v x y z r g b` rows: sRGB-encoded, as the files
    write them, alpha 1; both readers part them so."""
    with np.errstate(invalid="ignore"):
        linear = from_srgb(values[:, 3:])
    return np.ascontiguousarray(values[:, :3]), np.concatenate([linear, np.ones((len(values), 1))], axis=1)


def _parse(
    source: Source,
    sizes: NDArray[np.int64],
    bits: tuple[NDArray[np.uint64], ...],
    corners: tuple[NDArray[Any], ...],
    planes: NDArray[np.int64],
    v_width: int,
) -> bool:
    """`read_plain_obj`'s second pass: the file's numbers into `bits` and `corners` (`_scan`),
    a run at a time and each run in parts on threads, numpy parsing what `_scan` leaves; False
    where the file must go to the line reader."""
    from bake.parallel import default_threads, run_spans

    befores = np.zeros((len(sizes) + 1, 4), np.int64)
    befores[1:, :3] = np.cumsum(sizes[:, 1:4], axis=0)  # v, vt, vn lines ahead of each part
    befores[1:, 3] = np.cumsum(sizes[:, _FACES])  # faces ahead
    tokens: list[bytes] = []
    targets: list[tuple[int, int]] = []
    part = 0
    for run in _runs(source):
        parts = _line_parts(run, default_threads())
        if part + len(parts) > len(sizes):
            return False  # the file changed since the survey

        def scan(k: int, run: NDArray[np.uint8] = run, parts: list[tuple[int, int]] = parts, first: int = part):
            a, b = parts[k]
            data = run[a:b]
            return _scan(data, _line_ends(data), bits, corners, planes, befores[first + k], _POWERS_OF_FIVE, v_width)

        done = run_spans(lambda k, _: scan(k), [(k, k + 1) for k in range(len(parts))], threads=len(parts))
        for k, ((a, _), (counts, missed)) in enumerate(zip(parts, done, strict=True)):
            # Each part's lines as the first pass counted them: only then do the parts fit together.
            if counts[4] or (counts[:4] != befores[part + k + 1]).any():
                return False
            tokens += [run[a + s : a + e].tobytes() for _, _, s, e in missed]
            targets += [(int(kind), int(at)) for kind, at, _, _ in missed]
        part += len(parts)
    if part != len(sizes):
        return False
    if tokens:
        parsed = _numpy_numbers(tokens)
        if parsed is None:
            return False
        for (kind, at), value in zip(targets, parsed.tolist(), strict=True):
            bits[kind].view(np.float64)[at] = value
    return True


def _split_vertices(
    arrays: list[NDArray[Any]], use_t: bool, use_n: bool
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Mesh arrays from the values and the corners' indices, `arrays` = [v, vt, vn, vi, ti, ni]
    (0-based, three corners a face), which it empties and uses up (`vi` is overwritten): where
    the caller holds no other reference to them, each is let go once used, the planes of
    corners first, then the values a kind at a time. Over them, it holds 8 bytes a vertex (12
    with normals) and, last, the faces it returns beside `vi` where `vi` is 32-bit.
    """
    ni, ti, vi, vn, vt, v = (arrays.pop() for _ in range(6))
    nf, nv = len(vi) // 3, len(v)
    empty = np.zeros(0, vi.dtype)
    ti, ni = ti if use_t else empty, ni if use_n else empty
    *found, count = _corner_vertices(vi, ti, ni, nv, _WALK_BUDGET * len(vi) + _WALK_BUDGET**2)
    if count >= 0:
        del ti, ni
        v_of, t_of, n_of = _renumbered(vi, *found, count)
        del found
    else:  # a vertex of many distinct corners (a pole with a UV a face): sort them
        vertex, first = _split_sorted(vi, ti, ni, nv)
        v_of, t_of, n_of = vi[first], ti[first] if use_t else empty, ni[first] if use_n else empty
        vi[:] = vertex
        del vertex, first, ti, ni
    positions = v[v_of]
    del v, v_of
    uvs = vt[t_of] if use_t else None
    del vt, t_of
    normals = vn[n_of] if use_n else None
    del vn, n_of
    return positions, vi.astype(np.int64, copy=False).reshape(nf, 3), uvs, normals


# Finding a corner's vertex walks the vertices its v has so far: `_corner_vertices` takes that
# path where the walks cost at most this many steps a corner on average (plus this squared),
# which a vertex of a few thousand distinct corners still does; past it, `_split_sorted`.
_WALK_BUDGET = 64


@numba.njit(nogil=True, cache=True)
def _corner_vertices(  # type: ignore[no-untyped-def]  # a tuple of numba arrays
    vi: NDArray[np.integer], ti: NDArray[np.integer], ni: NDArray[np.integer], nv: int, budget: int
):
    """The first step of the split: one vertex per distinct (v, vt, vn) of the corners (an
    empty ti or ni: none), numbered in order of first use and written over `vi`; returns
    (head, after, t_of, n_of, count), each v's newest vertex and each vertex's older one of
    the same v (-1: none) and its vt and vn. A count of -1, with `vi` untouched, where the
    walks along a v's vertices could take more than `budget` steps (the sum over v of its
    corners squared, halved, bounds them).

    A corner's vertex is found among its v's alone: linear in the corners, where bucketing them
    by v first took a plane of 8 bytes a corner (1.4x the arrays' memory of a 10M-face
    textured OBJ) and sorting packed keys with np.unique 1.5 s of a 2M-face one's 2.0 s load."""
    n = vi.shape[0]
    has_t, has_n = ti.shape[0] == n, ni.shape[0] == n
    head = np.zeros(nv, vi.dtype)
    for c in range(n):
        head[vi[c]] += 1
    steps = 0
    for v in range(nv):
        k = int(head[v])
        steps += k * (k - 1) // 2
    if steps > budget:
        return head, head[:0], head[:0], head[:0], -1
    head[:] = -1
    size = nv + nv // 8 + 16
    after = np.zeros(size, vi.dtype)
    t_of = np.zeros(size if has_t else 0, vi.dtype)
    n_of = np.zeros(size if has_n else 0, vi.dtype)
    c, count = 0, 0
    while True:
        c, count = _walk(vi, ti, ni, head, after, t_of, n_of, c, count)
        if c == n:
            return head, after, t_of, n_of, count
        size = count + count // 2
        after = _grown(after, size)
        t_of = _grown(t_of, size if has_t else 0)
        n_of = _grown(n_of, size if has_n else 0)


@numba.njit(nogil=True, cache=True)
def _walk(
    vi: NDArray[np.integer],
    ti: NDArray[np.integer],
    ni: NDArray[np.integer],
    head: NDArray[np.integer],
    after: NDArray[np.integer],
    t_of: NDArray[np.integer],
    n_of: NDArray[np.integer],
    c: int,
    count: int,
) -> tuple[int, int]:
    """`_corner_vertices`'s walk from corner c with `count` vertices so far, until the corners
    or the room for vertices run out: (the corner it stopped at, the count). Arrays grown in
    the loop itself made it 8x slower."""
    n = vi.shape[0]
    has_t, has_n = ti.shape[0] == n, ni.shape[0] == n
    while c < n:
        v = vi[c]
        u = int(head[v])
        while u >= 0 and ((has_t and t_of[u] != ti[c]) or (has_n and n_of[u] != ni[c])):
            u = after[u]
        if u < 0:
            if count == after.shape[0]:
                break
            after[count] = head[v]
            if has_t:
                t_of[count] = ti[c]
            if has_n:
                n_of[count] = ni[c]
            u = count
            head[v] = u
            count += 1
        vi[c] = u
        c += 1
    return c, count


@numba.njit(nogil=True, cache=True)
def _grown(a: NDArray[np.integer], size: int) -> NDArray[np.integer]:
    if a.shape[0] == 0:
        return a
    out = np.zeros(size, a.dtype)
    out[: a.shape[0]] = a
    return out


@numba.njit(nogil=True, cache=True)
def _renumbered(  # type: ignore[no-untyped-def]  # a tuple of numba arrays
    vi: NDArray[np.integer],
    head: NDArray[np.integer],
    after: NDArray[np.integer],
    t_of: NDArray[np.integer],
    n_of: NDArray[np.integer],
    count: int,
):
    """The second step of the split: the vertices renumbered in v order, ties by first use, as
    trimesh keeps them (a file whose corners read i/i/i keeps its vertex order), in `vi` too;
    returns each vertex's v, vt and vn (empty where not split by them)."""
    v_of = np.zeros(count, vi.dtype)
    t_out = np.zeros(count if t_of.shape[0] else 0, vi.dtype)
    n_out = np.zeros(count if n_of.shape[0] else 0, vi.dtype)
    base = 0
    for v in range(head.shape[0]):
        length = 0
        u = head[v]
        while u >= 0:
            length += 1
            u = after[u]
        u = head[v]
        k = 0
        while u >= 0:  # newest first
            new = base + length - 1 - k
            older = after[u]
            after[u] = new  # from here on, each vertex's new number
            v_of[new] = v
            if t_out.shape[0]:
                t_out[new] = t_of[u]
            if n_out.shape[0]:
                n_out[new] = n_of[u]
            u = older
            k += 1
        base += length
    for c in range(vi.shape[0]):
        vi[c] = after[vi[c]]
    return v_of, t_out, n_out


# A vertex's corners are told apart by comparing each with the vertex's distinct ones so far,
# up to this many corners; a vertex used by more (a pole with a UV per face) sorts them.
_FEW_CORNERS = 64


@numba.njit(nogil=True, cache=True)
def _split_sorted(
    vi: NDArray[np.integer], ti: NDArray[np.integer], ni: NDArray[np.integer], nv: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """One vertex per distinct (v, vt, vn) of the corners (an empty ti or ni: none): each
    corner's vertex, and each vertex's first corner. Vertices are in v order as trimesh keeps
    them, ties by first use, so a file whose corners read i/i/i keeps its vertex order.

    The corners are bucketed by v (a counting sort), and each bucket's distinct (vt, vn) found
    in its corners' order: linear, where ranking packed keys with np.unique took 1.5 s of the
    2.0 s load of a 2M-face OBJ with UVs (and a packed key of three indices can overflow)."""
    n = vi.shape[0]
    has_t, has_n = ti.shape[0] == n, ni.shape[0] == n
    starts = np.zeros(nv + 1, np.int64)
    for c in range(n):
        starts[vi[c] + 1] += 1
    for v in range(nv):
        starts[v + 1] += starts[v]
    fill = starts[:-1].copy()
    order = np.zeros(n, np.int64)  # corners by v, each v's in corner order
    for c in range(n):
        order[fill[vi[c]]] = c
        fill[vi[c]] += 1
    vertex = np.zeros(n, np.int64)
    first = np.zeros(n, np.int64)
    count = 0
    for v in range(nv):
        a, b = starts[v], starts[v + 1]
        known = count
        if b - a <= _FEW_CORNERS:
            for k in range(a, b):
                c = order[k]
                found = -1
                for u in range(known, count):
                    p = first[u]
                    if (not has_t or ti[p] == ti[c]) and (not has_n or ni[p] == ni[c]):
                        found = u
                        break
                if found < 0:
                    first[count] = c
                    found = count
                    count += 1
                vertex[c] = found
            continue
        # Many corners: sort them by (vt, vn), stably, and number the runs of equal ones in
        # order of their first corner.
        corners = order[a:b]
        t = ti[corners].astype(np.int64) if has_t else np.zeros(b - a, np.int64)
        m = ni[corners].astype(np.int64) if has_n else np.zeros(b - a, np.int64)
        by = np.argsort(t * (m.max() + 1) + m, kind="mergesort")
        run = np.zeros(b - a, np.int64)  # run of each sorted corner
        heads = np.zeros(b - a, np.int64)  # first corner of each run
        runs = 0
        for k in range(b - a):
            c = corners[by[k]]
            if k == 0 or t[by[k]] != t[by[k - 1]] or m[by[k]] != m[by[k - 1]]:
                heads[runs] = c
                runs += 1
            run[k] = runs - 1
        rank = np.zeros(runs, np.int64)
        rank[np.argsort(heads[:runs])] = np.arange(runs)
        for k in range(b - a):
            vertex[corners[by[k]]] = known + rank[run[k]]
        for r in range(runs):
            first[known + rank[r]] = heads[r]
        count += runs
    return vertex, first[:count].copy()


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
            several = plural if read != 1 else kind
            raise MeshError(f"{where}: a face refers to {kind} {value}, the file has {read} {several} before it")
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
                f"{name}:{lines[i]}: a face refers to {kind} {raw_index[i]}, the file has {count} "
                f"{kind if count == 1 else plural}"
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
    arrays: list[NDArray[Any]] = [positions, uv_array, normal_array, vertex_of]
    arrays += [zeros if uv_of is None else uv_of, zeros if normal_of is None else normal_of]
    positions, faces, uvs, normals = _split_vertices(arrays, uv_of is not None, normal_of is not None)
    colors = None
    if coloured:
        positions, colors = split_colours(positions)
    return ObjLines(
        positions, faces, uvs, normals, colors, np.array(face_material, np.int64), list(material_names), notes
    )
