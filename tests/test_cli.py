"""The `bake` command: success, determinism, each bad-input path, exit codes, no partial output."""

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bake.cli.main import main
from bake.io import load_mesh, read_image, write_obj
from bake.mesh import Mesh
from fixtures import shapes


def _run(*args: str) -> int:
    return main([str(a) for a in args])


def _fast(out: Path) -> list[str]:
    return ["--out", str(out), "--size", "128", "--samples", "1", "--padding", "2"]


def test_run_writes_every_output_and_a_readable_manifest(torus, torus_obj, tmp_path, capsys):
    out = tmp_path / "bake"
    assert _run("run", torus_obj, "--faces", "800", *_fast(out)) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {
        "low.obj",
        "low.glb",
        "low.mtl",
        "normal_ts.png",
        "normal_os.png",
        "height.exr",
        "height.png",
        "ao.png",
        "manifest.json",
    }
    m = json.loads((out / "manifest.json").read_text())
    assert m["inputs"]["dense"]["faces"] == torus.face_count and len(m["inputs"]["dense"]["sha256"]) == 64
    assert m["low_poly"]["faces"] <= 800 and 0.2 < m["low_poly"]["atlas_coverage"] < 1.0
    assert m["rays"]["missed"] == 0 and m["rays"]["max_front"] > 0
    assert m["tangent_space"]["basis"].startswith("MikkTSpace")
    assert set(m["seconds"]) >= {"load", "simplify", "fit", "unwrap", "texels", "rays", "write"}
    fit = m["low_poly"]["fit"]
    assert fit["rms_after"] < fit["rms_before"] and fit["iterations"] >= 1
    lo, hi = m["height_range"]
    png = read_image(out / "height.png")[..., 0]
    exr = read_image(out / "height.exr")[..., 0]
    assert png.shape == (128, 128) and exr.shape == (128, 128)
    covered = exr != 0
    # The 16-bit PNG decodes to the EXR within its quantisation step.
    assert np.abs(lo + png[covered] * (hi - lo) - exr[covered]).max() <= (hi - lo) / 65535 * 1.01
    ts = read_image(out / "normal_ts.png") * 2 - 1
    assert np.allclose(np.linalg.norm(ts, axis=2), 1.0, atol=1e-3)  # padded and unit everywhere
    assert not list(tmp_path.glob(".*partial*"))
    assert "atlas coverage" in capsys.readouterr().out


def test_no_fit_keeps_the_simplifier_positions(torus_obj, tmp_path, capsys):
    for name, extra in (("fitted", []), ("raw", ["--no-fit"])):
        assert _run("simplify", torus_obj, "-o", tmp_path / f"{name}.obj", "--faces", "600", *extra) == 0
    printed = capsys.readouterr().out
    assert printed.count("RMS to the dense surface") == 1
    fitted, raw = load_mesh(tmp_path / "fitted.obj"), load_mesh(tmp_path / "raw.obj")
    assert np.array_equal(fitted.faces, raw.faces) and not np.allclose(fitted.positions, raw.positions)
    assert _run("run", torus_obj, "--faces", "600", *_fast(tmp_path / "bake"), "--no-fit", "--quiet") == 0
    m = json.loads((tmp_path / "bake" / "manifest.json").read_text())
    assert m["low_poly"]["fit"] is None and "fit" not in m["seconds"] and m["settings"]["fit"] is False


def test_two_runs_give_the_same_bytes(torus_obj, tmp_path):
    for name in ("a", "b"):
        assert _run("run", torus_obj, "--faces", "600", *_fast(tmp_path / name), "--samples", "4", "--quiet") == 0
    for f in sorted((tmp_path / "a").iterdir()):
        other = tmp_path / "b" / f.name
        if f.name == "manifest.json":
            # Wall times and the ray rate differ from run to run; nothing else may.
            a, b = json.loads(f.read_text()), json.loads(other.read_text())
            for m in (a, b):
                m.pop("seconds")
                m["rays"].pop("rays_per_second")
            assert a == b
        else:
            assert f.read_bytes() == other.read_bytes(), f.name


def test_a_run_that_reuses_an_earlier_runs_stages_writes_the_same_bytes(torus_obj, tmp_path):
    """`bake lod`'s bakes share one Reuse: the second bake of a count (here with more maps)
    takes its scene, low-poly and atlas from the first and writes what a fresh run writes."""
    from bake.pipeline import Reuse, run
    from bake.settings import BakeSettings

    settings = BakeSettings(faces=600, size_px=128, samples=1, padding_px=2)
    reuse = Reuse()
    first = run(torus_obj, tmp_path / "first", replace(settings, maps=("normal_ts",)), reuse=reuse)
    again = run(torus_obj, tmp_path / "again", replace(settings, maps=("normal_ts", "height")), reuse=reuse)
    fresh = run(torus_obj, tmp_path / "fresh", replace(settings, maps=("normal_ts", "height")))
    assert "reused" not in first.manifest["low_poly"] and "reused" not in fresh.manifest["low_poly"]
    assert again.manifest["low_poly"]["reused"] == ["simplify", "fit", "scene", "unwrap"]
    assert not {"simplify", "fit", "scene", "unwrap"} & set(again.manifest["seconds"])
    assert set(fresh.manifest["seconds"]) >= {"simplify", "fit", "scene", "unwrap", "rays"}
    for f in sorted((tmp_path / "fresh").iterdir()):
        if f.name != "manifest.json":
            assert f.read_bytes() == (tmp_path / "again" / f.name).read_bytes(), f.name
    assert (tmp_path / "first" / "normal_ts.png").read_bytes() == (tmp_path / "fresh" / "normal_ts.png").read_bytes()
    a, b = again.manifest, fresh.manifest
    for m in (a, b):
        m.pop("seconds")
        m["rays"].pop("rays_per_second")
    a["low_poly"].pop("reused")
    assert a == b
    # A Reuse serves one dense mesh only.
    other = tmp_path / "other.obj"
    write_obj(other, shapes.bumpy_torus(faces=2_000))
    with pytest.raises(ValueError, match="another dense mesh"):
        run(other, tmp_path / "other", settings, reuse=reuse)
    assert not (tmp_path / "other").exists()


