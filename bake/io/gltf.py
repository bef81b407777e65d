"""low.glb: the baked low-poly as glTF 2.0, for any viewer or engine; and a chain of levels of
detail in one GLB.

Input: the low-poly Mesh (uvs, normals), its MikkTSpace CornerTangents and the tangent-space
normal map's PNG bytes. Output: one binary glTF with POSITION, NORMAL, TEXCOORD_0 and TANGENT
(vec4, w = bitangent sign) and a material whose normalTexture is the embedded map.
`write_lod_glb` writes several such low-polys (LodLevel, finest first), each with its own mesh,
material and textures, chained by the vendor extension MSFT_lod (source cited there).

Conventions, checked against Khronos' NormalTangentMirrorTest (its TANGENT equals MikkTSpace
computed on OBJ-convention uvs, sign included): TEXCOORD_0 is (u, 1 - v), since glTF puts
v = 0 at the top row; TANGENT is the bake's own per-corner tangent and sign, unchanged; the map
is the +Y (OpenGL) map as baked. Vertices are split wherever corners of one vertex carry
different tangents, so every corner keeps exactly the frame it was baked with.
"""

import json
import math
import os
import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bake.io.files import atomic_path
from bake.mesh import Mesh
from bake.names import FIRST_TILE
from bake.tangents import CornerTangents, with_unit_tangents

__all__ = ["write_glb", "write_tiled_glb", "write_lod_glb", "LodLevel", "glb_vertices"]

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
FLOAT, UNSIGNED_INT = 5126, 5125


