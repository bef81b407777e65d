"""Thickness, bent normal, position and material ID maps against analytic truth."""

import json
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from conftest import angle_deg

from bake.io import read_image, to_srgb
from bake.maps import bake_maps, kind_of
from bake.maps.kind import Chunk, EncodeOptions
from bake.maps.material_id import NO_MATERIAL, material_colour, material_colours
from bake.maps.padding import dilate
from bake.material import Material
from bake.mesh import Mesh, diagonal, with_smooth_normals
from bake.pipeline import _write_output, run
from bake.raycast import build_scene
from bake.settings import BakeSettings
from bake.simplify import simplify
from bake.texels import texel_samples
from bake.unwrap import unwrap
from fixtures import shapes

MORE_MAPS = ("thickness", "bent_normal", "position", "material_id")


def _quads(*quads: tuple[Any, Any]) -> Mesh:
    """Flat quads (corners counter-clockwise seen from the normal's side) with their own vertices
    and face normals: no smoothing across their edges, as `smooth_normals` would weld them."""
    positions = np.concatenate([np.asarray(c, np.float64) for c, _ in quads])
    normals = np.concatenate([np.tile(np.asarray(n, np.float64), (4, 1)) for _, n in quads])
    faces = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * i for i in range(len(quads))])
    return Mesh(positions, faces, normals=normals)


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Mesh:
    """A closed box, flat-shaded, faces wound outward."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return _quads(
        ([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], [0, 0, 1]),
        ([[x0, y0, z0], [x0, y1, z0], [x1, y1, z0], [x1, y0, z0]], [0, 0, -1]),
        ([[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]], [1, 0, 0]),
        ([[x0, y0, z0], [x0, y0, z1], [x0, y1, z1], [x0, y1, z0]], [-1, 0, 0]),
        ([[x0, y1, z0], [x0, y1, z1], [x1, y1, z1], [x1, y1, z0]], [0, 1, 0]),
        ([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]], [0, -1, 0]),
    )


def _square(z: float = 0.0, half: float = 0.5, centre: float = 0.0) -> Mesh:
    """The low-poly: a square facing +z, uvs spanning [0, 1]^2."""
    low = shapes.plane(cells=2)
    positions = np.column_stack([(low.positions[:, :2] - 0.5) * 2 * half + centre, np.full(len(low.positions), z)])
    return Mesh(positions, low.faces, uvs=low.uvs)


def test_winding_of_the_hand_built_meshes_matches_their_normals():
    for mesh in (_box((0, 0, 0), (1, 2, 3)), _corner()):
        p = mesh.positions[mesh.faces]
        cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert (np.einsum("ij,ij->i", cross, mesh.normals[mesh.faces[:, 0]]) > 0).all()


def test_thickness_of_a_slab_is_its_width():
    # The bound: within 1 % of the width in the middle of the face. Each ray's distance
    # is projected on the inverted normal, so a slab gives w for every ray of the cone.
    width = 0.2
    dense = _box((-2, -2, -width / 2), (2, 2, width / 2))
    low = _square(z=width / 2)
    samples = texel_samples(low, size_px=32, samples=4)
    maps = bake_maps(build_scene(dense), low, samples, max_front=0.01, max_back=0.01, maps=("thickness",))
    error = np.abs(maps.thickness[maps.covered] / width - 1)
    print(f"slab thickness: max error {100 * error.max():.5f}% of the width over {maps.covered.sum()} texels")
    assert maps.covered.all() and error.max() < 0.01


def test_thickness_of_a_sphere_is_the_cone_mean_of_its_chords():
    # From a point of a sphere of radius R, a ray at angle a to the inward normal meets the far
    # side after the chord 2 R cos a, projected 2 R cos^2 a; with sin^2 a uniform in
    # [0, sin^2 30 deg] (the cone, cosine-weighted) its mean is R (2 - sin^2 30 deg) = 1.75 R.
    # 16 stratified rays give each sample's sin^2 mean within 1 / 32 of the cone's: up to
    # 0.9 % per texel, unbiased over texels; the 128-ring sphere is inscribed within 0.03 %.
    dense = with_smooth_normals(shapes.uv_sphere(rings=128))
    low = shapes.uv_sphere(rings=16)
    samples = texel_samples(low, size_px=64, samples=1)
    maps = bake_maps(build_scene(dense), low, samples, max_front=0.05, max_back=0.05, maps=("thickness",))
    ratio = maps.thickness[maps.covered] / 1.75
    mean_error, worst = abs(float(ratio.mean()) - 1), float(np.abs(ratio - 1).max())
    print(f"sphere thickness / 1.75 R: mean {ratio.mean():.5f}, worst texel {100 * worst:.3f}% off")
    assert mean_error < 0.002 and worst < 0.01


def test_thickness_of_an_open_sheet_is_the_diagonal_and_its_png_is_normalised(tmp_path):
    # Nothing behind a lone sheet: every ray misses and counts as the dense mesh's diagonal.
    dense = shapes.plane(cells=4)
    low = shapes.plane(cells=1)
    maps = bake_maps(
        build_scene(dense), low, texel_samples(low, size_px=16), max_front=0.01, max_back=0.01, maps=("thickness",)
    )
    assert np.allclose(maps.thickness[maps.covered], diagonal(dense), rtol=1e-6)
    kind = kind_of("thickness")
    image = maps.thickness.copy()
    image[4:8, 4:8] *= 0.25  # some texels thinner than others
    outputs = kind.encode(image, maps.covered, EncodeOptions())
    for output in outputs:
        _write_output(tmp_path, output)
    png = read_image(tmp_path / "thickness.png")[:, :, 0]
    record = {o.name: o.record for o in outputs}["thickness.png"]
    assert record["range"] == [0.0, pytest.approx(diagonal(dense), rel=1e-6)]
    assert np.allclose(png, image / record["range"][1], atol=0.5 / 65535)
    assert np.array_equal(kind.decode(tmp_path, {}), image)


def _onto_plane(dense: Mesh, maps: tuple[str, ...], ao_rays: int, ao_distance: float) -> Any:
    """`dense` baked onto the unit square (two by two cells) at 32 px, 4 samples a texel."""
    low = with_smooth_normals(shapes.plane(cells=2))
    samples = texel_samples(low, size_px=32, samples=4)
    return bake_maps(
        build_scene(dense),
        low,
        samples,
        max_front=0.01,
        max_back=0.01,
        maps=maps,
        ao_rays=ao_rays,
        ao_distance=ao_distance,
    )


def test_bent_normal_of_an_open_plane_is_its_normal():
    # Every ray is open: the mean of 256 stratified cosine-weighted directions per sample.
    maps = _onto_plane(shapes.plane(cells=4), ("bent_normal",), ao_rays=256, ao_distance=1.0)
    error = angle_deg(maps.bent_normal[maps.covered], np.array([0.0, 0.0, 1.0]))
    print(f"open plane bent normal: p50 {np.median(error):.3f}, max {error.max():.3f} deg from the normal")
    assert maps.covered.all() and error.max() < 1.0


def test_texels_over_a_hole_take_the_low_polys_normal_and_point():
    # Over a hole in the dense mesh every ray misses: normal_os and bent_normal held the zero
    # vector there (a NaN in a shader once normalised), where normal_ts holds the flat normal.
    dense = shapes.plane(cells=16)
    centre = dense.positions[dense.faces].mean(axis=1)
    hole = (np.abs(centre[:, 0] - 0.5) < 0.25) & (np.abs(centre[:, 1] - 0.5) < 0.25)
    dense = Mesh(dense.positions, dense.faces[~hole], uvs=dense.uvs)
    maps = _onto_plane(dense, ("normal_os", "bent_normal", "position", "normal_ts"), ao_rays=16, ao_distance=0.5)
    missed = maps.in_atlas & ~maps.covered
    assert missed.sum() >= 10 * 10  # the hole's 16 x 16 texels, less their edges
    up = np.array([0.0, 0.0, 1.0], np.float32)
    for name in ("normal_os", "bent_normal", "normal_ts"):
        np.testing.assert_allclose(getattr(maps, name)[missed], np.broadcast_to(up, (missed.sum(), 3)), atol=1e-6)
    # The texel centres on the low-poly (uvs = (x, y), row 0 at v = 1).
    rows, columns = np.nonzero(missed)
    expected = np.stack([(columns + 0.5) / 32, 1.0 - (rows + 0.5) / 32, np.zeros(len(rows))], axis=1)
    np.testing.assert_allclose(maps.position[missed], expected, atol=1e-6)


WALL_HEIGHT = 1.5


def _corner() -> Mesh:
    """A floor (z = 0, x 0..3, y -1..2) and a wall standing on its edge x = 0, facing +x."""
    floor = ([[0, -1, 0], [3, -1, 0], [3, 2, 0], [0, 2, 0]], [0, 0, 1])
    wall = ([[0, -1, 0], [0, 2, 0], [0, 2, WALL_HEIGHT], [0, -1, WALL_HEIGHT]], [1, 0, 0])
    return _quads(floor, wall)


def _corner_reference(points, reach: float, rays: int, seed: int):
    """Mean open direction at floor points beside `_corner`'s wall, apart from Embree and ao.py:
    independent uniform cosine-weighted directions, occlusion by the wall rectangle in closed form."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(points)
    for i, (x, y, _) in enumerate(points):
        u1, u2 = rng.random(rays), rng.random(rays)
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        d = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], axis=1)
        toward = d[:, 0] < 0
        t = np.full(rays, np.inf)
        t[toward] = x / -d[toward, 0]  # where the ray reaches the wall's plane
        yy, zz = y + t * d[:, 1], t * d[:, 2]
        occluded = (t <= reach) & (yy >= -1) & (yy <= 2) & (zz <= WALL_HEIGHT)
        mean = d[~occluded].sum(axis=0)
        out[i] = mean / np.linalg.norm(mean)
    return out


