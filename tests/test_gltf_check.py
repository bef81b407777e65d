"""check_gltf: tiny hand-built GLB and glTF files pass and trimesh reads them; each defect is refused in
one line that starts with the path and names the element; the real glTF files pass."""

import base64
import copy
import json
import os
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import khronos_issues, shared_mesh, validator_node

from bake.errors import MeshError
from bake.io.gltf_check import check_gltf

CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
COMPONENT = {np.dtype(np.float32): 5126, np.dtype(np.uint16): 5123, np.dtype(np.uint32): 5125}
TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3"}

Doc = dict
Primitive = dict[str, np.ndarray]

TRIANGLE: Primitive = {
    "POSITION": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32),
    "indices": np.array([0, 1, 2], np.uint16),
}
QUAD: Primitive = {
    "POSITION": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32),
    "NORMAL": np.tile(np.array([[0, 0, 1]], np.float32), (4, 1)),
    "TEXCOORD_0": np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32),
    "indices": np.array([0, 1, 2, 0, 2, 3], np.uint32),
}


def build(meshes: list[list[Primitive]], nodes: list[dict] | None = None) -> tuple[Doc, bytes]:
    """A glTF document and its one buffer: each mesh a list of primitives, each attribute its own bufferView."""
    blob = bytearray()
    views: list[dict] = []
    accessors: list[dict] = []

    def add(array: np.ndarray, target: int) -> int:
        blob.extend(b"\0" * (-len(blob) % 4))
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": array.nbytes, "target": target})
        blob.extend(array.tobytes())
        kind = TYPE[array.shape[1] if array.ndim == 2 else 1]
        accessor = {"bufferView": len(views) - 1, "componentType": COMPONENT[array.dtype], "count": len(array)}
        accessors.append(accessor | {"type": kind})
        return len(accessors) - 1

    doc_meshes = []
    for primitives in meshes:
        doc_primitives = []
        for arrays in primitives:
            attributes = {}
            for name, array in arrays.items():
                if name != "indices":
                    attributes[name] = add(array, ARRAY_BUFFER)
                if name == "POSITION":  # the spec requires POSITION's bounds
                    accessors[-1]["min"] = array.min(axis=0).tolist()
                    accessors[-1]["max"] = array.max(axis=0).tolist()
            primitive: dict = {"attributes": attributes, "mode": 4}
            if "indices" in arrays:
                primitive["indices"] = add(arrays["indices"], ELEMENT_ARRAY_BUFFER)
            doc_primitives.append(primitive)
        doc_meshes.append({"primitives": doc_primitives})
    blob.extend(b"\0" * (-len(blob) % 4))
    if nodes is None:
        nodes = [{"mesh": i} for i in range(len(meshes))]
    children = {c for node in nodes for c in node.get("children", [])}
    doc = {
        "asset": {"version": "2.0", "generator": "tests/test_gltf_check.py"},
        "scene": 0,
        "scenes": [{"nodes": [i for i in range(len(nodes)) if i not in children]}],
        "nodes": nodes,
        "meshes": doc_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    return doc, bytes(blob)


def triangle() -> tuple[Doc, bytes]:
    return build([[TRIANGLE]])


def quad() -> tuple[Doc, bytes]:
    return build([[QUAD]])


def two_primitives() -> tuple[Doc, bytes]:
    return build([[TRIANGLE, QUAD]])


def hierarchy() -> tuple[Doc, bytes]:
    """A root moved by (1, 2, 3) over a turned triangle and a scaled quad, which carries a triangle
    moved by a matrix: that one's world translation is (1, 2, 3) + 2 * (0, 0, 5) = (1, 2, 13)."""
    s = float(np.sqrt(0.5))
    moved = np.eye(4)
    moved[:3, 3] = [0, 0, 5]
    nodes = [
        {"name": "root", "children": [1, 2], "translation": [1, 2, 3]},
        {"name": "turned", "mesh": 0, "rotation": [0, 0, s, s]},
        {"name": "scaled", "mesh": 1, "scale": [2, 2, 2], "children": [3]},
        {"name": "moved", "mesh": 0, "matrix": moved.T.ravel().tolist()},  # glTF matrices are column-major
    ]
    return build([[TRIANGLE], [QUAD]], nodes)


VALID = {
    "triangle": (triangle, 1),
    "quad": (quad, 2),
    "two primitives": (two_primitives, 3),
    "hierarchy": (hierarchy, 4),
}


def glb_bytes(doc: Doc, blob: bytes | None) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), CHUNK_JSON) + text
    if blob is not None:
        blob += b"\0" * (-len(blob) % 4)
        body += struct.pack("<II", len(blob), CHUNK_BIN) + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def write(folder: Path, form: str, doc: Doc, blob: bytes, name: str = "model") -> Path:
    """`doc` as a .glb ("glb"), or a .gltf whose buffer is mesh.bin ("gltf") or a data: URI ("data")."""
    return save(folder, form, with_buffer(folder, form, doc, blob), blob, name)


