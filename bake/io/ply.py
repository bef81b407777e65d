"""A strict reader of PLY meshes (ascii, binary_little_endian, binary_big_endian): path in, Mesh out.

Users feed thousands of unchecked files, so every defect is refused with one line in the file's own
terms: `FILE:LINE: ...` where an ascii line is known, else `FILE: ...` naming the element and its
index or the byte offset. The header is read line by line; a binary element of fixed size (and a
face element whose list counts all equal the first face's, checked) is one structured
`np.frombuffer`, other binary elements are walked row by row by numba. A binary file whose
elements are all of fixed size is read an element at a time, each cast and let go before the
next is read; any other file is read whole. An ascii body is scanned once
by numba (tokens, lines, exact int64 integers); each element's rows are then checked with whole-array
tests, the first bad row explained token by token, and coordinates parsed by numpy's C parser.

It gives what `trimesh.load(path, process=False)` gives on a valid triangle file: vertices and faces
in file order, values of `float` properties rounded to float32 (in ascii files too), the file's
normals (nx, ny, nz) as they are. Differences: polygons are fanned in order ([0, 1, 2], [0, 2, 3],
...), where trimesh splits quads [0, 1, 2], [2, 3, 0]; a file with UVs keeps its unreferenced
vertices and its normals, which trimesh drops when it splits vertices by UV; an index beyond the
vertex count is refused, not left for later.

Measured on the 2-core dev VM, medians of 31 (binary) and 5 (ascii) interleaved reads of the
bumpy torus as trimesh exports it (150k vertices, 300k triangles; uchar counts, int indices):
binary 5.7 MB, 2.6 ms here against 3.2 ms for trimesh.load (2.3 against 2.9 at best; 3.3-3.6
against 3.3-3.4 ms without bake's batch malloc settings, `bake._malloc`), and 5.8 ms for bake's
trimesh path (load, then the Mesh arrays); ascii 11.4 MB, 0.13 s against 0.73 s. Of a binary
read, 1.1 ms is the int32 -> int64 cast of the indices (with their range check), 0.5-0.8 ms
reading the file. numba's cached code loads once per process: 0.03 s where numba has run
already (bake.mesh uses it), 0.3 s in a process where nothing has; 2 s to compile it the first
time after an install.

Sources: Greg Turk, "The PLY Polygon File Format" (1994), as Paul Bourke's site keeps it; the
sized type names (int8 ... float64) from later writers; trimesh 5.2.4's exchange/ply.py for
what the old path gave.
"""

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bake._numba import numba
from bake.errors import MeshError
from bake.io.files import cannot_read
from bake.io.images import from_srgb
from bake.io.tokens import INF, INFINITY, NAN, is_word
from bake.mesh import Mesh

__all__ = ["read_ply"]

# Property types by their PLY names -> numpy codes. int64, uint64 and float16 are not in the
# spec, but trimesh read them, so files that loaded before still load.
_TYPES = {
    "char": "i1",
    "uchar": "u1",
    "short": "i2",
    "ushort": "u2",
    "int": "i4",
    "uint": "u4",
    "float": "f4",
    "double": "f8",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "float32": "f4",
    "float64": "f8",
    "int64": "i8",
    "uint64": "u8",
    "float16": "f2",
}
_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
# Texture coordinate names, in trimesh's order of preference, then texture_s/texture_t.
_UV_NAMES = (("texture_u", "texture_v"), ("u", "v"), ("s", "t"), ("texture_s", "texture_t"))
# trimesh takes vertex_index when a face element has both.
_INDEX_NAMES = ("vertex_index", "vertex_indices")
# Vertex colours, sRGB-encoded as MeshLab and scanners write them (integers scaled by their
# type's largest value, floats as they are); alpha is linear.
_COLOUR_NAMES = (("red", "green", "blue", "alpha"), ("red", "green", "blue"))

# Kinds of ascii tokens, as _classify sorts them.
_INT, _BIG_INT, _FLOAT, _NOT_A_NUMBER = 0, 1, 2, 3
_INT64_MIN = -(2**63)
# Lower-case letters of the words Python's float() reads (any case): nan, inf, infinity.


@dataclass(frozen=True, slots=True)
class _Property:
    name: str
    dtype: str  # numpy code of the value, or of a list's items
    count_dtype: str | None  # numpy code of a list's count; None for a single value
    line: int


@dataclass(frozen=True, slots=True)
class _Element:
    name: str
    count: int
    properties: tuple[_Property, ...]
    line: int

    def prop(self, name: str) -> _Property | None:
        return next((p for p in self.properties if p.name == name), None)

    @property
    def plural(self) -> str:
        return "vertices" if self.name == "vertex" else f"{self.name}s"


@dataclass(frozen=True, slots=True)
class _Header:
    format: str  # one of _FORMATS
    elements: tuple[_Element, ...]
    body: int  # byte offset of the first byte after end_header's newline
    lines: int  # lines of the header, end_header included
    vertex: _Element
    face: _Element
    index: _Property  # the face element's vertex_indices (or vertex_index) list


@dataclass(frozen=True, slots=True)
class _Data:
    """What a body reader hands back: the vertex values bake keeps, and the faces' corners."""

    vectors: dict[str, NDArray[np.float64]]  # (V, k) per group of _groups, by its first name: x, nx, u, ...
    corners: NDArray[np.int64]  # (F, C) vertex indices, checked in range; (sum of counts,) when faces vary
    counts: NDArray[np.int64] | None  # (F,) corners of each face (each >= 3) where they vary, else None


