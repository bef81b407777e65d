"""The PLY reader: valid files equal what trimesh gives, and every defect is one line in the file's terms."""

import struct
import time

import numpy as np
import pytest
import trimesh
from conftest import shared_mesh

from bake.errors import MeshError
from bake.io.ply import read_ply
from fixtures import shapes

# A property is (name, type) or (name, ("list", count type, item type)); a row holds one value
# per property, a list for a list property.
Property = tuple[str, str | tuple[str, str, str]]
Element = tuple[str, list[Property], list[tuple]]

_PACK = {"char": "b", "uchar": "B", "short": "h", "ushort": "H", "int": "i", "uint": "I", "float": "f"}
_PACK |= {"double": "d", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i", "uint32": "I"}
_PACK |= {"float32": "f", "float64": "d"}

XYZ: list[Property] = [("x", "float"), ("y", "float"), ("z", "float")]
INDICES: list[Property] = [("vertex_indices", ("list", "uchar", "int"))]
SQUARE = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 0.0)]
TWO_TRIANGLES = [([0, 1, 2],), ([0, 2, 3],)]


def ply_bytes(fmt: str, elements: list[Element], *, newline: str = "\n") -> bytes:
    """A PLY file: the header for `elements`, then their rows in `fmt` (ascii or binary_*_endian)."""
    lines = ["ply", f"format {fmt} 1.0", "comment written by tests/test_ply.py", "obj_info a test file"]
    for name, props, rows in elements:
        lines.append(f"element {name} {len(rows)}")
        for prop, kind in props:
            lines.append(
                f"property {kind} {prop}" if isinstance(kind, str) else f"property list {kind[1]} {kind[2]} {prop}"
            )
    lines.append("end_header")
    header = (newline.join(lines) + newline).encode()
    if fmt == "ascii":
        body = [" ".join(_ascii(v) for v in _flat(props, row)) for _, props, rows in elements for row in rows]
        return header + "".join(line + newline for line in body).encode()
    endian = "<" if fmt == "binary_little_endian" else ">"
    out = [header]
    for _, props, rows in elements:
        for row in rows:
            for (_, kind), value in zip(props, row, strict=True):
                if isinstance(kind, str):
                    out.append(struct.pack(endian + _PACK[kind], value))
                else:
                    out.append(struct.pack(f"{endian}{_PACK[kind[1]]}{len(value)}{_PACK[kind[2]]}", len(value), *value))
    return b"".join(out)


def _flat(props: list[Property], row: tuple) -> list:
    values = []
    for (_, kind), value in zip(props, row, strict=True):
        values += [value] if isinstance(kind, str) else [len(value), *value]
    return values