def test_bent_normal_beside_a_wall_leans_away_from_it():
    # At the foot of an endless wall the open directions are the quarter of the cosine-weighted
    # hemisphere facing away from it: their mean leans atan(2 / pi) = 32.48 deg from the normal,
    # away from the wall. Here the wall is finite and the reach 1, so the truth along the middle
    # row of texels comes from a 200,000-ray reference; the bake's 256 rays per texel scatter by
    # about 0.4 deg (p50), so 2 deg is the bound.
    dense = _corner()
    low = _square(half=0.5, centre=0.5)  # the floor's x 0..1, y 0..1
    size = 32
    samples = texel_samples(low, size_px=size, samples=1)
    maps = bake_maps(
        build_scene(dense),
        low,
        samples,
        max_front=0.01,
        max_back=0.01,
        maps=("bent_normal",),
        ao_rays=256,
        ao_distance=1.0,
    )
    row = size // 2
    baked = maps.bent_normal[row].astype(np.float64)
    x = (np.arange(size) + 0.5) / size
    points = np.column_stack([x, np.full(size, 1 - (row + 0.5) / size), np.zeros(size)])
    truth = _corner_reference(points, 1.0, 200_000, seed=3)
    error = angle_deg(baked, truth)
    lean = np.degrees(np.arctan2(baked[:, 0], baked[:, 2]))  # toward +x, away from the wall
    endless = np.degrees(np.arctan(2 / np.pi))
    print(
        f"bent normal beside a wall: {lean[0]:.2f} deg at x = {x[0]:.4f} (endless wall {endless:.2f}), "
        f"{lean[-1]:.2f} deg at x = {x[-1]:.3f}; against the reference max {error.max():.3f} deg"
    )
    assert abs(lean[0] - endless) < 2.0
    assert error.max() < 2.0
    assert np.abs(baked[:, 1]).max() < 0.05  # no lean along the wall
    assert lean[-1] < lean[0] - 20  # farther from the wall, less lean


