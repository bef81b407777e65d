"""`bake lod`: a chain of levels, each baked against the dense mesh and measured where it is shown.

The bound is checked from renders made here, not from lod.json's figures."""

import json
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import khronos_issues, shared_mesh

from bake.cli.main import main
from bake.io import load_mesh, write_obj
from bake.io.gltf import glb_vertices
from bake.maps import low_poly_tangents
from bake.mesh import with_smooth_normals
from bake.metrics import image_error
from bake.render import frame, light_for_view, light_from, load_relief_maps, render, render_relief, views_around
from fixtures import shapes

SIZES = (128, 64, 32)
BOUND = 0.08


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[Path, Path, dict]:
    folder = tmp_path_factory.mktemp("lod")
    dense = folder / "torus.obj"
    write_obj(dense, shapes.bumpy_torus(faces=20_000))
    out = folder / "lod"
    args = ["--max-flip", str(BOUND), "--screen-sizes", ",".join(map(str, SIZES)), "--size", "512", "--samples", "1"]
    args += ["--maps", "normal_ts,normal_os,height", "--up", "z", "--quiet"]
    assert main(["lod", str(dense), "--out", str(out), *args]) == 0
    return dense, out, json.loads((out / "lod.json").read_text())


def _flip(dense, folder: Path, size: int, normals=None, up: str = "z") -> float:
    """Mean FLIP of a level's normal-mapped renders against the dense mesh's: 3 views about
    `up`, 4 samples a pixel, as bake lod measures, drawn here again (with `normals` for its map)."""
    maps = load_relief_maps(folder)
    if normals is not None:
        maps = replace(maps, images={**maps.images, "normal_ts": normals})
    lo, hi = dense.positions.min(axis=0), dense.positions.max(axis=0)
    errors = []
    for az, el in views_around(3):
        camera = frame(lo, hi, azimuth_deg=az, elevation_deg=el, size_px=size, up=up)
        lights = [light_from(*light_for_view(az, el), up=up)]
        ref = render(dense, camera, lights, samples=4)
        low = render_relief(maps, "normal_ts", camera, lights, samples=4)
        errors.append(image_error(ref.rgb, low.rgb, ref.mask | low.mask).flip_mean)
    return float(np.mean(errors))


def test_every_level_meets_the_bound_wherever_it_is_shown(chain):
    dense_path, out, record = chain
    dense = with_smooth_normals(load_mesh(dense_path))
    levels = record["levels"]
    assert record["schema"] == 1 and len(levels) >= 2
    faces = [lv["faces"] for lv in levels]
    assert faces == sorted(faces, reverse=True) and len(set(faces)) == len(faces)
    shown = sorted(s for lv in levels for s in lv["shown_at_px"])
    assert shown == sorted(SIZES)  # each screen size shows exactly one level
    for level in levels:
        for size in level["shown_at_px"]:
            flip = _flip(dense, out / level["folder"], size)
            print(
                f"{level['faces']:,} faces at {size} px: mean FLIP {flip:.4f}, lod.json {level['flip_mean'][str(size)]}"
            )
            assert flip <= BOUND
        # Its maps follow the largest size it is shown at.
        assert level["texture_px"] == min(512, max(64, 4 * max(level["shown_at_px"])))


def test_the_chain_draws_no_more_than_halving_and_fewer_at_most_sizes(chain):
    _, _, record = chain
    ours = {int(s): f for s, f in record["triangles_shown"].items()}
    halving = {int(s): f for s, f in record["halving_chain_triangles_shown"].items()}
    print("screen px: chain / halving faces drawn", {s: (ours[s], halving[s]) for s in SIZES})
    assert all(ours[s] <= halving[s] for s in SIZES)
    assert sum(ours[s] < halving[s] for s in SIZES) * 2 > len(SIZES)