def read_ply(path: Path) -> Mesh:
    """Read a PLY mesh, keeping vertex and face order; polygons are fanned into triangles.

    Returns
    -------
    Mesh
        positions (V, 3) float64 from x, y, z; faces (F, 3) int64; normals (V, 3) float64 from
        nx, ny, nz when the file has all three, as the file holds them (not normalised); uvs
        (V, 2) float64 from texture_u/texture_v, u/v, s/t or texture_s/texture_t. Not
        validated: non-finite coordinates are returned as they are, for `bake.mesh.validate`.

    Raises
    ------
    MeshError
        One line, starting with the path (and the line, in an ascii file where one is known):
        not a PLY file, a malformed or lying header, data that does not match the header,
        a face of fewer than 3 corners, an index outside the vertices.
    """
    path = Path(path)
    try:
        streamed = _read_binary_by_element(path)
        if streamed is not None:
            return streamed
        data = path.read_bytes()
    except OSError as exc:
        raise cannot_read(path, exc) from None
    header = _parse_header(path, data)
    if header.format == "ascii":
        body = _read_ascii(path, data, header)
    else:
        body = _read_binary(path, data, header)
    return _to_mesh(header, body)


def _to_mesh(header: _Header, body: _Data) -> Mesh:
    vectors = body.vectors
    uvs = next((vectors[u] for u, _ in _UV_NAMES if u in vectors), None)
    colors = None
    if "red" in vectors:
        kind = np.dtype(next(p for p in header.vertex.properties if p.name == "red").dtype)
        values = vectors.pop("red")
        if kind.kind in "iu" and np.iinfo(kind).max <= _TABLED:
            top = float(np.iinfo(kind).max)
            with np.errstate(invalid="ignore"):
                table = from_srgb(np.arange(int(top) + 1) / top)
            colors = _tabled_colours(values, table, top)
        else:
            if kind.kind in "iu":
                values = values / float(np.iinfo(kind).max)
            with np.errstate(invalid="ignore"):
                rgb = from_srgb(values[:, :3])
            alpha = np.clip(values[:, 3:4], 0.0, 1.0) if values.shape[1] == 4 else np.ones((len(values), 1))
            colors = np.concatenate([rgb, alpha], axis=1)
        del values
    return Mesh(
        positions=vectors["x"],
        faces=_fan(body.corners, body.counts),
        uvs=uvs,
        normals=vectors.get("nx"),
        colors=colors,
    )


# Colours of integer kinds up to 16 bits are decoded through a table of their every value.
_TABLED = 65535


@numba.njit(nogil=True, cache=True)
def _tabled_colours(values: NDArray[np.float64], table: NDArray[np.float64], top: float) -> NDArray[np.float64]:
    """(N, 4) linear RGBA from (N, 3 or 4) integer sRGB values (as floats) and `table`, each
    value's linear colour (`from_srgb` of value / top); alpha value / top, linear: the bits of
    the numpy expressions, in one array, where they made five temporaries of the colours (a
    10M-face PLY with RGB read in 2.1x the memory of its arrays)."""
    out = np.zeros((values.shape[0], 4), np.float64)
    for i in range(values.shape[0]):
        for k in range(3):
            out[i, k] = table[min(max(int(values[i, k]), 0), table.shape[0] - 1)]
        out[i, 3] = min(max(values[i, 3] / top, 0.0), 1.0) if values.shape[1] == 4 else 1.0
    return out


def _fan(corners: NDArray[np.int64], counts: NDArray[np.int64] | None) -> NDArray[np.int64]:
    """(T, 3) triangles of polygons: [c0, ck, ck+1] for k = 1 .. n-2, face after face.

    `corners` is (F, C) when every face has C corners, else flat with the (F,) `counts`.
    """
    if counts is None:
        c = corners.shape[1]
        if c == 3:
            return corners
        k = np.arange(1, c - 1)
        fans = np.stack([np.repeat(corners[:, :1], c - 2, axis=1), corners[:, k], corners[:, k + 1]], axis=2)
        return fans.reshape(-1, 3)
    starts = np.cumsum(counts) - counts
    triangles = counts - 2
    first = np.repeat(starts, triangles)
    k = _ranks(triangles) + 1
    return np.stack([corners[first], corners[first + k], corners[first + k + 1]], axis=1)


def _ranks(counts: NDArray[np.int64]) -> NDArray[np.int64]:
    """0, 1, .., c-1 for each count c, concatenated."""
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


# -- header ------------------------------------------------------------------------------------


def _parse_header(path: Path, data: bytes) -> _Header:
    if not data:
        raise MeshError(f"{path}: the file is empty")
    newline = data.find(b"\n")
    first = data[: newline if newline >= 0 else len(data)].rstrip()
    # A UTF-8 byte order mark, or PLY in capitals, as some Windows tools write: trimesh read those.
    if first.removeprefix(b"\xef\xbb\xbf").lower() != b"ply":
        raise MeshError(f"{path}: not a PLY file (it starts with {first[:16]!r})")
    if data.find(b"end_header") < 0:
        raise MeshError(f"{path}: the header never ends: the file has no end_header line")
    fmt: str | None = None
    elements: list[_Element] = []
    properties: list[_Property] = []
    pos, number = newline + 1, 1

    def close_element() -> None:
        if elements:
            last = elements[-1]
            elements[-1] = _Element(last.name, last.count, tuple(properties), last.line)

    while True:
        number += 1
        if pos >= len(data):
            raise MeshError(f"{path}:{number - 1}: the file ends inside the header, before end_header")
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        raw, pos = data[pos:end], end + 1
        where = f"{path}:{number}"
        text = _header_text(raw, where)
        words = text.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        keyword = words[0]
        if keyword == "end_header":
            if len(words) != 1:
                raise MeshError(f"{where}: expected 'end_header' alone, found {text.strip()!r}")
            break
        if keyword == "format":
            if fmt is not None:
                raise MeshError(f"{where}: a second format line")
            if len(words) != 3 or words[1] not in _FORMATS:
                raise MeshError(
                    f"{where}: expected 'format ascii|binary_little_endian|binary_big_endian 1.0', "
                    f"found {text.strip()!r}"
                )
            fmt = words[1]
        elif keyword == "element":
            if len(words) != 3:
                raise MeshError(f"{where}: expected 'element NAME COUNT', found {text.strip()!r}")
            name, count = words[1], words[2]
            if not (count.isascii() and count.isdigit()):
                raise MeshError(f"{where}: element {name} has count {count!r}; a count is a whole number, 0 or more")
            if any(e.name == name for e in elements):
                raise MeshError(f"{where}: a second element {name}")
            close_element()
            elements.append(_Element(name, int(count), (), number))
            properties = []
        elif keyword == "property":
            if not elements:
                raise MeshError(f"{where}: a property before any element")
            properties.append(_parse_property(words, text, where, number))
            if sum(p.name == properties[-1].name for p in properties) > 1:
                raise MeshError(f"{where}: element {elements[-1].name} has a second property {properties[-1].name}")
        else:
            raise MeshError(
                f"{where}: expected a header line (comment, obj_info, format, element, property or "
                f"end_header), found {text.strip()[:40]!r}"
            )
    close_element()
    if fmt is None:
        raise MeshError(f"{path}:{number}: end_header before any format line")
    vertex, face, index = _mesh_elements(path, elements)
    return _Header(fmt, tuple(elements), min(pos, len(data)), number, vertex, face, index)


