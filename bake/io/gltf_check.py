"""A .glb or .gltf file's structure checked before trimesh reads it.

Input: the path of a binary (.glb) or JSON (.gltf) glTF 2.0 file. Output: nothing, or a
`MeshError` whose one-line message starts with the path and names the element in glTF's own
terms: `accessors[3] (POSITION of meshes[0].primitives[1]) needs 60 bytes at offset 24 of
bufferViews[1], which has 48`.

trimesh answers a broken file in its own terms (`cannot reshape array of size 12 into shape
(5,3)`, `list index out of range`, a bare AssertionError). The check follows what
`trimesh.load(path, process=False)` reads (trimesh.exchange.gltf): every buffer, bufferView,
accessor, mesh, material, texture and image, whether a scene uses it or not, and the nodes
and scenes; so once it passes, trimesh fails only for reasons not foreseen here. Vertex data
is not decoded; only index data is read, to find its largest value.

What bake refuses although glTF allows it: primitive modes other than triangles, sparse or
bufferless accessors for POSITION, NORMAL, TEXCOORD_0 and indices, non-float texture
coordinates, every extension in `extensionsRequired`, KHR_draco_mesh_compression anywhere,
a camera on a node with a mesh or children (trimesh leaves camera nodes out of its scene), a
buffer URI that trimesh would open under another name than its percent-decoded one, and an
image URI that names no file (bake reads no images yet, but a texture reader will).

Source: the glTF 2.0 specification (Khronos), sections "Binary Data Storage", "Geometry",
"Uniform Resource Identifiers" and "GLB File Format Specification".
"""

import base64
import binascii
import json
import math
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np
from numpy.typing import NDArray

from bake.errors import MeshError
from bake.io.files import one_line

__all__ = ["check_gltf", "material_extras", "primitive_attributes", "PrimitiveAttributes"]

GLB_MAGIC = b"glTF"
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
# componentType: (name, bytes per component)
COMPONENTS = {
    5120: ("BYTE", 1),
    5121: ("UNSIGNED_BYTE", 1),
    5122: ("SHORT", 2),
    5123: ("UNSIGNED_SHORT", 2),
    5125: ("UNSIGNED_INT", 4),
    5126: ("FLOAT", 4),
}
# type: (rows, columns)
TYPES = {
    "SCALAR": (1, 1),
    "VEC2": (2, 1),
    "VEC3": (3, 1),
    "VEC4": (4, 1),
    "MAT2": (2, 2),
    "MAT3": (3, 3),
    "MAT4": (4, 4),
}
INDEX_DTYPES = {5121: "<u1", 5123: "<u2", 5125: "<u4"}
FLOAT = 5126
UNSIGNED_BYTE, UNSIGNED_SHORT = 5121, 5123
TRIANGLES = 4
MODES = {
    0: "points",
    1: "lines",
    2: "line loop",
    3: "line strip",
    4: "triangles",
    5: "triangle strip",
    6: "triangle fan",
}
DRACO = "KHR_draco_mesh_compression"
# trimesh allocates an accessor without a bufferView as count zeros; more zeros than the file's
# buffers hold (or than this, for a file with small buffers) is a count no real file needs.
ZERO_FILL_BYTES = 1 << 26
# A URI scheme (RFC 3986, 3.1); a Windows drive letter ("C:") reads as one too.
_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:")


def check_gltf(path: Path) -> Any:
    """Refuse a .glb or .gltf file that trimesh would misread, fail on, or read outside its folder for.

    Checks the GLB container (magic, version, total and chunk lengths, JSON then BIN), the JSON
    (UTF-8, an object, `asset.version` 2.x), every index reference (an integer in range),
    buffer, bufferView and accessor sizes against the bytes available, triangle primitives and
    their index values, node trees (one parent each, no cycles), buffer and image URIs (a
    base64 `data:` URI, or an existing file inside the file's own folder) and extensions.

    Returns the checked document, for `material_extras` and `primitive_attributes` to read
    without checking it again.

    Raises
    ------
    MeshError
        One line: the path, then the element (`buffers[0].uri`, `meshes[0].primitives[1]`) and
        what is wrong with it.
    """
    path = Path(path)
    try:
        return _check(path)
    except _Invalid as exc:
        raise MeshError(f"{path}: {exc}") from None


# glTF's texture references by bake's slot (bake.material.TEXTURE_SLOTS): (in pbrMetallicRoughness, key).
_TEXTURE_KEYS = {
    "base_color": (True, "baseColorTexture"),
    "metallic_roughness": (True, "metallicRoughnessTexture"),
    "occlusion": (False, "occlusionTexture"),
    "emissive": (False, "emissiveTexture"),
    "normal": (False, "normalTexture"),
}


