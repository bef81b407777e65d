"""Stage by stage on tiny hand-built meshes: mesh, io, simplify, unwrap, texels, raycast."""

import numpy as np
import OpenImageIO as oiio
import pytest
import trimesh
from conftest import angle_deg

from bake.errors import MeshError, UVError
from bake.io import load_mesh, read_image, write_exr, write_obj, write_png16
from bake.mesh import (
    Mesh,
    Topology,
    clean,
    face_normals,
    smooth_normals,
    surface_samples,
    topology,
    validate,
    weld_by_position,
)
from bake.raycast import build_scene, cast, hit_points
from bake.simplify import _budgets, _drop_fins, fit_to_surface, simplify, target_face_count
from bake.texels import texel_samples
from bake.unwrap import check_uvs, unwrap
from fixtures import shapes

TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize(
    ("positions", "faces", "message"),
    [
        (TRI, np.zeros((0, 3), np.int64), "no faces"),
        (TRI, np.array([[0, 1]]), "triangles"),
        (np.where(np.arange(9).reshape(3, 3) == 4, np.inf, TRI), np.array([[0, 1, 2]]), "non-finite"),
        (TRI, np.array([[0, 1, 3]]), "face 0 uses vertex 3, but the mesh has 3 vertices"),
    ],
)
def test_validate_names_the_problem(positions, faces, message):
    with pytest.raises(MeshError, match=message):
        validate(Mesh(positions, faces), "m.obj")


def test_clean_drops_degenerate_and_back_to_back_faces_and_keeps_order():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]])
    f = np.array([[0, 1, 2], [1, 3, 2], [2, 1, 0], [0, 1, 4], [1, 1, 3]])
    out, info = clean(Mesh(p, f))
    assert info.degenerate_faces == 2 and info.duplicate_faces == 1 and info.unreferenced_vertices == 1
    assert out.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_smooth_normals_do_not_crack_at_uv_seams():
    sphere = shapes.uv_sphere(rings=24)  # split along the u = 0 seam
    n = smooth_normals(sphere.positions, sphere.faces)
    seam = np.isclose(sphere.positions[:, 1], 0.0) & (sphere.positions[:, 0] > 0)
    left, right = seam & (sphere.uvs[:, 0] == 0.0), seam & (sphere.uvs[:, 0] == 1.0)
    assert left.sum() == right.sum() > 10
    assert np.array_equal(n[left], n[right])  # the two sides of the seam: identical normals
    # A unit sphere's normal is its point; one diagonal per quad tilts it by up to half a ring (3.75 deg).
    assert angle_deg(n, sphere.positions).max() < 3.76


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
    assert np.array_equal(back.positions, mesh.positions) and np.array_equal(back.uvs, mesh.uvs)
    assert np.allclose(back.normals, mesh.normals, atol=1e-15)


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


def test_simplify_reaches_the_target_and_leaves_no_duplicates(torus):
    dense = torus
    low = simplify(dense, target_faces=1000).mesh
    assert 900 <= low.face_count <= 1000
    _, info = clean(low)
    assert info.degenerate_faces == info.duplicate_faces == 0
    assert target_face_count(20_000, ratio=0.05) == 1000
    with pytest.raises(ValueError, match="`ratio`") as refused:
        target_face_count(100, ratio=2.0)
    # A bad argument is the caller's error, not a bad mesh.
    assert not isinstance(refused.value, MeshError)


def _radial_offsets(mesh: Mesh) -> np.ndarray:
    """Distance from the unit sphere of points spread over `mesh`, signed outward."""
    return np.linalg.norm(surface_samples(mesh, 50_000, np.random.default_rng(1)), axis=1) - 1.0