def test_the_armadillo_chain_at_the_default_sizes_meets_the_lod_issues_numbers(tmp_path):
    """`bake lod armadillo.obj --max-flip 0.05`, every default: at least three levels, each
    within the bound at every size it is shown at (renders made here), no more triangles than the
    halving chain at any size and fewer at most. The suite's slowest test (about 2.5 minutes)."""
    path = shared_mesh("armadillo.obj")
    out = tmp_path / "lod"
    assert main(["lod", str(path), "--out", str(out), "--max-flip", "0.05", "--quiet"]) == 0
    record = json.loads((out / "lod.json").read_text())
    dense = with_smooth_normals(load_mesh(path))
    levels = record["levels"]
    assert len(levels) >= 3 and record["screen_sizes"] == [2048, 1024, 512, 256, 128]
    for level in levels:
        for size in level["shown_at_px"]:
            flip = _flip(dense, out / level["folder"], size, up="y")
            print(f"{level['faces']:,} faces at {size} px: mean FLIP {flip:.4f}")
            assert flip <= 0.05
    sizes = record["screen_sizes"]
    ours, halving = record["triangles_shown"], record["halving_chain_triangles_shown"]
    print("screen px: chain / halving faces drawn", {s: (ours[str(s)], halving[str(s)]) for s in sizes})
    assert all(ours[str(s)] <= halving[str(s)] for s in sizes)
    assert sum(ours[str(s)] < halving[str(s)] for s in sizes) * 2 > len(sizes)


def test_levels_left_out_or_over_the_bound_are_said(chain, tmp_path, capsys):
    # A given level that no size showed vanished from lod.json without a word, and one shown
    # above the bound (no level of the chain within it) was not flagged.
    dense, _, _ = chain
    args = ["--screen-sizes", "64,32", "--max-flip", "0.02", "--size", "128", "--samples", "1", "--maps", "normal_ts"]
    args += ["--up", "z"]  # not --quiet, which says nothing but errors
    assert main(["lod", str(dense), "--out", str(tmp_path / "a"), "--faces", "3000,30", *args]) == 0
    record = json.loads((tmp_path / "a" / "lod.json").read_text())
    assert [lv["faces"] for lv in record["levels"]] == [record["levels"][0]["faces"]] and len(record["levels"]) == 1
    (left,) = record["dropped_levels"]
    assert left["faces"] == 30 and left["reason"].startswith("over max_flip 0.02 wherever it was measured")
    err = capsys.readouterr().err
    assert "bake: note: the 30-face level is left out of the chain, over max_flip 0.02" in err
    # 300 faces is too coarse for 0.02 at these sizes: shown where nothing is within it, and said.
    assert main(["lod", str(dense), "--out", str(tmp_path / "b"), "--faces", "300", *args]) == 0
    (level,) = json.loads((tmp_path / "b" / "lod.json").read_text())["levels"]
    over = [s for s in level["shown_at_px"] if level["flip_mean"][str(s)] > 0.02]
    assert over and level["over_max_flip_px"] == over
    assert "no level of the chain is within it there" in capsys.readouterr().err


@pytest.mark.parametrize("faces", ["100,,50", "100,", ","])
def test_a_face_list_with_an_empty_item_is_refused(tmp_path, capsys, faces):
    # "100,,50" was taken as 100,50.
    with pytest.raises(SystemExit) as stop:
        main(["lod", str(tmp_path / "any.obj"), "--out", str(tmp_path / "out"), "--faces", faces])
    assert stop.value.code == 2 and "expected a comma-separated list" in capsys.readouterr().err


def test_lod_glb_carries_the_chain_with_each_levels_own_frames(chain):
    _, out, record = chain
    data = (out / "lod.glb").read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    binary = data[28 + length :]
    root = document["nodes"][document["scenes"][0]["nodes"][0]]
    ids = root["extensions"]["MSFT_lod"]["ids"]
    coverage = root["extras"]["MSFT_screencoverage"]
    assert len(ids) == len(record["levels"]) - 1 and "MSFT_lod" in document["extensionsUsed"]
    assert "MSFT_lod" not in document.get("extensionsRequired", [])
    assert coverage == [lv["screen_coverage"] for lv in record["levels"]] and coverage[-1] == 0.0
    assert all(a > b for a, b in zip(coverage, coverage[1:], strict=False))
    for node, level in zip([root] + [document["nodes"][i] for i in ids], record["levels"], strict=True):
        primitive = document["meshes"][node["mesh"]]["primitives"][0]
        accessor = document["accessors"][primitive["attributes"]["TANGENT"]]
        view = document["bufferViews"][accessor["bufferView"]]
        offset = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
        stored = np.frombuffer(binary, np.float32, count=accessor["count"] * 4, offset=offset).reshape(-1, 4)
        low = with_smooth_normals(load_mesh(out / level["folder"] / "low.obj"))
        _, _, expected = glb_vertices(low, low_poly_tangents(low))
        assert np.array_equal(stored, expected.astype(np.float32))


