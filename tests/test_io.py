"""Reading and writing: every mesh format in file order, OBJ and image round trips, the fast OBJ reader."""

import numpy as np
import OpenImageIO as oiio
import pytest
import trimesh

from bake.errors import BakeError, MeshError
from bake.io import load_mesh, read_image, write_exr, write_obj, write_png16
from bake.mesh import (
    Mesh,
    smooth_normals,
)
from fixtures import shapes


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".off", ".glb"])
def test_every_format_loads_in_file_order(tmp_path, suffix):
    torus = shapes.bumpy_torus(faces=600)
    path = tmp_path / f"t{suffix}"
    trimesh.Trimesh(torus.positions, torus.faces, process=False).export(path)
    mesh = load_mesh(path)
    if suffix == ".stl":  # STL stores corners, not shared vertices
        assert np.allclose(mesh.positions[mesh.faces], torus.positions[torus.faces], atol=1e-6)
    else:
        assert np.array_equal(mesh.faces, torus.faces)
        assert np.allclose(mesh.positions, torus.positions, atol=1e-6)


def test_obj_round_trip_is_exact(tmp_path):
    sphere = shapes.uv_sphere(rings=8)
    mesh = Mesh(sphere.positions, sphere.faces, sphere.uvs, smooth_normals(sphere.positions, sphere.faces))
    write_obj(tmp_path / "s.obj", mesh)
    back = load_mesh(tmp_path / "s.obj")
    # Every corner's values to the bit (vertices may come back in another order: the file shares
    # one v line among the vertices at a point), as many vertices, the faces in their order.
    assert back.vertex_count == mesh.vertex_count and back.face_count == mesh.face_count
    assert np.array_equal(back.positions[back.faces], mesh.positions[mesh.faces])
    assert np.array_equal(back.uvs[back.faces], mesh.uvs[mesh.faces])
    assert np.allclose(back.normals[back.faces], mesh.normals[mesh.faces], atol=1e-15)
    # The sphere's seam and poles are split in its uvs only: one v line a point.
    points = [line for line in (tmp_path / "s.obj").read_text().splitlines() if line.startswith("v ")]
    assert len(points) == len(np.unique(mesh.positions, axis=0)) < mesh.vertex_count


@pytest.mark.parametrize("channels", [1, 3])
def test_png16_holds_every_rounded_value_across_strips(tmp_path, channels):
    # 700 rows span several compressed strips; values outside [0, 1] are clipped.
    rng = np.random.default_rng(channels)
    img = rng.uniform(-0.2, 1.2, (700, 301, channels)).astype(np.float32)
    write_png16(tmp_path / "a.png", img, scale=0.5, offset=0.25)
    expected = np.floor(np.clip(img.astype(np.float64) * 0.5 + 0.25, 0.0, 1.0) * 65535.0 + 0.5)
    source = oiio.ImageInput.open(str(tmp_path / "a.png"))
    spec = source.spec()
    stored = source.read_image(oiio.UINT16)
    source.close()
    assert (spec.width, spec.height, spec.nchannels, spec.format) == (301, 700, channels, oiio.UINT16)
    assert np.array_equal(stored.reshape(700, 301, channels), expected)
    data = (tmp_path / "a.png").read_bytes()
    write_png16(tmp_path / "a.png", img, scale=0.5, offset=0.25)
    assert (tmp_path / "a.png").read_bytes() == data


def _png_samples(path):
    """An 8-bit PNG's samples decoded here, by zlib and the PNG filters, not by OpenImageIO:
    (H, W, C) uint8, with its chunk names; every chunk's CRC and the stream's Adler-32 checked."""
    import struct
    import zlib

    data, at, idat, names = path.read_bytes(), 8, b"", []
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        assert struct.unpack(">I", data[at + 8 + length : at + 12 + length])[0] == zlib.crc32(kind + body)
        names.append(kind.decode())
        if kind == b"IHDR":
            width, height, depth, colour = struct.unpack(">IIBB", body[:10])
        elif kind == b"IDAT":
            idat += body
        at += 12 + length
    assert depth == 8
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[colour]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + width * channels)
    rows = np.zeros((height, width * channels), np.int64)
    for y in range(height):
        line, above = raw[y, 1:].astype(np.int64), rows[y - 1] if y else np.zeros(width * channels, np.int64)
        assert raw[y, 0] in (1, 2)  # Sub or Up: what bake writes
        if raw[y, 0] == 2:
            rows[y] = (line + above) & 255
        else:
            for i in range(width * channels):
                rows[y, i] = (line[i] + (rows[y, i - channels] if i >= channels else 0)) & 255
    return rows.reshape(height, width, channels).astype(np.uint8), names