def _header_text(raw: bytes, where: str) -> str:
    """A header line as text; bytes that are not UTF-8, or control bytes, are refused."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MeshError(
            f"{where}: the header holds bytes that are not UTF-8 text ({raw[exc.start : exc.start + 4]!r})"
        ) from None
    control = next((c for c in text if (ord(c) < 32 and c not in "\t\r") or ord(c) == 127), None)
    if control is not None:
        raise MeshError(f"{where}: the header holds a control byte 0x{ord(control):02x}, not text")
    return text


def _parse_property(words: list[str], text: str, where: str, number: int) -> _Property:
    if len(words) == 3 and words[1] != "list":
        return _Property(words[2], _type(words[1], where), None, number)
    if len(words) == 5 and words[1] == "list":
        count = _type(words[2], where)
        if count[0] == "f":
            raise MeshError(f"{where}: list count type {words[2]!r} is not an integer type")
        return _Property(words[4], _type(words[3], where), count, number)
    raise MeshError(
        f"{where}: expected 'property TYPE NAME' or 'property list COUNT_TYPE ITEM_TYPE NAME', found {text.strip()!r}"
    )


def _type(name: str, where: str) -> str:
    if name not in _TYPES:
        raise MeshError(
            f"{where}: unknown property type {name!r} (PLY types: char uchar short ushort int uint float double, "
            "or int8 uint8 int16 uint16 int32 uint32 float32 float64)"
        )
    return _TYPES[name]


def _mesh_elements(path: Path, elements: list[_Element]) -> tuple[_Element, _Element, _Property]:
    """The vertex and face elements and the face's index list, each checked for what bake needs."""
    names = ", ".join(e.name for e in elements) or "none"
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise MeshError(f"{path}: the header declares no vertex element (its elements: {names})")
    held = ", ".join(p.name for p in vertex.properties) or "none"
    for axis in ("x", "y", "z"):
        prop = vertex.prop(axis)
        if prop is None:
            raise MeshError(f"{path}:{vertex.line}: the vertex element has no property {axis} (its properties: {held})")
        if prop.count_dtype is not None:
            raise MeshError(f"{path}:{prop.line}: vertex property {axis} is a list; a coordinate is one value")
    face = next((e for e in elements if e.name == "face"), None)
    if face is None:
        raise MeshError(
            f"{path}: the header declares no face element, so the file holds no mesh (its elements: {names})"
        )
    index = next((p for n in _INDEX_NAMES if (p := face.prop(n)) is not None), None)
    if index is None:
        held = ", ".join(p.name for p in face.properties) or "none"
        raise MeshError(f"{path}:{face.line}: the face element has no vertex_indices list (its properties: {held})")
    if index.count_dtype is None:
        raise MeshError(f"{path}:{index.line}: face property {index.name} is one value, not a list of vertex indices")
    if index.dtype[0] == "f":
        raise MeshError(f"{path}:{index.line}: face property {index.name} holds floats; vertex indices are integers")
    return vertex, face, index


# -- binary ------------------------------------------------------------------------------------


def _read_binary(path: Path, data: bytes, header: _Header) -> _Data:
    endian = "<" if header.format == "binary_little_endian" else ">"
    buffer = np.frombuffer(data, np.uint8)
    pos = header.body
    tables: dict[str, _Table] = {}
    # Structure first, for every element: a header that lies shows as a file of the wrong size,
    # which says more than the garbage its misread rows would hold.
    for element in header.elements:
        table = _binary_element(path, buffer, pos, element, endian)
        tables[element.name] = table
        pos = table.end
    if pos != len(data):
        raise MeshError(
            f"{path}: the file has {len(data) - pos} bytes more than the header declares "
            f"(its elements end at byte offset {pos}, the file at {len(data)})"
        )
    corners, counts = _face_corners(path, header, tables["face"], buffer, endian)
    return _Data(_vertex_vectors(header, tables["vertex"], buffer, endian), corners, counts)


def _vertex_vectors(
    header: _Header, vertex: "_Table", buffer: NDArray[np.uint8], endian: str
) -> dict[str, NDArray[np.float64]]:
    """The vertex values bake keeps (`_groups`), as float64, from the vertex element's table."""
    return {group[0].name: vertex.floats(buffer, group, endian) for group in _groups(header)}


