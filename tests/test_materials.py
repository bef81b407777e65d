"""The dense mesh's materials baked into the low-poly: glTF's PBR factors and textures
(base colour in linear light, metallic-roughness, occlusion with its strength, emission, the
normal map with its scale in the dense mesh's own tangent frame), an MTL's emission and normal
map, the ORM packing, low.glb's material and low.mtl. Truth is computed here, apart from bake's
samplers: analytic UVs, procedural textures, closest points for the hits."""

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import angle_deg, bilinear, procedural, textured_torus, uv_at
from PIL import Image

from bake.cli.main import main
from bake.io import load_clean, read_image, to_srgb, write_obj, write_png8_srgb
from bake.maps import bake_maps
from bake.mesh import Mesh, with_smooth_normals
from bake.nearest import closest_points
from bake.raycast import build_scene
from bake.simplify import simplify
from bake.texels import texel_samples
from bake.unwrap import unwrap
from fixtures import shapes


def _image(encoded: np.ndarray) -> Image.Image:
    """A PIL image of encoded values in [0, 1] (what trimesh embeds in a GLB)."""
    return Image.fromarray(np.rint(np.clip(encoded, 0, 1) * 255).astype(np.uint8))


def _texture(fn, px: int = 512) -> np.ndarray:
    """(px, px, C) values of fn(u, v) at texel centres, row 0 at v = 1."""
    texels = (np.arange(px) + 0.5) / px
    u, v = np.meshgrid(texels, 1.0 - texels)
    return fn(u, v)


def _patch_glb(path: Path, edit) -> None:
    """Rewrite a GLB's JSON chunk with `edit(document)` (what trimesh does not export)."""
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    edit(document)
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + length :]
    path.write_bytes(
        struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + len(rest))
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + rest
    )


def _mr(u, v):
    """Metallic-roughness texture: G roughness, B metallic (R unused), linear."""
    return np.stack(
        [np.zeros_like(u), 0.5 + 0.4 * np.sin(2 * np.pi * 2 * u), 0.5 + 0.4 * np.cos(2 * np.pi * 3 * v)], -1
    )


def _occlusion(u, v):
    return np.repeat((0.6 + 0.35 * np.sin(2 * np.pi * (u - v)))[..., None], 3, axis=-1)


def _glow(u, v):
    return np.stack([0.5 + 0.4 * np.sin(2 * np.pi * v), 0.3 + 0.2 * np.cos(2 * np.pi * u), 0.2 + 0.0 * u], -1)


@pytest.fixture(scope="module")
def pbr_torus(tmp_path_factory) -> Path:
    """The textured torus as a GLB with every PBR texture and non-trivial factors."""
    folder = tmp_path_factory.mktemp("pbr")
    soup, _ = load_clean(textured_torus(folder, faces=40_000))
    material = trimesh.visual.material.PBRMaterial(
        name="skin",
        baseColorTexture=_image(to_srgb(_texture(procedural))),
        baseColorFactor=[0.8, 0.6, 1.0, 1.0],
        metallicRoughnessTexture=_image(_texture(_mr)),
        metallicFactor=0.5,
        roughnessFactor=0.9,
        occlusionTexture=_image(_texture(_occlusion)),
        emissiveTexture=_image(to_srgb(_texture(_glow))),
        emissiveFactor=[1.0, 0.5, 1.0],
    )
    tm = trimesh.Trimesh(
        soup.positions,
        soup.faces,
        visual=trimesh.visual.TextureVisuals(uv=soup.uvs, material=material),
        process=False,
    )
    path = folder / "pbr.glb"
    tm.export(path)

    def strength(document):
        document["materials"][0]["occlusionTexture"]["strength"] = 0.5

    _patch_glb(path, strength)
    return path