def test_position_is_the_hit_point(tmp_path):
    # Rebuilt from the hit's barycentrics, against the driver's ray point; both are texel means.
    dense = with_smooth_normals(shapes.bumpy_torus(faces=20_000))
    low = unwrap(simplify(dense, target_faces=500).mesh, size_px=64, padding_px=2).mesh
    samples = texel_samples(low, size_px=64, samples=4)
    maps = bake_maps(
        build_scene(dense), low, samples, max_front=0.05, max_back=0.05, maps=("position",), keep_hit_points=True
    )
    c = maps.covered
    error = np.abs(maps.position[c] - maps.hit_points[c]).max() / diagonal(dense)
    print(f"position against the hit points: max {error:.2e} of the diagonal")
    assert error < 1e-6 and (maps.position[~c] == 0).all()
    kind = kind_of("position")
    outputs = kind.encode(maps.position, c, EncodeOptions())
    for output in outputs:
        _write_output(tmp_path, output)
    assert np.array_equal(kind.decode(tmp_path, {}), maps.position)
    record = {o.name: o.record for o in outputs}["position.png"]
    lo, size = np.asarray(record["min"]), np.asarray(record["size"])
    assert np.allclose(lo, maps.position[c].min(axis=0)) and np.allclose(lo + size, maps.position[c].max(axis=0))
    png = read_image(tmp_path / "position.png")
    assert np.abs(png[c] - (maps.position[c] - lo) / size).max() <= 0.5 / 65535 + 1e-6
    assert (png[~c & (maps.position == 0).all(axis=-1)] == 0).all()