def with_buffer(folder: Path, form: str, doc: Doc, blob: bytes) -> Doc:
    """A copy of `doc` whose buffers[0] points where `form` keeps it (mesh.bin written for "gltf")."""
    doc = copy.deepcopy(doc)
    folder.mkdir(parents=True, exist_ok=True)
    if form == "data":
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    elif form == "gltf":
        doc["buffers"][0]["uri"] = "mesh.bin"
        (folder / "mesh.bin").write_bytes(blob)
    return doc


def save(folder: Path, form: str, doc: Doc, blob: bytes, name: str = "model") -> Path:
    path = folder / f"{name}.{'glb' if form == 'glb' else 'gltf'}"
    if form == "glb":
        path.write_bytes(glb_bytes(doc, blob))
    else:
        path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def refused(path: Path, *parts: str) -> str:
    """check_gltf's one-line message for `path`, which must name every part."""
    with pytest.raises(MeshError) as caught:
        check_gltf(path)
    message = str(caught.value)
    print(message)
    assert "\n" not in message, message
    assert message.startswith(f"{path}: "), message
    for part in parts:
        assert part in message, message
    return message


def face_count(scene: object) -> int:
    assert isinstance(scene, trimesh.Scene)
    return sum(len(scene.geometry[scene.graph[node][1]].faces) for node in scene.graph.nodes_geometry)


@pytest.mark.parametrize("form", ["glb", "gltf", "data"])
@pytest.mark.parametrize("name", list(VALID))
def test_hand_built_files_pass_and_trimesh_reads_them(tmp_path, name, form):
    make, faces = VALID[name]
    path = write(tmp_path, form, *make())
    check_gltf(path)
    scene = trimesh.load(path, process=False)
    assert face_count(scene) == faces


def test_the_hierarchy_places_its_deepest_node_through_every_transform(tmp_path):
    path = write(tmp_path, "glb", *hierarchy())
    check_gltf(path)
    scene = trimesh.load(path, process=False)
    transform, _ = scene.graph["moved"]
    assert np.allclose(transform[:3, 3], [1, 2, 13]), transform


def test_hand_built_glbs_pass_the_khronos_validator(tmp_path):
    validator_node()
    paths = [write(tmp_path, "glb", *make(), name=name.replace(" ", "_")) for name, (make, _) in VALID.items()]
    for path, issues in zip(paths, khronos_issues(*paths), strict=True):
        print(f"{Path(path).name}: {issues['numErrors']} errors, {issues['numWarnings']} warnings")
        assert issues["numErrors"] == 0, issues["messages"][:5]


# One defect each, made by changing a valid file's JSON (and its binary where said); the GLB form.

Mutation = Callable[[Doc, bytearray], None]


def _index_data(value: list[int]) -> Mutation:
    """The triangle's indices (bufferViews[1]) replaced by `value`."""

    def mutate(doc: Doc, blob: bytearray) -> None:
        offset = doc["bufferViews"][1]["byteOffset"]
        blob[offset : offset + 6] = np.array(value, np.uint16).tobytes()

    return mutate


def _sparse(doc: Doc, blob: bytearray) -> None:
    doc["accessors"][0]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": 1, "componentType": 5123},
        "values": {"bufferView": 0},
    }


def _draco(doc: Doc, blob: bytearray) -> None:
    doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    doc["meshes"][0]["primitives"][0]["extensions"] = {
        "KHR_draco_mesh_compression": {"bufferView": 0, "attributes": {"POSITION": 0}}
    }


