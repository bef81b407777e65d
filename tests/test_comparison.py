"""bake compare: the report's figures against separately computed ones, and failures per level."""

import json
import re

import numpy as np
import pytest

from bake.cli.main import main
from bake.comparison import CompareSettings, compare_levels
from bake.io import load_mesh, read_image, write_obj
from bake.metrics import flip_map, gpu_bytes, image_error
from bake.render import frame, light_from, load_relief_maps, render, render_relief
from fixtures import shapes


@pytest.fixture(scope="module")
def report(tmp_path_factory, torus_obj):
    dense = torus_obj
    out = tmp_path_factory.mktemp("compare") / "report"
    settings = CompareSettings(faces=(2000, 400), size_px=256, render_px=96, views=2, up="z")  # the torus is z-up
    return dense, out, compare_levels(dense, out, settings)


def test_report_files_and_schema(report):
    _, out, data = report
    assert json.loads((out / "report.json").read_text()) == data
    assert data["schema"] == 1 and [lv["status"] for lv in data["levels"]] == ["ok", "ok"]
    page = (out / "index.html").read_text()
    for name in ["error.png", "dense-view0.png", "level-400-normal_ts-view1-flip.png"]:
        assert (out / name).is_file() and f"data-file='{name}'" in page
    # Self-contained: every image is a data URI, and every table column has a label with its unit.
    sources = re.findall(r"src='([^']*)'", page)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert "RMS distance (units, % of diagonal)" in page and "bake time (s)" in page
    assert not list(out.parent.glob(".*partial*"))


def test_report_figures_match_a_separate_computation(report):
    dense_path, out, data = report
    dense = load_mesh(dense_path)
    level = data["levels"][1]
    maps = load_relief_maps(out / level["folder"])
    assert level["faces"] == maps.low.face_count <= 400
    assert level["gpu_bytes"] == gpu_bytes(maps.low.vertex_count, maps.low.face_count, attributes_bytes=48)
    assert level["gpu_bytes"]["index_buffer"] == maps.low.face_count * 3 * 2  # 16-bit indices
    # The dense torus as drawn: POSITION and NORMAL only (no uvs, colours or normal maps).
    assert data["dense"]["gpu_bytes"]["vertex_buffer"] == 24 * data["dense"]["vertices"]
    # One RGBA8 texture of 256² for each map the level baked: the torus feeds the default four.
    baked = json.loads((out / level["folder"] / "manifest.json").read_text())["maps"]["baked"]
    assert sorted(baked) == ["ao", "height", "normal_os", "normal_ts"]
    assert level["map_gpu_bytes_rgba8"] == 256 * 256 * 4 * 4
    az, el = data["settings"]["views"][1]
    camera = frame(dense.positions.min(0), dense.positions.max(0), azimuth_deg=az, elevation_deg=el, size_px=96, up="z")
    lights = [light_from(az + 40.0, el + 25.0, up="z")]
    ref = render(dense, camera, lights)
    r = render_relief(maps, "normal_ts", camera, lights)
    again = image_error(ref.rgb, r.rgb, ref.mask | r.mask)
    assert level["images"]["normal_ts"]["per_view"][1]["flip_mean"] == pytest.approx(again.flip_mean, abs=1e-12)
    # Coarser levels deviate more and their normal maps restore more.
    fine, coarse = data["levels"]
    assert coarse["deviation"]["hausdorff"] > fine["deviation"]["hausdorff"] > 0
    assert coarse["texture_normal_error_deg"]["p50"] > fine["texture_normal_error_deg"]["p50"]
    assert np.isfinite(coarse["images"]["vertex"]["psnr_db"])


