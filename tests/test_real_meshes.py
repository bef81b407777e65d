"""`bake run` on the real meshes of ../shared/meshes, with figures asserted on the bunny and the armadillo."""

import json

import numpy as np
import pytest
from conftest import angle_deg, base_color_at_hits, bilinear, shared_mesh, uv_at

from bake.cli.main import main
from bake.io import from_srgb, load_mesh, read_image
from bake.mesh import clean, topology
from bake.simplify import simplify

CLOSED = ["armadillo.obj", "turbineblade.ply", "nefertiti.obj", "spot.obj", "fandisk.obj", "bumpy-cube.obj"]
OPEN = ["stanford-bunny.obj", "NormalTangentTest.glb", "NormalTangentMirrorTest.glb"]


def _bake(name: str, out, size: int = 256) -> dict:
    path = shared_mesh(name)
    args = [
        "run",
        str(path),
        "--out",
        str(out),
        "--faces",
        "3000",
        "--size",
        str(size),
        "--samples",
        "1",
        "--padding",
        "2",
    ]
    assert main([*args, "--quiet", "--max-miss", "0.02"]) == 0
    return json.loads((out / "manifest.json").read_text())


@pytest.mark.parametrize("name", CLOSED)
def test_closed_meshes_bake_with_no_ray_misses(name, tmp_path):
    m = _bake(name, tmp_path / "out")
    assert m["rays"]["missed"] == 0, f"{name}: {m['rays']['missed']} of {m['rays']['samples']} rays missed"


@pytest.mark.parametrize("name", OPEN)
def test_open_meshes_bake(name, tmp_path):
    m = _bake(name, tmp_path / "out")
    # Rays near the holes of an open scan can find nothing; a few tenths of a percent is expected.
    assert m["rays"]["miss_fraction"] < 0.01, f"{name}: {100 * m['rays']['miss_fraction']:.3f}% missed"


@pytest.mark.parametrize(("name", "max_miss"), [("stanford-bunny.obj", 0.01), ("armadillo.obj", 0.0)])
def test_bunny_and_armadillo_figures(name, max_miss, tmp_path):
    m = _bake(name, tmp_path / "out", size=512)
    rays, low = m["rays"], m["low_poly"]
    assert rays["miss_fraction"] <= max_miss
    assert low["faces"] <= 3000 and low["atlas_coverage"] > 0.2
    # The derived ray length covers the measured deviation with a margin of two.
    dev = rays["derived_from"]
    assert rays["max_front"] >= min(2 * max(dev["front_max"], dev["back_max"]), dev["retry_distance"]) * 0.999
    # Every height lies within the distance its ray was traced: the limit, or the retry distance
    # for the few samples that found nothing within the limit.
    lo, hi = m["height_range"]
    reach = rays["max_front"] if rays["retried"] == 0 else dev["retry_distance"]
    assert lo < 0 < hi and max(-lo, hi) <= reach * (1 + 1e-6)
    # Few samples find the surface only beyond the derived limit. (Samples at the bunny's holes
    # are retried and miss again: that is the hole, not a short estimate. Before back faces were
    # skipped, a pilot ray through a hole hit the inside far away, and the limit jumped to the
    # retry distance, so no sample was counted as retried.)
    assert rays["found_on_retry"] < 0.001 * rays["samples"]
    # A retried sample that found nothing is a miss, or lies beside the dense surface and took
    # its nearest point (few: the holes' samples stay misses).
    assert rays["retried"] - rays["found_on_retry"] <= rays["missed"] + rays["found_by_nearest"]
    assert rays["found_by_nearest"] <= 0.0005 * rays["samples"]
    # Charts and their padding hold unit normals; normal_os is (0, 0, 0) beyond the padding.
    for f in ("normal_os.png", "normal_ts.png"):
        n = read_image(tmp_path / "out" / f) * 2 - 1
        length = np.linalg.norm(n, axis=2)
        unit = np.abs(length - 1) < 2e-3
        assert np.isfinite(n).all() and (unit | (length < 1e-4)).all()
        assert unit.mean() > low["atlas_coverage"]
    ts = read_image(tmp_path / "out" / "normal_ts.png") * 2 - 1
    tilt = angle_deg(ts.reshape(-1, 3), np.array([0.0, 0.0, 1.0]))
    # Most texels of a 3000-face simplification stay close to the low-poly normal.
    assert np.percentile(tilt, 50) < 20, f"median tangent-space tilt {np.percentile(tilt, 50):.1f} deg"
    print(
        f"{name}: missed {100 * rays['miss_fraction']:.3f}%, coverage {100 * low['atlas_coverage']:.1f}%, "
        f"height {lo:.4g}..{hi:.4g}, median tilt {np.percentile(tilt, 50):.2f} deg"
    )