def test_maps_onto_an_artist_low_poly_and_flip_green(torus_obj, tmp_path):
    low = tmp_path / "low.obj"
    assert _run("simplify", torus_obj, "-o", low, "--faces", "500") == 0
    assert _run("unwrap", low, "-o", tmp_path / "low_uv.obj", "--size", "128", "--padding", "2") == 0
    assert _run("maps", torus_obj, tmp_path / "low_uv.obj", *_fast(tmp_path / "gl"), "--quiet") == 0
    assert _run("maps", torus_obj, tmp_path / "low_uv.obj", *_fast(tmp_path / "dx"), "--flip-green", "--quiet") == 0
    gl, dx = read_image(tmp_path / "gl" / "normal_ts.png"), read_image(tmp_path / "dx" / "normal_ts.png")
    assert np.abs(gl[..., 1] + dx[..., 1] - 1.0).max() < 2e-5 and np.array_equal(gl[..., 0], dx[..., 0])
    # low.mtl names the +Y map, and leaves the -Y one out, saying why (an OBJ importer reads +Y).
    assert "norm normal_ts.png" in (tmp_path / "gl" / "low.mtl").read_text()
    mtl = (tmp_path / "dx" / "low.mtl").read_text()
    assert "normal_ts.png" not in mtl.replace("# normal_ts.png is baked -Y (DirectX)", "") and "-Y (DirectX)" in mtl
    dx_manifest = json.loads((tmp_path / "dx" / "manifest.json").read_text())
    assert "OBJ importers read +Y" in dx_manifest["outputs"]["low.mtl"]["note"]
    # The baked low.obj carries the uvs it was given.
    m = json.loads((tmp_path / "gl" / "manifest.json").read_text())
    assert m["inputs"]["low"]["has_uvs"] and m["command"] == "maps"
    # Only the file is DirectX: the maps the library returns stay +Y, and the two GLBs agree.
    from bake.pipeline import bake_onto
    from bake.settings import BakeSettings

    settings = BakeSettings(size_px=128, samples=1, padding_px=2)
    plain = bake_onto(torus_obj, tmp_path / "low_uv.obj", tmp_path / "gl2", settings)
    flipped = bake_onto(torus_obj, tmp_path / "low_uv.obj", tmp_path / "dx2", replace(settings, flip_green=True))
    assert np.array_equal(plain.maps.normal_ts, flipped.maps.normal_ts)
    assert (tmp_path / "gl2" / "low.glb").read_bytes() == (tmp_path / "dx2" / "low.glb").read_bytes()


