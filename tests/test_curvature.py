"""The curvature map against analytic truth: spheres, an open tube, a bumpy plane, a flat plane."""

import json

import numpy as np
import pytest

from bake.io import read_image, write_obj
from bake.maps import bake_maps, kind_of
from bake.maps.curvature import mean_curvature, png_scale
from bake.maps.kind import EncodeOptions
from bake.mesh import Mesh, with_smooth_normals
from bake.raycast import build_scene
from bake.texels import texel_samples
from bake.unwrap import unwrap
from fixtures import shapes


def _sphere(radius: float, rings: int) -> Mesh:
    """The UV sphere fixture scaled to `radius` (split along its u seam, poles of high valence)."""
    unit = shapes.uv_sphere(rings=rings)
    return Mesh(unit.positions * radius, unit.faces, uvs=unit.uvs)


def _icosphere(radius: float, subdivisions: int) -> Mesh:
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(ico.vertices, np.float64), np.asarray(ico.faces, np.int64))


def _tube(radius: float, height: float, segments: int, rings: int) -> Mesh:
    """An open cylinder about z (|z| <= height / 2), normals outward; every other ring turned by
    half a segment so that its triangles are near equilateral, not right-angled."""
    j, i = np.meshgrid(np.arange(rings + 1), np.arange(segments), indexing="ij")
    angle = 2 * np.pi * (i + 0.5 * (j % 2)) / segments
    z = height * (j / rings - 0.5)
    positions = np.stack([radius * np.cos(angle), radius * np.sin(angle), z], -1).reshape(-1, 3)
    jj, ii = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = jj * segments + ii
    b = jj * segments + (ii + 1) % segments
    c, d = a + segments, b + segments
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return Mesh(positions, tris.astype(np.int64))


def _inverted(mesh: Mesh) -> Mesh:
    return Mesh(mesh.positions, mesh.faces[:, ::-1].copy(), uvs=mesh.uvs)


def _bake(dense: Mesh, low: Mesh, size_px: int, *, unwrapped: bool = False, threads: int | None = None):
    """Curvature of `dense` baked onto `low` (unwrapped here unless it has uvs), one sample a texel."""
    if not unwrapped:
        low = unwrap(low, size_px=size_px, padding_px=2).mesh
    samples = texel_samples(low, size_px=size_px, samples=1)
    return bake_maps(
        build_scene(with_smooth_normals(dense)),
        low,
        samples,
        max_front=0.05,
        max_back=0.05,
        maps=("curvature",),
        keep_hit_points=True,
        threads=threads,
    )


def test_sphere_curvature_is_one_over_the_radius_within_two_percent():
    # The bound: 2 %. The UV sphere has a seam (split vertices: welded, not a boundary)
    # and poles of valence 256; its vertices lie on the sphere, so only the estimator errs.
    radius = 0.5
    maps = _bake(_sphere(radius, rings=96), _icosphere(radius, 2), 128)
    h = maps.curvature[maps.covered].astype(np.float64)
    error = np.abs(h * radius - 1.0)
    p50, p95, worst = np.median(error), np.percentile(error, 95), error.max()
    print(f"sphere r {radius}: H relative error p50 {100 * p50:.4f}% p95 {100 * p95:.4f}% max {100 * worst:.4f}%")
    assert maps.covered.sum() > 5000
    assert p50 < 0.02 and p95 < 0.02 and worst < 0.02


def test_cylinder_curvature_is_one_over_twice_the_radius_within_two_percent():
    # An open tube: H = 1 / (2 r) on its side. Its two boundary rings take their neighbours'
    # value, so the bound holds up to the ends too; the statistics away from them are apart.
    radius, height = 0.3, 1.0
    maps = _bake(_tube(radius, height, 192, 100), _tube(radius, height, 24, 4), 128)
    h = maps.curvature[maps.covered].astype(np.float64)
    z = maps.hit_points[maps.covered][:, 2]
    error = np.abs(h * 2 * radius - 1.0)
    inner = error[np.abs(z) < 0.4 * height]
    p50, p95, worst = np.median(inner), np.percentile(inner, 95), inner.max()
    print(
        f"tube r {radius}: H relative error, |z| < 0.4: p50 {100 * p50:.4f}% p95 {100 * p95:.4f}% "
        f"max {100 * worst:.4f}%; with the ends max {100 * error.max():.4f}%"
    )
    assert inner.size > 3000
    assert p50 < 0.02 and p95 < 0.02 and worst < 0.02
    assert error.max() < 0.02