def _face_corners(
    path: Path, header: _Header, face: "_Table", buffer: NDArray[np.uint8], endian: str
) -> tuple[NDArray[np.int64], NDArray[np.int64] | None]:
    """The faces' corners, checked (`_checked_corners`), and each face's count where they vary."""
    counts, items = face.list_items(buffer, header.index, endian)
    return _checked_corners(path, counts, items, header.vertex.count), counts


def _groups(header: _Header) -> list[list[_Property]]:
    """The vertex properties bake keeps, in groups read together: x y z, and nx ny nz and each uv
    pair where the file has the whole group as single values."""
    by_name = {p.name: p for p in header.vertex.properties if p.count_dtype is None}
    runs = [("x", "y", "z"), ("nx", "ny", "nz"), *_UV_NAMES, *_COLOUR_NAMES]
    groups: dict[str, list[_Property]] = {}
    for run in runs:  # the first run that matches a name wins it (RGBA before RGB)
        if run[0] not in groups and all(n in by_name for n in run):
            groups[run[0]] = [by_name[n] for n in run]
    return list(groups.values())


@dataclass(frozen=True, slots=True)
class _Table:
    """Where one binary element's rows lie: a structured array (every row the same layout),
    or the byte offset and list count of every property in every row (rows of varied length)."""

    element: _Element
    end: int  # byte offset after the element's last row
    rows: NDArray[np.void] | None  # (N,) structured, fields p0, p1, ... (and c0, ... for list counts)
    offsets: NDArray[np.int64] | None  # (N, P) byte offset of each property (of a list: of its count)
    counts: NDArray[np.int64] | None  # (N, P) each list's count (0 for single values)

    def values(self, buffer: NDArray[np.uint8], prop: _Property, endian: str) -> NDArray[Any]:
        """(N,) a single-value property."""
        j = self.element.properties.index(prop)
        if self.rows is not None:
            return np.asarray(self.rows[f"p{j}"])
        assert self.offsets is not None
        return _gather(buffer, self.offsets[:, j], endian + prop.dtype)

    def floats(self, buffer: NDArray[np.uint8], props: list[_Property], endian: str) -> NDArray[np.float64]:
        """(N, k) single-value properties as float64; one strided cast when they are evenly spaced
        values of one type in a fixed layout (x y z float, the usual case: 0.2 ms for 150k rows)."""
        n = self.element.count
        if self.rows is not None and n:
            fields = self.rows.dtype.fields
            assert fields is not None
            offsets = [fields[f"p{self.element.properties.index(p)}"][1] for p in props]
            step = np.dtype(props[0].dtype).itemsize
            if len({p.dtype for p in props}) == 1 and offsets == list(
                range(offsets[0], offsets[0] + step * len(props), step)
            ):
                view = np.ndarray(
                    (n, len(props)), endian + props[0].dtype, self.rows, offsets[0], (self.rows.dtype.itemsize, step)
                )
                with np.errstate(all="ignore"):  # a signalling NaN in float32 would warn as it is cast
                    return view.astype(np.float64)
        out = np.zeros((n, len(props)), np.float64)
        with np.errstate(all="ignore"):
            for k, prop in enumerate(props):
                out[:, k] = self.values(buffer, prop, endian)
        return out

    def list_items(
        self, buffer: NDArray[np.uint8], prop: _Property, endian: str
    ) -> tuple[NDArray[np.int64] | None, NDArray[Any]]:
        """The items of a list property in row order: (None, (N, C)) when every row has C items,
        else ((N,) counts, (sum of counts,) items)."""
        j = self.element.properties.index(prop)
        if self.rows is not None:
            return None, np.asarray(self.rows[f"p{j}"])
        assert self.offsets is not None and self.counts is not None and prop.count_dtype is not None
        if self.element.count == 0:
            return None, np.zeros((0, 3), np.int64)
        counts = self.counts[:, j]
        size = np.dtype(prop.dtype).itemsize
        first = self.offsets[:, j] + np.dtype(prop.count_dtype).itemsize
        return counts, _gather(buffer, np.repeat(first, counts) + _ranks(counts) * size, endian + prop.dtype)


def _gather(buffer: NDArray[np.uint8], offsets: NDArray[np.int64], dtype: str) -> NDArray[Any]:
    """(M,) values of `dtype` at byte offsets (not aligned, not evenly spaced)."""
    size = np.dtype(dtype).itemsize
    raw = buffer[offsets[:, None] + np.arange(size)]
    return raw.view(dtype).reshape(-1)


def _binary_element(path: Path, buffer: NDArray[np.uint8], start: int, element: _Element, endian: str) -> _Table:
    n = element.count
    props = element.properties
    if n == 0 or not props:
        empty = np.zeros((0, len(props)), np.int64)
        return _Table(element, start, None, empty, empty)
    # A row is at least its single values and list counts: a count past what the file can hold
    # is refused before any per-row memory is allocated for it.
    least = sum(np.dtype(p.dtype if p.count_dtype is None else p.count_dtype).itemsize for p in props)
    if start + n * least > len(buffer):
        varied = any(p.count_dtype is not None for p in props)
        row = f"{element.name} {(len(buffer) - start) // least}" if not varied else f"the {element.name} element"
        raise MeshError(
            f"{path}: the file ends inside {row}: the header declares {n} {element.plural} of "
            f"{'at least ' if varied else ''}{least} bytes each from byte offset {start}, and the file has "
            f"{len(buffer)} bytes"
        )
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    first_counts: list[int] = []
    pos = start
    # The first row's list counts fix a layout; when every row has those counts (checked below),
    # the whole element is one structured array, as in the common all-triangle face element.
    for j, prop in enumerate(props):
        if prop.count_dtype is None:
            fields.append((f"p{j}", endian + prop.dtype))
            pos += np.dtype(prop.dtype).itemsize
            continue
        size = np.dtype(prop.count_dtype).itemsize
        if pos + size > len(buffer):
            return _walk(path, buffer, start, element, endian)
        count = int(np.frombuffer(buffer, endian + prop.count_dtype, 1, offset=pos)[0])
        if count < 0 or pos + size + count * np.dtype(prop.dtype).itemsize > len(buffer):
            return _walk(path, buffer, start, element, endian)  # which says where the file went wrong
        fields += [(f"c{j}", endian + prop.count_dtype), (f"p{j}", endian + prop.dtype, (count,))]
        first_counts.append(count)
        pos += size + count * np.dtype(prop.dtype).itemsize
    layout = np.dtype(fields)
    if start + n * layout.itemsize > len(buffer):
        return _walk(path, buffer, start, element, endian)
    rows = np.frombuffer(buffer, layout, n, offset=start)
    lists = [j for j, p in enumerate(props) if p.count_dtype is not None]
    if all((rows[f"c{j}"] == c).all() for j, c in zip(lists, first_counts, strict=True)):
        return _Table(element, start + n * layout.itemsize, rows, None, None)
    return _walk(path, buffer, start, element, endian)


