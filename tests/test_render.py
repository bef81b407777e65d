"""The verification renderer: fidelity against the dense mesh, the techniques' ranking, silhouettes."""

from typing import Any

import numba
import numpy as np
import pytest
from numpy.typing import NDArray

from bake.appearance import sample_trilinear
from bake.cli.main import main
from bake.embree import intersect_one, ray_words
from bake.maps import bake_maps, low_poly_tangents
from bake.mesh import with_smooth_normals
from bake.metrics import image_error
from bake.raycast import build_scene
from bake.render import (
    TECHNIQUES,
    ReliefMaps,
    _camera_direction,
    _meets_box,
    frame,
    light_from,
    load_relief_maps,
    render,
    render_relief,
    sample_bilinear,
    views_around,
)
from bake.texels import texel_samples
from fixtures import shapes

SIZE = 320


@pytest.fixture(scope="module")
def torus(tmp_path_factory):
    """The core bake's torus (300k -> 3k faces, 1024 px maps), read back from its folder."""
    folder = tmp_path_factory.mktemp("torus")
    dense_path = folder / "torus.obj"
    from bake.io import write_obj

    dense = shapes.bumpy_torus(faces=300_000)
    write_obj(dense_path, dense)
    out = folder / "bake"
    assert (
        main(
            [
                "run",
                str(dense_path),
                "--out",
                str(out),
                "--faces",
                "3000",
                "--size",
                "1024",
                "--samples",
                "1",
                "--padding",
                "4",
                "--quiet",
            ]
        )
        == 0
    )
    return dense, load_relief_maps(out)


def _views(maps, elevation):
    camera = frame(*maps.bounds, azimuth_deg=30.0, elevation_deg=elevation, size_px=SIZE, up="z")
    return camera, [light_from(70.0, 50.0, up="z")]


def test_normal_mapping_is_three_times_closer_than_vertex_normals(torus):
    dense, maps = torus
    camera, lights = _views(maps, 30.0)
    reference = render(dense, camera, lights)
    err = {}
    for name in ("vertex", "normal_ts", "normal_os"):
        r = render_relief(maps, name, camera, lights)
        err[name] = image_error(reference.rgb, r.rgb, reference.mask | r.mask).flip_mean
    ratio = err["vertex"] / err["normal_ts"]
    assert ratio >= 3.0, f"vertex {err['vertex']:.4f} / normal_ts {err['normal_ts']:.4f} = {ratio:.2f}"
    print(f"mean FLIP vertex {err['vertex']:.4f}, normal_ts {err['normal_ts']:.4f}, normal_os {err['normal_os']:.4f}")


def test_object_and_tangent_space_renders_agree(torus):
    _, maps = torus
    camera, lights = _views(maps, 30.0)
    os_, ts = (render_relief(maps, name, camera, lights) for name in ("normal_os", "normal_ts"))
    assert np.array_equal(os_.mask, ts.mask)
    between = image_error(os_.rgb, ts.rgb, os_.mask).flip_mean
    assert between <= 0.01, f"mean FLIP between normal_os and normal_ts {between:.4f}"
    print(f"mean FLIP between the two normal maps {between:.4f}")


def test_displacement_at_grazing_view_is_at_least_as_close_as_normal_mapping(torus):
    dense, maps = torus
    camera, lights = _views(maps, 3.0)
    reference = render(dense, camera, lights)
    err = {}
    for name in ("normal_ts", "displace"):
        r = render_relief(maps, name, camera, lights)
        err[name] = image_error(reference.rgb, r.rgb, reference.mask | r.mask).flip_mean
    assert err["displace"] <= err["normal_ts"], err
    print(f"grazing view: mean FLIP normal_ts {err['normal_ts']:.4f}, displace {err['displace']:.4f}")


def test_only_displacement_changes_the_silhouette(torus):
    dense, maps = torus
    camera, lights = _views(maps, 3.0)
    base = render_relief(maps, "vertex", camera, lights).mask
    for name in TECHNIQUES:
        if name in ("vertex", "displace"):
            continue
        assert np.array_equal(render_relief(maps, name, camera, lights).mask, base), name
    displaced = render_relief(maps, "displace", camera, lights).mask
    truth = render(dense, camera, lights).mask
    changed, before, after = int((displaced ^ base).sum()), int((base ^ truth).sum()), int((displaced ^ truth).sum())
    print(f"silhouette pixels: low-poly vs dense {before}, displaced vs dense {after}, moved {changed}")
    # It moves the silhouette, and towards the dense mesh's: most of the low-poly's error goes.
    assert changed > 0 and after < 0.5 * before


def test_renders_are_deterministic(torus):
    _, maps = torus
    camera, lights = _views(maps, 30.0)
    a, b = (render_relief(maps, "pom", camera, lights, samples=4) for _ in range(2))
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.mask, b.mask)