def _two_materials(names: tuple[str, str], border: float) -> Mesh:
    """The unit square as two quads split at x = `border`: the left one material `names[0]`."""
    left = ([[0, 0, 0], [border, 0, 0], [border, 1, 0], [0, 1, 0]], [0, 0, 1])
    right = ([[border, 0, 0], [1, 0, 0], [1, 1, 0], [border, 1, 0]], [0, 0, 1])
    return replace(
        _quads(left, right), face_material=np.array([0, 0, 1, 1]), materials=tuple(Material(n) for n in names)
    )


def _levels(maps) -> np.ndarray:
    """The 8-bit sRGB levels the map writes."""
    return np.rint(to_srgb(maps.material_id) * 255).astype(int)


def test_material_id_gives_each_material_its_colour_whatever_the_order(tmp_path):
    size = 16
    # 3 x 3 samples a texel: the border cuts column 8 with 6 samples left of it and 3 right.
    border = (8 + 4 / 6) / size
    dense = _two_materials(("steel", "rubber"), border)
    low = shapes.plane(cells=1)
    samples = texel_samples(low, size_px=size, samples=9)

    def bake(mesh):
        return bake_maps(build_scene(mesh), low, samples, max_front=0.01, max_back=0.01, maps=("material_id",))

    maps = bake(dense)
    levels = _levels(maps)
    steel, rubber = material_colour("steel"), material_colour("rubber")
    assert steel == (115, 83, 229) and rubber == (149, 250, 45)  # a function of the name alone
    assert (levels[:, :9] == steel).all() and (levels[:, 9:] == rubber).all()  # column 8: the majority
    # The same names listed the other way round: the same colours, texel for texel.
    swapped = replace(dense, face_material=1 - dense.face_material, materials=dense.materials[::-1])
    assert np.array_equal(bake(swapped).material_id, maps.material_id)
    assert material_colours(dense.materials) == {"steel": "#7353e5", "rubber": "#95fa2d"}
    kind = kind_of("material_id")
    outputs = kind.encode(maps.material_id, maps.covered, EncodeOptions())
    for output in outputs:
        _write_output(tmp_path, output)
    assert np.array_equal(np.rint(read_image(tmp_path / "material_id.png") * 255).astype(int), levels)
    assert outputs[0].record["no_material"] == "#808080"
    # Without materials: one colour for all.
    plain = bake(replace(dense, face_material=None, materials=()))
    assert (_levels(plain) == NO_MATERIAL).all()