JSON_DEFECTS: dict[str, tuple[Callable[[], tuple[Doc, bytes]], Mutation, tuple[str, ...]]] = {
    "count too large": (
        triangle,
        lambda d, b: d["accessors"][0].update(count=5),
        (
            "accessors[0] (POSITION of meshes[0].primitives[0]) needs 60 bytes at offset 0 of bufferViews[0], "
            "which has 36",
        ),
    ),
    "accessor offset past its view": (
        quad,
        lambda d, b: d["accessors"][2].update(byteOffset=8),
        (
            "accessors[2] (TEXCOORD_0 of meshes[0].primitives[0]) needs 32 bytes at offset 8 of bufferViews[2], "
            "which has 32",
        ),
    ),
    "count not an integer": (
        triangle,
        lambda d, b: d["accessors"][0].update(count=3.0),
        ("accessors[0].count (POSITION of meshes[0].primitives[0]) is 3.0, expected an integer >= 1",),
    ),
    "unknown componentType": (
        triangle,
        lambda d, b: d["accessors"][0].update(componentType=5124),
        ("accessors[0].componentType (POSITION of meshes[0].primitives[0]) is 5124",),
    ),
    "unknown type": (triangle, lambda d, b: d["accessors"][0].update(type="VEC5"), ("accessors[0].type", '"VEC5"')),
    "accessor index out of range": (
        two_primitives,
        lambda d, b: d["meshes"][0]["primitives"][1]["attributes"].update(POSITION=9),
        ("meshes[0].primitives[1].attributes.POSITION refers to accessors[9], the file has 6",),
    ),
    "indices index out of range": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0].update(indices=2),
        ("meshes[0].primitives[0].indices refers to accessors[2], the file has 2",),
    ),
    "accessor index negative": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(POSITION=-1),
        ("meshes[0].primitives[0].attributes.POSITION refers to accessors[-1], the file has 2",),
    ),
    "custom attribute out of range": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(_TEMPERATURE=4),
        ("meshes[0].primitives[0].attributes._TEMPERATURE refers to accessors[4]",),
    ),
    "bufferView index out of range": (
        triangle,
        lambda d, b: d["accessors"][0].update(bufferView=5),
        ("accessors[0].bufferView (POSITION of meshes[0].primitives[0]) refers to bufferViews[5], the file has 2",),
    ),
    "bufferView past its buffer": (
        triangle,
        lambda d, b: d["bufferViews"][1].update(byteOffset=100),
        ("bufferViews[1] needs 6 bytes at offset 100 of buffers[0], which has 44",),
    ),
    "buffer index out of range": (
        triangle,
        lambda d, b: d["bufferViews"][1].update(buffer=1),
        ("bufferViews[1].buffer refers to buffers[1], the file has 1",),
    ),
    "buffer longer than the BIN chunk": (
        triangle,
        lambda d, b: d["buffers"][0].update(byteLength=400),
        ("buffers[0].byteLength is 400, but the BIN chunk holds 44 bytes",),
    ),
    "stride shorter than an element": (
        triangle,
        lambda d, b: d["bufferViews"][0].update(byteStride=8),
        (
            "accessors[0] (POSITION of meshes[0].primitives[0]) has 12-byte elements, "
            "but bufferViews[0].byteStride is 8",
        ),
    ),
    "index value out of range": (
        triangle,
        _index_data([0, 1, 7]),
        (
            "accessors[1] (indices of meshes[0].primitives[0]) uses vertex 7, "
            "but POSITION (accessors[0]) has 3 vertices",
        ),
    ),
    "index count not a multiple of 3": (
        quad,
        lambda d, b: d["accessors"][3].update(count=5),
        ("accessors[3] (indices of meshes[0].primitives[0]) has count 5, not a multiple of 3",),
    ),
    "float indices": (
        quad,
        lambda d, b: d["accessors"][3].update(componentType=5126),
        ("accessors[3] (indices of meshes[0].primitives[0]) is SCALAR of FLOAT, expected SCALAR of UNSIGNED_BYTE",),
    ),
    "no indices and 4 vertices": (
        quad,
        lambda d, b: d["meshes"][0]["primitives"][0].pop("indices"),
        ("meshes[0].primitives[0] has no indices and 4 vertices, not a multiple of 3",),
    ),
    "mode 0": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0].update(mode=0),
        ("meshes[0].primitives[0]: mode 0 (points) is not a triangle mesh",),
    ),
    "mode 5": (
        two_primitives,
        lambda d, b: d["meshes"][0]["primitives"][1].update(mode=5),
        ("meshes[0].primitives[1]: mode 5 (triangle strip) is not a triangle mesh",),
    ),
    "no POSITION": (
        quad,
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].pop("POSITION"),
        ("meshes[0].primitives[0].attributes has no POSITION",),
    ),
    "POSITION of shorts": (
        triangle,
        lambda d, b: d["accessors"][0].update(componentType=5122),
        ("accessors[0] (POSITION of meshes[0].primitives[0]) is VEC3 of SHORT, expected VEC3 of FLOAT",),
    ),
    "NORMAL count differs": (
        quad,
        lambda d, b: d["accessors"][1].update(count=3),
        ("accessors[1] (NORMAL of meshes[0].primitives[0]) has count 3, but POSITION (accessors[0]) has 4",),
    ),
    "TANGENT a VEC3": (
        quad,
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(TANGENT=1),
        ("accessors[1] (TANGENT of meshes[0].primitives[0]) is VEC3 of FLOAT, expected VEC4 of FLOAT",),
    ),
    "COLOR_0 the indices": (
        quad,
        lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(
            COLOR_0=d["meshes"][0]["primitives"][0]["indices"]
        ),
        (
            "(COLOR_0 of meshes[0].primitives[0]) is SCALAR of",
            "expected VEC3 or VEC4 of FLOAT or UNSIGNED_BYTE or UNSIGNED_SHORT",
        ),
    ),
    "normalized TEXCOORD_0": (
        quad,
        lambda d, b: d["accessors"][2].update(componentType=5123, normalized=True),
        ("accessors[2] (TEXCOORD_0 of meshes[0].primitives[0]) is VEC2 of UNSIGNED_SHORT, expected VEC2 of FLOAT",),
    ),
    "sparse POSITION": (
        triangle,
        _sparse,
        ("accessors[0] (POSITION of meshes[0].primitives[0]) is sparse", "sparse accessors are not supported"),
    ),
    "bufferless POSITION": (
        triangle,
        lambda d, b: d["accessors"][0].pop("bufferView"),
        ("accessors[0] (POSITION of meshes[0].primitives[0]) has no bufferView",),
    ),
    "material out of range": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0].update(material=0),
        ("meshes[0].primitives[0].material refers to materials[0], the file has 0",),
    ),
    "required draco": (
        triangle,
        _draco,
        ("requires the glTF extension KHR_draco_mesh_compression (extensionsRequired)",),
    ),
    "draco used, not required": (
        triangle,
        lambda d, b: d.update(extensionsUsed=["KHR_draco_mesh_compression"]),
        ("uses KHR_draco_mesh_compression (extensionsUsed)",),
    ),
    "draco in a primitive only": (
        triangle,
        lambda d, b: d["meshes"][0]["primitives"][0].update(extensions={"KHR_draco_mesh_compression": {}}),
        ("meshes[0].primitives[0].extensions.KHR_draco_mesh_compression",),
    ),
    "another required extension": (
        triangle,
        lambda d, b: d.update(extensionsUsed=["KHR_mesh_quantization"], extensionsRequired=["KHR_mesh_quantization"]),
        ("requires the glTF extension KHR_mesh_quantization",),
    ),
    "glTF 1": (triangle, lambda d, b: d["asset"].update(version="1.0"), ("asset.version is '1.0', expected 2.x",)),
    "no asset": (triangle, lambda d, b: d.pop("asset"), ("has no asset",)),
    "later minVersion": (
        triangle,
        lambda d, b: d["asset"].update(version="2.1", minVersion="2.1"),
        ("asset.minVersion",),
    ),
    "node cycle": (
        hierarchy,
        lambda d, b: (d["nodes"][0].update(children=[1]), d["nodes"][3].update(children=[2])),
        ("nodes[3].children makes a cycle: nodes[3] -> nodes[2] -> nodes[3]",),
    ),
    "node is its own child": (
        hierarchy,
        lambda d, b: d["nodes"][3].update(children=[3]),
        ("nodes[3].children lists nodes[3] itself",),
    ),
    "node with two parents": (
        hierarchy,
        lambda d, b: d["nodes"][1].update(children=[3]),
        ("nodes[3] has two parents, nodes[1] and nodes[2]",),
    ),
    "child out of range": (
        hierarchy,
        lambda d, b: d["nodes"][0].update(children=[1, 9]),
        ("nodes[0].children[1] refers to nodes[9], the file has 4",),
    ),
    "node mesh out of range": (
        hierarchy,
        lambda d, b: d["nodes"][1].update(mesh=2),
        ("nodes[1].mesh refers to meshes[2], the file has 2",),
    ),
    "node matrix of 15": (
        hierarchy,
        lambda d, b: d["nodes"][3]["matrix"].pop(),
        ("nodes[3].matrix is", "expected 16 finite numbers"),
    ),
    "scene node out of range": (
        hierarchy,
        lambda d, b: d["scenes"][0].update(nodes=[7]),
        ("scenes[0].nodes[0] refers to nodes[7], the file has 4",),
    ),
    "scene lists a child": (
        hierarchy,
        lambda d, b: d["scenes"][0].update(nodes=[0, 3]),
        ("scenes[0].nodes lists nodes[3], which is a child of nodes[2]",),
    ),
    "default scene out of range": (
        triangle,
        lambda d, b: d.update(scene=1),
        ("scene refers to scenes[1], the file has 1",),
    ),
    "image bufferView out of range": (
        triangle,
        lambda d, b: d.update(images=[{"bufferView": 4, "mimeType": "image/png"}]),
        ("images[0].bufferView refers to bufferViews[4], the file has 2",),
    ),
    "second buffer without uri": (
        triangle,
        lambda d, b: d["buffers"].append({"byteLength": 4}),
        ("buffers[1] has no uri (only buffers[0] of a .glb may be its BIN chunk)",),
    ),
    "huge bufferless accessor": (
        triangle,
        lambda d, b: d["accessors"].append({"componentType": 5126, "type": "MAT4", "count": 10**9}),
        ("accessors[2] has no bufferView and count 1000000000: 64000000000 bytes of zeros",),
    ),
    "bufferViews without accessors": (
        triangle,
        lambda d, b: d.pop("accessors"),
        ("the file has bufferViews but no accessors",),
    ),
    "camera node with a mesh": (
        triangle,
        lambda d, b: (
            d.update(cameras=[{"type": "perspective", "perspective": {"yfov": 1, "znear": 0.1}}]),
            d["nodes"][0].update(camera=0),
        ),
        ("nodes[0] holds a camera and a mesh: trimesh leaves camera nodes out of the scene",),
    ),
    "camera out of range": (
        hierarchy,
        lambda d, b: d["nodes"].append({"camera": 0}),
        ("nodes[4].camera refers to cameras[0], the file has 0",),
    ),
    "mesh name a number": (
        triangle,
        lambda d, b: d["meshes"][0].update(name=7),
        ("meshes[0].name is 7, not a string",),
    ),
    "bad alphaMode": (
        triangle,
        lambda d, b: d.update(materials=[{"alphaMode": "CLEAR"}]),
        ('materials[0].alphaMode is "CLEAR", expected OPAQUE, MASK or BLEND',),
    ),
}