@numba.njit(nogil=True)
def _trace_camera(
    call: Any,
    handle: int,
    eye: NDArray[np.float64],
    forward: NDArray[np.float64],
    right: NDArray[np.float64],
    up: NDArray[np.float64],
    tan_half_fov: float,
    size: int,
    per_side: int,
    start: int,
    stop: int,
    half: NDArray[np.float64],
    face: NDArray[np.int32],
    u: NDArray[np.float32],
    v: NDArray[np.float32],
) -> None:
    """`_trace_camera_packets` a ray at a time: the reference it is tested against (bake traces in
    packets only)."""
    f, w = ray_words()
    o = (np.float32(eye[0]), np.float32(eye[1]), np.float32(eye[2]))
    far = np.float32(np.finfo(np.float32).max)
    k = per_side
    for i in range(start, stop):
        d = _camera_direction(i, forward, right, up, tan_half_fov, size, k)
        if not _meets_box(o, d, half):
            face[i], u[i], v[i] = -1, 0.0, 0.0
            continue
        prim, _, hu, hv, _, _, _ = intersect_one(call, handle, f, w, o, d, far)
        face[i] = prim
        u[i] = hu if prim >= 0 else 0.0
        v[i] = hv if prim >= 0 else 0.0


def test_camera_rays_in_packets_hit_what_they_hit_one_at_a_time(torus):
    from bake.render import _trace_camera_packets

    dense, maps = torus
    for mesh in (dense, maps.low):
        scene = build_scene(with_smooth_normals(mesh))
        camera, _ = _views(maps, 20.0)
        eye = np.asarray(camera.eye, np.float64) - scene.centre
        args = (camera.forward, camera.right, camera.up, float(camera.tan_half_fov), camera.size_px, 2)
        half = scene.half * (1 + 1e-3)
        total = camera.size_px**2 * 4
        answers = []
        for trace, kernel in (
            (_trace_camera, scene.embree.kernel),
            (_trace_camera_packets, scene.embree.packet_kernel),
        ):
            face, u, v = np.zeros(total, np.int32), np.zeros(total, np.float32), np.zeros(total, np.float32)
            # A span that does not end on a whole packet, as the last one of a render may not.
            for a, b in ((0, 1000), (1000, total - 7), (total - 7, total)):
                trace(*kernel(), eye, *args, a, b, half, face, u, v)
            answers.append((face, u, v))
        assert (answers[0][0] >= 0).mean() > 0.1
        for one, packet in zip(*answers, strict=True):
            assert np.array_equal(one, packet)


def test_a_view_that_misses_the_mesh_is_black_with_an_empty_mask(torus):
    dense, maps = torus
    lo, hi = maps.bounds
    # A box far from the mesh on the camera's side: the camera, between the two, faces away from it.
    away = -100.0 * np.array([np.cos(np.radians(30.0)), np.sin(np.radians(30.0)), 0.0])
    camera = frame(lo + away, hi + away, azimuth_deg=30.0, elevation_deg=0.0, size_px=48, up="z")
    lights = [light_from(70.0, 50.0, up="z")]
    for r in [render(dense, camera, lights), *(render_relief(maps, t, camera, lights) for t in TECHNIQUES)]:
        assert r.rgb.shape == (48, 48, 3) and not r.mask.any() and not r.rgb.any()


@pytest.fixture(scope="module")
def bumpy_plane():
    """A bumpy plane baked onto a flat one: the maps hold all the relief."""
    amplitude = 0.03
    dense = with_smooth_normals(shapes.bumpy_plane(cells=300, amplitude=amplitude, waves=3))
    low = with_smooth_normals(shapes.plane(cells=4))
    samples = texel_samples(low, size_px=512)
    tangents = low_poly_tangents(low)
    m = bake_maps(build_scene(dense), low, samples, max_front=0.1, max_back=0.1, tangents=tangents)
    lo, hi = float(m.height.min()), float(m.height.max())
    box = (dense.positions.min(axis=0), dense.positions.max(axis=0))
    return dense, ReliefMaps(low, tangents, m.images, (lo, hi), box)


def test_techniques_rank_as_the_theory_says_at_70_degrees(bumpy_plane):
    dense, maps = bumpy_plane
    # 70 degrees from the plane's normal is 20 degrees of elevation.
    camera = frame(*maps.bounds, azimuth_deg=-90.0, elevation_deg=20.0, size_px=SIZE, up="z")
    lights = [light_from(-30.0, 40.0, up="z")]
    truth = render(dense, camera, lights)
    err = {}
    for name in ("vertex", "bump", "parallax", "pom"):
        r = render_relief(maps, name, camera, lights)
        err[name] = image_error(truth.rgb, r.rgb, truth.mask | r.mask).flip_mean
    print("mean FLIP against the displaced geometry: " + ", ".join(f"{k} {v:.4f}" for k, v in err.items()))
    assert err["pom"] < err["parallax"] < err["bump"] < err["vertex"], err