@pytest.mark.parametrize("ratio", [0.1, 0.02, 0.005])
@pytest.mark.parametrize("name", CLOSED + OPEN)
def test_simplification_keeps_the_surface_whole(name, ratio):
    # Welded by position, the low-poly has the dense mesh's bodies and no more boundary or
    # non-manifold edges: seams (spot, the glTF scenes) are not cracks, no part is dropped.
    dense, _ = clean(load_mesh(shared_mesh(name)))
    target = max(4, round(dense.face_count * ratio))
    low = simplify(dense, target_faces=target).mesh
    before, after = topology(dense), topology(low)
    print(f"{name} at {ratio:.1%}: {target:,} asked, {low.face_count:,} faces; {before} -> {after}")
    assert after.bodies == before.bodies, (before, after)
    assert after.boundary_edges <= before.boundary_edges, (before, after)
    assert after.nonmanifold_edges <= before.nonmanifold_edges, (before, after)
    if target >= 4 * before.bodies:
        # Within 1 % of the target, or one face: a closed body has an even face count.
        assert abs(low.face_count - target) <= max(1, 0.01 * target), (target, low.face_count)
    else:
        # Fewer faces than four a part: the glTF scenes at 2 % and 0.5 %. Every part is kept,
        # each in as few faces as the collapse reaches.
        assert target < low.face_count <= 4 * before.bodies, (target, low.face_count)


@pytest.mark.parametrize("name", CLOSED + OPEN)
def test_few_tangent_space_texels_point_into_the_low_poly(name, tmp_path):
    # Rays that went through a thin part and hit its far side baked normals pointing into the
    # surface (z < 0); such back-facing hits are skipped now. Measured at 500 faces, where the
    # low-poly lies farthest from the scan (with --keep-backfaces: armadillo 0.115 %, nefertiti
    # 0.054 %, bunny 0.055 %; now 0.027 %, 0.005 %, 0).
    from bake.pipeline import run
    from bake.settings import BakeSettings

    settings = BakeSettings(faces=500, size_px=512, samples=1, maps=("normal_ts",), max_miss_fraction=0.05)
    maps = run(shared_mesh(name), tmp_path / "out", settings).maps
    inward = float(np.mean(maps.normal_ts[..., 2][maps.covered] < 0))
    print(f"{name}: {100 * inward:.3f}% of covered texels have z < 0")
    assert inward < 0.001


def test_spot_bakes_its_texture_into_base_color(tmp_path):
    # spot.obj ships without an MTL: the test gives it one, in a folder of its own.
    import shutil

    from bake.io import load_clean, read_image
    from bake.mesh import with_smooth_normals

    source = shared_mesh("spot.obj")
    shutil.copy(source, tmp_path / "spot.obj")
    shutil.copy(source.parent / "spot_texture.png", tmp_path / "spot_texture.png")
    (tmp_path / "spot.mtl").write_text("newmtl spot\nmap_Kd spot_texture.png\n")
    text = (tmp_path / "spot.obj").read_text()
    (tmp_path / "spot.obj").write_text("mtllib spot.mtl\nusemtl spot\n" + text)
    assert (
        main(
            [
                "run",
                str(tmp_path / "spot.obj"),
                "--out",
                str(tmp_path / "out"),
                "--maps",
                "base_color",
                "--faces",
                "1000",
                "--size",
                "256",
                "--samples",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    assert (tmp_path / "out" / "base_color.png").is_file()
    # Against the texture at the nearest dense point to each hit, bilinear at full resolution
    # (apart from the bake's sampler); the mip level of a 1024 px texture baked at 512 px blurs it.
    dense = with_smooth_normals(load_clean(tmp_path / "spot.obj")[0])
    baked, near = base_color_at_hits(dense, faces=1000, size_px=512)
    texture = read_image(tmp_path / "spot_texture.png")[..., :3]  # sRGB values
    truth = bilinear(texture, uv_at(dense, near)) * 255
    error = np.abs(baked - truth).max(axis=1)
    median, p95 = float(np.median(error)), float(np.percentile(error, 95))
    print(f"spot base colour against its texture at the hit: median {median:.2f}, p95 {p95:.2f} levels")
    assert median <= 1.0 and p95 <= 4.0  # measured: 0 and 2.66


@pytest.mark.parametrize("name", ["NormalTangentTest.glb", "NormalTangentMirrorTest.glb"])
def test_glb_base_colour_textures_are_baked(name, tmp_path):
    # The glTF's baseColorTexture (sRGB) times its factor, at each hit, against the texture at
    # the nearest dense point, bilinear at full resolution.
    from bake.io import load_clean, to_srgb
    from bake.mesh import with_smooth_normals

    dense = with_smooth_normals(load_clean(shared_mesh(name))[0])
    assert dense.materials and dense.materials[0].base_color_pixels is not None
    baked, near = base_color_at_hits(dense, faces=2000, size_px=512)
    material = dense.materials[0]
    truth = bilinear(material.base_color_pixels[..., :3], uv_at(dense, near))
    truth = to_srgb(from_srgb(truth) * np.asarray(material.base_color[:3])) * 255
    error = np.abs(baked - truth).max(axis=1)
    median, p95 = float(np.median(error)), float(np.percentile(error, 95))
    print(f"{name} base colour against its texture at the hit: median {median:.2f}, p95 {p95:.2f} levels")
    assert median <= 1.0 and p95 <= 4.0