@pytest.mark.parametrize("defect", list(JSON_DEFECTS))
def test_each_defect_is_refused_naming_its_element(tmp_path, defect):
    make, mutate, parts = JSON_DEFECTS[defect]
    doc, blob = make()
    data = bytearray(blob)
    mutate(doc, data)
    refused(write(tmp_path, "glb", doc, bytes(data)), *parts)


# The GLB container.


def _chunk(kind: int, data: bytes) -> bytes:
    return struct.pack("<II", len(data), kind) + data


def _glb(*chunks: bytes, length: int | None = None, version: int = 2) -> bytes:
    body = b"".join(chunks)
    return struct.pack("<4sII", b"glTF", version, 12 + len(body) if length is None else length) + body


def _json_chunk(doc: Doc | bytes) -> bytes:
    text = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    return _chunk(CHUNK_JSON, text + b" " * (-len(text) % 4))


def _container_defects() -> dict[str, tuple[bytes, tuple[str, ...]]]:
    doc, blob = triangle()
    good_json, good_bin = _json_chunk(doc), _chunk(CHUNK_BIN, blob)
    good = _glb(good_json, good_bin)
    lying_bin = struct.pack("<II", len(blob) + 8, CHUNK_BIN) + blob
    text = json.dumps(doc).encode() + b"  "
    unpadded = _chunk(CHUNK_JSON, text + b" " * (-len(text) % 4 + 1))
    return {
        "too short": (good[:5], ("5 bytes is too short for a GLB header",)),
        "bad magic": (b"glTf" + good[4:], ("GLB magic is b'glTf', expected b'glTF'",)),
        "JSON named .glb": (json.dumps(doc).encode(), ("GLB magic is b'{\"as', expected b'glTF' (it reads as JSON",)),
        "version 1": (_glb(good_json, good_bin, version=1), ("GLB version is 1, expected 2",)),
        "total length lies": (
            _glb(good_json, good_bin, length=len(good) + 4),
            (f"GLB header gives a length of {len(good) + 4} bytes, but the file has {len(good)}",),
        ),
        "chunk length past the end": (
            _glb(good_json, lying_bin),
            (f"GLB chunk 1 (BIN) gives {len(blob) + 8} bytes", "past the end of the file"),
        ),
        "chunk length not a multiple of 4": (
            _glb(unpadded, good_bin),
            ("GLB chunk 0 (JSON) length", "is not a multiple of 4"),
        ),
        "chunk header cut short": (
            _glb(good_json, good_bin, b"\0\0\0\0"),
            ("GLB chunk 2 header at byte", "runs past the end of the file"),
        ),
        "BIN before JSON": (_glb(good_bin, good_json), ("GLB chunk 0 is BIN, but the first chunk must be JSON",)),
        "second JSON chunk": (_glb(good_json, good_bin, good_json), ("GLB chunk 2 is a second JSON chunk",)),
        "BIN not chunk 1": (
            _glb(good_json, _chunk(0x12345678, b"abcd"), good_bin),
            ("GLB chunk 2 is BIN, but the BIN chunk must be chunk 1",),
        ),
        "missing BIN chunk": (
            _glb(good_json),
            ("buffers[0] has no uri, so it is the GLB's BIN chunk, but the file has none",),
        ),
        "no chunks": (_glb(), ("GLB has no JSON chunk",)),
        "non-JSON": (
            _glb(_json_chunk(b"this is not json"), good_bin),
            ("the JSON chunk is not valid JSON: Expecting value",),
        ),
        "NUL padding": (
            _glb(_chunk(CHUNK_JSON, text + b"\0" * (-len(text) % 4 or 4)), good_bin),
            ("the JSON chunk is not valid JSON",),
        ),
        "nested too deep": (
            _glb(_json_chunk(b"[" * 100_000 + b"]" * 100_000), good_bin),
            ("the JSON chunk is not valid JSON: maximum recursion depth",),
        ),
        "not UTF-8": (
            _glb(_json_chunk(b'{"asset": "\xff\xfe"}'), good_bin),
            ("the JSON chunk is not UTF-8 text (byte 0xff at offset 11)",),
        ),
        "a JSON array": (_glb(_json_chunk(b"[1, 2]"), good_bin), ("the JSON chunk holds an array, not a JSON object",)),
    }