def test_png8_colour_holds_straight_alpha_across_bands(tmp_path):
    # 1,000 rows of 700 RGBA pixels: several bands, each deflated apart; alpha well below 1, where
    # a premultiplying writer or reader changes the colour.
    from bake.io import to_srgb, write_png8_colour

    rng = np.random.default_rng(5)
    img = rng.uniform(-0.1, 1.1, (1000, 700, 4)).astype(np.float32)
    write_png8_colour(tmp_path / "c.png", img)
    linear = img.astype(np.float64)
    expected = np.concatenate([to_srgb(linear[..., :3]), np.clip(linear[..., 3:], 0.0, 1.0)], axis=-1)
    expected = np.rint(np.clip(expected, 0.0, 1.0) * 255.0).astype(np.uint8)
    samples, names = _png_samples(tmp_path / "c.png")
    assert np.array_equal(samples, expected)
    assert names[:4] == ["IHDR", "sRGB", "gAMA", "cHRM"] and names[-1] == "IEND"
    # OpenImageIO reads the same straight values.
    assert np.array_equal(np.rint(read_image(tmp_path / "c.png") * 255.0).astype(np.uint8), expected)
    data = (tmp_path / "c.png").read_bytes()
    write_png8_colour(tmp_path / "c.png", img)
    assert (tmp_path / "c.png").read_bytes() == data


def test_png8_linear_is_tagged_linear_and_clipped(tmp_path):
    from bake.io import write_png8_linear

    img = np.linspace(-0.5, 1.5, 3 * 5 * 2).reshape(3, 5, 2)
    write_png8_linear(tmp_path / "l.png", img)
    samples, names = _png_samples(tmp_path / "l.png")
    assert np.array_equal(samples, np.rint(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8))
    assert names[:2] == ["IHDR", "gAMA"] and "sRGB" not in names and names[-1] == "IEND"


def test_images_round_trip_with_row_zero_on_top(tmp_path):
    img = np.zeros((4, 6, 3), np.float32)
    img[0, :, 0] = 1.0  # top row red
    write_png16(tmp_path / "a.png", img)
    back = read_image(tmp_path / "a.png")
    assert back.shape == (4, 6, 3) and np.array_equal(back, img)
    h = np.arange(24, dtype=np.float32).reshape(4, 6) / 7
    write_exr(tmp_path / "h.exr", h, channels=("Y",))
    data = (tmp_path / "h.exr").read_bytes()
    write_exr(tmp_path / "h.exr", h, channels=("Y",))
    assert (tmp_path / "h.exr").read_bytes() == data  # no time stamp
    assert np.array_equal(read_image(tmp_path / "h.exr")[..., 0], h)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_exr_files_read_back_to_the_bit_through_openexr_in_any_channel_order_and_thread_count(tmp_path):
    import OpenImageIO as oiio

    from bake.io.exr import LINES_PER_BLOCK, write_float_exr

    rng = np.random.default_rng(5)
    # 37 rows: two whole ZIP blocks and a short one; a smooth channel deflates, noise does not
    # (its blocks are stored as they are); NaN, infinities and signed zeros kept as bits.
    smooth = np.linspace(-3.0, 3.0, 37 * 53, dtype=np.float32).reshape(37, 53)
    noise = rng.normal(size=(37, 53)).astype(np.float32)
    noise[0, :4] = [np.nan, np.inf, -np.inf, -0.0]
    pixels = np.stack([smooth, noise, smooth * noise], axis=2)
    assert 37 % LINES_PER_BLOCK
    files = []
    for threads in (1, 2, 3):
        path = tmp_path / f"p{threads}.exr"
        write_float_exr(path, pixels, ("R", "G", "B"), "2000:01:01 00:00:00", threads)
        files.append(path.read_bytes())
    assert files[0] == files[1] == files[2]
    back = read_image(tmp_path / "p1.exr")
    assert back.shape == pixels.shape and np.array_equal(back.view(np.uint32), pixels.view(np.uint32))
    # Channels stored in name order, as EXR requires, and named as given: B, G, R in the file.
    spec = oiio.ImageInput.open(str(tmp_path / "p1.exr")).spec()
    assert spec.channelnames == ("R", "G", "B") and spec.get_string_attribute("compression") == "zip"
    write_float_exr(tmp_path / "zyx.exr", pixels, ("Z", "Y", "X"), "2000:01:01 00:00:00", 2)
    spec = oiio.ImageInput.open(str(tmp_path / "zyx.exr")).spec()
    order = list(spec.channelnames)
    assert sorted(order) == ["X", "Y", "Z"]
    reread = read_image(tmp_path / "zyx.exr")
    for name, c in (("Z", 0), ("Y", 1), ("X", 2)):
        assert np.array_equal(reread[..., order.index(name)].view(np.uint32), pixels[..., c].view(np.uint32))


@pytest.mark.parametrize(
    "text",
    [
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nf 1/1 2/2 3/3\nf -3/-3 -1/-1 -2/-2\n",
        "# c\no a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvn 0 0 1\ns 1\nf 1//1 2//1 3//1\ng b\nf 2//1 4//1 3//1\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1\nf 2/2/1 4/1/1 3/3/1\n",
    ],
)
def test_the_fast_obj_reader_gives_what_trimesh_gives(tmp_path, text):
    path = tmp_path / "m.obj"
    path.write_text(text)
    ours = load_mesh(path)
    theirs = trimesh.load(path, process=False)
    # Same corners in the same order; split vertices may be numbered differently.
    assert np.array_equal(ours.positions[ours.faces], theirs.vertices[theirs.faces])
    if ours.uvs is not None:
        assert np.array_equal(ours.uvs[ours.faces], theirs.visual.uv[theirs.faces])


