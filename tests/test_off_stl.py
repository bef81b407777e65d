"""The OFF and STL readers: valid files against trimesh, every broken file refused in one line.

Messages start with the path (and the line, for text), hold no numpy wording and are one line.
"""

import os
import re
import struct

import numpy as np
import pytest
import trimesh

from bake.errors import MeshError
from bake.io import load_mesh, write_obj
from bake.io.off import read_off
from bake.io.stl import read_stl
from bake.mesh import Mesh, topology, weld_by_position
from fixtures import shapes

NUMPY_WORDS = re.compile(r"reshape|array|shape|dtype|numpy|could not convert|invalid literal")


def refused(read, path, where: str) -> str:
    """The message `read(path)` raises; checks it starts `path` + `where` and is one numpy-free line."""
    with pytest.raises(MeshError) as info:
        read(path)
    message = str(info.value)
    assert message.startswith(f"{path}{where}: "), message
    assert "\n" not in message and not NUMPY_WORDS.search(message), message
    return message


def write(tmp_path, name: str, content: str | bytes):
    path = tmp_path / name
    if isinstance(content, str):
        path.write_bytes(content.encode())
    else:
        path.write_bytes(content)
    return path


# ---------------------------------------------------------------- OFF: valid files

SQUARE = "0 0 0\n1 0 0\n0 1 0\n1 1 0\n"


@pytest.mark.parametrize(
    "text",
    [
        "OFF\n4 2 0\n" + SQUARE + "3 0 1 2\n3 1 3 2\n",
        "OFF 4 2 0\n" + SQUARE + "3 0 1 2\n3 1 3 2\n",  # counts on the header line
        "OFF\n4 2\n" + SQUARE + "3 0 1 2\n3 1 3 2\n",  # no edge count
        # Comments (whole-line and trailing), blank lines, CRLF, indentation and tabs.
        "# made by hand\r\nOFF\r\n\r\n# counts\r\n4 2 0 # v f e\r\n  0 0 0\r\n\t1 0 0\r\n0 1 0\r\n\r\n"
        "1 1 0 # last vertex\r\n# faces\r\n3 0 1 2\r\n3\t1 3 2\r\n# end\r\n\r\n",
        # Vertex colours (COFF) and face colours after the indices.
        "COFF\n4 2 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n1 1 0 9 9 9 255\n"
        "3 0 1 2 255 0 0\n3 1 3 2 0.5 0.5 0.5 1\n",
        "NOFF\n4 2 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n1 1 0 0 0 1\n3 0 1 2\n3 1 3 2\n",
        "CNOFF\n4 2 0\n0 0 0 0 0 1 1 0 0 1\n1 0 0 0 0 1 0 1 0 1\n0 1 0 0 0 1 0 0 1 1\n1 1 0 0 0 1 1 1 1 1\n"
        "3 0 1 2\n3 1 3 2\n",
        "STOFF\n4 2 0\n0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n1 1 0 1 1\n3 0 1 2\n3 1 3 2\n",
        # Number spellings numpy and trimesh both take; 17 digits and subnormals round alike.
        "OFF\n4 2 0\n+1. .5 -1e-3\n1E+05 0.1000000000000000055511151231257827 -0\n"
        "1e-320 4.9406564584124654e-324 2.2250738585072014e-308\n123456789012345678 1 1\n3 0 1 2\n3 1 3 2\n",
    ],
)
def test_off_triangle_files_read_as_trimesh_reads_them(tmp_path, text):
    path = write(tmp_path, "m.off", text)
    ours = read_off(path)
    theirs = trimesh.load(path, process=False)
    assert ours.positions.dtype == np.float64 and ours.faces.dtype == np.int64
    assert np.array_equal(ours.positions, theirs.vertices) and np.array_equal(ours.faces, theirs.faces)
    assert ours.uvs is None and ours.normals is None