def test_cotangent_estimator_on_vertices_of_a_sphere_and_a_tube():
    # The per-vertex values themselves, before any ray: an icosphere (near-regular, valence 5
    # and 6) and the tube's vertices away from its ends.
    sphere = with_smooth_normals(_icosphere(2.0, 5))
    error = np.abs(mean_curvature(sphere) * 2.0 - 1.0)
    tube = with_smooth_normals(_tube(0.3, 1.0, 192, 100))
    side = np.abs(tube.positions[:, 2]) < 0.45
    tube_error = np.abs(mean_curvature(tube)[side] * 0.6 - 1.0)
    print(f"vertex H error: icosphere max {100 * error.max():.2e}%, tube side max {100 * tube_error.max():.2e}%")
    assert error.max() < 1e-3 and tube_error.max() < 1e-3


def test_inward_facing_sphere_has_negative_curvature():
    # The same sphere with every face turned round: its normals point to the centre, so it is
    # seen from inside, concave, H = -1 / r.
    radius = 0.5
    low = unwrap(_icosphere(radius, 2), size_px=64, padding_px=2).mesh
    maps = _bake(_inverted(_sphere(radius, rings=64)), _inverted(low), 64, unwrapped=True)
    h = maps.curvature[maps.covered].astype(np.float64)
    error = np.abs(h * radius + 1.0)
    print(f"inward sphere: H * r in {h.min() * radius:.5f}..{h.max() * radius:.5f}")
    assert maps.missed_samples == 0 and maps.covered.sum() > 1000
    assert error.max() < 0.02


def _graph_mean_curvature(x, y, amplitude, waves):
    """H of the height field z = plane_height(x, y), normal +z: minus half the divergence of
    grad f / sqrt(1 + |grad f|^2) (positive at a bump's top)."""
    k = 2 * np.pi * waves
    fx = amplitude * k * np.cos(k * x) * np.sin(k * y)
    fy = amplitude * k * np.sin(k * x) * np.cos(k * y)
    fxx = fyy = -amplitude * k * k * np.sin(k * x) * np.sin(k * y)
    fxy = amplitude * k * k * np.cos(k * x) * np.cos(k * y)
    numerator = (1 + fy**2) * fxx - 2 * fx * fy * fxy + (1 + fx**2) * fyy
    return -numerator / (2 * (1 + fx**2 + fy**2) ** 1.5)


def test_bumpy_plane_curvature_matches_the_height_field_and_its_sign():
    # Bumps (H > 0) and dimples (H < 0) both, against the analytic H of the height field.
    amplitude, waves, size = 0.02, 3, 128
    dense = shapes.bumpy_plane(cells=400, amplitude=amplitude, waves=waves)
    maps = _bake(dense, shapes.plane(cells=4), size, unwrapped=True)
    col, row = np.meshgrid(np.arange(size), np.arange(size))
    x, y = (col + 0.5) / size, 1.0 - (row + 0.5) / size
    truth = _graph_mean_curvature(x, y, amplitude, waves)
    peak = np.abs(truth).max()
    error = np.abs(maps.curvature - truth) / peak
    assert maps.covered.all()
    # The square's border too: its boundary vertices take their neighbours' values.
    inner = (np.minimum(x, 1 - x) > 0.01) & (np.minimum(y, 1 - y) > 0.01)
    print(
        f"bumpy plane: |H| up to {peak:.3f}; error max {100 * error[inner].max():.3f}% of it inside, "
        f"{100 * error.max():.3f}% with the border"
    )
    assert error.max() < 0.02
    # Signs where the truth is clearly away from zero.
    clear = np.abs(truth) > 0.1 * peak
    assert (np.sign(maps.curvature[clear]) == np.sign(truth[clear])).all()


