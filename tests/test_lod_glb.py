"""lod.glb: a chain of levels of detail in one GLB (MSFT_lod), and low.glb's bytes kept as they were."""

import hashlib

import numpy as np
import pytest
import trimesh
from conftest import khronos_issues
from test_gltf import _accessor, _chunks

from bake.io import load_mesh, write_png16
from bake.io.gltf import LodLevel, glb_vertices, write_glb, write_lod_glb
from bake.io.gltf_check import check_gltf
from bake.maps import low_poly_tangents
from bake.mesh import Mesh
from bake.simplify import simplify
from bake.tangents import CornerTangents
from bake.unwrap import unwrap
from fixtures import shapes

FACES = (1200, 400, 120)
COVERAGE = (0.5, 0.2, 0.05)


def _png(path, side: int, seed: int, channels: int = 3) -> bytes:
    write_png16(path, np.random.default_rng(seed).random((side, side, channels)))
    return path.read_bytes()


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[list[LodLevel], object]:
    """Three levels of one bumpy torus, each with its own normal map; one occlusion PNG is shared
    by all three, and the coarsest level alone has a cut-out base colour."""
    folder = tmp_path_factory.mktemp("lod")
    dense = shapes.bumpy_torus(faces=6000)
    shared = _png(folder / "ao.png", 8, 99, 1)
    levels = []
    for i, (faces, coverage) in enumerate(zip(FACES, COVERAGE, strict=True)):
        low = unwrap(simplify(dense, target_faces=faces).mesh, size_px=64, padding_px=2).mesh
        textures = {"normal": _png(folder / f"normal{i}.png", 16 >> i, i), "occlusion": shared}
        extra = {}
        if i == 2:
            textures["base_color"] = _png(folder / "base_color2.png", 4, 7, 4)
            extra = {"alpha_mode": "MASK", "alpha_cutoff": 0.25}
        levels.append(LodLevel(low, low_poly_tangents(low), textures, coverage, **extra))
    path = folder / "lod.glb"
    write_lod_glb(path, levels)
    return levels, path


def test_root_node_chains_the_coarser_levels_through_msft_lod(chain):
    levels, path = chain
    doc, _ = _chunks(path)
    nodes = doc["nodes"]
    assert doc["scene"] == 0 and doc["scenes"] == [{"nodes": [0]}]
    root = nodes[0]
    ids = root["extensions"]["MSFT_lod"]["ids"]
    assert ids == [1, 2]
    # The coarser levels are reached through `ids` only: a viewer without MSFT_lod draws level 0.
    assert not set(ids) & set(doc["scenes"][0]["nodes"])
    assert all("children" not in node for node in nodes)
    assert root["extras"]["MSFT_screencoverage"] == list(COVERAGE)
    assert "MSFT_lod" in doc["extensionsUsed"]
    assert "MSFT_lod" not in doc.get("extensionsRequired", [])
    assert [node["name"] for node in nodes] == ["lod0", "lod1", "lod2"]
    # Each level: its own mesh with as many faces as it was given, its own material.
    for i, node in enumerate(nodes):
        primitive = doc["meshes"][node["mesh"]]["primitives"][0]
        assert doc["accessors"][primitive["indices"]]["count"] == 3 * levels[i].mesh.face_count
        assert doc["materials"][primitive["material"]]["name"] == f"lod{i}_baked"
    assert (
        len({node["mesh"] for node in nodes})
        == len({doc["meshes"][n["mesh"]]["primitives"][0]["material"] for n in nodes})
        == 3
    )


def test_each_level_embeds_its_own_textures_and_shared_bytes_once(chain):
    levels, path = chain
    doc, binary = _chunks(path)

    def image_bytes(reference: dict) -> bytes:
        image = doc["images"][doc["textures"][reference["index"]]["source"]]
        view = doc["bufferViews"][image["bufferView"]]
        return binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]

    # Three normal maps, one shared occlusion map, one base colour.
    assert len(doc["images"]) == 5
    for i, level in enumerate(levels):
        material = doc["materials"][i]
        assert image_bytes(material["normalTexture"]) == level.textures["normal"]
        assert image_bytes(material["occlusionTexture"]) == level.textures["occlusion"]
    assert len({doc["materials"][i]["occlusionTexture"]["index"] for i in range(3)}) == 1
    assert (
        image_bytes(doc["materials"][2]["pbrMetallicRoughness"]["baseColorTexture"]) == levels[2].textures["base_color"]
    )
    assert doc["materials"][2]["alphaMode"] == "MASK" and doc["materials"][2]["alphaCutoff"] == 0.25
    assert (
        "alphaMode" not in doc["materials"][0] and "baseColorTexture" not in doc["materials"][0]["pbrMetallicRoughness"]
    )


def test_each_level_carries_the_tangents_it_was_given(chain):
    levels, path = chain
    doc, binary = _chunks(path)
    for i, level in enumerate(levels):
        primitive = doc["meshes"][doc["nodes"][i]["mesh"]]["primitives"][0]
        tangent = _accessor(doc, binary, primitive["attributes"]["TANGENT"])
        source, faces, expected = glb_vertices(level.mesh, level.tangents)
        assert np.array_equal(tangent, expected.astype(np.float32))
        corners = _accessor(doc, binary, primitive["indices"]).reshape(-1, 3)
        assert np.array_equal(corners, faces)
        # Per corner, the frame the maps were baked with (zero tangents aside, none here).
        assert np.allclose(tangent[corners][..., :3], level.tangents.tangent, atol=1e-6)
        assert np.array_equal(tangent[corners][..., 3], level.tangents.sign.astype(np.float32))
        positions = _accessor(doc, binary, primitive["attributes"]["POSITION"])
        assert np.array_equal(positions[corners], level.mesh.positions[level.mesh.faces].astype(np.float32))


