"""A reader for text OFF files (Geomview's Object File Format): header, counts, vertices, faces.

Layout: an `OFF` keyword (or a variant, `COFF`, `NOFF`, `CNOFF`, `STOFF`, ...), the counts
`V F E` on that line or the next, V vertex lines `x y z ...` and F face lines
`n i0 ... i(n-1) ...`; `#` starts a comment, blank lines, CRLF and a UTF-8 BOM are allowed.
Values after x y z (colours, normals, texture coordinates) and after a face's n indices
(colours) are skipped; n-gons are fan-triangulated in order ([0, 1, 2], [0, 2, 3], ...).
For a triangle file the result equals `trimesh.load(path, process=False)`: vertex and face
order, and the same float64 values (numbers are parsed by numpy's C parser, as trimesh's are).

Every broken file is refused in the file's own terms, `FILE:LINE: ...`: a header whose counts
do not match the lines that follow, a face with fewer than 3 vertices or more than it lists,
a vertex line short of x y z, a token that is not a number or not an int64, an index out of
range. nan and inf coordinates are returned as they are (`validate` refuses them). Binary OFF
(`OFF BINARY`), 4-dimensional (`4OFF`) and `nOFF` files are refused as unsupported.

Numba passes over the bytes find the content lines, copy the coordinates for numpy's parser and
parse the faces, checking every token as they go, so a bad token is found with its line without
a second, slower pass. Measured on the 300k-face bumpy torus (150k vertices, 17 significant
digits, 15 MB), 2 shared cores, best of 5: this reader 0.17 s (0.13 s of it numpy parsing the
coordinates), `trimesh.load(path, process=False)` 1.1 s (after its 0.4 s import).
"""

import re
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError
from bake.io.files import cannot_read
from bake.io.tokens import is_number
from bake.mesh import Mesh

__all__ = ["read_off"]

_LF, _HASH, _SPACE, _DOT, _PLUS, _MINUS = 10, 35, 32, 46, 43, 45
_BOM = b"\xef\xbb\xbf"
# [ST][C][N][4][n]OFF, Geomview's header keyword; 4 and n change the vertex layout itself.
_KEYWORD = re.compile(rb"(ST)?(C)?(N)?(4)?(n)?OFF")
# Files that are something else, by their first bytes.
_SIGNATURES = {
    b"\x89PNG\r\n\x1a\n": "a PNG image",
    b"\xff\xd8\xff": "a JPEG image",
    b"glTF": "a binary glTF (GLB) file",
    b"PK\x03\x04": "a zip archive",
    b"\x1f\x8b": "a gzip archive",
    b"ply": "a PLY file",
}
# _faces' status codes.
_NOT_INT, _BEYOND_INT64, _FEW_CORNERS, _SHORT_LINE, _OUT_OF_RANGE = 1, 2, 3, 4, 5


@numba.njit(cache=True)
def _is_space(c: int) -> bool:
    # What bytes.split() splits on, less the newline that ends a line.
    return c == _SPACE or (9 <= c <= 13 and c != _LF)


@numba.njit(cache=True)
def _lines(data: NDArray[np.uint8], rows: int) -> NDArray[np.int64]:
    """(K, 4) [line number (1-based), start, end, tokens] of each line with content, comments cut."""
    n = data.shape[0]
    table = np.zeros((rows, 4), np.int64)
    k = 0
    line = 0
    i = 0
    while i < n:
        line += 1
        start = -1
        end = i
        tokens = 0
        inside = False
        while i < n and data[i] != _LF and data[i] != _HASH:
            if _is_space(data[i]):
                inside = False
            else:
                if not inside:
                    tokens += 1
                    inside = True
                    if start < 0:
                        start = i
                end = i + 1
            i += 1
        while i < n and data[i] != _LF:  # the rest of a comment
            i += 1
        i += 1
        if tokens:
            table[k, 0], table[k, 1], table[k, 2], table[k, 3] = line, start, end, tokens
            k += 1
    return table[:k]


@numba.njit(cache=True)
def _parse_int(data: NDArray[np.uint8], s: int, e: int) -> tuple[int, int]:
    """(status, value) of data[s:e]: 0 for an int64, _NOT_INT, or _BEYOND_INT64."""
    p = s
    negative = False
    if p < e and (data[p] == _PLUS or data[p] == _MINUS):
        negative = data[p] == _MINUS
        p += 1
    if p == e:
        return _NOT_INT, 0
    # Accumulated as a negative number, whose range reaches one further than the positive one.
    value = 0
    while p < e:
        c = data[p]
        if c < 48 or c > 57:
            return _NOT_INT, 0
        d = c - 48
        if value < -922337203685477580 or (value == -922337203685477580 and d > 8):
            return _BEYOND_INT64, 0
        value = value * 10 - d
        p += 1
    if not negative:
        if value == -9223372036854775807 - 1:
            return _BEYOND_INT64, 0
        value = -value
    return 0, value