def _ascii(value: object) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def write(tmp_path, data: bytes, name: str = "m.ply"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def square(fmt: str = "ascii", faces: list[tuple] | None = None, vertices: list[tuple] | None = None) -> bytes:
    return ply_bytes(fmt, [("vertex", XYZ, vertices or SQUARE), ("face", INDICES, faces or TWO_TRIANGLES)])


def line_of(path, text: bytes) -> int:
    """1-based number of the first line of the file at `path` that holds `text`."""
    lines = path.read_bytes().split(b"\n")
    return next(i for i, line in enumerate(lines, 1) if text in line)


def refused(path, match: str, *, at: bytes | None = None) -> str:
    """The message read_ply gives `path`: one line, starting with the path (and with the number of
    the line that holds `at`), holding `match`."""
    with pytest.raises(MeshError) as info:
        read_ply(path)
    message = str(info.value)
    print(message)
    assert "\n" not in message, message
    assert message.startswith(f"{path}:" if at is None else f"{path}:{line_of(path, at)}: "), message
    assert match in message, message
    # numpy's words would mean a numpy error leaked through instead of the file's terms.
    assert not any(w in message for w in ("dtype", "buffer", "broadcast", "ndarray", "could not convert")), message
    return message


def assert_equals_trimesh(path, *, normals: bool, uvs: bool) -> None:
    mesh = read_ply(path)
    tm = trimesh.load(path, process=False)
    assert isinstance(tm, trimesh.Trimesh)
    assert np.array_equal(mesh.positions, tm.vertices)
    assert np.array_equal(mesh.faces, tm.faces)
    assert mesh.positions.dtype == np.float64 and mesh.faces.dtype == np.int64
    if normals and not uvs:  # trimesh drops a file's normals when it splits vertices by UV
        assert mesh.normals is not None
        assert np.array_equal(mesh.normals, tm.vertex_normals)
    assert (mesh.normals is not None) == normals
    if uvs:
        assert mesh.uvs is not None
        # trimesh merges UVs closer than 1e-8 before it splits vertices by them.
        assert np.allclose(mesh.uvs, tm.visual.uv, rtol=0, atol=1e-8)
    else:
        assert mesh.uvs is None


# -- valid files ---------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_trimesh_export_of_the_torus_reads_as_trimesh_reads_it(tmp_path, encoding):
    torus = shapes.bumpy_torus(faces=2000)
    path = tmp_path / f"torus_{encoding}.ply"
    trimesh.Trimesh(torus.positions, torus.faces, process=False).export(path, encoding=encoding)
    assert_equals_trimesh(path, normals=False, uvs=False)
    mesh = read_ply(path)
    assert np.array_equal(mesh.faces, torus.faces)
    # trimesh writes float32 coordinates, in ascii with 8 decimals.
    assert np.allclose(mesh.positions, torus.positions, rtol=0, atol=1e-6)


COLOURS: list[Property] = [("red", "uchar"), ("green", "uchar"), ("blue", "uchar")]
NORMALS: list[Property] = [("nx", "float"), ("ny", "float"), ("nz", "float")]


def rich_vertices(props: list[Property], seed: int) -> list[tuple]:
    """One row per square corner for `props`: its x and y, unit normals, uchar colours, other values in [0, 1)."""
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(4, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    rows = []
    for i, (x, y, _) in enumerate(SQUARE):
        row: list[float | int] = []
        for name, kind in props:
            if name in ("x", "y"):
                row.append(x if name == "x" else y)
            elif name in ("nx", "ny", "nz"):
                row.append(float(normals[i, "xyz".index(name[1])]))
            elif kind == "uchar":
                row.append(int(rng.integers(0, 256)))
            else:
                row.append(float(rng.uniform(0, 1)))
        rows.append(tuple(row))
    return rows


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("normals", [False, True])
@pytest.mark.parametrize("uv_names", [None, ("u", "v"), ("s", "t"), ("texture_u", "texture_v")])
@pytest.mark.parametrize("coordinate", ["float", "double"])
def test_hand_written_files_read_as_trimesh_reads_them(tmp_path, fmt, normals, uv_names, coordinate):
    props: list[Property] = [("x", coordinate), ("y", coordinate), ("z", coordinate)]
    props += (NORMALS if normals else []) + COLOURS + [("quality", "float")]
    props += [(uv_names[0], "float"), (uv_names[1], "float")] if uv_names else []
    rows = rich_vertices(props, seed=len(props))
    # A face property after the index list, and an edge element after the faces (trimesh refuses
    # an edge element with a list property: that case is tested without trimesh below).
    faces: Element = ("face", [*INDICES, ("flags", "int")], [([0, 1, 2], 7), ([0, 2, 3], 9)])
    edges: Element = ("edge", [("vertex1", "int"), ("vertex2", "int")], [(0, 1), (1, 2)])
    path = write(tmp_path, ply_bytes(fmt, [("vertex", props, rows), faces, edges]))
    assert_equals_trimesh(path, normals=normals, uvs=uv_names is not None)
    mesh = read_ply(path)
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    if uv_names:  # float32 in the file
        assert mesh.uvs is not None and np.allclose(mesh.uvs, [r[-2:] for r in rows], rtol=0, atol=1e-7)
    if normals:
        assert mesh.normals is not None and np.allclose(mesh.normals, [r[3:6] for r in rows], rtol=0, atol=1e-7)


def test_texture_s_t_are_uvs_too(tmp_path):
    props = XYZ + [("texture_s", "float"), ("texture_t", "float")]
    rows = [(*p, 0.25 * i, 0.5) for i, p in enumerate(SQUARE)]
    mesh = read_ply(write(tmp_path, ply_bytes("ascii", [("vertex", props, rows), ("face", INDICES, TWO_TRIANGLES)])))
    assert mesh.uvs is not None and mesh.uvs.tolist() == [[0.0, 0.5], [0.25, 0.5], [0.5, 0.5], [0.75, 0.5]]


def test_uvs_keep_unreferenced_vertices_and_normals(tmp_path):
    # trimesh splits vertices by UV, which drops vertex 4 and the file's normals; bake keeps both
    # (mesh.clean drops unreferenced vertices later, and validate checks the normals).
    props = XYZ + NORMALS + [("u", "float"), ("v", "float")]
    rows = [(*p, 0.0, 0.0, 1.0, 0.25 * i, 0.5) for i, p in enumerate([*SQUARE, (5.0, 5.0, 5.0)])]
    path = write(
        tmp_path, ply_bytes("binary_little_endian", [("vertex", props, rows), ("face", INDICES, TWO_TRIANGLES)])
    )
    mesh = read_ply(path)
    assert mesh.positions.shape == (5, 3) and mesh.uvs is not None and mesh.uvs[4].tolist() == [1.0, 0.5]
    assert mesh.normals is not None and mesh.normals.tolist() == [[0.0, 0.0, 1.0]] * 5
    tm = trimesh.load(path, process=False)
    assert np.array_equal(tm.vertices, mesh.positions[:4]) and np.array_equal(tm.visual.uv, mesh.uvs[:4])


def test_ascii_float_properties_round_to_float32_as_trimesh_does(tmp_path):
    rows = [(0.1, 0.2, 0.3), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
    path = write(tmp_path, square(vertices=rows))
    assert_equals_trimesh(path, normals=False, uvs=False)
    assert read_ply(path).positions[0, 0] == float(np.float32(0.1))


def test_crlf_line_endings(tmp_path):
    for fmt in ("ascii", "binary_little_endian"):
        path = write(
            tmp_path, ply_bytes(fmt, [("vertex", XYZ, SQUARE), ("face", INDICES, TWO_TRIANGLES)], newline="\r\n")
        )
        mesh = read_ply(path)
        assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]] and mesh.positions.tolist() == [list(p) for p in SQUARE]


def test_vertex_index_is_a_name_for_the_face_list(tmp_path):
    props: list[Property] = [("vertex_index", ("list", "uint8", "uint32"))]
    for fmt in ("ascii", "binary_big_endian"):
        path = write(tmp_path, ply_bytes(fmt, [("vertex", XYZ, SQUARE), ("face", props, TWO_TRIANGLES)]))
        assert_equals_trimesh(path, normals=False, uvs=False)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_polygons_are_fanned_in_order(tmp_path, fmt):
    pentagon = [(np.cos(a), np.sin(a), 0.0) for a in np.linspace(0, 2 * np.pi, 5, endpoint=False)]
    vertices = [tuple(map(float, p)) for p in pentagon] + [(2.0, 0.0, 0.0), (2.0, 1.0, 0.0), (3.0, 1.0, 0.0)]
    # Mixed sizes take the row-by-row path in binary files; equal sizes the structured one.
    for faces, expected in [
        ([([0, 1, 2, 3, 4],), ([5, 6, 7],)], [[0, 1, 2], [0, 2, 3], [0, 3, 4], [5, 6, 7]]),
        ([([0, 1, 2, 3],), ([4, 5, 6, 7],)], [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]),
    ]:
        path = write(tmp_path, ply_bytes(fmt, [("vertex", XYZ, vertices), ("face", INDICES, faces)]))
        assert read_ply(path).faces.tolist() == expected


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_faces_of_varied_size_and_lists_in_other_elements(tmp_path, fmt):
    faces = [([0, 1, 2],), ([0, 2, 3],), ([0, 1, 2, 3],)]
    material: Element = (
        "material",
        [("name", ("list", "ushort", "char")), ("shine", "double")],
        [([65, 66], 0.5), ([], 1.0)],
    )
    edges: Element = ("edge", [("vertex1", "int"), ("tag", ("list", "uchar", "short"))], [(0, [5]), (1, [6, 7])])
    path = write(tmp_path, ply_bytes(fmt, [material, ("vertex", XYZ, SQUARE), ("face", INDICES, faces), edges]))
    assert read_ply(path).faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3]]