def test_readers_see_the_finest_level_in_the_scene(chain):
    levels, path = chain
    check_gltf(path)
    scene = trimesh.load(path, process=False)
    assert isinstance(scene, trimesh.Scene)
    # trimesh reads every mesh but places only the scene's node.
    assert [g.faces.shape[0] for g in scene.geometry.values()] == list(FACES)
    assert scene.graph.nodes_geometry == ["lod0"]
    assert load_mesh(path).face_count == levels[0].mesh.face_count


def test_lod_glb_passes_the_khronos_validator(chain):
    _, path = chain
    (issues,) = khronos_issues(path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
    # Infos expected: MSFT_lod is not one the validator knows, and nodes 1, 2 are in no scene.
    print("lod.glb:", [(m["code"], m.get("pointer")) for m in issues["messages"]])


def test_lod_glb_bytes_are_deterministic_and_written_atomically(chain, tmp_path):
    levels, path = chain
    again = tmp_path / "again.glb"
    write_lod_glb(again, levels)
    assert again.read_bytes() == path.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["again.glb"]


def test_one_level_is_written_without_the_extension(chain, tmp_path):
    levels, _ = chain
    write_lod_glb(tmp_path / "one.glb", levels[:1])
    doc, _ = _chunks(tmp_path / "one.glb")
    # The schema wants at least one id, so a chain of one is a plain file.
    assert "extensions" not in doc["nodes"][0] and "extensionsUsed" not in doc
    assert doc["nodes"][0]["extras"] == {"MSFT_screencoverage": [COVERAGE[0]]}


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda ls: [], "at least one level"),
        (lambda ls: [ls[0], ls[2], ls[1]], "levels[2].coverage"),
        (lambda ls: [ls[0], ls[0]], "levels[1].coverage"),
        # Above 1 is a level drawn only when the model spans more than the screen: allowed.
        (lambda ls: [LodLevel(ls[0].mesh, ls[0].tangents, ls[0].textures, -0.5)], ">= 0"),
        (lambda ls: [LodLevel(ls[0].mesh, ls[0].tangents, ls[0].textures, float("nan"))], ">= 0"),
        (lambda ls: [LodLevel(ls[0].mesh, ls[0].tangents, {}, 0.5)], "levels[0].textures"),
        (lambda ls: [LodLevel(ls[0].mesh, ls[0].tangents, ls[0].textures, 0.5, "CUT")], "alpha_mode"),
    ],
)
def test_refused_chains_write_nothing(chain, tmp_path, change, words):
    levels, _ = chain
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        write_lod_glb(tmp_path / "no.glb", change(levels))
    assert not list(tmp_path.iterdir())


def _hand_made() -> tuple[Mesh, CornerTangents]:
    """A 3 x 3 grid of vertices, gently bent, with hand-set corner tangents: a mirrored face
    (sign -1) and a zero tangent (which glb_vertices replaces)."""
    x, y = np.meshgrid(np.linspace(0.0, 1.0, 3), np.linspace(0.0, 1.0, 3))
    z = 0.1 * x * y
    positions = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    normals = np.stack([-0.1 * y, -0.1 * x, np.ones_like(x)], axis=-1).reshape(-1, 3)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    quads = [(r * 3 + c, r * 3 + c + 1, r * 3 + c + 4, r * 3 + c + 3) for r in range(2) for c in range(2)]
    faces = np.array([f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))], np.int64)
    mesh = Mesh(positions=positions, faces=faces, uvs=positions[:, :2].copy(), normals=normals)
    tangent = np.tile([1.0, 0.0, 0.0], (8, 3, 1))
    sign = np.ones((8, 3))
    sign[5] = -1.0
    tangent[6, 1] = 0.0
    return mesh, CornerTangents(tangent=tangent, sign=sign)


# sha256 of low.glb as bake/io/gltf.py wrote it before write_lod_glb shared its document
# building (checked then also on torus low-polys with every slot, MASK and BLEND: same bytes).
# "every slot" since its ORM image is named orm, not metallic_roughness: the JSON, less the
# images' names, and the BIN chunk compared equal to the earlier file's.
HAND_MADE_GLB = {
    "normal only": "31b6002c27058402cfa88e7124d3d26811afe4893ad39164cbd27f111e1aec18",
    "every slot": "f7c61e3218f99eeb3ccb888efc83111514c784205ee90e7042ad9b28d72d381c",
}


@pytest.mark.parametrize("case", list(HAND_MADE_GLB))
def test_write_glb_writes_the_bytes_it_always_did(tmp_path, case):
    mesh, tangents = _hand_made()
    textures = {"normal": b"\x89PNG normal"}
    options: dict = {}
    if case == "every slot":
        orm = b"\x89PNG orm"
        textures |= {"base_color": b"\x89PNG colour", "metallic_roughness": orm, "occlusion": orm, "emissive": b"e"}
        options = {"name": "hand", "alpha_mode": "MASK", "alpha_cutoff": 0.3}
    write_glb(tmp_path / "low.glb", mesh, tangents, textures, **options)
    digest = hashlib.sha256((tmp_path / "low.glb").read_bytes()).hexdigest()
    assert digest == HAND_MADE_GLB[case], digest
