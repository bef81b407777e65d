"""A reader for STL files, binary and ascii, welded into one vertex per distinct position.

STL stores every facet's three corners on their own (a triangle soup), so a mesh read as it
is falls apart at every edge: a 200-face simplification of an unwelded STL unwraps into 169
charts where the same mesh as OBJ gives 7. Corners are therefore welded by exact position
(`bake.mesh.weld_by_position`; -0.0 equals 0.0), vertices numbered in order of first
appearance, facet and corner order kept. Facet normals are dropped: they are not vertex
normals.

- Binary: an 80-byte header, a little-endian uint32 facet count, 50 bytes a facet (normal,
  three corners as float32, a uint16 attribute). A file is binary when its size is exactly
  84 + 50 * count, whatever its header says (some binary headers start with "solid").
- Ascii: any other file without a NUL byte (binary floats nearly always hold one), read as
  `solid NAME`, then facets `facet normal nx ny nz` / `outer loop` / three
  `vertex x y z` / `endloop` / `endfacet`, then `endsolid`; several solids in one file are
  joined in order. Keywords in any case; numbers parsed by numpy's C parser, as trimesh's are.

Per-corner positions equal `trimesh.load(path, process=False)`'s `vertices[faces]`. A broken
file is refused in its own terms: a binary size that does not match the header's count, an
ascii line out of place (`FILE:LINE: ...`), a token that is not a number.

Measured on the 300k-facet bumpy torus (`trimesh` export, 15 MB binary), 2 shared cores:
read once in a fresh process, as a bake reads it (median of 16, each process interleaving
the two), this reader takes 24 ms with the weld and `trimesh.load(path, process=False)` 27 ms
unwelded (after its 0.4 s import); read 20 times in one process, 14.5 ms best and 17-20 ms
median here, 12 ms best and 19-23 ms median for trimesh. Converting the corners to float64
and welding them with `weld_by_position` took 25-35 ms on its own, so binary corners are
welded as float32 words by `_weld_binary` instead. The same facets as ascii (90 MB, 17
significant digits): 0.9-1.3 s here, 1.7 s for trimesh.
"""

import io
import os
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError
from bake.io.files import cannot_read
from bake.io.tokens import is_number, is_word
from bake.mesh import Mesh, weld_by_position

__all__ = ["read_stl"]

_HEADER = 84  # 80 bytes of text, then the uint32 facet count
_FACET = 50  # normal and three corners as 12 float32, a uint16 attribute
_CHUNK_FACETS = 16384  # 800 kB read at a time
_LF, _SPACE, _PLUS, _MINUS, _DOT = 10, 32, 43, 45, 46
_BOM = b"\xef\xbb\xbf"
_SOLID = np.frombuffer(b"solid", np.uint8)
_ENDSOLID = np.frombuffer(b"endsolid", np.uint8)
_FACET_WORD = np.frombuffer(b"facet", np.uint8)
_NORMAL = np.frombuffer(b"normal", np.uint8)
_OUTER = np.frombuffer(b"outer", np.uint8)
_LOOP = np.frombuffer(b"loop", np.uint8)
_VERTEX = np.frombuffer(b"vertex", np.uint8)
_ENDLOOP = np.frombuffer(b"endloop", np.uint8)
_ENDFACET = np.frombuffer(b"endfacet", np.uint8)
# _scan_ascii's states (what the next line must be) and what a message says it expected.
_OUTSIDE, _IN_SOLID, _FACET_OPEN, _IN_LOOP, _LOOP_FULL, _LOOP_CLOSED = 0, 1, 2, 3, 4, 5
_EXPECTED = {
    _OUTSIDE: "'solid NAME'",
    _IN_SOLID: "'facet normal nx ny nz' or 'endsolid'",
    _FACET_OPEN: "'outer loop'",
    _IN_LOOP: "'vertex x y z' (a facet has 3 vertices)",
    _LOOP_FULL: "'endloop' (a facet has 3 vertices)",
    _LOOP_CLOSED: "'endfacet'",
}
# _scan_ascii's status codes.
_OUT_OF_PLACE, _NOT_NUMBER, _ENDS_EARLY = 1, 2, 3


@numba.njit(cache=True)
def _is_space(c: int) -> bool:
    return c == _SPACE or (9 <= c <= 13 and c != _LF)