_INT_TYPES = ["char", "uchar", "short", "ushort", "int", "uint", "int8", "uint8", "int16", "uint16", "int32", "uint32"]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("kind", [*_INT_TYPES, "float", "double", "float32", "float64"])
def test_every_ply_type_reads(tmp_path, fmt, kind):
    # Coordinates of each type; indices of each integer type, counted by each integer type.
    props: list[Property] = [("x", kind), ("y", kind), ("z", kind)]
    vertices = [tuple(float(c) if "float" in kind or kind == "double" else int(c) for c in p) for p in SQUARE]
    index_type = kind if kind in _INT_TYPES else "int"
    faces: list[Property] = [("vertex_indices", ("list", index_type, index_type))]
    mesh = read_ply(write(tmp_path, ply_bytes(fmt, [("vertex", props, vertices), ("face", faces, TWO_TRIANGLES)])))
    assert mesh.positions.tolist() == [list(p) for p in SQUARE] and mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_zero_faces_read_as_an_empty_face_array(tmp_path):
    for fmt in ("ascii", "binary_little_endian"):
        mesh = read_ply(write(tmp_path, ply_bytes(fmt, [("vertex", XYZ, SQUARE), ("face", INDICES, [])])))
        assert mesh.faces.shape == (0, 3) and mesh.positions.shape == (4, 3)