@pytest.mark.parametrize("digits", ["trimesh", "17"])
def test_a_large_off_file_reads_as_trimesh_reads_it(tmp_path, digits):
    torus = shapes.bumpy_torus(faces=20_000)
    path = tmp_path / "t.off"
    if digits == "trimesh":
        trimesh.Trimesh(torus.positions, torus.faces, process=False).export(path)
    else:
        lines = [f"OFF\n{torus.vertex_count} {torus.face_count} 0\n"]
        lines += ["%.17g %.17g %.17g\n" % tuple(p) for p in torus.positions.tolist()]
        lines += ["3 %d %d %d\n" % tuple(f) for f in torus.faces.tolist()]
        path.write_text("".join(lines))
    ours = read_off(path)
    theirs = trimesh.load(path, process=False)
    assert np.array_equal(ours.positions, theirs.vertices) and np.array_equal(ours.faces, theirs.faces)
    if digits == "17":  # 17 significant digits round-trip float64 exactly
        assert np.array_equal(ours.positions, torus.positions)


def test_off_with_a_bom_reads_as_without(tmp_path):
    text = "OFF\n4 2 0\n" + SQUARE + "3 0 1 2\n3 1 3 2\n"
    plain = read_off(write(tmp_path, "a.off", text))
    bom = read_off(write(tmp_path, "b.off", b"\xef\xbb\xbf" + text.encode()))
    assert np.array_equal(plain.positions, bom.positions) and np.array_equal(plain.faces, bom.faces)


def test_off_polygons_are_fanned_in_order(tmp_path):
    text = "OFF\n6 3 0\n0 0 0\n1 0 0\n2 1 0\n1 2 0\n0 1 0\n5 5 5\n3 0 1 2\n5 0 1 2 3 4\n4 5 4 3 2 1 0 0\n"
    mesh = read_off(write(tmp_path, "p.off", text))
    # The pentagon gives [0,1,2], [0,2,3], [0,3,4]; the quad (with a colour) [5,4,3], [5,3,2].
    expected = [[0, 1, 2], [0, 1, 2], [0, 2, 3], [0, 3, 4], [5, 4, 3], [5, 3, 2]]
    assert mesh.faces.tolist() == expected


def test_off_keeps_nan_and_inf_coordinates_for_validation_to_refuse(tmp_path):
    path = write(tmp_path, "n.off", "OFF\n3 1 0\nnan 0 0\n1 inf 0\n0 1 -Infinity\n3 0 1 2\n")
    positions = read_off(path).positions
    assert np.isnan(positions[0, 0]) and positions[1, 1] == np.inf and positions[2, 2] == -np.inf


def test_off_without_faces_gives_a_mesh_without_faces(tmp_path):
    mesh = read_off(write(tmp_path, "v.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n"))
    assert mesh.faces.shape == (0, 3) and mesh.vertex_count == 3


# ---------------------------------------------------------------- OFF: refused files