def material_extras(path: Path, checked: Any = None) -> tuple[dict[str, dict[str, float]], dict[str, str]]:
    """What a checked glTF's materials say that trimesh does not keep, and what bake cannot read.

    Returns (by material name, `normal_scale` and `occlusion_strength` where the file sets them;
    by texture slot, why a bake of it is refused, never silently wrong: a texture on another UV
    set than the first, KHR_texture_transform, or two
    materials of one name that differ in scale or strength)."""
    tree = (checked if checked is not None else check_gltf(path)).tree
    extras: dict[str, dict[str, float]] = {}
    unread: dict[str, str] = {}
    for i, material in enumerate(tree.get("materials", [])):
        for slot, (pbr, key) in _TEXTURE_KEYS.items():
            texture = ((material.get("pbrMetallicRoughness") or {}) if pbr else material).get(key)
            if not isinstance(texture, dict):
                continue
            if texture.get("texCoord", 0) != 0:
                unread.setdefault(
                    slot, f"materials[{i}].{key} uses TEXCOORD_{texture['texCoord']}; only TEXCOORD_0 is read"
                )
            if "KHR_texture_transform" in (texture.get("extensions") or {}):
                unread.setdefault(slot, f"materials[{i}].{key} uses KHR_texture_transform, which is not supported")
        own = {}
        normal, occlusion = material.get("normalTexture"), material.get("occlusionTexture")
        if isinstance(normal, dict) and "scale" in normal:
            own["normal_scale"] = float(normal["scale"])
        if isinstance(occlusion, dict) and "strength" in occlusion:
            own["occlusion_strength"] = float(occlusion["strength"])
        name = str(material.get("name") or "material")  # trimesh's name for an unnamed one
        if name in extras and extras[name] != own:
            for slot, field in (("normal", "normal_scale"), ("occlusion", "occlusion_strength")):
                if extras[name].get(field) != own.get(field):
                    unread.setdefault(
                        slot, f"materials[{i}] shares the name {name!r} with another of a different {field}"
                    )
        extras[name] = own
    return extras, unread


@dataclass(frozen=True, slots=True)
class PrimitiveAttributes:
    """What bake reads itself of one triangle primitive, beside trimesh: matched to trimesh's
    meshes by their positions (trimesh keeps each primitive's vertices as the file has them)."""

    positions: NDArray[np.float32]  # (N, 3) POSITION as stored
    tangents: NDArray[np.float64] | None  # (N, 4) TANGENT
    colors: NDArray[np.float64] | None  # (N, 4) COLOR_0, linear RGBA (alpha 1 for VEC3)


def primitive_attributes(path: Path, checked: Any = None) -> list[PrimitiveAttributes]:
    """TANGENT and COLOR_0 of every primitive of a glTF that has either; `checked`: what
    check_gltf returned for it (else it is checked here)."""
    checker = checked if checked is not None else check_gltf(path)
    try:
        out = []
        for mesh in checker.tree.get("meshes", []):
            for primitive in mesh.get("primitives", []):
                attributes = primitive["attributes"]
                if "TANGENT" not in attributes and "COLOR_0" not in attributes:
                    continue
                tangents = checker.values(attributes["TANGENT"]) if "TANGENT" in attributes else None
                colors = None
                if "COLOR_0" in attributes:
                    colors = np.ones((checker.accessors[attributes["COLOR_0"]].count, 4))
                    value = checker.values(attributes["COLOR_0"])
                    colors[:, : value.shape[1]] = value
                positions = checker.values(attributes["POSITION"]).astype(np.float32)
                out.append(PrimitiveAttributes(positions, tangents, colors))
    except _Invalid as exc:
        raise MeshError(f"{path}: {exc}") from None
    return out


class _Invalid(Exception):
    """A defect, worded without the file's path (check_gltf puts it in front)."""


@dataclass(frozen=True, slots=True)
class _View:
    buffer: int
    offset: int  # byteOffset in the buffer
    length: int
    stride: int | None


@dataclass(frozen=True, slots=True)
class _Accessor:
    index: int
    component: int
    type: str
    count: int
    view: int | None
    offset: int  # byteOffset in the bufferView
    size: int  # bytes per element, matrix column padding included
    sparse: bool


def _check(path: Path) -> "_Checker":
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        raise _Invalid(f"not a .glb or .gltf file (suffix {path.suffix!r})")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _Invalid(f"cannot read the file: {one_line(exc)}") from None
    if suffix == ".glb":
        text, binary = _glb_chunks(data)
        tree = _parse_json(text, "the JSON chunk")
    else:
        binary = None
        tree = _parse_json(data, "the file")
    checker = _Checker(path, tree, binary, glb=suffix == ".glb")
    checker.check()
    return checker


def _chunk_name(kind: int) -> str:
    return {CHUNK_JSON: "JSON", CHUNK_BIN: "BIN"}.get(kind, f"type 0x{kind:08x}")