def test_nan_and_inf_coordinates_are_returned_without_warnings(tmp_path):
    # pytest turns warnings into errors here, so a RuntimeWarning from a cast would fail the test.
    text = square().replace(b"1.0 1.0 0.0", b"nan -inf 1e300")
    mesh = read_ply(write(tmp_path, text))
    assert np.isnan(mesh.positions[2, 0]) and mesh.positions[2, 1] == -np.inf
    assert mesh.positions[2, 2] == np.inf  # 1e300 as a `float` is inf, as trimesh gives it
    rows = [(float("nan"), 0.0, 0.0), *SQUARE[1:]]
    for fmt in ("binary_little_endian", "binary_big_endian"):
        assert np.isnan(read_ply(write(tmp_path, square(fmt, vertices=rows))).positions[0, 0])


def test_numbers_numpy_refuses_are_read_by_python(tmp_path, monkeypatch):
    # numpy's parser and the token check agree on every number seen; should they ever not,
    # Python's float reads the same grammar.
    def refuse(*args, **kwargs):
        raise ValueError("unmatched data")

    monkeypatch.setattr(np, "fromstring", refuse)
    mesh = read_ply(write(tmp_path, square().replace(b"1.0 1.0 0.0", b"+1e0 .5 -Infinity")))
    assert mesh.positions[2].tolist() == [1.0, 0.5, -np.inf]


def test_a_header_without_data(tmp_path):
    data = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
    data += b"element face 0\nproperty list uchar int vertex_indices\nend_header"
    mesh = read_ply(write(tmp_path, data))
    assert mesh.positions.shape == (0, 3) and mesh.faces.shape == (0, 3)


def test_blank_lines_and_trailing_whitespace_are_not_data(tmp_path):
    text = square().replace(b"end_header\n", b"end_header\n\n").replace(b"\n3 0 1 2", b"\n  \t\n3 0 1 2  ") + b"\n \n"
    assert read_ply(write(tmp_path, text)).faces.tolist() == [[0, 1, 2], [0, 2, 3]]


# -- not a PLY file, broken headers ------------------------------------------------------------


def test_empty_file(tmp_path):
    refused(write(tmp_path, b""), "the file is empty")


def test_png_renamed_ply(tmp_path):
    png = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256))
    refused(write(tmp_path, png), "not a PLY file (it starts with b'\\x89PNG')")


def test_a_byte_order_mark_or_capitals_before_the_header(tmp_path):
    for start in (b"\xef\xbb\xbfply", b"PLY"):
        assert read_ply(write(tmp_path, start + square()[3:])).face_count == 2


def test_a_file_that_is_only_ply(tmp_path):
    for data in (b"ply\n", b"ply", b"ply\r\n"):
        refused(write(tmp_path, data), "no end_header")


def test_non_utf8_bytes_in_the_header(tmp_path):
    data = square().replace(b"comment written", b"comment \xff\xfe written")
    refused(write(tmp_path, data), "not UTF-8", at=b"\xff\xfe")
    data = square().replace(b"comment written", b"comment \x00\x01 written")
    refused(write(tmp_path, data), "control byte 0x00")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (b"property float y", b"property real y", "unknown property type 'real'"),
        (b"element vertex 4", b"element vertex -4", "count '-4'"),
        (b"element vertex 4", b"element vertex 4.5", "count '4.5'"),
        (b"element vertex 4", b"element vertex", "expected 'element NAME COUNT'"),
        (b"format ascii 1.0", b"format text 1.0", "expected 'format ascii|binary_little_endian"),
        (b"property list uchar int", b"property list float int", "list count type 'float'"),
        (b"property list uchar int", b"property list uchar", "expected 'property TYPE NAME'"),
        (b"comment written", b"coment written", "expected a header line"),
        (b"end_header", b"end_header now", "expected 'end_header' alone"),
    ],
)
def test_malformed_header_lines_name_their_line(tmp_path, old, new, match):
    path = write(tmp_path, square().replace(old, new, 1))
    refused(path, match, at=new)


def test_missing_end_header(tmp_path):
    refused(write(tmp_path, square().replace(b"end_header\n", b"")), "no end_header")