def _walk(path: Path, buffer: NDArray[np.uint8], start: int, element: _Element, endian: str) -> _Table:
    """The slow path: rows of varied length, walked one by one (numba)."""
    props = element.properties
    sizes = np.array([np.dtype(p.dtype).itemsize for p in props], np.int64)
    count_sizes = np.array([0 if p.count_dtype is None else np.dtype(p.count_dtype).itemsize for p in props], np.int64)
    signed = np.array([p.count_dtype is not None and p.count_dtype[0] == "i" for p in props], np.bool_)
    offsets = np.zeros((element.count, len(props)), np.int64)
    counts = np.zeros((element.count, len(props)), np.int64)
    end, row, j, status = _walk_rows(buffer, start, sizes, count_sizes, signed, endian == ">", offsets, counts)
    if status == 1:
        raise MeshError(
            f"{path}: the file ends inside {element.name} {row}: the header declares {element.count} "
            f"{element.plural} from byte offset {start}, and the file has {len(buffer)} bytes"
        )
    if status == 2:
        prop = props[j]
        assert prop.count_dtype is not None
        value = int(np.frombuffer(buffer, endian + prop.count_dtype, 1, offset=int(offsets[row, j]))[0])
        raise MeshError(
            f"{path}: {element.name} {row}: the {prop.name} list count is {value} (byte offset {int(offsets[row, j])})"
        )
    return _Table(element, int(end), None, offsets, counts)


@numba.njit(cache=True)
def _walk_rows(
    buffer: NDArray[np.uint8],
    pos: int,
    sizes: NDArray[np.int64],
    count_sizes: NDArray[np.int64],
    signed: NDArray[np.bool_],
    big: bool,
    offsets: NDArray[np.int64],
    counts: NDArray[np.int64],
) -> tuple[int, int, int, int]:
    """Fill each row's property offsets and list counts; (end, row, property, status).

    status 0: done, end is the offset after the last row; 1: the buffer ends inside `row`;
    2: a negative list count (or an unsigned 64-bit count past 2**63) at (row, property).
    """
    n = buffer.shape[0]
    for row in range(offsets.shape[0]):
        for j in range(sizes.shape[0]):
            offsets[row, j] = pos
            cs = count_sizes[j]
            if cs == 0:
                pos += sizes[j]
                if pos > n:
                    return pos, row, j, 1
                continue
            if pos + cs > n:
                return pos, row, j, 1
            value = np.int64(0)
            for b in range(cs):
                byte = np.int64(buffer[pos + (b if big else cs - 1 - b)])
                value = value * 256 + byte
            if signed[j] and cs < 8 and value >= np.int64(1) << (8 * cs - 1):
                value -= np.int64(1) << (8 * cs)
            if value < 0:
                return pos, row, j, 2
            # Compared before multiplying, so a count near 2**63 cannot wrap the offset.
            if value > (n - pos - cs) // sizes[j]:
                return pos, row, j, 1
            counts[row, j] = value
            pos += cs + value * sizes[j]
    return pos, -1, -1, 0


# A binary header is looked for in this many bytes at the start of the file.
_HEAD_BYTES = 1 << 16


def _read_binary_by_element(path: Path) -> Mesh | None:
    """A well-formed binary PLY whose elements all have rows of one size, read an element at a
    time (each cast as soon as it is read, then let go) rather than whole: a 10M-face scan's
    peak falls from its file and its arrays (1.56x the arrays) to its largest element and its
    arrays. None for any other file, or anything wrong with this one: `read_ply` then reads
    it whole, and says what is wrong in the file's own offsets."""
    with open(path, "rb") as file:
        size = os.fstat(file.fileno()).st_size
        head = file.read(_HEAD_BYTES)
        end = head.find(b"end_header")
        if end < 0 or head.find(b"\n", end) < 0:
            return None  # a header past _HEAD_BYTES, or none
        try:
            header = _parse_header(path, head)
        except MeshError:
            return None
        if header.format == "ascii":
            return None
        endian = "<" if header.format == "binary_little_endian" else ">"
        file.seek(header.body)
        pos = header.body
        vectors: dict[str, NDArray[np.float64]] = {}
        corners: NDArray[np.int64] | None = None
        for element in header.elements:
            rows = _fixed_rows(file, element, endian, size)
            if rows is None:
                return None
            block, table = rows
            pos += len(block)
            try:
                if element is header.vertex:
                    vectors = _vertex_vectors(header, table, block, endian)
                elif element is header.face:
                    corners = _face_corners(path, header, table, block, endian)[0]
            except MeshError:
                return None
            del rows, block, table  # the element's bytes, let go before the next element's are read
        if pos != size or corners is None:
            return None
    return _to_mesh(header, _Data(vectors, corners, None))


