"""Meshes in (by a table of readers, one per file suffix) and out (OBJ).

Loading keeps vertex and face order; plain OBJ files take a fast reader (obj.py) that gives what
trimesh gives, everything else goes through trimesh with processing off. glTF's flipped v is
converted by trimesh on load, so every Mesh here uses the OBJ convention (v = 1 is the top
image row). A new input format is one reader function and one row of READERS.
"""

import os
import re
import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from bake.errors import MeshError
from bake.io.files import cannot_read, one_line, write_lines
from bake.io.off import read_off
from bake.io.ply import read_ply
from bake.io.stl import read_stl
from bake.material import Material
from bake.mesh import Cleaning, Mesh, clean, validate

__all__ = ["READERS", "MESH_SUFFIXES", "load_mesh", "read_mesh", "load_clean", "as_read", "write_obj", "side_files"]

T = TypeVar("T")


def load_mesh(path: str | os.PathLike[str]) -> Mesh:
    """Read a triangle mesh without reordering anything, and validate it.

    Raises
    ------
    MeshError
        Unreadable or unsupported file, no faces, non-finite coordinates, bad indices.
    """
    return read_mesh(path)[0]


def read_mesh(path: str | os.PathLike[str]) -> tuple[Mesh, list[str]]:
    """`load_mesh`, with the reader's notes: what it merged (objects, glTF nodes) or ignored."""
    path = Path(path)
    if path.is_dir():
        raise MeshError(f"{path}: is a folder, not a mesh file")
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    read = READERS.get(path.suffix.lower())
    if read is None:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (expected one of {', '.join(MESH_SUFFIXES)})")
    mesh, notes = read(path)
    return validate(mesh, str(path)), notes


def side_files(path: Path, mesh: Mesh) -> list[Path]:
    """The files besides `path` that `mesh` was read from, relative to its folder: an OBJ's
    material libraries and their textures, a .gltf's buffers and images (a GLB, PLY, STL or OFF
    holds all it has)."""
    import json
    from urllib.parse import unquote

    found: set[Path] = set()
    for material in mesh.materials:
        found.update(t for t in material.textures.values() if isinstance(t, Path))
        if material.library is not None:
            found.add(material.library)
    if path.suffix.lower() == ".gltf":  # its JSON was checked whole when the mesh was read
        document = json.loads(path.read_text(encoding="utf-8"))
        for item in [*document.get("buffers", []), *document.get("images", [])]:
            uri = item.get("uri")
            if isinstance(uri, str) and uri[:5].lower() != "data:":
                found.add(path.parent / unquote(uri))
    root = path.parent.resolve()
    return sorted({Path(os.path.relpath(f.resolve(), root)) for f in found})


def load_clean(path: Path) -> tuple[Mesh, Cleaning]:
    """`load_mesh`, then degenerate and duplicate faces dropped (mesh.clean); a file with none
    left is refused. The reader's notes are the Cleaning's."""
    mesh, notes = read_mesh(path)
    mesh, cleaning = clean(mesh)
    if mesh.face_count == 0:
        raise MeshError(f"{path}: every face is degenerate or a duplicate")
    return mesh, replace(cleaning, notes=tuple(notes))


def as_read(path: Path, loaded: tuple[Mesh, Cleaning]) -> Mesh:
    """The mesh `load_mesh(path)` gives, from `load_clean(path)`'s answer: the cleaned mesh
    itself where cleaning dropped nothing (its arrays are the ones read), else the file read
    again. A chain or a search renders the dense mesh and bakes against it cleaned; reading
    it once keeps one copy of a large scan in memory, not two."""
    mesh, cleaning = loaded
    if cleaning.degenerate_faces or cleaning.duplicate_faces or cleaning.unreferenced_vertices:
        return load_mesh(path)
    return mesh


def _read_bytes(path: Path) -> bytes:
    return _reading(path, path.read_bytes)


def _reading(path: Path, read: Callable[[], T]) -> T:
    """read(), an OSError answered as a MeshError naming the file."""
    try:
        return read()
    except OSError as exc:
        raise cannot_read(path, exc) from None


