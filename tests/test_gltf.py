"""low.glb: its layout and conventions, and the Khronos glTF-Validator on every GLB written."""

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import khronos_issues, shared_mesh, validator_node

from bake.cli.main import main
from bake.io import load_mesh
from bake.maps import low_poly_tangents
from bake.tangents import mikktspace
from fixtures import shapes


def _chunks(path: Path) -> tuple[dict, bytes]:
    """The JSON and binary chunks of a GLB file."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_length, _ = struct.unpack_from("<II", data, 12)
    return json.loads(data[20 : 20 + json_length]), data[28 + json_length :]


def _accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[acc["componentType"]]
    offset = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    flat = np.frombuffer(binary, dtype, count=acc["count"] * width, offset=offset)
    return flat.reshape(acc["count"], width) if width > 1 else flat


def read_glb(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The JSON and the first primitive's attributes (and indices) of a GLB."""
    doc, binary = _chunks(path)
    primitive = doc["meshes"][0]["primitives"][0]
    arrays = {name: _accessor(doc, binary, i) for name, i in primitive["attributes"].items()}
    arrays["indices"] = _accessor(doc, binary, primitive["indices"])
    return doc, arrays


@pytest.fixture(scope="module")
def baked(tmp_path_factory, torus_obj):
    folder = tmp_path_factory.mktemp("glb")
    dense = torus_obj
    out = folder / "bake"
    assert (
        main(
            [
                "run",
                str(dense),
                "--out",
                str(out),
                "--faces",
                "800",
                "--size",
                "128",
                "--samples",
                "1",
                "--padding",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    return out


def test_glb_carries_the_frames_the_maps_were_baked_with(baked):
    doc, arrays = read_glb(baked / "low.glb")
    low = load_mesh(baked / "low.obj")
    t = low_poly_tangents(low)
    corners = arrays["indices"].reshape(-1, 3)
    # Every corner keeps its position, glTF-flipped uv, normal, tangent and sign.
    assert np.array_equal(arrays["POSITION"][corners], low.positions[low.faces].astype(np.float32))
    uv = low.uvs[low.faces].copy()
    uv[..., 1] = 1.0 - uv[..., 1]
    assert np.array_equal(arrays["TEXCOORD_0"][corners], uv.astype(np.float32))
    assert np.allclose(arrays["TANGENT"][corners][..., :3], t.tangent, atol=1e-6)
    assert np.array_equal(arrays["TANGENT"][corners][..., 3], t.sign.astype(np.float32))
    assert doc["materials"][0]["normalTexture"]["index"] == 0
    image_view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    assert image_view["byteLength"] == (baked / "normal_ts.png").stat().st_size


def test_khronos_mirror_test_tangents_are_mikktspace_on_obj_uvs():
    # The convention low.glb relies on: glTF TANGENT = MikkTSpace with v flipped back, same sign.
    doc, binary = _chunks(shared_mesh("NormalTangentMirrorTest.glb"))

    def accessor(i: int) -> np.ndarray:
        return _accessor(doc, binary, i).astype(np.float64)

    checked = 0
    for mesh in doc["meshes"]:
        for primitive in mesh["primitives"]:
            a = primitive["attributes"]
            faces = accessor(primitive["indices"]).astype(np.int64).reshape(-1, 3)
            uv = accessor(a["TEXCOORD_0"])
            uv[:, 1] = 1.0 - uv[:, 1]
            ours = mikktspace(accessor(a["POSITION"])[faces], accessor(a["NORMAL"])[faces], uv[faces])
            theirs = accessor(a["TANGENT"])[faces]
            assert np.allclose(ours.tangent, theirs[..., :3], atol=1e-4)
            assert np.array_equal(ours.sign, theirs[..., 3])
            checked += faces.size
    assert checked > 10_000


def test_every_glb_passes_the_khronos_validator(baked, torus_obj, tmp_path):
    validator_node()  # skips before the bakes where it is not installed
    dx = tmp_path / "dx"
    dense = torus_obj
    assert (
        main(
            [
                "maps",
                str(dense),
                str(baked / "low.obj"),
                "--out",
                str(dx),
                "--size",
                "128",
                "--samples",
                "1",
                "--flip-green",
                "--quiet",
            ]
        )
        == 0
    )
    # With every map the GLB can carry: base colour, occlusion and the normal map.
    coloured = tmp_path / "coloured.ply"
    torus = shapes.bumpy_torus(faces=6000)
    rgb = (127 + 120 * np.sin(torus.positions * 3)).astype(np.uint8)
    trimesh.Trimesh(torus.positions, torus.faces, vertex_colors=rgb, process=False).export(coloured)
    full = tmp_path / "full"
    args = ["--faces", "600", "--size", "128", "--samples", "1", "--ao-rays", "4", "--quiet"]
    assert main(["run", str(coloured), "--out", str(full), "--maps", "normal_ts,base_color,ao", *args]) == 0
    material = read_glb(full / "low.glb")[0]["materials"][0]
    assert set(material) >= {"normalTexture", "occlusionTexture"}
    assert "baseColorTexture" in material["pbrMetallicRoughness"]
    files = (baked / "low.glb", dx / "low.glb", full / "low.glb")
    for glb, issues in zip(files, khronos_issues(*files), strict=True):
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
        print(
            f"{glb.parent.name}/low.glb: {issues['numErrors']} errors, {issues['numWarnings']} warnings, "
            f"{issues['numInfos']} infos"
        )