def test_missing_vertex_element_or_coordinate(tmp_path):
    no_vertex = ply_bytes("ascii", [("point", XYZ, SQUARE), ("face", INDICES, TWO_TRIANGLES)])
    refused(write(tmp_path, no_vertex), "declares no vertex element (its elements: point, face)")
    no_z = ply_bytes("ascii", [("vertex", XYZ[:2], [p[:2] for p in SQUARE]), ("face", INDICES, TWO_TRIANGLES)])
    path = write(tmp_path, no_z)
    refused(path, "the vertex element has no property z (its properties: x, y)", at=b"element vertex")


def test_missing_face_element_or_index_list(tmp_path):
    refused(write(tmp_path, ply_bytes("ascii", [("vertex", XYZ, SQUARE)])), "declares no face element")
    scalar = ply_bytes("ascii", [("vertex", XYZ, SQUARE), ("face", [("vertex_indices", "int")], [(0,)])])
    refused(write(tmp_path, scalar), "face property vertex_indices is one value")
    other = ply_bytes(
        "ascii", [("vertex", XYZ, SQUARE), ("face", [("corners", ("list", "uchar", "int"))], TWO_TRIANGLES)]
    )
    refused(write(tmp_path, other), "the face element has no vertex_indices list (its properties: corners)")
    floats = ply_bytes(
        "ascii", [("vertex", XYZ, SQUARE), ("face", [("vertex_indices", ("list", "uchar", "float"))], [])]
    )
    refused(write(tmp_path, floats), "holds floats")


def test_header_structure_errors(tmp_path):
    path = write(tmp_path, square().replace(b"comment written by tests/test_ply.py", b"property float w"))
    refused(path, "a property before any element", at=b"property float w")
    refused(write(tmp_path, square().replace(b"format ascii 1.0\n", b"")), "end_header before any format line")
    refused(write(tmp_path, square().replace(b"property float z", b"property float y")), "a second property y")
    refused(write(tmp_path, square().replace(b"element face", b"element vertex")), "a second element vertex")
    refused(write(tmp_path, square().replace(b"obj_info", b"format ascii 1.0\nobj_info")), "a second format line")
    path = write(tmp_path, square().replace(b"property float x", b"property list uchar float x"))
    refused(path, "vertex property x is a list", at=b"float x")
    # end_header only inside a comment: the header runs to the end of the file.
    path = write(tmp_path, b"ply\nformat ascii 1.0\ncomment no end_header here\n")
    refused(path, "the file ends inside the header, before end_header", at=b"comment")


# -- ascii data that does not match its header -----------------------------------------------------


def test_ascii_vertex_count_larger_than_the_vertices(tmp_path):
    # The first face line is read as vertex 4: it holds 4 values where a vertex has 3.
    path = write(tmp_path, square().replace(b"element vertex 4", b"element vertex 5"))
    refused(path, "vertex 4 has 4 values, the header declares 3 (x y z)", at=b"3 0 1 2")


def test_ascii_file_ends_before_the_declared_faces(tmp_path):
    path = write(tmp_path, square().replace(b"element face 2", b"element face 3"))
    refused(path, "the file ends after 2 of the 3 faces the header declares", at=b"3 0 2 3")


def test_ascii_data_after_the_last_element(tmp_path):
    path = write(tmp_path, square() + b"\n3 1 2 3\n")
    refused(path, "data after the last element the header declares: '3 1 2 3'", at=b"3 1 2 3")


def test_ascii_list_count_that_does_not_match_the_line(tmp_path):
    path = write(tmp_path, square().replace(b"3 0 2 3", b"255 0 2 3"))
    refused(path, "face 1: the vertex_indices list count is 255, but the line holds 3 values after it", at=b"255 0")
    path = write(tmp_path, square().replace(b"3 0 2 3", b"2 0 2 3"))
    refused(path, "face 1: the vertex_indices list count is 2, but the line holds 3 values after it")
    path = write(tmp_path, square().replace(b"3 0 2 3", b"99999999999999999999 0 2 3"))
    refused(path, "the vertex_indices list count is 99999999999999999999, but the line holds 3 values after it")
    path = write(tmp_path, square().replace(b"3 0 2 3", b"x 0 2 3"))
    refused(path, "face 1: the vertex_indices list count 'x' is not a whole number")


def test_ascii_face_of_fewer_than_three_corners(tmp_path):
    path = write(tmp_path, square().replace(b"3 0 2 3", b"2 0 2"))
    refused(path, "face 1 has 2 corners; a face needs at least 3", at=b"2 0 2")