def _bake_at_hits(
    dense: Mesh, maps: tuple[str, ...], *, faces: int = 2000, size_px: int = 256, low: Mesh | None = None
):
    """Bake `maps` of `dense` onto its simplification (or `low`), one sample per texel; returns
    (the Maps, the covered texels' mask, the closest dense points to their hits)."""
    if low is None:
        low = unwrap(simplify(dense, target_faces=faces).mesh, size_px=size_px, padding_px=2).mesh
    samples = texel_samples(low, size_px=size_px, samples=1)
    baked = bake_maps(build_scene(dense), low, samples, max_front=0.05, max_back=0.05, maps=maps, keep_hit_points=True)
    covered = baked.covered.reshape(-1)
    return baked, covered, closest_points(baked.hit_points.reshape(-1, 3)[covered], dense)


def test_a_glb_bakes_its_factors_times_its_textures(pbr_torus):
    # The bound for the GLB with a baseColorFactor: p99 <= 2 levels (8-bit sRGB) against
    # the texture at the true hit times the factor, in linear light. The data maps are held to
    # the same 2 levels of their 8-bit linear files.
    dense = with_smooth_normals(load_clean(pbr_torus)[0])
    assert dense.materials[0].occlusion_strength == 0.5
    names = ("base_color", "metallic_roughness", "occlusion", "emissive")
    baked, covered, near = _bake_at_hits(dense, names)
    uv = uv_at(dense, near)
    factor = np.array([0.8, 0.6, 1.0])
    colour = np.rint(to_srgb(baked.base_color.reshape(-1, 4)[covered, :3]) * 255)
    truth = to_srgb(factor * procedural(uv[:, 0], uv[:, 1])) * 255
    mr = baked.metallic_roughness.reshape(-1, 3)[covered] * 255
    mr_truth = _mr(uv[:, 0], uv[:, 1]) * np.array([1.0, 0.9, 0.5]) * 255
    occlusion = baked.occlusion.reshape(-1)[covered] * 255
    occlusion_truth = (1 + 0.5 * (_occlusion(uv[:, 0], uv[:, 1])[:, 0] - 1)) * 255
    glow = np.rint(to_srgb(baked.emissive.reshape(-1, 3)[covered]) * 255)
    glow_truth = to_srgb(np.array([1.0, 0.5, 1.0]) * _glow(uv[:, 0], uv[:, 1])) * 255
    for name, error in (
        ("base_color", np.abs(colour - truth)),
        ("metallic_roughness", np.abs(mr - mr_truth)[:, 1:]),
        ("occlusion", np.abs(occlusion - occlusion_truth)),
        ("emissive", np.abs(glow - glow_truth)),
    ):
        p99 = float(np.percentile(error, 99))
        print(f"{name} from the GLB against factor x texture at the hit: p99 {p99:.2f} levels, max {error.max():.2f}")
        assert p99 <= 2.0, name
    assert np.all(baked.metallic_roughness.reshape(-1, 3)[covered, 0] == 1.0)