def test_bilinear_lookup_follows_the_bake_convention():
    img = np.zeros((4, 4, 1), np.float32)
    img[0, 3, 0] = 1.0  # top-right texel: u in (0.75, 1), v in (0.75, 1)
    centre = np.array([[0.875, 0.875]])
    assert sample_bilinear(img, centre)[0, 0] == 1.0
    assert sample_bilinear(img, np.array([[0.75, 0.875]]))[0, 0] == 0.5


@pytest.mark.parametrize("name", ["stanford-bunny.obj", "armadillo.obj"])
def test_real_meshes_at_two_percent_normal_mapping_is_three_times_closer(name, tmp_path):
    from conftest import shared_mesh

    from bake.io import load_mesh
    from bake.pipeline import run
    from bake.settings import BakeSettings

    path = shared_mesh(name)
    run(path, tmp_path / "bake", BakeSettings(ratio=0.02, size_px=1024, samples=1, max_miss_fraction=0.02))
    maps = load_relief_maps(tmp_path / "bake")
    dense = load_mesh(path)
    for az, el in ((30.0, 20.0), (120.0, 10.0), (250.0, 40.0)):
        camera = frame(*maps.bounds, azimuth_deg=az, elevation_deg=el, size_px=SIZE, up="z")
        lights = [light_from(az + 40.0, el + 25.0, up="z")]
        reference = render(dense, camera, lights)
        err = {}
        for technique in ("vertex", "normal_ts"):
            r = render_relief(maps, technique, camera, lights)
            err[technique] = image_error(reference.rgb, r.rgb, reference.mask | r.mask).flip_mean
        ratio = err["vertex"] / err["normal_ts"]
        print(
            f"{name} view {az:.0f},{el:.0f}: vertex {err['vertex']:.4f} "
            f"normal_ts {err['normal_ts']:.4f} ratio {ratio:.2f}"
        )
        assert ratio >= 3.0, f"{name} view {az},{el}: vertex / normal_ts = {ratio:.2f}"


def test_views_circle_the_up_axis_and_y_is_up_by_default():
    # Y-up files (glTF, spot, the armadillo) were drawn lying on their side, their views circling +Z.
    lo, hi = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.0, 0.5])
    for up, axis in (("y", 1), ("z", 2)):
        cameras = [frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=64, up=up) for az, el in views_around(3)]
        for camera in cameras:  # each eye 25 degrees above the plane normal to the up axis
            back = (camera.eye - 0.5 * (lo + hi)) / np.linalg.norm(camera.eye - 0.5 * (lo + hi))
            assert back[axis] == pytest.approx(np.sin(np.radians(25.0)))
        for camera in cameras:
            assert camera.up[axis] > 0.9  # that axis points up in the image
    default = frame(lo, hi, azimuth_deg=0.0, elevation_deg=0.0, size_px=64)
    assert np.allclose(default.forward, [0.0, 0.0, -1.0]) and np.allclose(default.up, [0.0, 1.0, 0.0])
    assert np.allclose(default.right, [1.0, 0.0, 0.0])  # the front view: +X to the right


def test_the_renderer_shades_with_the_mesh_colours_and_the_baked_colour(tmp_path):
    # Grey before: the dense asset and its low-poly are now compared in colour.
    from dataclasses import replace

    from bake.pipeline import run
    from bake.settings import BakeSettings

    torus = with_smooth_normals(shapes.bumpy_torus(faces=20_000))
    red = np.tile([0.8, 0.05, 0.05, 1.0], (torus.vertex_count, 1))
    dense = replace(torus, colors=red)
    import trimesh

    path = tmp_path / "red.ply"
    trimesh.Trimesh(dense.positions, dense.faces, vertex_colors=[230, 60, 60, 255], process=False).export(path)
    out = tmp_path / "bake"
    run(
        path,
        out,
        BakeSettings(faces=800, size_px=128, samples=1, maps=("normal_ts", "normal_os", "height", "base_color")),
    )
    maps = load_relief_maps(out)
    camera = frame(*maps.bounds, azimuth_deg=30.0, elevation_deg=40.0, size_px=96, up="z")
    lights = [light_from(70.0, 50.0, up="z")]
    for image in (render(dense, camera, lights), render_relief(maps, "normal_ts", camera, lights)):
        lit = image.rgb[image.mask]
        assert (lit[:, 0] > 2 * lit[:, 1]).mean() > 0.9  # red, not grey
    grey = render(torus, camera, lights).rgb[render(torus, camera, lights).mask]
    assert np.allclose(grey[:, 0], grey[:, 1])  # a mesh without colours stays grey