def _broken(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.obj"
    if kind == "empty":
        path.write_text("# nothing here\n")
    elif kind == "nan":
        path.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    elif kind == "index":
        path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    elif kind == "two-corner-face":
        path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n")
    elif kind == "huge":  # xatlas looped on its float32 overflow, memory past 10 GB
        path.write_text("v 0 0 0\nv 1e38 0 0\nv 0 1e38 0\nf 1 2 3\n")
    elif kind == "vast":  # float64 products overflowed in the fit's surface samples
        path.write_text("v 0 0 0\nv 1e308 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n")
    elif kind == "tiny":
        path.write_text("v 0 0 0\nv 1e-20 0 0\nv 0 1e-20 0\nf 1 2 3\n")
    elif kind == "polyline":
        path.write_text("v 0 0 0\nv 1 0 0\nl 1 2\n")
    elif kind == "degenerate":
        path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    elif kind == "garbage":
        path = tmp_path / "garbage.ply"
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\x00\xff")
    elif kind == "missing":
        path = tmp_path / "missing.obj"
    elif kind == "folder":
        path = tmp_path / "folder.obj"
        path.mkdir()
    elif kind == "format":
        path = tmp_path / "mesh.xyz"
        path.write_text("0 0 0\n")
    return path


@pytest.mark.parametrize(
    "kind",
    [
        "empty",
        "nan",
        "huge",
        "vast",
        "tiny",
        "index",
        "two-corner-face",
        "polyline",
        "degenerate",
        "garbage",
        "missing",
        "folder",
        "format",
    ],
)
def test_bad_dense_mesh_exits_3_with_one_line_and_no_output(kind, tmp_path, capsys):
    path = _broken(tmp_path, kind)
    out = tmp_path / "out"
    assert _run("run", path, *_fast(out)) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith("bake: error: ") and str(path) in err and "\n" not in err, err
    assert not out.exists() and not list(tmp_path.glob(".*partial*"))


def test_low_poly_without_uvs_exits_3(torus_obj, tmp_path, capsys):
    low = tmp_path / "low.obj"
    write_obj(low, shapes.bumpy_torus(faces=500))
    assert _run("maps", torus_obj, low, *_fast(tmp_path / "out")) == 3
    err = capsys.readouterr().err
    assert str(low) in err and "texture coordinates" in err and "--unwrap" in err
    assert not (tmp_path / "out").exists()
    assert _run("maps", torus_obj, low, *_fast(tmp_path / "out"), "--unwrap", "--quiet") == 0


def test_overlapping_uvs_are_said(tmp_path, capsys):
    # Mirrored or stacked uvs baked without a word: each texel holds the first face's values.
    write_obj(tmp_path / "dense.obj", shapes.plane(cells=16))
    quad = shapes.plane(cells=2)  # four quads; each gets the whole unit square
    corners = quad.positions[quad.faces]  # (8, 3, 3)
    centre = corners[..., :2].mean(axis=1, keepdims=True)
    uvs = (corners[..., :2] - np.floor(centre * 2) / 2) * 2
    soup = Mesh(corners.reshape(-1, 3), np.arange(24).reshape(-1, 3), uvs=uvs.reshape(-1, 2))
    write_obj(tmp_path / "low.obj", soup)
    args = ["maps", tmp_path / "dense.obj", tmp_path / "low.obj", *_fast(tmp_path / "out"), "--maps", "normal_os"]
    assert _run(*args) == 0
    err = capsys.readouterr().err
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    baked, extra = manifest["rays"]["samples"], manifest["low_poly"]["overlapping_samples"]
    assert extra == 3 * baked  # four faces over each sample
    said = f"overlapping or mirrored uvs: {extra:,} claims on texel samples by a face under another (of {baked:,}"
    assert said in err and "so normal_os holds that face's values" in err, err


def test_uvs_all_outside_the_unit_square_are_said_so(tmp_path, capsys):
    write_obj(tmp_path / "dense.obj", shapes.plane(cells=16))
    low = shapes.plane(cells=2)
    write_obj(tmp_path / "low.obj", Mesh(low.positions, low.faces, uvs=low.uvs + [1.0, 0.0]))  # tile 1002
    assert _run("maps", tmp_path / "dense.obj", tmp_path / "low.obj", *_fast(tmp_path / "out")) == 3
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.endswith("every uv lies outside the unit square (u 1 to 2, v 0 to 1); move them into [0, 1]"), err
    assert not (tmp_path / "out").exists()


def _ridge(cells: int, flat: bool) -> Mesh:
    """Two planes meeting at a ridge along y (x = 0.5, z = 0.2), uvs = (x, y) unbroken across it;
    with `flat`, each face's own normal (a hard edge at the ridge)."""
    plane = shapes.plane(cells=cells)
    x = plane.positions[:, 0]
    positions = plane.positions + np.stack([0 * x, 0 * x, 0.4 * (0.5 - np.abs(x - 0.5))], axis=1)
    mesh = Mesh(positions, plane.faces, uvs=plane.uvs)
    if not flat:
        return mesh
    corners = positions[plane.faces]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return Mesh(
        corners.reshape(-1, 3),
        np.arange(3 * len(plane.faces)).reshape(-1, 3),
        uvs=plane.uvs[plane.faces].reshape(-1, 2),
        normals=np.repeat(normal, 3, axis=0),
    )


def test_hard_edges_without_uv_seams_are_said_and_rays_follow_averaged_normals(tmp_path, capsys):
    from bake.maps.baking import ray_mesh
    from bake.pipeline import hard_edges_without_seams

    low = _ridge(2, flat=True)
    # The ridge's two edges split the normals and not the uvs; the quads' diagonals split neither.
    assert hard_edges_without_seams(low) == 2
    rays = ray_mesh(low)
    ridge = np.isclose(low.positions[:, 0], 0.5)
    np.testing.assert_allclose(rays.normals[ridge], np.broadcast_to([0.0, 0.0, 1.0], (ridge.sum(), 3)), atol=1e-12)
    np.testing.assert_array_equal(rays.normals[~ridge], low.normals[~ridge])  # no split there: as given
    smooth = _ridge(2, flat=False)
    from bake.mesh import with_smooth_normals

    smooth = with_smooth_normals(smooth)
    assert ray_mesh(smooth) is smooth and hard_edges_without_seams(smooth) == 0
    write_obj(tmp_path / "dense.obj", _ridge(32, flat=False))
    write_obj(tmp_path / "low.obj", low)
    args = ["maps", tmp_path / "dense.obj", tmp_path / "low.obj", *_fast(tmp_path / "out"), "--maps", "normal_ts"]
    assert _run(*args) == 0
    err = capsys.readouterr().err
    assert "2 hard edges (split normals) have no uv seam" in err, err


def test_low_poly_far_from_the_dense_mesh_exits_3(torus_obj, tmp_path, capsys):
    far = shapes.uv_sphere(rings=12)
    low = tmp_path / "far.obj"
    write_obj(low, Mesh(far.positions * 0.1 + 40.0, far.faces, uvs=far.uvs))
    assert _run("maps", torus_obj, low, *_fast(tmp_path / "out")) == 3
    err = capsys.readouterr().err
    assert "rays found no dense surface" in err and str(low) in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["--samples", "3"],
        ["--size", "8"],
        ["--maps", "albedo"],
        ["--faces", "10", "--ratio", "0.5"],
        ["--ratio", "1.5"],
        ["--max-front", "-1"],
        ["--padding", "x"],
        ["--ao-rays", "0"],
        ["--ao-distance", "-1"],
        ["--maps", "ao,cavity"],
        ["--max-flip", "0"],
    ],
)
def test_bad_arguments_exit_2(torus_obj, tmp_path, args):
    with pytest.raises(SystemExit) as stop:
        _run("run", torus_obj, "--out", tmp_path / "out", *args)
    assert stop.value.code == 2
    assert not (tmp_path / "out").exists()