@pytest.mark.parametrize("extra", ["", "f 1 2 3 4\n"])  # a quad sends the file to the line reader
def test_negative_obj_indices_count_back_from_their_own_line(tmp_path, extra):
    # Two objects, each written with relative indices after its own vertices and uvs.
    one = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n"
    two = "v 5 0 0\nv 6 0 0\nv 5 1 0\nv 6 1 0\nvt 0.5 0\nvt 1 0.5\nvt 0.5 1\nvt 0 0.5\nf -4/-4 -3/-3 -2/-2\n"
    path = tmp_path / "m.obj"
    path.write_text(one + two + extra.replace("f 1 2 3 4", "f 1/1 2/2 3/3 4/4"))
    mesh = load_mesh(path)
    corners = mesh.positions[mesh.faces]
    assert np.array_equal(corners[0], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.array_equal(corners[1], [[5, 0, 0], [6, 0, 0], [5, 1, 0]])
    assert np.array_equal(mesh.uvs[mesh.faces[1]], [[0.5, 0], [1, 0.5], [0.5, 1]])
    # Counting back past the first vertex names the line.
    path.write_text("v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n" + extra)
    with pytest.raises(MeshError, match=r"m\.obj:3: a face refers to vertex -3, the file has 2 vertices before it"):
        load_mesh(path)


@pytest.mark.parametrize(
    "text",
    [
        # Vertex colours and a quad, a pentagon, `l` and `p` elements, mixed corners.
        "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nv 1 1 0 1 1 1\nf 1 2 4 3\n",
        "v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nf 1 2 3 4 5\nl 1 2\np 3\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\nf 2 4 3\n",
    ],
)
def test_the_line_reader_gives_trimeshs_triangles_for_what_the_fast_one_hands_back(tmp_path, text):
    from bake.io.obj import read_plain_obj

    path = tmp_path / "m.obj"
    path.write_text(text)
    assert read_plain_obj(path.read_bytes()) is None  # this file takes the line reader
    ours = load_mesh(path)
    theirs = trimesh.load(path, process=False)

    # The same triangles with the same winding; trimesh orders a quad's halves differently
    # (all first halves, then all second ones) and starts the second at another corner.
    def triangles(mesh):
        corners = [tuple(map(tuple, t)) for t in mesh.positions[mesh.faces].tolist()]
        return sorted(min(t[i:] + t[:i] for i in range(3)) for t in corners)

    assert triangles(ours) == triangles(trimesh_mesh(theirs))


def trimesh_mesh(loaded) -> Mesh:
    return Mesh(np.asarray(loaded.vertices), np.asarray(loaded.faces))


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 8\n", 4, "a face refers to vertex 8, the file has 3 vertices"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", 4, "a face refers to vertex 0 (OBJ counts from 1)"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 -4\n", 5, "a face refers to vertex -4, the file has 3 vertices"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999\n", 4, "vertex 99999999999, the file has 3"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/9 2/1 3/1\n", 4, "a face refers to texture coordinate 9, the file has none"),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/7 3/1\n",
            5,
            "texture coordinate 7, the file has 1 texture coordinate",
        ),
        ("v 0 0 0\nf -2 -1 1\n", 2, "a face refers to vertex -2, the file has 1 vertex before it"),
        ("v 0 0 0\nv 1 x 0\nv 0 1 0\nf 1 2 3\n", 2, "'x' is not a number"),
        ("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", 2, "a vertex needs 3 coordinates, this one has 2"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", 4, "a face needs 3 corners, this one has 2"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 a\n", 4, "'a' is not a vertex index"),
        ("v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 4\r\n", 4, "vertex 4, the file has 3"),
        ("\ufeffv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 4\n", 4, "vertex 4, the file has 3"),
    ],
)
def test_a_broken_obj_is_answered_with_its_line(tmp_path, text, line, words):
    path = tmp_path / "m.obj"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MeshError) as caught:
        load_mesh(path)
    message = str(caught.value)
    assert message.startswith(f"{path}:{line}: ") and words in message and "\n" not in message, message


def test_a_png_named_obj_is_not_an_obj(tmp_path):
    path = tmp_path / "image.obj"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(MeshError, match=r"image.obj: not an OBJ text file"):
        load_mesh(path)