def test_ascii_other_elements_are_checked_too(tmp_path):
    edges: Element = ("edge", [("vertex1", "int"), ("vertex2", "int")], [(0, 1), (1, 2)])
    data = ply_bytes("ascii", [("vertex", XYZ, SQUARE), ("face", INDICES, TWO_TRIANGLES), edges])
    assert read_ply(write(tmp_path, data)).face_count == 2
    path = write(tmp_path, data.replace(b"\n1 2\n", b"\n1 2 3\n"))
    refused(path, "edge 1 has 3 values, the header declares 2 (vertex1 vertex2)", at=b"1 2 3")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (b"3 0 2 3", b"3 0 2 8", "face 1 refers to vertex 8, the file has 4 vertices"),
        (b"3 0 2 3", b"3 0 -1 3", "face 1 refers to vertex -1, the file has 4 vertices"),
        (b"3 0 2 3", b"3 0 2 99999999999", "face 1 refers to vertex 99999999999, the file has 4 vertices"),
        (b"3 0 2 3", b"3 0 2 99999999999999999999", "face 1: vertex index 99999999999999999999 is beyond the 64-bit"),
        (b"3 0 2 3", b"3 0 2 1.5", "face 1: vertex index '1.5' is not a whole number"),
    ],
)
def test_ascii_bad_indices_name_line_and_value(tmp_path, old, new, match):
    path = write(tmp_path, square().replace(old, new))
    refused(path, match, at=new)


def test_ascii_index_at_the_int64_limits_is_exact(tmp_path):
    for value in (2**63 - 1, -(2**63)):
        path = write(tmp_path, square().replace(b"3 0 2 3", f"3 0 2 {value}".encode()))
        refused(path, f"refers to vertex {value},")
    refused(write(tmp_path, square().replace(b"3 0 2 3", f"3 0 2 {2**63}".encode())), "beyond the 64-bit")


@pytest.mark.parametrize("token", [b"abc", b"1.2.3", b"1e", b"--1", b"0x10", b"1_0", b"\xff"])
def test_ascii_coordinate_that_is_not_a_number(tmp_path, token):
    path = write(tmp_path, square().replace(b"1.0 1.0 0.0", b"1.0 " + token + b" 0.0"))
    shown = repr(token) if token == b"\xff" else repr(token.decode())
    refused(path, f"vertex 2: y {shown} is not a number", at=b"1.0 " + token + b" 0.0")


def test_ascii_skipped_property_that_is_not_a_number(tmp_path):
    props = XYZ + COLOURS
    rows = [(*p, 1, 2, 3) for p in SQUARE]
    data = ply_bytes("ascii", [("vertex", props, rows), ("face", INDICES, TWO_TRIANGLES)])
    path = write(tmp_path, data.replace(b"0.0 1.0 0.0 1 2 3", b"0.0 1.0 0.0 1 two 3"))
    refused(path, "vertex 3: green 'two' is not a number", at=b" two ")


def test_ascii_first_defect_in_file_order_is_reported(tmp_path):
    data = square().replace(b"3 0 1 2", b"3 0 1 9").replace(b"3 0 2 3", b"3 0 2 x")
    refused(write(tmp_path, data), "face 0 refers to vertex 9", at=b"3 0 1 9")


# -- binary data that does not match its header ----------------------------------------------------


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_file_shorter_than_its_elements(tmp_path, fmt):
    data = square(fmt)
    refused(write(tmp_path, data[:-3]), "the file ends inside face 1")
    # Vertices of 12 bytes: cut inside vertex 2.
    body = data.index(b"end_header\n") + len(b"end_header\n")
    refused(write(tmp_path, data[: body + 30]), "the file ends inside vertex 2: the header declares 4 vertices")


def test_binary_file_longer_than_its_elements(tmp_path):
    data = square("binary_little_endian")
    refused(write(tmp_path, data + b"\x00\x00"), "2 bytes more than the header declares")


def test_binary_counts_larger_than_the_data(tmp_path):
    data = square("binary_little_endian")
    refused(write(tmp_path, data.replace(b"element vertex 4", b"element vertex 7")), "the file ends inside vertex 6")
    message = refused(write(tmp_path, data.replace(b"element face 2", b"element face 9000000000")), "the file ends")
    assert "9000000000 faces" in message
    refused(write(tmp_path, data.replace(b"element face 2", b"element face 1")), "bytes more than the header declares")


def test_binary_list_count_that_runs_past_the_end(tmp_path):
    data = bytearray(square("binary_little_endian"))
    data[-13] = 255  # the second face's count
    refused(write(tmp_path, bytes(data)), "the file ends inside face 1")