def test_ambient_occlusion_is_baked_when_asked_for(torus_obj, tmp_path):
    out = tmp_path / "out"
    assert (
        _run("run", torus_obj, "--faces", "500", *_fast(out), "--maps", "height,ao", "--ao-rays", "8", "--quiet") == 0
    )
    m = json.loads((out / "manifest.json").read_text())
    assert set(m["outputs"]) == {"low.obj", "height.exr", "height.png", "ao.png", "manifest.json"}
    assert m["ao"]["rays"] == 8 and m["ao"]["derived"] and m["ao"]["distance"] > 0
    ao = read_image(out / "ao.png")[..., 0]
    assert 0.5 < ao.mean() <= 1.0 and ao.shape == (128, 128)
    # Baked by default (the appearance issue), with the shape's maps; a --maps without it has none.
    assert _run("run", torus_obj, "--faces", "500", *_fast(out), "--quiet") == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["maps"]["asked"] == "default" and m["settings"]["maps"] == "default"
    assert m["maps"]["baked"] == ["normal_ts", "normal_os", "height", "ao"] and (out / "ao.png").exists()
    assert m["maps"]["sources"]["ao"] == "the dense geometry" and m["maps"]["notes"] == []
    assert _run("run", torus_obj, "--faces", "500", *_fast(out), "--maps", "normal_ts,height", "--quiet") == 0
    assert not (out / "ao.png").exists() and json.loads((out / "manifest.json").read_text())["ao"] is None


def test_rerun_replaces_the_folder_as_a_whole(torus_obj, tmp_path, capsys):
    out = tmp_path / "out"
    assert _run("run", torus_obj, "--faces", "500", *_fast(out), "--quiet") == 0
    assert (out / "low.glb").exists() and (out / "height.exr").exists()
    # The earlier run's maps and GLB must not stay beside the new ones.
    assert _run("run", torus_obj, "--faces", "300", *_fast(out), "--maps", "normal_os", "--quiet") == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"low.obj", "normal_os.png", "manifest.json"}
    m = json.loads((out / "manifest.json").read_text())
    assert m["settings"]["maps"] == ["normal_os"] and set(m["outputs"]) == names
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    # A folder of other files is not bake's to replace: refused before anything runs.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert _run("run", torus_obj, "--faces", "300", *_fast(mine), "--quiet") == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {mine}: ") and "not one of bake's" in err and "\n" not in err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("where", ["proc", "file", "under-file"])
def test_an_output_that_cannot_be_written_is_refused_before_the_first_stage(
    torus_obj, tmp_path, capsys, monkeypatch, where
):
    import bake.pipeline

    def no_stage(*args, **kwargs):
        raise AssertionError("a stage ran before the output was checked")

    monkeypatch.setattr(bake.pipeline, "load_clean", no_stage)
    (tmp_path / "a-file").write_text("x")
    out = {"proc": Path("/proc/nope"), "file": tmp_path / "a-file", "under-file": tmp_path / "a-file" / "out"}[where]
    assert _run("run", torus_obj, *_fast(out), "--quiet") == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {out}: ") and "\n" not in err, err
    assert (tmp_path / "a-file").read_text() == "x"


def test_a_bake_folder_that_cannot_be_replaced_is_refused_in_one_line_and_kept(
    torus_obj, tmp_path, capsys, monkeypatch
):
    import os

    out = tmp_path / "out"
    assert _run("run", torus_obj, "--faces", "300", *_fast(out), "--maps", "normal_os", "--quiet") == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def unchanged() -> None:
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
        assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging or moved-aside folder left

    # A folder that does not let itself be moved (read-only for its user, immutable for root):
    # refused before the first stage.
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: False if Path(path) == out else real_access(path, mode))
    assert _run("run", torus_obj, "--faces", "300", *_fast(out), "--quiet") == 3
    err = capsys.readouterr().err.strip()
    assert err == f"bake: error: {out}: cannot replace it: the folder is read-only", err
    unchanged()
    monkeypatch.setattr(os, "access", real_access)
    # One that refuses only at the end: the old bake stays whole, and the error is one line.
    real_replace = os.replace

    def refuse(a, b):
        if Path(a) == out:
            raise PermissionError(1, "Operation not permitted", str(a), None, str(b))
        real_replace(a, b)

    monkeypatch.setattr(os, "replace", refuse)
    assert _run("run", torus_obj, "--faces", "300", *_fast(out), "--quiet") == 3
    err = capsys.readouterr().err.strip()
    assert err == f"bake: error: {out}: cannot replace it: Operation not permitted", err
    unchanged()


def test_simplify_and_unwrap_refuse_a_suffix_they_do_not_write(torus_obj, tmp_path, capsys):
    # `-o low.ply` used to get OBJ text, and the next step failed with "Not a ply file!".
    for command in (["simplify", torus_obj, "--faces", "300"], ["unwrap", torus_obj]):
        assert _run(*command, "-o", tmp_path / "low.ply") == 3
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"bake: error: {tmp_path / 'low.ply'}: ") and ".obj" in err
        assert not (tmp_path / "low.ply").exists()


def test_render_grid_reads_a_bake_folder_from_anywhere(torus_obj, tmp_path, monkeypatch):
    # The manifest kept the dense path as typed: `--grid` worked only from the bake's directory.
    import shutil

    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(torus_obj, work / "dense.obj")
    monkeypatch.chdir(work)
    assert _run("run", "dense.obj", "--faces", "400", *_fast(Path("bake")), "--quiet") == 0
    monkeypatch.chdir(tmp_path)
    assert _run("render", "work/bake", "--grid", "--out", "sheet.png", "--size", "64") == 0
    assert (tmp_path / "sheet.png").is_file()


def test_render_a_bake_and_its_sheet(torus_obj, tmp_path, capsys):
    bake = tmp_path / "bake"
    assert _run("run", torus_obj, "--faces", "600", *_fast(bake), "--quiet") == 0
    args = ["--size", "96", "--view", "30,25"]
    assert _run("render", bake, "--technique", "pom", "--out", tmp_path / "pom.png", *args) == 0
    assert _run("render", bake, "--technique", "pom", "--out", tmp_path / "again.png", *args) == 0
    assert (tmp_path / "pom.png").read_bytes() == (tmp_path / "again.png").read_bytes()
    assert read_image(tmp_path / "pom.png").shape == (96, 96, 3)
    assert _run("render", torus_obj, "--maps", bake, "--out", tmp_path / "dense.png", *args) == 0
    assert _run("render", bake, "--grid", "--out", tmp_path / "sheet.png", *args) == 0
    assert read_image(tmp_path / "sheet.png").shape[1] > 8 * 96
    out = capsys.readouterr().out
    assert "normal_ts" in out and "displace" in out