def _fixed_rows(file: Any, element: _Element, endian: str, size: int) -> tuple[NDArray[np.uint8], _Table] | None:
    """The element's rows read from the file where they are, when every row has the layout of
    the first (its list counts) and they fit in its `size` bytes: their bytes and table; None
    otherwise."""
    start = file.tell()
    offset = 0  # bytes of a row
    for prop in element.properties if element.count else ():
        if prop.count_dtype is None:
            offset += np.dtype(prop.dtype).itemsize
            continue
        width = np.dtype(prop.count_dtype).itemsize
        file.seek(start + offset)
        raw = file.read(width)
        count = int(np.frombuffer(raw, endian + prop.count_dtype)[0]) if len(raw) == width else -1
        if count < 0:
            return None
        offset += width + count * np.dtype(prop.dtype).itemsize
    file.seek(start)
    if start + element.count * offset > size:
        return None  # a header that lies: no memory for rows the file cannot hold
    # Read as bytes, as `read_ply` reads a whole file: numpy asks for huge pages on an array this
    # large, and their first touch made the read twice as slow here.
    block = np.frombuffer(file.read(element.count * offset), np.uint8)
    if len(block) != element.count * offset:
        return None
    try:
        table = _binary_element(Path(file.name), block, 0, element, endian)
    except MeshError:
        return None
    fixed = element.count == 0 or (table.rows is not None and table.end == len(block))
    return (block, table) if fixed else None


def _checked_corners(
    path: Path, counts: NDArray[np.int64] | None, items: NDArray[Any], vertices: int
) -> NDArray[np.int64]:
    """int64 corners shaped as `items` ((F, C), or flat with `counts`); the first face, in file
    order, with fewer than 3 corners or an index outside the vertices is refused."""
    rows = items if items.ndim == 2 else items[:, None]
    if items.dtype.isnative and not (items.dtype.kind == "u" and items.dtype.itemsize == 8):
        # One pass casts and checks: 1.1 ms for 300k triangles, where astype and then a check take 1.6.
        # The zero fill costs 0.4 ms more (a tie with trimesh's read instead of a lead): np.empty
        # stays banned, so no buffer is ever read unwritten.
        corners = np.zeros(rows.shape, np.int64)
        outside = int(_cast_checked(rows, vertices, corners))
    else:
        # Compared in the file's own type, so an index past 2**63 is reported as the file holds it.
        wrong = np.flatnonzero((items.reshape(-1) < 0) | (items.reshape(-1) >= vertices))
        outside = int(wrong[0]) if wrong.size else -1
        corners = np.where((items >= 0) & (items < vertices), items, 0).astype(np.int64).reshape(rows.shape)
    faces = items.shape[0] if counts is None else counts.size
    if counts is None:
        few = 0 if faces and items.shape[1] < 3 else faces
        face = outside // items.shape[1] if outside >= 0 else faces
    else:
        few = int(np.argmax(counts < 3)) if faces and counts.min() < 3 else faces
        face = int(np.searchsorted(np.cumsum(counts), outside, side="right")) if outside >= 0 else faces
    if few < faces and few <= face:
        corner_count = items.shape[1] if counts is None else int(counts[few])
        raise MeshError(f"{path}: face {few} has {corner_count} corners; a face needs at least 3")
    if face < faces:
        raise MeshError(
            f"{path}: face {face} refers to vertex {int(items.reshape(-1)[outside])}, the file has {vertices} vertices"
        )
    return corners.reshape(items.shape)


@numba.njit(cache=True)
def _cast_checked(items: NDArray[Any], vertices: int, out: NDArray[np.int64]) -> int:
    """Copy (M, C) integers into int64 `out`; the flat index of the first outside [0, vertices), or -1."""
    first = -1
    c = items.shape[1]
    for i in range(items.shape[0]):
        for j in range(c):
            v = np.int64(items[i, j])
            out[i, j] = v
            if first < 0 and (v < 0 or v >= vertices):
                first = i * c + j
    return first


# -- ascii -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Text:
    """An ascii body scanned: its tokens, and its lines that hold any (blank lines are skipped)."""

    body: NDArray[np.uint8]
    kinds: NDArray[np.int8]  # (T,) _INT, _BIG_INT, _FLOAT or _NOT_A_NUMBER
    ints: NDArray[np.int64]  # (T,) the value of each _INT token, else 0
    line_number: NDArray[np.int64]  # (L,) 1-based line in the file
    starts: NDArray[np.int64]  # (L,) byte offsets in body
    ends: NDArray[np.int64]  # (L,) byte offset of each line's newline (or the body's end)
    first: NDArray[np.int64]  # (L + 1,) index of each line's first token, and T
    has_nan: NDArray[np.bool_]  # (L,) the line holds a token that is not a number


def _scan(body: NDArray[np.uint8], header_lines: int) -> _Text:
    tokens, lines = _count_text(body)
    kinds = np.zeros(tokens, np.int8)
    ints = np.zeros(tokens, np.int64)
    line_number = np.zeros(lines, np.int64)
    starts = np.zeros(lines, np.int64)
    ends = np.zeros(lines, np.int64)
    first = np.zeros(lines + 1, np.int64)
    has_nan = np.zeros(lines, np.bool_)
    _scan_text(body, kinds, ints, line_number, starts, ends, first, has_nan)
    return _Text(body, kinds, ints, line_number + header_lines + 1, starts, ends, first, has_nan)


@numba.njit(cache=True)
def _is_blank(c: int) -> bool:
    # The bytes Python's bytes.split() splits at, less the newline, which ends a line.
    return c == 32 or c == 9 or c == 13 or c == 11 or c == 12