def test_off_counts_larger_than_the_data_say_declared_and_found(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n5 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    message = refused(read_off, path, ":2")
    assert "ends early: the header declares 5 vertices and 1 faces, the file has 4 lines of data" in message


def test_off_counts_far_beyond_the_data_allocate_nothing(tmp_path):
    path = write(tmp_path, "m.off", "OFF 99999999999 99999999999 0\n0 0 0\n")
    assert "declares 99999999999 vertices and 99999999999 faces, the file has 1 line of data" in refused(
        read_off, path, ":1"
    )


def test_off_data_after_the_last_face_is_refused(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n# fine\n\n3 2 1 0\n")
    assert "data after the last face" in refused(read_off, path, ":9")


def test_off_face_with_fewer_than_three_vertices_is_refused(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n2 0 1\n")
    assert refused(read_off, path, ":7").endswith("face 1 has 2 vertices, a face needs at least 3")


def test_off_face_declaring_more_vertices_than_it_lists_is_refused(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n255 0 1 2\n")
    assert refused(read_off, path, ":6").endswith("face 0 declares 255 vertices but lists 3 values")


def test_off_vertex_line_short_of_xyz_is_refused(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n")
    assert refused(read_off, path, ":4").endswith("vertex 1 has 2 values, expected at least x y z")


def test_off_index_out_of_range_names_the_face_and_the_vertex(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 6 0\n0 0 0\n1 0 0\n0 1 0\n" + "3 0 1 2\n" * 5 + "3 0 8 1\n")
    assert refused(read_off, path, ":11") == f"{path}:11: face 5 refers to vertex 8, the file has 3 vertices"


@pytest.mark.parametrize("index", ["99999999999", "9223372036854775807", "-1", "-9223372036854775808"])
def test_off_indices_are_int64_exactly(tmp_path, index):
    path = write(tmp_path, "m.off", f"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 {index} 1\n")
    assert refused(read_off, path, ":6").endswith(f"face 0 refers to vertex {index}, the file has 3 vertices")


@pytest.mark.parametrize(
    ("token", "what"),
    [
        ("99999999999999999999", "is beyond the 64-bit integer range"),
        ("9223372036854775808", "is beyond the 64-bit integer range"),
        ("-9223372036854775809", "is beyond the 64-bit integer range"),
        ("1.0", "is not an integer vertex index"),
        ("x", "is not an integer vertex index"),
        ("-", "is not an integer vertex index"),
    ],
)
def test_off_index_tokens_beyond_int64_or_not_integers_are_quoted(tmp_path, token, what):
    path = write(tmp_path, "m.off", f"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 {token}\n")
    assert refused(read_off, path, ":6").endswith(f"face 0: '{token}' {what}")


def test_off_face_count_token_that_is_not_an_integer_is_quoted(tmp_path):
    path = write(tmp_path, "m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\nthree 0 1 2\n")
    assert refused(read_off, path, ":6").endswith("face 0: 'three' is not an integer vertex count")


@pytest.mark.parametrize("token", ["abc", "1,5", "0x10", "1e", ".", "1.5.5", "--1", "nan(1)", "1_0"])
def test_off_coordinate_that_is_not_a_number_is_quoted(tmp_path, token):
    path = write(tmp_path, "m.off", f"OFF\n3 1 0\n0 0 0\n1 {token} 0\n0 1 0\n3 0 1 2\n")
    assert refused(read_off, path, ":4").endswith(f"vertex 1: '{token}' is not a number")


def test_off_bad_coordinate_deep_in_a_large_file_names_its_line(tmp_path):
    torus = shapes.bumpy_torus(faces=20_000)
    lines = [f"OFF\n{torus.vertex_count} {torus.face_count} 0\n"]
    lines += ["%.17g %.17g %.17g\n" % tuple(p) for p in torus.positions.tolist()]
    lines[5000] = "1 2 3,5\n"  # vertex 4999, line 5001 (the header takes lines 1 and 2)
    lines += ["3 %d %d %d\n" % tuple(f) for f in torus.faces.tolist()]
    path = write(tmp_path, "t.off", "".join(lines))
    assert refused(read_off, path, ":5002").endswith("vertex 4999: '3,5' is not a number")


PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(92))


@pytest.mark.parametrize(
    ("content", "where", "says"),
    [
        (b"", "", "the file is empty"),
        (b"# nothing\n\n   \n", "", "only blank lines and comments"),
        (b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x01", "", "not an OFF file: it starts like a PNG image"),
        (b"ply\nformat ascii 1.0\n", "", "not an OFF file: it starts like a PLY file"),
        (b"solid x\nfacet normal 0 0 1\n", ":1", "expected the OFF keyword (OFF, COFF, NOFF, CNOFF, STOFF, ...)"),
        (b"\x00\x01\x02\xff binary junk\n", ":1", "found '\\x00\\x01\\x02\\\\xff'"),
        (b"OFF BINARY\n\0\0\0\x03\0\0\0\x01", ":1", "binary OFF is not supported"),
        (b"4OFF\n1 0 0\n0 0 0 0\n", ":1", "4OFF (not 3-dimensional OFF) is not supported"),
        (b"nOFF\n4\n1 0 0\n", ":1", "nOFF (not 3-dimensional OFF) is not supported"),
        (b"OFF\n# no counts\n", ":1", "the file ends before the vertex and face counts"),
        (b"OFF\n3\n", ":2", "expected the counts 'vertices faces edges', found 1 values"),
        (b"OFF\n3 1 0 7\n", ":2", "expected the counts 'vertices faces edges', found 4 values"),
        (b"OFF\nthree 1 0\n", ":2", "the vertex count 'three' is not an integer"),
        (b"OFF\n3 -1 0\n", ":2", "the face count is -1, a count cannot be negative"),
        (b"OFF\n3 99999999999999999999 0\n", ":2", "the face count 99999999999999999999 is beyond the 64-bit"),
    ],
)
def test_off_files_that_are_not_off_or_lie_in_the_header_are_refused(tmp_path, content, where, says):
    path = write(tmp_path, "m.off", content)
    assert says in refused(read_off, path, where)


def test_an_unreadable_off_path_is_refused(tmp_path):
    assert "cannot read the file" in refused(read_off, tmp_path, "")  # a folder


# ---------------------------------------------------------------- STL: valid files


FACET = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])


def binary_stl(corners, *, header: bytes = b"", count: int | None = None) -> bytes:
    """A binary STL of (F, 3, 3) corners; zero normals, attribute 7."""
    corners = np.asarray(corners, np.float32).reshape(-1, 3, 3)
    facets = np.zeros(len(corners), FACET)
    facets["corners"], facets["attribute"] = corners, 7
    return header.ljust(80, b" ")[:80] + struct.pack("<I", len(corners) if count is None else count) + facets.tobytes()


def ascii_stl(corners, name: str = "part") -> str:
    facets = "".join(
        "  facet normal 0 0 1\n    outer loop\n"
        + "".join("      vertex %r %r %r\n" % tuple(p) for p in c)
        + "    endloop\n  endfacet\n"
        for c in np.asarray(corners, np.float64).reshape(-1, 3, 3).tolist()
    )
    return f"solid {name}\n{facets}endsolid {name}\n"


def assert_welded_like_trimesh(ours: Mesh, path) -> None:
    """Per-corner positions as trimesh reads them, and one vertex per distinct position."""
    theirs = trimesh.load(path, process=False)
    assert np.array_equal(ours.positions[ours.faces], theirs.vertices[theirs.faces])
    assert ours.vertex_count == len(np.unique(theirs.vertices, axis=0))
    assert ours.positions.dtype == np.float64 and ours.faces.dtype == np.int64
    assert ours.uvs is None and ours.normals is None


# Two facets sharing an edge, the second corner of the first at -0.0 where the shared one is 0.0.
TWO = [[[0, 0, 0], [1, -0.0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]]


@pytest.mark.parametrize("kind", ["binary", "ascii"])
def test_stl_corners_weld_in_order_of_first_appearance(tmp_path, kind):
    content = binary_stl(TWO) if kind == "binary" else ascii_stl(TWO)
    path = write(tmp_path, "m.stl", content)
    mesh = read_stl(path)
    assert mesh.positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    assert mesh.faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert_welded_like_trimesh(mesh, path)


def test_binary_stl_whose_header_starts_with_solid_is_read_as_binary(tmp_path):
    path = write(tmp_path, "m.stl", binary_stl(TWO, header=b"solid exported by a CAD tool"))
    mesh = read_stl(path)
    assert mesh.face_count == 2 and mesh.vertex_count == 4
    assert_welded_like_trimesh(mesh, path)


@pytest.mark.parametrize("kind", ["binary", "ascii"])
def test_stl_of_a_jittered_torus_reads_as_trimesh_reads_it_welded(tmp_path, kind):
    torus = shapes.bumpy_torus(faces=5_000)
    rng = np.random.default_rng(3)
    positions = torus.positions + rng.normal(0, 1e-3, torus.positions.shape)
    tm = trimesh.Trimesh(positions, torus.faces, process=False)
    path = tmp_path / "t.stl"
    if kind == "binary":
        tm.export(path)
    else:
        path.write_text(trimesh.exchange.stl.export_stl_ascii(tm))
    mesh = read_stl(path)
    assert_welded_like_trimesh(mesh, path)
    assert mesh.vertex_count == torus.vertex_count  # the jitter leaves every position distinct


def test_binary_weld_across_read_chunks_and_table_growth_is_weld_by_position(tmp_path):
    # 20,034 shuffled torus facets and a 20,000-facet soup of distinct corners: more facets than
    # one read (16,384), and more vertices than the first hash table holds (it grows twice).
    rng = np.random.default_rng(7)
    torus = shapes.bumpy_torus(faces=20_000)
    shuffled = torus.positions[torus.faces[rng.permutation(torus.face_count)]]
    soup = rng.normal(size=(20_000, 3, 3))
    corners = np.concatenate([shuffled, soup, shuffled[:100]]).astype(np.float32).astype(np.float64)
    n = len(shuffled)
    corners[n, 0], corners[n + 1, 2] = (-0.0, 1.5, 2.5), (0.0, 1.5, 2.5)  # one vertex
    mesh = read_stl(write(tmp_path, "m.stl", binary_stl(corners)))
    flat = corners.reshape(-1, 3)
    first = weld_by_position(flat)
    is_first = first == np.arange(len(first))
    assert np.array_equal(mesh.positions, flat[is_first])
    assert np.array_equal(mesh.faces, (np.cumsum(is_first) - 1)[first].reshape(-1, 3))
    assert mesh.vertex_count == torus.vertex_count + 60_000 - 1


def test_a_binary_stl_that_shrinks_while_it_is_read_is_refused(tmp_path, monkeypatch):
    # The size is taken before the facets are read; a file cut short in between is told so.
    path = write(tmp_path, "m.stl", binary_stl(TWO, count=3))
    real = os.fstat
    monkeypatch.setattr(os, "fstat", lambda fd: os.stat_result((*real(fd)[:6], 234, *real(fd)[7:])))
    assert refused(read_stl, path, "").endswith("it ends after 2 of the 3 facets its size promised")


def test_the_motivating_torus_reads_back_as_one_closed_surface(tmp_path):
    # trimesh's own reader leaves STL a triangle soup: 2000 bodies and every edge a boundary.
    torus = shapes.bumpy_torus(faces=2000)
    write_obj(tmp_path / "t.obj", torus)
    obj = load_mesh(tmp_path / "t.obj")
    trimesh.Trimesh(torus.positions, torus.faces, process=False).export(tmp_path / "t.stl")
    mesh = read_stl(tmp_path / "t.stl")
    shape = topology(mesh)
    assert mesh.vertex_count == len(np.unique(obj.positions, axis=0)), mesh.vertex_count
    assert (shape.bodies, shape.boundary_edges, shape.nonmanifold_edges) == (1, 0, 0), shape
    soup = trimesh.load(tmp_path / "t.stl", process=False)
    assert len(soup.vertices) == 3 * torus.face_count


def test_ascii_stl_keywords_in_any_case_crlf_blank_lines_and_several_solids(tmp_path):
    first = "SOLID a\r\n\r\n FACET NORMAL 0 0 1\r\n  Outer Loop\r\n\tVERTEX 0 0 0\r\n  vertex 1 0 0\r\n"
    first += "  vertex 0 1 0\r\n  EndLoop\r\n EndFacet\r\nENDSOLID a\r\n"
    second = ascii_stl([[[1, 0, 0], [1, 1, 0], [0, 1, 0]]], name="b")
    mesh = read_stl(write(tmp_path, "m.stl", "\ufeff" + first + "\n" + second))
    # Welded across the two solids, in file order.
    assert mesh.positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    assert mesh.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_stl_keeps_nan_coordinates_for_validation_to_refuse(tmp_path):
    corners = [[[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]]]
    for name, content in [("b.stl", binary_stl(corners)), ("a.stl", ascii_stl(corners))]:
        mesh = read_stl(write(tmp_path, name, content))
        assert np.isnan(mesh.positions[0, 0]) and mesh.face_count == 1


def test_stl_without_facets_gives_a_mesh_without_faces(tmp_path):
    for name, content in [("b.stl", binary_stl(np.zeros((0, 3, 3)))), ("a.stl", "solid empty\nendsolid empty\n")]:
        mesh = read_stl(write(tmp_path, name, content))
        assert mesh.faces.shape == (0, 3) and mesh.positions.shape == (0, 3)


# ---------------------------------------------------------------- STL: refused files


def test_binary_stl_whose_size_does_not_match_its_count_is_refused(tmp_path):
    content = binary_stl(np.zeros((12, 3, 3)), count=12)[:500]
    path = write(tmp_path, "m.stl", content)
    assert refused(read_stl, path, "") == f"{path}: the header counts 12 facets (684 bytes), the file has 500 bytes"


def test_binary_stl_starting_with_solid_and_a_wrong_count_is_refused_as_binary(tmp_path):
    path = write(tmp_path, "m.stl", binary_stl(TWO, header=b"solid x", count=3))
    assert refused(read_stl, path, "").endswith("the header counts 3 facets (234 bytes), the file has 184 bytes")


PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(92))


@pytest.mark.parametrize(
    ("content", "where", "says"),
    [
        (b"", "", "the file is empty"),
        # Bytes 80-83 of this one are 72 73 74 75: the count 0x4b4a4948.
        (PNG, "", f"the header counts {0x4B4A4948} facets ({84 + 50 * 0x4B4A4948} bytes), the file has 100 bytes"),
        (
            b"\0\1\2",
            "",
            "3 bytes is too short for a binary STL (the header alone is 84 bytes), and the file is not text",
        ),
        (b"hello", ":1", "expected 'solid NAME', found 'hello'"),
        (b"   \n\n", "", "the file has no 'solid', only blank lines"),
        # Text that is no STL at all is told what it would have been as binary.
        (b"v 0 0 0\n" * 12, ":1", "found 'v 0 0 0' (nor is it binary STL: the header counts 540024950 facets"),
    ],
)
def test_stl_files_that_are_not_stl_are_refused(tmp_path, content, where, says):
    path = write(tmp_path, "m.stl", content)
    assert says in refused(read_stl, path, where)


GOOD = ascii_stl(TWO).splitlines(keepends=True)  # line 1 solid, 2 facet, 3 outer loop, 4-6 vertex, 7 endloop, ...


@pytest.mark.parametrize(
    ("lines", "where", "says"),
    [
        (["junk\n"] + GOOD, ":1", "expected 'solid NAME', found 'junk'"),
        (GOOD[:6] + GOOD[7:], ":7", "expected 'endloop' (a facet has 3 vertices), found 'endfacet'"),
        (GOOD[:6] + ["vertex 5 5 5\n"] + GOOD[6:], ":7", "expected 'endloop' (a facet has 3 vertices), found 'vertex"),
        (GOOD[:5] + GOOD[6:], ":6", "expected 'vertex x y z' (a facet has 3 vertices), found 'endloop'"),
        (
            GOOD[:4] + ["vertex 1 2\n"] + GOOD[5:],
            ":5",
            "expected 'vertex x y z' (a facet has 3 vertices), found 'vertex 1 2'",
        ),
        (GOOD[:4] + ["vertex 1 2 abc\n"] + GOOD[5:], ":5", "'abc' is not a number"),
        (GOOD[:1] + ["facet normal 0 0 z\n"] + GOOD[2:], ":2", "'z' is not a number"),
        (
            GOOD[:1] + ["facet 0 0 1\n"] + GOOD[2:],
            ":2",
            "expected 'facet normal nx ny nz' or 'endsolid', found 'facet 0 0 1'",
        ),
        (GOOD[:2] + ["outer\n"] + GOOD[3:], ":3", "expected 'outer loop', found 'outer'"),
        (GOOD[:7] + GOOD[8:], ":8", "expected 'endfacet', found 'facet normal 0 0 1'"),
        (GOOD[:-1], ":15", "the file ends inside a solid, where 'facet normal nx ny nz' or 'endsolid' should follow"),
        (GOOD[:5], ":5", "the file ends inside a solid, where 'vertex x y z' (a facet has 3 vertices) should follow"),
        (GOOD + ["trailing\n"], ":17", "expected 'solid NAME', found 'trailing'"),
    ],
)
def test_ascii_stl_syntax_errors_name_the_line(tmp_path, lines, where, says):
    path = write(tmp_path, "m.stl", "".join(lines))
    assert says in refused(read_stl, path, where)


def test_an_unreadable_stl_path_is_refused(tmp_path):
    assert "cannot read the file" in refused(read_stl, tmp_path, "")