def test_a_sheet_draws_what_a_bake_of_fewer_maps_can(torus_obj, tmp_path, capsys):
    # A bake of normal_ts alone made `--grid` fail outright on the first technique it lacked.
    bake = tmp_path / "bake"
    assert _run("run", torus_obj, "--faces", "600", *_fast(bake), "--maps", "normal_ts", "--quiet") == 0
    args = ["--size", "64", "--up", "z"]
    assert _run("render", bake, "--grid", "--out", tmp_path / "sheet.png", *args) == 0
    out = capsys.readouterr().out
    assert "vertex" in out and "normal_ts" in out and "pom" not in out and "normal_os" not in out
    assert read_image(tmp_path / "sheet.png").shape[1] < 4 * 2.2 * 150  # three columns, not eight
    # One technique alone is still refused, naming the folder and the map.
    assert _run("render", bake, "--technique", "pom", "--out", tmp_path / "pom.png", *args) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {bake}: --technique pom: the bake has no height map"), err


def test_render_refuses_a_technique_without_maps(torus_obj, tmp_path, capsys):
    assert _run("render", torus_obj, "--technique", "bump", "--out", tmp_path / "x.png") == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith("bake: error: ") and str(torus_obj) in err
    assert not (tmp_path / "x.png").exists()


def test_render_checks_its_output_before_any_work(torus_obj, tmp_path, capsys):
    # A folder, a path that cannot be written and a non-PNG name: tracebacks, or PNG bytes
    # written under another suffix.
    (tmp_path / "folder.png").mkdir()
    for out, why in [
        (tmp_path / "folder.png", "is a folder"),
        (Path("/proc/nope.png"), "cannot write there"),
        (tmp_path / "view.jpg", "writes .png files only"),
    ]:
        assert _run("render", torus_obj, "--out", out, "--size", "32") == 3
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"bake: error: {out}: ") and why in err and "\n" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.png"]


def test_render_of_a_mesh_without_uvs_over_a_bake_says_which_mesh_to_give(torus_obj, tmp_path, capsys):
    bake = tmp_path / "bake"
    assert _run("run", torus_obj, "--faces", "600", *_fast(bake), "--maps", "normal_ts", "--quiet") == 0
    args = ["--maps", bake, "--technique", "normal_ts", "--out", tmp_path / "x.png", "--size", "32"]
    assert _run("render", torus_obj, *args) == 3
    err = capsys.readouterr().err.strip()
    assert err == (
        f"bake: error: {torus_obj}: the mesh has no texture coordinates: render the bake's own low-poly "
        f"(its folder, or {bake / 'low.obj'})"
    )  # it said "--unwrap makes an atlas", which render does not have


def test_lod_quiet_prints_nothing_not_even_notes(torus_obj, tmp_path, capsys):
    args = ["--faces", "1200,600,300", "--screen-sizes", "128,64", "--size", "128", "--samples", "1", "--up", "z"]
    assert _run("lod", torus_obj, "--out", tmp_path / "a", *args) == 0
    assert "bake: note: " in capsys.readouterr().err  # the chain has notes to say
    assert _run("lod", torus_obj, "--out", tmp_path / "b", *args, "--quiet") == 0
    assert capsys.readouterr() == ("", "")
    # The finest level, shown at no size, is drawn above the largest only: its coverage just
    # above 1, as the next level shown at the largest size needs 1 (both 1: lod.glb refused).
    levels = json.loads((tmp_path / "b" / "lod.json").read_text())["levels"]
    assert levels[0]["shown_at_px"] == [] and levels[0]["switch_px"] == 129
    coverage = [level["screen_coverage"] for level in levels]
    assert coverage == sorted(coverage, reverse=True) and len(set(coverage)) == len(coverage)


def test_a_torn_simplification_exits_3_unless_allowed(torus_obj, tmp_path, capsys, monkeypatch):
    # A simplifier that tears (as one that sees UV seams as cracks did): the guard must refuse
    # the result, whatever its error figures say, and --allow-tears must keep and flag it.
    import bake.pipeline
    from bake.simplify import simplify

    def tearing(mesh, **kwargs):
        result = simplify(mesh, **kwargs)
        return replace(result, mesh=replace(result.mesh, faces=result.mesh.faces[5:]))

    monkeypatch.setattr(bake.pipeline, "simplify", tearing)
    out = tmp_path / "out"
    assert _run("run", torus_obj, *_fast(out), "--faces", "500", "--quiet") == 3
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "tore" in err and "boundary edges" in err and str(torus_obj) in err
    assert "--allow-tears keeps it" in err and "`" not in err  # the library's parameter, as the flag
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    assert _run("run", torus_obj, *_fast(out), "--faces", "500", "--allow-tears", "--quiet") == 0
    low = json.loads((out / "manifest.json").read_text())["low_poly"]
    assert low["tears"] is True and low["topology"]["boundary_edges"] > 0