def test_material_id_padding_copies_colours_never_blends_them(tmp_path, torus_obj):
    # The torus's two halves in two materials, baked with padding: every texel the padding
    # reaches holds one of the two colours (a mean of neighbours made colours of no material).
    lines = torus_obj.read_text().splitlines()
    faces = [i for i, line in enumerate(lines) if line.startswith("f ")]
    lines.insert(faces[len(faces) // 2], "usemtl rubber")
    lines.insert(faces[0], "usemtl steel")
    (tmp_path / "two.obj").write_text("mtllib two.mtl\n" + "\n".join(lines) + "\n")
    (tmp_path / "two.mtl").write_text("newmtl steel\nKd 0.5 0.5 0.5\nnewmtl rubber\nKd 0.2 0.2 0.2\n")
    settings = BakeSettings(faces=500, size_px=128, samples=1, padding_px=6, maps=("normal_ts", "material_id"))
    run(tmp_path / "two.obj", tmp_path / "out", settings)
    levels = np.rint(read_image(tmp_path / "out" / "material_id.png") * 255).astype(int).reshape(-1, 3)
    colours = {material_colour("steel"), material_colour("rubber")}
    # The padding's texels: not black, and the normal map's padding says where the charts end.
    painted = levels.any(axis=1)
    assert painted.sum() > 1000 and {tuple(v) for v in levels[painted]} == colours


def test_dilate_with_labels_takes_the_most_common_neighbour():
    image = np.zeros((5, 5, 3), np.float32)
    covered = np.zeros((5, 5), bool)
    covered[1:4, 1] = True  # a column of three texels: two A above, one B below
    image[1, 1] = image[2, 1] = (1.0, 0.0, 0.0)
    image[3, 1] = (0.0, 0.0, 1.0)
    out = dilate(image, covered, 1, labels=True)
    assert tuple(out[2, 2]) == (1.0, 0.0, 0.0)  # two A neighbours and one B: A
    assert tuple(out[4, 1]) == (0.0, 0.0, 1.0) and tuple(out[0, 1]) == (1.0, 0.0, 0.0)
    values = {tuple(v) for v in out.reshape(-1, 3)}
    assert values == {(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)}  # never a blend
    assert tuple(dilate(image, covered, 1)[2, 2]) != (1.0, 0.0, 0.0)  # the mean blends


def test_the_new_maps_cope_with_a_chunk_that_traces_nothing():
    # warm_up() hands every kind a chunk with no scene and no hits.
    square = shapes.plane(cells=1)
    mesh = with_smooth_normals(square)
    samples = texel_samples(mesh, size_px=4)
    r = len(samples.face)
    chunk = Chunk(
        samples.texel,
        samples.face,
        samples.barycentric,
        np.zeros((r, 3)),
        np.zeros((r, 3)),
        np.full(r, -1, np.int64),
        np.zeros(r),
        np.zeros((r, 2)),
        mesh,
        mesh,
        None,
    )
    for name in MORE_MAPS:
        kind = kind_of(name)
        if kind.prepare is not None:
            chunk = replace(chunk, prepared={name: kind.prepare(mesh, chunk.options)})
        sums = np.zeros((16, kind.channels))
        kind.accumulate(chunk, sums)
        assert not sums.any()


def test_the_new_maps_are_deterministic_for_any_thread_count(tmp_path, torus_obj, monkeypatch):
    # Same bytes from one thread over one chunk and from two threads over 17 chunks: rays are
    # seeded by the sample's index in the whole bake.
    for threads in (1, 2):
        if threads == 2:
            monkeypatch.setattr("bake.maps.baking.CHUNK", 1000)
        settings = BakeSettings(
            faces=500, size_px=64, samples=4, padding_px=2, maps=MORE_MAPS, ao_rays=8, threads=threads
        )
        run(torus_obj, tmp_path / f"t{threads}", settings)
    written = sorted(p.name for p in (tmp_path / "t1").iterdir() if p.stem in MORE_MAPS)
    expected = ["bent_normal.png", "material_id.png", "position.exr", "position.png", "thickness.exr", "thickness.png"]
    assert written == expected
    for name in written:
        assert (tmp_path / "t1" / name).read_bytes() == (tmp_path / "t2" / name).read_bytes(), name
    manifest = json.loads((tmp_path / "t1" / "manifest.json").read_text())
    assert manifest["outputs"]["thickness.png"]["range"][1] > 0
    assert set(manifest["outputs"]["position.png"]) >= {"min", "size"}