CONTAINER_DEFECTS = _container_defects()


@pytest.mark.parametrize("defect", list(CONTAINER_DEFECTS))
def test_each_container_defect_is_refused(tmp_path, defect):
    data, parts = CONTAINER_DEFECTS[defect]
    path = tmp_path / "model.glb"
    path.write_bytes(data)
    refused(path, *parts)


def test_a_gltf_must_be_a_utf8_json_object(tmp_path):
    path = tmp_path / "model.gltf"
    path.write_bytes(b'{"asset": "\xff"}')
    refused(path, "the file is not UTF-8 text (byte 0xff at offset 11)")
    path.write_text("{'asset': 1}", encoding="utf-8")
    refused(path, "the file is not valid JSON")
    path.write_text('"2.0"', encoding="utf-8")
    refused(path, "the file holds a string, not a JSON object")
    path.write_text(json.dumps(triangle()[0]), encoding="utf-8")
    refused(path, "buffers[0] has no uri (a .gltf keeps its buffers in files or data: URIs)")


def test_other_suffixes_are_not_checked_as_gltf(tmp_path):
    path = tmp_path / "model.obj"
    path.write_text("v 0 0 0\n", encoding="utf-8")
    refused(path, "not a .glb or .gltf file")


# URIs: a base64 data: URI, or an existing file inside the file's own folder.