def glb_vertices(
    mesh: Mesh, tangents: CornerTangents
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Split vertices by tangent: (source vertex per new vertex, (F, 3) faces, (V', 4) tangents).

    Zero tangents (MikkTSpace gives them to corners it cannot orient) become the unit stand-in
    of `with_unit_tangents`, as glTF requires unit tangents: `low_poly_tangents`, which the
    bakes use, gives them already.
    """
    assert mesh.normals is not None
    corner_vertex = mesh.faces.reshape(-1)
    unit = with_unit_tangents(tangents, mesh.normals[mesh.faces])
    t = unit.tangent.reshape(-1, 3)
    w = unit.sign.reshape(-1)
    t = t / np.linalg.norm(t, axis=1)[:, None]
    key = np.concatenate([corner_vertex[:, None].astype(np.float64), t, w[:, None]], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    # Number the split vertices in order of first use, so the output follows the mesh's order.
    order = np.argsort(first, kind="stable")
    rank = np.zeros(len(first), np.int64)
    rank[order] = np.arange(len(first))
    faces = rank[inverse.reshape(-1)].reshape(-1, 3)
    pick = first[order]
    return corner_vertex[pick], faces, np.concatenate([t[pick], w[pick, None]], axis=1)


# KTX2's file identifier (KTX 2.0 specification, section 3.1), and the glTF extension that carries it.
KTX2_MAGIC = b"\xabKTX 20\xbb\r\n\x1a\n"
BASISU = "KHR_texture_basisu"

# The embedded images' names: the files they were written as.
IMAGE_NAMES = {"normal": "normal_ts"}
ALPHA_MODES = ("OPAQUE", "MASK", "BLEND")
LOD_EXTENSION = "MSFT_lod"


@dataclass(frozen=True, slots=True)
class LodLevel:
    """One level of detail: a low-poly as `write_glb` takes it, and the screen coverage (the
    fraction of the screen's height the model spans) below which the next, coarser level takes
    over; below the last level's coverage nothing is drawn."""

    mesh: Mesh
    tangents: CornerTangents
    textures: dict[str, bytes]  # PNG files by glTF slot, as write_glb takes them
    coverage: float
    alpha_mode: str = "OPAQUE"
    alpha_cutoff: float = 0.5
    double_sided: bool = False


class _Document:
    """A glTF document being built: its meshes, materials, images, accessors and buffer views,
    with every blob in the one binary chunk in the order it was added."""

    def __init__(self) -> None:
        self.blobs: list[bytes] = []
        self.views: list[dict[str, int]] = []
        self.accessors: list[dict[str, object]] = []
        self.images: list[dict[str, object]] = []
        self.embedded: dict[bytes, int] = {}
        self.meshes: list[dict[str, object]] = []
        self.materials: list[dict[str, object]] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        offset = sum(len(b) for b in self.blobs)
        # Held as given, each padded to 4 bytes as it is written: an 8192 px normal map is
        # 93 MB, and every copy of it is fresh memory.
        self.blobs.append(data)
        if len(data) % 4:
            self.blobs.append(b"\0" * (-len(data) % 4))
        view: dict[str, int] = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        return len(self.views) - 1

    def attribute(self, array: NDArray[np.generic], kind: str, *, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        accessor: dict[str, object] = {
            "bufferView": self.view(array.tobytes(), ARRAY_BUFFER),
            "componentType": FLOAT,
            "count": int(array.shape[0]),
            "type": kind,
        }
        if bounds:
            accessor["min"] = array.min(axis=0).astype(float).tolist()
            accessor["max"] = array.max(axis=0).astype(float).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def mesh(self, mesh: Mesh, tangents: CornerTangents, *, name: str, material: int) -> int:
        """Add the low-poly's vertex data and indices and a one-primitive mesh; its index."""
        self.meshes.append({"name": name, "primitives": [self.primitive(mesh, tangents, material)]})
        return len(self.meshes) - 1

    def primitive(self, mesh: Mesh, tangents: CornerTangents, material: int) -> dict[str, object]:
        """Add a low-poly's vertex data and indices; its primitive, drawn in `material`."""
        assert mesh.uvs is not None and mesh.normals is not None
        source, faces, tangent = glb_vertices(mesh, tangents)
        positions = mesh.positions[source].astype(np.float32)
        normals = mesh.normals[source]
        normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
        uvs = mesh.uvs[source].copy()
        uvs[:, 1] = 1.0 - uvs[:, 1]
        attributes = {
            "POSITION": self.attribute(positions, "VEC3", bounds=True),
            "NORMAL": self.attribute(normals, "VEC3"),
            "TEXCOORD_0": self.attribute(uvs.astype(np.float32), "VEC2"),
            "TANGENT": self.attribute(tangent.astype(np.float32), "VEC4"),
        }
        indices = np.ascontiguousarray(faces.astype(np.uint32).reshape(-1))
        self.accessors.append(
            {
                "bufferView": self.view(indices.tobytes(), ELEMENT_ARRAY_BUFFER),
                "componentType": UNSIGNED_INT,
                "count": int(indices.size),
                "type": "SCALAR",
            }
        )
        return {"attributes": attributes, "indices": len(self.accessors) - 1, "material": material}

    def texture(self, data: bytes, name: str) -> dict[str, int]:
        """A texture reference to the PNG or KTX2 `data`, embedding it unless the same bytes already are."""
        if data not in self.embedded:
            mime = "image/ktx2" if data.startswith(KTX2_MAGIC) else "image/png"
            self.images.append({"bufferView": self.view(data), "mimeType": mime, "name": name})
            self.embedded[data] = len(self.images) - 1
        return {"index": self.embedded[data], "texCoord": 0}

    def material(
        self,
        textures: dict[str, bytes],
        *,
        name: str,
        image_prefix: str,
        alpha_mode: str,
        alpha_cutoff: float,
        double_sided: bool = False,
    ) -> int:
        """Add the PBR material of `textures` (write_glb's slots), embedding its images; its index."""

        # One ORM texture serving both slots (R occlusion, G roughness, B metallic) is named so.
        packed = {"metallic_roughness", "occlusion"} <= set(textures) and (
            textures["metallic_roughness"] == textures["occlusion"]
        )

        def texture(slot: str) -> dict[str, int]:
            name = "orm" if packed and slot in ("metallic_roughness", "occlusion") else IMAGE_NAMES.get(slot, slot)
            return self.texture(textures[slot], image_prefix + name)

        pbr: dict[str, object] = {
            "baseColorFactor": [0.8, 0.8, 0.8, 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": 0.6,
        }
        material: dict[str, object] = {"name": name, "pbrMetallicRoughness": pbr}
        if double_sided:
            material["doubleSided"] = True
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
        self.materials.append(material)
        return len(self.materials) - 1

    def write(
        self, path: str | os.PathLike[str], nodes: list[dict[str, object]], *, extensions_used: list[str]
    ) -> None:
        """Write the document as GLB, atomically; the scene holds node 0 only."""
        document: dict[str, object] = {"asset": {"version": "2.0", "generator": "bake"}}
        textures: list[dict[str, object]] = []
        for i, image in enumerate(self.images):
            if image["mimeType"] == "image/ktx2":
                # KHR_texture_basisu with no PNG fallback: a viewer without it cannot draw the
                # asset, so the extension is required as well as used.
                textures.append({"sampler": 0, "extensions": {BASISU: {"source": i}}})
            else:
                textures.append({"source": i, "sampler": 0})
        compressed = any(image["mimeType"] == "image/ktx2" for image in self.images)
        if compressed:
            extensions_used = [*extensions_used, BASISU]
        if extensions_used:
            document["extensionsUsed"] = extensions_used
        if compressed:
            document["extensionsRequired"] = [BASISU]
        document.update(
            {
                "scene": 0,
                "scenes": [{"nodes": [0]}],
                "nodes": nodes,
                "meshes": self.meshes,
                "materials": self.materials,
                "textures": textures,
                # Linear filtering with mip-maps; the baked padding keeps them from reading empty texels.
                "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
                "images": self.images,
                "accessors": self.accessors,
                "bufferViews": self.views,
                "buffers": [{"byteLength": sum(len(b) for b in self.blobs)}],
            }
        )
        text = json.dumps(document, separators=(",", ":")).encode("utf-8")
        text += b" " * (-len(text) % 4)
        binary = sum(len(b) for b in self.blobs)
        total = 12 + 8 + len(text) + 8 + binary
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            f.write(struct.pack("<III", 0x46546C67, 2, total))
            f.write(struct.pack("<II", len(text), 0x4E4F534A))
            f.write(text)
            f.write(struct.pack("<II", binary, 0x004E4942))
            for blob in self.blobs:
                f.write(blob)


def write_glb(
    path: str | os.PathLike[str],
    mesh: Mesh,
    tangents: CornerTangents,
    textures: dict[str, bytes],
    *,
    name: str = "low",
    alpha_mode: str = "OPAQUE",
    alpha_cutoff: float = 0.5,
    double_sided: bool = False,
) -> None:
    """Write the low-poly and its maps as one binary glTF 2.0 file with one PBR material,
    atomically. `textures` holds PNG files by glTF slot (bake.material.TEXTURE_SLOTS): `normal`
    (required), `base_color` (sRGB), `metallic_roughness` (G roughness, B metallic),
    `occlusion` (R) and `emissive` (sRGB); the same bytes under two slots (an ORM texture) are
    embedded once. Factors are 1 where a texture is given, glTF's defaults or a plain grey
    dielectric where not."""
    document = _Document()
    mesh_index = document.mesh(mesh, tangents, name=name, material=0)
    document.material(
        textures,
        name=f"{name}_baked",
        image_prefix="",
        alpha_mode=alpha_mode,
        alpha_cutoff=alpha_cutoff,
        double_sided=double_sided,
    )
    document.write(path, [{"mesh": mesh_index, "name": name}], extensions_used=[])


def write_tiled_glb(
    path: str | os.PathLike[str],
    mesh: Mesh,
    tangents: CornerTangents,
    tiles: list[tuple[NDArray[np.int64], dict[str, bytes]]],
    *,
    name: str = "low",
    alpha_mode: str = "OPAQUE",
    alpha_cutoff: float = 0.5,
    double_sided: bool = False,
) -> None:
    """`write_glb` for a low-poly whose uvs span UDIM tiles, which glTF does not have: one mesh
    with a primitive per tile, each tile's faces (`tiles[k]`: face ids and write_glb's textures)
    with u moved into [0, 1] and a material of its own, `<name>_baked_<1001 + k>`."""
    document = _Document()
    primitives = []
    for k, (faces, textures) in enumerate(tiles):
        assert mesh.uvs is not None
        part = Mesh(mesh.positions, mesh.faces[faces], uvs=mesh.uvs - [float(k), 0.0], normals=mesh.normals)
        corners = CornerTangents(tangents.tangent[faces], tangents.sign[faces])
        primitives.append(document.primitive(part, corners, material=k))
        document.material(
            textures,
            name=f"{name}_baked_{FIRST_TILE + k}",
            image_prefix=f"{FIRST_TILE + k}_",
            alpha_mode=alpha_mode,
            alpha_cutoff=alpha_cutoff,
            double_sided=double_sided,
        )
    document.meshes.append({"name": name, "primitives": primitives})
    document.write(path, [{"mesh": 0, "name": name}], extensions_used=[])


def write_lod_glb(path: str | os.PathLike[str], levels: list[LodLevel], *, name: str = "lod") -> None:
    """Write a chain of levels of detail, finest first, as one binary glTF 2.0 file, atomically.

    Level i is node i with mesh i and material i (`<name><i>_baked`), its textures embedded
    as write_glb embeds them (bytes equal across levels or slots are embedded once; image
    names carry a `<name><i>_` prefix). The scene holds node 0, the finest level, which is
    all a viewer without MSFT_lod draws; nodes 1..N-1 hang off it through MSFT_lod only.

    Parameters
    ----------
    levels : list of LodLevel
        At least one; coverages finite, at least 0 and strictly decreasing, 1 where the model
        spans the screen (above 1: a level drawn only when it spans more). A single level is written
        without the extension (its `ids` would be empty, which the schema forbids).
    """
    # MSFT_lod, KhronosGroup/glTF extensions/2.0/Vendor/MSFT_lod (README.md and
    # schema/glTF.MSFT_lod.schema.json), node LODs: the extension sits on the highest LOD's
    # node, `ids` (at least one) lists the lower LODs' node indices, each coarser than the one
    # before; `extras.MSFT_screencoverage` on that node gives one switching threshold per level
    # (LOD0 drawn from 1.0 down to the first value, ..., nothing below the last). In a client
    # without the extension "the highest LOD level will be loaded and all lower LODs will be
    # ignored": the spec does not say where the lower nodes live, but that holds only if they are
    # in no scene, so the scene holds node 0 alone; and the extension is used, never required.
    if not levels:
        raise ValueError("`levels`: expected at least one level of detail, found none")
    coverage = [float(level.coverage) for level in levels]
    for i, level in enumerate(levels):
        if not (math.isfinite(coverage[i]) and 0.0 <= coverage[i]):
            raise ValueError(f"`levels[{i}].coverage`: expected a screen fraction >= 0, found {level.coverage}")
        if i > 0 and not coverage[i] < coverage[i - 1]:
            raise ValueError(
                f"`levels[{i}].coverage`: expected less than level {i - 1}'s {coverage[i - 1]} "
                f"(levels go finest first), found {coverage[i]}"
            )
        if "normal" not in level.textures:
            raise ValueError(f"`levels[{i}].textures`: expected a 'normal' PNG, found {sorted(level.textures)}")
        if level.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"`levels[{i}].alpha_mode`: expected one of {ALPHA_MODES}, found {level.alpha_mode!r}")
    document = _Document()
    nodes: list[dict[str, object]] = []
    for i, level in enumerate(levels):
        label = f"{name}{i}"
        mesh_index = document.mesh(level.mesh, level.tangents, name=label, material=i)
        document.material(
            level.textures,
            name=f"{label}_baked",
            image_prefix=f"{label}_",
            alpha_mode=level.alpha_mode,
            alpha_cutoff=level.alpha_cutoff,
            double_sided=level.double_sided,
        )
        nodes.append({"mesh": mesh_index, "name": label})
    if len(levels) > 1:
        nodes[0]["extensions"] = {LOD_EXTENSION: {"ids": list(range(1, len(levels)))}}
    nodes[0]["extras"] = {"MSFT_screencoverage": coverage}
    document.write(path, nodes, extensions_used=[LOD_EXTENSION] if len(levels) > 1 else [])