def test_binary_negative_list_count(tmp_path):
    props: list[Property] = [("vertex_indices", ("list", "char", "int"))]
    data = bytearray(ply_bytes("binary_little_endian", [("vertex", XYZ, SQUARE), ("face", props, TWO_TRIANGLES)]))
    data[-13] = 0xFF  # -1 as a char
    refused(write(tmp_path, bytes(data)), "face 1: the vertex_indices list count is -1 (byte offset")


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_bad_indices(tmp_path, fmt):
    message = refused(write(tmp_path, square(fmt, faces=[([0, 1, 2],), ([0, 2, 8],)])), "face 1 refers to vertex 8")
    assert message == f"{tmp_path / 'm.ply'}: face 1 refers to vertex 8, the file has 4 vertices"
    refused(write(tmp_path, square(fmt, faces=[([0, -1, 2],), ([0, 2, 3],)])), "face 0 refers to vertex -1,")
    refused(write(tmp_path, square(fmt, faces=[([0, 1, 2],), ([0, 2],)])), "face 1 has 2 corners")
    refused(write(tmp_path, square(fmt, faces=[([0, 1, 2, 3],), ([0, 2, 9, 1],)])), "face 1 refers to vertex 9")


def test_binary_uint64_index_is_not_wrapped(tmp_path):
    header = square("binary_little_endian").split(b"end_header\n")[0].replace(b"uchar int", b"uchar uint64")
    vertices = b"".join(struct.pack("<3f", *p) for p in SQUARE)
    faces = struct.pack("<B3Q", 3, 0, 1, 2) + struct.pack("<B3Q", 3, 0, 2, 2**64 - 1)
    path = write(tmp_path, header + b"end_header\n" + vertices + faces)
    refused(path, f"face 1 refers to vertex {2**64 - 1}, the file has 4 vertices")


@pytest.mark.parametrize("seed", [0, 1])
def test_mutated_files_read_or_give_one_line(tmp_path, seed):
    """Bytes changed, inserted, cut: each file is read, or refused with one line naming it."""
    rng = np.random.default_rng(seed)
    edges: Element = ("edge", [("vertex1", "int"), ("tag", ("list", "uchar", "short"))], [(0, [5]), (1, [6, 7])])
    faces = [([0, 1, 2],), ([0, 1, 2, 3],)]
    props = XYZ + NORMALS + COLOURS
    vertices = rich_vertices(props, seed)
    formats = ["ascii", "binary_little_endian", "binary_big_endian"]
    bases = [ply_bytes(f, [("vertex", props, vertices), ("face", INDICES, faces), edges]) for f in formats]
    pieces = [b" ", b"\n", b"-1", b"255", b"nan", b"99999999999999999999", b"\xff", b"\x00", b"1.5", b"3"]
    path = tmp_path / "m.ply"
    outcomes = {"read": 0, "refused": 0}
    for _ in range(400):
        data = bytearray(bases[rng.integers(len(bases))])
        body = data.index(b"end_header\n") + 11
        for _ in range(rng.integers(1, 4)):
            # Mostly in the body (the header's defects have their own tests), within what is left.
            i = int(rng.integers(min(body, len(data)) if rng.random() < 0.8 else 0, len(data) + 1))
            op = rng.integers(4)
            if op == 0 and i < len(data):
                data[i] = int(rng.integers(256))
            elif op == 1:
                data[i:i] = pieces[rng.integers(len(pieces))]
            elif op == 2:
                del data[i : i + int(rng.integers(1, 8))]
            else:
                del data[i:]
        path.write_bytes(bytes(data))
        try:
            read_ply(path)
            outcomes["read"] += 1
        except MeshError as exc:
            message = str(exc)
            assert "\n" not in message and message.startswith(f"{path}:"), message
            outcomes["refused"] += 1
    print(outcomes)
    assert outcomes["refused"] > 200  # most mutations break the file


def test_unreadable_path(tmp_path):
    with pytest.raises(MeshError, match=r"cannot read the file"):
        read_ply(tmp_path)


# -- real file, speed ------------------------------------------------------------------------------