@numba.njit(cache=True)
def _next_token(data: NDArray[np.uint8], p: int, e: int) -> tuple[int, int]:
    while p < e and _is_space(data[p]):
        p += 1
    s = p
    while p < e and not _is_space(data[p]):
        p += 1
    return s, p


@numba.njit(cache=True)
def _copy_xyz(data: NDArray[np.uint8], table: NDArray[np.int64], out: NDArray[np.uint8]) -> tuple[int, int, int, int]:
    """Copy the first 3 tokens of each row into `out`, space-separated.

    Returns (bytes written, bad row, its token's start, end); bad row is -1 when every token
    is a number. Rows have at least 3 tokens (checked by the caller).
    """
    h = 0
    for r in range(table.shape[0]):
        p, e = table[r, 1], table[r, 2]
        for _ in range(3):
            s, p = _next_token(data, p, e)
            if not is_number(data, s, p):
                return h, r, s, p
            for j in range(s, p):
                out[h] = data[j]
                h += 1
            out[h] = _SPACE
            h += 1
    return h, -1, 0, 0


@numba.njit(cache=True)
def _faces(
    data: NDArray[np.uint8], table: NDArray[np.int64], vertices: int, triangles: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Fan-triangulate each row `n i0 ... i(n-1) [colour]` into `triangles` (T, 3).

    Returns [status, row, a, b, triangles written]: status 0, or one of the codes above with
    a, b the bad token's span (_NOT_INT, _BEYOND_INT64), n and the values listed (_FEW_CORNERS,
    _SHORT_LINE), or the index (_OUT_OF_RANGE).
    """
    out = np.zeros(5, np.int64)
    t = 0
    for r in range(table.shape[0]):
        p, e = table[r, 1], table[r, 2]
        s, p = _next_token(data, p, e)
        status, n = _parse_int(data, s, p)
        if status:
            out[0], out[1], out[2], out[3] = status, r, s, p
            return out
        if n < 3:
            out[0], out[1], out[2] = _FEW_CORNERS, r, n
            return out
        if n > table[r, 3] - 1:
            out[0], out[1], out[2], out[3] = _SHORT_LINE, r, n, table[r, 3] - 1
            return out
        first = 0
        previous = 0
        for c in range(n):
            s, p = _next_token(data, p, e)
            status, index = _parse_int(data, s, p)
            if status:
                out[0], out[1], out[2], out[3] = status, r, s, p
                return out
            if index < 0 or index >= vertices:
                out[0], out[1], out[2] = _OUT_OF_RANGE, r, index
                return out
            if c == 0:
                first = index
            elif c >= 2:
                triangles[t, 0], triangles[t, 1], triangles[t, 2] = first, previous, index
                t += 1
            previous = index
    out[4] = t
    return out


def _token(data: bytes | NDArray[np.uint8], s: int, e: int) -> str:
    """A token as the message quotes it: decoded, shortened, escaped (one line)."""
    text = bytes(data[s:e]).decode("utf-8", "backslashreplace")
    return repr(text if len(text) <= 40 else text[:40] + "...")


def _count(path: Path, line: int, token: bytes, what: str) -> int:
    if re.fullmatch(rb"[+-]?[0-9]+", token) is None:
        raise MeshError(f"{path}:{line}: the {what} count {_token(token, 0, len(token))} is not an integer")
    value = int(token)
    if value < 0:
        raise MeshError(f"{path}:{line}: the {what} count is {value}, a count cannot be negative")
    if value >= 2**63:
        raise MeshError(f"{path}:{line}: the {what} count {value} is beyond the 64-bit integer range")
    return value


def read_off(path: Path) -> Mesh:
    """Read a text OFF file into a Mesh, n-gons fanned into triangles.

    Returns
    -------
    Mesh
        positions (V, 3) float64 in file order, faces (F, 3) int64 in file order (an n-gon
        gives n - 2 consecutive triangles), no uvs or normals. Unvalidated: nan and inf
        coordinates are kept, and a file without faces gives a mesh without faces.

    Raises
    ------
    MeshError
        One line, `FILE:LINE: ...` where the line is known, for any file that is not text OFF or
        whose contents break the layout its header declares.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise cannot_read(path, exc) from None
    if not raw:
        raise MeshError(f"{path}: the file is empty")
    for signature, kind in _SIGNATURES.items():
        if raw.startswith(signature):
            raise MeshError(f"{path}: not an OFF file: it starts like {kind}")
    # Dropping the BOM keeps every line where it is.
    data = np.frombuffer(raw[3:] if raw.startswith(_BOM) else raw, np.uint8)
    table = _lines(data, int(np.count_nonzero(data == _LF)) + 1)
    if len(table) == 0:
        raise MeshError(f"{path}: the file has no OFF header, only blank lines and comments")

    line, start, end, _ = (int(x) for x in table[0])
    header = bytes(data[start:end]).split()
    keyword = _KEYWORD.fullmatch(header[0])
    if keyword is None:
        raise MeshError(
            f"{path}:{line}: expected the OFF keyword (OFF, COFF, NOFF, CNOFF, STOFF, ...), "
            f"found {_token(header[0], 0, len(header[0]))}"
        )
    if header[1:2] == [b"BINARY"]:
        raise MeshError(f"{path}:{line}: binary OFF is not supported; write the file as text OFF")
    if keyword.group(4) or keyword.group(5):
        raise MeshError(f"{path}:{line}: {header[0].decode()} (not 3-dimensional OFF) is not supported")
    # The counts follow the keyword on its line, or take the next line with content.
    counts, body = header[1:], 1
    if not counts:
        if len(table) < 2:
            raise MeshError(f"{path}:{line}: the file ends before the vertex and face counts")
        line, start, end, _ = (int(x) for x in table[1])
        counts, body = bytes(data[start:end]).split(), 2
    if len(counts) not in (2, 3):
        raise MeshError(f"{path}:{line}: expected the counts 'vertices faces edges', found {len(counts)} values")
    vertex_count = _count(path, line, counts[0], "vertex")
    face_count = _count(path, line, counts[1], "face")
    found = len(table) - body
    if found != vertex_count + face_count:
        declared = f"the header declares {vertex_count} vertices and {face_count} faces"
        has = f"the file has {found} line{'' if found == 1 else 's'} of data"
        if found < vertex_count + face_count:
            raise MeshError(f"{path}:{line}: the file ends early: {declared}, {has}")
        extra = int(table[body + vertex_count + face_count, 0])
        raise MeshError(f"{path}:{extra}: data after the last face: {declared}, {has}")

    vertex_rows = table[body : body + vertex_count]
    short = np.flatnonzero(vertex_rows[:, 3] < 3)
    if short.size:
        i = int(short[0])
        raise MeshError(
            f"{path}:{vertex_rows[i, 0]}: vertex {i} has {vertex_rows[i, 3]} values, expected at least x y z"
        )
    positions = _positions(path, data, vertex_rows)

    face_rows = table[body + vertex_count :]
    # A face lists at most tokens - 1 indices, so tokens - 3 triangles: room for the worst case.
    triangles = np.zeros((int(np.maximum(face_rows[:, 3] - 3, 0).sum()), 3), np.int64)
    status, row, a, b, written = (int(x) for x in _faces(data, face_rows, vertex_count, triangles))
    if status:
        where = f"{path}:{face_rows[row, 0]}: face {row}"
        if status == _NOT_INT:
            what = "vertex count" if a == face_rows[row, 1] else "vertex index"  # the line's first token: n
            raise MeshError(f"{where}: {_token(data, a, b)} is not an integer {what}")
        if status == _BEYOND_INT64:
            raise MeshError(f"{where}: {_token(data, a, b)} is beyond the 64-bit integer range")
        if status == _FEW_CORNERS:
            raise MeshError(f"{where} has {a} vertices, a face needs at least 3")
        if status == _SHORT_LINE:
            raise MeshError(f"{where} declares {a} vertices but lists {b} values")
        raise MeshError(f"{where} refers to vertex {a}, the file has {vertex_count} vertices")
    faces = triangles if written == len(triangles) else triangles[:written].copy()
    return Mesh(positions=positions, faces=faces)


def _positions(path: Path, data: NDArray[np.uint8], rows: NDArray[np.int64]) -> NDArray[np.float64]:
    """(V, 3) the first three numbers of each vertex row, refused naming the line of a bad token."""
    if len(rows) == 0:
        return np.zeros((0, 3), np.float64)
    out = np.zeros(int((rows[:, 2] - rows[:, 1] + 1).sum()), np.uint8)
    written, bad, s, e = _copy_xyz(data, rows, out)
    if bad >= 0:
        raise MeshError(f"{path}:{rows[bad, 0]}: vertex {bad}: {_token(data, s, e)} is not a number")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Every token passed _is_number, so the parse reads the whole buffer.
        values = np.fromstring(out[:written], dtype=np.float64, sep=" ")  # type: ignore[call-overload]  # any buffer
    assert values.size == 3 * len(rows), (values.size, len(rows))
    return np.asarray(values.reshape(-1, 3))