def _with_uri(tmp_path: Path, uri: str, *, image: str | None = None) -> Path:
    """The triangle as model/model.gltf with buffers[0].uri = `uri` (mesh.bin written beside it)."""
    doc, blob = triangle()
    path = write(tmp_path / "model", "gltf", doc, blob)
    doc = json.loads(path.read_text(encoding="utf-8"))
    doc["buffers"][0]["uri"] = uri
    if image is not None:
        doc["images"] = [{"uri": image}]
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def test_a_buffer_uri_up_and_out_of_the_folder_is_refused(tmp_path):
    (tmp_path / "x.bin").write_bytes(triangle()[1])
    refused(_with_uri(tmp_path, "../x.bin"), "buffers[0].uri '../x.bin' points outside the file's folder")
    refused(
        _with_uri(tmp_path, "../../etc/passwd"), "buffers[0].uri '../../etc/passwd' points outside the file's folder"
    )
    refused(_with_uri(tmp_path, "sub/..%2F..%2Fx.bin"), "buffers[0].uri 'sub/..%2F..%2Fx.bin' points outside")


def test_an_absolute_or_scheme_uri_is_refused(tmp_path):
    outside = tmp_path / "x.bin"
    outside.write_bytes(triangle()[1])
    refused(_with_uri(tmp_path, str(outside)), f"buffers[0].uri '{outside}' is an absolute path")
    refused(_with_uri(tmp_path, outside.as_uri()), "buffers[0].uri", "is a file: URI")
    refused(_with_uri(tmp_path, "https://example.com/mesh.bin"), "is a https: URI")