def test_topology_and_target_notes_reach_the_manifest(torus_obj, tmp_path, capsys):
    out = tmp_path / "out"
    assert _run("run", torus_obj, *_fast(out), "--faces", "500") == 0
    m = json.loads((out / "manifest.json").read_text())
    closed = {"bodies": 1, "boundary_edges": 0, "nonmanifold_edges": 0}
    assert m["inputs"]["dense"]["topology"] == closed and m["low_poly"]["topology"] == closed
    assert m["low_poly"]["tears"] is False and m["low_poly"]["notes"] == []
    # A target above the face count is said, not clamped silently.
    assert _run("run", torus_obj, *_fast(out), "--faces", "50000", "--no-fit") == 0
    err = capsys.readouterr().err
    assert "bake: note:" in err and "no more than the 50,000 asked" in err
    m = json.loads((out / "manifest.json").read_text())
    assert m["low_poly"]["target_faces"] == 50_000 and m["low_poly"]["faces"] == m["inputs"]["dense"]["faces"]
    assert m["low_poly"]["notes"]
    # With no target asked, the note names the default one, not a count nobody asked for.
    small = tmp_path / "small.obj"
    write_obj(small, shapes.uv_sphere(rings=12))
    assert _run("run", small, *_fast(tmp_path / "small")) == 0
    err = capsys.readouterr().err
    assert "no more than the default target: kept whole" in err and "asked" not in err, err


def test_low_obj_is_one_connected_surface_for_a_dcc_importer(torus_obj, tmp_path):
    # low.obj had one v line a vertex, so an importer that makes a vertex of each v line (Blender)
    # tore the closed low-poly along every UV seam. Its faces over the v lines must be closed.
    out = tmp_path / "out"
    assert _run("run", torus_obj, "--faces", "500", *_fast(out), "--quiet") == 0
    lines = (out / "low.obj").read_text().splitlines()
    faces = np.array([[int(c.split("/")[0]) for c in line.split()[1:]] for line in lines if line.startswith("f ")])
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert (uses == 2).all()  # every edge between two faces: no boundary, no seam torn
    low = load_mesh(out / "low.obj")
    assert low.vertex_count > sum(line.startswith("v ") for line in lines)  # the seams live in the vt lines


def test_merged_objects_are_said_on_stderr_and_in_the_manifest(tmp_path, capsys):
    # Two `o` objects and a missing mtllib were merged and passed without a word.
    a, b = shapes.bumpy_torus(faces=3000), shapes.uv_sphere(rings=12)
    path = tmp_path / "two.obj"
    write_obj(
        path,
        Mesh(np.concatenate([a.positions, b.positions * 0.3]), np.concatenate([a.faces, b.faces + a.vertex_count])),
    )
    text = path.read_text().splitlines(keepends=True)
    first_face = next(i for i, line in enumerate(text) if line.startswith("f "))
    text.insert(first_face, "o ring\n")
    text.insert(first_face + 1 + a.face_count, "o ball\n")
    path.write_text("mtllib two.mtl\n" + "".join(text))
    out = tmp_path / "out"
    assert _run("run", path, *_fast(out), "--faces", "600") == 0
    err = capsys.readouterr().err
    assert "bake: note: " in err and "2 objects (ring, ball) are merged into one mesh" in err
    assert "mtllib 'two.mtl' not found" in err
    notes = json.loads((out / "manifest.json").read_text())["inputs"]["dense"]["notes"]
    assert len(notes) == 2 and all(n.startswith(str(path)) for n in notes)


def test_texture_coordinates_too_large_for_float32_are_refused_naming_the_file(torus_obj, tmp_path, capsys):
    # They reached MikkTSpace and came back as "corner_uvs: face 5 ...", an internal array's name.
    sphere = shapes.uv_sphere(rings=12)
    low = tmp_path / "low.obj"
    write_obj(low, Mesh(sphere.positions, sphere.faces, uvs=sphere.uvs * 1e39))
    assert _run("maps", torus_obj, low, *_fast(tmp_path / "out")) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {low}: texture coordinates reach") and "corner_uvs" not in err


def test_a_bake_that_cannot_fit_in_memory_is_refused_up_front(torus_obj, tmp_path, capsys, monkeypatch):
    # It was killed by the kernel half-way instead.
    import bake.memory

    monkeypatch.setattr(bake.memory, "available_bytes", lambda: 300e6)
    out = tmp_path / "out"
    assert _run("run", torus_obj, *_fast(out), "--size", "4096") == 3
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the load stage's time
    assert err.startswith(f"bake: error: {torus_obj}: this bake needs about ") and "GB of memory available" in err
    assert "--size" in err and not out.exists()


def test_max_memory_bounds_a_bake_below_what_is_free(torus_obj, tmp_path, capsys):
    out = tmp_path / "out"
    assert _run("run", torus_obj, *_fast(out), "--max-memory", "0.2") == 3
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"bake: error: {torus_obj}: this bake needs about ") and "0.2 GB that --max-memory" in err
    assert not out.exists()
    assert _run("run", torus_obj, *_fast(out), "--max-memory", "64") == 0
    assert "max_memory_gb" not in json.loads((out / "manifest.json").read_text())["settings"]
    with pytest.raises(SystemExit) as stop:
        _run("run", torus_obj, *_fast(tmp_path / "x"), "--max-memory", "0")
    assert stop.value.code == 2 and "--max-memory: expected GB > 0" in capsys.readouterr().err


def test_the_memory_estimate_covers_what_a_bake_takes():
    # Measured peaks (bake.memory's table) lie below the estimate, and not far below.
    from bake.memory import bake_bytes

    for faces, size, samples, simplify, occlusion, measured in [
        (300_000, 256, 1, False, False, 259e6),
        (1_200_000, 256, 1, False, False, 398e6),
        (1_200_000, 256, 1, True, False, 771e6),
        (300_000, 4096, 1, False, False, 920e6),
        (300_000, 2048, 4, False, False, 495e6),
        (1_000_000, 4096, 1, True, False, 1311e6),
        (10_000_000, 4096, 1, True, False, 2269e6),
        (20_000_000, 4096, 1, True, False, 3849e6),
        (1_200_000, 256, 1, False, True, 478e6),
        (300_000, 2048, 4, False, True, 535e6),
        (1_200_000, 256, 1, True, True, 858e6),
    ]:
        estimate = bake_bytes(faces, size, samples, simplify=simplify, occlusion=occlusion)
        assert measured <= estimate * 1.05 and estimate < 1.6 * measured, (faces, size, samples, estimate)