# `o NAME`, `g NAME` and `mtllib FILE` lines: the regex is tried only on lines that start
# with o, g or m (found by the fast reader's first pass: 0.4 s for a 570 MB file, where the
# regex over all of it took 4.3 s).
_OBJ_NAMES = re.compile(rb"[ \t]*(o|g|mtllib)[ \t]+([^\r\n#]*)")


def _face_materials(named: list[bytes], after: list[int], faces: int) -> tuple[NDArray[np.int64], list[str]]:
    """Each face's `usemtl` (-1 before any) and the names in order of first use, from the
    survey's lines and the faces ahead of each: as the line reader reads them, without
    reading the file line by line for them (a 2M-face scan with a material library took 14.1 s
    and 2.1 GB that way, where the fast reader takes 0.7 s)."""
    names: dict[str, int] = {}
    starts, chosen = [0], [-1]
    for line, start in zip(named, after, strict=True):
        words = line.decode("utf-8", errors="replace").split("#", 1)[0].split()
        if words and words[0] == "usemtl":
            starts.append(start)
            chosen.append(names.setdefault(" ".join(words[1:]), len(names)))
    starts.append(faces)
    runs = [b - a for a, b in zip(starts[:-1], starts[1:], strict=True)]  # the faces each covers
    return np.repeat(np.array(chosen, np.int64), runs), list(names)


def _read_obj(path: Path) -> tuple[Mesh, list[str]]:
    """Plain OBJ files by the fast reader, their `usemtl` lines from its survey; any other by
    the line reader (obj.py). Libraries are read (bake.appearance: Kd, d, map_Kd) when they lie
    inside the file's folder; one outside it is never opened."""
    from bake.io.mtl import read_mtl
    from bake.io.obj import read_obj_lines, read_plain_obj, survey_obj

    # The file is read a run of lines at a time, never whole, unless the line reader needs it.
    survey = _reading(path, lambda: survey_obj(path, b"ogmu"))
    objects: dict[bytes, list[str]] = {b"o": [], b"g": [], b"mtllib": []}
    for line in survey.named:
        named = _OBJ_NAMES.match(line)
        if named is not None:
            key, value = named.groups()
            objects[key].append(value.decode("utf-8", errors="replace").strip() or "(unnamed)")
    notes: list[str] = []
    library: dict[str, Material] = {}
    for name in objects[b"mtllib"]:
        target = (path.parent / name).resolve()
        if not target.is_relative_to(path.parent.resolve()):
            notes.append(f"{path}: mtllib {name!r} lies outside the file's folder: not read")
        elif not target.is_file():
            notes.append(f"{path}: mtllib {name!r} not found: materials ignored")
        else:
            found, more = read_mtl(target, path.parent, f"{path}: mtllib {name!r}")
            library.update(found)
            notes.extend(more)
    plain = _reading(path, lambda: read_plain_obj(path, survey))
    face_material: NDArray[np.int64] | None = None
    material_names: list[str] = []
    if plain is None:
        lines = read_obj_lines(_read_bytes(path), str(path))
        positions, faces, uvs, normals, colors = lines.positions, lines.faces, lines.uvs, lines.normals, lines.colors
        notes.extend(lines.notes)
        face_material, material_names = lines.face_material, lines.material_names
    else:
        positions, faces, uvs, normals, colors = plain
        if library:  # faces' materials only where there is a library to give them (8 bytes a face)
            face_material, material_names = _face_materials(survey.named, survey.named_after, len(faces))
    materials: tuple[Material, ...] = ()
    if library and material_names:
        missing = [n for n in material_names if n not in library]
        if missing:
            notes.append(f"{path}: usemtl {', '.join(missing[:4])} not in the material library: plain white")
        materials = tuple(library.get(n, Material(n)) for n in material_names)
    else:
        face_material = None
    for key, what in ((b"o", "objects"), (b"g", "groups")):
        names = list(dict.fromkeys(objects[key]))
        if len(names) > 1:
            shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
            notes.append(f"{path}: {len(names)} {what} ({shown}) are merged into one mesh")
    mesh = Mesh(
        positions=positions,
        faces=faces,
        uvs=uvs,
        normals=normals,
        colors=colors,
        face_material=face_material,
        materials=materials,
    )
    return mesh, notes