def test_merged_objects_and_a_missing_material_library_are_said(tmp_path):
    from bake.io import load_clean

    path = tmp_path / "m.obj"
    path.write_text("mtllib gone.mtl\no a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\no b\nv 0 0 1\nf 1 2 4\n")
    _, cleaning = load_clean(path)
    assert any("2 objects (a, b) are merged into one mesh" in n for n in cleaning.notes)
    assert any("mtllib 'gone.mtl' not found" in n for n in cleaning.notes)
    (tmp_path / "sub").mkdir()
    inner = tmp_path / "sub" / "m.obj"
    inner.write_text("mtllib ../../etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert any("outside the file's folder" in n for n in load_clean(inner)[1].notes)


def test_the_fast_obj_reader_takes_indented_lines_crlf_and_comments(tmp_path):
    # trimesh loses the indented vertex here; the reader keeps every line.
    path = tmp_path / "m.obj"
    path.write_bytes(b"  v 0 0 0\n\tv 1 0 0\nv 0 1 0 \r\nv 1 1 0 # corner\n\n   f 1 2 3\r\nf 2 4 3")
    mesh = load_mesh(path)
    assert mesh.positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    assert mesh.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def _obj_numbers(form: str, count: int = 50_000) -> list[str]:
    rng = np.random.default_rng(1)
    if form == "doubles":  # any finite normal double, either sign, 17 digits
        bits = rng.integers(0x0010000000000000, 0x7FEFFFFFFFFFFFFF, count, dtype=np.uint64)
        return ["%.17g" % v for v in bits.view(np.float64) * np.where(rng.random(count) < 0.5, -1, 1)]
    if form == "19 digits":  # the most Lemire's algorithm takes, any exponent it takes
        m = rng.integers(10**18, 10**19 - 1, count, dtype=np.uint64).tolist()
        return [f"{a}e{b}" for a, b in zip(m, rng.integers(-320, 290, count).tolist(), strict=True)]
    if form == "halfway":  # midpoints between neighbouring doubles, and a 19th digit either side
        from decimal import Decimal, getcontext

        getcontext().prec = 60
        out = []
        for v in rng.normal(scale=10.0 ** rng.integers(-30, 30, count // 3), size=count // 3).tolist():
            mantissa, exponent = f"{(Decimal(v) + Decimal(float(np.nextafter(v, np.inf)))) / 2:.18e}".split("e")
            out += [f"{Decimal(mantissa) + d}e{exponent}" for d in (0, Decimal("1e-18"), Decimal("-1e-18"))]
        return out
    x = rng.normal(scale=10.0 ** rng.integers(-8, 8, count), size=count)
    return [form % v for v in x]


def _vertex_lines(numbers: list[str]) -> bytes:
    """An OBJ with `numbers` as its vertices' coordinates, three a line (zeros pad the last)."""
    padded = numbers + ["0"] * (-len(numbers) % 3)
    lines = [f"v {' '.join(padded[i : i + 3])}" for i in range(0, len(padded), 3)]
    return ("\n".join(lines) + "\nf 1 1 1\n").encode()


@pytest.mark.parametrize(
    "form", ["%.6f", "%.9g", "%g", "%.3e", "%+.4f", "%.0f", "%.15g", "%.17g", "doubles", "19 digits", "halfway"]
)
def test_obj_numbers_round_as_numpys_parser_rounds_them(form, monkeypatch):
    from bake.io import obj

    numbers = _obj_numbers(form)
    expected = np.fromstring((" ".join(numbers) + " ").encode(), dtype=np.float64, sep=" ")
    # bake's own parse, not numpy's: every one of these forms takes it.
    monkeypatch.setattr(obj, "_numpy_numbers", lambda tokens: pytest.fail(f"numpy parsed {tokens[:3]}"))
    got = obj.read_plain_obj(_vertex_lines(numbers))
    assert got is not None
    assert np.array_equal(got[0].reshape(-1)[: len(numbers)].view(np.uint64), expected.view(np.uint64))


@pytest.mark.parametrize(
    "numbers, expected",
    [
        (b"-0.0 .5 5. 1E3 +2 ", [-0.0, 0.5, 5.0, 1000.0, 2.0]),
        (b"1.0 nan 1e-310 12345678901234567890 ", [1.0, np.nan, 1e-310, 12345678901234567890.0]),  # numpy's parse
        (b"1.0 abc 2.0 ", None),
        (b"1.0 - 2.0 ", None),
        (b"1.0 1e 2.0 ", None),
        (b"1.0 2.0#3 4.0 ", None),
    ],
)
def test_obj_numbers_that_are_not_numbers_send_the_file_elsewhere(numbers, expected):
    from bake.io.obj import read_plain_obj

    got = read_plain_obj(_vertex_lines(numbers.decode().split()))
    if expected is None:
        assert got is None
    else:
        values = got[0].reshape(-1)[: len(expected)]
        assert np.array_equal(values, expected, equal_nan=True)
        assert np.signbit(values[0]) == np.signbit(expected[0])


def test_an_obj_read_in_parts_is_the_obj_read_whole(monkeypatch, tmp_path):
    from bake.io import obj

    # Two objects with vertices, uvs, normals and faces after each, relative indices in the
    # second, comments and blank lines: cut into runs and parts of a few lines, wherever the
    # cuts fall, and read from the file a run at a time.
    one = "# one\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n\nf 1/1/1 2/2/1 3/3/1\n"
    two = "o two\nv 5 0 0\nv 6 0 0\nv 5 1 0\nv 6 1 0\nvt 0.5 0\nvt 1 0.5\nvt 0.5 1\nvn 0 1 0\n"
    faces = "f -4/-3/-1 -3/-2/-1 -2/-1/-1\nf 5/4/2 7/5/2 6/6/2\n" * 3
    data = (one + two + faces).encode()
    path = tmp_path / "parts.obj"
    path.write_bytes(data)
    whole = obj.read_plain_obj(data)
    assert whole is not None
    for part, run in ((7, 1 << 20), (16, 64), (40, 24), (64, 100), (1 << 20, 8)):
        monkeypatch.setattr(obj, "_PART_BYTES", part)
        monkeypatch.setattr(obj, "_RUN_BYTES", run)  # 8 bytes: shorter than a line, the buffer grows
        monkeypatch.setattr("bake.parallel.default_threads", lambda: 8)
        runs = [r.tobytes() for r in obj._runs(path)]
        assert b"".join(runs) == data and all(r.endswith(b"\n") for r in runs)
        assert len(runs) > 1 or len(obj._line_parts(np.frombuffer(data, np.uint8), 8)) > 1
        survey = obj.survey_obj(path)
        assert survey.named == [b"o two\n"[:-1]]
        for split in (obj.read_plain_obj(data), obj.read_plain_obj(path), obj.read_plain_obj(path, survey)):
            assert split is not None
            for a, b in zip(whole, split, strict=True):
                assert (a is None and b is None) or np.array_equal(a, b)
    # A broken line in a later part still sends the file to the line reader.
    assert obj.read_plain_obj(data + b"f 1 2\n") is None
    assert obj.read_plain_obj(data.replace(b"v 6 1 0", b"v 6 1 x")) is None
    # As does an index 32-bit planes cannot hold (2**32 + 5 would wrap around to 5, a v here).
    assert obj.read_plain_obj(data.replace(b"f 5/4/2", b"f 4294967301/4/2")) is None
    # And so does a file that is not the file the survey counted.
    path.write_bytes(data + b"v 1 2 3\n")
    assert obj.read_plain_obj(path, survey) is None


def test_an_obj_with_materials_is_read_fast_as_the_line_reader_reads_it(monkeypatch, tmp_path):
    from bake.io import obj
    from bake.io.meshes import read_mesh

    # Faces before any usemtl, a material used twice, a name with a space and one with a comment
    # after it, a usemtl that no face follows: cut into parts of a few lines, so that the faces
    # ahead of each usemtl are counted across parts.
    (tmp_path / "lib.mtl").write_text("newmtl red\nKd 1 0 0\nnewmtl blue sky\nKd 0 0 1\n")
    grid = "".join(f"v {x} {y} 0\nvt {x / 4} {y / 4}\n" for y in range(5) for x in range(5))
    faces = [f"f {a}/{a} {a + 1}/{a + 1} {a + 5}/{a + 5}\n" for a in range(1, 20)]
    text = (
        "mtllib lib.mtl\n"
        + grid
        + "".join(faces[:3])
        + "usemtl red\n"
        + "".join(faces[3:9])
        + "  usemtl blue sky # the sky\n"
        + "".join(faces[9:14])
        + "usemtl red\n"
        + "".join(faces[14:])
        + "usemtl unused\n"
    )
    path = tmp_path / "m.obj"
    path.write_text(text)
    monkeypatch.setattr(obj, "_PART_BYTES", 40)
    monkeypatch.setattr(obj, "_RUN_BYTES", 200)
    monkeypatch.setattr("bake.parallel.default_threads", lambda: 4)
    fast, fast_notes = read_mesh(path)
    assert obj.read_plain_obj(path) is not None  # the fast reader's, not the line reader's
    monkeypatch.setattr(obj, "read_plain_obj", lambda *_: None)
    lines, line_notes = read_mesh(path)
    assert fast.face_material.tolist() == [-1] * 3 + [0] * 6 + [1] * 5 + [0] * 5
    assert [m.name for m in fast.materials] == ["red", "blue sky", "unused"] and fast_notes == line_notes
    assert fast.materials == lines.materials and np.array_equal(fast.face_material, lines.face_material)
    for a, b in zip((fast.positions, fast.faces, fast.uvs), (lines.positions, lines.faces, lines.uvs), strict=True):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("uvs", [False, True])
def test_an_obj_with_vertex_colours_is_read_fast_as_the_line_reader_reads_it(monkeypatch, tmp_path, uvs):
    from bake.io import obj
    from bake.io.meshes import read_mesh

    # `v x y z r g b` on every line, in parts of a few lines; a file where some v lines have no
    # colour (or a w) takes the line reader, which says so.
    rng = np.random.default_rng(uvs)
    rows = "".join(
        f"v {x} {y} 0 {r:.4f} {g:.4f} {b:.4f}\n"
        for (x, y), (r, g, b) in zip(
            [(x, y) for y in range(5) for x in range(5)], rng.random((25, 3)).tolist(), strict=True
        )
    )
    rows += "".join(f"vt {x / 4} {y / 4}\n" for y in range(5) for x in range(5)) if uvs else ""
    corner = "{0}/{0}" if uvs else "{0}"
    # Every vertex used (the line reader drops those no face uses; the fast one leaves that to clean).
    faces = "".join("f " + " ".join(corner.format(a + k) for k in (1, 2, 6)) + "\n" for a in range(20))
    path = tmp_path / "m.obj"
    path.write_text(rows + faces)
    monkeypatch.setattr(obj, "_PART_BYTES", 40)
    monkeypatch.setattr(obj, "_RUN_BYTES", 200)
    monkeypatch.setattr("bake.parallel.default_threads", lambda: 4)
    assert obj.read_plain_obj(path) is not None  # the fast reader's
    fast, fast_notes = read_mesh(path)
    with monkeypatch.context() as lines:
        lines.setattr(obj, "read_plain_obj", lambda *_: None)
        slow, slow_notes = read_mesh(path)
    assert fast.colors is not None and fast_notes == slow_notes
    for a, b in zip(
        (fast.positions, fast.faces, fast.uvs, fast.colors),
        (slow.positions, slow.faces, slow.uvs, slow.colors),
        strict=True,
    ):
        assert (a is None and b is None) or (a.dtype == b.dtype and np.array_equal(a, b))
    mixed = path.read_text().replace("v 1 0 0 ", "v 1 0 0 # ", 1)
    path.write_text(mixed)
    assert obj.read_plain_obj(path) is None
    mesh, notes = read_mesh(path)
    assert mesh.colors is None and any("more than 3 values" in n for n in notes)


def _split_by_dict(vi, ti, ni):
    """One vertex per distinct (v, vt, vn), in v order, ties by first use: the rule, plainly."""
    firsts: dict[tuple[int, int, int], int] = {}
    for c, key in enumerate(zip(vi.tolist(), ti.tolist(), ni.tolist(), strict=True)):
        firsts.setdefault(key, c)
    ordered = sorted(firsts, key=lambda k: (k[0], firsts[k]))
    number = {k: i for i, k in enumerate(ordered)}
    vertex = [number[k] for k in zip(vi.tolist(), ti.tolist(), ni.tolist(), strict=True)]
    return np.array(vertex), np.array([firsts[k] for k in ordered])


@pytest.mark.parametrize("walk", [True, False])
@pytest.mark.parametrize("spread", [2, 40, 5000])
@pytest.mark.parametrize("index", [np.int32, np.int64])
def test_corners_split_into_one_vertex_per_distinct_triple(spread, walk, index, monkeypatch):
    from bake.io import obj

    # Vertices with a few corners and vertices with 150 (a pole); indices near 2**22, where a
    # key packed as (vi * nt + ti) * nn + ni wraps around 2**64. Each vertex's corners found by
    # walking its v's vertices, and (a budget of no steps) by sorting them.
    monkeypatch.setattr(obj, "_WALK_BUDGET", 64 if walk else 0)
    rng = np.random.default_rng(spread)
    count, n = 2**22, 30_000
    vi = np.where(rng.random(n) < 0.5, rng.integers(0, 100, n), rng.integers(100, 5000, n)) * (count // 5000)
    if spread == 40:  # or 3,000 v lines of 10 corners each: up to 10 vertices a v line (room grown)
        count = 3000
        vi = rng.permutation(np.repeat(np.arange(count), 10))
    ti = count - 1 - rng.integers(0, spread, n)
    ni = rng.integers(0, 3, n) * (count // 4)
    v, vt, vn = rng.random((count, 3)), rng.random((count, 2)), rng.random((count, 3))
    for use_n in (True, False):  # without normals: split by v and vt only
        want_vertex, want_first = _split_by_dict(vi, ti, ni if use_n else np.zeros_like(ni))
        arrays = [v, vt, vn, vi.astype(index), ti.astype(index), ni.astype(index)]
        positions, faces, uvs, normals = obj._split_vertices(arrays, True, use_n)
        assert not arrays and faces.dtype == np.int64
        assert np.array_equal(faces.ravel(), want_vertex)
        assert np.array_equal(positions, v[vi[want_first]]) and np.array_equal(uvs, vt[ti[want_first]])
        assert normals is None if not use_n else np.array_equal(normals, vn[ni[want_first]])
        assert spread != 40 or len(positions) > 8 * count  # past the room first made, 1.125 a v line


def test_an_stl_is_welded_on_load_and_unwraps_as_its_obj_does(tmp_path):
    # STL is a triangle soup by design: unwelded, a 200-face simplification of it unwrapped into
    # 169 charts where the same mesh as OBJ gave 7, and was refused as "atlas does not fit".
    from bake.io import load_clean
    from bake.mesh import topology
    from bake.simplify import simplify
    from bake.unwrap import unwrap

    torus = shapes.bumpy_torus(faces=4000)
    write_obj(tmp_path / "t.obj", torus)
    trimesh.Trimesh(torus.positions, torus.faces, process=False).export(tmp_path / "t.stl")
    charts = []
    for name in ("t.obj", "t.stl"):
        mesh, _ = load_clean(tmp_path / name)
        assert topology(mesh).bodies == 1 and topology(mesh).boundary_edges == 0
        charts.append(unwrap(simplify(mesh, target_faces=200).mesh, size_px=256, padding_px=2).charts)
    # The welded vertex order (first use) differs from the OBJ's, so the collapse differs a little.
    assert abs(charts[0] - charts[1]) <= 2, charts


def test_as_read_gives_load_mesh_s_mesh_from_load_clean_s_answer(tmp_path):
    # A chain or a search reads the dense mesh once: the cleaned mesh serves as the mesh as read
    # where cleaning dropped nothing, and a file with something to drop is read again.
    from bake.io import as_read, load_clean

    torus = shapes.bumpy_torus(faces=400)
    write_obj(tmp_path / "clean.obj", torus)
    doubled = Mesh(torus.positions, np.concatenate([torus.faces, torus.faces[:3]]))
    write_obj(tmp_path / "doubled.obj", doubled)
    for name, faces in (("clean.obj", 400), ("doubled.obj", 403)):
        path = tmp_path / name
        loaded = load_clean(path)
        mesh, read = as_read(path, loaded), load_mesh(path)
        assert mesh.face_count == faces and loaded[0].face_count == 400
        assert np.array_equal(mesh.positions, read.positions) and np.array_equal(mesh.faces, read.faces)
        assert (mesh is loaded[0]) == (name == "clean.obj")


def _png_chunks(data):
    """[kind, body] of each chunk of the PNG bytes `data`, bodies as bytearrays, CRCs unchecked."""
    import struct

    at, out = 8, []
    while at + 8 <= len(data):
        length, kind = struct.unpack_from(">I4s", data, at)
        out.append([kind, bytearray(data[at + 8 : at + 8 + length])])
        at += 12 + length
    return out


def _png_file(chunks):
    """The PNG bytes of (kind, body) chunks, each given its CRC."""
    import struct
    import zlib

    return b"\x89PNG\r\n\x1a\n" + b"".join(
        struct.pack(">I", len(body)) + kind + bytes(body) + struct.pack(">I", zlib.crc32(kind + bytes(body)))
        for kind, body in chunks
    )


def _filter_types(path):
    """The filter type of each scanline of a plain PNG at `path`."""
    import struct
    import zlib

    chunks = _png_chunks(path.read_bytes())
    width, height, depth, colour = struct.unpack(">IIBB", next(b for k, b in chunks if k == b"IHDR")[:10])
    stride = 1 + width * {0: 1, 2: 3, 4: 2, 6: 4}[colour] * depth // 8
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    return {raw[y * stride] for y in range(height)}


@pytest.mark.parametrize("mode", ["L", "LA", "RGB", "RGBA", "I;16"])
def test_plain_pngs_read_as_openimageio_reads_them_to_the_bit(tmp_path, mode):
    from PIL import Image

    from bake.io.png import read_png

    # Noise beside smooth ramps, so that libpng (Pillow's writer) picks every filter type.
    rng = np.random.default_rng(7)
    y, x = np.mgrid[0:61, 0:67]
    ramp = (x * 3 + y * 2) % 256
    channels = {"L": 1, "LA": 2, "RGB": 3, "RGBA": 4, "I;16": 1}[mode]
    planes = [np.where(y % 7 < 3, rng.integers(0, 256, x.shape), (ramp + 40 * c) % 256) for c in range(channels)]
    if mode == "I;16":
        image = Image.fromarray((planes[0] * 257 + x).astype(np.uint16)).convert("I;16")
    else:
        image = Image.fromarray(np.stack(planes, axis=2).astype(np.uint8).squeeze(), mode=mode)
    path = tmp_path / "t.png"
    image.save(path, optimize=False)
    if mode in ("RGB", "RGBA"):
        assert len(_filter_types(path)) >= 3, _filter_types(path)
    _same_as_openimageio(path, read_png(path))


@pytest.mark.parametrize(("depth", "channels"), [(8, 3), (16, 4), (16, 1)])
def test_every_png_filter_type_reads_as_openimageio_reads_it(tmp_path, depth, channels):
    import struct
    import zlib

    from bake.io.png import read_png

    # Rows filtered by type 0, 1, 2, 3, 4, 0, ... by hand (the PNG specification's filters).
    rng = np.random.default_rng(3)
    height, width = 23, 19
    top = 255 if depth == 8 else 65535
    codes = rng.integers(0, top + 1, (height, width * channels))
    raw = codes.astype(">u2").view(np.uint8).reshape(height, -1) if depth == 16 else codes.astype(np.uint8)
    raw = raw.astype(np.int64)
    bpp = channels * depth // 8
    lines = []
    for y in range(height):
        kind = y % 5
        left = np.concatenate([np.zeros(bpp, np.int64), raw[y, :-bpp]])
        up = raw[y - 1] if y else np.zeros_like(raw[y])
        corner = np.concatenate([np.zeros(bpp, np.int64), up[:-bpp]])
        p = left + up - corner
        pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - corner)
        paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, corner))
        predicted = [0, left, up, (left + up) // 2, paeth][kind]
        lines.append(bytes([kind]) + ((raw[y] - predicted) % 256).astype(np.uint8).tobytes())

    colour = {1: 0, 3: 2, 4: 6}[channels]
    stream = zlib.compress(b"".join(lines))
    path = tmp_path / "filters.png"
    path.write_bytes(
        _png_file(
            [
                (b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)),
                (b"tEXt", b"Comment\0every filter"),
                (b"IDAT", stream[:40]),  # the stream split over two IDAT chunks
                (b"IDAT", stream[40:]),
                (b"IEND", b""),
            ]
        )
    )
    assert _filter_types(path) == {0, 1, 2, 3, 4}
    ours = read_png(path)
    _same_as_openimageio(path, ours)
    assert np.array_equal(ours, (codes.reshape(height, width, channels) * np.float32(1 / top)).astype(np.float32))


def _same_as_openimageio(path, ours):
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    spec = inp.spec()
    theirs = np.asarray(inp.read_image(format=oiio.FLOAT), np.float32).reshape(spec.height, spec.width, -1)
    inp.close()
    assert ours is not None and ours.shape == theirs.shape
    assert np.array_equal(ours.view(np.uint32), theirs.view(np.uint32))


def test_other_pngs_are_left_to_openimageio_and_broken_ones_refused(tmp_path):
    from PIL import Image

    from bake.io.png import read_png

    rgb = np.random.default_rng(1).integers(0, 256, (9, 11, 3)).astype(np.uint8)
    Image.fromarray(rgb).convert("P").save(tmp_path / "palette.png")
    Image.fromarray(rgb[..., 0] > 128).save(tmp_path / "bits.png")
    for name in ("palette.png", "bits.png"):
        assert read_png(tmp_path / name) is None
        assert read_image(tmp_path / name).shape[:2] == (9, 11)  # OpenImageIO reads them
    # Adam7 interlacing (Pillow writes none): the header says so, and that is enough.
    Image.fromarray(rgb).save(tmp_path / "plain.png")
    chunks = _png_chunks((tmp_path / "plain.png").read_bytes())
    chunks[0][1][12] = 1  # IHDR's interlace method
    (tmp_path / "interlaced.png").write_bytes(_png_file(chunks))
    assert read_png(tmp_path / "interlaced.png") is None
    (tmp_path / "text.png").write_text("not a png")
    assert read_png(tmp_path / "text.png") is None
    Image.fromarray(rgb).save(tmp_path / "good.png")
    data = (tmp_path / "good.png").read_bytes()
    idat = data.index(b"IDAT")
    for name, broken, words in (
        ("crc.png", data[: idat + 6] + bytes([data[idat + 6] ^ 1]) + data[idat + 7 :], "IDAT chunk's CRC is wrong"),
        ("short.png", data[: idat + 20], "runs past the end of the file"),
        (
            "header.png",
            _png_file([(k, b[:12] if k == b"IHDR" else b) for k, b in _png_chunks(data)]),
            "IHDR chunk holds 12 bytes",
        ),
    ):
        (tmp_path / name).write_bytes(broken)
        with pytest.raises(BakeError, match=f"{name}: cannot read image: .*{words}"):
            read_image(tmp_path / name)


def test_mutated_pngs_read_or_are_refused_in_their_own_terms(tmp_path):
    import random

    from PIL import Image

    # Mutations past the CRCs too (each chunk's CRC recomputed), so that the header's fields,
    # the zlib stream and the filter bytes are what the reader meets.
    rng = random.Random(2026)
    sources = []
    write_png16(tmp_path / "n.png", np.random.default_rng(0).random((9, 13, 3)).astype(np.float32))
    sources.append((tmp_path / "n.png").read_bytes())
    Image.fromarray(np.random.default_rng(1).integers(0, 256, (7, 5, 4)).astype(np.uint8)).save(tmp_path / "c.png")
    sources.append((tmp_path / "c.png").read_bytes())

    outcomes = {"read": 0, "refused": 0}
    for case in range(300):
        data = rng.choice(sources)
        parts = _png_chunks(data)
        kind_of_change = case % 3
        if kind_of_change == 0:  # a byte of a chunk's body, CRC recomputed
            kind, body = rng.choice([p for p in parts if p[1]])
            body[rng.randrange(len(body))] = rng.randrange(256)
            data = _png_file(parts)
        elif kind_of_change == 1:  # a byte anywhere, CRCs as they were
            raw = bytearray(data)
            raw[rng.randrange(8, len(raw))] ^= 1 << rng.randrange(8)
            data = bytes(raw)
        else:  # cut short
            data = data[: rng.randrange(8, len(data))]
        path = tmp_path / f"m{case}.png"
        path.write_bytes(data)
        try:
            image = read_image(path)
        except BakeError as exc:
            assert str(exc).startswith(f"{path}: "), exc
            outcomes["refused"] += 1
        else:
            assert image.dtype == np.float32 and image.ndim == 3
            outcomes["read"] += 1
    assert outcomes["read"] and outcomes["refused"], outcomes


def test_a_texture_outside_the_mesh_folder_is_refused_and_a_link_there_said_so(tmp_path):
    from bake.io import load_clean, write_png8_srgb

    outside, folder = tmp_path / "library", tmp_path / "asset"
    outside.mkdir()
    folder.mkdir()
    write_png8_srgb(outside / "skin.png", np.full((4, 4, 3), 0.5))
    square = shapes.plane(cells=1)
    write_obj(folder / "m.obj", square.__class__(square.positions, square.faces, uvs=square.positions[:, :2]))
    text = (folder / "m.obj").read_text()
    (folder / "m.obj").write_text("mtllib m.mtl\nusemtl a\n" + text)
    (folder / "m.mtl").write_text("newmtl a\nmap_Kd ../library/skin.png\n")
    with pytest.raises(MeshError, match=r"m.mtl:2: map_Kd '../library/skin.png' lies outside the mesh's folder"):
        load_clean(folder / "m.obj")
    # A link beside the mesh to a file elsewhere (a shared texture library) is refused too, said so.
    (folder / "skin.png").symlink_to(outside / "skin.png")
    (folder / "m.mtl").write_text("newmtl a\nmap_Kd skin.png\n")
    expected = f"map_Kd 'skin.png' is a symbolic link to {outside / 'skin.png'}, outside the mesh's folder"
    with pytest.raises(MeshError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        load_clean(folder / "m.obj")