def test_a_symlink_out_of_the_folder_is_refused_and_one_inside_passes(tmp_path):
    outside = tmp_path / "elsewhere" / "mesh.bin"
    outside.parent.mkdir()
    outside.write_bytes(triangle()[1])
    path = _with_uri(tmp_path, "link.bin")
    os.symlink(outside, path.parent / "link.bin")
    refused(path, "buffers[0].uri 'link.bin' points outside the file's folder (through a symbolic link)")
    os.symlink(path.parent / "mesh.bin", path.parent / "inside.bin")
    inside = _with_uri(tmp_path, "inside.bin")
    check_gltf(inside)
    assert face_count(trimesh.load(inside, process=False)) == 1


def test_a_missing_or_short_external_buffer_is_refused(tmp_path):
    refused(_with_uri(tmp_path, "gone.bin"), "buffers[0].uri 'gone.bin' does not exist")
    path = _with_uri(tmp_path, "mesh.bin")
    (path.parent / "mesh.bin").write_bytes(triangle()[1][:40])
    refused(path, "buffers[0].byteLength is 44, but 'mesh.bin' holds 40 bytes")
    (path.parent / "folder.bin").mkdir()
    refused(_with_uri(tmp_path, "folder.bin"), "buffers[0].uri 'folder.bin' is not a file")


def test_data_uris_must_be_base64_and_long_enough(tmp_path):
    blob = triangle()[1]
    refused(
        _with_uri(tmp_path, "data:application/octet-stream," + blob.hex()),
        "buffers[0].uri is a data: URI without ;base64",
    )
    refused(
        _with_uri(tmp_path, "data:application/octet-stream;base64,AAAAA"),
        "buffers[0].uri is a data: URI whose base64 does not decode",
    )
    short = "data:application/octet-stream;base64," + base64.b64encode(blob[:36]).decode()
    refused(_with_uri(tmp_path, short), "buffers[0].byteLength is 44, but its data: URI decodes to 36 bytes")
    refused(_with_uri(tmp_path, "mesh_base64,AAAA.bin"), "holds 'base64,' but is not a data: URI")


def test_percent_encoded_uris_must_name_the_file_trimesh_opens(tmp_path):
    path = _with_uri(tmp_path, "my%20mesh.bin")
    (path.parent / "mesh.bin").rename(path.parent / "my mesh.bin")
    # trimesh would look for a file literally named "my%20mesh.bin"
    refused(path, "buffers[0].uri 'my%20mesh.bin' percent-decodes to 'my mesh.bin', but trimesh opens URIs as written")
    spaced = _with_uri(tmp_path, "my mesh.bin")
    (spaced.parent / "mesh.bin").rename(spaced.parent / "my mesh.bin")
    check_gltf(spaced)
    assert face_count(trimesh.load(spaced, process=False)) == 1


def test_image_uris_are_held_to_the_same_folder(tmp_path):
    (tmp_path / "tex.png").write_bytes(b"\x89PNG")
    refused(
        _with_uri(tmp_path, "mesh.bin", image="../tex.png"),
        "images[0].uri '../tex.png' points outside the file's folder",
    )
    refused(_with_uri(tmp_path, "mesh.bin", image="/etc/hostname"), "images[0].uri '/etc/hostname' is an absolute path")
    refused(
        _with_uri(tmp_path, "mesh.bin", image="textures/tex.png"), "images[0].uri 'textures/tex.png' does not exist"
    )
    path = _with_uri(tmp_path, "mesh.bin", image="textures/tex.png")
    (path.parent / "textures").mkdir()
    (path.parent / "textures" / "tex.png").write_bytes(b"\x89PNG")
    check_gltf(path)
    check_gltf(_with_uri(tmp_path, "mesh.bin", image="data:image/png;base64,iVBORw=="))


def test_image_uris_are_percent_decoded_and_held_inside_as_written_too(tmp_path):
    path = _with_uri(tmp_path, "mesh.bin", image="textures/tex%201.png")
    (path.parent / "textures").mkdir()
    (path.parent / "textures" / "tex 1.png").write_bytes(b"\x89PNG")
    check_gltf(path)  # trimesh skips an image it cannot open; bake reads no images yet
    assert face_count(trimesh.load(path, process=False)) == 1
    (path.parent / "x.png").write_bytes(b"\x89PNG")
    # Decoded, textures/a/b/../../../x.png is x.png beside the file; as written (as trimesh opens
    # it), a%2Fb is one folder, and the three ..s climb out of the file's folder.
    sneaky = _with_uri(tmp_path, "mesh.bin", image="textures/a%2Fb/../../../x.png")
    (sneaky.parent / "textures" / "a%2Fb").mkdir()
    refused(sneaky, "images[0].uri", "points outside the file's folder as written, not percent-decoded")