def _read_gltf(path: Path) -> tuple[Mesh, list[str]]:
    """glTF and GLB: the structure checked first (gltf_check: every index, length and URI, in
    glTF's own terms), then read by trimesh; what trimesh does not keep of the materials (the
    normal map's scale, the occlusion's strength) and what bake cannot read (another UV set,
    KHR_texture_transform, COLOR_0) from the file's own JSON."""
    from bake.io.gltf_check import check_gltf, material_extras, primitive_attributes

    checked = check_gltf(path)
    mesh, notes = _read_trimesh(path, primitive_attributes(path, checked))
    extras, unread = material_extras(path, checked)
    materials = tuple(
        replace(
            m,
            unread=unread,
            normal_scale=extras.get(m.name, {}).get("normal_scale", 1.0),
            occlusion_strength=extras.get(m.name, {}).get("occlusion_strength", 1.0),
        )
        for m in mesh.materials
    ) or ((Material("", unread=unread),) if unread else ())
    if materials:
        face_material = mesh.face_material
        if face_material is None:
            face_material = np.full(mesh.face_count, -1, np.int64)
        mesh = replace(mesh, materials=materials, face_material=face_material)
    return mesh, notes


def _read_trimesh(path: Path, attributes: list[Any] | None = None) -> tuple[Mesh, list[str]]:
    """Any format trimesh reads, processing off; a scene's meshes are placed and joined. A glTF's
    `attributes` (gltf_check.primitive_attributes: TANGENT, COLOR_0) join the meshes whose
    positions they match."""
    import trimesh

    try:
        # A file that passed its checks and still fails here is said in one line, never with
        # numpy's warnings on stderr.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, process=False)
            parts = _parts(loaded, attributes or [])
    except Exception as exc:  # trimesh raises many types for a broken file
        raise MeshError(f"{path}: cannot read the file: {one_line(exc)}") from None
    if not parts:
        raise MeshError(f"{path}: the file holds no triangle mesh")
    notes = [] if len(parts) == 1 else [f"{path}: {len(parts)} meshes (scene nodes) are merged into one mesh"]
    return _concatenate(parts), notes


def _parts(loaded: object, attributes: list[Any]) -> list[Mesh]:
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [_from_trimesh(loaded, np.eye(4), attributes)]
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name]
            if isinstance(geometry, trimesh.Trimesh):
                parts.append(_from_trimesh(geometry, np.asarray(transform, dtype=np.float64), attributes))
        return parts
    return []


def _matching(attributes: list[Any], vertices: NDArray[np.floating]) -> Any:
    """The primitive's own attributes whose positions are these vertices, or None."""
    stored = np.asarray(vertices, np.float32)
    return next(
        (a for a in attributes if a.positions.shape == stored.shape and np.array_equal(a.positions, stored)), None
    )


def _from_trimesh(tm: object, transform: NDArray[np.float64], attributes: list[Any] | None = None) -> Mesh:
    import trimesh

    assert isinstance(tm, trimesh.Trimesh)
    positions = np.array(tm.vertices, dtype=np.float64)
    faces = np.array(tm.faces, dtype=np.int64).reshape(-1, 3)
    # Only normals that came from the file are kept; trimesh computes others lazily.
    normals = tm._cache.cache.get("vertex_normals")
    normals = None if normals is None else np.array(normals, dtype=np.float64)
    uvs = None
    uv = getattr(tm.visual, "uv", None)
    if uv is not None and len(uv) == len(positions):
        uvs = np.array(uv, dtype=np.float64)
    own = _matching(attributes or [], tm.vertices)
    tangents = None if own is None or own.tangents is None else own.tangents.copy()
    colors = None if own is None else own.colors
    if not np.array_equal(transform, np.eye(4)):
        positions = positions @ transform[:3, :3].T + transform[:3, 3]
        if normals is not None:
            normals = normals @ np.linalg.inv(transform[:3, :3])
        if tangents is not None:
            # Tangents follow the surface; a mirroring transform turns the bitangent's side.
            tangents[:, :3] = tangents[:, :3] @ transform[:3, :3].T
            tangents[:, 3] *= np.sign(np.linalg.det(transform[:3, :3])) or 1.0
    material = _pbr_material(getattr(tm.visual, "material", None))
    return Mesh(
        positions=positions,
        faces=faces,
        uvs=uvs,
        normals=normals,
        colors=colors,
        tangents=tangents,
        face_material=None if material is None else np.zeros(len(faces), np.int64),
        materials=() if material is None else (material,),
    )