def _waves(u, v, mirrored: bool = False):
    """A tangent-space normal field over the UV square (unit, +Y up)."""
    n = np.stack([0.35 * np.sin(2 * np.pi * 2 * u), 0.3 * np.cos(2 * np.pi * 3 * v), np.ones_like(u)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize("mirrored", [False, True])
def test_the_dense_normal_map_is_decoded_in_the_dense_tangent_frame(tmp_path, mirrored):
    # A flat plane whose UVs run along +x (or -x, mirrored) and +y: its MikkTSpace frame is
    # (+-x, +y, +z), so the object-space normal at (x, y) is the map's (t.x * T + t.y * B + t.z * N),
    # with x and y scaled by the map's scale (0.5 here, set in the file).
    grid = shapes.plane(cells=48)
    x, y = grid.positions[:, 0], grid.positions[:, 1]
    uvs = np.stack([1.0 - x if mirrored else x, y], axis=1)
    material = trimesh.visual.material.PBRMaterial(name="n", normalTexture=_image(_texture(_waves) * 0.5 + 0.5))
    path = tmp_path / "plane.glb"
    trimesh.Trimesh(
        grid.positions, grid.faces, visual=trimesh.visual.TextureVisuals(uv=uvs, material=material), process=False
    ).export(path)

    def scale(document):
        document["materials"][0]["normalTexture"]["scale"] = 0.5

    _patch_glb(path, scale)
    dense = with_smooth_normals(load_clean(path)[0])
    assert dense.materials[0].normal_scale == 0.5
    square = shapes.plane()
    low = with_smooth_normals(Mesh(square.positions, square.faces, uvs=square.positions[:, :2].copy()))
    baked, covered, near = _bake_at_hits(dense, ("normal_os", "normal_ts"), size_px=128, low=low)
    uv = uv_at(dense, near)
    t = _waves(uv[:, 0], uv[:, 1])
    t[:, :2] *= 0.5
    truth = np.stack([-t[:, 0] if mirrored else t[:, 0], t[:, 1], t[:, 2]], axis=1)
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    error = angle_deg(baked.normal_os.reshape(-1, 3)[covered], truth)
    # The low-poly's frame is (+x, +y, +z) too: its tangent-space map holds the same vectors.
    error_ts = angle_deg(baked.normal_ts.reshape(-1, 3)[covered], truth)
    print(
        f"dense normal map (mirrored={mirrored}) in normal_os: median {np.median(error):.3f} deg, "
        f"p99 {np.percentile(error, 99):.3f}, max {error.max():.3f}; normal_ts max {error_ts.max():.3f}"
    )
    assert np.percentile(error, 99) < 0.5 and error.max() < 1.0
    assert error_ts.max() < 1.0
    # Without its normal map the plane is flat: the map is what tilts it.
    assert np.median(angle_deg(truth, np.array([[0.0, 0.0, 1.0]]))) > 3.0


def test_an_mtl_gives_emission_and_a_normal_map(tmp_path):
    grid = shapes.plane(cells=32)
    uvs = grid.positions[:, :2].copy()
    write_obj(tmp_path / "lit.obj", Mesh(grid.positions, grid.faces, uvs=uvs))
    write_png8_srgb(tmp_path / "glow.png", _texture(_glow, 256))
    normal = np.rint((_texture(_waves, 256) * 0.5 + 0.5) * 255).astype(np.uint8)
    Image.fromarray(normal).save(tmp_path / "bumps.png")
    (tmp_path / "lit.mtl").write_text("newmtl lamp\nKd 1 1 1\nKe 1 1 1\nmap_Ke glow.png\nmap_Bump -bm 1 bumps.png\n")
    text = (tmp_path / "lit.obj").read_text()
    (tmp_path / "lit.obj").write_text("mtllib lit.mtl\nusemtl lamp\n" + text)
    dense = with_smooth_normals(load_clean(tmp_path / "lit.obj")[0])
    low = with_smooth_normals(
        Mesh(shapes.plane().positions, shapes.plane().faces, uvs=shapes.plane().positions[:, :2].copy())
    )
    baked, covered, near = _bake_at_hits(dense, ("emissive", "normal_os"), size_px=96, low=low)
    uv = uv_at(dense, near)
    glow = np.abs(
        np.rint(to_srgb(baked.emissive.reshape(-1, 3)[covered]) * 255)
        - to_srgb(bilinear(_texture(_glow, 256), uv)) * 255
    )
    tilt = angle_deg(baked.normal_os.reshape(-1, 3)[covered], _waves(uv[:, 0], uv[:, 1]))
    print(
        f"MTL emission p99 {np.percentile(glow, 99):.2f} levels; MTL normal map p99 {np.percentile(tilt, 99):.3f} deg"
    )
    assert np.percentile(glow, 99) <= 2.0
    assert np.percentile(tilt, 99) < 1.0


def test_a_finished_asset_packs_orm_and_carries_every_map(pbr_torus, tmp_path):
    out = tmp_path / "out"
    names = "normal_ts,base_color,metallic_roughness,occlusion,emissive,ao"
    args = ["--faces", "800", "--size", "128", "--samples", "1", "--ao-rays", "4", "--quiet"]
    assert main(["run", str(pbr_torus), "--out", str(out), "--maps", names, *args]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"orm.png", "low.mtl", "low.glb", "emissive.png", "metallic_roughness.png"} <= set(manifest["outputs"])
    assert manifest["outputs"]["orm.png"]["occlusion"] == "ao x occlusion"
    orm, mr = read_image(out / "orm.png"), read_image(out / "metallic_roughness.png")
    ao, occlusion = read_image(out / "ao.png")[..., 0], read_image(out / "occlusion.png")[..., 0]
    assert np.array_equal(orm[..., 1:], mr[..., 1:])
    assert np.abs(orm[..., 0] - ao * occlusion).max() <= 1 / 255 + 1e-6
    data = (out / "low.glb").read_bytes()
    document = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    material = document["materials"][0]
    pbr = material["pbrMetallicRoughness"]
    assert {"baseColorTexture", "metallicRoughnessTexture"} <= set(pbr)
    assert {"normalTexture", "occlusionTexture", "emissiveTexture"} <= set(material)
    assert pbr["metallicRoughnessTexture"]["index"] == material["occlusionTexture"]["index"]  # the ORM, once
    assert len(document["images"]) == 4 and "alphaMode" not in material and "doubleSided" not in material
    orm_image = document["images"][document["textures"][material["occlusionTexture"]["index"]]["source"]]
    assert orm_image["name"] == "orm"  # it was named metallic_roughness, the first slot it serves
    mtl = (out / "low.mtl").read_text()
    assert "map_Kd base_color.png" in mtl and "map_Ke emissive.png" in mtl and "norm normal_ts.png" in mtl
    assert (out / "low.obj").read_text().count("mtllib low.mtl") == 1


def test_a_double_sided_dense_material_gives_a_double_sided_low_glb(pbr_torus, tmp_path):
    """An open plate or leaf drawn from both sides in its own file is drawn so in low.glb too
    (the NormalTangent scenes' materials are doubleSided; low.glb left it out)."""
    dense = tmp_path / "both.glb"
    dense.write_bytes(pbr_torus.read_bytes())
    _patch_glb(dense, lambda document: document["materials"][0].update(doubleSided=True))
    out = tmp_path / "out"
    args = ["--faces", "800", "--size", "64", "--samples", "1", "--maps", "normal_ts,base_color", "--quiet"]
    assert main(["run", str(dense), "--out", str(out), *args]) == 0
    data = (out / "low.glb").read_bytes()
    document = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    assert document["materials"][0]["doubleSided"] is True


def test_maps_a_mesh_cannot_feed_are_refused_in_one_line(pbr_torus, tmp_path, capsys):
    plain = tmp_path / "plain.obj"
    write_obj(plain, shapes.bumpy_torus(faces=2000))
    args = ["--faces", "200", "--size", "64", "--samples", "1", "--quiet"]
    for name, said in (
        ("metallic_roughness", "metallic-roughness materials (glTF's PBR)"),
        ("occlusion", "occlusion textures"),
        ("emissive", "emissive colour or texture"),
    ):
        out = tmp_path / name
        assert main(["run", str(plain), "--out", str(out), "--maps", name, *args]) == 3
        err = capsys.readouterr().err.strip()
        assert err == f"bake: error: {plain}: `{name}` needs the dense mesh's {said}, and it has none", err
        assert not out.exists()
    # A normal map on another UV set cannot be read: the normal maps are refused, not baked flat.
    moved = tmp_path / "moved.glb"
    moved.write_bytes(pbr_torus.read_bytes())

    def second_uv_set(document):
        document["materials"][0]["normalTexture"] = {"index": 0, "texCoord": 1}

    _patch_glb(moved, second_uv_set)
    assert main(["run", str(moved), "--out", str(tmp_path / "n"), "--maps", "normal_ts", *args]) == 3
    err = capsys.readouterr().err.strip()
    assert "`normal_ts`: materials[0].normalTexture uses TEXCOORD_1; only TEXCOORD_0 is read" in err
    assert main(["run", str(moved), "--out", str(tmp_path / "h"), "--maps", "height", *args]) == 0


def _add_attribute(path: Path, key: str, values: np.ndarray) -> None:
    """Append a FLOAT vertex attribute to the first primitive of a GLB (trimesh writes no TANGENT)."""
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    binary = data[28 + length :]
    extra = np.ascontiguousarray(values, np.float32).tobytes()
    document["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(extra)})
    document["accessors"].append(
        {"bufferView": len(document["bufferViews"]) - 1, "componentType": 5126, "count": len(values), "type": "VEC4"}
    )
    document["meshes"][0]["primitives"][0]["attributes"][key] = len(document["accessors"]) - 1
    binary += extra
    document["buffers"][0]["byteLength"] = len(binary)
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    path.write_bytes(
        struct.pack("<III", 0x46546C67, 2, total)
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + struct.pack("<II", len(binary), 0x004E4942)
        + binary
    )


def test_the_files_own_tangents_frame_its_normal_map(tmp_path):
    # glTF: a primitive's TANGENTs, where it has them, are its normal map's frame (MikkTSpace
    # only where it has none). Here T = +y, w = +1, so B = N x T = -x: not MikkTSpace's (+x, +y).
    grid = shapes.plane(cells=32)
    material = trimesh.visual.material.PBRMaterial(name="n", normalTexture=_image(_texture(_waves) * 0.5 + 0.5))
    path = tmp_path / "turned.glb"
    normals = np.tile([0.0, 0.0, 1.0], (grid.vertex_count, 1))
    trimesh.Trimesh(
        grid.positions,
        grid.faces,
        vertex_normals=normals,
        visual=trimesh.visual.TextureVisuals(uv=grid.positions[:, :2], material=material),
        process=False,
    ).export(path)
    _add_attribute(path, "TANGENT", np.tile([0.0, 1.0, 0.0, 1.0], (grid.vertex_count, 1)))
    dense = with_smooth_normals(load_clean(path)[0])
    assert dense.tangents is not None and np.allclose(dense.tangents, [0, 1, 0, 1])
    square = shapes.plane()
    low = with_smooth_normals(Mesh(square.positions, square.faces, uvs=square.positions[:, :2].copy()))
    baked, covered, near = _bake_at_hits(dense, ("normal_os",), size_px=64, low=low)
    uv = uv_at(dense, near)
    t = _waves(uv[:, 0], uv[:, 1])
    truth = np.stack([-t[:, 1], t[:, 0], t[:, 2]], axis=1)
    error = angle_deg(baked.normal_os.reshape(-1, 3)[covered], truth)
    print(f"normal map in the file's own tangents: p99 {np.percentile(error, 99):.3f} deg, max {error.max():.3f}")
    assert np.percentile(error, 99) < 0.5 and error.max() < 1.0


def test_a_glb_bakes_its_color_0_vertex_colours_as_linear(tmp_path):
    # glTF's COLOR_0 is linear (unlike PLY's sRGB bytes): the bake is the colours interpolated at
    # the true hit, to within 1 level of 8-bit sRGB (the vertex-colour bound of the issue).
    torus = shapes.bumpy_torus(faces=20_000)
    rgba = np.ones((torus.vertex_count, 4))
    rgba[:, :3] = 0.5 + 0.45 * np.sin(3.0 * torus.positions + np.array([0.0, 1.0, 2.0]))
    path = tmp_path / "painted.glb"
    trimesh.Trimesh(
        torus.positions, torus.faces, vertex_colors=np.rint(rgba * 255).astype(np.uint8), process=False
    ).export(path)
    dense = with_smooth_normals(load_clean(path)[0])
    assert dense.colors is not None
    stored = np.rint(rgba * 255) / 255  # as the file holds them: normalized bytes
    baked, covered, near = _bake_at_hits(dense, ("base_color",), faces=1500, size_px=128)
    truth = (stored[dense.faces[near.face]] * near.barycentric[:, :, None]).sum(axis=1)[:, :3]
    error = np.abs(np.rint(to_srgb(baked.base_color.reshape(-1, 4)[covered, :3]) * 255) - to_srgb(truth) * 255)
    print(f"COLOR_0 against the colours at the hit: p99 {np.percentile(error, 99):.2f} levels, max {error.max():.2f}")
    assert np.percentile(error, 99) <= 1.0


def test_an_mtl_map_d_cuts_the_base_colours_alpha(tmp_path):
    # MTL map_d: the opacity texture's value multiplies the base colour's alpha (a grey file: its
    # only channel), read as linear data; the bake writes RGBA and low.glb blends.
    grid = shapes.plane(cells=32)
    write_obj(tmp_path / "leaf.obj", Mesh(grid.positions, grid.faces, uvs=grid.positions[:, :2].copy()))
    write_png8_srgb(tmp_path / "green.png", np.broadcast_to([0.1, 0.6, 0.2], (64, 64, 3)).copy())
    opacity = _texture(lambda u, v: 0.55 + 0.4 * np.sin(2 * np.pi * u) * np.cos(2 * np.pi * v), 256)
    Image.fromarray(np.rint(opacity * 255).astype(np.uint8), mode="L").save(tmp_path / "cut.png")
    (tmp_path / "leaf.mtl").write_text("newmtl leaf\nKd 1 1 1\nmap_Kd green.png\nmap_d cut.png\n")
    text = (tmp_path / "leaf.obj").read_text()
    (tmp_path / "leaf.obj").write_text("mtllib leaf.mtl\nusemtl leaf\n" + text)
    dense = with_smooth_normals(load_clean(tmp_path / "leaf.obj")[0])
    assert "opacity" in dense.materials[0].textures
    square = shapes.plane()
    low = with_smooth_normals(Mesh(square.positions, square.faces, uvs=square.positions[:, :2].copy()))
    baked, covered, near = _bake_at_hits(dense, ("base_color",), size_px=96, low=low)
    uv = uv_at(dense, near)
    truth = bilinear(np.rint(opacity * 255)[..., None] / 255, uv)[:, 0]
    error = np.abs(baked.base_color.reshape(-1, 4)[covered, 3] - truth) * 255
    print(f"MTL map_d against the opacity at the hit: p99 {np.percentile(error, 99):.2f} levels, max {error.max():.2f}")
    assert np.percentile(error, 99) <= 2.0
    out = tmp_path / "out"
    args = ["--size", "64", "--samples", "1", "--maps", "normal_ts,base_color", "--quiet"]
    assert main(["maps", str(tmp_path / "leaf.obj"), str(tmp_path / "leaf.obj"), "--out", str(out), *args]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outputs"]["base_color.png"]["channels"] == "RGBA"
    data = (out / "low.glb").read_bytes()
    document = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    assert document["materials"][0]["alphaMode"] == "BLEND"


def test_textures_are_kept_within_keeping_textures_only():
    """`bake lod`, `bake compare` and the --max-flip search load a dense mesh's textures once
    for all their bakes and renders; elsewhere every call decodes them afresh."""
    from bake.appearance import keeping_textures, load_textures
    from bake.material import Material

    rng = np.random.default_rng(0)
    materials = (Material("a", textures={"base_color": rng.random((8, 8, 3)).astype(np.float32)}),)
    fresh = load_textures(materials)
    assert load_textures(materials) is not fresh
    with keeping_textures():
        kept = load_textures(materials)
        assert np.array_equal(kept.texels, fresh.texels) and np.array_equal(kept.levels, fresh.levels)
        with keeping_textures():
            assert load_textures(materials) is kept
        assert load_textures(materials) is kept  # the inner one's end keeps them
        assert load_textures(materials, "emissive") is not kept
        # Other materials, even equal ones, are loaded for themselves.
        assert load_textures((Material("a", textures=dict(materials[0].textures)),)) is not kept
    assert load_textures(materials) is not kept


def test_texture_decoding_and_mip_levels_match_their_numpy_expressions_to_the_bit():
    from bake.appearance import _pyramid, _srgb_expression, srgb_to_linear

    rng = np.random.default_rng(5)
    eight_bit = (rng.integers(0, 256, (64, 48, 3)).astype(np.float32) / np.float32(255.0)).astype(np.float32)
    eight_bit.reshape(-1)[:256] = np.arange(256, dtype=np.float32) / np.float32(255.0)  # every value
    for values in (eight_bit, eight_bit[..., :2], rng.random((9, 7, 4)).astype(np.float32), eight_bit * 1.5 - 0.2):
        assert np.array_equal(srgb_to_linear(values), _srgb_expression(values))
    assert np.array_equal(srgb_to_linear(eight_bit[None, 0, :1]), _srgb_expression(eight_bit[None, 0, :1]))
    for shape in ((64, 48, 4), (37, 21, 4), (1, 9, 4), (5, 1, 4)):
        image = rng.random(shape).astype(np.float32)
        levels, expected = _pyramid(image), [image]
        while max(expected[-1].shape[:2]) > 1:  # numpy's 2 x 2 mean, odd sides dropped, 1 repeated
            top = expected[-1]
            h, w = top.shape[:2]
            ys = np.minimum(np.arange(max(h // 2, 1))[:, None] * 2 + np.array([0, 1]), h - 1)
            xs = np.minimum(np.arange(max(w // 2, 1))[:, None] * 2 + np.array([0, 1]), w - 1)
            expected.append(top[ys[:, :, None, None], xs[None, None, :, :]].mean(axis=(1, 3)).astype(np.float32))
        assert len(levels) == len(expected) and all(np.array_equal(a, b) for a, b in zip(levels, expected, strict=True))


def test_the_per_item_helpers_of_the_hot_loops_allocate_nothing():
    """The helpers the bake's kernels call for every hit, texel or triangle keep to scalars:
    `_scale` once took its edges as row differences, four small arrays allocated a call, and the
    texture lookups of a 2048 px bake six times as long. Compiled afresh here (numba's cached
    code cannot be inspected)."""
    from bake._numba import numba
    from bake.appearance import _bilinear, sample_trilinear
    from bake.maps.kind import dense_normal_at
    from bake.maps.surface import _scale
    from bake.nearest import _cell_range, closest_on_corners
    from bake.tangents import frame_at

    positions, uvs, face = np.eye(3), np.eye(3)[:, :2], np.arange(3)
    texels, levels = np.ones((5, 4), np.float32), np.array([[[0, 2, 2], [4, 1, 1]]])
    out, spare = np.zeros(4), np.zeros(4)
    triangles = np.eye(3)[None].repeat(2, axis=0)
    calls = [
        (_scale, (positions, uvs, face)),
        (_bilinear, (texels, 0, 2, 2, 0.3, 0.6, out)),
        (sample_trilinear, (texels, levels, 2, 0, 0.3, 0.6, 0.7, out, spare)),
        (dense_normal_at, (0, 0.2, 0.3, face[None], positions)),
        (frame_at, (triangles, np.ones((2, 3)), 1, np.full(3, 1 / 3), 0.0, 0.0, 1.0)),
        (_cell_range, (triangles, 1, np.zeros(3), 0.25, np.full(3, 4))),
        (closest_on_corners, (0.1, 0.2, 0.3, *positions.ravel())),
    ]
    for kernel, args in calls:
        fresh = numba.njit(kernel.py_func)
        assert kernel(*args) == fresh(*args), kernel.__name__
        ir = fresh.inspect_llvm(fresh.signatures[0])
        assert "NRT_MemInfo_alloc" not in ir, kernel.__name__