def test_a_camera_on_its_own_node_passes(tmp_path):
    doc, blob = hierarchy()
    doc["cameras"] = [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1, "aspectRatio": 1.5}}]
    doc["nodes"].append({"name": "eye", "camera": 0, "translation": [0, 0, 10]})
    doc["scenes"][0]["nodes"].append(4)
    path = write(tmp_path, "glb", doc, blob)
    check_gltf(path)
    assert face_count(trimesh.load(path, process=False)) == 4


# The contract: once check_gltf passes, trimesh reads the file.


def _numbers_in(value: object, at: tuple = ()) -> list[tuple]:
    """Paths to every number, and to every key of every object, in a JSON document."""
    found: list[tuple] = []
    if isinstance(value, dict):
        for key, item in value.items():
            found.append((*at, key))
            found.extend(_numbers_in(item, (*at, key)))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            found.extend(_numbers_in(item, (*at, i)))
    elif isinstance(value, int | float) and not isinstance(value, bool):
        found.append(at)
    return found


def test_whatever_passes_trimesh_reads(tmp_path):
    """Random edits to the JSON (a number replaced, a key dropped) of each valid file: every edited
    file is either refused, or read by trimesh without an exception (or a warning: they fail tests)."""
    rng = np.random.default_rng(20240611)
    passed = refused_count = 0
    for trial in range(600):
        name = list(VALID)[trial % len(VALID)]
        form = ["glb", "gltf", "data"][trial % 3]
        folder = tmp_path / f"t{trial}"
        doc, blob = VALID[name][0]()
        doc = with_buffer(folder, form, doc, blob)
        for _ in range(int(rng.integers(1, 3))):
            paths = _numbers_in(doc)
            at = paths[int(rng.integers(len(paths)))]
            owner: object = doc
            for key in at[:-1]:
                owner = owner[key]  # type: ignore[index]
            assert isinstance(owner, dict | list)
            old = owner[at[-1]]  # type: ignore[index]
            if isinstance(old, int | float) and not isinstance(old, bool) and rng.random() < 0.8:
                choices = [-1, 0, 1, 2, 3, 4, 5, 6, 7, 12, 36, 5121, 5126, 2**32, 1.5, "1", None, True]
                owner[at[-1]] = choices[int(rng.integers(len(choices)))]  # type: ignore[index]
            elif isinstance(owner, dict) and at[-1] in owner:
                del owner[at[-1]]
        path = save(folder, form, doc, blob)
        try:
            check_gltf(path)
        except MeshError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{path}: ")
            refused_count += 1
            continue
        trimesh.load(path, process=False)
        passed += 1
    print(f"{passed} edited files passed and trimesh read them, {refused_count} refused")
    assert passed > 50 and refused_count > 200


# The real glTF files of ../shared/meshes, as they are and split into .gltf + .bin + textures.

REAL = {"NormalTangentTest.glb": 7774, "NormalTangentMirrorTest.glb": 5240}


def _split(glb: Path, folder: Path) -> Path:
    """`glb` as folder/model.gltf with its buffer in model.bin and its images in textures/."""
    data = glb.read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + json_length])
    bin_length = struct.unpack_from("<I", data, 20 + json_length)[0]
    blob = data[28 + json_length : 28 + json_length + bin_length]
    folder.mkdir(parents=True)
    (folder / "textures").mkdir()
    (folder / "model.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "model.bin"
    for i, image in enumerate(doc.get("images", [])):
        view = doc["bufferViews"][image.pop("bufferView")]
        offset = view.get("byteOffset", 0)
        (folder / "textures" / f"image {i}.png").write_bytes(blob[offset : offset + view["byteLength"]])
        image["uri"] = f"textures/image {i}.png"
    path = folder / "model.gltf"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.mark.shared
@pytest.mark.parametrize("name", list(REAL))
def test_the_real_gltf_files_pass(tmp_path, name):
    glb = shared_mesh(name)
    check_gltf(glb)
    gltf = _split(glb, tmp_path / "split")
    check_gltf(gltf)
    assert face_count(trimesh.load(gltf, process=False)) == REAL[name]