def _glb_chunks(data: bytes) -> tuple[bytes, bytes | None]:
    """The JSON chunk and the BIN chunk (or None) of a GLB file, its container checked."""
    if len(data) < 12:
        raise _Invalid(f"{len(data)} bytes is too short for a GLB header (12 bytes)")
    magic, version, length = struct.unpack_from("<4sII", data)
    if magic != GLB_MAGIC:
        hint = " (it reads as JSON: a .gltf named .glb?)" if data.lstrip()[:1] == b"{" else ""
        raise _Invalid(f"GLB magic is {magic!r}, expected {GLB_MAGIC!r}{hint}")
    if version != 2:
        raise _Invalid(f"GLB version is {version}, expected 2")
    if length != len(data):
        raise _Invalid(f"GLB header gives a length of {length} bytes, but the file has {len(data)}")
    chunks: list[tuple[int, bytes]] = []
    offset = 12
    while offset < len(data):
        i = len(chunks)
        if offset + 8 > len(data):
            raise _Invalid(f"GLB chunk {i} header at byte {offset} runs past the end of the file ({len(data)} bytes)")
        size, kind = struct.unpack_from("<II", data, offset)
        name = _chunk_name(kind)
        if offset + 8 + size > len(data):
            raise _Invalid(
                f"GLB chunk {i} ({name}) gives {size} bytes at byte {offset + 8}, "
                f"past the end of the file ({len(data)} bytes)"
            )
        # Every chunk starts and ends on a 4-byte boundary (JSON padded with spaces, BIN with zeros).
        if size % 4:
            raise _Invalid(f"GLB chunk {i} ({name}) length {size} is not a multiple of 4")
        if i == 0 and kind != CHUNK_JSON:
            raise _Invalid(f"GLB chunk 0 is {name}, but the first chunk must be JSON")
        if i > 0 and kind == CHUNK_JSON:
            raise _Invalid(f"GLB chunk {i} is a second JSON chunk")
        # trimesh takes the chunk after JSON for buffers[0]: a BIN chunk anywhere else, or a
        # second one, would shift the buffers it reads.
        if i > 1 and kind == CHUNK_BIN:
            raise _Invalid(f"GLB chunk {i} is BIN, but the BIN chunk must be chunk 1, right after the JSON")
        chunks.append((kind, data[offset + 8 : offset + 8 + size]))
        offset += 8 + size
    if not chunks:
        raise _Invalid("GLB has no JSON chunk")
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return chunks[0][1], binary