def _textured_asset(tmp_path: Path, texture: str) -> Path:
    """tmp_path/asset/m.obj, a torus with uvs in material `a`, whose MTL reads `map_Kd texture`;
    beside it short.png, a PNG cut short (a copy stopped midway)."""
    from bake.io import write_png8_srgb

    folder = tmp_path / "asset"
    folder.mkdir()
    torus = shapes.bumpy_torus(faces=2000)
    write_obj(folder / "m.obj", Mesh(torus.positions, torus.faces, uvs=torus.positions[:, :2] * 0.3 % 1))
    (folder / "m.obj").write_text("mtllib m.mtl\nusemtl a\n" + (folder / "m.obj").read_text())
    (folder / "m.mtl").write_text(f"newmtl a\nmap_Kd {texture}\n")
    write_png8_srgb(folder / "short.png", np.random.default_rng(0).random((64, 64, 3)).astype(np.float32))
    (folder / "short.png").write_bytes((folder / "short.png").read_bytes()[:3000])
    return folder / "m.obj"


@pytest.mark.parametrize("case", ["missing", "outside", "unreadable", "options", "cut-short"])
def test_a_bad_texture_is_refused_in_one_line_with_nothing_written(tmp_path, capsys, monkeypatch, case):
    import bake.pipeline

    def no_stage(*args, **kwargs):
        raise AssertionError("the dense mesh was simplified before its texture was checked")

    monkeypatch.setattr(bake.pipeline, "simplify", no_stage)
    texture = {"missing": "gone.png", "outside": "../secret.png", "unreadable": "bad.png", "options": "-s 2 2 bad.png"}
    texture["cut-short"] = "short.png"
    mesh = _textured_asset(tmp_path, texture[case])
    (mesh.parent / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    (tmp_path / "secret.png").write_bytes(b"x")
    out = tmp_path / "out"
    assert _run("run", mesh, *_fast(out), "--maps", "base_color") == 3
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("bake: error:")]
    assert len(err) == 1 and ("m.mtl:2:" in err[0] or "bad.png" in err[0] or "short.png" in err[0]), err
    if case == "unreadable":  # the path and the reason, each once
        assert err[0].count("bad.png") == 1 and err[0].count("cannot read") == 1, err
    assert not out.exists() and not list(tmp_path.glob(".out*"))


@pytest.mark.parametrize("command", [["lod", "--levels", "2"], ["run", "--max-flip", "0.1"]])
def test_a_chain_or_a_search_checks_its_textures_before_its_first_bake(tmp_path, capsys, monkeypatch, command):
    import bake.pipeline

    def no_stage(*args, **kwargs):
        raise AssertionError("the dense mesh was simplified before its texture was checked")

    monkeypatch.setattr(bake.pipeline, "simplify", no_stage)
    mesh = _textured_asset(tmp_path, "short.png")
    name, *options = command
    assert _run(name, mesh, "--out", tmp_path / "out", *options, "--size", "64", "--samples", "1") == 3
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"bake: error: {mesh.parent / 'short.png'}: cannot read the texture: "), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("change", ["texcoord", "transform"])
def test_glb_colour_that_cannot_be_read_refuses_a_base_color_bake(tmp_path, capsys, change):
    # Never silently wrong: a texture on another UV set or moved by KHR_texture_transform refuses
    # `base_color` (other maps still bake). COLOR_0 is read (tests/test_materials.py).
    import struct

    import trimesh
    from PIL import Image

    torus = shapes.bumpy_torus(faces=3000)
    uv = torus.positions[:, :2] * 0.3 % 1
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.new("RGB", (8, 8), (200, 40, 40)))
    tm = trimesh.Trimesh(torus.positions, torus.faces, process=False)
    tm.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    data = tm.export(file_type="glb")
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    texture = document["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]
    if change == "texcoord":
        texture["texCoord"] = 1
        document["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_1"] = document["meshes"][0]["primitives"][0][
            "attributes"
        ]["TEXCOORD_0"]
    else:
        texture["extensions"] = {"KHR_texture_transform": {"scale": [2, 2]}}
        document["extensionsUsed"] = ["KHR_texture_transform"]
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + length :]
    path = tmp_path / "m.glb"
    path.write_bytes(
        struct.pack("<III", 0x46546C67, 2, 20 + len(text) + len(rest))
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + rest
    )
    args = ["--faces", "300", "--size", "64", "--samples", "1", "--padding", "2", "--quiet", "--up", "z"]
    assert _run("run", path, "--out", tmp_path / "out", "--maps", "base_color", *args) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bake: error: {path}: `base_color`: ") and "\n" not in err, err
    assert _run("run", path, "--out", tmp_path / "out", "--maps", "normal_ts", *args) == 0
    # The default maps leave it out, and say so on stderr (it was said in the manifest only).
    loud = [a for a in args if a != "--quiet"]
    assert _run("run", path, "--out", tmp_path / "default", *loud) == 0
    assert f"bake: note: {path}: `base_color` not baked: " in capsys.readouterr().err