def test_fit_moves_an_inscribed_sphere_onto_the_sphere_and_keeps_it_closed():
    # A coarse uv sphere has its vertices on the unit sphere and its faces inside it; the
    # least-squares fit to a fine one pushes it out until the surface straddles the sphere.
    dense, coarse = shapes.uv_sphere(rings=96), shapes.uv_sphere(rings=8)
    fitted, fit = fit_to_surface(coarse, dense)
    before, after = _radial_offsets(coarse), _radial_offsets(fitted)
    assert before.mean() < -0.02 and abs(after.mean()) < 0.05 * abs(before.mean())
    assert np.sqrt((after**2).mean()) < 0.4 * np.sqrt((before**2).mean())
    assert fit.rms_after < 0.4 * fit.rms_before and fit.damped_vertices == 0
    # Same faces; the seam's split vertices still share their positions; no face turned over.
    assert np.array_equal(fitted.faces, coarse.faces) and np.array_equal(fitted.uvs, coarse.uvs)
    assert np.array_equal(weld_by_position(fitted.positions), weld_by_position(coarse.positions))
    turned = (face_normals(fitted.positions, fitted.faces) * face_normals(coarse.positions, coarse.faces)).sum(axis=1)
    assert turned.min() > 0
    again, _ = fit_to_surface(coarse, dense, threads=1)  # the default splits the queries over 2+
    assert np.array_equal(again.positions, fitted.positions)


def test_simplify_fits_by_default_and_lowers_the_deviation(torus):
    from bake.metrics import deviation

    dense = torus
    raw = simplify(dense, target_faces=1000, fit=False)
    fitted = simplify(dense, target_faces=1000)
    assert raw.fit is None and fitted.fit is not None
    assert np.array_equal(raw.mesh.faces, fitted.mesh.faces)
    d_raw, d_fit = deviation(dense, raw.mesh), deviation(dense, fitted.mesh)
    assert d_fit["rms"] < 0.9 * d_raw["rms"], (d_raw["rms"], d_fit["rms"])
    assert fitted.fit.rms_after < fitted.fit.rms_before


def test_unwrap_fits_the_texture_with_square_texels_and_a_gutter(torus):
    low = simplify(torus, target_faces=1000).mesh
    result = unwrap(low, size_px=256, padding_px=4)
    uv = result.mesh.uvs
    assert uv.min() >= 0 and uv.max() <= 1
    assert max(result.atlas_px) <= 256 and max(result.atlas_px) >= 0.9 * 256
    # Split vertices keep the position and normal of the vertex they came from.
    assert np.array_equal(result.mesh.positions, low.positions[result.source_vertex])
    check_uvs(result.mesh, "low")
    with pytest.raises(UVError, match="no texture coordinates"):
        check_uvs(low, "low.obj")


def test_texels_of_a_tiled_square_are_each_claimed_exactly_once():
    # 32 x 32 quads, each split in two, tile [0, 1]^2; texel centres fall on shared edges.
    grid = shapes.plane(cells=32)
    samples = texel_samples(grid, size_px=64, samples=1)
    assert len(samples.texel) == 64 * 64 and len(np.unique(samples.texel)) == 64 * 64
    assert samples.overlapping == 0
    ss = texel_samples(grid, size_px=64, samples=4)
    assert len(ss.texel) == 4 * 64 * 64 and np.bincount(ss.texel).max() == 4
    # Barycentrics rebuild the texel centre.
    uv = (grid.uvs[grid.faces[samples.face]] * samples.barycentric[:, :, None]).sum(axis=1)
    row, col = np.divmod(samples.texel, 64)
    assert np.allclose(uv, np.stack([(col + 0.5) / 64, 1 - (row + 0.5) / 64], axis=1), atol=1e-12)


def test_texels_overlap_is_counted_and_given_to_the_first_face():
    stacked = shapes.plane(cells=1)
    twice = Mesh(stacked.positions, np.concatenate([stacked.faces, stacked.faces]), stacked.uvs)
    samples = texel_samples(twice, size_px=16)
    assert samples.overlapping == 256 and samples.face.max() == 1


