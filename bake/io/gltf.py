"""low.glb: the baked low-poly as glTF 2.0, for any viewer or engine.

Input: the low-poly Mesh (uvs, normals), its MikkTSpace CornerTangents and the tangent-space
normal map's PNG bytes. Output: one binary glTF with POSITION, NORMAL, TEXCOORD_0 and TANGENT
(vec4, w = bitangent sign) and a material whose normalTexture is the embedded map.

Conventions, checked against Khronos' NormalTangentMirrorTest (its TANGENT equals MikkTSpace
computed on OBJ-convention uvs, sign included): TEXCOORD_0 is (u, 1 - v), since glTF puts
v = 0 at the top row; TANGENT is the bake's own per-corner tangent and sign, unchanged; the map
is the +Y (OpenGL) map as baked. Vertices are split wherever corners of one vertex carry
different tangents, so every corner keeps exactly the frame it was baked with.
"""

import json
import os
import struct

import numpy as np
from numpy.typing import NDArray

from bake.io.files import atomic_path
from bake.mesh import Mesh
from bake.tangents import CornerTangents

__all__ = ["write_glb", "glb_vertices"]

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
FLOAT, UNSIGNED_INT = 5126, 5125


def glb_vertices(
    mesh: Mesh, tangents: CornerTangents
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Split vertices by tangent: (source vertex per new vertex, (F, 3) faces, (V', 4) tangents).

    Zero tangents (MikkTSpace gives them to corners it cannot orient) become a unit vector
    perpendicular to the normal, as glTF requires unit tangents.
    """
    assert mesh.normals is not None
    corner_vertex = mesh.faces.reshape(-1)
    t = tangents.tangent.reshape(-1, 3)
    w = tangents.sign.reshape(-1)
    length = np.linalg.norm(t, axis=1)
    bad = ~(length > 1e-12)
    if bad.any():
        n = mesh.normals[corner_vertex[bad]]
        axis = np.where(np.abs(n[:, 0:1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t = t.copy()
        t[bad] = np.cross(n, np.cross(axis, n))
        length = np.linalg.norm(t, axis=1)
    t = t / length[:, None]
    key = np.concatenate([corner_vertex[:, None].astype(np.float64), t, w[:, None]], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    # Number the split vertices in order of first use, so the output follows the mesh's order.
    order = np.argsort(first, kind="stable")
    rank = np.zeros(len(first), np.int64)
    rank[order] = np.arange(len(first))
    faces = rank[inverse.reshape(-1)].reshape(-1, 3)
    pick = first[order]
    return corner_vertex[pick], faces, np.concatenate([t[pick], w[pick, None]], axis=1)


# The embedded images' names: the files they were written as.
IMAGE_NAMES = {"normal": "normal_ts"}


def write_glb(
    path: str | os.PathLike[str],
    mesh: Mesh,
    tangents: CornerTangents,
    textures: dict[str, bytes],
    *,
    name: str = "low",
    alpha_mode: str = "OPAQUE",
    alpha_cutoff: float = 0.5,
) -> None:
    """Write the low-poly and its maps as one binary glTF 2.0 file with one PBR material,
    atomically. `textures` holds PNG files by glTF slot (bake.material.TEXTURE_SLOTS): `normal`
    (required), `base_color` (sRGB), `metallic_roughness` (G roughness, B metallic),
    `occlusion` (R) and `emissive` (sRGB); the same bytes under two slots (an ORM texture) are
    embedded once. Factors are 1 where a texture is given, glTF's defaults or a plain grey
    dielectric where not."""
    assert mesh.uvs is not None and mesh.normals is not None
    source, faces, tangent = glb_vertices(mesh, tangents)
    positions = mesh.positions[source].astype(np.float32)
    normals = mesh.normals[source]
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    uvs = mesh.uvs[source].copy()
    uvs[:, 1] = 1.0 - uvs[:, 1]
    blobs: list[bytes] = []
    views: list[dict[str, int]] = []
    accessors: list[dict[str, object]] = []

    def add(data: bytes, target: int | None = None) -> int:
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        view: dict[str, int] = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        return len(views) - 1

    def attribute(array: NDArray[np.generic], kind: str, *, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        accessor: dict[str, object] = {
            "bufferView": add(array.tobytes(), ARRAY_BUFFER),
            "componentType": FLOAT,
            "count": int(array.shape[0]),
            "type": kind,
        }
        if bounds:
            accessor["min"] = array.min(axis=0).astype(float).tolist()
            accessor["max"] = array.max(axis=0).astype(float).tolist()
        accessors.append(accessor)
        return len(accessors) - 1

    attributes = {
        "POSITION": attribute(positions, "VEC3", bounds=True),
        "NORMAL": attribute(normals, "VEC3"),
        "TEXCOORD_0": attribute(uvs.astype(np.float32), "VEC2"),
        "TANGENT": attribute(tangent.astype(np.float32), "VEC4"),
    }
    indices = np.ascontiguousarray(faces.astype(np.uint32).reshape(-1))
    accessors.append(
        {
            "bufferView": add(indices.tobytes(), ELEMENT_ARRAY_BUFFER),
            "componentType": UNSIGNED_INT,
            "count": int(indices.size),
            "type": "SCALAR",
        }
    )
    index_accessor = len(accessors) - 1
    images: list[dict[str, object]] = []
    embedded: dict[bytes, int] = {}

    def texture(slot: str) -> dict[str, int]:
        data = textures[slot]
        if data not in embedded:
            images.append({"bufferView": add(data), "mimeType": "image/png", "name": IMAGE_NAMES.get(slot, slot)})
            embedded[data] = len(images) - 1
        return {"index": embedded[data], "texCoord": 0}

    pbr: dict[str, object] = {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.6}
    material: dict[str, object] = {"name": f"{name}_baked", "pbrMetallicRoughness": pbr}
    material["normalTexture"] = texture("normal")
    if "base_color" in textures:
        pbr["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
        pbr["baseColorTexture"] = texture("base_color")
        if alpha_mode != "OPAQUE":
            material["alphaMode"] = alpha_mode
        if alpha_mode == "MASK":
            material["alphaCutoff"] = alpha_cutoff
    if "metallic_roughness" in textures:
        pbr["metallicFactor"] = 1.0
        pbr["roughnessFactor"] = 1.0
        pbr["metallicRoughnessTexture"] = texture("metallic_roughness")
    if "occlusion" in textures:
        material["occlusionTexture"] = texture("occlusion")
    if "emissive" in textures:
        material["emissiveFactor"] = [1.0, 1.0, 1.0]
        material["emissiveTexture"] = texture("emissive")
    document = {
        "asset": {"version": "2.0", "generator": "bake"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [
            {"name": name, "primitives": [{"attributes": attributes, "indices": index_accessor, "material": 0}]}
        ],
        "materials": [material],
        "textures": [{"source": i, "sampler": 0} for i in range(len(images))],
        # Linear filtering with mip-maps; the baked padding keeps them from reading empty texels.
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": images,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": sum(len(b) for b in blobs)}],
    }
    text = json.dumps(document, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(text) + 8 + len(binary)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(struct.pack("<III", 0x46546C67, 2, total))
        f.write(struct.pack("<II", len(text), 0x4E4F534A))
        f.write(text)
        f.write(struct.pack("<II", len(binary), 0x004E4942))
        f.write(binary)