def test_flat_plane_is_zero_and_half_grey(tmp_path):
    from bake.pipeline import _write_output

    maps = _bake(shapes.plane(cells=16), shapes.plane(cells=2), 32, unwrapped=True)
    assert maps.covered.all() and np.abs(maps.curvature).max() < 1e-9
    kind = kind_of("curvature")
    outputs = kind.encode(maps.curvature, maps.covered, EncodeOptions())
    for output in outputs:
        _write_output(tmp_path, output)
    png = read_image(tmp_path / "curvature.png")
    assert png.shape == (32, 32, 1)
    assert np.abs(png - 0.5).max() <= 0.5 / 65535 + 1e-7  # 0.5 is halfway between two levels
    assert np.array_equal(kind.decode(tmp_path, {}), maps.curvature)


def test_png_is_half_plus_half_curvature_over_its_scale(tmp_path):
    from bake.pipeline import _write_output

    dense = shapes.bumpy_plane(cells=200, amplitude=0.02, waves=2)
    maps = _bake(dense, shapes.plane(cells=2), 64, unwrapped=True)
    kind = kind_of("curvature")
    outputs = kind.encode(maps.curvature, maps.covered, EncodeOptions())
    for output in outputs:
        _write_output(tmp_path, output)
    record = outputs[1].record
    scale = png_scale(maps.curvature, maps.covered)
    assert record["scale"] == scale and record["units"] == "1/object units"
    assert scale == pytest.approx(np.percentile(np.abs(maps.curvature), 99))
    png = read_image(tmp_path / "curvature.png")[:, :, 0]
    expect = np.clip(0.5 + 0.5 * maps.curvature.astype(np.float64) / scale, 0, 1)
    assert np.abs(png - expect).max() <= 0.5 / 65535 + 1e-6
    assert (png[maps.curvature > scale] == 1.0).all()  # the top 1 % clipped


def test_same_bake_same_values_for_one_or_two_threads():
    dense, low = _sphere(0.5, rings=48), _icosphere(0.5, 1)
    low = unwrap(low, size_px=64, padding_px=2).mesh
    one = _bake(dense, low, 64, unwrapped=True, threads=1).curvature
    two = _bake(dense, low, 64, unwrapped=True, threads=2).curvature
    assert np.array_equal(one, two)


def test_bake_run_writes_the_exr_the_png_and_their_records(tmp_path):
    from bake.cli.main import main

    path = tmp_path / "sphere.obj"
    write_obj(path, shapes.uv_sphere(rings=48))
    args = ["--faces", "800", "--size", "64", "--samples", "1", "--padding", "2", "--quiet"]
    written = []
    for name in ("a", "b"):
        assert main(["run", str(path), "--out", str(tmp_path / name), "--maps", "curvature", *args]) == 0
        written.append({f: (tmp_path / name / f).read_bytes() for f in ("curvature.exr", "curvature.png")})
    assert written[0] == written[1]  # byte for byte
    out = tmp_path / "a"
    manifest = json.loads((out / "manifest.json").read_text())
    exr, png = manifest["outputs"]["curvature.exr"], manifest["outputs"]["curvature.png"]
    assert exr["map"] == png["map"] == "curvature" and exr["units"] == png["units"] == "1/object units"
    assert "0.5 = flat" in png["encoding"] and png["scale"] > 0
    assert manifest["curvature"]["png_scale"] == png["scale"]
    assert "normal_ts.png" not in manifest["outputs"]
    h = kind_of("curvature").decode(out, manifest)
    assert h is not None and h.shape == (64, 64)
    # The unit sphere's H is 1 wherever a ray reached it (the padding copies covered values).
    lo, hi = manifest["curvature"]["range"]
    print(f"bake run on the unit UV sphere: H in {lo:.5f}..{hi:.5f}, PNG scale {png['scale']:.5f}")
    assert 0.98 < lo <= hi < 1.02
    assert np.isclose(h[h != 0], 1.0, atol=0.02).all()