def test_eight_bit_normal_maps_are_dithered_and_their_error_is_measured(torus_obj, tmp_path):
    import OpenImageIO as oiio

    wide, narrow = tmp_path / "wide", tmp_path / "narrow"
    common = ["--faces", "600", "--size", "128", "--samples", "1", "--padding", "2", "--maps", "normal_ts", "--quiet"]
    assert _run("run", torus_obj, "--out", wide, *common) == 0
    assert _run("run", torus_obj, "--out", narrow, *common, "--normal-bits", "8") == 0
    spec = oiio.ImageInput.open(str(narrow / "normal_ts.png")).spec()
    assert spec.format == oiio.UINT8
    exact, delivered = read_image(wide / "normal_ts.png"), read_image(narrow / "normal_ts.png")
    covered = np.abs(exact - 0.5).sum(axis=2) > 0  # inside the charts and their padding
    error = (delivered - exact)[covered] * 255
    assert np.abs(error).max() <= 1.0 + 1e-3  # within one level: rounding after a half-level offset
    assert np.abs(error.mean(axis=0)).max() < 0.05  # dithered: unbiased, no banding towards one side
    n = lambda rgb: (rgb * 2 - 1) / np.linalg.norm(rgb * 2 - 1, axis=-1, keepdims=True)  # noqa: E731
    angle = np.degrees(np.arccos(np.clip((n(exact[covered]) * n(delivered[covered])).sum(axis=1), -1, 1)))
    record = json.loads((narrow / "manifest.json").read_text())["outputs"]["normal_ts.png"]
    print(f"8-bit normal map: p50 {np.percentile(angle, 50):.3f} deg, p99 {np.percentile(angle, 99):.3f}; {record}")
    assert record["error_deg"]["p99"] < 1.0 and np.percentile(angle, 99) < 1.0


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_bake_says_so_in_one_line_and_leaves_no_staging_folder(tmp_path, how):
    # SIGTERM killed it where it stood: a chain's `.OUT.*.partial` (made at its start) stayed
    # behind for good; Ctrl-C printed a traceback.
    dense = tmp_path / "dense.obj"
    write_obj(dense, shapes.bumpy_torus(faces=20_000))
    out = tmp_path / "chain"
    command = [sys.executable, "-m", "bake.cli.main", "lod", str(dense), "--out", str(out), "--quiet"]
    command += ["--faces", "2000,1000,500", "--screen-sizes", "512,256,128"]
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen(command, cwd=root, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".chain.*.partial")) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        proc.send_signal(how)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == -how
    assert err.strip().splitlines() == [f"bake: stopped by {how.name}; nothing written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dense.obj"]


def test_a_full_disk_is_one_line_and_exit_code_4(torus_obj, tmp_path, capsys, monkeypatch):
    # The system's refusal (ENOSPC) came out as a traceback and exit code 1.
    import errno
    import os

    import bake.pipeline

    def full(stage, output):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(stage / output.name))

    monkeypatch.setattr(bake.pipeline, "_write_output", full)
    out = tmp_path / "out"
    args = ["run", str(torus_obj), "--out", str(out), "--faces", "300", "--size", "64", "--samples", "1", "--quiet"]
    assert main([*args, "--maps", "normal_ts"]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bake: error: {out}: No space left on device (writing normal_ts.png)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_lod_leaves_out_a_given_level_no_size_needed_measuring(torus_obj, tmp_path, capsys):
    # The coarsest level meets a loose bound everywhere, so the middle one is never measured:
    # its note took the best of no figures (ValueError).
    args = ["--faces", "1200,600,300", "--screen-sizes", "128,64", "--size", "128", "--samples", "1", "--up", "z"]
    assert _run("lod", torus_obj, "--out", tmp_path / "c", *args, "--max-flip", "0.5") == 0
    record = json.loads((tmp_path / "c" / "lod.json").read_text())
    assert [level["target_faces"] for level in record["levels"]] == [1200, 300]
    assert record["dropped_levels"] == [
        {"faces": 600, "reason": "shown at no screen size: a coarser level meets max_flip 0.5 at every size"}
    ]


def test_a_bake_removes_the_staging_folders_of_killed_bakes_not_of_running_ones(torus_obj, tmp_path):
    # A bake killed outright (SIGKILL, the out-of-memory killer) leaves its `.OUT.*.partial`:
    # rebaking under the same killer filled the disk. The next bake into OUT removes those whose
    # lock is free, and leaves a running bake's (its lock held) and a just-made one alone.
    import fcntl
    import os

    from bake.io.folder import STAGE_LOCK

    def stage(name: str, age_s: float) -> Path:
        folder = tmp_path / f".out.{name}.partial"
        folder.mkdir()
        (folder / STAGE_LOCK).touch()
        (folder / "normal_ts.png").write_bytes(b"half a file")
        os.utime(folder, (time.time() - age_s, time.time() - age_s))
        return folder

    killed, running, young = stage("killed", 3600), stage("running", 3600), stage("young", 0)
    held = os.open(running / STAGE_LOCK, os.O_RDWR)
    fcntl.flock(held, fcntl.LOCK_EX)
    try:
        args = ["--faces", "300", "--size", "64", "--samples", "1", "--maps", "normal_ts", "--quiet"]
        assert _run("run", torus_obj, "--out", tmp_path / "out", *args) == 0
    finally:
        os.close(held)
    assert not killed.exists() and running.is_dir() and young.is_dir()
    assert STAGE_LOCK not in {p.name for p in (tmp_path / "out").iterdir()}


def test_compare_and_render_quiet_print_nothing(torus_obj, tmp_path, capsys):
    args = ["--faces", "300", "--size", "64", "--render-size", "32", "--views", "1", "--quiet"]
    assert _run("compare", torus_obj, "--out", tmp_path / "report", *args) == 0
    assert _run("render", torus_obj, "--out", tmp_path / "view.png", "--size", "32", "--quiet") == 0
    assert capsys.readouterr() == ("", "") and (tmp_path / "view.png").is_file()
    assert (tmp_path / "report" / "report.json").is_file()