@pytest.mark.shared
def test_turbine_blade_reads_as_trimesh_reads_it():
    assert_equals_trimesh(shared_mesh("turbineblade.ply"), normals=False, uvs=False)


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_300k_faces_read_time_against_trimesh(tmp_path, encoding):
    """Timing is printed, not asserted (the figures are in bake/io/ply.py's docstring)."""
    torus = shapes.bumpy_torus(faces=300_000)
    path = tmp_path / f"torus.{encoding}.ply"
    trimesh.Trimesh(torus.positions, torus.faces, process=False).export(path, encoding=encoding)
    read_ply(path)
    ours, theirs = [], []
    for _ in range(3):
        start = time.perf_counter()
        mesh = read_ply(path)
        ours.append(time.perf_counter() - start)
        start = time.perf_counter()
        tm = trimesh.load(path, process=False)
        theirs.append(time.perf_counter() - start)
    assert np.array_equal(mesh.faces, tm.faces) and np.array_equal(mesh.positions, tm.vertices)
    print(f"{encoding} {torus.face_count} faces: read_ply {min(ours) * 1e3:.1f} ms, trimesh {min(theirs) * 1e3:.1f} ms")


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_files_read_an_element_at_a_time_as_they_read_whole(tmp_path, fmt, monkeypatch):
    from bake.io import ply

    props = XYZ + NORMALS + COLOURS + [("u", "float"), ("v", "float")]
    rows = rich_vertices(props, seed=3)
    quads: Element = ("face", [*INDICES, ("flags", "int")], [([0, 1, 2, 3], 7), ([3, 2, 1, 0], 9)])
    edges: Element = ("edge", [("vertex1", "int"), ("tag", ("list", "uchar", "short"))], [(0, [5, 6]), (1, [6, 7])])
    material: Element = ("material", [("name", ("list", "ushort", "char")), ("shine", "double")], [([65, 66], 0.5)])
    cases = {
        "rich": [("vertex", props, rows), ("face", INDICES, TWO_TRIANGLES)],
        "quads and more elements": [material, ("vertex", XYZ, SQUARE), quads, edges],
        "no faces": [("vertex", XYZ, SQUARE), ("face", INDICES, [])],
    }
    for name, elements in cases.items():
        path = write(tmp_path, ply_bytes(fmt, elements), f"{name}.ply")
        streamed = ply._read_binary_by_element(path)
        assert streamed is not None, name
        with monkeypatch.context() as whole:
            whole.setattr(ply, "_read_binary_by_element", lambda path: None)
            expected = read_ply(path)
        for field in ("positions", "faces", "uvs", "normals", "colors"):
            a, b = getattr(streamed, field), getattr(expected, field)
            assert (a is None and b is None) or (a.dtype == b.dtype and np.array_equal(a, b)), (name, field)
    # Rows of varied size, bytes past the last element, a file shorter than its header says, an
    # index outside the vertices: read whole, where the errors name the file's own offsets.
    varied = ply_bytes(fmt, [("vertex", XYZ, SQUARE), ("face", INDICES, [([0, 1, 2],), ([0, 1, 2, 3],)])])
    outside = ply_bytes(fmt, [("vertex", XYZ, SQUARE), ("face", INDICES, [([0, 1, 4],)])])
    for data in (varied, square(fmt) + b"\0", square(fmt)[:-1], outside):
        assert ply._read_binary_by_element(write(tmp_path, data)) is None
    assert read_ply(write(tmp_path, varied)).faces.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3]]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
@pytest.mark.parametrize(("kind", "top"), [("uchar", 255), ("ushort", 65535), ("char", 127)])
@pytest.mark.parametrize("alpha", [False, True])
def test_integer_colours_decode_as_srgb_to_linear_for_every_value(tmp_path, fmt, kind, top, alpha):
    from bake.io.images import from_srgb

    # Every value of the kind (a sample of ushort's), negative ones too for char: each vertex's
    # colour as numpy decodes value / top, to the bit, and alpha linear.
    rng = np.random.default_rng(top)
    low = -128 if kind == "char" else 0
    values = np.arange(low, top + 1) if top < 1000 else rng.integers(0, top + 1, 3000)
    channels = np.stack([values, values[::-1], np.roll(values, 7), np.roll(values, 3)], axis=1)[:, : 3 + alpha]
    names = ["red", "green", "blue", "alpha"][: 3 + alpha]
    props: list[Property] = XYZ + [(n, kind) for n in names]
    rows = [(float(i), float(i % 7), 0.0, *map(int, c)) for i, c in enumerate(channels)]
    faces: Element = ("face", INDICES, [([i, i + 1, i + 2],) for i in range(len(rows) - 2)])
    mesh = read_ply(write(tmp_path, ply_bytes(fmt, [("vertex", props, rows), faces])))
    scaled = channels / float(top)
    want = np.concatenate(
        [from_srgb(scaled[:, :3]), np.clip(scaled[:, 3:], 0, 1) if alpha else np.ones((len(rows), 1))], axis=1
    )
    assert mesh.colors is not None and mesh.colors.dtype == np.float64
    assert np.array_equal(mesh.colors, want)