def _pbr_material(found: object) -> Material | None:
    """A glTF metallic-roughness material as trimesh read it: its factors (linear; trimesh keeps
    the base colour's as 8-bit) and its textures (encoded pixels, in [0, 1])."""
    import trimesh

    if not isinstance(found, trimesh.visual.material.PBRMaterial):
        return None
    factor = found.baseColorFactor
    rgba = (1.0, 1.0, 1.0, 1.0) if factor is None else tuple(float(x) for x in np.asarray(factor, np.float64) / 255.0)
    emissive = found.emissiveFactor
    textures = {}
    for slot, texture in (
        ("base_color", found.baseColorTexture),
        ("metallic_roughness", found.metallicRoughnessTexture),
        ("occlusion", found.occlusionTexture),
        ("emissive", found.emissiveTexture),
        ("normal", found.normalTexture),
    ):
        if texture is not None:
            textures[slot] = np.asarray(texture, dtype=np.float32) / 255.0
    mode = str(found.alphaMode or "OPAQUE").upper()
    return Material(
        name=str(found.name or "material"),
        base_color=rgba,  # type: ignore[arg-type]
        metallic=1.0 if found.metallicFactor is None else float(found.metallicFactor),
        roughness=1.0 if found.roughnessFactor is None else float(found.roughnessFactor),
        emissive=(0.0, 0.0, 0.0) if emissive is None else tuple(float(x) for x in np.asarray(emissive)[:3]),  # type: ignore[arg-type]
        textures=textures,
        alpha_mode=mode,
        alpha_cutoff=0.5 if found.alphaCutoff is None else float(found.alphaCutoff),
        double_sided=bool(found.doubleSided),
    )


def _concatenate(parts: list[Mesh]) -> Mesh:
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [p.vertex_count for p in parts])
    uvs = normals = None
    if all(p.uvs is not None for p in parts):
        uvs = np.concatenate([p.uvs for p in parts if p.uvs is not None])
    if all(p.normals is not None for p in parts):
        normals = np.concatenate([p.normals for p in parts if p.normals is not None])
    # Vertex colours and file tangents where some part has them: white, and MikkTSpace's
    # stand-in (dense_frames reads all or none, so a part without them drops them all).
    colors = None
    if any(p.colors is not None for p in parts):
        colors = np.concatenate([np.ones((p.vertex_count, 4)) if p.colors is None else p.colors for p in parts])
    tangents = None
    if all(p.tangents is not None for p in parts):
        tangents = np.concatenate([p.tangents for p in parts if p.tangents is not None])
    materials: tuple[Material, ...] = ()
    face_material = None
    if any(p.materials for p in parts):
        firsts = np.cumsum([0] + [len(p.materials) for p in parts])
        face_material = np.concatenate(
            [
                np.full(p.face_count, -1, np.int64)
                if p.face_material is None
                else np.where(p.face_material >= 0, p.face_material + first, -1)
                for p, first in zip(parts, firsts, strict=False)
            ]
        )
        materials = tuple(m for p in parts for m in p.materials)
    return Mesh(
        positions=np.concatenate([p.positions for p in parts]),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=False)]),
        uvs=uvs,
        normals=normals,
        colors=colors,
        tangents=tangents,
        face_material=face_material,
        materials=materials,
    )