@numba.njit
def _sample_many(texels, levels, level_count, texture, uv, footprint, out):
    """The renderer's old texture lookup, the reference of the two tests below: each row of
    `out` times its texture's `sample_trilinear` (rows of texture -1 left as they are)."""
    value, spare = np.zeros(4), np.zeros(4)
    for i in range(texture.shape[0]):
        if texture[i] >= 0:
            sample_trilinear(
                texels, levels, level_count[texture[i]], texture[i], uv[i, 0], uv[i, 1], footprint, value, spare
            )
            for k in range(4):
                out[i, k] *= value[k]


def _textured_patch(normal_map: bool) -> Any:
    """A bumpy plane with vertex colours and three materials: a textured one (colour, and a
    normal map where asked), one with a factor only, and faces with none."""
    from dataclasses import replace

    from bake.material import Material

    rng = np.random.default_rng(3)
    plane = with_smooth_normals(shapes.bumpy_plane(cells=16))
    colour = rng.random((8, 8, 4)).astype(np.float32)
    textures: dict[str, Any] = {"base_color": colour}
    if normal_map:
        bumps = rng.random((8, 8, 4)).astype(np.float32)
        bumps[..., 2] = 1.0
        textures["normal"] = bumps
    materials = (
        Material("painted", base_color=(0.9, 0.8, 0.7, 1.0), normal_scale=0.5, textures=textures),
        Material("plain", base_color=(0.2, 0.4, 0.6, 1.0)),
    )
    face_material = rng.integers(-1, 2, plane.face_count)
    colors = rng.random((plane.vertex_count, 4))
    return replace(plane, colors=colors, materials=materials, face_material=face_material)


def test_surface_colour_is_its_numpy_form_to_the_bit():
    # The numba kernel replaced this numpy form (5x faster, no temporaries); the same colours.
    from bake.appearance import load_textures
    from bake.render import surface_colour

    mesh = _textured_patch(normal_map=False)
    rng = np.random.default_rng(4)
    face = rng.integers(0, mesh.face_count, 5000)
    weights = rng.dirichlet((1.0, 1.0, 1.0), 5000)
    textures = load_textures(mesh.materials)
    colour = np.ones((len(face), 4))
    colour *= (mesh.colors[mesh.faces[face]] * weights[:, :, None]).sum(axis=1)
    material = mesh.face_material[face]
    has = material >= 0
    colour[has] *= textures.factor[material[has]]
    uv = (mesh.uvs[mesh.faces[face]] * weights[:, :, None]).sum(axis=1)
    texture = np.where(has, textures.of_material[np.maximum(material, 0)], -1)
    _sample_many(textures.texels, textures.levels, textures.level_count, texture, uv, 0.0, colour)
    assert np.array_equal(surface_colour(mesh, face, weights), colour[:, :3])


def test_a_dense_mesh_s_normal_maps_shade_as_their_numpy_form_to_the_bit():
    from bake.appearance import load_textures
    from bake.maps.surface import dense_frames, perturb
    from bake.render import _normal_mapped, _Surface

    mesh = _textured_patch(normal_map=True)
    rng = np.random.default_rng(5)
    face = rng.integers(0, mesh.face_count, 5000)
    weights = rng.dirichlet((1.0, 1.0, 1.0), 5000)
    none = np.zeros((len(face), 3))
    surface = _Surface(np.arange(len(face)), face, weights, none, none, none, np.zeros(len(face), np.bool_))
    textures = load_textures(mesh.materials, "normal")
    material = mesh.face_material[face]
    texture = np.where(material >= 0, textures.of_material[np.maximum(material, 0)], -1)
    uv = (mesh.uvs[mesh.faces[face]] * weights[:, :, None]).sum(axis=1)
    texel = np.ones((len(uv), 4))
    _sample_many(textures.texels, textures.levels, textures.level_count, texture, uv, 0.0, texel)
    scale = np.array([m.normal_scale for m in mesh.materials] + [1.0])[material]
    frames = dense_frames(mesh)
    expected = np.zeros((len(uv), 3))
    hit_uv = np.ascontiguousarray(weights[:, 1:])
    perturb(face, hit_uv, mesh.faces, mesh.normals, frames.tangent, frames.sign, texel, texture >= 0, scale, expected)
    assert np.array_equal(_normal_mapped(mesh, surface), expected)
    assert (texture >= 0).any() and (texture < 0).any()


def test_unit_rows_are_numpy_s_to_the_bit():
    from bake.render import _unit

    rng = np.random.default_rng(6)
    for scale in (1e-200, 1e-5, 1.0, 1e150):
        v = rng.normal(size=(20_000, 3)) * scale
        v[:3] = 0.0
        v[3] = [np.nan, 1.0, 2.0]
        with np.errstate(invalid="ignore"):
            expected = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
        assert np.array_equal(_unit(v), expected, equal_nan=True), scale
