"""UDIM tiles (`tiles`): the atlas packed into several textures, baked and written tile by tile."""

import json

import numpy as np
import pytest
from conftest import angle_deg, khronos_issues
from test_unwrap import _chart_gap_px

from bake.cli.main import main
from bake.io import read_image, write_obj
from bake.io.gltf_check import check_gltf
from bake.maps import bake_maps, join_tiles, measure_deviation
from bake.mesh import Mesh, edge_uses, with_smooth_normals
from bake.raycast import build_scene
from bake.simplify import simplify
from bake.texels import texel_samples
from bake.unwrap import unwrap
from fixtures import shapes

TILES = ("1001", "1002", "1003")


def _run(*args: object) -> int:
    return main([str(a) for a in args])


def _tile_of(mesh: Mesh) -> np.ndarray:
    assert mesh.uvs is not None
    return np.floor(mesh.uvs[mesh.faces][..., 0].mean(axis=1)).astype(int)


def _area(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    c = positions[faces]
    return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)


def _uv_area(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    c = uvs[faces]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_unwrap_into_tiles_keeps_the_surface_at_one_texel_density(torus):
    low = simplify(torus, target_faces=2000).mesh
    result = unwrap(low, size_px=256, padding_px=4, tiles=3)
    out, uv = result.mesh, result.mesh.uvs
    tile = _tile_of(out)
    # Every face lies wholly in one tile's square, the faces come tile by tile, no tile is empty.
    corners = uv[out.faces]
    assert ((corners[..., 0] >= tile[:, None]) & (corners[..., 0] <= tile[:, None] + 1)).all()
    assert corners[..., 1].min() >= 0 and corners[..., 1].max() <= 1
    assert np.array_equal(np.unique(tile), [0, 1, 2]) and (np.diff(tile) >= 0).all()
    # The same surface: each output face is an input face, each input face once; split vertices
    # keep the position and normal of the vertex they came from.
    assert np.array_equal(out.positions, low.positions[result.source_vertex])
    assert np.array_equal(out.normals, with_smooth_normals(low).normals[result.source_vertex])
    source_faces = np.sort(result.source_vertex[out.faces], axis=1)
    assert np.array_equal(np.unique(source_faces, axis=0), np.unique(np.sort(low.faces, axis=1), axis=0))
    assert len(source_faces) == low.face_count
    # The torus is still closed on the input's vertices: no face lost or doubled.
    assert (edge_uses(result.source_vertex[out.faces]) == 2).all()
    # Equal surface per tile, and a texel covers the same surface in every tile.
    area = _area(out.positions, out.faces)
    per_tile = np.array([area[tile == k].sum() for k in range(3)])
    assert np.abs(per_tile / per_tile.mean() - 1).max() < 0.05, per_tile
    density = [_uv_area(uv, out.faces[tile == k]).sum() / per_tile[k] for k in range(3)]
    assert np.allclose(density, density[0], rtol=1e-9), density
    # Each tile's charts keep the gutter asked for, and no two faces share a texel.
    for k in range(3):
        faces = out.faces[tile == k]
        assert _chart_gap_px((uv - [k, 0]) * 256, faces) >= 4
        assert texel_samples(out, size_px=256, faces=np.flatnonzero(tile == k), tile=k).overlapping == 0
    assert result.gutter_px == 4 and len(result.tile_px) == 3


def test_a_tile_samples_as_its_faces_alone_in_the_unit_square(torus):
    low = unwrap(simplify(torus, target_faces=1000).mesh, size_px=128, padding_px=2, tiles=2).mesh
    ids = np.flatnonzero(_tile_of(low) == 1)
    tiled = texel_samples(low, size_px=128, samples=4, faces=ids, tile=1)
    alone = texel_samples(Mesh(low.positions, low.faces[ids], uvs=low.uvs - [1.0, 0.0]), size_px=128, samples=4)
    assert len(tiled.face) > 1000
    assert np.array_equal(tiled.texel, alone.texel) and np.array_equal(tiled.face, ids[alone.face])
    assert np.array_equal(tiled.barycentric, alone.barycentric)


def test_tiled_bake_matches_the_analytic_torus():
    bumps = shapes.TorusBumps()
    dense = with_smooth_normals(shapes.bumpy_torus(faces=300_000, bumps=bumps))
    low = unwrap(simplify(dense, target_faces=3000).mesh, size_px=512, padding_px=4, tiles=3).mesh
    tile = _tile_of(low)
    samples = [texel_samples(low, size_px=512, faces=np.flatnonzero(tile == k), tile=k) for k in range(3)]
    scene = build_scene(dense)
    dev = measure_deviation(scene, low, samples)
    maps = join_tiles(
        [
            bake_maps(
                scene,
                low,
                one,
                max_front=dev.max_distance,
                max_back=dev.max_distance,
                retry_distance=dev.retry_distance,
                keep_hit_points=True,
            )
            for one in samples
        ]
    )
    assert maps.normal_os.shape == (512, 3 * 512, 3) and maps.samples == sum(len(s.face) for s in samples)
    for k in range(3):
        assert maps.covered[:, k * 512 : (k + 1) * 512].mean() > 0.4
    c = maps.covered
    err = angle_deg(maps.normal_os[c], shapes.torus_truth(bumps, maps.hit_points[c]))
    p50, p99 = np.percentile(err, [50, 99])
    # The single-texture bake's bounds (tests/test_maps.py), on as many texels in three tiles.
    assert p50 <= 0.4 and p99 <= 0.8, f"object-space error p50 {p50:.3f} p99 {p99:.3f} deg"


@pytest.fixture(scope="module")
def tiled_run(torus_obj, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiles") / "bake"
    args = ["--out", out, "--size", "128", "--samples", "1", "--padding", "2", "--quiet"]
    assert _run("run", torus_obj, "--faces", "800", "--tiles", "3", *args) == 0
    return out


def test_run_writes_a_file_per_tile_and_map(tiled_run):
    out = tiled_run
    maps = ["normal_ts.png", "normal_os.png", "height.exr", "height.png", "ao.png"]
    expected = {f"{m.rsplit('.', 1)[0]}.{t}.{m.rsplit('.', 1)[1]}" for m in maps for t in TILES}
    assert {p.name for p in out.iterdir()} == expected | {"low.obj", "low.mtl", "low.glb", "manifest.json"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["outputs"]) == {p.name for p in out.iterdir()}
    assert manifest["settings"]["tiles"] == 3
    low = manifest["low_poly"]
    assert [t["udim"] for t in low["tiles"]] == [1001, 1002, 1003] and low["faces_outside_tiles"] == 0
    assert sum(t["faces"] for t in low["tiles"]) == low["faces"]
    assert all(t["atlas_coverage"] > 0.3 for t in low["tiles"])
    assert manifest["outputs"]["normal_ts.1002.png"]["udim"] == 1002
    # One encoding across the tiles: the height PNGs share their range (their tile and size apart).
    records = [
        {k: v for k, v in manifest["outputs"][f"height.{t}.png"].items() if k not in ("udim", "bytes")} for t in TILES
    ]
    assert "range" in records[0] and all(r == records[0] for r in records)
    for t in TILES:
        assert read_image(out / f"normal_ts.{t}.png").shape == (128, 128, 3)
    # low.obj draws each tile in its own material, low.mtl names each tile's files.
    obj = (out / "low.obj").read_text().splitlines()
    assert [line for line in obj if line.startswith("usemtl")] == [f"usemtl baked_{t}" for t in TILES]
    mtl = (out / "low.mtl").read_text()
    assert all(f"newmtl baked_{t}\n" in mtl and f"norm normal_ts.{t}.png" in mtl for t in TILES)


def test_the_glb_has_a_primitive_and_material_per_tile(tiled_run):
    out = tiled_run
    checked = check_gltf(out / "low.glb")
    tree = checked.tree
    (mesh,) = tree["meshes"]
    assert [p["material"] for p in mesh["primitives"]] == [0, 1, 2]
    assert [m["name"] for m in tree["materials"]] == [f"low_baked_{t}" for t in TILES]
    manifest = json.loads((out / "manifest.json").read_text())
    faces = 0
    for primitive, tile in zip(mesh["primitives"], manifest["low_poly"]["tiles"], strict=True):
        uv = checked.values(primitive["attributes"]["TEXCOORD_0"])
        assert uv.min() >= 0 and uv.max() <= 1  # glTF has no UDIM: each tile's u moved into [0, 1]
        faces += checked.accessors[primitive["indices"]].count // 3
        assert checked.accessors[primitive["indices"]].count // 3 == tile["faces"]
    assert faces == manifest["low_poly"]["faces"]
    # Each material embeds its own tile's normal map, as written.
    images = tree["images"]
    normals = [images[tree["textures"][m["normalTexture"]["index"]]["source"]] for m in tree["materials"]]
    assert [i["name"] for i in normals] == [f"{t}_normal_ts" for t in TILES]
    report = khronos_issues(out / "low.glb")[0]
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]


def test_directx_tiles_embed_the_same_opengl_maps_in_the_glb(tiled_run, torus_obj, tmp_path):
    dx = tmp_path / "dx"
    args = ["--out", dx, "--size", "128", "--samples", "1", "--padding", "2", "--quiet"]
    assert _run("run", torus_obj, "--faces", "800", "--tiles", "3", "--flip-green", *args) == 0
    # The files are DirectX (-Y green); low.glb embeds each tile's +Y map, as without the flag.
    for t in TILES:
        gl, directx = read_image(tiled_run / f"normal_ts.{t}.png"), read_image(dx / f"normal_ts.{t}.png")
        assert np.array_equal(gl[..., [0, 2]], directx[..., [0, 2]]) and not np.array_equal(gl, directx)
    assert (dx / "low.glb").read_bytes() == (tiled_run / "low.glb").read_bytes()
    assert not [p for p in dx.iterdir() if p.name.startswith(".")]


def test_baking_onto_the_tiled_low_poly_gives_the_same_maps(tiled_run, torus_obj, tmp_path, capsys):
    again = tmp_path / "again"
    args = ["--out", again, "--size", "128", "--samples", "1", "--padding", "2", "--quiet"]
    assert _run("maps", torus_obj, tiled_run / "low.obj", "--tiles", "3", *args) == 0
    for t in TILES:
        assert (again / f"normal_os.{t}.png").read_bytes() == (tiled_run / f"normal_os.{t}.png").read_bytes()
    # Without `tiles`, the faces beyond the unit square get no map, and the note says so.
    single = tmp_path / "single"
    assert _run("maps", torus_obj, tiled_run / "low.obj", *args[:-1], "--out", single) == 0
    manifest = json.loads((single / "manifest.json").read_text())
    outside = manifest["low_poly"]["faces_outside_unit_square"]
    tiles = manifest["low_poly"]["notes"]
    assert outside > 0 and any("reach UDIM tile 1003" in n and "`tiles` 3" in n for n in tiles), tiles
    assert "--tiles 3 bakes them" in capsys.readouterr().err


def test_render_reads_the_tiles(tiled_run, tmp_path, capsys):
    assert _run("render", tiled_run, "--technique", "normal_ts", "--out", tmp_path / "r.png", "--size", "128") == 0
    image = read_image(tmp_path / "r.png")
    assert image.shape[:2] == (128, 128) and image.max() > 0.2


@pytest.mark.parametrize("value", ["0", "11", "two"])
def test_tiles_out_of_range_exit_2(torus_obj, tmp_path, value, capsys):
    with pytest.raises(SystemExit) as exc:
        _run("run", torus_obj, "--out", tmp_path / "o", "--tiles", value)
    assert exc.value.code == 2 and "--tiles" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_chain_refuses_tiles(torus_obj, tmp_path, capsys):
    assert _run("lod", torus_obj, "--out", tmp_path / "chain", "--tiles", "2") == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--tiles" in err and not (tmp_path / "chain").exists()


def test_a_tile_with_no_texel_is_refused(torus_obj, tmp_path, capsys):
    low = unwrap(simplify(shapes.bumpy_torus(faces=20_000), target_faces=500).mesh, size_px=64, padding_px=2).mesh
    write_obj(tmp_path / "low.obj", low)
    out = tmp_path / "o"
    assert _run("maps", torus_obj, tmp_path / "low.obj", "--tiles", "2", "--out", out, "--quiet") == 3
    err = capsys.readouterr().err
    assert "no face's uvs lie in UDIM tile 1002 (u from 1 to 2)" in err and err.count("\n") == 1
    assert not out.exists()


def test_tiles_in_a_batch_config(torus_obj, tmp_path):
    config = tmp_path / "batch.toml"
    config.write_text(
        f'[defaults]\nsize = 64\nsamples = 1\nfaces = 500\ntiles = 2\n[[asset]]\nname = "t"\ndense = "{torus_obj}"\n'
    )
    assert _run("batch", config, "--out", tmp_path / "out", "--quiet") == 0
    names = {p.name for p in (tmp_path / "out" / "t").iterdir()}
    assert {"normal_ts.1001.png", "normal_ts.1002.png"} <= names and "normal_ts.png" not in names
    config.write_text(config.read_text().replace("tiles = 2", "tiles = 12"))
    assert _run("batch", config, "--out", tmp_path / "out2", "--quiet") != 0