def _noted(read: Callable[[Path], Mesh]) -> Callable[[Path], tuple[Mesh, list[str]]]:
    """A reader of a format that merges or ignores nothing, with no notes to give."""
    return lambda path: (read(path), [])


# Readers by file suffix (lower case): each returns the file's Mesh, unvalidated, with notes
# (one line each, naming the file) of what it merged or ignored, or raises MeshError naming
# the file and, where it can, the line or element.
READERS: dict[str, Callable[[Path], tuple[Mesh, list[str]]]] = {
    ".obj": _read_obj,
    ".ply": _noted(read_ply),
    ".stl": _noted(read_stl),
    ".off": _noted(read_off),
    ".glb": _read_gltf,
    ".gltf": _read_gltf,
}
MESH_SUFFIXES = tuple(READERS)


def write_obj(
    path: str | os.PathLike[str],
    mesh: Mesh,
    *,
    header: str = "",
    material: tuple[str, str] | None = None,
    face_material: tuple[list[str], NDArray[np.int64]] | None = None,
) -> None:
    """OBJ with v, vt (if uvs), vn (if normals) and f lines; with `material` (library file,
    material name), an mtllib line and the faces in that material; with `face_material` as well
    ((names, (F,) index into them)), each face in its own, a usemtl line wherever the material
    changes.

    A vertex is one vt and one vn line; its position is one v line shared by every vertex at the
    same point (vertices split at UV seams and hard edges), so that a DCC tool imports one
    connected surface with its seams in the UVs and normals, as OBJ means them (one v line a
    vertex made Blender's importer split the mesh at every seam). Coordinates are written with
    17 significant digits so that float64 survives the round trip, and faces keep their order;
    read back, the vertices may come in another order, each corner with its own values.
    """
    split = mesh.uvs is not None or mesh.normals is not None
    if split and mesh.vertex_count:
        # Exactly equal positions share a v line, numbered in order of first use.
        _, first, inverse = np.unique(mesh.positions, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        positions, point_of = mesh.positions[first[order]], rank[inverse.reshape(-1)]
    else:
        positions, point_of = mesh.positions, np.arange(mesh.vertex_count)

    def write(f: object) -> None:
        assert hasattr(f, "write")
        for line in header.splitlines():
            f.write(f"# {line}\n")
        if material is not None:
            f.write(f"mtllib {material[0]}\n")
        f.write("".join("v %.17g %.17g %.17g\n" % tuple(p) for p in positions.tolist()))
        if mesh.uvs is not None:
            f.write("".join("vt %.17g %.17g\n" % tuple(t) for t in mesh.uvs.tolist()))
        if mesh.normals is not None:
            f.write("".join("vn %.17g %.17g %.17g\n" % tuple(n) for n in mesh.normals.tolist()))
        # Corners as (point, vertex) pairs: f point/vertex/vertex.
        if mesh.uvs is not None and mesh.normals is not None:
            line = "f {0}/{3}/{3} {1}/{4}/{4} {2}/{5}/{5}\n"
        elif mesh.uvs is not None:
            line = "f {0}/{3} {1}/{4} {2}/{5}\n"
        elif mesh.normals is not None:
            line = "f {0}//{3} {1}//{4} {2}//{5}\n"
        else:
            line = "f {0} {1} {2}\n"
        runs = [(0, mesh.face_count, 0)]
        if material is not None and face_material is not None:
            index = np.asarray(face_material[1])
            starts = np.flatnonzero(np.r_[True, index[1:] != index[:-1]]) if len(index) else np.zeros(0, int)
            ends = np.r_[starts[1:], len(index)]
            runs = [(int(a), int(b), int(index[a])) for a, b in zip(starts, ends, strict=True)]
        for a, b, which in runs:
            if material is not None:
                name = material[1] if face_material is None else face_material[0][which]
                f.write(f"usemtl {name}\n")
            faces = mesh.faces[a:b]
            one = np.concatenate([point_of[faces] + 1, faces + 1], axis=1).tolist()
            f.write("".join(line.format(*t) for t in one))

    write_lines(path, write)