@numba.njit(cache=True)
def _scan_ascii(data: NDArray[np.uint8], out: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Check the ascii layout line by line and copy each corner's `x y z ` into `out`.

    Returns [status, line, state, a, b, facets, bytes written, solids begun]: status 0, or
    _OUT_OF_PLACE (a, b: the line's content), _NOT_NUMBER (a, b: the token) or _ENDS_EARLY;
    `state` is what the line should have been.
    """
    n = data.shape[0]
    result = np.zeros(8, np.int64)
    starts = np.zeros(6, np.int64)
    ends = np.zeros(6, np.int64)
    state = _OUTSIDE
    corners = 0
    facets = 0
    solids = 0
    h = 0
    line = 0
    i = 0
    while i < n:
        line += 1
        tokens = 0
        while True:
            while i < n and data[i] != _LF and _is_space(data[i]):
                i += 1
            if i >= n or data[i] == _LF:
                break
            s = i
            while i < n and data[i] != _LF and not _is_space(data[i]):
                i += 1
            if tokens < 6:
                starts[tokens], ends[tokens] = s, i
            tokens += 1
        i += 1
        if tokens == 0:
            continue
        s0, e0 = starts[0], ends[0]
        last = ends[min(tokens, 6) - 1]
        ok = False
        numbers = 0  # tokens from starts[1] on that must be numbers
        if state == _OUTSIDE:
            ok = is_word(data, s0, e0, _SOLID)
            next_state = _IN_SOLID
        elif state == _IN_SOLID:
            if is_word(data, s0, e0, _ENDSOLID):
                ok, next_state = True, _OUTSIDE
            else:
                ok = tokens == 5 and is_word(data, s0, e0, _FACET_WORD) and is_word(data, starts[1], ends[1], _NORMAL)
                next_state, numbers = _FACET_OPEN, 3
        elif state == _FACET_OPEN:
            ok = tokens == 2 and is_word(data, s0, e0, _OUTER) and is_word(data, starts[1], ends[1], _LOOP)
            next_state = _IN_LOOP
        elif state == _IN_LOOP:
            ok = tokens == 4 and is_word(data, s0, e0, _VERTEX)
            next_state, numbers = (_LOOP_FULL if corners == 2 else _IN_LOOP), 3
        elif state == _LOOP_FULL:
            ok = tokens == 1 and is_word(data, s0, e0, _ENDLOOP)
            next_state = _LOOP_CLOSED
        else:
            ok = tokens == 1 and is_word(data, s0, e0, _ENDFACET)
            next_state = _IN_SOLID
        if not ok:
            result[0], result[1], result[2], result[3], result[4] = _OUT_OF_PLACE, line, state, s0, last
            result[7] = solids
            return result
        first_number = tokens - numbers
        for t in range(first_number, tokens):
            if not is_number(data, starts[t], ends[t]):
                result[0], result[1], result[2], result[3], result[4] = _NOT_NUMBER, line, state, starts[t], ends[t]
                return result
        if state == _IN_LOOP:
            for t in range(1, 4):
                for j in range(starts[t], ends[t]):
                    out[h] = data[j]
                    h += 1
                out[h] = _SPACE
                h += 1
            corners += 1
        elif state == _LOOP_CLOSED:
            facets += 1
            corners = 0
        elif state == _OUTSIDE:
            solids += 1
        state = next_state
    result[1], result[2], result[5], result[6], result[7] = line, state, facets, h, solids
    if state != _OUTSIDE or solids == 0:
        result[0] = _ENDS_EARLY
    return result


def _line_text(data: NDArray[np.uint8], s: int, e: int) -> str:
    """Text as the message quotes it: decoded, shortened, escaped (one line)."""
    text = bytes(data[s:e]).decode("utf-8", "backslashreplace")
    return repr(text if len(text) <= 60 else text[:60] + "...")


def _read_ascii(path: Path, data: NDArray[np.uint8], not_binary: str) -> NDArray[np.float64]:
    """(3F, 3) corner positions of an ascii STL, facet by facet.

    `not_binary` is added to the message of a file refused before its first `solid`: what it
    would have been as binary STL.
    """
    # Each corner's `x y z ` is no longer than its vertex line, newline included.
    out = np.zeros(data.shape[0] + 1, np.uint8)
    status, line, state, a, b, facets, written, solids = (int(x) for x in _scan_ascii(data, out))
    if status == _OUT_OF_PLACE:
        aside = not_binary if solids == 0 else ""
        raise MeshError(f"{path}:{line}: expected {_EXPECTED[state]}, found {_line_text(data, a, b)}{aside}")
    if status == _NOT_NUMBER:
        raise MeshError(f"{path}:{line}: {_line_text(data, a, b)} is not a number")
    if status == _ENDS_EARLY and solids == 0:
        raise MeshError(f"{path}: the file has no 'solid', only blank lines{not_binary}")
    if status == _ENDS_EARLY:
        raise MeshError(f"{path}:{line}: the file ends inside a solid, where {_EXPECTED[state]} should follow")
    if facets == 0:
        return np.zeros((0, 3), np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Every token passed _is_number, so the parse reads the whole buffer.
        values = np.fromstring(out[:written], dtype=np.float64, sep=" ")  # type: ignore[call-overload]  # any buffer
    assert values.size == 9 * facets, (values.size, facets)
    return np.asarray(values.reshape(-1, 3))


@numba.njit(cache=True, nogil=True)
def _word(data: NDArray[np.uint8], at: int) -> np.uint32:
    """The little-endian uint32 at byte `at`."""
    return (
        np.uint32(data[at])
        | (np.uint32(data[at + 1]) << np.uint32(8))
        | (np.uint32(data[at + 2]) << np.uint32(16))
        | (np.uint32(data[at + 3]) << np.uint32(24))
    )


@numba.njit(cache=True, nogil=True)
def _same(bits: np.uint32) -> np.uint32:
    """The bits that stand for every float32 equal to this one: -0.0's are 0.0's."""
    return np.uint32(0) if bits == np.uint32(0x80000000) else bits


@numba.njit(cache=True, nogil=True)
def _slot(x: np.uint32, y: np.uint32, z: np.uint32, mask: np.uint64) -> np.uint64:
    h = (np.uint64(x) | (np.uint64(y) << np.uint64(32))) * np.uint64(0x9E3779B97F4A7C15)
    h = (h ^ (h >> np.uint64(29)) ^ np.uint64(z)) * np.uint64(0xBF58476D1CE4E5B9)
    return (h ^ (h >> np.uint64(32))) & mask


@numba.njit(cache=True, nogil=True)
def _weld_binary(
    chunk: NDArray[np.uint8],
    first: int,
    table: NDArray[np.int32],
    vertices: NDArray[np.uint32],
    faces: NDArray[np.int64],
    used: int,
) -> tuple[int, NDArray[np.int32]]:
    """Weld the facets in `chunk` (facet `first` on, 50 bytes each) into `vertices` (float32
    bits) and `faces`, the `used` vertices so far kept; return (vertices used, the table).

    The same weld as `bake.mesh.weld_by_position` on the corners as float64 (float32 to float64
    is exact, so equal float64 means equal float32, -0.0 taken as 0.0), vertices numbered in
    order of first appearance; a vertex at -0.0 is given +0.0. An open-addressing hash of the
    three float32 words read straight from the file's bytes (11-16 ms for 300k facets, against
    25-35 ms for the float64 conversion and `weld_by_position`); `table` (a power of two of
    vertex numbers, -1 where free) is replaced by one twice the size when it fills past one half.
    """
    size = table.shape[0]
    mask = np.uint64(size - 1)
    v = used
    for i in range(chunk.shape[0] // _FACET):
        for c in range(3):
            at = _FACET * i + 12 + 12 * c  # a facet's corners follow its normal
            x, y, z = _same(_word(chunk, at)), _same(_word(chunk, at + 4)), _same(_word(chunk, at + 8))
            slot = _slot(x, y, z, mask)
            while True:
                j = table[slot]
                if j < 0:
                    table[slot] = v
                    vertices[v, 0], vertices[v, 1], vertices[v, 2] = x, y, z
                    faces[first + i, c] = v
                    v += 1
                    break
                if vertices[j, 0] == x and vertices[j, 1] == y and vertices[j, 2] == z:
                    faces[first + i, c] = j
                    break
                slot = (slot + np.uint64(1)) & mask
            if 2 * v > size:
                size *= 2
                mask = np.uint64(size - 1)
                table = np.full(size, -1, np.int32)
                for k in range(v):
                    slot = _slot(vertices[k, 0], vertices[k, 1], vertices[k, 2], mask)
                    while table[slot] >= 0:
                        slot = (slot + np.uint64(1)) & mask
                    table[slot] = k
    return v, table


def _read_binary(path: Path, f: io.BufferedReader, count: int) -> Mesh:
    """The `count` facets of a binary STL, `f` just past its header, welded."""
    # A closed mesh has about one distinct position per 6 corners: a table of a slot per 2
    # corners holds them at a load of 1/3 and stays in cache (a slot per corner, or per 4
    # corners: 40-50 % slower).
    size = 1024
    while size < 3 * count // 2:
        size *= 2
    table = np.full(size, -1, np.int32)
    # Allocated here, not in numba, which would write every zero: numpy's zeros are the operating
    # system's, so only the rows used cost (fresh memory costs about 1 ms a MB, see bake._malloc).
    vertices = np.zeros((3 * count, 3), np.uint32)
    faces = np.zeros((count, 3), np.int64)
    # Read in chunks into one buffer, which stays in cache: 2.5 ms for 300k facets, where the
    # whole file read into fresh memory first took 7 ms.
    chunk = np.zeros(_FACET * min(count, _CHUNK_FACETS), np.uint8)
    used = 0
    for first in range(0, count, _CHUNK_FACETS):
        part = chunk[: _FACET * min(_CHUNK_FACETS, count - first)]
        got = f.readinto(part.data)
        if got != len(part):
            raise MeshError(
                f"{path}: the file changed while it was read: it ends after {first + got // _FACET} of the "
                f"{count} facets its size promised"
            )
        used, table = _weld_binary(part, first, table, vertices, faces, used)
    return Mesh(positions=vertices[:used].view("<f4").astype(np.float64), faces=faces)


def _welded(corners: NDArray[np.float64]) -> Mesh:
    """(3F, 3) corners, facet by facet, welded: one vertex per distinct position, in order."""
    # For each corner, the first corner at its position: those are the vertices, in order.
    first = weld_by_position(corners)
    is_first = first == np.arange(len(first))
    number = np.cumsum(is_first) - 1
    return Mesh(positions=corners[is_first], faces=number[first].reshape(-1, 3))


def _size_mismatch(count: int, size: int) -> str:
    return f"the header counts {count} facets ({_HEADER + _FACET * count} bytes), the file has {size} bytes"


def read_stl(path: Path) -> Mesh:
    """Read a binary or ascii STL file, its corners welded by position.

    Returns
    -------
    Mesh
        positions (V, 3) float64, one per distinct position in order of first appearance;
        faces (F, 3) int64, one per facet in file order with its corner order; no uvs or
        normals. Unvalidated: nan and inf coordinates are kept, a file without facets gives
        a mesh without faces.

    Raises
    ------
    MeshError
        One line naming the file: a binary size that does not match its facet count, an
        ascii line out of place or a bad number (`FILE:LINE: ...`), an empty or short file.
    """
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(_HEADER)
            count = int.from_bytes(head[80:84], "little") if len(head) == _HEADER else -1
            if count >= 0 and size == _HEADER + _FACET * count:
                return _read_binary(path, f, count)
            f.seek(0)
            raw = f.read()
    except OSError as exc:
        raise cannot_read(path, exc) from None
    size = len(raw)
    if size == 0:
        raise MeshError(f"{path}: the file is empty")
    data = np.frombuffer(raw, np.uint8)
    if b"\0" not in raw:
        # Text (ascii STL holds no NUL byte, binary floats nearly always do): ascii STL or nothing.
        # Dropping the BOM keeps every line where it is.
        bom = len(_BOM) if raw.startswith(_BOM) else 0
        not_binary = ""
        if size >= _HEADER:
            not_binary = f" (nor is it binary STL: {_size_mismatch(count, size)})"
        return _welded(_read_ascii(path, data[bom:], not_binary))
    if size >= _HEADER:
        raise MeshError(f"{path}: {_size_mismatch(count, size)}")
    raise MeshError(
        f"{path}: {size} bytes is too short for a binary STL (the header alone is {_HEADER} bytes), "
        "and the file is not text, as ascii STL is"
    )