def _parse_json(raw: bytes, where: str) -> dict[str, Any]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _Invalid(f"{where} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        tree = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise _Invalid(f"{where} is not valid JSON: {one_line(exc)}") from None
    if not isinstance(tree, dict):
        kind = {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(type(tree), "a number")
        raise _Invalid(f"{where} holds {kind}, not a JSON object")
    return tree


# Typed reads of the JSON: each names the element in glTF's terms when it refuses.


def _show(value: object) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _show_uri(uri: str) -> str:
    return repr(uri) if len(uri) <= 200 else repr(uri[:197] + "...")


def _is_int(value: object) -> bool:
    return type(value) is int  # JSON true and false are no indices or counts


def _is_number(value: object) -> bool:
    return type(value) in (int, float) and math.isfinite(value)  # type: ignore[arg-type]


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _array(owner: dict[str, Any], key: str, where: str) -> list[Any]:
    value = owner.get(key, [])
    if not isinstance(value, list):
        raise _Invalid(f"{_join(where, key)} is {_show(value)}, not an array")
    return value


def _objects(owner: dict[str, Any], key: str, where: str) -> list[dict[str, Any]]:
    items = _array(owner, key, where)
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise _Invalid(f"{_join(where, key)}[{i}] is {_show(item)}, not an object")
    return items


def _object(owner: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = owner.get(key, {})
    if not isinstance(value, dict):
        raise _Invalid(f"{_join(where, key)} is {_show(value)}, not an object")
    return value


def _reference(value: object, name: str, target: str, count: int) -> int:
    if not (isinstance(value, int) and _is_int(value)):
        raise _Invalid(f"{name} is {_show(value)}, not an index into {target}")
    if not 0 <= value < count:
        raise _Invalid(f"{name} refers to {target}[{value}], the file has {count}")
    return value


def _index(owner: dict[str, Any], key: str, where: str, target: str, count: int, note: str = "") -> int | None:
    if key not in owner:
        return None
    return _reference(owner[key], f"{_join(where, key)}{note}", target, count)


def _integer(
    owner: dict[str, Any], key: str, where: str, *, minimum: int, default: int | None = None, note: str = ""
) -> int:
    if key not in owner and default is None:
        raise _Invalid(f"{where}{note} has no {key}")
    value = owner.get(key, default)
    if not (isinstance(value, int) and _is_int(value) and value >= minimum):
        raise _Invalid(f"{_join(where, key)}{note} is {_show(value)}, expected an integer >= {minimum}")
    return value


def _numbers(owner: dict[str, Any], key: str, where: str, length: int, *, minimum: float = -math.inf) -> None:
    """An optional array of `length` finite numbers, none below `minimum`."""
    if key not in owner:
        return
    value = owner[key]
    if not (isinstance(value, list) and len(value) == length and all(_is_number(x) and x >= minimum for x in value)):
        bound = "" if minimum == -math.inf else f" >= {minimum:g}"
        raise _Invalid(f"{_join(where, key)} is {_show(value)}, expected {length} finite numbers{bound}")


def _number(owner: dict[str, Any], key: str, where: str, *, positive: bool = False) -> None:
    if key in owner and not (_is_number(owner[key]) and (owner[key] > 0 or not positive)):
        raise _Invalid(
            f"{_join(where, key)} is {_show(owner[key])}, expected a finite number{' > 0' if positive else ''}"
        )


def _string(owner: dict[str, Any], key: str, where: str) -> None:
    if key in owner and not isinstance(owner[key], str):
        raise _Invalid(f"{_join(where, key)} is {_show(owner[key])}, not a string")


def _element_size(component: int, kind: str) -> int:
    rows, columns = TYPES[kind]
    size = COMPONENTS[component][1]
    if columns == 1:
        return rows * size
    return columns * (-(-rows * size // 4) * 4)  # each matrix column starts on a 4-byte boundary


class _Checker:
    """One pass over a parsed glTF document: its buffers' bytes, then what refers to them."""

    def __init__(self, path: Path, tree: dict[str, Any], binary: bytes | None, *, glb: bool) -> None:
        self.tree = tree
        self.binary = binary
        self.glb = glb
        # As trimesh's resolver sees it: the folder of the absolute path, symbolic links resolved.
        self.folder = Path(os.path.abspath(path)).parent.resolve()
        self.buffer_lengths: list[int] = []
        self.buffer_data: list[bytes | Path] = []
        self.views: list[_View] = []
        self.accessor_objects: list[dict[str, Any]] = []
        self.accessors: dict[int, _Accessor] = {}
        self.index_max: dict[int, int] = {}

    def check(self) -> None:
        self._asset()
        self._extensions()
        self._buffers()
        self._buffer_views()
        self.accessor_objects = _objects(self.tree, "accessors", "")
        if "bufferViews" in self.tree and "accessors" not in self.tree:
            raise _Invalid("the file has bufferViews but no accessors (trimesh reads them together)")
        self._meshes()
        for i in range(len(self.accessor_objects)):
            self._accessor(i, "")
        parents = self._nodes()
        self._scenes(parents)
        self._cameras()
        self._materials()
        self._textures()
        self._images()

    def _asset(self) -> None:
        if "asset" not in self.tree:
            raise _Invalid("has no asset (asset.version says which glTF the file is)")
        asset = _object(self.tree, "asset", "")
        version = asset.get("version")
        if not isinstance(version, str):
            raise _Invalid(f'asset.version is {_show(version)}, expected a string such as "2.0"')
        if not re.fullmatch(r"2\.[0-9]+", version):
            raise _Invalid(f"asset.version is {version!r}, expected 2.x (glTF 2)")
        minimum = asset.get("minVersion", "2.0")
        if minimum != "2.0":
            raise _Invalid(f"asset.minVersion is {_show(minimum)}: the file needs a reader of a later glTF than 2.0")

    def _extensions(self) -> None:
        required = _array(self.tree, "extensionsRequired", "")
        if required:
            names = ", ".join(str(name) for name in required)
            plural = "s" if len(required) > 1 else ""
            raise _Invalid(
                f"requires the glTF extension{plural} {names} (extensionsRequired), which bake does not read"
            )
        if DRACO in _array(self.tree, "extensionsUsed", ""):
            raise _Invalid(f"uses {DRACO} (extensionsUsed): Draco-compressed meshes are not supported")

    # Binary data: what each buffer holds, then the views into it.

    def _buffers(self) -> None:
        for i, buffer in enumerate(_objects(self.tree, "buffers", "")):
            where = f"buffers[{i}]"
            length = _integer(buffer, "byteLength", where, minimum=1)
            data: bytes | Path
            if "uri" not in buffer:
                if not self.glb:
                    raise _Invalid(f"{where} has no uri (a .gltf keeps its buffers in files or data: URIs)")
                if i > 0:
                    raise _Invalid(f"{where} has no uri (only buffers[0] of a .glb may be its BIN chunk)")
                if self.binary is None:
                    raise _Invalid(f"{where} has no uri, so it is the GLB's BIN chunk, but the file has none")
                data, available, holder = self.binary, len(self.binary), "the BIN chunk holds"
            else:
                uri = buffer["uri"]
                if isinstance(uri, str) and uri[:5].lower() == "data:":
                    data = self._data_uri(uri, f"{where}.uri", decode=True)
                    available, holder = len(data), "its data: URI decodes to"
                else:
                    data = self._local_file(uri, f"{where}.uri", as_written=True)
                    available, holder = data.stat().st_size, f"{_show_uri(uri)} holds"
            if length > available:
                raise _Invalid(f"{where}.byteLength is {length}, but {holder} {available} bytes")
            self.buffer_lengths.append(length)
            self.buffer_data.append(data)

    def _buffer_views(self) -> None:
        for i, view in enumerate(_objects(self.tree, "bufferViews", "")):
            where = f"bufferViews[{i}]"
            if "buffer" not in view:
                raise _Invalid(f"{where} has no buffer")
            buffer = _reference(view["buffer"], f"{where}.buffer", "buffers", len(self.buffer_lengths))
            offset = _integer(view, "byteOffset", where, minimum=0, default=0)
            length = _integer(view, "byteLength", where, minimum=1)
            stride = view.get("byteStride")
            if stride is not None and not (_is_int(stride) and 4 <= stride <= 252 and stride % 4 == 0):
                raise _Invalid(f"{where}.byteStride is {_show(stride)}, expected a multiple of 4 from 4 to 252")
            if offset + length > self.buffer_lengths[buffer]:
                raise _Invalid(
                    f"{where} needs {length} bytes at offset {offset} of buffers[{buffer}], "
                    f"which has {self.buffer_lengths[buffer]}"
                )
            self.views.append(_View(buffer, offset, length, stride))

    def _accessor(self, index: int, role: str) -> _Accessor:
        """accessors[index], its sizes checked once; `role` names its first use in messages."""
        if index in self.accessors:
            return self.accessors[index]
        a = self.accessor_objects[index]
        where = f"accessors[{index}]"
        note = f" ({role})" if role else ""
        component = a.get("componentType")
        if not _is_int(component) or component not in COMPONENTS:
            raise _Invalid(
                f"{where}.componentType{note} is {_show(component)}, expected one of "
                + ", ".join(f"{code} ({name})" for code, (name, _) in COMPONENTS.items())
            )
        kind = a.get("type")
        if not isinstance(kind, str) or kind not in TYPES:
            raise _Invalid(f"{where}.type{note} is {_show(kind)}, expected one of {', '.join(TYPES)}")
        count = _integer(a, "count", where, minimum=1, note=note)
        view = _index(a, "bufferView", where, "bufferViews", len(self.views), note)
        offset = _integer(a, "byteOffset", where, minimum=0, default=0, note=note)
        size = _element_size(component, kind)
        if view is not None:
            v = self.views[view]
            if v.stride is not None and v.stride < size:
                raise _Invalid(
                    f"{where}{note} has {size}-byte elements, but bufferViews[{view}].byteStride is {v.stride}"
                )
            need = (v.stride or size) * (count - 1) + size
            if offset + need > v.length:
                raise _Invalid(
                    f"{where}{note} needs {need} bytes at offset {offset} of bufferViews[{view}], which has {v.length}"
                )
        elif count * size > max(sum(self.buffer_lengths), ZERO_FILL_BYTES):
            raise _Invalid(
                f"{where}{note} has no bufferView and count {count}: {count * size} bytes of zeros, "
                "more than the file's buffers hold"
            )
        accessor = _Accessor(index, component, kind, count, view, offset, size, "sparse" in a)
        self.accessors[index] = accessor
        return accessor

    # Meshes: the accessors bake reads, by what it reads them as.

    def _meshes(self) -> None:
        materials = len(_array(self.tree, "materials", ""))
        for m, mesh in enumerate(_objects(self.tree, "meshes", "")):
            where = f"meshes[{m}]"
            _string(mesh, "name", where)
            primitives = _objects(mesh, "primitives", where)
            if not primitives:
                raise _Invalid(f"{where} has no primitives")
            for p, primitive in enumerate(primitives):
                self._primitive(primitive, f"{where}.primitives[{p}]", materials)

    def _primitive(self, primitive: dict[str, Any], where: str, materials: int) -> None:
        if DRACO in _object(primitive, "extensions", where):
            raise _Invalid(f"{where}.extensions.{DRACO}: Draco-compressed meshes are not supported")
        mode = primitive.get("mode", TRIANGLES)
        if not _is_int(mode) or mode not in MODES:
            raise _Invalid(f"{where}: mode {_show(mode)} is not a glTF primitive mode")
        if mode != TRIANGLES:
            raise _Invalid(f"{where}: mode {mode} ({MODES[mode]}) is not a triangle mesh")
        if "attributes" not in primitive:
            raise _Invalid(f"{where} has no attributes")
        attributes = _object(primitive, "attributes", where)
        count = len(self.accessor_objects)
        # trimesh looks up COLOR_0 and every `_CUSTOM` attribute too: all must be in range.
        for key, value in attributes.items():
            _reference(value, f"{where}.attributes.{key}", "accessors", count)
        if "POSITION" not in attributes:
            raise _Invalid(f"{where}.attributes has no POSITION")
        position = self._accessor(attributes["POSITION"], f"POSITION of {where}")
        self._expect(position, f"POSITION of {where}", "VEC3")
        for key, kind in (("NORMAL", "VEC3"), ("TEXCOORD_0", "VEC2")):
            if key in attributes:
                role = f"{key} of {where}"
                accessor = self._accessor(attributes[key], role)
                self._expect(accessor, role, kind)
                if accessor.count != position.count:
                    raise _Invalid(
                        f"accessors[{accessor.index}] ({role}) has count {accessor.count}, "
                        f"but POSITION (accessors[{position.index}]) has {position.count}"
                    )
        for key, kinds, components in (
            ("TANGENT", ("VEC4",), (FLOAT,)),
            ("COLOR_0", ("VEC3", "VEC4"), (FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT)),
        ):
            if key in attributes:
                self._vertex_attribute(attributes[key], f"{key} of {where}", kinds, components, position)
        indices = _index(primitive, "indices", where, "accessors", count)
        if indices is None:
            if position.count % 3:
                raise _Invalid(f"{where} has no indices and {position.count} vertices, not a multiple of 3")
        else:
            self._indices(self._accessor(indices, f"indices of {where}"), f"indices of {where}", position)
        _index(primitive, "material", where, "materials", materials)

    def _vertex_attribute(
        self, index: int, role: str, kinds: tuple[str, ...], components: tuple[int, ...], position: _Accessor
    ) -> None:
        """An attribute bake reads itself (TANGENT, COLOR_0): one of `kinds` of `components`, a
        value per vertex, dense."""
        accessor = self._accessor(index, role)
        where = f"accessors[{accessor.index}] ({role})"
        if accessor.sparse or accessor.view is None:
            raise _Invalid(f"{where} is sparse or has no bufferView, which is not supported")
        if accessor.type not in kinds or accessor.component not in components:
            found = f"{accessor.type} of {COMPONENTS[accessor.component][0]}"
            expected = " or ".join(kinds) + " of " + " or ".join(COMPONENTS[c][0] for c in components)
            raise _Invalid(f"{where} is {found}, expected {expected}")
        if accessor.component != FLOAT and not self.accessor_objects[index].get("normalized"):
            raise _Invalid(f"{where} holds integers but is not normalized, as glTF requires for colours")
        if accessor.count != position.count:
            raise _Invalid(
                f"{where} has count {accessor.count}, but POSITION (accessors[{position.index}]) has {position.count}"
            )

    def values(self, index: int) -> NDArray[np.float64]:
        """(count, components) an accessor's values as floats (normalized integers scaled to [0, 1])."""
        accessor = self._accessor(index, "")
        assert accessor.view is not None
        view = self.views[accessor.view]
        name, width = COMPONENTS[accessor.component]
        columns = TYPES[accessor.type][0]
        stride = view.stride or accessor.size
        raw = self._read(view.buffer, view.offset + accessor.offset, stride * (accessor.count - 1) + accessor.size)
        dtype = {FLOAT: "<f4", UNSIGNED_BYTE: "<u1", UNSIGNED_SHORT: "<u2"}[accessor.component]
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(raw, np.uint8), shape=(accessor.count, accessor.size), strides=(stride, 1)
        )
        values = np.ascontiguousarray(rows).view(dtype)[:, :columns].astype(np.float64)
        if accessor.component != FLOAT:
            values /= float(np.iinfo(dtype).max)
        return values

    def _expect(self, accessor: _Accessor, role: str, kind: str) -> None:
        where = f"accessors[{accessor.index}] ({role})"
        if accessor.sparse:
            raise _Invalid(f"{where} is sparse: sparse accessors are not supported")
        if accessor.view is None:
            raise _Invalid(f"{where} has no bufferView (its values would all be zero)")
        if accessor.type != kind or accessor.component != FLOAT:
            found = f"{accessor.type} of {COMPONENTS[accessor.component][0]}"
            raise _Invalid(f"{where} is {found}, expected {kind} of FLOAT")

    def _indices(self, accessor: _Accessor, role: str, position: _Accessor) -> None:
        where = f"accessors[{accessor.index}] ({role})"
        if accessor.sparse:
            raise _Invalid(f"{where} is sparse: sparse accessors are not supported")
        if accessor.view is None:
            raise _Invalid(f"{where} has no bufferView (its values would all be zero)")
        if accessor.type != "SCALAR" or accessor.component not in INDEX_DTYPES:
            found = f"{accessor.type} of {COMPONENTS[accessor.component][0]}"
            raise _Invalid(f"{where} is {found}, expected SCALAR of UNSIGNED_BYTE, UNSIGNED_SHORT or UNSIGNED_INT")
        if self.views[accessor.view].stride is not None:
            raise _Invalid(
                f"{where}: index data must be tightly packed, but bufferViews[{accessor.view}] has a byteStride"
            )
        if accessor.count % 3:
            raise _Invalid(f"{where} has count {accessor.count}, not a multiple of 3 (triangles)")
        largest = self._largest_index(accessor)
        if largest >= position.count:
            raise _Invalid(
                f"{where} uses vertex {largest}, "
                f"but POSITION (accessors[{position.index}]) has {position.count} vertices"
            )

    def _largest_index(self, accessor: _Accessor) -> int:
        if accessor.index not in self.index_max:
            assert accessor.view is not None
            view = self.views[accessor.view]
            raw = self._read(view.buffer, view.offset + accessor.offset, accessor.count * accessor.size)
            values = np.frombuffer(raw, dtype=INDEX_DTYPES[accessor.component])
            self.index_max[accessor.index] = int(values.max())
        return self.index_max[accessor.index]

    def _read(self, buffer: int, offset: int, length: int) -> bytes:
        data = self.buffer_data[buffer]
        if isinstance(data, bytes):
            raw = data[offset : offset + length]
        else:
            try:
                with open(data, "rb") as f:
                    f.seek(offset)
                    raw = f.read(length)
            except OSError as exc:
                raise _Invalid(f"buffers[{buffer}].uri cannot be read: {one_line(exc)}") from None
        if len(raw) != length:  # the file shrank since its size was checked
            raise _Invalid(f"buffers[{buffer}] has {len(raw)} bytes at offset {offset}, expected {length}")
        return raw

    # The node trees and the scenes that list their roots.

    def _nodes(self) -> list[int | None]:
        """Each node's parent (None for a root), the trees checked."""
        nodes = _objects(self.tree, "nodes", "")
        meshes = len(_array(self.tree, "meshes", ""))
        cameras = len(_array(self.tree, "cameras", ""))
        parents: list[int | None] = [None] * len(nodes)
        for i, node in enumerate(nodes):
            where = f"nodes[{i}]"
            _string(node, "name", where)
            _index(node, "mesh", where, "meshes", meshes)
            # trimesh leaves a camera's node out of its scene graph: a mesh on it would be lost and
            # its children cut off from the scene (their transforms then fail to resolve).
            if _index(node, "camera", where, "cameras", cameras) is not None:
                for key, what in (("mesh", "a mesh"), ("children", "children")):
                    if node.get(key) not in (None, []):
                        raise _Invalid(
                            f"{where} holds a camera and {what}: trimesh leaves camera nodes out of the scene"
                        )
            _numbers(node, "matrix", where, 16)
            _numbers(node, "translation", where, 3)
            _numbers(node, "rotation", where, 4)
            _numbers(node, "scale", where, 3)
            for k, value in enumerate(_array(node, "children", where)):
                child = _reference(value, f"{where}.children[{k}]", "nodes", len(nodes))
                if child == i:
                    raise _Invalid(f"{where}.children lists nodes[{i}] itself")
                parent = parents[child]
                if parent == i:
                    raise _Invalid(f"{where}.children lists nodes[{child}] twice")
                if parent is not None:
                    raise _Invalid(
                        f"nodes[{child}] has two parents, nodes[{parent}] and nodes[{i}] (a node tree is a tree)"
                    )
                parents[child] = i
        # With one parent each, a node whose chain of parents never reaches a root lies on a cycle.
        done = [False] * len(nodes)
        for start in range(len(nodes)):
            chain: list[int] = []
            on_chain: set[int] = set()
            j: int | None = start
            while j is not None and not done[j]:
                if j in on_chain:
                    cycle = chain[chain.index(j) :][::-1]  # parent first
                    path = " -> ".join(f"nodes[{n}]" for n in [*cycle, cycle[0]])
                    raise _Invalid(f"nodes[{cycle[0]}].children makes a cycle: {path}")
                chain.append(j)
                on_chain.add(j)
                j = parents[j]
            for n in chain:
                done[n] = True
        return parents

    def _scenes(self, parents: list[int | None]) -> None:
        scenes = _objects(self.tree, "scenes", "")
        if "scenes" in self.tree and not scenes:
            raise _Invalid("scenes is empty")
        if "scene" in self.tree:
            _reference(self.tree["scene"], "scene", "scenes", len(scenes))
        for s, scene in enumerate(scenes):
            where = f"scenes[{s}]"
            _string(scene, "name", where)
            listed: set[int] = set()
            for k, value in enumerate(_array(scene, "nodes", where)):
                root = _reference(value, f"{where}.nodes[{k}]", "nodes", len(parents))
                if root in listed:
                    raise _Invalid(f"{where}.nodes lists nodes[{root}] twice")
                if parents[root] is not None:
                    raise _Invalid(
                        f"{where}.nodes lists nodes[{root}], which is a child of nodes[{parents[root]}] "
                        "(a scene lists root nodes only)"
                    )
                listed.add(root)

    def _cameras(self) -> None:
        for i, camera in enumerate(_objects(self.tree, "cameras", "")):
            where = f"cameras[{i}]"
            _string(camera, "name", where)
            if "perspective" in camera:
                perspective = _object(camera, "perspective", where)
                for key in ("yfov", "znear", "aspectRatio"):
                    _number(perspective, key, f"{where}.perspective", positive=True)

    # Materials, textures and images: trimesh parses them all, bake reads none yet.

    def _materials(self) -> None:
        textures = len(_array(self.tree, "textures", ""))
        for i, material in enumerate(_objects(self.tree, "materials", "")):
            where = f"materials[{i}]"
            _string(material, "name", where)
            _object(material, "extensions", where)
            pbr = _object(material, "pbrMetallicRoughness", where)
            inner = f"{where}.pbrMetallicRoughness"
            _numbers(pbr, "baseColorFactor", inner, 4)
            _number(pbr, "metallicFactor", inner)
            _number(pbr, "roughnessFactor", inner)
            _numbers(material, "emissiveFactor", where, 3, minimum=0.0)
            _number(material, "alphaCutoff", where)
            mode = material.get("alphaMode", "OPAQUE")
            if mode not in ("OPAQUE", "MASK", "BLEND"):
                raise _Invalid(f"{where}.alphaMode is {_show(mode)}, expected OPAQUE, MASK or BLEND")
            if not isinstance(material.get("doubleSided", False), bool):
                raise _Invalid(f"{where}.doubleSided is {_show(material['doubleSided'])}, expected true or false")
            for owner, at, keys in (
                (pbr, inner, ("baseColorTexture", "metallicRoughnessTexture")),
                (material, where, ("normalTexture", "occlusionTexture", "emissiveTexture")),
            ):
                for key in keys:
                    if key in owner:
                        info = _object(owner, key, at)
                        if "index" not in info:
                            raise _Invalid(f"{_join(at, key)} has no index")
                        _index(info, "index", _join(at, key), "textures", textures)

    def _textures(self) -> None:
        images = len(_array(self.tree, "images", ""))
        samplers = len(_objects(self.tree, "samplers", ""))
        for i, texture in enumerate(_objects(self.tree, "textures", "")):
            where = f"textures[{i}]"
            _index(texture, "source", where, "images", images)
            _index(texture, "sampler", where, "samplers", samplers)

    def _images(self) -> None:
        for i, image in enumerate(_objects(self.tree, "images", "")):
            where = f"images[{i}]"
            _string(image, "mimeType", where)
            if "bufferView" in image:
                _index(image, "bufferView", where, "bufferViews", len(self.views))
            elif "uri" in image:
                uri = image["uri"]
                if isinstance(uri, str) and uri[:5].lower() == "data:":
                    self._data_uri(uri, f"{where}.uri", decode=False)
                else:
                    self._local_file(uri, f"{where}.uri", as_written=False)

    # URIs: base64 data, or a file inside the file's own folder.

    def _data_uri(self, uri: str, name: str, *, decode: bool) -> bytes:
        head, comma, payload = uri.partition(",")
        # trimesh decodes whatever follows the first "base64,": with no comma in the head,
        # that is this payload exactly when the head ends in ";base64".
        if not comma or not head.lower().endswith(";base64"):
            raise _Invalid(f"{name} is a data: URI without ;base64 (only base64 data is read)")
        if not decode:
            return b""
        try:
            return base64.b64decode(payload)  # as trimesh decodes it: characters outside base64 skipped
        except (binascii.Error, ValueError) as exc:
            raise _Invalid(f"{name} is a data: URI whose base64 does not decode: {one_line(exc)}") from None

    def _local_file(self, uri: object, name: str, *, as_written: bool) -> Path:
        """The file a relative URI names: inside the glTF file's folder and existing.

        trimesh opens a URI as written, not percent-decoded: a buffer's must name the same file
        (`as_written`), an image's (which trimesh skips when it cannot open it) must stay inside too.
        """
        if not isinstance(uri, str) or not uri.strip():
            raise _Invalid(f"{name} is {_show(uri)}, not a URI")
        shown = _show_uri(uri)
        if "base64," in uri:  # trimesh decodes anything after "base64," in any URI as base64
            raise _Invalid(f"{name} {shown} holds 'base64,' but is not a data: URI")
        scheme = _SCHEME.match(uri)
        if scheme:
            raise _Invalid(f"{name} {shown} is a {scheme.group(0)} URI, not a relative path inside the file's folder")
        try:
            decoded = unquote(uri, errors="strict")
        except UnicodeDecodeError:
            raise _Invalid(f"{name} {shown} percent-decodes to bytes that are not UTF-8") from None
        if "\0" in decoded:
            raise _Invalid(f"{name} {shown} holds a NUL character")
        if decoded.startswith(("/", "\\")):
            raise _Invalid(f"{name} {shown} is an absolute path, not a relative path inside the file's folder")
        lexical = Path(os.path.normpath(self.folder / decoded))
        target = (self.folder / decoded).resolve()
        if not target.is_relative_to(self.folder):
            through = " (through a symbolic link)" if lexical.is_relative_to(self.folder) else ""
            raise _Invalid(f"{name} {shown} points outside the file's folder{through}")
        if not target.exists():
            raise _Invalid(f"{name} {shown} does not exist")
        if not target.is_file():
            raise _Invalid(f"{name} {shown} is not a file")
        if not os.access(target, os.R_OK):
            raise _Invalid(f"{name} {shown} cannot be read (permission denied)")
        # trimesh opens the URI as written, spaces trimmed and not percent-decoded.
        literal = (self.folder / uri.strip()).resolve()
        if literal != target:
            if as_written:
                raise _Invalid(
                    f"{name} {shown} percent-decodes to {decoded!r}, but trimesh opens URIs as written: "
                    "name the file as the URI is written"
                )
            if not literal.is_relative_to(self.folder):
                raise _Invalid(f"{name} {shown} points outside the file's folder as written, not percent-decoded")
        return target