@numba.njit(cache=True)
def _count_text(body: NDArray[np.uint8]) -> tuple[int, int]:
    """(tokens, lines that hold a token): what _scan_text needs room for."""
    n = body.shape[0]
    tokens = 0
    lines = 0
    i = 0
    while i < n:
        held = False
        while i < n and body[i] != 10:
            if _is_blank(body[i]):
                i += 1
                continue
            tokens += 1
            held = True
            while i < n and body[i] != 10 and not _is_blank(body[i]):
                i += 1
        if held:
            lines += 1
        i += 1
    return tokens, lines


@numba.njit(cache=True)
def _scan_text(
    body: NDArray[np.uint8],
    kinds: NDArray[np.int8],
    ints: NDArray[np.int64],
    line_number: NDArray[np.int64],
    starts: NDArray[np.int64],
    ends: NDArray[np.int64],
    first: NDArray[np.int64],
    has_nan: NDArray[np.bool_],
) -> None:
    """Classify every token (and parse integers exactly); note the span of each line holding tokens."""
    n = body.shape[0]
    t = 0
    line = 0
    raw_line = 0
    i = 0
    while i < n:
        start = i
        held = False
        while i < n and body[i] != 10:
            if _is_blank(body[i]):
                i += 1
                continue
            if not held:
                held = True
                line_number[line] = raw_line
                starts[line] = start
                first[line] = t
            s = i
            while i < n and body[i] != 10 and not _is_blank(body[i]):
                i += 1
            kinds[t], ints[t] = _classify(body, s, i)
            if kinds[t] == _NOT_A_NUMBER:
                has_nan[line] = True
            t += 1
        if held:
            ends[line] = i
            line += 1
        raw_line += 1
        i += 1
    first[line] = t


@numba.njit(cache=True)
def _classify(body: NDArray[np.uint8], s: int, e: int) -> tuple[int, int]:
    """(kind, value) of the token body[s:e]: an integer [+-]digits (exact, or _BIG_INT past int64),
    a float as Python's float() reads it (no underscores), or not a number."""
    i = s
    negative = False
    if body[i] == 43 or body[i] == 45:  # + -
        negative = body[i] == 45
        i += 1
    if i == e:
        return _NOT_A_NUMBER, 0
    if is_word(body, i, e, NAN) or is_word(body, i, e, INF) or is_word(body, i, e, INFINITY):
        return _FLOAT, 0
    # Accumulate negatively: -2**63 fits in int64, 2**63 does not.
    value = 0
    digits = 0
    big = False
    while i < e and 48 <= body[i] <= 57:
        d = int(body[i]) - 48
        if value < -922337203685477580 or (value == -922337203685477580 and d > 8):
            big = True
        else:
            value = value * 10 - d
        digits += 1
        i += 1
    if i == e:
        if big or (not negative and value == _INT64_MIN):
            return _BIG_INT, 0
        return _INT, value if negative else -value
    fraction = 0
    if body[i] == 46:  # .
        i += 1
        while i < e and 48 <= body[i] <= 57:
            fraction += 1
            i += 1
    if digits + fraction == 0:
        return _NOT_A_NUMBER, 0
    if i < e and body[i] | 32 == 101:  # e
        i += 1
        if i < e and (body[i] == 43 or body[i] == 45):
            i += 1
        exponent = 0
        while i < e and 48 <= body[i] <= 57:
            exponent += 1
            i += 1
        if exponent == 0:
            return _NOT_A_NUMBER, 0
    return (_FLOAT, 0) if i == e else (_NOT_A_NUMBER, 0)


def _read_ascii(path: Path, data: bytes, header: _Header) -> _Data:
    text = _scan(np.frombuffer(data, np.uint8, offset=header.body), header.lines)
    lines = text.starts.size
    line = 0
    vectors: dict[str, NDArray[np.float64]] = {}
    counts: NDArray[np.int64] | None = None
    corners = np.zeros((0, 3), np.int64)
    for element in header.elements:
        if not element.properties:
            continue  # rows of no values take no lines
        n = element.count
        if line + n > lines:
            last = int(text.line_number[-1]) if lines else header.lines
            raise MeshError(
                f"{path}:{last}: the file ends after {lines - line} of the {n} {element.plural} the header declares"
            )
        at = _ascii_rows(path, text, element, line, header)
        if element is header.vertex:
            vectors = _ascii_vectors(text, element, line, at, header)
        elif element is header.face:
            count_at, counts = at[header.index.name]
            tokens = _list_tokens(count_at, counts)
            corners = text.ints[tokens] if n else np.zeros((0, 3), np.int64)
            if corners.ndim == 2:
                counts = None
        line += n
    if line < lines:
        extra = bytes(text.body[text.starts[line] : text.ends[line]]).strip()
        raise MeshError(
            f"{path}:{int(text.line_number[line])}: data after the last element the header declares: {_shown(extra)}"
        )
    return _Data(vectors, corners, counts)


def _list_tokens(count_at: NDArray[np.int64], counts: NDArray[np.int64]) -> NDArray[np.int64]:
    """Token indices of each row's list items: (N, C) when every row has C, else flat in row order."""
    if counts.size and (counts == counts[0]).all():
        return count_at[:, None] + 1 + np.arange(counts[0])
    return np.repeat(count_at + 1, counts) + _ranks(counts)