def test_every_ray_from_inside_a_closed_sphere_hits_even_at_vertices():
    rng = np.random.default_rng(7)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    jitter = sphere.vertices * (1 + 0.02 * rng.standard_normal((len(sphere.vertices), 1)))
    mesh = Mesh(jitter, np.asarray(sphere.faces, np.int64))
    scene = build_scene(mesh)
    directions = jitter / np.linalg.norm(jitter, axis=1, keepdims=True)  # aimed at every vertex
    hits = cast(scene, np.zeros_like(directions), directions)
    assert (hits.face >= 0).all()
    points = hit_points(scene, hits)
    assert np.abs(np.linalg.norm(points, axis=1) - np.linalg.norm(jitter, axis=1)).max() < 1e-5


def test_a_ray_leaving_a_hit_point_misses_its_own_face():
    plane = shapes.plane(cells=1)
    scene = build_scene(plane)
    hits = cast(scene, [[0.3, 0.4, 0.0 + 1e-6]], [[0.0, 0.0, 1.0]])
    assert hits.face[0] == -1 and np.isinf(hits.distance[0])
    hits = cast(scene, [[0.3, 0.4, 1.0]], [[0.0, 0.0, -1.0]], max_distance=0.5)
    assert hits.face[0] == -1


@pytest.mark.parametrize(
    "text",
    [
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nf 1/1 2/2 3/3\nf -3/-3 -1/-1 -2/-2\n",
        "# c\no a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvn 0 0 1\ns 1\nf 1//1 2//1 3//1\ng b\nf 2//1 4//1 3//1\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1\nf 2/2/1 4/1/1 3/3/1\n",
        # Vertex colours and a quad: the fast reader hands the file to trimesh.
        "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nv 1 1 0 1 1 1\nf 1 2 4 3\n",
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


def test_the_fast_obj_reader_takes_indented_lines_crlf_and_comments(tmp_path):
    # trimesh loses the indented vertex here; the reader keeps every line.
    path = tmp_path / "m.obj"
    path.write_bytes(b"  v 0 0 0\n\tv 1 0 0\nv 0 1 0 \r\nv 1 1 0 # corner\n\n   f 1 2 3\r\nf 2 4 3")
    mesh = load_mesh(path)
    assert mesh.positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    assert mesh.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def _split_into_sectors(mesh: Mesh, sectors: int) -> Mesh:
    """`mesh` with each vertex copied once per sector (by the angle of face centres around z)
    that uses it: the vertex list of an unwrapped, textured file, seams at every sector edge."""
    centre = mesh.positions[mesh.faces].mean(axis=1)
    sector = (np.floor((np.arctan2(centre[:, 1], centre[:, 0]) + np.pi) / (2 * np.pi) * sectors) % sectors).astype(
        np.int64
    )
    keys = mesh.faces * sectors + sector[:, None]
    unique, inverse = np.unique(keys.ravel(), return_inverse=True)
    return Mesh(positions=mesh.positions[unique // sectors], faces=inverse.reshape(-1, 3))


def test_simplify_keeps_a_mesh_split_at_seams_whole(torus):
    # Split at 12 seams the vertex list falls apart, but the surface is one closed body: the
    # simplifier must see the surface (unwelded, the collapse opened every seam into a crack).
    dense = _split_into_sectors(torus, 12)
    shape = topology(dense)
    assert (shape.bodies, shape.boundary_edges, shape.nonmanifold_edges) == (1, 0, 0)
    assert dense.vertex_count > len(np.unique(weld_by_position(dense.positions)))  # split indeed
    for target in (2_000, 400, 100):
        low = simplify(dense, target_faces=target, fit=False).mesh
        after = topology(low)
        assert (after.bodies, after.boundary_edges, after.nonmanifold_edges) == (1, 0, 0), (target, after)
        # Within 1 % of the target, or a face (a closed mesh has an even face count).
        assert abs(low.face_count - target) <= max(1, 0.01 * target), (target, low.face_count)


def test_simplify_keeps_every_separate_part():
    # Thirty spheres of three sizes: one budget shared in proportion to faces, none dropped.
    spheres = [shapes.uv_sphere(rings=r) for r in (6, 12, 24) for _ in range(10)]
    offsets = np.cumsum([0] + [s.vertex_count for s in spheres])
    dense = Mesh(
        positions=np.concatenate([s.positions + (3.0 * i, 0.0, 0.0) for i, s in enumerate(spheres)]),
        faces=np.concatenate([s.faces + o for s, o in zip(spheres, offsets, strict=False)]),
    )
    assert topology(dense).bodies == 30
    for target in (3_000, 400, 120):
        low = simplify(dense, target_faces=target, fit=False).mesh
        shape = topology(low)
        assert (shape.bodies, shape.boundary_edges, shape.nonmanifold_edges) == (30, 0, 0), (target, shape)
        assert abs(low.face_count - target) <= max(1, 0.01 * target), (target, low.face_count)
    # Below four faces a sphere the target cannot be met without dropping parts: each keeps four.
    low = simplify(dense, target_faces=60, fit=False).mesh
    assert topology(low).bodies == 30 and low.face_count == 120


def test_budgets_add_up_within_floors_and_counts():
    counts = np.array([1000, 100, 10, 3])
    budget = _budgets(counts, np.full(4, 4), 200)
    assert budget.sum() == 200 and (budget <= counts).all() and (budget >= np.minimum(counts, 4)).all()
    assert budget[0] > budget[1] > budget[2]
    assert np.array_equal(_budgets(counts, np.full(4, 4), 5), [4, 4, 4, 3])  # floors exceed the target
    assert np.array_equal(_budgets(counts, np.full(4, 4), 5_000), counts)


def test_fins_go_both_faces_and_duplicates_in_one_winding_stay():
    faces = np.array([[0, 1, 2], [2, 1, 0], [1, 2, 3], [3, 1, 2], [4, 5, 6]])
    # (0 1 2) and (2 1 0) are back to back; (1 2 3) and (3 1 2) are one face twice.
    assert _drop_fins(faces).tolist() == [[1, 2, 3], [3, 1, 2], [4, 5, 6]]


def test_topology_welds_by_position_and_counts_boundaries():
    square = shapes.plane(cells=2)  # 8 triangles, a boundary of 8 edges
    assert topology(square) == Topology(bodies=1, boundary_edges=8, nonmanifold_edges=0)
    centred = Mesh(positions=square.positions - (0.5, 0.5, 0.0), faces=square.faces)
    split = _split_into_sectors(centred, 4)  # vertices split, surface the same
    assert split.vertex_count > square.vertex_count and topology(split) == topology(square)
    apart = Mesh(
        positions=np.concatenate([square.positions, square.positions + (2.0, 0.0, 0.0)]),
        faces=np.concatenate([square.faces, square.faces + square.vertex_count]),
    )
    assert topology(apart).bodies == 2 and topology(apart).boundary_edges == 16
    fin = Mesh(positions=square.positions, faces=np.concatenate([square.faces, square.faces[:1, ::-1]]))
    # The reversed copy of a corner face: its two inner edges now have three faces, its outer
    # edge two.
    assert topology(fin) == Topology(bodies=1, boundary_edges=7, nonmanifold_edges=2)
    sphere = shapes.uv_sphere(rings=8)
    assert topology(sphere) == Topology(bodies=1, boundary_edges=0, nonmanifold_edges=0)


def test_unwrap_fits_many_charts_into_a_small_texture():
    # Forty separate spheres give far more charts than 64 px hold with 4 px gutters at their
    # first packing: the charts shrink, then the packing gutter narrows, and the atlas fits.
    spheres = [shapes.uv_sphere(rings=6) for _ in range(40)]
    offsets = np.cumsum([0] + [s.vertex_count for s in spheres])
    low = Mesh(
        positions=np.concatenate([s.positions + (3.0 * i, 0.0, 0.0) for i, s in enumerate(spheres)]),
        faces=np.concatenate([s.faces + o for s, o in zip(spheres, offsets, strict=False)]),
    )
    result = unwrap(low, size_px=64, padding_px=4)
    assert result.charts >= 40 and max(result.atlas_px) <= 64
    assert result.mesh.uvs.min() >= 0 and result.mesh.uvs.max() <= 1
    assert 0 < result.gutter_px <= 4
    print(f"{result.charts} charts at 64 px: gutter {result.gutter_px:.2f} px")