def test_heat_maps_are_magma_colours_encoded_once(report):
    # matplotlib's magma gives display (sRGB) values: written as they are, not encoded again.
    from matplotlib import colormaps

    dense_path, out, data = report
    level = data["levels"][1]
    maps = load_relief_maps(out / level["folder"])
    az, el = data["settings"]["views"][0]
    dense = load_mesh(dense_path)
    camera = frame(dense.positions.min(0), dense.positions.max(0), azimuth_deg=az, elevation_deg=el, size_px=96, up="z")
    lights = [light_from(az + 40.0, el + 25.0, up="z")]
    ref, r = render(dense, camera, lights), render_relief(maps, "normal_ts", camera, lights)
    error = flip_map(ref.rgb, r.rgb)
    expected = np.where((ref.mask | r.mask)[..., None], colormaps["magma"](np.clip(error, 0, 1))[..., :3], 0.0)
    heat = read_image(out / f"{level['folder']}-normal_ts-view0-flip.png")
    assert np.abs(heat - expected).max() <= 0.5 / 255 + 1e-6


def _distance_to_triangles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P,) exact distance from each point to the nearest of `triangles` (T, 3, 3), by brute force:
    the nearest point of each triangle's plane where it falls inside, else of its three edges.
    Written here, apart from bake.nearest's grid and kernel, to check the report against."""
    best = np.full(len(points), np.inf)
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for start in range(0, len(points), 64):
        p = points[start : start + 64, None, :]  # (p, 1, 3) against (T, 3)
        height = ((p - a) * n).sum(axis=2)
        foot = p - height[..., None] * n
        inside = np.ones(height.shape, bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= (np.cross(v - u, foot - u) * n).sum(axis=2) >= 0
        d = np.where(inside, np.abs(height), np.inf)
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            t = np.clip(((p - u) * e).sum(axis=2) / (e * e).sum(axis=1), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(p - (u + t[..., None] * e), axis=2))
        best[start : start + 64] = d.min(axis=1)
    return best


def test_report_deviation_matches_a_brute_force_estimate(report):
    # Points on each surface, drawn independently of the report's samples, their exact distance
    # to the other surface by brute force: the report's RMS must agree within sampling error,
    # and its Hausdorff (a maximum over 100,000 samples a side) cannot be far below theirs.
    dense_path, out, data = report
    dense = load_mesh(dense_path)
    level = data["levels"][1]
    low = load_mesh(out / level["folder"] / "low.obj")
    rng = np.random.default_rng(11)

    def samples(mesh, count):
        tri = mesh.positions[mesh.faces]
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        pick = rng.choice(len(tri), count, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
        w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        return (tri[pick] * w[:, :, None]).sum(axis=1)

    to_low = _distance_to_triangles(samples(dense, 1500), low.positions[low.faces])
    to_dense = _distance_to_triangles(samples(low, 1500), dense.positions[dense.faces])
    both = np.concatenate([to_low, to_dense])
    rms, largest = float(np.sqrt((both**2).mean())), float(both.max())
    reported = level["deviation"]
    print(f"RMS {reported['rms']:.5g} reported, {rms:.5g} brute force; max {reported['hausdorff']:.5g}, {largest:.5g}")
    assert reported["rms"] == pytest.approx(rms, rel=0.1)
    assert largest <= reported["hausdorff"] * 1.02


def _normal_map_over_vertex(level: dict) -> float:
    return level["images"]["normal_ts"]["flip_mean"] / level["images"]["vertex"]["flip_mean"]


def test_torus_normal_mapping_halves_the_error_at_every_level_below_ten_percent(report):
    # Cohen, Olano and Manocha's figure: levels at 10 % and 2 % of the faces.
    _, _, data = report
    for level in data["levels"]:
        assert level["faces"] <= 0.1 * data["dense"]["faces"]
        assert _normal_map_over_vertex(level) <= 0.5, level["faces"]


def test_armadillo_normal_mapping_halves_the_error_below_ten_percent(tmp_path):
    # The levels of `bake compare`'s default below 10 % of the armadillo's 86k faces, 1024 px maps.
    from conftest import shared_mesh

    data = compare_levels(
        shared_mesh("armadillo.obj"), tmp_path / "report", CompareSettings(faces=(2000, 500), size_px=1024)
    )
    ratios = [_normal_map_over_vertex(level) for level in data["levels"]]
    print("armadillo normal_ts / vertex mean FLIP at 2000 and 500 faces:", [round(r, 3) for r in ratios])
    assert all(level["faces"] <= 0.1 * data["dense"]["faces"] for level in data["levels"])
    assert max(ratios) <= 0.5, ratios


def test_a_level_that_fails_is_reported_with_its_reason(tmp_path, capsys, monkeypatch):
    import bake.pipeline
    from bake.errors import UVError

    dense = tmp_path / "torus.obj"
    write_obj(dense, shapes.bumpy_torus(faces=4000))
    # An unwrap that refuses the 2,000-face level (the atlas always fits now, so the refusal
    # is staged); the 20-face level bakes.
    unwrap = bake.pipeline.unwrap

    def refusing(mesh, **kwargs):
        if mesh.face_count > 1000:
            raise UVError(f"{kwargs['name']}: no room for the charts")
        return unwrap(mesh, **kwargs)

    monkeypatch.setattr(bake.pipeline, "unwrap", refusing)
    args = [
        "compare",
        str(dense),
        "--out",
        str(tmp_path / "r"),
        "--faces",
        "2000,20",
        "--size",
        "16",
        "--views",
        "1",
        "--render-size",
        "32",
    ]
    assert main(args) == 0
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    failed, ok = data["levels"]
    assert failed["status"] == "failed" and "no room for the charts" in failed["reason"]
    assert ok["status"] == "ok" and ok["tears"] is False and ok["topology"]["bodies"] == 1
    assert "failed" in capsys.readouterr().out


def test_the_page_loads_every_image_in_a_real_browser(report, tmp_path):
    import shutil
    import subprocess

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    _, out, _ = report
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=10000",
    ]
    # The page alone, away from its folder's PNGs: it must hold every image itself (it linked
    # 61 by relative path while described as self-contained).
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(out / "index.html", alone / "index.html")
    page = (alone / "index.html").as_uri()
    dom = subprocess.run(
        [browser, *flags, "--window-size=1400,900", "--dump-dom", page], capture_output=True, text=True, timeout=120
    ).stdout
    assert 'data-images="ok"' in dom, dom[:500]
    assert 'data-fits="yes"' in dom, "the page scrolls sideways at 1,400 px"
    shot = tmp_path / "page.png"
    subprocess.run(
        [browser, *flags, "--window-size=1200,1600", f"--screenshot={shot}", page],
        capture_output=True,
        timeout=120,
        check=True,
    )
    from bake.io import read_image

    pixels = read_image(shot)
    assert pixels.shape[:2] == (1600, 1200) and (pixels < 0.5).mean() > 0.05  # text, tables and renders drawn


def test_ratios_choose_the_levels_from_the_dense_face_count(tmp_path):
    dense = tmp_path / "torus.obj"
    write_obj(dense, shapes.bumpy_torus(faces=4000))
    count = load_mesh(dense).face_count
    settings = CompareSettings(ratios=(0.1, 0.05), size_px=64, render_px=32, views=1, techniques=("normal_ts",))
    data = compare_levels(dense, tmp_path / "r", settings)
    assert [lv["target_faces"] for lv in data["levels"]] == [round(count * 0.1), round(count * 0.05)]
    assert all(abs(lv["faces"] - lv["target_faces"]) <= max(1, 0.01 * lv["target_faces"]) for lv in data["levels"])


def test_a_count_given_twice_is_one_level(tmp_path):
    dense = tmp_path / "torus.obj"
    write_obj(dense, shapes.bumpy_torus(faces=4000))
    settings = CompareSettings(faces=(300, 200, 300), size_px=64, render_px=32, views=1, techniques=("normal_ts",))
    data = compare_levels(dense, tmp_path / "r", settings)
    assert [lv["target_faces"] for lv in data["levels"]] == [300, 200]  # 300 was baked and reported twice