def _ascii_rows(
    path: Path, text: _Text, element: _Element, line: int, header: _Header
) -> dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Token index of each property in each row (of a list: of its count, with the counts).

    Every row is checked at once; the first bad one is explained by `_explain_row`.
    """
    n = element.count
    first = text.first[line : line + n]
    end = text.first[line + 1 : line + n + 1]
    bad = text.has_nan[line : line + n].copy()
    pos = first.copy()
    at: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
    zero = np.zeros(n, np.int64)
    for prop in element.properties:
        inside = pos < end
        bad |= ~inside
        # Rows already bad keep a valid token index (their first) so the gathers stay in range.
        where = np.where(inside, pos, first)
        if prop.count_dtype is None:
            at[prop.name] = (where, zero)
            pos = pos + 1
            continue
        count = text.ints[where]
        fits = inside & (text.kinds[where] == _INT) & (count >= 0) & (count <= end - pos - 1)
        bad |= ~fits
        count = np.where(fits, count, 0)
        at[prop.name] = (where, count)
        pos = pos + 1 + count
    bad |= pos != end
    if element is header.face and n:
        count_at, count = at[header.index.name]
        bad |= count < 3
        tokens = _list_tokens(count_at, count)
        values = text.ints[tokens]
        wrong = (text.kinds[tokens] != _INT) | (values < 0) | (values >= header.vertex.count)
        if tokens.ndim == 2:
            bad |= wrong.any(axis=1)
        else:
            so_far = np.concatenate([[0], np.cumsum(wrong)])
            ends = np.cumsum(count)
            bad |= so_far[ends] > so_far[ends - count]
    if bad.any():
        row = int(np.argmax(bad))
        raise MeshError(_explain_row(path, text, element, line + row, row, header))
    return at


def _explain_row(path: Path, text: _Text, element: _Element, line: int, row: int, header: _Header) -> str:
    """The message for the first defect of one ascii row, token by token."""
    where = f"{path}:{int(text.line_number[line])}: {element.name} {row}"
    tokens = bytes(text.body[text.starts[line] : text.ends[line]]).split()
    props = element.properties
    if all(p.count_dtype is None for p in props) and len(tokens) != len(props):
        names = " ".join(p.name for p in props)
        return f"{where} has {len(tokens)} values, the header declares {len(props)} ({names})"
    i = 0
    for prop in props:
        if i >= len(tokens):
            return f"{where} ends before its property {prop.name} (the line holds {len(tokens)} values)"
        kind, value = _token(tokens[i])
        if prop.count_dtype is None:
            if kind == _NOT_A_NUMBER:
                return f"{where}: {prop.name} {_shown(tokens[i])} is not a number"
            i += 1
            continue
        if kind == _BIG_INT and tokens[i][:1] != b"-":
            kind, value = _INT, int(tokens[i])  # past int64, so past the line's end too
        if kind != _INT or value < 0:
            return f"{where}: the {prop.name} list count {_shown(tokens[i])} is not a whole number, 0 or more"
        left = len(tokens) - i - 1
        if value > left or (prop is props[-1] and value != left):
            return f"{where}: the {prop.name} list count is {value}, but the line holds {left} values after it"
        items = tokens[i + 1 : i + 1 + value]
        if element is header.face and prop is header.index:
            if value < 3:
                return f"{where} has {value} corners; a face needs at least 3"
            for token in items:
                kind, index = _token(token)
                if kind == _BIG_INT:
                    return f"{where}: vertex index {token.decode()} is beyond the 64-bit integer range"
                if kind != _INT:
                    return f"{where}: vertex index {_shown(token)} is not a whole number"
                if not 0 <= index < header.vertex.count:
                    return (
                        f"{path}:{int(text.line_number[line])}: face {row} refers to vertex {index}, "
                        f"the file has {header.vertex.count} vertices"
                    )
        for token in items:
            if _token(token)[0] == _NOT_A_NUMBER:
                return f"{where}: {prop.name} value {_shown(token)} is not a number"
        i += 1 + value
    if i < len(tokens):
        return f"{where} holds {len(tokens)} values, {len(tokens) - i} more than its properties take"
    raise AssertionError(f"{where}: flagged as bad, but no defect found")


def _token(token: bytes) -> tuple[int, int]:
    kind, value = _classify(np.frombuffer(token, np.uint8), 0, len(token))
    return int(kind), int(value)


def _shown(token: bytes) -> str:
    """A token quoted for a message: as text where it is UTF-8, else as the bytes it is."""
    token = token[:40]
    try:
        return repr(token.decode("utf-8"))
    except UnicodeDecodeError:
        return repr(token)


def _ascii_vectors(
    text: _Text,
    element: _Element,
    line: int,
    at: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]],
    header: _Header,
) -> dict[str, NDArray[np.float64]]:
    """(V, k) float64 per group of `_groups`; `float` properties rounded to float32, as trimesh does."""
    n = element.count
    values = np.zeros(0, np.float64)
    first = int(text.first[line])
    if n:
        # Every token of these lines is a number (checked), so numpy's C parser reads them all.
        span = text.body[text.starts[line] : text.ends[line + n - 1]]
        values = _floats(span, int(text.first[line + n]) - first)
    vectors = {}
    for group in _groups(header):
        block = np.zeros((n, len(group)), np.float64)
        for k, prop in enumerate(group):
            column = values[at[prop.name][0] - first]
            with np.errstate(all="ignore"):  # 1e300 in a `float` property is inf, as trimesh gives
                block[:, k] = column.astype(prop.dtype) if prop.dtype[0] == "f" else column
        vectors[group[0].name] = block
    return vectors


def _floats(span: NDArray[np.uint8], count: int) -> NDArray[np.float64]:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            values = np.fromstring(span, dtype=np.float64, sep=" ")  # type: ignore[call-overload]  # any buffer
        except (ValueError, DeprecationWarning):
            values = np.zeros(0)
    if values.size == count:
        return values
    # numpy and _classify disagree on some token: Python's float reads the same grammar exactly.
    return np.array([float(t) for t in bytes(span).split()], np.float64)