def test_the_report_page_holds_the_chain_in_one_file(chain):
    _, out, record = chain
    page = (out / "index.html").read_text()
    assert page.count("<img") == 1 + len(record["levels"]) and "src='data:image/png;base64," in page
    assert "http" not in page.replace("http-equiv", "")  # nothing fetched from elsewhere
    for level in record["levels"]:
        assert f"<td>{level['faces']:,}</td>" in page and (out / "images" / f"{level['folder']}.png").is_file()


def test_lod_glb_passes_the_khronos_validator(chain):
    _, out, _ = chain
    (issues,) = khronos_issues(out / "lod.glb")
    print(f"lod.glb: {issues['numErrors']} errors, {issues['numWarnings']} warnings, {issues['numInfos']} infos")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def test_ktx2_textures_are_embedded_and_their_normal_error_measured(tmp_path):
    from bake.io.ktx2 import encoder

    if encoder() is None:
        pytest.skip("the Basis Universal encoder is not installed (make validator)")
    dense = tmp_path / "torus.obj"
    write_obj(dense, shapes.bumpy_torus(faces=8000))
    out = tmp_path / "lod"
    args = ["--faces", "1500,400", "--screen-sizes", "128,64", "--size", "512", "--samples", "1", "--up", "z"]
    assert main(["lod", str(dense), "--out", str(out), *args, "--textures", "ktx2", "--quiet"]) == 0
    record = json.loads((out / "lod.json").read_text())
    for level in record["levels"]:
        error = level["normal_map_ktx2_error_deg"]
        print(f"{level['faces']:,} faces, UASTC normal map decoded to BC7: p50 {error['p50']} deg, p99 {error['p99']}")
        assert error["decoded_as"] == "BC7" and 0 < error["p50"] <= error["p99"] < 3.0
    data = (out / "lod.glb").read_bytes()
    document = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    assert {image["mimeType"] for image in document["images"]} == {"image/ktx2"}
    assert all("KHR_texture_basisu" in t["extensions"] and "source" not in t for t in document["textures"])
    assert document["extensionsRequired"] == ["KHR_texture_basisu"]
    assert all(ktx.read_bytes().startswith(b"\xabKTX 20\xbb") for ktx in out.glob("level-*/normal_ts.ktx2"))
    # The chain was measured with the normal maps it ships, decoded as a GPU reads them: drawn
    # here again from the KTX2 in lod.glb, each level's FLIP where its maps were measured.
    from bake.io.ktx2 import decode_normals

    surface = with_smooth_normals(load_mesh(dense))
    for level in record["levels"]:
        ktx2 = out / level["folder"] / "normal_ts.ktx2"
        assert ktx2.read_bytes() in data
        top = max(level["shown_at_px"] or record["screen_sizes"][:1])  # as lod sized its maps
        shipped = _flip(surface, out / level["folder"], top, decode_normals(ktx2))
        png = _flip(surface, out / level["folder"], top)
        print(f"{level['faces']:,} faces at {top} px: mean FLIP {shipped:.5f} with KTX2, {png:.5f} with PNG")
        assert abs(shipped - level["flip_mean"][str(top)]) < 1e-6 and shipped != png
    # The validator (2.0.0-dev.3.10, the newest on npm) has no KHR_texture_basisu and no KTX2
    # reader (glTF-Validator issue #177): it warns on every image/ktx2, for its MIME type and its
    # unread format. Those two warnings on those images are allowed; any other issue is not.
    (issues,) = khronos_issues(out / "lod.glb")
    ktx2 = {f"/images/{i}" for i, image in enumerate(document["images"]) if image["mimeType"] == "image/ktx2"}
    unknown = {(f"{p}/mimeType", "VALUE_NOT_IN_LIST") for p in ktx2} | {(p, "IMAGE_UNRECOGNIZED_FORMAT") for p in ktx2}
    warnings = [(m["pointer"], m["code"]) for m in issues["messages"] if m["severity"] == 1]
    print(f"lod.glb with KTX2: {issues['numErrors']} errors, warnings {sorted(set(c for _, c in warnings))}")
    assert issues["numErrors"] == 0 and warnings and set(warnings) <= unknown, issues["messages"][:5]
